"""One view's colour for the cloud stage: read its images, estimate each point's albedo."""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.colour.albedo import point_albedo
from pipeline.colour.carry import premultiply
from pipeline.colour.images import read_colour
from pipeline.colour.photometry import session_photometry


def view_colour(
    session, view: int, points: np.ndarray, normals: np.ndarray, grey: np.ndarray
) -> tuple[np.ndarray | None, dict[str, Any]]:
    """Premultiplied colour (n, 4) of a view's cloud, camera frame, and its statistics for the
    stamp; (None, {}) when the session has no colour.

    points : (n, 3) mm camera frame; normals : (n, 3) unit or zero; grey : (n,) the white
    image's grey value at each point (``Cloud.grey``).
    """
    path = session.colour_image_path(view)
    if path is None:
        return None, {}
    from pipeline.decode.images import read_image

    cam = session.manifest.camera
    rgb, full = read_colour(path, cam.width, cam.height)
    black = read_image(session.image_path(view, 1), cam.width, cam.height)
    grey_full = float(np.iinfo(black.dtype).max)
    photometry = session_photometry(session.calibration, session.calibration_path, full)
    pc = point_albedo(points, normals, session.calibration, photometry, rgb, full, grey, black, grey_full)
    coloured = int(np.count_nonzero(pc.weight > 0))
    return premultiply(pc.albedo, pc.weight), {
        "coloured": coloured,
        "colour_rejected": pc.rejected,
        "colour_calibrated": photometry.calibrated,
    }
