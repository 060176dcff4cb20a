"""The colour white image of a view: header checks, reading, the cloud stage's hooks.

``check_colour_header`` runs in the pre-flight (every view, before anything is computed);
``read_colour`` reads one (RGB) for the cloud stage. Light at import (``p3d status`` asks
``raw_inputs`` and loads no numerics). Both raise SessionError naming
the file, in one line: missing, not a PNG, the wrong size, not 3-channel, not 8/16-bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.errors import SessionError

if TYPE_CHECKING:
    import numpy as np

_RGB = 2  # PNG colour type: truecolour, no alpha


def check_colour_header(path: Path, width: int, height: int) -> None:
    """A colour image's PNG header: ``width`` × ``height``, 8- or 16-bit, 3-channel RGB."""
    from pipeline.decode.images import check_png_header, png_header

    w, h, depth, colour_type = png_header(path)
    if (w, h) != (width, height):
        raise SessionError(
            f"colour image is {w}×{h} pixels; expected {width}×{height} (the camera size in session.json)", path
        )
    if depth not in (8, 16) or colour_type != _RGB:
        kind = {0: "grey", 2: "RGB", 3: "palette", 4: "grey + alpha", 6: "RGB + alpha"}.get(colour_type, "unknown")
        raise SessionError(
            f"colour image is {depth}-bit {kind} (PNG colour type {colour_type}); expected 8- or "
            "16-bit RGB (3 channels)",
            path,
        )
    check_png_header(path, width, height)  # whole chunks


def read_colour(path: Path, width: int, height: int) -> tuple[np.ndarray, float]:
    """(H, W, 3) uint8 or uint16 RGB (a view of OpenCV's BGR), and its full scale (255 or 65535)."""
    import cv2
    import numpy as np

    from pipeline.decode.images import native_stderr_quiet

    check_colour_header(path, width, height)
    with native_stderr_quiet():
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim != 3 or image.shape[2] != 3:
        raise SessionError("cannot decode colour image: the compressed pixel data is damaged", path)
    full = 65535.0 if image.dtype == np.uint16 else 255.0
    return image[:, :, ::-1], full


def preflight(session, views: list[int]) -> None:
    """The cloud stage's pre-flight, when the session has colour: each view's colour image
    header, and the calibration's photometry (``pipeline.colour.photometry``) if it has one."""
    cam = session.manifest.camera
    for view in views:
        path = session.colour_image_path(view)
        if path is not None:
            check_colour_header(path, cam.width, cam.height)
    if session.manifest.colour is not None:
        from pipeline.colour.photometry import parse_photometry

        extra = session.calibration.model_extra or {}
        if "colour" in extra:
            parse_photometry(extra["colour"], session.calibration_path)


def raw_inputs(session, view: int | None) -> list[Path]:
    """What the cloud stage reads from the captured view for colour: the colour image and the
    grey black image (01) that splits direct light from ambient; none without colour."""
    assert view is not None
    path = session.colour_image_path(view)
    if path is None:
        return []
    return [path, session.image_path(view, 1)]
