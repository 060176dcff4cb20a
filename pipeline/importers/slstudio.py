"""Import a capture of SLStudio (github.com/jakobwilm/slstudio): a frame sequence, or its
calibration folder, with the ``calibration.xml`` SLStudio wrote.

Its layout (``frameSeq_NN.bmp`` or ``.png``, NN from 00, 8-bit grey)::

    SOURCE/frameSeq_00 … NN         one scan: 12 frames Gray code, 6 frames "2x3", 3 frames "3ps"
    SOURCE/calseq1 … calseqN/       a calibration: 12 frames per board pose
    calibration.xml                 OpenCV FileStorage (beside the frames, or in ../calibration/)

SLStudio's codecs are p3d pattern sets (``docs/pattern-sets.md``) on its coding space of
``screenResX × screenResY`` projector coordinates (1824 × 1140 for the LightCrafter 4500:
native mirror column i of row j shows coordinate ``2i + j mod 2``):

| SLStudio | frames | p3d pattern set |
|---|---|---|
| ``CodecGrayCode`` | 12 | ``gray-noinv`` with ``bits = 10`` (white, black, Gray bits 10 … 1 of 11) |
| ``CodecPhaseShift2x3`` | 6 | ``fringe-cue`` with ``steps = 3``, ``periods = 16`` |
| ``CodecPhaseShift3`` | 3 | ``fringe-single`` with ``steps = 3`` |
| ``CodecCalibration`` | 12 a pose | ``fringe-cue-colrow`` with ``steps = 3``, ``periods = row_periods = 16`` |

Frames are copied byte for byte when they are PNG; BMPs (the format SLStudio writes) are
re-encoded as PNG, pixel for pixel (read back and compared before the session is written).

**calibration.xml → calibration.json** (:func:`read_calibration_xml`): ``Kc``, ``kc`` the
camera (camera pixels, OpenCV's (k1, k2, p1, p2, k3), principal point as written, pixel
centres at integers as in OpenCV); ``Kp``, ``kp`` the projector in the coding space
(``screenResX × screenResY``, pixel centres at integers); ``Rp``, ``Tp`` are
``stereoCalibrate``'s with the camera as the first view: ``X_proj = Rp · X_cam + Tp``, mm
(the board was measured in mm), which is p3d's ``projector_from_camera`` as it is. SLStudio's
own triangulation (``Triangulator.cpp``) undistorts the camera but **ignores kp**; to
reproduce its clouds the projector's distortion is written as zero
(``projector_distortion="ignored"``, the default); ``"xml"`` keeps ``kp``. The XML's float32
rotation is orthonormalised (nearest rotation, a change below 1e-6).
"""

from __future__ import annotations

import re
from datetime import datetime, timezone
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import ValidationError

from pipeline.cache import write_json_atomic
from pipeline.errors import CalibrationError, SessionError, validation_problem
from pipeline.importers.staging import staged_folder
from pipeline.session import CALIBRATION_FORMAT, SESSION_FORMAT, Calibration, Session, SessionManifest, ViewManifest

CALIBRATION_FILE = "calibration.xml"
#: SLStudio's codec name → (frames, p3d pattern set, its pattern object).
CODECS: dict[str, tuple[int, str, dict]] = {
    "gray": (12, "gray-noinv", {"bits": 10}),
    "2x3": (6, "fringe-cue", {"steps": 3, "periods": 16}),
    "3ps": (3, "fringe-single", {"steps": 3}),
}
CALIBRATION_CODEC = (12, "fringe-cue-colrow", {"steps": 3, "periods": 16, "row_periods": 16})
#: The board of SLStudio's example calibration (SOURCE.md: 10 × 14 squares of 10 mm).
BOARD_INNER_CORNERS: tuple[int, int] = (13, 9)
BOARD_SQUARE_MM = 10.0
DEFAULT_BOARD = {"type": "chessboard", "inner_corners": list(BOARD_INNER_CORNERS), "square_mm": BOARD_SQUARE_MM}

