"""``make bench`` (part): how fast ``p3d`` starts, against the issue-14 targets.

Each figure is the best of ``--runs`` fresh interpreters (the least disturbed by other
work on the machine): wall time from start to exit, and the child's peak resident memory.

- ``p3d --help``: ≤ 0.3 s and ≤ 80 MB (the command line loads Typer and the stage
  registry, nothing of the stages' work);
- ``import pipeline.config``: the config and every stage's params model (no target; shown
  because every command that reads a config pays it);
- the imports of ``p3d status`` (the command line, the runner, the session models);
- ``p3d status`` on the checked-in sample session (8 views): ≤ 0.3 s, start-up included (its
  raw-file digests come from the session's index after the first run; ``make bench-status``
  times it on a full-resolution session, where the images are 40× larger).

The children run as an installed p3d does, with Python's bytecode caches (``__pycache__``;
a warm-up run writes them): ``PYTHONDONTWRITEBYTECODE`` is cleared for them, since compiling
every module from source on each start costs more than any target here.

Writes ``startup.json`` (``bench.results``) and exits non-zero when a target is missed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from bench.results import Results, Target

ROOT = Path(__file__).resolve().parent.parent
P3D = Path(sys.executable).parent / "p3d"

#: (label, command, wall target s or None, RSS target MB or None)
CASES: list[tuple[str, list[str], float | None, float | None]] = [
    ("p3d --help", [str(P3D), "--help"], 0.3, 80.0),
    ("import pipeline.config", [sys.executable, "-c", "import pipeline.config"], None, None),
    (
        "imports of p3d status",
        [sys.executable, "-c", "import pipeline.cli, pipeline.actions, pipeline.commands.terminal"],
        None,
        None,
    ),
    ("p3d status (sample, 8 views)", [str(P3D), "status", str(ROOT / "sessions" / "sample-bust")], 0.3, None),
    ("python -c pass (floor)", [sys.executable, "-c", "pass"], None, None),
]
#: The figure name of each case in startup.json.
FIGURES = {
    "p3d --help": "help",
    "import pipeline.config": "import_config",
    "imports of p3d status": "status_imports",
    "p3d status (sample, 8 views)": "status_sample",
    "python -c pass (floor)": "python_floor",
}


def run_once(command: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of one run of ``command``."""
    started = time.perf_counter()
    child = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_CHILD_ENV)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - started
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise SystemExit(f"{' '.join(command)} exited with {child.returncode}")
    return wall, usage.ru_maxrss / 1024.0  # KiB on Linux


#: The children's environment: bytecode caches written and used, as in an installed p3d.
_CHILD_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def best_of(command: list[str], runs: int) -> tuple[float, float]:
    """The fastest run's wall time and the smallest peak RSS over ``runs`` runs (after one
    warm-up run, which writes the bytecode caches)."""
    run_once(command)
    results = [run_once(command) for _ in range(runs)]
    return min(w for w, _ in results), min(r for _, r in results)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7, help="Fresh interpreters per figure (the best counts).")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(f"start-up, best of {args.runs} (load average {load:.1f} on {os.cpu_count()} cores)")
    print(f"{'':<30}{'wall s':>8}{'target':>8}{'RSS MB':>8}{'target':>8}  result")
    missed = []
    targets = [Target(f"{FIGURES[label]}_s", "<=", w) for label, _, w, _ in CASES if w is not None]
    targets += [Target(f"{FIGURES[label]}_mb", "<=", r) for label, _, _, r in CASES if r is not None]
    results = Results("startup", "make bench", targets)
    rows = []
    for label, command, wall_target, rss_target in CASES:
        wall, rss = best_of(command, args.runs)
        results.figure(f"{FIGURES[label]}_s", round(wall, 3))
        results.figure(f"{FIGURES[label]}_mb", round(rss, 1))
        rows.append([label, f"{wall:.3f}", _target(wall_target, ".2f"), f"{rss:.1f}", _target(rss_target, ".0f")])
        ok = (wall_target is None or wall <= wall_target) and (rss_target is None or rss <= rss_target)
        if not ok:
            missed.append(label)
        result = "-" if wall_target is None and rss_target is None else ("met" if ok else "MISSED")
        print(
            f"{label:<30}{wall:>8.3f}{_target(wall_target, '.2f'):>8}{rss:>8.1f}{_target(rss_target, '.0f'):>8}"
            f"  {result}"
        )
    if missed:
        print(f"missed: {', '.join(missed)}" + (" (the machine is loaded: rerun it quiet)" if load > 1.0 else ""))
    results.figure("load_average", round(load, 1))
    results.table(
        f"start-up, best of {args.runs} fresh interpreters (load average {load:.1f})",
        ["", "wall s", "target", "RSS MB", "target"],
        rows,
    )
    return results.finish()


def _target(value: float | None, fmt: str) -> str:
    return "" if value is None else f"≤{value:{fmt}}"


if __name__ == "__main__":
    sys.exit(main())
