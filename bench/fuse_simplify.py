"""register + fuse + simplify on the full-resolution 8-view session: time per stage and fusion quality.

``python -m bench.fuse_simplify [SOURCE] [--repeat 3] [--no-quality] [--profile-fuse]``

SOURCE (default ``build/bench/full-8v``, its truth beside it) is copied to a temporary
folder without its images (session.json, calibration.json, views/*/view.json, work/ up to
the clouds are all these stages read; the images are linked, since a view must list them
to count as complete), then register, fuse and simplify are run ``--repeat``
times (forced); the table gives each stage's seconds as stamped (best and median) and the
sum against the 10 s target.

Quality (``pipeline.fuse.measure.overlap_report``, distances to the true bust): in the
overlaps, RMS of the best single view and of the fused cloud, layer thickness before and
after, and per 10 mm patch the fused/view RMS ratio against every covering view, with the
share of patches where the fused cloud is worse than some view, and worse by more than the
ratio's own noise (2σ, from two interleaved halves of each patch). Three cases: fusion of
views placed by the true poses (fusion alone); the fuse stage's output (registered poses)
against views placed by the true poses; and against views placed by the same registered
poses (both sides carry the registration's error).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from bench.results import Results, Target
from capture.sim.truth import load_truth, truth_dir
from pipeline import actions
from pipeline.config import resolve_config
from pipeline.formats.ply import read_ply
from pipeline.fuse import FusionSettings, fuse_views, median_spacing, overlap_report, view_in_object_frame
from pipeline.fuse.poses import load_poses
from pipeline.geometry import object_from_camera
from pipeline.metrics import SurfaceDistance
from pipeline.session import Session

ROOT = Path(__file__).resolve().parent.parent
STAGES = ["register", "fuse", "simplify"]


def copy_without_images(src: Path, dst: Path) -> Path:
    """The session's manifests, calibration and work/ (decode and cloud only), and its truth."""
    dst.mkdir(parents=True)
    for name in ("session.json", "calibration.json"):
        shutil.copy2(src / name, dst / name)
    for view in sorted((src / "views").iterdir()):
        (dst / "views" / view.name).mkdir(parents=True)
        shutil.copy2(view / "view.json", dst / "views" / view.name / "view.json")
        # A view must list its images to count as complete; links do (nothing reads them here).
        for png in view.glob("*.png"):
            (dst / "views" / view.name / png.name).symlink_to(png.resolve())
    for stage in ("decode", "cloud"):
        shutil.copytree(src / "work" / stage, dst / "work" / stage)
    shutil.copytree(truth_dir(src), truth_dir(dst))
    return dst