_FRAME = re.compile(r"frameSeq_(\d+)\.(bmp|png)", re.IGNORECASE)
_CALSEQ = re.compile(r"calseq(\d+)")


def import_slstudio(
    source: Path | str,
    dest: Path | str,
    *,
    codec: str | None = None,
    calibration_xml: Path | str | None = None,
    projector_distortion: Literal["ignored", "xml"] = "ignored",
    board: dict | None = None,
    **_ignored,
) -> Path:
    """Turn an SLStudio frame sequence (a scan) or calibration folder into a new p3d session.

    source : a folder of ``frameSeq_NN`` frames, or one holding ``calseqN/`` folders (a
        calibration session, one view per pose in the order of N); only read.
    dest : the new session folder; it must not exist. It appears whole or not at all.
    codec : ``gray``, ``2x3`` or ``3ps``; None takes it from the number of frames (12, 6, 3).
    calibration_xml : SLStudio's file; default ``SOURCE/calibration.xml``, else
        ``SOURCE/../calibration/calibration.xml`` (the example data's layout).
    projector_distortion : ``ignored`` (as SLStudio triangulates) or ``xml``.
    board : a calibration session's board (session.json's ``board``); default 13 × 9 inner
        corners of 10 mm.
    Returns ``dest``. Raises :class:`SessionError` or :class:`CalibrationError` naming the
    file and what is wrong; nothing is written then.
    """
    source, dest = Path(source), Path(dest)
    if not source.is_dir():
        raise SessionError("capture folder does not exist", source)
    if source.resolve() == dest.resolve() or source.resolve() in dest.resolve().parents:
        raise SessionError("is inside the capture folder, which an import never writes to", dest)
    if dest.exists() or dest.is_symlink():
        raise SessionError("already exists; import into a new session folder", dest)
    xml = Path(calibration_xml) if calibration_xml is not None else _find_xml(source)
    calibration, (width, height) = read_calibration_xml(xml, projector_distortion)

    poses = _calibration_poses(source)
    if poses:
        frames_per_view = [_frames(p, CALIBRATION_CODEC[0], "calibration pose") for p in poses]
        pattern_set, pattern = CALIBRATION_CODEC[1], CALIBRATION_CODEC[2]
        kind, names = "calibration", [p.name for p in poses]
    else:
        frames = _frames(source, None, "frame sequence")
        if codec is None:
            by_count = {n: name for name, (n, _, _) in CODECS.items()}
            if len(frames) not in by_count:
                raise SessionError(
                    f"holds {len(frames)} frameSeq frames; SLStudio's Gray code has 12, 2x3 6, 3ps 3", source
                )
            codec = by_count[len(frames)]
        if codec not in CODECS:
            raise SessionError(f"unknown SLStudio codec {codec!r}; known: {', '.join(CODECS)}", source)
        count, pattern_set, pattern = CODECS[codec]
        if len(frames) != count:
            raise SessionError(f"holds {len(frames)} frameSeq frames; SLStudio's {codec} has {count}", source)
        frames_per_view, kind, names = [frames], "scan", [source.name]

    manifest = {
        "format": SESSION_FORMAT,
        "kind": kind,
        "pattern_set": pattern_set,
        "pattern": pattern,
        "camera": {"width": calibration.camera.width, "height": calibration.camera.height},
        "projector": {"width": width, "height": height},
        "created": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "rig": {
            "name": "SLStudio capture (imported): LightCrafter 4500 in its 1824 x 1140 coding space",
            "importer": "slstudio",
            "source": str(source.resolve()),
            "calibration_xml": str(xml.resolve()),
            "projector_distortion": projector_distortion,
        },
    }
    if kind == "calibration":
        manifest["board"] = dict(board or DEFAULT_BOARD)
    try:
        parsed = SessionManifest.model_validate(manifest)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        raise SessionError(f"the import gives an invalid session.json: {msg}", source, key) from None
    from pipeline.patterns import PatternParamsError

    try:
        parsed.codec()  # building it checks the coding space against the pattern set
    except PatternParamsError as exc:
        raise CalibrationError(
            f"the coding space {width} x {height} does not fit SLStudio's {pattern_set} patterns: {exc.message}",
            xml,
            "screenResX",
        ) from None
    images = [
        [_load_frame(f, calibration.camera.width, calibration.camera.height, xml) for f in frames]
        for frames in frames_per_view
    ]
    try:
        return _write_session(dest, manifest, calibration, images, names)
    except OSError as exc:
        raise SessionError(f"cannot write the session: {exc.strerror or exc}", exc.filename or dest) from None


