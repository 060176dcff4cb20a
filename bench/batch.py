"""``p3d batch`` throughput: scaling over worker processes, and its overhead against ``p3d run``.

    python -m bench.batch [--sessions 8] [--to register] [--repeat 2] [--source sessions/sample-bust]

Copies ``--source`` ``--sessions`` times under ``build/bench/batch/`` and runs the stages up
to ``--to`` on all of them, every unit recomputed (``--force``), timing:

- **scaling**: the batch on a local cluster of 1, then 2 worker processes of one thread each
  (``P3D_THREADS=1``: a unit's own threads follow its worker's share of the cores), the
  cluster started beforehand; sessions per minute, and the 2-worker speed-up (target ≥ 1.7);
- **overhead**: ``p3d batch`` with its default layout (cores / 1 thread per worker), as a user
  runs it (its cluster's start included), against ``p3d run`` on each session one after
  another with its own threads (each process's start included); target: the batch at most
  5 % slower.

The compared runs alternate within each repeat (the same minute on a shared machine), best
of ``--repeat``; one cluster runs at a time. Prints the table with the targets beside, writes ``batch.json`` (see
``bench/results.py``), exits 1 on a missed target.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from bench.results import Results, Target

ROOT = Path(__file__).resolve().parent.parent
SCALING_TARGET = 1.7
OVERHEAD_TARGET_PCT = 5.0


def make_sessions(source: Path, n: int, folder: Path) -> list[Path]:
    """``n`` fresh copies of ``source`` (captured files only) in ``folder``."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    return [
        Path(shutil.copytree(source, folder / f"s{i:02d}", ignore=shutil.ignore_patterns("work", "exports")))
        for i in range(n)
    ]


def p3d(*args: str) -> float:
    """Wall seconds of one ``p3d`` command (a fresh process), which must succeed."""
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pipeline.cli", *args], cwd=ROOT, check=True, capture_output=True)
    return time.perf_counter() - started


def timed_batch(client, sessions: list[Path], names: list[str]) -> tuple[float, dict[str, float]]:
    """Wall seconds of one forced batch on ``client``, and the work seconds of each stage."""
    from pipeline.batch.run import run_batch

    started = time.perf_counter()
    result = run_batch(sessions, names, force=True, client=client)
    wall = time.perf_counter() - started
    if result.failed:
        raise SystemExit(f"batch failed: {[result.session_error(i) for i in result.failed]}")
    work: dict[str, float] = {}
    for o in result.outcomes:
        work[o.stage] = work.get(o.stage, 0.0) + o.seconds
    return wall, work


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=8)
    parser.add_argument("--to", default="register", help="last stage (default register)")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--source", type=Path, default=ROOT / "sessions" / "sample-bust")
    parser.add_argument("--folder", type=Path, default=ROOT / "build" / "bench" / "batch")
    args = parser.parse_args(argv)

    from pipeline.batch.run import open_client
    from pipeline.stages import select_stages

    names = select_stages(None, args.to)
    sessions = make_sessions(args.source, args.sessions, args.folder)
    paths = [str(s) for s in sessions]
    n = len(sessions)
    cores = os.cpu_count() or 1
    print(
        f"p3d batch bench: {n} copies of {args.source.name}, stages {names[0]} → {names[-1]}, "
        f"{cores} cores, best of {args.repeat}",
        flush=True,
    )
    p3d("run", paths[0], "--to", args.to)  # compiled kernels cached, as in any later run

    # Scaling: one cluster at a time (two idle clusters side by side slowed the second's batch
    # twofold), each timed after a first batch that did every worker's imports; the two
    # alternate in each repeat.
    best = {1: float("inf"), 2: float("inf")}
    work: dict[str, float] = {}
    for repeat in range(args.repeat):
        for w in (1, 2) if repeat % 2 == 0 else (2, 1):
            with open_client(workers=w, threads_per_worker=1) as (client, _):
                timed_batch(client, sessions[:w], names)
                wall, stage_work = timed_batch(client, sessions, names)
            print(f"  batch, {w} worker(s) x 1 thread: {wall:.2f} s", flush=True)
            if wall < best[w]:
                best[w] = wall
                if w == 1:
                    work = stage_work
    speedup = best[1] / best[2]

    # Overhead: the default layout as a user runs it, against p3d run one session after another.
    sequential = batch = float("inf")
    for _ in range(args.repeat):
        seq = sum(p3d("run", p, "--to", args.to, "--force") for p in paths)
        sequential = min(sequential, seq)
        html = str(args.folder / "batch.html")
        b = p3d("batch", *paths, "--to", args.to, "--force", "--html", html)
        batch = min(batch, b)
        print(f"  p3d run x {n}: {seq:.2f} s   p3d batch (default layout): {b:.2f} s", flush=True)
    overhead_pct = (batch / sequential - 1.0) * 100.0

    results = Results(
        "batch",
        "make bench-batch",
        [Target("speedup_2_workers", ">=", SCALING_TARGET), Target("overhead_pct", "<=", OVERHEAD_TARGET_PCT)],
    )
    default_workers = max(1, cores)
    rows = [
        ["batch, 1 worker x 1 thread", f"{best[1]:.2f}", f"{60 * n / best[1]:.1f}", ""],
        [
            "batch, 2 workers x 1 thread",
            f"{best[2]:.2f}",
            f"{60 * n / best[2]:.1f}",
            f"speed-up {speedup:.2f}x (target >= {SCALING_TARGET})",
        ],
        [f"p3d run x {n}, one after another", f"{sequential:.2f}", f"{60 * n / sequential:.1f}", ""],
        [
            f"p3d batch, default layout ({default_workers} x 1)",
            f"{batch:.2f}",
            f"{60 * n / batch:.1f}",
            f"overhead {overhead_pct:+.1f} % (target <= {OVERHEAD_TARGET_PCT:+.0f} %)",
        ],
    ]
    header = ["run", "seconds", "sessions/min", "against the target"]
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(4)]
    print()
    for r in [header, *rows]:
        print("  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip())
    per_session = {k: v / n for k, v in work.items()}
    print("work per session, 1 worker (s): " + ", ".join(f"{k} {v:.2f}" for k, v in per_session.items()))
    results.table(
        f"p3d batch, {n} sessions of {args.source.name} ({names[0]} → {names[-1]}), {cores} cores, "
        f"best of {args.repeat}",
        header,
        rows,
    )
    for name, value in (
        ("sessions", n),
        ("seconds_1_worker", round(best[1], 3)),
        ("seconds_2_workers", round(best[2], 3)),
        ("sessions_per_min_1_worker", round(60 * n / best[1], 2)),
        ("sessions_per_min_2_workers", round(60 * n / best[2], 2)),
        ("speedup_2_workers", round(speedup, 3)),
        ("seconds_p3d_run_sequential", round(sequential, 3)),
        ("seconds_p3d_batch_default", round(batch, 3)),
        ("overhead_pct", round(overhead_pct, 2)),
    ):
        results.figure(name, value)
    for stage, seconds in per_session.items():
        results.figure(f"work_s_per_session_{stage}", round(seconds, 3))
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
