"""``p3d status`` on a processed session: its time with the raw-digest index, and without.

    python -m bench.status_speed SESSION [--repeat 5]

SESSION: a processed session (``p3d capture S --rig sim --views 8`` then ``p3d run S`` gives the
8-view full-resolution one of issue 14). Prints, best of ``--repeat``, in fresh processes:

- the import time of ``pipeline.cli`` (``python -c 'import pipeline.cli'``);
- ``p3d status`` wall time, and the same minus the imports: the status work itself;
- that work in-process with the index (``work/raw-digests.json``) and with it ignored (every
  captured file re-hashed, as before the index), and ``--verify`` (outputs re-digested too).

Exits 1 when the status work with the index exceeds the 0.3 s target of issue 14.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

TARGET_S = 0.3
ROOT = Path(__file__).resolve().parent.parent


def _best_wall(cmd: list[str], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        started = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
        best = min(best, time.perf_counter() - started)
    return best


def _best_in_process(session: Path, repeat: int, **kw) -> tuple[float, int]:
    from pipeline import actions, digest_index

    hashed = []
    real = digest_index.DigestIndex.digest

    def counting(self, path):
        before = self.hashed
        out = real(self, path)
        hashed.append(self.hashed - before)
        return out

    digest_index.DigestIndex.digest = counting  # type: ignore[method-assign]  # the bench counts the hashing
    try:
        best = float("inf")
        for _ in range(repeat):
            hashed.clear()
            started = time.perf_counter()
            actions.status(session, **kw)
            best = min(best, time.perf_counter() - started)
    finally:
        digest_index.DigestIndex.digest = real  # type: ignore[method-assign]  # restore
    return best, sum(hashed)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", type=Path)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    session = args.session.resolve()
    size_mb = sum(p.stat().st_size for p in (session / "views").rglob("*") if p.is_file()) / 1e6

    imports = _best_wall([sys.executable, "-c", "import pipeline.cli"], args.repeat)
    wall = _best_wall([sys.executable, "-m", "pipeline.cli", "status", str(session)], args.repeat)
    # In-process: the code digests are resolved once per process, like a real command's.
    from pipeline import actions, code_digest, digest_index
    from pipeline.registry import STAGES

    code_digest.clear_cache()
    started = time.perf_counter()
    for spec in STAGES.values():
        spec.code_digest()
    digests_s = time.perf_counter() - started
    config_s = float("inf")
    for _ in range(args.repeat):
        started = time.perf_counter()
        opened = actions.open_session(session)
        actions.session_config(opened, None, [])
        config_s = min(config_s, time.perf_counter() - started)
    indexed, indexed_n = _best_in_process(session, args.repeat)
    real_load = digest_index.DigestIndex.__init__

    def ignoring_index(self, root, work_dir, verify=False):
        real_load(self, root, work_dir, verify=True)  # trust no entry: hash every captured file
        self.save = lambda: True  # and keep the index as it was

    digest_index.DigestIndex.__init__ = ignoring_index  # type: ignore[method-assign]  # the bench ignores the index
    try:
        no_index, no_index_n = _best_in_process(session, max(1, args.repeat // 2))
    finally:
        digest_index.DigestIndex.__init__ = real_load  # type: ignore[method-assign]  # restore
    verify, _n = _best_in_process(session, 1, verify=True)

    rows = [
        ("import pipeline.cli (wall)", imports, ""),
        ("p3d status (wall)", wall, ""),
        ("p3d status minus imports", wall - imports, "difference of two noisy wall times"),
        ("code digests of the 8 stages", digests_s, "once per process (in the status wall time)"),
        ("open session + resolve config (YAML)", config_s, "part of the next line"),
        ("status work, with the index", indexed, f"{indexed_n} files hashed"),
        ("status work, index ignored", no_index, f"{no_index_n} files hashed ({size_mb:.0f} MB captured)"),
        ("status --verify", verify, "captured files and outputs re-digested"),
    ]
    print(f"p3d status on {session} (best of {args.repeat}; seconds)")
    for name, seconds, note in rows:
        print(f"  {name:<44} {seconds:7.3f}  {note}")
    # The wall-clock difference of two noisy process times can mislead on a loaded machine:
    # the target is judged on the in-process work (digests + status), measured directly.
    mine = digests_s + indexed
    met = mine <= TARGET_S
    print(
        f"target: status work (code digests + status with the index, {mine:.3f} s) <= {TARGET_S} s: "
        f"{'met' if met else 'MISSED'}"
    )
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