def _find_xml(source: Path) -> Path:
    for candidate in (source / CALIBRATION_FILE, source.parent / "calibration" / CALIBRATION_FILE):
        if candidate.is_file():
            return candidate
    raise CalibrationError(
        "calibration file is missing (SLStudio's calibration.xml, beside the frames or in ../calibration/; or name it)",
        source / CALIBRATION_FILE,
    )


def _calibration_poses(source: Path) -> list[Path]:
    found = sorted((int(m.group(1)), c) for c in source.iterdir() if (m := _CALSEQ.fullmatch(c.name)) and c.is_dir())
    return [c for _, c in found]


def _frames(folder: Path, expected: int | None, what: str) -> list[Path]:
    """``frameSeq_00 … NN`` of a folder, in order: numbered from 00 without a gap, one format."""
    found: dict[int, Path] = {}
    for child in folder.iterdir():
        m = _FRAME.fullmatch(child.name)
        if m and child.is_file():
            index = int(m.group(1))
            if index in found:
                raise SessionError(f"frame {index:02d} is there twice ({found[index].name}, {child.name})", child)
            found[index] = child
    if not found:
        raise SessionError(f"holds no frameSeq_NN.bmp or .png frames (an SLStudio {what})", folder)
    missing = sorted(set(range(max(found) + 1)) - set(found))
    if missing:
        raise SessionError(
            f"frame {missing[0]:02d} is missing (frames are numbered from 00 without a gap)",
            folder / f"frameSeq_{missing[0]:02d}.bmp",
        )
    if expected is not None and len(found) != expected:
        raise SessionError(f"holds {len(found)} frameSeq frames; an SLStudio {what} has {expected}", folder)
    return [found[k] for k in range(len(found))]


def _load_frame(path: Path, width: int, height: int, xml: Path) -> tuple[bytes | None, np.ndarray | None]:
    """(PNG bytes to copy, None) for a PNG; (None, pixels) for a BMP to re-encode. Every frame is
    decoded whole here, so a damaged one stops the import before anything is written."""
    import cv2

    from pipeline.decode.images import png_header, read_image

    data = path.read_bytes()
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        w, h, _, _ = png_header(path)
        if (w, h) != (width, height):
            raise SessionError(f"frame is {w}x{h} pixels; {xml.name} says the camera is {width}x{height}", path)
        read_image(path, width, height)
        return data, None
    if data[:2] != b"BM":
        raise SessionError("is neither a BMP nor a PNG image", path)
    pixels = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if pixels is None:
        raise SessionError("cannot decode the BMP image (damaged or truncated)", path)
    if pixels.ndim != 2 or pixels.dtype != np.uint8:
        raise SessionError(f"BMP is not 8-bit grey (shape {pixels.shape}, {pixels.dtype})", path)
    if pixels.shape != (height, width):
        raise SessionError(
            f"frame is {pixels.shape[1]}x{pixels.shape[0]} pixels; {xml.name} says the camera is {width}x{height}", path
        )
    return None, pixels


