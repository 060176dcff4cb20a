"""Import a capture of kamino410/procam-calibration (github.com/kamino410/procam-calibration).

Its layout::

    SOURCE/calibration_result.xml       OpenCV FileStorage: img_shape, rms, cam_int, cam_dist,
                                        proj_int, proj_dist, roration (sic), translation
    SOURCE/capture_N/graycode_00.png …  42 images per board pose
           graycode_41.png

Its image order (OpenCV's ``structured_light_GrayCodePattern``): 00-19 the column bits,
most significant first, each as a pair (even = pattern, odd = inverse); 20-39 the row bits
in the same pairs; 40 white; 41 black. p3d's ``gray-colrow-inv`` wants white, black, the 10
column patterns, their 10 inverses, the 10 row patterns, their 10 inverses, so the files are
copied byte for byte under their new numbers (:data:`P3D_FROM_KAMINO`).

The calibration comes from ``cv2.stereoCalibrate`` (``X_proj = R X_cam + T``, as in p3d).
Its projector intrinsics were estimated from projector coordinates ``2 × code`` (the tool
multiplies decoded codes by its ``graycode_step``, evidently 2 for this file, though its
README says 1), so the projector matrix is divided by ``projector_scale`` to give the frame
of the decoded codes, which is what p3d's projector pixels are. The tool scales the integer
code itself, so code c is at 2c (a code's centre, as p3d's decoder has it), not at 2c + 0.5 or
2c + 1: of those the epipolar residual of the sample capture is smallest for 2c
(``bench/kamino410_plane.py``). Distortion is in normalised coordinates and does not change.
The board and the projector size are not in the files; the defaults are those of the tool's
sample data (README: ``calibrate.py 768 1024 9 7 75 1``).
"""

from __future__ import annotations

import re
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
from pydantic import ValidationError

from pipeline.cache import write_json_atomic
from pipeline.calibrate.colrow import N_IMAGES, PATTERN_SET
from pipeline.decode.images import png_header, read_image
from pipeline.errors import CalibrationError, ConfigError, SessionError, validation_problem
from pipeline.importers.staging import staged_folder
from pipeline.session import CALIBRATION_FORMAT, SESSION_FORMAT, Calibration, Session, SessionManifest, ViewManifest

CALIBRATION_FILE = "calibration_result.xml"

#: p3d image number k → the tool's image number, for pattern set gray-colrow-inv.
P3D_FROM_KAMINO: tuple[int, ...] = (
    40,
    41,  # white, black
    *range(0, 20, 2),
    *range(1, 20, 2),  # column bits 9 … 0, then their inverses
    *range(20, 40, 2),
    *range(21, 40, 2),  # row bits 9 … 0, then their inverses
)

_CAPTURE = re.compile(r"capture_(\d+)")


