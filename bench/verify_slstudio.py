"""Flatness F on real data: SLStudio's six calibration-board poses measured as planes.

``python -m bench.verify_slstudio [--data ../shared/data/external/slstudio_example] [--min-shading 10]``

The data (``SOURCE.md`` beside it) is a 1688 × 1352 camera and a LightCrafter 4500 projector
(coded in a 1824 × 1140 space) with the authors' ``calibration.xml``. Each ``calseqN`` holds a
3-step phase shift of the projector columns (frames 00–02, 16 periods of 114 px), its
one-period cue (03–05), and the same for the rows (06–11, not used here). Per pose:

1. phase ``φ = atan2(√3 (I2 − I3), 2 I1 − I2 − I3)``, unwrapped with the cue as SLStudio does
   (``P = round((16 φ_cue − φ) / 2π)``, ``φ_abs = (φ + 2π P) / 16``), column ``up = φ_abs ·
   1824 / 2π`` (``pipeline.patterns.fringe_decode.column_map``, the ``fringe-cue`` set's unwrap);
   pixels whose ``shading`` (3 × the fringe amplitude) is at most ``--min-shading`` are
   dropped (SLStudio's own mask);
2. ``up`` resampled onto the undistorted pixel grid and each camera ray cut with the
   projector's column plane (SLStudio's ``Triangulator``), camera frame, mm;
3. ``pipeline.metrology.verify.verify_view`` with a plane artefact of the board's 140 × 100 mm
   (10 × 14 squares of 10 mm): RANSAC on the cloud's own noise, least squares, F after 0.3 %.

A printed paper board is no calibrated flat (the guideline's plane is a lapped, matte plate),
and its grey/white squares bias phase measurements by the albedo step, so the figure is what
this rig and board give, not a verdict; there is no target.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from bench.run import table

SCREEN_COLS = 1824
N_PHASES = 16


def read_calibration(path: Path) -> dict[str, np.ndarray]:
    """The authors' calibration.xml through the importer (``pipeline.importers.slstudio``), kp ignored
    as SLStudio's triangulation does: Kc, kc, Kp, Rp, Tp."""
    from pipeline.importers.slstudio import read_calibration_xml

    cal, _ = read_calibration_xml(path, "ignored")
    pose = cal.projector_from_camera
    return {
        "Kc": cal.camera.K_array,
        "kc": cal.camera.dist_array,
        "Kp": cal.projector.K_array,
        "Rp": pose.R_array,
        "Tp": pose.t_array,
    }


def _grey(path: Path) -> np.ndarray:
    """The image at ``path`` as (H, W) uint8."""
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileNotFoundError(f"{path}: cannot read the image")
    return image


def decode_columns(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Projector column ``up`` (H, W) float64 and SLStudio's shading (3 × the fringe amplitude) of a
    calseq folder: the ``fringe-cue`` unwrap of ``pipeline.patterns.fringe_decode`` (no 3 × 3 fit)."""
    from pipeline.decode.params import DecodeParams
    from pipeline.patterns.fringe_decode import column_map

    frames = np.stack([_grey(folder / f"frameSeq_{k:02d}.png") for k in range(6)])
    up, _, amp, _, _, _ = column_map(
        frames[0:3], frames[3:6], N_PHASES, float(SCREEN_COLS), DecodeParams(phase_min_contrast=1.0)
    )
    return np.nan_to_num(up.astype(np.float64)), 3.0 * amp.astype(np.float64)


def triangulate(up: np.ndarray, valid: np.ndarray, cal: dict[str, np.ndarray]) -> np.ndarray:
    """Camera-frame points (n, 3) mm: ``up`` remapped onto the undistorted grid, rays cut with column planes."""
    h, w = up.shape
    Kc, kc = cal["Kc"], cal["kc"].reshape(-1)
    mx, my = cv2.initUndistortRectifyMap(Kc, kc, None, Kc, (w, h), cv2.CV_32FC1)
    up_u = cv2.remap(up.astype(np.float32), mx, my, cv2.INTER_LINEAR)
    ok = cv2.remap(valid.astype(np.uint8), mx, my, cv2.INTER_NEAREST) > 0
    # A column-coordinate jump (a period boundary, the board's edge) must not be interpolated across.
    ok &= cv2.remap(valid.astype(np.uint8), mx, my, cv2.INTER_LINEAR) > 0
    v, u = np.nonzero(ok)
    col = up_u[v, u].astype(np.float64)
    rays = np.linalg.inv(Kc) @ np.vstack([u, v, np.ones_like(u)]).astype(np.float64)  # (3, n)
    Pp = cal["Kp"] @ np.hstack([cal["Rp"], cal["Tp"].reshape(3, 1)])
    plane = Pp[0][None, :] - col[:, None] * Pp[2][None, :]  # (n, 4): plane · [X, 1] = 0
    t = -plane[:, 3] / np.einsum("nk,kn->n", plane[:, :3], rays)
    return (rays * t).T


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # The shared third-party data, as the tests find it (tests/conftest.py): P3D_EXTERNAL_DATA or ../shared beside the clone.
    external = Path(
        os.environ.get("P3D_EXTERNAL_DATA", Path(__file__).resolve().parents[2] / "shared" / "data" / "external")
    )
    ap.add_argument("--data", type=Path, default=external / "slstudio_example")
    ap.add_argument("--min-shading", type=float, default=10.0)
    args = ap.parse_args(argv)

    from pipeline.metrology.artefact import PlaneArtefact
    from pipeline.metrology.params import VerifyParams
    from pipeline.metrology.verify import verify_view

    folder = args.data / "calibration"
    if not folder.is_dir():
        print(f"SLStudio example data not found: {folder}", file=sys.stderr)
        return 2
    cal = read_calibration(folder / "calibration.xml")
    board = PlaneArtefact(type="plane", length_mm=140.0, width_mm=100.0)
    rows = []
    for k in range(1, 7):
        t = time.perf_counter()
        up, shading = decode_columns(folder / f"calseq{k}")
        points = triangulate(up, shading > args.min_shading, cal)
        points = points[np.isfinite(points).all(axis=1) & (points[:, 2] > 0)]
        rec, _ = verify_view(points, board, VerifyParams(), f"calseq{k}")
        pl = rec["plane"]
        rows.append(
            [
                f"calseq{k}",
                f"{len(points):,}",
                f"{pl['points']:,}",
                str(pl["excluded"]),
                f"{pl['extent_mm'][0]:.0f} × {pl['extent_mm'][1]:.0f}",
                f"{np.mean(np.asarray(pl['point_mm'])[2]):.0f}",
                f"{pl['sigma_local_um']:.0f}",
                f"{pl['rms_um']:.0f}",
                f"{rec['F']['value_um']:.0f}",
                f"{time.perf_counter() - t:.1f}",
            ]
        )
    table(
        "SLStudio calibration board as a plane (real data; 3-step phase shift, the authors' calibration.xml)",
        [
            "pose",
            "points",
            "on the plane",
            "left out (0.3 %)",
            "extent mm",
            "z mm",
            "local σ µm",
            "RMS µm",
            "F µm",
            "s",
        ],
        rows,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
