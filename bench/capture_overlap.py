"""Processing while capturing: time from the last view's capture to a registered cloud.

``python -m bench.capture_overlap [--width 1024] [--views 8] [--full]`` captures with the
virtual rig through the capture flow (``capture.run.capture_session``), once per way of
processing, and prints a table:

- ``after``: no background processing; decode → cloud → register run after the last view
  (what ``p3d capture`` then ``p3d run`` does);
- ``process`` / ``thread``: ``--process``, the worker in a spawned process or a thread.

"to cloud" is from the moment the last view is renamed into place to the moment the
register stage's stamp is written. "capture" is the wall time of the views themselves
(first view started to last view written; the virtual rig renders as fast as it can,
so on a small machine the worker competes with it for the cores). Every run ends with a
check that a following ``p3d run --to register`` finds every unit fresh.

``--full`` adds one capture at 2048 × 1536 with background processing, and measures the
``after`` figure on a copy of the same views (stages run on them after the capture, with
nothing fresh), which is what a capture without ``--process`` would wait for.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import yaml

from bench.results import Results
from capture.run import capture_session
from pipeline import actions

NAMES = ["decode", "cloud", "register"]


def rig_file(folder: Path, width: int, views: int) -> Path:
    data = {
        "name": "bench virtual rig",
        "camera": {"backend": "sim"},
        "projector": {"backend": "sim"},
        "turntable": {"backend": "sim"},
        "capture": {"views": views, "rate_hz": None, "settle_s": 0.0, "table_settle_s": 0.0},
        "sim": {"camera_width": width, "camera_height": width * 3 // 4},
    }
    path = folder / f"rig-{width}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def after_capture(session: Path) -> tuple[float, int]:
    """Seconds for decode → cloud → register from scratch, and the units computed."""
    t = time.monotonic()
    results = actions.run(session, NAMES)
    return time.monotonic() - t, sum(r.status == "computed" for r in results)


def leftover(session: Path) -> int:
    """Units a following run would still compute (0 when processing while capturing did it all)."""
    return sum(r.status == "computed" for r in actions.run(session, NAMES))


def one(folder: Path, width: int, views: int, how: str) -> dict:
    session = folder / f"s-{width}-{how}"
    starts = []
    t0 = time.monotonic()
    result = capture_session(
        session,
        rig_config=rig_file(folder, width, views),
        process=how != "after",
        process_mode=how if how != "after" else "process",
        progress=lambda i, n: starts.append(time.monotonic()),
    )
    capture_s = result.last_view_at - t0
    if how == "after":
        latency, computed = after_capture(session)
        busy = latency
    else:
        rep = result.processing
        if not rep.registered:
            raise SystemExit(f"{session}: no registered cloud: {rep.errors}")
        latency, busy, computed = rep.ready_at - result.last_view_at, rep.busy_s, sum(rep.computed.values())
    return {
        "width": width,
        "views": views,
        "how": how,
        "capture_s": capture_s,
        "per_view_s": (starts[-1] - starts[0]) / max(1, len(starts) - 1),
        "to_cloud_s": latency,
        "busy_s": busy,
        "computed": computed,
        "left": leftover(session),
        "session": session,
    }


def full(folder: Path, views: int) -> list[dict]:
    row = one(folder, 2048, views, "process")
    copy = folder / "s-2048-after"
    shutil.copytree(row["session"], copy, ignore=shutil.ignore_patterns("work"))
    latency, computed = after_capture(copy)
    after = {
        **row,
        "how": "after (same views)",
        "capture_s": float("nan"),
        "per_view_s": float("nan"),
        "to_cloud_s": latency,
        "busy_s": latency,
        "computed": computed,
        "left": leftover(copy),
    }
    return [after, row]


def print_table(rows: list[dict]) -> None:
    print(
        "| camera | views | processing | capture (s) | per view (s) | last view → registered cloud (s) "
        "| worker busy (s) | units computed | left for p3d run |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        h = r["width"] * 3 // 4
        print(
            f"| {r['width']}×{h} | {r['views']} | {r['how']} | {r['capture_s']:.1f} | {r['per_view_s']:.1f} | "
            f"**{r['to_cloud_s']:.1f}** | {r['busy_s']:.1f} | {r['computed']} | {r['left']} |",
            flush=True,
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1024, help="camera width of the moderate runs (4:3)")
    ap.add_argument("--views", type=int, default=8, help="views per capture")
    ap.add_argument("--how", default="after,process,thread", help="comma-separated: after, process, thread")
    ap.add_argument("--full", action="store_true", help="also one capture at 2048x1536 (minutes)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the sessions in this folder")
    args = ap.parse_args()
    folder = args.keep or Path(tempfile.mkdtemp(prefix="p3d-overlap-"))
    folder.mkdir(parents=True, exist_ok=True)
    print(f"# capture overlap, {os.cpu_count()} CPUs, sessions in {folder}", flush=True)
    from capture.devices.sim_backends import _scene
    from capture.sim.params import SimRigParams

    p = SimRigParams()
    t = time.monotonic()
    _scene(
        p.mesh_spacing_mm, p.disc_albedo, p.object_pose, p.object_pose_seed
    )  # the bust's scene, built once for every run
    print(f"# scene built in {time.monotonic() - t:.1f} s", flush=True)
    rows = []
    try:
        for how in args.how.split(","):
            rows.append(one(folder, args.width, args.views, how.strip()))
        if args.full:
            rows += full(folder, args.views)
    finally:
        print_table(rows)
        if args.keep is None:
            shutil.rmtree(folder, ignore_errors=True)
    results = Results("capture_overlap", "make bench-capture")
    for r in rows:
        how = r["how"].split()[0]  # "after (same views)": the full-resolution run's copy
        results.figure(f"to_cloud_s_{r['width']}_{how}", r["to_cloud_s"])
        if r["width"] == 2048:  # the README's: processing while capturing / after, same views
            results.figure("overlap_s" if how == "process" else "after_s", r["to_cloud_s"])
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