def import_kamino410(
    source: Path | str,
    dest: Path | str,
    *,
    projector_size: tuple[int, int] = (1024, 768),
    projector_scale: float = 2.0,
    inner_corners: tuple[int, int] = (9, 7),
    square_mm: float = 75.0,
) -> Path:
    """Turn a procam-calibration capture folder into a new p3d calibration session.

    source : the folder holding ``calibration_result.xml`` and ``capture_N/`` folders
        (every ``capture_N`` becomes a view, in the order of N); it is only read.
    dest : the new session folder; it must not exist. It appears whole or not at all.
    projector_size : (width, height) of the projector in pattern pixels.
    projector_scale : the projector coordinate unit of the XML, in pattern pixels (2 for the sample).
    inner_corners, square_mm : the chessboard (columns, rows of inner corners; square side).
    Returns ``dest``. Raises :class:`SessionError` or :class:`CalibrationError` naming the
    file and what is wrong.
    """
    source, dest = Path(source), Path(dest)
    if not source.is_dir():
        raise SessionError("capture folder does not exist", source)
    if source.resolve() == dest.resolve() or source.resolve() in dest.resolve().parents:
        raise SessionError("is inside the capture folder, which an import never writes to", dest)
    if dest.exists() or dest.is_symlink():  # before any work (staged_folder checks again, at the end)
        raise SessionError("already exists; import into a new session folder", dest)
    xml = source / CALIBRATION_FILE
    calibration = read_calibration_xml(xml, projector_size, projector_scale)
    captures = _captures(source)
    width, height = calibration.camera.width, calibration.camera.height
    for capture in captures:
        _check_capture(capture, width, height)

    board = {"type": "chessboard", "inner_corners": list(inner_corners), "square_mm": float(square_mm)}
    manifest = {
        "format": SESSION_FORMAT,
        "kind": "calibration",
        "pattern_set": PATTERN_SET,
        "camera": {"width": width, "height": height},
        "projector": {"width": calibration.projector.width, "height": calibration.projector.height},
        "created": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "rig": {
            "name": "kamino410/procam-calibration capture (imported)",
            "importer": "kamino410",
            "source": str(source.resolve()),
            "projector_scale": projector_scale,
        },
        "board": board,
    }
    try:
        SessionManifest.model_validate(manifest)
    except ValidationError as exc:  # only the board and projector options can make it so
        key, msg = validation_problem(exc)
        raise ConfigError(f"the import options give an invalid session.json: {msg}", key=key) from None
    try:
        return _write_session(dest, manifest, calibration, captures)
    except OSError as exc:  # the disk, not the capture: name the file the system names
        raise SessionError(f"cannot write the session: {exc.strerror or exc}", exc.filename or dest) from None


def _write_session(dest: Path, manifest: dict, calibration: Calibration, captures: list[Path]) -> Path:
    """Build the session under a hidden name, check it reads back, rename it to ``dest``."""
    with staged_folder(dest) as tmp:
        session = Session(tmp)  # the one builder of session paths
        write_json_atomic(session.manifest_path, manifest)
        write_json_atomic(session.calibration_path, calibration.model_dump(mode="json"))
        for index, capture in enumerate(captures):
            session.view_dir(index).mkdir(parents=True)
            for k, kk in enumerate(P3D_FROM_KAMINO):
                session.image_path(index, k).write_bytes(_image_file(capture, kk).read_bytes())
            view = {"index": index, "complete": True, "source": capture.name}
            ViewManifest.model_validate(view)
            write_json_atomic(session.view_manifest_path(index), view)
        # What we wrote must read back through the pipeline's own checks.
        Session(tmp).calibration  # noqa: B018 - reading it validates it
        Session(tmp).view_indices()
    return dest


def read_calibration_xml(path: Path, projector_size: tuple[int, int], projector_scale: float) -> Calibration:
    """The tool's ``calibration_result.xml`` as a p3d :class:`Calibration` (no turntable).

    The camera size comes from ``img_shape`` (rows, columns); the projector's from
    ``projector_size``; the projector matrix is divided by ``projector_scale`` (see the module).
    """
    if not path.is_file():
        raise CalibrationError("calibration file is missing (expected the tool's calibration_result.xml)", path)
    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # OpenCV's Python binding wraps parse errors in SystemError
        raise CalibrationError(
            f"not a readable OpenCV FileStorage file ({_first_line(exc.__cause__ or exc)})", path
        ) from None
    if not storage.isOpened():
        raise CalibrationError("not a readable OpenCV FileStorage file", path)
    try:
        rows, cols = _matrix(storage, "img_shape", path, (2, 1)).ravel()
        cam_k = _matrix(storage, "cam_int", path, (3, 3))
        cam_d = _matrix(storage, "cam_dist", path, (1, 5))
        proj_k = _matrix(storage, "proj_int", path, (3, 3))
        proj_d = _matrix(storage, "proj_dist", path, (1, 5))
        rotation = _matrix(storage, "roration", path, (3, 3))
        translation = _matrix(storage, "translation", path, (3, 1))
    finally:
        storage.release()
    if not projector_scale > 0:
        raise ConfigError(f"must be positive, got {projector_scale}", key="projector_scale")
    # Pattern pixel c is at c * scale in the XML's projector frame: K_code = diag(1/s, 1/s, 1) K.
    proj_k = np.diag([1.0 / projector_scale, 1.0 / projector_scale, 1.0]) @ proj_k
    pw, ph = projector_size
    data = {
        "format": CALIBRATION_FORMAT,
        "units": "mm",
        "camera": {"width": int(cols), "height": int(rows), "K": cam_k.tolist(), "dist": cam_d.ravel().tolist()},
        "projector": {"width": int(pw), "height": int(ph), "K": proj_k.tolist(), "dist": proj_d.ravel().tolist()},
        "projector_from_camera": {"R": rotation.tolist(), "t": translation.ravel().tolist()},
    }
    try:
        return Calibration.model_validate(data)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        raise CalibrationError(f"converted calibration is invalid at {key or 'its top level'}: {msg}", path) from None


