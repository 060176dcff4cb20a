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
]
FLOORS = {"gray": 0.096, "2x3": 0.13}
SEQUENCES = [("gray", "skull_gray"), ("2x3", "skull_2x3"), ("3ps", "skull_3ps")]


def camera_pixels(points: np.ndarray, calibration) -> np.ndarray:
    """(n, 2) camera (x, y) of camera-frame points (n, 3) through the camera's lens model."""
    import cv2

    cam = calibration.camera
    q, _ = cv2.projectPoints(points.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K_array, cam.dist_array)
    return q.reshape(-1, 2)


def skull(data: Path, work: Path, results: Results) -> None:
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
        rows.append([f"ours, {name}", f"{len(pts):,}", f"{np.median(d):.3f} / {np.percentile(d, 90):.3f}",
                     str(FLOORS.get(name, "–")), f"{100 * np.mean(d < 0.5):.2f} %", f"{noise * 1000:.1f}",
                     f"{noise / ref_noise:.2f}", f"{seconds[name]:.1f}", ""])
    results.figure("authors_noise_mm", round(ref_noise, 5))
    g, p = clouds["gray"], clouds["2x3"]
    d = ray_distances(g, camera_pixels(g, calibration), p, np.rint(camera_pixels(p, calibration)))
    results.figure("gray_vs_2x3_median_mm", round(float(np.median(d)), 4))
    results.figure("gray_vs_2x3_p90_mm", round(float(np.percentile(d, 90)), 4))
    rows[1][-1] = f"vs 2x3 on the same rays: {np.median(d):.3f} / {np.percentile(d, 90):.3f} mm (floor 0.25)"
    table("SLStudio skull, one view, the authors' calibration (targets: NN median <= 0.08 mm for Gray and 2x3, "
          "noise <= 0.5 x the authors', coverage >= 99 %, Gray vs 2x3 <= 0.10 mm)",
          ["cloud", "points", "authors' point -> nearest ours, median / p90 mm", "floor mm", "within 0.5 mm",
           "noise µm (3 mm quadric)", "× authors'", "decode + cloud s", "per ray"], rows, results)


def board_poses(data: Path, results: Results) -> None:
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
    for k in range(1, 7):
        images = np.stack([np.asarray(cv2.imread(str(folder / f"calseq{k}" / f"frameSeq_{i:02d}.png"),
                                                 cv2.IMREAD_GRAYSCALE)) for i in range(codec.image_count)])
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
        for cal in (cal_ignored, cal_xml):
            pts, ok = triangulate_pixels(xx.astype(float), yy.astype(float), u[yy, xx].astype(float), cal)
            rms = plane_rms(pts[ok])
            cu = np.array([column_at(u, x, y) for x, y in corners])
            good = np.isfinite(cu)
            cp, cok = triangulate_pixels(corners[good, 0], corners[good, 1], cu[good], cal)
            grid = np.full((len(corners), 3), np.nan)
            grid[np.flatnonzero(good)[cok]] = cp[cok]
            board = grid.reshape(rws, cols, 3)
            steps = np.concatenate([np.linalg.norm(np.diff(board, axis=1), axis=2).ravel(),
                                    np.linalg.norm(np.diff(board, axis=0), axis=2).ravel()])
            steps = steps[np.isfinite(steps)]
            scale = (float(np.mean(steps)) / square - 1.0) * 100.0
            cells.append((rms, scale))
        tag = f"calseq{k}"
        results.figure(f"{tag}_found", True)
        results.figure(f"{tag}_plane_rms_um", round(cells[0][0] * 1000, 1))
        results.figure(f"{tag}_plane_rms_um_kp", round(cells[1][0] * 1000, 1))
        results.figure(f"{tag}_scale_error_pct", round(cells[0][1], 3))
        rows.append([tag, f"{detector} ({len(corners)})", f"{len(xx):,}",
                     f"{cells[0][0] * 1000:.0f} / {cells[1][0] * 1000:.0f}",
                     f"{cells[0][1]:+.2f} / {cells[1][1]:+.2f}", f"{np.nanmedian(u[yy, xx]):.0f}"])
    table("SLStudio calibration poses with the authors' calibration (kp ignored as SLStudio does / kp used): "
          "board found on the shading, plane RMS of the board's pixels, corner spacing against 10 mm",
          ["pose", "board (corners)", "pixels", "plane RMS µm", "scale error %", "median column"], rows, results)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=EXTERNAL / "slstudio_example")
    ap.add_argument("--work", type=Path, default=ROOT / "build" / "bench" / "real")
    ap.add_argument("--skip-poses", action="store_true", help="only the skull table")
    args = ap.parse_args(argv)
    if not (args.data / "skull_gray").is_dir():
        print(f"SLStudio example data not found: {args.data} (set P3D_EXTERNAL_DATA)", file=sys.stderr)
        return 2
    args.work.mkdir(parents=True, exist_ok=True)
    results = Results("real", "make bench-real", TARGETS)
    skull(args.data, args.work, results)
    if not args.skip_poses:
        board_poses(args.data, results)
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
