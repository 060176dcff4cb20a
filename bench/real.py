"""Real captures: SLStudio's skull (Gray code, 2x3 and 3-step phase shift) against the authors'
own reconstruction, and its six calibration poses measured as boards.

``make bench-real`` (``python -m bench.real [--data DIR] [--work DIR]``)

The data (``SOURCE.md`` beside it; read in place) is one camera (1688 × 1352) and a
LightCrafter 4500 coded in a 1824 × 1140 space, with the authors' ``calibration.xml`` and their
edge-based cloud ``skull_gray/pointCloud.mat``. Each sequence is imported with
``p3d import --kind slstudio`` (the authors' calibration, projector distortion ignored as
SLStudio triangulates) and run through decode and cloud. Figures (``docs/real-data.md``):

- agreement: median distance from each of the authors' points to the nearest of ours (and
  p90); coverage: share of the authors' points within 0.5 mm of one of ours;
- noise: median over 3 mm patches of the RMS residual to a local quadric, ours on the patches
  the authors' cloud fills, against theirs;
- Gray against 2x3 on the same camera rays (2x3 interpolated between the pixels either side of
  each Gray edge).

Targets (issue 17): agreement ≤ 0.08 mm for Gray and 2x3, noise ≤ 0.5 × the authors',
coverage ≥ 99 %, Gray vs 2x3 ≤ 0.10 mm. Floors (plain numpy decodes, SOURCE.md): 0.096 mm
(Gray), 0.13 mm (2x3), 0.25 mm (Gray vs 2x3). The board table has no target: a printed board
is no calibrated flat; it says which poses a calibration could use and what the authors'
calibration makes of each (plane RMS, corner spacing against the 10 mm squares).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from bench.results import Results, Target
from bench.run import table

ROOT = Path(__file__).resolve().parent.parent
EXTERNAL = Path(os.environ.get("P3D_EXTERNAL_DATA", ROOT.parent / "shared" / "data" / "external"))

TARGETS = [
    Target("gray_nn_median_mm", "<=", 0.08),
    Target("phase2x3_nn_median_mm", "<=", 0.08),
    Target("gray_noise_ratio", "<=", 0.5),
    Target("phase2x3_noise_ratio", "<=", 0.5),
    Target("gray_coverage", ">=", 0.99),
    Target("phase2x3_coverage", ">=", 0.99),
    Target("gray_vs_2x3_median_mm", "<=", 0.10),
    # Item 3: our calibration of the six poses against the authors' (their RMS from calibration.xml).
    Target("calib_camera_rms_px", "<=", 0.282),
    Target("calib_projector_rms_px", "<=", 0.463),
    Target("calib_stereo_rms_px", "<=", 0.422),
    Target("poses_flatter_with_ours", ">=", 6),
    Target("poses_scale_better_with_ours", ">=", 6),
]
FLOORS = {"gray": 0.096, "2x3": 0.13}
SEQUENCES = [("gray", "skull_gray"), ("2x3", "skull_2x3"), ("3ps", "skull_3ps")]


def camera_pixels(points: np.ndarray, calibration) -> np.ndarray:
    """(n, 2) camera (x, y) of camera-frame points (n, 3) through the camera's lens model."""
    import cv2

    cam = calibration.camera
    q, _ = cv2.projectPoints(points.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K_array, cam.dist_array)
    return q.reshape(-1, 2)


