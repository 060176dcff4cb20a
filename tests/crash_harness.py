"""Fault injection: ``p3d run`` and ``p3d capture --rig sim`` killed with SIGKILL, then rerun.

Run it as ``python tests/crash_harness.py --kills 30 --capture-kills 4`` (``make test-crash``); the
test suite runs a short sample through :func:`run_kills` and :func:`run_capture_kills`.

A pipeline trial starts from a copy of the sample session processed up to the stage it aims
at (that stage and the later ones removed, or, every other trial, only their stamps, so the
rerun replaces files that are there), starts ``p3d run``, waits until the stage begins (the
previous stage's last progress line), sleeps a random fraction of that stage's time in an
uninterrupted run and kills the process. It then checks every stamp left on disk (each output
it names is there, as long as it says and with its digest), reruns ``p3d run`` to the end and
compares every file with an uninterrupted run: byte for byte, except stamps, compared without
their times, and the files that hold inode numbers or PIDs (``work/raw-digests.json``,
``work/.lock``). Any ``*.tmp-*`` left after the rerun is a leftover.

A capture trial kills ``p3d capture --rig sim`` (small images) at a random moment, checks that
every view a later stage would read is whole (equal to the uninterrupted capture's), then
continues with ``--resume`` and compares the finished session.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "sessions" / "sample-bust"
P3D = [sys.executable, "-m", "pipeline.cli"]
#: What the p3d processes run: a frozen copy of the source (see :func:`freeze_source`).
_RUN_ROOT = [ROOT]
STAGES = ["decode", "cloud", "register", "fuse", "simplify", "mesh", "export", "render"]
#: Files whose bytes are meant to differ between runs or copies.
UNCOMPARED = {"work/raw-digests.json", "work/.lock"}
#: Stamp keys that are measurements of the run, not results.
STAMP_TIMES = {"created", "seconds", "peak_rss_mb", "metrics"}
#: The capture used by the capture trials: small, few views, fixed seed.
CAPTURE_ARGS = ["--rig", "sim", "--views", "2", "--width", "256", "--seed", "3", "--auto"]


@dataclass
class Tally:
    """What the trials found; ``ok`` when every rerun succeeded and matched, nothing left over."""

    kills: int = 0
    reruns: int = 0
    identical: int = 0
    leftovers: int = 0
    bad_stamps: int = 0
    partial_views: int = 0
    finished_before_kill: int = 0
    problems: list[str] = field(default_factory=list)
    stages: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return (
            self.reruns == self.kills
            and self.identical == self.kills
            and self.leftovers == 0
            and self.bad_stamps == 0
            and self.partial_views == 0
        )

    def line(self) -> str:
        return (
            f"kills {self.kills} / reruns {self.reruns} / identical {self.identical} / leftovers "
            f"{self.leftovers}  (bad stamps {self.bad_stamps}, partial views {self.partial_views}, "
            f"finished before the kill {self.finished_before_kill}; kills by stage {self.stages})"
        )


def _sha(path: Path) -> str:
    data = path.read_bytes()
    if path.suffix == ".igs":
        # IGES's global section (lines flagged G in column 73) holds the file's creation time.
        data = b"".join(line for line in data.splitlines(keepends=True) if line[72:73] != b"G")
    return hashlib.sha256(data).hexdigest()


def _stamp_without_times(path: Path) -> str:
    stamp = json.loads(path.read_text())
    # An IGES file's digest covers its creation time: it is compared through the file itself.
    stamp["outputs"] = {k: ("(IGES)" if k.endswith(".igs") else v) for k, v in stamp["outputs"].items()}
    return json.dumps({k: v for k, v in stamp.items() if k not in STAMP_TIMES}, sort_keys=True)


def session_fingerprint(session: Path) -> dict[str, str]:
    """Relative path → what must be equal between an interrupted-and-rerun and a clean run."""
    out = {}
    for path in sorted(session.rglob("*")):
        rel = path.relative_to(session).as_posix()
        if not path.is_file() or rel in UNCOMPARED:
            continue
        out[rel] = _stamp_without_times(path) if path.name.endswith(".stamp.json") else _sha(path)
    return out


def temporaries(session: Path) -> list[Path]:
    return [p for p in session.rglob("*") if ".tmp-" in p.name]


def bad_stamps(session: Path) -> list[str]:
    """Stamps that vouch for an output that is missing, of another size or another content."""
    bad = []
    for stamp_path in session.glob("work/*/*.stamp.json"):
        try:
            stamp = json.loads(stamp_path.read_text())
        except ValueError:
            bad.append(f"{stamp_path}: not JSON")  # stamps are written atomically: never half
            continue
        for rel, digest in stamp["outputs"].items():
            path = session / rel
            if not path.is_file():
                bad.append(f"{stamp_path} names {rel}, which is missing")
            elif path.stat().st_size != stamp["output_sizes"][rel]:
                bad.append(
                    f"{stamp_path} names {rel} of {stamp['output_sizes'][rel]} bytes; it holds {path.stat().st_size}"
                )
            elif hashlib.sha256(path.read_bytes()).hexdigest() != digest:  # the stamp's own digest: unmasked
                bad.append(f"{stamp_path} names {rel} with another content")
    return bad


def stage_seconds(session: Path) -> dict[str, float]:
    """Each stage's time in a run, from its stamps, s."""
    out = {}
    for stage in STAGES:
        out[stage] = sum(
            json.loads(p.read_text()).get("seconds", 0.0) for p in (session / "work" / stage).glob("*.stamp.json")
        )
    return out


