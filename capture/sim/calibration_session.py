"""Render a calibration session with the virtual rig: a printed chessboard in many poses.

The board is a flat card (white margin around 12 × 9 squares, 11 × 8 inner corners) with
albedo 0.1 on the black squares and 0.9 on the white. Two kinds of view:

- **free** poses: the board held in front of the rig at 430–650 mm, tilted up to 40°,
  placed over the whole camera field (``view.json`` has no ``angle_deg``);
- **table** poses: the board standing upright on the turntable, fixed the same way in each
  view, the table turned to a few angles (``angle_deg`` = the reported angle); the table-top
  disc is drawn and lit, and the board's shadow falls on it.

Each view holds the 42 images of pattern set ``gray-colrow-inv`` (white, black, 10 column
Gray code bits, the same inverted, 10 row bits, inverted), rendered with the physics of the
scan renderer (``capture.sim.render``): ``supersample``² rays per pixel through the Brown
model, projector pixels as boxes blurred by depth-dependent defocus, the DLP's black level,
ambient light, cos⁴ vignetting, the camera PSF, shot and read noise, 8 bits. The scene is two
planes, so the rays are intersected analytically (no Embree). The chessboard's albedo is
integrated over each sub-sample's footprint exactly (a box filter of the square wave), so the
corners carry no aliasing bias.

Truth goes beside the session (``<session>.truth/truth.json``): the true calibration, the
board, and each view's true ``camera_from_board`` pose and true angle.

This module writes the session and its truth and reads the truth back; the board is
``capture.sim.board``, its poses ``capture.sim.board_poses``, its images
``capture.sim.board_render``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from capture.session_writer import SessionWriter, has_views
from capture.sim.board import BoardSpec, BoardView
from capture.sim.board_poses import free_poses, table_poses
from capture.sim.board_render import pattern_tables, pixel_grid, render_board_view, sigma_max
from capture.sim.params import SimRigParams
from capture.sim.rig import default_rig_calibration
from capture.sim.truth import truth_dir
from pipeline.cache import write_json_atomic
from pipeline.calibrate.colrow import PATTERN_SET
from pipeline.errors import SessionError
from pipeline.session import Calibration

TRUTH_FORMAT = "p3d-sim-calibration-truth/1"
RIG_NAME = "p3d virtual rig (capture.sim), calibration session with a printed chessboard"


# --- session -------------------------------------------------------------------------------
def capture_calibration_session(
    session_path: Path,
    params: SimRigParams | None = None,
    board: BoardSpec = BoardSpec(),  # noqa: B008  (frozen)
    free_views: int = 14,
    table_angles_deg: tuple[float, ...] = (-40, -20, 0, 20, 40),
    progress: Callable[[int, int], None] | None = None,
    views: list[BoardView] | None = None,
    max_tilt_deg: float = 40.0,
    pose_stream: int = 11,
    first_noise_index: int = 0,
) -> Path:
    """Render and write a calibration session and its truth in ``<session>.truth/truth.json``.

    params : the rig (sizes, optics, noise, seed); board : the chessboard; free_views : number
    of hand-held poses; table_angles_deg : nominal turntable angles of the board-on-table views
    (views 000… are the free ones, then the table ones). views : explicit poses instead (tests
    use this to make bad sessions). max_tilt_deg : largest tilt of the free poses.
    pose_stream, first_noise_index : random streams of the poses and of view i's sensor noise
    (``first_noise_index + i``), so that views rendered apart can be merged into one session
    exactly as if rendered together. Returns the session folder.
    """
    params = params or SimRigParams(camera_width=512, camera_height=384)
    session_path = Path(session_path)
    if has_views(session_path):
        raise SessionError("already holds views; capture into a new session folder", session_path / "views")
    calib = default_rig_calibration(params.camera_size, params.projector_size)
    rng = np.random.default_rng([params.seed, pose_stream])
    if views is None:
        views = free_poses(calib, board, free_views, rng, max_tilt_deg) + table_poses(
            calib, board, list(table_angles_deg), rng, params.angle_jitter_deg, params.reported_angle_step_deg
        )
    writer = SessionWriter(
        session_path,
        calib,
        RIG_NAME,
        pattern_set=PATTERN_SET,
        kind="calibration",
        rig_extra={"simulated": True, "supersample": params.supersample},
        manifest_extra={"board": board.manifest()},
    ).create()
    write_json_atomic(
        truth_dir(session_path) / "truth.json",
        {
            "format": TRUTH_FORMAT,
            "params": params.model_dump(mode="json"),
            "calibration": calib.model_dump(mode="json"),
            "board": {"inner_corners": list(board.inner), "square_mm": board.square_mm, "margin_mm": board.margin_mm},
            "views": [
                {
                    "kind": v.kind,
                    "R": v.R.tolist(),
                    "t": v.t.tolist(),
                    "true_angle_deg": v.true_angle_deg,
                    "reported_angle_deg": v.reported_angle_deg,
                }
                for v in views
            ],
        },
    )
    tables = pattern_tables(calib, params, sigma_max(calib, params, board, views))
    grid = pixel_grid(calib)
    for i, v in enumerate(views):
        images = render_board_view(
            calib, params, board, v, tables, grid, np.random.default_rng([params.seed, 12, first_noise_index + i])
        )
        writer.write_view(i, images, v.reported_angle_deg)
        if progress is not None:
            progress(i, len(views))
    return session_path


@dataclass
class CalibrationTruth:
    """What :func:`load_calibration_truth` returns."""

    calibration: Calibration
    board: BoardSpec
    views: list[BoardView]
    params: SimRigParams


def load_calibration_truth(session_path: Path | str) -> CalibrationTruth:
    """Read ``<session>.truth/truth.json`` of a rendered calibration session."""
    path = truth_dir(session_path) / "truth.json"
    if not path.is_file():
        raise SessionError("truth.json is missing (not a simulated calibration session?)", path)
    data = json.loads(path.read_text(encoding="utf-8"))
    if data.get("format") != TRUTH_FORMAT:
        raise SessionError(f"format is {data.get('format')!r}, expected {TRUTH_FORMAT!r}", path, "format")
    b = data["board"]
    return CalibrationTruth(
        calibration=Calibration.model_validate(data["calibration"]),
        board=BoardSpec(tuple(b["inner_corners"]), b["square_mm"], b["margin_mm"]),
        views=[
            BoardView(v["kind"], np.asarray(v["R"]), np.asarray(v["t"]), v["true_angle_deg"], v["reported_angle_deg"])
            for v in data["views"]
        ],
        params=SimRigParams.model_validate(data["params"]),
    )


def merge_sessions(session_path: Path | str, other: Path | str) -> Path:
    """Move the views of calibration session ``other`` (same rig) to the end of ``session_path``.

    Views are renumbered after the last one; each is renamed into place whole, its view.json
    index rewritten first. The truth's views are appended likewise; ``other`` and its truth are
    removed. Render ``other`` with ``first_noise_index`` = the view count of ``session_path``
    to get what one render of all the views would give.
    """
    import os
    import shutil

    from pipeline.session import Session

    session_path, other = Path(session_path), Path(other)
    a, b = load_calibration_truth(session_path), load_calibration_truth(other)
    if a.calibration != b.calibration or a.board != b.board:
        raise SessionError("was rendered with another rig or board", other)
    start = len(Session(session_path).view_indices())
    moved = Session(other).view_indices()
    for k in moved:
        src = Session(other).view_dir(k)
        vj = json.loads((src / "view.json").read_text(encoding="utf-8"))
        vj["index"] = start + k
        write_json_atomic(src / "view.json", vj)
        os.rename(src, Session(session_path).view_dir(start + k))
    data = json.loads((truth_dir(session_path) / "truth.json").read_text(encoding="utf-8"))
    extra = json.loads((truth_dir(other) / "truth.json").read_text(encoding="utf-8"))["views"]
    data["views"] += [extra[k] for k in moved]
    write_json_atomic(truth_dir(session_path) / "truth.json", data)
    shutil.rmtree(other)
    shutil.rmtree(truth_dir(other))
    return session_path
