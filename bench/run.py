"""``make bench``: accuracy and speed of decode + cloud against the issue targets.

Renders (once, cached under ``build/bench/``) a full-resolution session of the
default virtual rig, runs the stages, and prints four tables: per-view accuracy
against the true surface, registration against the true poses, the speed of one view
against reading its PNGs (view 000 in full, then every view's ratios), and the
sub-pixel estimators compared on view 000. The figures go to
``build/bench/results/run.json`` (``bench.results``); the exit status is 1 when a target
is missed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.results import Results, Target
from capture.sim.accuracy import cloud_accuracy
from capture.sim.params import SimRigParams
from capture.sim.truth import load_truth, truth_dir
from pipeline import actions
from pipeline.session import Session

ROOT = Path(__file__).resolve().parent.parent
BENCH_DIR = ROOT / "build" / "bench"
VIEWS = int(os.environ.get("P3D_BENCH_VIEWS", "8"))  # a whole turn: the loop closes
#: The issue's targets on the figures this bench writes.
TARGETS = [
    Target("median_um_worst", "<=", 15.0),
    Target("rms_um_worst", "<=", 30.0),
    Target("beyond_pct_worst", "<=", 0.1),
    Target("completeness_pct_min", ">=", 99.0),
    Target("completeness_facing_pct_min", ">=", 99.0),
    Target("speed_ratio_max", "<=", 1.5),
    Target("peak_rss_mb", "<=", 1500.0),
    Target("rotation_deg_worst", "<=", 0.01),
    Target("translation_um_worst", "<=", 10.0),
]


def bench_session() -> Path:
    """The full-resolution benchmark session, rendered on first use."""
    if os.environ.get("P3D_BENCH_SESSION"):  # reuse a rendered default-rig session
        return Path(os.environ["P3D_BENCH_SESSION"])
    session = BENCH_DIR / f"full-{VIEWS}v"
    if not (truth_dir(session) / "truth.json").is_file() or not (session / "views" / f"{VIEWS - 1:03d}").is_dir():
        import shutil

        from capture.sim.capture import capture_sim_session

        for p in (session, truth_dir(session)):
            shutil.rmtree(p, ignore_errors=True)
        t = time.perf_counter()
        capture_sim_session(
            session, SimRigParams(views=VIEWS), progress=lambda i, n: print(f"  rendered view {i + 1}/{n}", flush=True)
        )
        print(f"rendered {VIEWS} views at 2048x1536 in {time.perf_counter() - t:.1f} s")
    return session


def table(title: str, header: list[str], rows: list[list[str]], results: Results | None = None) -> None:
    """Print a table (and record it in ``results``)."""
    if results is not None:
        results.table(title, header, rows)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)))
    print("  ".join("-" * w for w in widths))
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)))


def accuracy(session: Path, results: Results) -> None:
    actions.run(session, ["decode", "cloud"])
    rows = cloud_accuracy(session)
    for name, key, scale, pick in (
        ("median_um_worst", "median_um", 1, max),
        ("rms_um_worst", "rms_um", 1, max),
        ("beyond_pct_worst", "beyond_share", 100, max),
        ("completeness_pct_min", "completeness", 100, min),
        ("completeness_pct_max", "completeness", 100, max),
        ("completeness_facing_pct_min", "completeness_facing", 100, min),
        ("completeness_facing_pct_max", "completeness_facing", 100, max),
        ("completeness_line_bound_pct_min", "completeness_line_bound", 100, min),
        ("completeness_line_bound_pct_max", "completeness_line_bound", 100, max),
    ):
        results.figure(name, scale * pick(float(r[key]) for r in rows))
    out = [
        [
            f"{r['view']:03d}",
            f"{r['n']:,}",
            f"{r['median_um']:.1f}",
            f"{r['rms_um']:.1f}",
            f"{r['p95_um']:.1f}",
            f"{r['bias_um']:+.1f}",
            f"{100 * r['beyond_share']:.3f}",
            f"{100 * r['completeness']:.2f}",
            f"{100 * r['completeness_facing']:.2f}",
        ]
        for r in rows
    ]
    out.append(["target", "", "≤ 15", "≤ 30", "", "", "≤ 0.1", "≥ 99", "≥ 99"])
    table(
        "Accuracy per view (2048x1536, true angle and calibration; distances to the true surface)",
        ["view", "points", "median µm", "RMS µm", "p95 µm", "bias µm", "> 0.5 mm %", "complete %", "complete ≤75° %"],
        out,
        results,
    )
    print(
        "complete %: share of the lit, visible true surface with a point within 0.5 mm;"
        " ≤75°: of the part that camera and projector both see within 75° of its normal."
    )


def one_view(session: Path, view: int) -> dict:
    """``bench.one_view`` on one view in a fresh process (best of 9, medians too)."""
    res = subprocess.run(
        [sys.executable, "-m", "bench.one_view", str(session), str(view), "--repeat", "9"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def speed(session: Path, results: Results) -> None:
    r = one_view(session, 0)
    ratio = r["decode_cloud_s"] / r["read_s"]
    table(
        "Speed of one 2048x1536 view (best of 9, reading and the rest alternating; medians in brackets)",
        ["what", "measured", "target"],
        [
            ["read 20 PNGs (2 threads)", f"{r['read_s'] * 1e3:.0f} ms ({r['read_median_s'] * 1e3:.0f})", ""],
            [
                "decode + cloud, reading included",
                f"{r['decode_cloud_s'] * 1e3:.0f} ms ({r['decode_cloud_median_s'] * 1e3:.0f})",
                "",
            ],
            ["ratio to reading", f"{ratio:.2f}x ({r['decode_cloud_median_s'] / r['read_median_s']:.2f}x)", "≤ 1.5x"],
            ["read 20 PNGs with p3d's own reader (png_fast)", f"{r['read_p3d_s'] * 1e3:.0f} ms", ""],
            ["ratio to p3d's own read", f"{r['decode_cloud_s'] / r['read_p3d_s']:.2f}x", ""],
            ["writing observations + cloud (20 MB)", f"{r['write_s'] * 1e3:.0f} ms", ""],
            ["ratio with the writes", f"{r['with_writes_s'] / r['read_s']:.2f}x", ""],
            ["points", f"{r['points']:,}", ""],
            ["peak memory (process)", f"{r['peak_rss_mb']:.0f} MB", "≤ 1500 MB"],
            ["original device (2010)", "3000 ms", ""],
        ],
        results,
    )
    # Every view the same way: the README's ranges are over all of them.
    per_view = [r] + [one_view(session, v) for v in Session(session).view_indices()[1:]]
    ratios = [v["decode_cloud_s"] / v["read_s"] for v in per_view]
    medians = [v["decode_cloud_median_s"] / v["read_median_s"] for v in per_view]
    writes = [v["with_writes_s"] / v["read_s"] for v in per_view]
    own = [v["decode_cloud_s"] / v["read_p3d_s"] for v in per_view]
    table(
        "Every view: decode + cloud / reading, best of 9 (median of 9); with the writes",
        ["view", "ratio", "median ratio", "with the writes", "peak MB"],
        [
            [f"{i:03d}", f"{a:.2f}x", f"{b:.2f}x", f"{c:.2f}x", f"{v['peak_rss_mb']:.0f}"]
            for i, (a, b, c, v) in enumerate(zip(ratios, medians, writes, per_view))
        ],
        results,
    )
    for name, value in (
        ("speed_views", len(per_view)),
        ("speed_ratio_min", min(ratios)),
        ("speed_ratio_max", max(ratios)),
        ("speed_ratio_median_min", min(medians)),
        ("speed_ratio_median_max", max(medians)),
        ("speed_example_ms", r["decode_cloud_s"] * 1e3),
        ("speed_example_read_ms", r["read_s"] * 1e3),
        ("speed_with_writes_ratio_min", min(writes)),
        ("speed_with_writes_ratio_max", max(writes)),
        ("speed_ratio_own_reader_min", min(own)),
        ("speed_ratio_own_reader_max", max(own)),
        ("peak_rss_mb", max(v["peak_rss_mb"] for v in per_view)),
    ):
        results.figure(name, value)


def estimators(session: Path, results: Results) -> None:
    """Every sub-pixel estimator on view 000, same images, same triangulation."""
    from pipeline.cloud.build import build_cloud
    from pipeline.config import resolve_config
    from pipeline.decode.images import read_view_stack
    from pipeline.decode.lineshift import decode_view
    from pipeline.geometry import object_from_camera, transform
    from pipeline.metrics import SurfaceDistance, distance_summary

    s = Session(session)
    truth = load_truth(session)
    mesh = truth.mesh()
    surface = SurfaceDistance(mesh.vertices, mesh.faces)
    tt = truth.calibration.turntable
    assert tt is not None  # the virtual rig's calibration always has its turntable
    T = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[0])
    config = resolve_config(None)
    images = read_view_stack(s.image_paths(0), s.manifest.camera.width, s.manifest.camera.height, "green")
    rows = []
    for method in ("adaptive", "br4", "blais_rioux4", "gaussian3", "parabolic", "centre_of_mass"):
        params = config.decode.model_copy(update={"subpixel": method})
        obs = decode_view(images, params)
        cloud = build_cloud(obs.x, obs.y, obs.column, obs.quality, obs.white, s.calibration, config.cloud)
        d, signed = surface(transform(T, cloud.points))
        m = distance_summary(d)
        rows.append(
            [
                method,
                f"{m['n']:,}",
                f"{m['median_um']:.1f}",
                f"{m['rms_um']:.1f}",
                f"{m['p95_um']:.1f}",
                f"{np.median(signed) * 1e3:+.1f}",
            ]
        )
    table(
        "Sub-pixel estimators on view 000 (distance of the cloud to the true surface)",
        ["estimator", "points", "median µm", "RMS µm", "p95 µm", "bias µm"],
        rows,
        results,
    )


def registration(session: Path, results: Results) -> None:
    from bench.registration import registration_errors

    rows, seconds = registration_errors(session)
    placed = [r for r in rows if r["status"] != "excluded"]
    off = [abs(r["reported_error_deg"]) for r in rows if r["view"] != 0]  # view 000 is the reference
    results.figure("rotation_deg_worst", max((r["rotation_deg"] for r in placed), default=float("nan")))
    results.figure("translation_um_worst", max((r["translation_um"] for r in placed), default=float("nan")))
    if off:
        results.figure("reported_off_deg_min", min(off))
        results.figure("reported_off_deg_max", max(off))
    out = [
        [
            f"{r['view']:03d}",
            r["status"],
            f"{r['reported_error_deg']:+.2f}",
            f"{r['rotation_deg']:.4f}",
            f"{r['translation_um']:.1f}",
        ]
        for r in rows
    ]
    out.append(["target", "", "", "≤ 0.01", "≤ 10"])
    table(
        f"Registration against the true poses (register stage {seconds:.1f} s with fresh clouds)",
        ["view", "status", "reported − true °", "rotation err °", "translation err µm"],
        out,
        results,
    )


def main() -> int:
    results = Results("run", "make bench", TARGETS)
    session = bench_session()
    accuracy(session, results)
    registration(session, results)
    speed(session, results)
    estimators(session, results)
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