def freeze_source(folder: Path) -> None:
    """Run p3d from a copy of its source taken now: code edited while the trials run (their
    code digests are in every key) must not make a rerun differ from the reference run."""
    src = folder / "src"
    for name in ("pipeline", "capture", "configs"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    _RUN_ROOT[0] = src  # ``python -m`` puts the working folder first on sys.path


def run_env() -> dict[str, str]:
    """The p3d processes' environment: a frozen copy keeps its code index beside it (the index
    is per source tree; one in the user's cache per trial folder would only pile up)."""
    env = dict(os.environ)
    if _RUN_ROOT[0] != ROOT:
        env["XDG_CACHE_HOME"] = str(_RUN_ROOT[0].parent / "cache")
    return env


def run_p3d(*args: str, timeout: float = 1800) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*P3D, *map(str, args)], cwd=_RUN_ROOT[0], capture_output=True, text=True, timeout=timeout, env=run_env()
    )


def reference_run(folder: Path, run_args: tuple[str, ...] = ()) -> Path:
    """The sample session processed by one uninterrupted ``p3d run``."""
    ref = folder / "reference" / "bust"
    shutil.copytree(SAMPLE, ref)
    res = run_p3d("run", ref, *run_args)
    if res.returncode != 0:
        raise RuntimeError(f"the uninterrupted run failed: {res.stderr}")
    return ref


def _prepare(ref: Path, dst: Path, stage: str, keep_outputs: bool) -> None:
    """``dst``: the reference with ``stage`` and later undone (or only their stamps removed)."""
    shutil.copytree(ref, dst)
    later = STAGES[STAGES.index(stage) :]
    for name in later:
        folder = dst / "work" / name
        for path in folder.glob("*") if folder.is_dir() else ():
            if keep_outputs and not path.name.endswith(".stamp.json"):
                continue
            path.unlink()
    if not keep_outputs and "export" in later:
        shutil.rmtree(dst / "exports", ignore_errors=True)


def _kill_during(cmd: list[str], begins, delay_s: float, timeout: float = 1800) -> tuple[bool, str]:
    """Start ``cmd``; once ``begins(line)`` is true for a line of its stderr (or at once if ``begins``
    is None), wait ``delay_s`` and SIGKILL it. Returns (killed, its stderr)."""
    proc = subprocess.Popen(
        cmd,
        cwd=_RUN_ROOT[0],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env=run_env(),
    )
    lines = []
    deadline = time.monotonic() + timeout
    try:
        if begins is not None:
            for line in proc.stderr:
                lines.append(line)
                if begins(line):
                    break
            else:
                proc.wait()
                return False, "".join(lines)
        end = time.monotonic() + delay_s
        while time.monotonic() < min(end, deadline):
            if proc.poll() is not None:
                return False, "".join(lines)
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return True, "".join(lines)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        proc.stderr.close()