def timings(
    session: Path, repeat: int, sets: Sequence[str] = ()
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Per stage, one entry per repetition: wall seconds as the runner stamped them, and the
    process's CPU seconds (all threads), which a machine busy with other work inflates less."""
    wall: dict[str, list[float]] = {s: [] for s in STAGES}
    cpu: dict[str, list[float]] = {s: [] for s in STAGES}
    for _ in range(repeat):
        for stage in STAGES:
            t = time.process_time()
            (r,) = actions.run(session, [stage], sets=list(sets), force=True)
            cpu[stage].append(time.process_time() - t)
            wall[stage].append(r.seconds)
    return wall, cpu


def placed_views(clouds: dict[int, dict], matrices: dict[int, np.ndarray]):
    """The clouds (camera frame, as read) placed by ``matrices``, in view order."""
    return [
        view_in_object_frame(clouds[v]["points"], clouds[v]["normals"], clouds[v].get("grey"), T)
        for v, T in sorted(matrices.items())
    ]


def quality(session: Path, sets: Sequence[str] = ()) -> list[tuple[str, dict]]:
    truth = load_truth(session)
    mesh = truth.mesh()
    surface = SurfaceDistance(mesh.vertices, mesh.faces)
    tt = truth.calibration.turntable
    assert tt is not None  # the virtual rig's calibration always has its turntable
    true = {v: object_from_camera(tt.origin_array, tt.axis_array, a) for v, a in enumerate(truth.true_angles_deg)}
    poses = load_poses(session / "work" / "register" / "poses.json", Session(session).view_indices())
    registered = {v: p.matrix for v, p in poses.items() if p.matrix is not None}
    clouds = {v: read_ply(session / "work" / "cloud" / f"view-{v:03d}.ply") for v in registered}  # read once
    views_true = placed_views(clouds, {v: true[v] for v in registered})
    views_reg = placed_views(clouds, registered)
    spacing = median_spacing(views_true[0].points)
    signed_true = [surface(c.points)[1] for c in views_true]
    signed_reg = [surface(c.points)[1] for c in views_reg]

    def report(views_signed, views, fused_points, fused_signed=None):
        if fused_signed is None:
            fused_signed = surface(fused_points)[1]
        return overlap_report(
            [c.points for c in views],
            views_signed,
            fused_points,
            fused_signed,
            region_mm=2 * spacing,
            thickness_mm=4 * spacing,
        )

    params = resolve_config(None, sets=list(sets)).fuse  # the same fuse parameters as the stage ran with
    fused_true = fuse_views(views_true, FusionSettings.from_params(params, spacing)).cloud.points
    stage = read_ply(session / "work" / "fuse" / "fused.ply")["points"]
    stage_signed = surface(stage)[1]  # measured once, used twice
    return [
        ("true poses (fusion alone)", report(signed_true, views_true, fused_true)),
        ("stage output vs views at true poses", report(signed_true, views_true, stage, stage_signed)),
        ("stage output vs views at registered poses", report(signed_reg, views_reg, stage, stage_signed)),
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", nargs="?", type=Path, default=ROOT / "build" / "bench" / "full-8v")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-quality", action="store_true")
    ap.add_argument("--profile-fuse", action="store_true", help="print a cProfile of one fuse run")
    ap.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        help="a parameter override for the timed runs, e.g. fuse.radius_spacings=1.5 (repeatable)",
    )
    args = ap.parse_args()
    results = Results("fuse_simplify", "make bench-stages", [Target("total_best_s", "<=", 10.0)])
    with tempfile.TemporaryDirectory(prefix="p3d-bench-") as tmp:
        session = copy_without_images(args.source, Path(tmp) / args.source.name)
        t, cpu = timings(session, args.repeat, args.sets)
        print(
            f"\nregister + fuse + simplify on {args.source.name} (copy without images), {args.repeat} forced runs,"
            f" wall seconds as stamped and CPU seconds; this machine (2 shared cores: noisy), load average "
            f"{os.getloadavg()[0]:.1f}" + (f"; --set {' '.join(args.sets)}" if args.sets else "")
        )
        print(f"{'stage':10} {'best s':>7} {'median s':>9} {'CPU s (best)':>13}   runs")
        for s in STAGES:
            print(
                f"{s:10} {min(t[s]):7.2f} {statistics.median(t[s]):9.2f} {min(cpu[s]):13.2f}   "
                f"{' '.join(f'{x:.2f}' for x in t[s])}"
            )
        total = [sum(x) for x in zip(*t.values())]
        total_cpu = [sum(x) for x in zip(*cpu.values())]
        print(f"{'total':10} {min(total):7.2f} {statistics.median(total):9.2f} {min(total_cpu):13.2f}   target ≤ 10 s")
        results.figure("total_best_s", min(total))
        results.figure("total_median_s", statistics.median(total))
        results.figure("repeat", args.repeat)
        for s in STAGES:
            results.figure(f"{s}_best_s", min(t[s]))
        stamp = json.loads((session / "work" / "fuse" / "stage.stamp.json").read_text())["metrics"]
        print(
            f"fuse (last run): {stamp['points_in']:,} points in, {stamp['points']:,} out, "
            f"phases {stamp['seconds']}, per step " + ", ".join(f"{s['seconds']:.2f}" for s in stamp["steps"])
        )
        if args.profile_fuse:
            import cProfile
            import pstats

            prof = cProfile.Profile()
            prof.enable()
            actions.run(session, ["fuse"], force=True)
            prof.disable()
            pstats.Stats(prof).sort_stats("cumulative").print_stats(25)
        if not args.no_quality:
            print("\nFusion in the overlaps against the true surface (µm); patches of 10 mm")
            print(
                f"{'case':44} {'best view':>9} {'fused':>6} {'thick before→after':>19} "
                f"{'patch ratio med/p95/max':>24} {'worse':>6} {'noise σ':>7} {'worse > 2σ':>10}"
                f" {'vs best view: med':>17} {'worse':>6} {'> 2σ':>5}"
            )
            for k, (name, m) in enumerate(quality(session, args.sets)):
                if k == 0:  # the README's: fusion alone, views at the true poses
                    for key in ("rms_best_view_um", "rms_fused_um", "thickness_before_um", "thickness_after_um"):
                        results.figure(key, m[key])
                    results.figure("patch_worse_beyond_noise_pct", 100 * m["patch_share_worse_beyond_noise"])
                print(
                    f"{name:44} {m['rms_best_view_um']:9.1f} {m['rms_fused_um']:6.1f} "
                    f"{m['thickness_before_um']:9.1f} → {m['thickness_after_um']:5.1f}   "
                    f"{m['patch_ratio_median']:6.2f} / {m['patch_ratio_p95']:4.2f} / {m['patch_ratio_max']:4.2f}    "
                    f"{m['patch_share_worse']:5.0%} {m['patch_ratio_noise']:7.3f} "
                    f"{m['patch_share_worse_beyond_noise']:10.0%} {m['patch_vs_best_view_median']:17.2f} "
                    f"{m['patch_vs_best_view_share_worse']:6.0%} {m['patch_vs_best_view_share_worse_beyond_noise']:5.0%}"
                )
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
