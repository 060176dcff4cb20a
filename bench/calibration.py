"""Calibration on the virtual rig against its truth, Brown against radial1 (issue 5 targets).

    .venv/bin/python -m bench.calibration [--calib build/bench/calib-11x8] [--scan build/bench/full-8v]

1. Renders (once, cached) a full-resolution calibration session of the default rig
   (2048 × 1536 camera, 20 free poses + 5 on the turntable, 2 × 2 sub-samples per pixel).
2. Calibrates it with each lens model and prints, against the truth: reprojection RMS per
   device, intrinsics errors, the lens-map error (each true pixel ray re-projected through the
   recovered model, px, RMS / max over the image), the camera-to-projector pose error, and the
   turntable axis and origin errors.
3. Runs the cloud stage of the scan session (rendered by ``make bench``, the same rig) with the
   recovered calibration on a copy (its images linked, not copied) and compares the per-view
   clouds with those made with the true calibration: RMS of each point's distance to the
   nearest point of the other cloud.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from bench.results import Results, Target
from capture.sim.calibration_session import capture_calibration_session, load_calibration_truth, merge_sessions
from capture.sim.params import SimRigParams
from capture.sim.truth import truth_dir
from pipeline import actions
from pipeline.calibrate.params import CalibrateParams
from pipeline.calibrate.solve import detect_views, solve, write_result
from pipeline.formats.ply import read_ply
from pipeline.geometry import project, undistort_normalized
from pipeline.register.icp import kabsch
from pipeline.session import Calibration, Intrinsics, Session

ROOT = Path(__file__).resolve().parent.parent
#: The issue's targets (the default lens model's figures).
TARGETS = [
    Target("camera_rms", "<=", 0.1),
    Target("projector_rms", "<=", 0.15),
    Target("axis_deg", "<=", 0.05),
    Target("origin_mm", "<=", 0.1),
    Target("fused_um", "<=", 20.0),
]


def calibration_session(path: Path) -> Path:
    """The calibration session at ``path``; rendered there (full resolution) if it holds no views.

    Views 000–009 are free poses tilted up to 40°, 010–014 the board on the turntable at
    −40 … +40°, 015–024 more free poses tilted up to 50° (rendered apart and merged: the same
    images as one render of all 25).
    """
    if not (path / "views").is_dir():
        for p in (
            truth_dir(path),
            path.with_name(path.name + "-extra"),
            truth_dir(path.with_name(path.name + "-extra")),
        ):
            if p.exists():
                shutil.rmtree(p)
        t = time.time()

        def progress(i: int, n: int) -> None:
            print(f"render view {i + 1}/{n} ({time.time() - t:.0f} s)", flush=True)

        params = SimRigParams(supersample=2)
        capture_calibration_session(path, params, free_views=10, progress=progress)
        extra = path.with_name(path.name + "-extra")
        capture_calibration_session(
            extra,
            params,
            free_views=10,
            table_angles_deg=(),
            max_tilt_deg=50.0,
            pose_stream=13,
            first_noise_index=15,
            progress=progress,
        )
        merge_sessions(path, extra)
    return path


def lens_map_error(true: Intrinsics, got: Intrinsics, step: int = 16) -> tuple[float, float]:
    """RMS and max (px) over a pixel grid of |project_got(ray_true(pixel)) − pixel|."""
    j, i = np.mgrid[0 : true.height : step, 0 : true.width : step].astype(np.float64)
    xn, yn = undistort_normalized(i.ravel(), j.ravel(), true.K_array, true.dist_array)
    p = project(np.stack([xn, yn, np.ones_like(xn)], axis=1), got.K_array, got.dist_array)
    e = np.linalg.norm(p - np.stack([i.ravel(), j.ravel()], axis=1), axis=1)
    return float(np.sqrt(np.mean(e**2))), float(e.max())


def compare(truth: Calibration, got: Calibration) -> dict[str, float]:
    """Errors of a recovered calibration against the truth."""
    out = {}
    for dev in ("camera", "projector"):
        t, g = getattr(truth, dev), getattr(got, dev)
        d = g.K_array - t.K_array
        out[f"{dev}_dfx"], out[f"{dev}_dfy"], out[f"{dev}_dcx"], out[f"{dev}_dcy"] = d[0, 0], d[1, 1], d[0, 2], d[1, 2]
        out[f"{dev}_map_rms"], out[f"{dev}_map_max"] = lens_map_error(t, g)
    dR = got.projector_from_camera.R_array @ truth.projector_from_camera.R_array.T
    out["rot_deg"] = float(np.degrees(np.linalg.norm(cv2.Rodrigues(dR)[0])))
    out["t_mm"] = float(np.linalg.norm(got.projector_from_camera.t_array - truth.projector_from_camera.t_array))
    if got.turntable is not None and truth.turntable is not None:
        a, at = got.turntable.axis_array, truth.turntable.axis_array
        out["axis_deg"] = float(np.degrees(np.arccos(np.clip(a @ at, -1, 1))))
        out["origin_mm"] = float(np.linalg.norm(got.turntable.origin_array - truth.turntable.origin_array))
    return out


def _linked_copy(src: Path, dst: Path) -> Path:
    """A copy of a scan session whose images are symbolic links and whose work/ holds only decode."""
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    for name in ("session.json", "calibration.json"):
        shutil.copy2(src / name, dst / name)
    for view in sorted((src / "views").iterdir()):
        if view.is_dir() and view.name.isdigit():
            (dst / "views" / view.name).mkdir(parents=True)
            for f in view.iterdir():
                if f.suffix == ".png":
                    os.symlink(f.resolve(), dst / "views" / view.name / f.name)
                else:
                    shutil.copy2(f, dst / "views" / view.name / f.name)
    shutil.copytree(src / "work" / "decode", dst / "work" / "decode")
    return dst


def cloud_difference(scan: Path, calibration: Path, work: Path) -> list[tuple]:
    """Per view: (view, points true, points recovered, RMS µm, 99th percentile µm, RMS µm after the
    best rigid motion) of each recovered point's distance to the nearest true-calibration point.

    The last figure separates shape from frame: a calibration whose camera frame is turned a
    little (principal point against rotation) moves every cloud rigidly.
    """
    copy = _linked_copy(scan, work / "scan")
    actions.run(copy, ["cloud"], calibration=calibration)
    rows = []
    for ply in sorted((scan / "work" / "cloud").glob("view-*.ply")):
        a = read_ply(ply)["points"]
        b = read_ply(copy / "work" / "cloud" / ply.name)["points"]
        tree = cKDTree(a)
        d, idx = tree.query(b, workers=2)
        T = kabsch(b, a[idx], np.ones(len(b)))  # the best rigid motion of b onto its nearest points
        d2, _ = tree.query(b @ T[:3, :3].T + T[:3, 3], workers=2)
        rows.append(
            (
                int(ply.stem[-3:]),
                len(a),
                len(b),
                float(np.sqrt(np.mean(d**2)) * 1e3),
                float(np.percentile(d, 99) * 1e3),
                float(np.sqrt(np.mean(d2**2)) * 1e3),
            )
        )
    return rows


def object_frame_difference(scan: Path, copy: Path, calibration: Path) -> dict[str, float]:
    """What a user gets: ``copy`` (the scan's clouds from ``calibration``) registered and fused,
    against the scan fused with the true calibration, both in the object frame.

    A camera frame turned a little moves the turntable axis found in it the same way, so the
    object frame, and the fused cloud, need not move with it. Returns RMS / median µm between
    the fused clouds and each fused cloud's RMS µm to the true surface (``<scan>.truth``).
    """
    from pipeline.metrics import SurfaceDistance

    actions.run(scan, ["register", "fuse"])
    actions.run(copy, ["register", "fuse"], calibration=calibration)
    true_fused = read_ply(scan / "work" / "fuse" / "fused.ply")["points"]
    got_fused = read_ply(copy / "work" / "fuse" / "fused.ply")["points"]
    d, _ = cKDTree(true_fused).query(got_fused, workers=2)
    out = {"fused_um": float(np.sqrt(np.mean(d**2)) * 1e3), "fused_median_um": float(np.median(d) * 1e3)}
    obj = truth_dir(scan) / "object.ply"
    if obj.is_file():
        mesh = read_ply(obj)
        surface = SurfaceDistance(mesh["points"], mesh["faces"])
        for key, pts in (("truth_true_cal_um", true_fused), ("truth_recovered_cal_um", got_fused)):
            dist, _ = surface(pts)
            out[key] = float(np.sqrt(np.mean(dist**2)) * 1e3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--calib",
        type=Path,
        default=ROOT / "build" / "bench" / "calib-11x8",
        help="The calibration session (rendered there if missing).",
    )
    ap.add_argument(
        "--scan",
        type=Path,
        default=ROOT / "build" / "bench" / "full-8v",
        help="A processed scan session of the same rig (make bench renders it).",
    )
    ap.add_argument(
        "--work",
        type=Path,
        default=ROOT / "build" / "bench" / "calibration",
        help="Where the recovered calibrations and the scan copies go.",
    )
    ap.add_argument("--models", default="brown,radial1", help="Comma-separated lens models to compare.")
    args = ap.parse_args()
    session = calibration_session(args.calib)
    truth = load_calibration_truth(session).calibration
    results = {}
    t = time.time()
    records = detect_views(Session(session), CalibrateParams())
    print(f"decoded and detected {len(records)} views in {time.time() - t:.0f} s", flush=True)
    for model in args.models.split(","):
        t = time.time()
        res = solve(session, CalibrateParams(distortion=model), records=records)
        elapsed = time.time() - t
        out = args.work / model / "calibration.json"
        write_result(res, out, out.with_name("calibration.report.txt"))
        err = compare(truth, res.calibration)
        err["camera_rms"] = float(np.sqrt(np.mean(res.stereo.view_rms[:, 0] ** 2)))
        err["projector_rms"] = float(np.sqrt(np.mean(res.stereo.view_rms[:, 1] ** 2)))
        err["seconds"] = elapsed  # the lens-model fits only; decoding is timed above
        clouds = cloud_difference(args.scan, out, args.work / model) if args.scan.is_dir() else []
        err["cloud_um"] = float(np.sqrt(np.mean([r[3] ** 2 for r in clouds]))) if clouds else float("nan")
        err["cloud_rigid_um"] = float(np.sqrt(np.mean([r[5] ** 2 for r in clouds]))) if clouds else float("nan")
        if clouds:
            err.update(object_frame_difference(args.scan, args.work / model / "scan", out))
        results[model] = (err, clouds)
        print(f"{model}: solved in {elapsed:.0f} s; report in {out.with_name('calibration.report.txt')}", flush=True)

    rows = [
        ("camera reprojection RMS, px", "camera_rms", "≤ 0.1"),
        ("projector reprojection RMS, px", "projector_rms", "≤ 0.15"),
        ("camera fx / fy error, px", ("camera_dfx", "camera_dfy"), ""),
        ("camera cx / cy error, px", ("camera_dcx", "camera_dcy"), ""),
        ("camera lens map error RMS / max, px", ("camera_map_rms", "camera_map_max"), ""),
        ("projector fx / fy error, px", ("projector_dfx", "projector_dfy"), ""),
        ("projector cx / cy error, px", ("projector_dcx", "projector_dcy"), ""),
        ("projector lens map error RMS / max, px", ("projector_map_rms", "projector_map_max"), ""),
        ("camera→projector rotation error, °", "rot_deg", ""),
        ("camera→projector translation error, mm", "t_mm", ""),
        ("turntable axis error, °", "axis_deg", "≤ 0.05"),
        ("turntable origin error, mm", "origin_mm", "≤ 0.1"),
        ("scan clouds, recovered vs true calibration, camera frame, RMS µm", "cloud_um", ""),
        ("the same after the best rigid motion per view, RMS µm", "cloud_rigid_um", ""),
        (
            "fused clouds, recovered vs true calibration, object frame, RMS / median µm",
            ("fused_um", "fused_median_um"),
            "≤ 20",
        ),
        (
            "fused cloud to the true surface, true / recovered calibration, RMS µm",
            ("truth_true_cal_um", "truth_recovered_cal_um"),
            "",
        ),
        ("fit time after decoding (noisy: shared CPU), s", "seconds", ""),
    ]
    models = list(results)
    print()
    print("| measured | " + " | ".join(models) + " | target |")
    print("|---|" + "---|" * len(models) + "---|")
    for label, key, target in rows:
        cells = []
        for m in models:
            err = results[m][0]
            if isinstance(key, str):
                cells.append(f"{err.get(key, float('nan')):.4g}")
            else:
                cells.append(" / ".join(f"{err.get(k, float('nan')):.4g}" for k in key))
        print(f"| {label} | " + " | ".join(cells) + f" | {target} |")
    for m in models:
        if results[m][1]:
            print(f"\n{m}: per view (points true / recovered, RMS µm, 99th percentile µm, RMS µm after a rigid fit):")
            for v, na, nb, rms, p99, rig in results[m][1]:
                print(f"  view {v:03d}: {na} / {nb}, {rms:.2f}, {p99:.2f}, {rig:.2f}")
    (args.work / "results.json").write_text(json.dumps({m: results[m][0] for m in models}, indent=2))
    # The README's figures are the default lens model's.
    out = Results("calibration", "make bench-calibration", TARGETS)
    for key, value in results[models[0]][0].items():
        if isinstance(value, (int, float)):
            out.figure(key, value)
    out.figure("model", models[0])
    return out.finish()


if __name__ == "__main__":
    sys.exit(main())