def _score_rerun(tally, label: str, rerun, got: dict[str, str], expected: dict[str, str]) -> None:
    """Count a rerun that succeeded and left what a clean run leaves; name what differs."""
    if rerun.returncode == 0:
        tally.reruns += 1
    else:
        tally.problems.append(f"{label}: rerun failed: {rerun.stderr.strip()[-300:]}")
    if got == expected:
        tally.identical += 1
    else:
        diff = sorted(k for k in set(got) | set(expected) if got.get(k) != expected.get(k))
        tally.problems.append(f"{label}: differs from the clean run in {diff[:5]}")


def run_kills(
    kills: int,
    seed: int = 0,
    work: Path | None = None,
    stages: list[str] | None = None,
    stop: str | None = None,
    say=print,
) -> Tally:
    """``kills`` pipeline trials, round-robin over ``stages`` (default: all eight, or up to ``stop``);
    ``stop``: every run ends there (``p3d run --to stop``)."""
    rng = random.Random(seed)
    run_args = ("--to", stop) if stop else ()
    stages = stages or (STAGES[: STAGES.index(stop) + 1] if stop else STAGES)
    folder = Path(tempfile.mkdtemp(prefix="p3d-crash-", dir=work))
    tally = Tally()
    try:
        freeze_source(folder)
        ref = reference_run(folder, run_args)
        expected = session_fingerprint(ref)
        seconds = stage_seconds(ref)
        last_view = max(p.name for p in (ref / "views").iterdir())
        say(f"reference run: {', '.join(f'{s} {t:.1f} s' for s, t in seconds.items())}")
        trial = 0
        while tally.kills < kills:
            stage = stages[tally.kills % len(stages)]
            trial += 1
            if trial > 3 * kills + 10:
                tally.problems.append("too many runs finished before their kill")
                break
            session = folder / f"trial-{trial:03d}" / "bust"
            _prepare(ref, session, stage, keep_outputs=trial % 2 == 0)
            i = STAGES.index(stage)
            # The stage begins once the previous stage's last unit is reported (decode: at the start,
            # imports included, so its delay spans them).
            marker = (
                None
                if i == 0
                else f"{STAGES[i - 1]} view {last_view}: "
                if STAGES[i - 1] in ("decode", "cloud")
                else f"{STAGES[i - 1]}: "
            )
            span = seconds[stage] + (3.0 if i == 0 else 0.0)
            delay = rng.uniform(0.0, 1.1 * span)
            killed, err = _kill_during(
                [*P3D, "run", str(session), *run_args],
                (lambda line, m=marker: line.startswith(m)) if marker else None,
                delay,
            )
            if not killed:
                tally.finished_before_kill += 1
                shutil.rmtree(session.parent)
                continue
            tally.kills += 1
            tally.stages[stage] = tally.stages.get(stage, 0) + 1
            bad = bad_stamps(session)
            tally.bad_stamps += len(bad)
            tally.problems += bad
            rerun = run_p3d("run", session, *run_args)
            got = session_fingerprint(session)
            _score_rerun(tally, f"trial {trial} ({stage})", rerun, got, expected)
            left = temporaries(session)
            tally.leftovers += len(left)
            tally.problems += [f"trial {trial} ({stage}): left {p}" for p in left]
            say(
                f"kill {tally.kills:3d}: {stage:<8} after {delay:5.2f} s  rerun rc {rerun.returncode}  "
                f"identical {got == expected}  leftovers {len(left)}"
            )
            shutil.rmtree(session.parent)
    finally:
        _RUN_ROOT[0] = ROOT
        shutil.rmtree(folder, ignore_errors=True)
    return tally


def _capture_fingerprint(session: Path) -> dict[str, str]:
    """The captured files, without the times a capture records."""
    out = {}
    for path in sorted(session.rglob("*")):
        if not path.is_file():
            continue
        rel = path.relative_to(session).as_posix()
        if path.suffix == ".json":
            doc = json.loads(path.read_text())
            doc = {k: v for k, v in doc.items() if k not in ("created", "captured_at")}
            out[rel] = json.dumps(doc, sort_keys=True)
        else:
            out[rel] = _sha(path)
    return out


def _views_a_stage_would_read(session: Path) -> list[int]:
    sys.path.insert(0, str(ROOT))
    from pipeline.session import Session

    try:
        return Session(session).view_indices()
    except Exception:  # noqa: BLE001 - no session.json yet: nothing to read
        return []