def our_calibration(data: Path, work: Path, results: Results):
    """``p3d calibrate`` (``pipeline.calibrate.solve``) on the imported six poses: the Calibration,
    with its reprojection figures beside the authors' (calibration.xml: 0.282 / 0.463 / 0.422 px)."""
    from pipeline.calibrate.solve import solve
    from pipeline.importers.slstudio import import_slstudio

    dest = work / "calibration"
    if dest.exists():
        shutil.rmtree(dest)
    import_slstudio(data / "calibration", dest)
    t = time.perf_counter()
    result = solve(dest)
    seconds = time.perf_counter() - t
    used = [r for r in result.views if not r.left_out]
    left = [f"calseq{r.index + 1}: {r.left_out[0]}" for r in result.views if r.left_out]
    results.figure("calib_camera_rms_px", round(result.camera_only.rms, 4))
    results.figure("calib_projector_rms_px", round(result.projector_only.rms, 4))
    results.figure("calib_stereo_rms_px", round(result.stereo.rms, 4))
    results.figure("calib_views_used", len(used))
    # The same camera fit on the authors' five poses (calseq2 left out, as in calibration.xml).
    from pipeline.calibrate.camera import board_points, calibrate_device
    from pipeline.importers.slstudio import BOARD_INNER_CORNERS, BOARD_SQUARE_MM

    five = [r.corners for r in used if r.index != 1 and r.corners is not None]
    rms5 = float("nan")
    if len(five) == 5:
        obj = board_points(BOARD_INNER_CORNERS, BOARD_SQUARE_MM)
        rms5 = calibrate_device([obj] * 5, five, (1688, 1352)).rms
        results.figure("calib_camera_rms_authors_poses_px", round(rms5, 4))
    table(
        "p3d calibrate on SLStudio's six poses (fringe-cue-colrow; board on the mean of each pose's frames) "
        "against the authors' calibration.xml (target: reprojection no worse than theirs)",
        ["", "camera RMS px", "projector RMS px", "stereo RMS px", "views", "fc / fp px", "s"],
        [
            ["authors' calibration.xml", "0.2821", "0.463", "0.422", "5 (calseq2 unchecked)", "2195.1 / 2601.5", "–"],
            [
                "ours",
                f"{result.camera_only.rms:.4f} ({rms5:.4f} on the authors' five poses)",
                f"{result.projector_only.rms:.3f}",
                f"{result.stereo.rms:.3f}",
                f"{len(used)} (" + ("; ".join(left) or "all") + ")",
                f"{result.calibration.camera.K_array[0, 0]:.1f} / {result.calibration.projector.K_array[0, 0]:.1f}",
                f"{seconds:.0f}",
            ],
        ],
        results,
    )
    return result.calibration


def _pixel_keys(pixels: np.ndarray) -> np.ndarray:
    """(n,) int64 keys of the nearest whole camera pixel of each (x, y)."""
    q = np.rint(pixels).astype(np.int64)
    return q[:, 1] * 100_000 + q[:, 0]


def _rigid_transform(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) minimising |R a + t − b| over corresponding points (n, 3) (Kabsch)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return R, cb - R @ ca


def _apply(transform: tuple[np.ndarray, np.ndarray], points: np.ndarray) -> np.ndarray:
    R, t = transform
    return points @ R.T + t


def _rigid_fit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return _apply(_rigid_transform(a, b), a)


