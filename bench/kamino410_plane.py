"""Flatness of the kamino410 chessboard, triangulated from integer and sub-pixel codes.

    .venv/bin/python -m bench.kamino410_plane [--data DIR] [--no-evidence] [--virtual] [--speed]

Imports the real procam capture (``../shared/data/external/procam_calibration_kamino410``)
into a temporary session with ``p3d import``'s function, decodes its view with each
method of :mod:`pipeline.calibrate.colrow`, triangulates every decoded pixel inside the
board (the hull of the detected inner corners, where white - black > 40 like the source's
own measurement) with the imported calibration, fits a plane robustly and prints its RMS
in the capture's units (mm, presumably). SOURCE.md measured 3.3 with integer codes; the
issue's target is 1.

Also printed: the RMS about a quadric (what is left once the board's bow is allowed for)
and the RMS of the residual smoothed over 30 px, the part of the plane residual that no
decoder changes (it is the same with integer codes). Then, unless ``--no-evidence``, where
that bow comes from (:func:`evidence`): the projector-coordinate conventions judged by the
epipolar residual, triangulation by row, column or both, and the board's corners seen by
each device alone, by both through the calibration, and by the camera in all five white
images. It is the reference calibration's projector, not the board (``docs/calibration-decoding.md``).

The measurements are :mod:`pipeline.measure.board_plane` and
:mod:`pipeline.measure.board_evidence` (the tests check them too); this module prints them
and adds the virtual rig's errors and the decoder's speed.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from bench.results import Results, Target
from pipeline.calibrate.colrow import decode_colrow_files
from pipeline.geometry import undistort_normalized
from pipeline.importers.kamino410 import import_kamino410
from pipeline.measure.board_evidence import evidence
from pipeline.measure.board_plane import METHODS, measure
from pipeline.session import Session

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "external" / "procam_calibration_kamino410"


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

    root = capture_calibration_session(
        folder / "virtual",
        SimRigParams(camera_width=size[0], camera_height=size[1]),
        free_views=views,
        table_angles_deg=(),
    )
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
        out[name] = {
            "coverage": float(np.mean([e[0] for e in per_view])),
            "rms": float(np.sqrt(np.mean(both**2))),
            "bias_u": float(eu.mean()),
            "bias_v": float(ev.mean()),
            "rms_bright": float(np.sqrt(np.mean(both[~dk] ** 2))),
            "rms_dark": float(np.sqrt(np.mean(both[dk] ** 2))),
            "p999": float(np.percentile(np.abs(both), 99.9)),
        }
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
    parser.add_argument(
        "--virtual",
        action="store_true",
        help="Also render two virtual board views (about a minute) and print each method's error.",
    )
    parser.add_argument(
        "--speed",
        action="store_true",
        help="Also time decode_colrow on a synthetic 2048x1536 view and print its extra memory.",
    )
    parser.add_argument(
        "--no-evidence",
        action="store_true",
        help="Skip the conventions, corner and released-board checks of where the bow comes from.",
    )
    args = parser.parse_args(argv)
    if args.speed:
        r = speed()
        print(
            f"decode_colrow, 2048x1536, images in memory: {r['seconds']:.2f} s wall, "
            f"{r['cpu_seconds']:.2f} s CPU (best of 3), "
            f"peak memory +{r['extra_mb']:.0f} MB over the 42 images\n"
        )
    if args.virtual:
        with tempfile.TemporaryDirectory(prefix="p3d-colrow-") as tmp:
            errors = virtual_errors(Path(tmp))
        print("virtual rig, 2 free board poses, 1024x768: decoded minus true projector coordinate (px)")
        print(
            f"{'method':<10} {'coverage':>8} {'RMS':>7} {'bright':>7} {'dark':>7} {'99.9%':>7} {'bias u':>8} {'bias v':>8}"
        )
        for name, r in errors.items():
            print(
                f"{name:<10} {r['coverage']:>8.1%} {r['rms']:>7.3f} {r['rms_bright']:>7.3f} {r['rms_dark']:>7.3f} "
                f"{r['p999']:>7.3f} {r['bias_u']:>8.4f} {r['bias_v']:>8.4f}"
            )
        print()
    with tempfile.TemporaryDirectory(prefix="p3d-kamino-") as tmp:
        session = import_kamino410(args.data, Path(tmp) / "kamino410")
        results = measure(session)
        ev = None if args.no_evidence else evidence(session, args.data)
    print("kamino410 capture_0: plane through the board (inner-corner hull, white - black > 40), units of T")
    print(
        f"{'method':<10} {'decoded':>8} {'points':>8} {'plane RMS':>10} {'inliers':>8} {'all RMS':>8} "
        f"{'quadric':>8} {'bow 30px':>9} {'median Z':>9} {'decode s':>9}"
    )
    for name, r in results.items():
        print(
            f"{name:<10} {r['decoded']:>8.1%} {r['points']:>8d} {r['plane_rms']:>10.2f} {r['inliers']:>8.1%} "
            f"{r['all_rms']:>8.2f} {r['quadric_rms']:>8.2f} {r['smooth_rms']:>9.2f} {r['median_z']:>9.1f} "
            f"{r['decode_s']:>9.2f}"
        )
    print("target: plane RMS <= 1 (SOURCE.md: 3.3 with integer codes)")
    if ev is not None:
        print_evidence(ev)
    out = Results("kamino410", "python -m bench.kamino410_plane", [Target("edges_plane_rms", "<=", 1.0)])
    for name, r in results.items():
        for key in ("plane_rms", "quadric_rms", "smooth_rms", "median_z", "points"):
            out.figure(f"{name.replace(' ', '_')}_{key}", r[key])
    if ev is not None:
        out.figure("corners_out_of_plane", ev["corners_out_of_plane"])
    return out.finish()


def print_evidence(ev: dict) -> None:
    """The tables of :func:`evidence`."""
    print("\nprojector-coordinate conventions (edges decoding, board pixels): the epipolar residual and the")
    print("ray gap assume nothing about the scene; the plane RMS is shown only after them")
    print(
        f"{'XML projector px of code c':<28} {'epi |e| med':>11} {'epi mean':>9} {'epi RMS':>8} "
        f"{'gap med':>8} {'plane RMS':>10} {'median Z':>9}"
    )
    for name, r in ev["conventions"].items():
        print(
            f"{name:<28} {r['epi_median']:>11.2f} {r['epi_mean']:>+9.2f} {r['epi_rms']:>8.2f} {r['gap']:>8.2f} "
            f"{r['plane_rms']:>10.2f} {r['median_z']:>9.1f}"
        )
    print("(epipolar residual in projector code px; x 2 for the XML's px)")
    u = ev["using"]
    print(
        f"\ntriangulating with u and v (DLT) / v alone / u alone: plane RMS {u['both']['plane_rms']:.2f} / "
        f"{u['row']['plane_rms']:.2f} / {u['column']['plane_rms']:.2f}, bow 30px {u['both']['smooth_rms']:.2f} / "
        f"{u['row']['smooth_rms']:.2f} / {u['column']['smooth_rms']:.2f}"
    )
    print("\nthe 63 inner corners (camera: findChessboardCorners + cornerSubPix; projector: local homographies)")
    print(
        f"  flat 75-unit board, each device alone: camera {ev['camera_flat_px']:.3f} px, "
        f"projector {ev['projector_flat_px']:.3f} code px"
    )
    lens = ev["camera_flat_by_lens"]
    print(
        f"  camera alone with its lens undistorted / left out / reversed: {lens['undistort']:.3f} / "
        f"{lens['none']:.3f} / {lens['distort']:.3f} px"
    )
    print(
        f"  one board pose for both, the calibration's R, T: camera {ev['stereo_camera_px']:.3f} px, projector "
        f"{ev['stereo_projector_px']:.3f} code px; pooled {ev['stereo_rms_xml']:.3f} XML px (the XML's rms: 0.857)"
    )
    print(
        f"  of which along v (the depth direction): {ev['stereo_projector_v_rms']:.3f} code px RMS, correlation "
        f"with the triangulated corners' heights {ev['stereo_v_correlation']:+.2f}"
    )
    print(
        f"  corners triangulated, rigid fit to the flat grid: out of plane {ev['corners_out_of_plane']:.2f}, "
        f"in plane {ev['corners_in_plane']:.2f} units; median square {ev['square']:.2f}"
    )
    print(
        f"  a board with the dense triangulated heights would leave {ev['bowed_camera_px']:.3f} px "
        f"in the camera's flat fit (it leaves {ev['camera_flat_px']:.3f})"
    )
    p = ev["pnp"]
    print(
        f"  dense board against the camera's PnP plane: {p['offset']:+.2f} units behind it, "
        f"{p['angle_deg']:.2f} deg off, {p['scatter']:.2f} RMS about it"
    )
    if "released" in ev:
        r = ev["released"]
        print(
            f"  board released (calibrateCameraRO, {r['views']} white images): RMS {r['rms']:.3f} px, heights "
            f"about a plane {r['heights_rms']:.2f} units RMS "
            f"({r['heights'].min():+.2f} .. {r['heights'].max():+.2f}); "
            f"correlation with the triangulated corners' heights {r['correlation']:+.2f}"
        )
        print(
            f"  the same, had the board the triangulated corners' heights ({ev['corners_out_of_plane']:.2f} RMS): "
            f"recovered to {r['test_error']:.2f} units RMS, correlation {r['test_correlation']:+.2f}"
        )
    vp = ev["view_pose"]
    print(
        f"\nR, T from this view's corners alone ({vp['rotation_deg']:.2f} deg, {vp['translation']:.0f} units from "
        f"the XML's): epipolar RMS {ev['epi_rms']:.2f} -> {vp['epi_rms']:.2f} code px, plane RMS "
        f"{u['both']['plane_rms']:.2f} -> {vp['plane_rms']:.2f}"
    )


if __name__ == "__main__":
    sys.exit(main())