def _matrix(storage, name: str, path: Path, shape: tuple[int, int]) -> np.ndarray:
    """The ``shape`` matrix ``name`` of the file. Its declared rows and columns are checked
    against ``shape`` and its data's length before OpenCV builds it (a forged size would
    make OpenCV allocate what it says)."""
    node = storage.getNode(name)
    if node.empty() or not node.isMap():
        raise CalibrationError("missing matrix", path, name)
    rows, cols, data = node.getNode("rows"), node.getNode("cols"), node.getNode("data")
    if not (rows.isInt() and cols.isInt() and data.isSeq()):
        raise CalibrationError("is not an OpenCV matrix (rows, cols, data)", path, name)
    found = (int(rows.real()), int(cols.real()))
    if found[0] * found[1] != shape[0] * shape[1]:
        raise CalibrationError(f"matrix is {found[0]}x{found[1]}; expected {shape[0]}x{shape[1]}", path, name)
    if data.size() != shape[0] * shape[1]:
        raise CalibrationError(f"matrix holds {data.size()} numbers; expected {shape[0] * shape[1]}", path, name)
    try:
        value = node.mat()
    except cv2.error as exc:
        raise CalibrationError(f"is not a readable matrix ({_first_line(exc)})", path, name) from None
    if value is None:
        raise CalibrationError("missing matrix", path, name)
    value = np.asarray(value, dtype=np.float64)
    if value.size != shape[0] * shape[1]:
        raise CalibrationError(
            f"matrix is {value.shape[0]}x{value.shape[1]}; expected {shape[0]}x{shape[1]}", path, name
        )
    if not np.all(np.isfinite(value)):
        raise CalibrationError("matrix holds a non-finite number", path, name)
    return value.reshape(shape)


def _captures(source: Path) -> list[Path]:
    found = []
    for child in source.iterdir():
        m = _CAPTURE.fullmatch(child.name)
        if m and child.is_dir():
            found.append((int(m.group(1)), child))
    if not found:
        raise SessionError("holds no capture_N folders (the tool's one folder of 42 images per board pose)", source)
    return [path for _, path in sorted(found)]


def _image_file(capture: Path, k: int) -> Path:
    return capture / f"graycode_{k:02d}.png"


def _check_capture(capture: Path, width: int, height: int) -> None:
    """Every one of the 42 images present, a PNG of the calibrated camera size, and decodable."""
    for k in range(N_IMAGES):
        path = _image_file(capture, k)
        if not path.is_file():
            raise SessionError(
                f"image is missing (a capture holds graycode_00.png … graycode_{N_IMAGES - 1}.png)", path
            )
        _check_image(path, width, height)


def _check_image(path: Path, width: int, height: int) -> None:
    """A whole decode, not just the header: damage deep in a file shows only then. The size
    the header declares is checked first, so a forged one allocates nothing."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as exc:
        raise SessionError(f"cannot read image: {exc.strerror or exc}", path) from None
    if head != b"\x89PNG\r\n\x1a\n":
        raise SessionError("is not a PNG image (bad signature)", path)
    w, h, _, _ = png_header(path)
    if (w, h) != (width, height):
        raise SessionError(
            f"image is {w}x{h} pixels; {CALIBRATION_FILE}'s img_shape says the camera is {width}x{height}", path
        )
    read_image(path, width, height)  # SessionError naming the file for a truncated or damaged PNG


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1].strip() if text else type(exc).__name__
