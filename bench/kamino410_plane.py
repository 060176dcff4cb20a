"""Flatness of the kamino410 chessboard, triangulated from integer and sub-pixel codes.

    .venv/bin/python -m bench.kamino410_plane [--data DIR]

Imports the real procam capture (``../shared/data/external/procam_calibration_kamino410``)
into a temporary session with ``p3d import``'s function, decodes its view with each
method of :mod:`pipeline.calibrate.colrow`, triangulates every decoded pixel inside the
board (the hull of the detected inner corners, where white - black > 40 like the source's
own measurement) with the imported calibration, fits a plane robustly and prints its RMS
in the capture's units (mm, presumably). SOURCE.md measured 3.3 with integer codes; the
issue's target is 1.

Also printed: the RMS about a quadric (what is left once the board's bow is allowed for)
and the RMS of the residual smoothed over 30 px, the part of the plane residual that no
decoder changes (it is the same with integer codes: the calibration or the paper).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.calibrate.colrow import ColrowDecoding, decode_colrow_files
from pipeline.geometry import undistort_normalized
from pipeline.importers.kamino410 import import_kamino410
from pipeline.session import Calibration, Session

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "external" / "procam_calibration_kamino410"
#: Lit pixels only, as SOURCE.md measured (and the tool's own default black threshold).
BOARD_CONTRAST = 40.0


@dataclass
class PlaneFit:
    """A robust plane through points: RMS (units) over the inliers, their share, and the plane."""

    rms: float
    inliers: float
    centre: np.ndarray  # (3,)
    normal: np.ndarray  # (3,) unit
    residual: np.ndarray  # (n,) signed distance of every point, units


def triangulate(u: np.ndarray, v: np.ndarray, x: np.ndarray, y: np.ndarray, calib: Calibration) -> np.ndarray:
    """Linear (DLT) triangulation of camera pixels with their projector coordinates.

    x, y : (n,) camera pixels; u, v : (n,) projector pixels (OpenCV centres).
    Both are undistorted to normalised coordinates first (pipeline.geometry's Newton inverse
    of the Brown model). Returns (n, 3) float64, camera frame, the calibration's units.
    """
    cam, pro = calib.camera, calib.projector
    xc, yc = undistort_normalized(x.astype(np.float64), y.astype(np.float64), cam.K_array, cam.dist_array, 10)
    xp, yp = undistort_normalized(u.astype(np.float64), v.astype(np.float64), pro.K_array, pro.dist_array, 10)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([calib.projector_from_camera.R_array, calib.projector_from_camera.t_array[:, None]])
    X = cv2.triangulatePoints(P1, P2, np.stack([xc, yc]), np.stack([xp, yp]))
    return (X[:3] / X[3]).T


def fit_plane(points: np.ndarray, k: float = 3.0, rounds: int = 6) -> PlaneFit:
    """Least-squares plane (SVD), refitted to the points within ``k`` robust sigmas (MAD).

    points : (n, 3). Returns :class:`PlaneFit`.
    """
    keep = np.ones(len(points), bool)
    for _ in range(rounds):
        centre = points[keep].mean(axis=0)
        normal = np.linalg.svd(points[keep] - centre, full_matrices=False)[2][2]
        r = (points - centre) @ normal
        sigma = 1.4826 * np.median(np.abs(r[keep] - np.median(r[keep])))
        keep = np.abs(r) <= k * sigma
    return PlaneFit(float(np.sqrt(np.mean(r[keep] ** 2))), float(keep.mean()), centre, normal, r)


def quadric_rms(points: np.ndarray, plane: PlaneFit) -> float:
    """RMS about a quadric height field over the plane (the plane's inliers, least squares)."""
    basis = np.linalg.svd(points - plane.centre, full_matrices=False)[2]
    a, b, h = ((points - plane.centre) @ basis.T).T
    A = np.stack([np.ones_like(a), a, b, a * a, a * b, b * b], axis=1)
    keep = np.abs(plane.residual) <= 3.0 * np.sqrt(np.mean(plane.residual ** 2))
    coef = np.linalg.lstsq(A[keep], h[keep], rcond=None)[0]
    return float(np.sqrt(np.mean((h[keep] - A[keep] @ coef) ** 2)))


def board_region(white: np.ndarray, inner_corners: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: inside the convex hull of the chessboard's inner corners in the white image."""
    found, corners = cv2.findChessboardCorners(np.clip(white, 0, 255).astype(np.uint8), tuple(inner_corners))
    if not found:
        raise RuntimeError("chessboard not found in the white image")
    hull = cv2.convexHull(corners.reshape(-1, 2)).astype(np.int32)
    region = np.zeros(white.shape, np.uint8)
    cv2.fillConvexPoly(region, hull, 1)
    return region.astype(bool)


def board_points(decoding: ColrowDecoding, black: np.ndarray, region: np.ndarray, calib: Calibration):
    """Triangulated board pixels: (n, 3) points and (n, 2) camera pixels (x, y)."""
    select = decoding.mask & region & (decoding.white - black > BOARD_CONTRAST)
    y, x = np.nonzero(select)
    return triangulate(decoding.u[y, x], decoding.v[y, x], x, y, calib), np.stack([x, y], axis=1)


def smooth_rms(pixels: np.ndarray, residual: np.ndarray, shape: tuple[int, int], sigma: float = 30.0) -> float:
    """RMS of the residual image smoothed with a Gaussian of ``sigma`` px (masked average)."""
    img, weight = np.zeros(shape), np.zeros(shape)
    img[pixels[:, 1], pixels[:, 0]] = residual
    weight[pixels[:, 1], pixels[:, 0]] = 1.0
    smooth = cv2.GaussianBlur(img, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(weight, (0, 0), sigma), 1e-9)
    return float(np.sqrt(np.mean(smooth[pixels[:, 1], pixels[:, 0]] ** 2)))


METHODS = {"integer": dict(subpixel=False), "edges": dict(subpixel=True, method="edges"),
           "edges 2+2": dict(subpixel=True, method="edges", edges_per_side=2),
           "plane 7x7": dict(subpixel=True, method="plane", plane_radius=3)}


def measure(session_root: Path, methods: dict[str, dict] = METHODS, view: int = 0) -> dict[str, dict]:
    """Per decoding method: plane RMS and the rest, for one view of an imported session."""
    session = Session(session_root)
    calib, board = session.calibration, session.manifest.board
    paths = session.image_paths(view)
    black = cv2.imread(str(paths[1]), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    out, region = {}, None
    for name, kw in methods.items():
        t0 = time.perf_counter()
        d = decode_colrow_files(paths, (session.manifest.projector.width, session.manifest.projector.height), **kw)
        seconds = time.perf_counter() - t0
        if region is None:
            region = board_region(d.white, board.inner_corners)
        points, pixels = board_points(d, black, region, calib)
        plane = fit_plane(points)
        out[name] = {"points": len(points), "plane_rms": plane.rms, "inliers": plane.inliers,
                     "all_rms": float(np.sqrt(np.mean(plane.residual ** 2))),
                     "quadric_rms": quadric_rms(points, plane),
                     "smooth_rms": smooth_rms(pixels, plane.residual, d.mask.shape),
                     "median_z": float(np.median(points[:, 2])), "decode_s": seconds,
                     "decoded": float(d.mask.mean())}
    return out


def virtual_errors(folder: Path, views: int = 2, size: tuple[int, int] = (1024, 768)) -> dict[str, dict]:
    """Per method: RMS error of u, v against the truth on a rendered calibration session.

    Renders ``views`` free board poses with the virtual rig (``capture.sim.calibration_session``)
    into ``folder``; the true (u, v) of a pixel is where its camera ray meets the true board
    plane, projected into the true projector. Only pixels on the printed squares (3 mm inside
    their outline) count; "dark" are those whose white level is under half the 90th percentile.
    """
    from capture.sim.calibration_session import capture_calibration_session, load_calibration_truth
    from capture.sim.params import SimRigParams
    from pipeline.geometry import project

    root = capture_calibration_session(folder / "virtual", SimRigParams(camera_width=size[0], camera_height=size[1]),
                                       free_views=views, table_angles_deg=())
    truth, session = load_calibration_truth(root), Session(root)
    cal, (w, h) = truth.calibration, size
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    xn, yn = undistort_normalized(x.ravel(), y.ravel(), cal.camera.K_array, cal.camera.dist_array, 10)
    rays = np.stack([xn, yn, np.ones_like(xn)], axis=1)
    pose = cal.projector_from_camera
    errors: dict[str, list] = {name: [] for name in METHODS}
    x0, x1, y0, y1 = truth.board.printed
    for i, view in enumerate(truth.views):
        normal = view.R[:, 2]
        X = rays * ((normal @ view.t) / (rays @ normal))[:, None]
        Xb = (X - view.t) @ view.R
        on_board = ((Xb[:, 0] > x0 + 3) & (Xb[:, 0] < x1 - 3) & (Xb[:, 1] > y0 + 3) & (Xb[:, 1] < y1 - 3)).reshape(h, w)
        uv = project(X @ pose.R_array.T + pose.t_array, cal.projector.K_array, cal.projector.dist_array)
        ut, vt = uv[:, 0].reshape(h, w), uv[:, 1].reshape(h, w)
        for name, kw in METHODS.items():
            d = decode_colrow_files(session.image_paths(i), (cal.projector.width, cal.projector.height), **kw)
            m = d.mask & on_board
            dark = d.white[m] < 0.5 * np.percentile(d.white[m], 90)
            errors[name].append((m.sum() / on_board.sum(), d.u[m] - ut[m], d.v[m] - vt[m], dark))
    out = {}
    for name, per_view in errors.items():
        eu = np.concatenate([e[1] for e in per_view])
        ev = np.concatenate([e[2] for e in per_view])
        dark = np.concatenate([e[3] for e in per_view])
        both = np.r_[eu, ev]
        dk = np.r_[dark, dark]
        out[name] = {"coverage": float(np.mean([e[0] for e in per_view])),
                     "rms": float(np.sqrt(np.mean(both ** 2))), "bias_u": float(eu.mean()), "bias_v": float(ev.mean()),
                     "rms_bright": float(np.sqrt(np.mean(both[~dk] ** 2))),
                     "rms_dark": float(np.sqrt(np.mean(both[dk] ** 2))),
                     "p999": float(np.percentile(np.abs(both), 99.9))}
    return out


def speed(size: tuple[int, int] = (2048, 1536), repeats: int = 3) -> dict[str, float]:
    """Seconds and extra memory (MB, peak RSS growth) of decode_colrow on one full-size view.

    The 42 images are straight stripes (u = 20 + 0.38 x, v = 10 + 0.45 y) blurred by 1 px,
    enough for every pixel to decode; they are made in memory, so no PNG reading is timed.
    """
    import resource

    from pipeline.calibrate.colrow import decode_colrow

    w, h = size
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    images = []

    def shoot(lit):
        return np.clip(cv2.GaussianBlur(lit, (0, 0), 1.0) * 180 + 20, 0, 255).astype(np.uint8)

    images += [shoot(np.ones((h, w), np.float32)), shoot(np.zeros((h, w), np.float32))]
    for coord in (20 + 0.38 * x + 0.02 * y, 10 + 0.45 * y - 0.01 * x):
        code = np.floor(coord + 0.5).astype(np.int32)
        gray = code ^ (code >> 1)
        bits = [((gray >> (9 - i)) & 1).astype(np.float32) for i in range(10)]
        images += [shoot(b) for b in bits] + [shoot(1 - b) for b in bits]
    del x, y
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        decode_colrow(images, (800, 600))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    # CPU time as well: on a shared machine the wall time mostly measures the neighbours.
    return {"seconds": min(times), "cpu_seconds": min(cpu), "extra_mb": after - before}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DATA, help="The kamino410 capture folder.")
    parser.add_argument("--virtual", action="store_true",
                        help="Also render two virtual board views (about a minute) and print each method's error.")
    parser.add_argument("--speed", action="store_true",
                        help="Also time decode_colrow on a synthetic 2048x1536 view and print its extra memory.")
    args = parser.parse_args(argv)
    if args.speed:
        r = speed()
        print(f"decode_colrow, 2048x1536, images in memory: {r['seconds']:.2f} s wall, "
              f"{r['cpu_seconds']:.2f} s CPU (best of 3), "
              f"peak memory +{r['extra_mb']:.0f} MB over the 42 images\n")
    if args.virtual:
        with tempfile.TemporaryDirectory(prefix="p3d-colrow-") as tmp:
            errors = virtual_errors(Path(tmp))
        print("virtual rig, 2 free board poses, 1024x768: decoded minus true projector coordinate (px)")
        print(f"{'method':<10} {'coverage':>8} {'RMS':>7} {'bright':>7} {'dark':>7} {'99.9%':>7} {'bias u':>8} {'bias v':>8}")
        for name, r in errors.items():
            print(f"{name:<10} {r['coverage']:>8.1%} {r['rms']:>7.3f} {r['rms_bright']:>7.3f} {r['rms_dark']:>7.3f} "
                  f"{r['p999']:>7.3f} {r['bias_u']:>8.4f} {r['bias_v']:>8.4f}")
        print()
    with tempfile.TemporaryDirectory(prefix="p3d-kamino-") as tmp:
        session = import_kamino410(args.data, Path(tmp) / "kamino410")
        results = measure(session)
    print("kamino410 capture_0: plane through the board (inner-corner hull, white - black > 40), units of T")
    print(f"{'method':<10} {'decoded':>8} {'points':>8} {'plane RMS':>10} {'inliers':>8} {'all RMS':>8} "
          f"{'quadric':>8} {'bow 30px':>9} {'median Z':>9} {'decode s':>9}")
    for name, r in results.items():
        print(f"{name:<10} {r['decoded']:>8.1%} {r['points']:>8d} {r['plane_rms']:>10.2f} {r['inliers']:>8.1%} "
              f"{r['all_rms']:>8.2f} {r['quadric_rms']:>8.2f} {r['smooth_rms']:>9.2f} {r['median_z']:>9.1f} "
              f"{r['decode_s']:>9.2f}")
    print("target: plane RMS <= 1 (SOURCE.md: 3.3 with integer codes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