def skull(data: Path, work: Path, results: Results, ours=None) -> None:
    from pipeline import actions
    from pipeline.formats.ply import read_ply
    from pipeline.importers.slstudio import import_slstudio
    from pipeline.importers.slstudio_reference import (
        load_point_cloud_mat,
        nearest_distances,
        quadric_noise,
        ray_distances,
    )
    from pipeline.session import Session

    ref, _ = load_point_cloud_mat(data / "skull_gray" / "pointCloud.mat")
    ref_noise, patches = quadric_noise(ref)
    clouds, seconds = {}, {}
    for name, folder in SEQUENCES:
        dest = work / folder
        if dest.exists():
            shutil.rmtree(dest)
        import_slstudio(data / folder, dest)
        t = time.perf_counter()
        actions.run(dest, ["decode", "cloud"])
        seconds[name] = time.perf_counter() - t
        clouds[name] = read_ply(Session(dest).stage_dir("cloud") / "view-000.ply")["points"]
    calibration = Session(work / "skull_gray").calibration

    rows = [["authors' pointCloud.mat", f"{len(ref):,}", "–", "–", "–", f"{ref_noise * 1000:.1f}", "1", "–", "–"]]
    for name, _ in SEQUENCES:
        pts = clouds[name]
        d = nearest_distances(ref, pts)
        noise, _ = quadric_noise(pts, centres=patches)
        key = {"2x3": "phase2x3", "3ps": "phase3ps"}.get(name, name)
        results.figure(f"{key}_points", int(len(pts)))
        results.figure(f"{key}_nn_median_mm", round(float(np.median(d)), 4))
        results.figure(f"{key}_nn_p90_mm", round(float(np.percentile(d, 90)), 4))
        results.figure(f"{key}_coverage", round(float(np.mean(d < 0.5)), 4))
        results.figure(f"{key}_noise_mm", round(noise, 5))
        results.figure(f"{key}_noise_ratio", round(noise / ref_noise, 3))
        results.figure(f"{key}_seconds", round(seconds[name], 1))
        rows.append(
            [
                f"ours, {name}",
                f"{len(pts):,}",
                f"{np.median(d):.3f} / {np.percentile(d, 90):.3f}",
                str(FLOORS.get(name, "–")),
                f"{100 * np.mean(d < 0.5):.2f} %",
                f"{noise * 1000:.1f}",
                f"{noise / ref_noise:.2f}",
                f"{seconds[name]:.1f}",
                "",
            ]
        )
    results.figure("authors_noise_mm", round(ref_noise, 5))
    g, p = clouds["gray"], clouds["2x3"]
    d = ray_distances(g, camera_pixels(g, calibration), p, np.rint(camera_pixels(p, calibration)))
    results.figure("gray_vs_2x3_median_mm", round(float(np.median(d)), 4))
    results.figure("gray_vs_2x3_p90_mm", round(float(np.percentile(d, 90)), 4))
    rows[1][-1] = f"vs 2x3 on the same rays: {np.median(d):.3f} / {np.percentile(d, 90):.3f} mm (floor 0.25)"
    if ours is not None:  # the 2x3 cloud again, with our calibration
        from pipeline.cloud.build import build_cloud
        from pipeline.decode.observations import Observations

        session = Session(work / "skull_2x3")
        obs = Observations.load(session.stage_dir("decode") / "view-000.npz")
        mine = build_cloud(obs.x, obs.y, obs.column, obs.quality, obs.white, ours, grid_column=obs.grid_column())
        # Our camera frame is not the authors' (another principal point tilts the axis): compare the
        # same pixels' ranges (frame-free), and the points after the rigid fit between the two frames.
        key_a = _pixel_keys(camera_pixels(mine.points, ours))
        key_b = _pixel_keys(camera_pixels(p, calibration))
        _, ia, ib = np.intersect1d(key_a, key_b, return_indices=True)
        a, b = mine.points[ia], p[ib]
        d_range = np.abs(np.linalg.norm(a, axis=1) - np.linalg.norm(b, axis=1))
        moved = _rigid_fit(a, b)
        d_shape = np.linalg.norm(moved - b, axis=1)
        d_ours = nearest_distances(ref, _apply(_rigid_transform(a, b), mine.points))
        results.figure("skull_ours_vs_authors_cal_range_median_mm", round(float(np.median(d_range)), 4))
        results.figure("skull_ours_vs_authors_cal_rigid_median_mm", round(float(np.median(d_shape)), 4))
        results.figure("phase2x3_ours_nn_median_mm", round(float(np.median(d_ours)), 4))
        rows.append(
            [
                "ours, 2x3, our calibration (rigidly fitted to the authors' frame)",
                f"{len(mine.points):,}",
                f"{np.median(d_ours):.3f} / {np.percentile(d_ours, 90):.3f}",
                "–",
                f"{100 * np.mean(d_ours < 0.5):.2f} %",
                "–",
                "–",
                "–",
                f"vs the authors' calibration, per pixel: range {np.median(d_range):.3f}, after the rigid fit "
                f"{np.median(d_shape):.3f} mm median (SOURCE.md's re-calibration: 0.71-1.06 mm)",
            ]
        )
    table(
        "SLStudio skull, one view, the authors' calibration (targets: NN median <= 0.08 mm for Gray and 2x3, "
        "noise <= 0.5 x the authors', coverage >= 99 %, Gray vs 2x3 <= 0.10 mm)",
        [
            "cloud",
            "points",
            "authors' point -> nearest ours, median / p90 mm",
            "floor mm",
            "within 0.5 mm",
            "noise µm (3 mm quadric)",
            "× authors'",
            "decode + cloud s",
            "per ray",
        ],
        rows,
        results,
    )