def _write_session(dest: Path, manifest: dict, calibration: Calibration, images: list, names: list[str]) -> Path:
    import cv2

    with staged_folder(dest) as tmp:
        session = Session(tmp)
        write_json_atomic(session.manifest_path, manifest)
        write_json_atomic(session.calibration_path, calibration.model_dump(mode="json"))
        for index, frames in enumerate(images):
            session.view_dir(index).mkdir(parents=True)
            for k, (data, pixels) in enumerate(frames):
                out = session.image_path(index, k)
                if data is None:
                    ok, buf = cv2.imencode(".png", pixels, [cv2.IMWRITE_PNG_COMPRESSION, 3])
                    back = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if ok else None
                    if back is None or not np.array_equal(back, pixels):
                        raise SessionError("PNG re-encoding did not give the same pixels", out)
                    data = buf.tobytes()
                out.write_bytes(data)
            view = {"index": index, "complete": True, "source": names[index]}
            ViewManifest.model_validate(view)
            write_json_atomic(session.view_manifest_path(index), view)
        Session(tmp).calibration  # noqa: B018 - reading it validates it
        Session(tmp).view_indices()
    return dest


def read_calibration_xml(path: Path, projector_distortion: str = "ignored") -> tuple[Calibration, tuple[int, int]]:
    """SLStudio's ``calibration.xml`` as a p3d :class:`Calibration` (no turntable) and the
    coding space (screenResX, screenResY); conventions in the module docstring."""
    import cv2

    from pipeline.importers.kamino410 import _first_line, _matrix

    if projector_distortion not in ("ignored", "xml"):
        raise CalibrationError(f"projector distortion must be 'ignored' or 'xml', not {projector_distortion!r}", path)
    if not path.is_file():
        raise CalibrationError("calibration file is missing (SLStudio's calibration.xml)", path)
    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        raise CalibrationError(
            f"not a readable OpenCV FileStorage file ({_first_line(exc.__cause__ or exc)})", path
        ) from None
    if not storage.isOpened():
        raise CalibrationError("not a readable OpenCV FileStorage file", path)
    try:
        cam_k = _matrix(storage, "Kc", path, (3, 3))
        cam_d = _matrix(storage, "kc", path, (5, 1)).ravel()
        proj_k = _matrix(storage, "Kp", path, (3, 3))
        proj_d = _matrix(storage, "kp", path, (5, 1)).ravel()
        rotation = _matrix(storage, "Rp", path, (3, 3))
        translation = _matrix(storage, "Tp", path, (3, 1)).ravel()
        sizes = {key: _integer(storage, key, path) for key in ("frameWidth", "frameHeight", "screenResX", "screenResY")}
    finally:
        storage.release()
    u, _, vt = np.linalg.svd(rotation)  # float32 in the file: the nearest rotation
    rotation = u @ vt
    data = {
        "format": CALIBRATION_FORMAT,
        "units": "mm",
        "camera": {
            "width": sizes["frameWidth"],
            "height": sizes["frameHeight"],
            "K": cam_k.tolist(),
            "dist": cam_d.tolist(),
        },
        "projector": {
            "width": sizes["screenResX"],
            "height": sizes["screenResY"],
            "K": proj_k.tolist(),
            "dist": (proj_d if projector_distortion == "xml" else np.zeros(5)).tolist(),
        },
        "projector_from_camera": {"R": rotation.tolist(), "t": translation.tolist()},
    }
    try:
        calibration = Calibration.model_validate(data)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        raise CalibrationError(f"converted calibration is invalid at {key or 'its top level'}: {msg}", path) from None
    return calibration, (sizes["screenResX"], sizes["screenResY"])


def _integer(storage, name: str, path: Path) -> int:
    node = storage.getNode(name)
    if node.empty() or not (node.isInt() or node.isReal()):
        raise CalibrationError("missing number", path, name)
    value = node.real()
    if not (np.isfinite(value) and value == int(value) and 1 <= value <= 100_000):
        raise CalibrationError(f"must be a whole number of pixels 1 … 100000, got {value:g}", path, name)
    return int(value)