def run_capture_kills(kills: int, seed: int = 0, work: Path | None = None, say=print) -> Tally:
    """``kills`` capture trials: kill ``p3d capture --rig sim`` at random, check, ``--resume``."""
    rng = random.Random(seed)
    folder = Path(tempfile.mkdtemp(prefix="p3d-crash-capture-", dir=work))
    tally = Tally()
    try:
        freeze_source(folder)
        ref = folder / "reference"
        started = time.monotonic()
        proc = subprocess.Popen(
            [*P3D, "capture", str(ref), *CAPTURE_ARGS],
            cwd=_RUN_ROOT[0],
            text=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=run_env(),
        )
        written = [time.monotonic() - started for line in proc.stderr if line.startswith("capture: view ")]
        if proc.wait() != 0 or len(written) < 2:
            raise RuntimeError("the uninterrupted capture failed")
        expected = _capture_fingerprint(ref)
        per_view = (written[-1] - written[0]) / (len(written) - 1)
        say(f"reference capture: views written at {', '.join(f'{t:.1f}' for t in written)} s")
        trial = 0
        while tally.kills < kills and trial < 3 * kills + 10:
            trial += 1
            session = folder / f"trial-{trial:03d}"
            # Aim at a view: the first from a little before its rendering starts, a later one from the
            # moment the view before it is written.
            target = rng.randrange(len(written))
            marker = f"capture: view {target - 1:03d} written" if target else None
            delay = rng.uniform(
                max(0.0, written[0] - 1.5 * per_view) if not target else 0.0,
                written[0] if not target else 1.1 * per_view,
            )
            killed, _err = _kill_during(
                [*P3D, "capture", str(session), *CAPTURE_ARGS],
                (lambda line, m=marker: line.startswith(m)) if marker else None,
                delay,
            )
            if not killed:
                tally.finished_before_kill += 1
                shutil.rmtree(session, ignore_errors=True)
                continue
            tally.kills += 1
            tally.stages["capture"] = tally.stages.get("capture", 0) + 1
            got = _capture_fingerprint(session) if session.exists() else {}
            for v in _views_a_stage_would_read(session):
                prefix = f"views/{v:03d}/"
                mine = {k: d for k, d in got.items() if k.startswith(prefix)}
                if mine != {k: d for k, d in expected.items() if k.startswith(prefix)}:
                    tally.partial_views += 1
                    tally.problems.append(f"capture trial {trial}: view {v:03d} is listed but not whole")
            resume = ["--resume"] if (session / "session.json").is_file() else []
            rerun = run_p3d("capture", session, *CAPTURE_ARGS, *resume)
            got = _capture_fingerprint(session)
            _score_rerun(tally, f"capture trial {trial}", rerun, got, expected)
            left = temporaries(session) + [p for p in (session / "views").glob(".tmp-*")]
            tally.leftovers += len(set(left))
            say(
                f"capture kill {tally.kills:3d}: after {delay:5.2f} s  resume rc {rerun.returncode}  "
                f"identical {got == expected}  leftovers {len(set(left))}"
            )
            shutil.rmtree(session)
    finally:
        _RUN_ROOT[0] = ROOT
        shutil.rmtree(folder, ignore_errors=True)
    return tally


def main(argv: list[str] | None = None) -> int:
    sys.stdout.reconfigure(line_buffering=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=30, help="pipeline kills (round-robin over the stages)")
    parser.add_argument("--capture-kills", type=int, default=4, help="capture kills")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    started = time.monotonic()
    pipeline = run_kills(args.kills, args.seed)
    capture = run_capture_kills(args.capture_kills, args.seed)
    for name, tally in (("p3d run", pipeline), ("p3d capture", capture)):
        print(f"{name:<12} {tally.line()}")
        for problem in tally.problems:
            print(f"{'':<12} {problem}")
    total = Tally(
        kills=pipeline.kills + capture.kills,
        reruns=pipeline.reruns + capture.reruns,
        identical=pipeline.identical + capture.identical,
        leftovers=pipeline.leftovers + capture.leftovers,
        bad_stamps=pipeline.bad_stamps + capture.bad_stamps,
        partial_views=capture.partial_views,
    )
    print(
        f"{'all':<12} kills {total.kills} / reruns {total.reruns} / identical {total.identical} / leftovers "
        f"{total.leftovers}  ({time.monotonic() - started:.0f} s)"
    )
    return 0 if pipeline.ok and capture.ok else 1


if __name__ == "__main__":
    sys.exit(main())