def board_poses(data: Path, results: Results, ours=None) -> None:
    import cv2

    from pipeline.cloud.pixels import triangulate_pixels
    from pipeline.importers.slstudio import (
        BOARD_INNER_CORNERS,
        BOARD_SQUARE_MM,
        CALIBRATION_CODEC,
        read_calibration_xml,
    )
    from pipeline.importers.slstudio_reference import board_corners, column_at, plane_rms
    from pipeline.patterns.fringe_cue_colrow import FringeCueColRow, FringeCueColRowParams

    folder = data / "calibration"
    cal_ignored, (pw, ph) = read_calibration_xml(folder / "calibration.xml", "ignored")
    cal_xml, _ = read_calibration_xml(folder / "calibration.xml", "xml")
    codec = FringeCueColRow(FringeCueColRowParams.model_validate(CALIBRATION_CODEC[2]), pw, ph)
    cols, rws = BOARD_INNER_CORNERS
    square = BOARD_SQUARE_MM
    rows = []
    flatter = better_scale = 0
    for k in range(1, 7):
        images = np.stack(
            [
                np.asarray(cv2.imread(str(folder / f"calseq{k}" / f"frameSeq_{i:02d}.png"), cv2.IMREAD_GRAYSCALE))
                for i in range(codec.image_count)
            ]
        )
        u, _, shading, _ = codec.decode_uv(images)
        corners, detector = board_corners(shading, (cols, rws))
        if corners is None:
            rows.append([f"calseq{k}", "not found", "–", "–", "–", "–"])
            results.figure(f"calseq{k}_found", False)
            continue
        mask = np.zeros(u.shape, np.uint8)
        cv2.fillConvexPoly(mask, cv2.convexHull(corners.astype(np.float32)).astype(np.int32), 1)
        yy, xx = np.nonzero((mask > 0) & np.isfinite(u))
        cells = []
        for cal in (cal_ignored, cal_xml) + ((ours,) if ours is not None else ()):
            pts, ok = triangulate_pixels(xx.astype(float), yy.astype(float), u[yy, xx].astype(float), cal)
            rms = plane_rms(pts[ok])
            cu = np.array([column_at(u, x, y) for x, y in corners])
            good = np.isfinite(cu)
            cp, cok = triangulate_pixels(corners[good, 0], corners[good, 1], cu[good], cal)
            grid = np.full((len(corners), 3), np.nan)
            grid[np.flatnonzero(good)[cok]] = cp[cok]
            board = grid.reshape(rws, cols, 3)
            steps = np.concatenate(
                [
                    np.linalg.norm(np.diff(board, axis=1), axis=2).ravel(),
                    np.linalg.norm(np.diff(board, axis=0), axis=2).ravel(),
                ]
            )
            steps = steps[np.isfinite(steps)]
            scale = (float(np.mean(steps)) / square - 1.0) * 100.0
            cells.append((rms, scale))
        tag = f"calseq{k}"
        results.figure(f"{tag}_found", True)
        results.figure(f"{tag}_plane_rms_um", round(cells[0][0] * 1000, 1))
        results.figure(f"{tag}_plane_rms_um_kp", round(cells[1][0] * 1000, 1))
        results.figure(f"{tag}_scale_error_pct", round(cells[0][1], 3))
        if ours is not None:
            flatter += cells[2][0] < cells[0][0]
            better_scale += abs(cells[2][1]) < abs(cells[0][1])
            results.figure(f"{tag}_plane_rms_um_ours", round(cells[2][0] * 1000, 1))
            results.figure(f"{tag}_scale_error_pct_ours", round(cells[2][1], 3))
        rows.append(
            [
                tag,
                f"{detector} ({len(corners)})",
                f"{len(xx):,}",
                " / ".join(f"{c[0] * 1000:.0f}" for c in cells),
                " / ".join(f"{c[1]:+.2f}" for c in cells),
                f"{np.nanmedian(u[yy, xx]):.0f}",
            ]
        )
    if ours is not None:
        results.figure("poses_flatter_with_ours", flatter)
        results.figure("poses_scale_better_with_ours", better_scale)
    table(
        "SLStudio calibration poses with the authors' calibration (kp ignored as SLStudio does / kp used"
        + (" / ours" if ours is not None else "")
        + "): "
        "board found on the shading, plane RMS of the board's pixels, corner spacing against 10 mm",
        ["pose", "board (corners)", "pixels", "plane RMS µm", "scale error %", "median column"],
        rows,
        results,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=EXTERNAL / "slstudio_example")
    ap.add_argument("--work", type=Path, default=ROOT / "build" / "bench" / "real")
    ap.add_argument("--skip-poses", action="store_true", help="only the skull table")
    ap.add_argument("--skip-calibration", action="store_true", help="without p3d calibrate on the poses")
    args = ap.parse_args(argv)
    if not (args.data / "skull_gray").is_dir():
        print(f"SLStudio example data not found: {args.data} (set P3D_EXTERNAL_DATA)", file=sys.stderr)
        return 2
    args.work.mkdir(parents=True, exist_ok=True)
    results = Results("real", "make bench-real", TARGETS)
    ours = None if args.skip_calibration else our_calibration(args.data, args.work, results)
    skull(args.data, args.work, results, ours)
    if not args.skip_poses:
        board_poses(args.data, results, ours)
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
