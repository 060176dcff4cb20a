"""The catalogue of bad input: every case, its exact one-line message and its exit code.

One table (:data:`CASES`) drives both the tests and ``docs/errors.md``: each case is run
through the command line on a private copy of a small session, and the test checks the
exit code, that stderr is exactly one line (``error: <message>``, no libpng or PyYAML text
before it), that no traceback escaped, and that nothing under the session changed
(nothing written, earlier outputs and stamps intact). ``test_doc_matches_the_table``
keeps the page in step; regenerate it with
``.venv/bin/python tests/test_errors_catalogue.py > docs/errors.md``.

Message templates name the session folder ``SESSION``, its parent ``PARENT`` (where a merge's
other passes and the merge folder lie), the shipped configs ``CONFIGS`` and, for the import cases,
the capture folder ``SOURCE``.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

SAMPLE = ROOT / "sessions" / "sample-bust"
#: Views of the sample copied into the catalogue's session (two: enough for every case, cheap).
VIEWS = ("000", "001")


# -- small editors of a session ---------------------------------------------------------------


def edit_json(path: Path, change: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, indent=2))


def set_key(file: str, dotted: str, value) -> Callable[[Path], None]:
    """A setup that sets ``dotted`` (``camera.K.0.0``) in the session's JSON ``file`` to ``value``."""

    def setup(root: Path) -> None:
        def change(data):
            *head, last = dotted.split(".")
            node = data
            for part in head:
                node = node[int(part)] if isinstance(node, list) else node[part]
            node[int(last) if isinstance(node, list) else last] = value

        edit_json(root / file, change)

    return setup


def write_text(file: str, text: str | bytes) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        path = root / file
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))

    return setup


def replace_in(file: str, old: str, new: str) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        path = root / file
        text = path.read_text()
        assert old in text, (file, old)
        path.write_text(text.replace(old, new, 1))

    return setup


def remove(file: str) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        path = root / file
        shutil.rmtree(path) if path.is_dir() else path.unlink()

    return setup


def image(file: str, make: Callable[[np.ndarray], np.ndarray]) -> Callable[[Path], None]:
    """Replace an image by ``make(original)`` (written by OpenCV)."""

    def setup(root: Path) -> None:
        path = root / file
        assert cv2.imwrite(str(path), make(cv2.imread(str(path), cv2.IMREAD_UNCHANGED)))

    return setup


def colour_views(
    make: Callable[[np.ndarray], np.ndarray] | None, skip: str | None = None, calibration: dict | None = None
) -> Callable[[Path], None]:
    """Name colour in session.json and give every view (but ``skip``) ``make(its white image)`` as
    its colour image (none when ``make`` is None); ``calibration``: calibration.json's ``colour``."""

    def setup(root: Path) -> None:
        edit_json(root / "session.json", lambda d: d.update(colour={"white": "white-rgb.png"}))
        if calibration is not None:
            edit_json(root / "calibration.json", lambda d: d.update(colour=calibration))
        for view in VIEWS:
            if make is not None and view != skip:
                white = cv2.imread(str(root / "views" / view / "00.png"), cv2.IMREAD_UNCHANGED)
                assert cv2.imwrite(str(root / "views" / view / "white-rgb.png"), make(white))

    return setup


def _rgb(white: np.ndarray) -> np.ndarray:
    return np.dstack([white] * 3)


def raw_bytes(file: str, change: Callable[[bytes], bytes]) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        path = root / file
        path.write_bytes(change(path.read_bytes()))

    return setup


def every_image(view: str, value: int) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        for path in sorted((root / "views" / view).glob("*.png")):
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            assert cv2.imwrite(str(path), np.full_like(img, value))

    return setup


def png_1bit(width: int, height: int) -> bytes:
    """A valid 1-bit greyscale PNG (OpenCV cannot write one)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    rows = b"".join(b"\0" + b"\x55" * ((width + 7) // 8) for _ in range(height))
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(rows))
        + chunk(b"IEND", b"")
    )


def flip_middle(data: bytes) -> bytes:
    i = len(data) // 2
    return data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :]


def both(*setups: Callable[[Path], None]) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        for s in setups:
            s(root)

    return setup


def nothing(root: Path) -> None:
    pass


def renumber_view(old: str, new: str) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        (root / "views" / old).rename(root / "views" / new)
        set_key(f"views/{new}/view.json", "index", int(new))(root)

    return setup


def import_source(root: Path) -> None:
    """A kamino410-style capture folder with one capture and no calibration_result.xml."""
    (root / "capture_0").mkdir(parents=True)
    for k in range(42):
        cv2.imwrite(str(root / "capture_0" / f"graycode_{k:02d}.png"), np.zeros((12, 16), np.uint8))


def sibling(name: str, change: Callable[[Path], None] | None = None) -> Callable[[Path], None]:
    """A setup that copies the session to ``PARENT/name`` (a second pass of a merge), then changes the copy."""

    def setup(root: Path) -> None:
        shutil.copytree(root, root.parent / name, symlinks=True)
        if change is not None:
            change(root.parent / name)

    return setup


def moved_after_merging(root: Path) -> None:
    """A merge ``PARENT/m`` of the session and a copy ``PARENT/b``, then the copy moved to ``PARENT/b-moved``."""
    from pipeline.merge.run import write_manifest

    sibling("b")(root)
    write_manifest(root.parent / "m", [root, root.parent / "b"])
    (root.parent / "b").rename(root.parent / "b-moved")


@functools.lru_cache(maxsize=1)
def _vase_pass() -> Path:
    """Two views of the vase (another object than the sample's bust) rendered at the sample's size and
    processed through register, once per test run (copied by each case that needs it)."""
    import tempfile

    from capture.sim import capture_sim_session
    from capture.sim.params import SimRigParams
    from pipeline import actions

    path = Path(tempfile.mkdtemp(prefix="p3d-catalogue-")) / "vase"
    capture_sim_session(path, SimRigParams(camera_width=512, camera_height=384, views=2, object="vase", seed=3))
    actions.run(path, ["decode", "cloud", "register"])
    return path


def another_object(root: Path) -> None:
    """The session (the bust, two views) processed through register, and ``PARENT/vase`` beside it."""
    from pipeline import actions

    actions.run(root, ["register"])
    shutil.copytree(_vase_pass(), root.parent / "vase")


DEEP = "[" * 5000 + "]" * 5000
HUGE_INT = "9" * 5000


# -- the table ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One bad input.

    name : test id. group : heading in the page. what : what is wrong, for the page.
    args : the command line after ``p3d`` (``SESSION`` is the session folder).
    message : the exact stderr line after ``error: ``; empty when the case is accepted
        (exit 0, then stdout is not checked). code : the exit code.
    setup : changes the copy of the session (or, for ``base="source"``, makes a folder).
    base : ``raw`` (two views, nothing computed), ``processed`` (decode and cloud run:
        the earlier outputs that must survive), or ``source`` (an empty folder, for imports).
    disk : ``full`` (the session on a tmpfs filled to the last byte), ``readonly`` (on a
        tmpfs remounted read-only; chmod where not root) or ``fsize`` (a subprocess under
        ``ulimit -f``). folder : the session folder's name.
    """

    name: str
    group: str
    what: str
    args: tuple[str, ...]
    message: str
    code: int
    setup: Callable[[Path], None] = nothing
    base: str = "raw"
    disk: str | None = None
    folder: str = "s"


S = ("SESSION",)
CASES: list[Case] = [
    # -- images -------------------------------------------------------------------------------
    Case(
        "image-missing",
        "Images",
        "one pattern image deleted",
        ("decode", *S),
        "SESSION/views/001/07.png: view is incomplete: image missing (pattern set gray10-lineshift8 needs 20 images)",
        2,
        remove("views/001/07.png"),
    ),
    Case(
        "image-empty",
        "Images",
        "an image of 0 bytes",
        ("decode", *S),
        "SESSION/views/001/03.png: is not a PNG image (bad signature or header)",
        2,
        write_text("views/001/03.png", b""),
    ),
    Case(
        "image-truncated",
        "Images",
        "an image cut to half its length (an interrupted copy)",
        ("decode", *S),
        "SESSION/views/001/05.png: cannot decode image: the PNG is truncated or damaged (chunk IDAT at byte 16441 "
        "declares 8192 bytes, the file ends at byte 19696)",
        2,
        raw_bytes("views/001/05.png", lambda b: b[: len(b) // 2]),
    ),
    Case(
        "image-damaged",
        "Images",
        "one byte of an image's pixel data inverted (bit rot)",
        ("decode", *S),
        "SESSION/views/000/05.png: cannot decode image: the PNG is damaged (chunk IDAT at byte 16441 fails its "
        "CRC check)",
        2,
        raw_bytes("views/000/05.png", flip_middle),
        base="processed",
    ),
    Case(
        "image-not-png",
        "Images",
        "a text file where an image should be",
        ("decode", *S),
        "SESSION/views/000/02.png: is not a PNG image (bad signature or header)",
        2,
        write_text("views/000/02.png", "not an image\n"),
    ),
    # -- colour images (docs/colour.md) ----------------------------------------------------------
    Case(
        "colour-accepted",
        "Colour images",
        "session.json names colour and every view holds an RGB white image",
        ("status", *S),
        "",
        0,
        colour_views(_rgb),
    ),
    Case(
        "colour-missing",
        "Colour images",
        "session.json names colour but a view lacks the colour image",
        ("run", *S),
        "SESSION/views/001/white-rgb.png: colour image missing: session.json names colour "
        "('white-rgb.png'), so every view must hold it",
        2,
        colour_views(_rgb, skip="001"),
    ),
    Case(
        "colour-size",
        "Colour images",
        "a colour image of another size than the camera",
        ("run", *S),
        "SESSION/views/000/white-rgb.png: colour image is 512×376 pixels; expected 512×384 (the camera size in "
        "session.json)",
        2,
        colour_views(lambda w: _rgb(w)[:-8]),
    ),
    Case(
        "colour-grey",
        "Colour images",
        "a one-channel image where the colour image should be",
        ("run", *S),
        "SESSION/views/000/white-rgb.png: colour image is 8-bit grey (PNG colour type 0); expected 8- or 16-bit "
        "RGB (3 channels)",
        2,
        colour_views(lambda w: w),
    ),
    Case(
        "colour-photometry",
        "Colour images",
        "calibration.json's colour.white_dn with two numbers",
        ("run", *S),
        "SESSION/calibration.json [colour.white_dn]: must be three numbers (red, green, blue)",
        2,
        colour_views(_rgb, calibration={"white_dn": [200, 200], "reference_mm": 500}),
    ),
    Case(
        "image-jpeg",
        "Images",
        "a JPEG file named .png",
        ("decode", *S),
        "SESSION/views/000/02.png: is not a PNG image (bad signature or header)",
        2,
        lambda root: (root / "views/000/02.png").write_bytes(
            cv2.imencode(".jpg", np.zeros((384, 512), np.uint8))[1].tobytes()
        ),
    ),
    Case(
        "image-wrong-size",
        "Images",
        "an image of 256 × 192 pixels in a 512 × 384 session",
        ("decode", *S),
        "SESSION/views/001/04.png: image is 256×192 pixels; expected 512×384 (the camera size in session.json)",
        2,
        image("views/001/04.png", lambda im: cv2.resize(im, (256, 192))),
    ),
    Case(
        "image-1-bit",
        "Images",
        "a 1-bit PNG",
        ("decode", *S),
        "SESSION/views/000/06.png: PNG is 1-bit with colour type 0; expected 8- or 16-bit grey or RGB",
        2,
        write_text("views/000/06.png", png_1bit(512, 384)),
    ),
    Case(
        "image-mixed-depth",
        "Images",
        "one 16-bit image among 8-bit ones",
        ("decode", *S),
        "SESSION/views/000/09.png: image is 16-bit but 00.png is 8-bit; all images of a view must have one bit depth",
        2,
        image("views/000/09.png", lambda im: im.astype(np.uint16) * 257),
        base="processed",
    ),
    Case(
        "image-all-black",
        "Images",
        "every image of a view all black (projector off, lens cap on)",
        ("decode", *S),
        "SESSION/views/000/00.png: no pixel of the view has contrast: the white image is nowhere "
        "brighter than the black one by decode.min_contrast (8 grey levels); check the projector and the "
        "exposure",
        3,
        every_image("000", 0),
        base="processed",
    ),
    Case(
        "image-saturated",
        "Images",
        "every image of a view saturated (all 255)",
        ("decode", *S),
        "SESSION/views/000/00.png: no pixel of the view has contrast: the white image is nowhere brighter than the "
        "black one by decode.min_contrast (8 grey levels); check the projector and the exposure",
        3,
        every_image("000", 255),
        base="processed",
    ),
    Case(
        "image-folder",
        "Images",
        "a folder where an image should be",
        ("decode", *S),
        "SESSION/views/001/11.png: view is incomplete: image missing (pattern set gray10-lineshift8 needs 20 images)",
        2,
        both(remove("views/001/11.png"), lambda r: (r / "views/001/11.png").mkdir()),
    ),
    # -- views --------------------------------------------------------------------------------
    Case(
        "views-missing",
        "Views",
        "no views/ folder",
        ("decode", *S),
        "SESSION: has no views/ folder",
        2,
        remove("views"),
    ),
    Case(
        "views-empty",
        "Views",
        "an empty views/ folder",
        ("decode", *S),
        "SESSION/views: holds no views",
        2,
        both(remove("views"), lambda r: (r / "views").mkdir()),
    ),
    Case(
        "view-json-missing",
        "Views",
        "a view folder without view.json",
        ("decode", *S),
        "SESSION/views/001/view.json: file is missing",
        2,
        remove("views/001/view.json"),
    ),
    Case(
        "view-out-of-order",
        "Views",
        "view.json's index is not its folder's number",
        ("decode", *S),
        "SESSION/views/001/view.json [index]: index is 0 but the folder is 001",
        2,
        set_key("views/001/view.json", "index", 0),
    ),
    Case(
        "view-index-text",
        "Views",
        'index given as text, "1"',
        ("decode", *S),
        "SESSION/views/001/view.json [index]: Input should be a valid integer, got '1'",
        2,
        set_key("views/001/view.json", "index", "1"),
    ),
    Case(
        "view-index-bool",
        "Views",
        "index given as true",
        ("decode", *S),
        "SESSION/views/001/view.json [index]: Input should be a valid integer, got True",
        2,
        set_key("views/001/view.json", "index", True),
    ),
    Case(
        "view-index-float",
        "Views",
        "index given as 1.5",
        ("decode", *S),
        "SESSION/views/001/view.json [index]: Input should be a valid integer, got 1.5",
        2,
        set_key("views/001/view.json", "index", 1.5),
    ),
    Case(
        "view-complete-text",
        "Views",
        'complete given as "yes"',
        ("decode", *S),
        "SESSION/views/001/view.json [complete]: Input should be a valid boolean, got 'yes'",
        2,
        set_key("views/001/view.json", "complete", "yes"),
    ),
    Case(
        "view-incomplete",
        "Views",
        "complete: false (a capture that did not finish)",
        ("decode", *S),
        "SESSION/views/001/view.json [complete]: view is marked incomplete (complete: false)",
        2,
        set_key("views/001/view.json", "complete", False),
    ),
    Case(
        "view-angle-huge",
        "Views",
        "angle_deg 1e300",
        ("decode", *S),
        "SESSION/views/001/view.json [angle_deg]: angle_deg must be a finite angle within ±3600° (ten turns of "
        "the table), got 1e+300",
        2,
        set_key("views/001/view.json", "angle_deg", 1e300),
    ),
    Case(
        "view-angle-nan",
        "Views",
        "angle_deg NaN",
        ("decode", *S),
        "SESSION/views/001/view.json [angle_deg]: holds a non-finite number, got nan",
        2,
        replace_in("views/001/view.json", '"angle_deg": 45.0', '"angle_deg": NaN'),
    ),
    Case(
        "view-json-invalid",
        "Views",
        "view.json cut short",
        ("decode", *S),
        "SESSION/views/001/view.json: not valid JSON (EOF while parsing an object at line 2 column 19)",
        2,
        write_text("views/001/view.json", '{\n  "angle_deg": 45.0'),
    ),
    Case(
        "view-json-list",
        "Views",
        "view.json holds a list, not an object",
        ("decode", *S),
        "SESSION/views/001/view.json: Input should be an object",
        2,
        write_text("views/001/view.json", "[1, 2]"),
    ),
    Case(
        "view-gap",
        "Views",
        "views 000 and 002 without 001 (a deleted view): accepted",
        ("status", *S),
        "",
        0,
        renumber_view("001", "002"),
    ),
    # -- session.json -------------------------------------------------------------------------
    Case(
        "session-json-missing",
        "session.json",
        "session.json deleted",
        ("decode", *S),
        "SESSION/session.json: file is missing",
        2,
        remove("session.json"),
    ),
    Case(
        "session-json-folder",
        "session.json",
        "a folder named session.json",
        ("decode", *S),
        "SESSION/session.json: is a folder, not a file",
        2,
        both(remove("session.json"), lambda r: (r / "session.json").mkdir()),
    ),
    Case(
        "session-json-invalid",
        "session.json",
        "a trailing comma",
        ("decode", *S),
        "SESSION/session.json: not valid JSON (trailing comma at line 1 column 18)",
        2,
        write_text("session.json", '{"kind": "scan", }'),
    ),
    Case(
        "session-json-not-utf8",
        "session.json",
        "Latin-1 text (not UTF-8)",
        ("decode", *S),
        "SESSION/session.json: is not UTF-8 text (byte 0xe9 at offset 85)",
        2,
        raw_bytes(
            "session.json",
            lambda b: b.replace(b"free-form", b"caf\xe9", 1) if b"free-form" in b else b[:85] + b"\xe9" + b[86:],
        ),
    ),
    Case(
        "session-width-text",
        "session.json",
        'camera.width given as "512"',
        ("decode", *S),
        "SESSION/session.json [camera.width]: Input should be a valid integer, got '512'",
        2,
        set_key("session.json", "camera.width", "512"),
    ),
    Case(
        "session-width-zero",
        "session.json",
        "camera.width 0",
        ("decode", *S),
        "SESSION/session.json [camera.width]: Input should be greater than 0, got 0",
        2,
        set_key("session.json", "camera.width", 0),
    ),
    Case(
        "session-width-huge",
        "session.json",
        "camera.width of 5,000 digits",
        ("decode", *S),
        "SESSION/session.json: not valid JSON (number out of range at line 4 column 4315)",
        2,
        replace_in("session.json", '"width": 512', '"width": ' + HUGE_INT),
    ),
    Case(
        "session-kind-missing",
        "session.json",
        "no kind",
        ("decode", *S),
        "SESSION/session.json [kind]: missing required key",
        2,
        lambda r: edit_json(r / "session.json", lambda d: d.pop("kind")),
    ),
    Case(
        "session-format",
        "session.json",
        "format p3d-session/2 (a newer tool)",
        ("decode", *S),
        "SESSION/session.json [format]: Input should be 'p3d-session/1', got 'p3d-session/2'",
        2,
        set_key("session.json", "format", "p3d-session/2"),
    ),
    Case(
        "session-pattern-set",
        "session.json",
        "an unknown pattern set",
        ("decode", *S),
        "SESSION/session.json [pattern_set]: unknown pattern set 'gray12'; known: gray10-lineshift8, phase-gray, "
        "gray-colrow-inv, gray-noinv, fringe-cue, fringe-single, fringe-cue-colrow",
        2,
        set_key("session.json", "pattern_set", "gray12"),
    ),
    Case(
        "session-nested",
        "session.json",
        "an unknown key nested 5,000 deep",
        ("decode", *S),
        "SESSION/session.json: not valid JSON (recursion limit exceeded at line 1 column 210)",
        2,
        replace_in("session.json", "{", '{"deep": ' + DEEP + ","),
    ),
    Case(
        "session-camera-size",
        "session.json",
        "camera 640 × 480 where calibration and images say 512 × 384",
        ("decode", *S),
        "SESSION/calibration.json [camera.width]: camera size 512x384 does not match session.json's 640x480",
        2,
        both(set_key("session.json", "camera.width", 640), set_key("session.json", "camera.height", 480)),
    ),
    Case(
        "session-image-size",
        "session.json",
        "camera 640 × 480 where the images are 512 × 384 (no calibration)",
        ("decode", *S),
        "SESSION/views/000/00.png: image is 512×384 pixels; expected 640×480 (the camera size in session.json)",
        2,
        both(
            set_key("session.json", "camera.width", 640),
            set_key("session.json", "camera.height", 480),
            remove("calibration.json"),
        ),
    ),
    Case(
        "session-unknown-keys",
        "session.json",
        "unknown keys (another tool's): kept and ignored",
        ("status", *S),
        "",
        0,
        set_key("session.json", "operator", {"name": "A. N. Other", "shift": 2}),
    ),
    # -- calibration.json ---------------------------------------------------------------------
    Case(
        "calibration-missing",
        "calibration.json",
        "calibration.json deleted (cloud needs it)",
        ("cloud", *S),
        "SESSION/calibration.json: file is missing",
        2,
        remove("calibration.json"),
        base="processed",
    ),
    Case(
        "calibration-invalid",
        "calibration.json",
        "calibration.json cut short",
        ("run", *S),
        "SESSION/calibration.json: not valid JSON (EOF while parsing a value at line 1 column 11)",
        2,
        write_text("calibration.json", '{"camera": '),
        base="processed",
    ),
    Case(
        "calibration-nan",
        "calibration.json",
        "NaN in the camera matrix",
        ("run", *S),
        "SESSION/calibration.json [camera.K.0.0]: holds a non-finite number, got nan",
        2,
        replace_in("calibration.json", "934.7114010194554", "NaN"),
        base="processed",
    ),
    Case(
        "calibration-fx-tiny",
        "calibration.json",
        "fx = 1e-300",
        ("run", *S),
        "SESSION/calibration.json [camera.K]: fx = 1e-300 px is not a physical focal length for a 512x384 image "
        "(expected 51.2 … 51200 px)",
        2,
        set_key("calibration.json", "camera.K.0.0", 1e-300),
        base="processed",
    ),
    Case(
        "calibration-fx-huge",
        "calibration.json",
        "fy = 1e12",
        ("run", *S),
        "SESSION/calibration.json [projector.K]: fy = 1e+12 px is not a physical focal length for a 800x600 image "
        "(expected 80 … 80000 px)",
        2,
        set_key("calibration.json", "projector.K.1.1", 1e12),
        base="processed",
    ),
    Case(
        "calibration-principal-point",
        "calibration.json",
        "cx = 1e6 (far outside the image)",
        ("run", *S),
        "SESSION/calibration.json [camera.K]: cx = 1e+06 px puts the principal point far outside the image "
        "(expected -512 … 1024 px for a 512x384 image)",
        2,
        set_key("calibration.json", "camera.K.0.2", 1e6),
        base="processed",
    ),
    Case(
        "calibration-K-shape",
        "calibration.json",
        "K with two rows",
        ("run", *S),
        "SESSION/calibration.json [camera.K]: K must be a 3x3 matrix (three rows of three numbers)",
        2,
        set_key("calibration.json", "camera.K", [[900.0, 0.0, 256.0], [0.0, 900.0, 192.0]]),
        base="processed",
    ),
    Case(
        "calibration-R-scaled",
        "calibration.json",
        "R scaled by 2 (not orthonormal)",
        ("run", *S),
        "SESSION/calibration.json [projector_from_camera.R]: R is not a rotation matrix (orthonormal, det +1): "
        "|RᵀR − I| = 3, det = 8",
        2,
        set_key("calibration.json", "projector_from_camera.R", [[2.0, 0, 0], [0, 2.0, 0], [0, 0, 2.0]]),
        base="processed",
    ),
    Case(
        "calibration-R-reflection",
        "calibration.json",
        "R a reflection (det −1)",
        ("run", *S),
        "SESSION/calibration.json [projector_from_camera.R]: R is not a rotation matrix (orthonormal, det +1): "
        "|RᵀR − I| = 0, det = -1",
        2,
        set_key("calibration.json", "projector_from_camera.R", [[-1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]),
        base="processed",
    ),
    Case(
        "calibration-R-singular",
        "calibration.json",
        "R all zeros (singular)",
        ("run", *S),
        "SESSION/calibration.json [projector_from_camera.R]: R is not a rotation matrix (orthonormal, det +1): "
        "|RᵀR − I| = 1, det = 0",
        2,
        set_key("calibration.json", "projector_from_camera.R", [[0.0] * 3] * 3),
        base="processed",
    ),
    Case(
        "calibration-axis-zero",
        "calibration.json",
        "turntable axis (0, 0, 0)",
        ("run", *S),
        "SESSION/calibration.json [turntable.axis]: axis must be a unit vector, its length is 0",
        2,
        set_key("calibration.json", "turntable.axis", [0, 0, 0]),
        base="processed",
    ),
    Case(
        "calibration-size",
        "calibration.json",
        "camera size not session.json's",
        ("run", *S),
        "SESSION/calibration.json [camera.width]: camera size 640x384 does not match session.json's 512x384",
        2,
        set_key("calibration.json", "camera.width", 640),
        base="processed",
    ),
    Case(
        "calibration-width-text",
        "calibration.json",
        'camera.width given as "512"',
        ("run", *S),
        "SESSION/calibration.json [camera.width]: Input should be a valid integer, got '512'",
        2,
        set_key("calibration.json", "camera.width", "512"),
        base="processed",
    ),
    Case(
        "calibration-unknown-keys",
        "calibration.json",
        "unknown keys (a calibrator's extras): kept and ignored",
        ("status", *S),
        "",
        0,
        set_key("calibration.json", "rms_px", 0.12),
        base="processed",
    ),
    Case(
        "calibration-option-missing",
        "calibration.json",
        "--calibration naming a file that does not exist",
        ("status", *S, "--calibration", "SESSION/other.json"),
        "SESSION/other.json: file is missing",
        2,
    ),
    Case(
        "calibration-option-folder",
        "calibration.json",
        "--calibration naming a folder",
        ("status", *S, "--calibration", "SESSION/views"),
        "SESSION/views: is a folder, not a file",
        2,
    ),
    # -- config -------------------------------------------------------------------------------
    Case(
        "config-invalid",
        "Config",
        "config.yaml with an unclosed bracket",
        ("decode", *S),
        "SESSION/config.yaml: not valid YAML: expected ',' or ']', but got '<stream end>' at line 2, column 1",
        2,
        write_text("config.yaml", "decode: [1, 2\n"),
    ),
    Case(
        "config-not-utf8",
        "Config",
        "config.yaml in Latin-1",
        ("decode", *S),
        "SESSION/config.yaml: is not UTF-8 text (byte 0xe9 at offset 1)",
        2,
        write_text("config.yaml", b"#\xe9t\xe9\ndecode: {}\n"),
    ),
    Case(
        "config-nan",
        "Config",
        "a parameter .nan",
        ("decode", *S),
        "SESSION/config.yaml [decode.min_contrast]: must be a finite number, got nan",
        2,
        write_text("config.yaml", "decode:\n  min_contrast: .nan\n"),
    ),
    Case(
        "config-inf",
        "Config",
        "a parameter .inf",
        ("decode", *S),
        "SESSION/config.yaml [decode.min_contrast]: must be a finite number, got inf",
        2,
        write_text("config.yaml", "decode:\n  min_contrast: .inf\n"),
    ),
    Case(
        "config-unknown-key",
        "Config",
        "a misspelt parameter",
        ("decode", *S),
        "SESSION/config.yaml [decode.min_contrats]: unknown key",
        2,
        write_text("config.yaml", "decode:\n  min_contrats: 3\n"),
    ),
    Case(
        "config-wrong-type",
        "Config",
        "a parameter of the wrong type",
        ("decode", *S),
        "SESSION/config.yaml [decode.min_contrast]: Input should be a valid number, unable to parse string as a "
        "number, got 'high'",
        2,
        write_text("config.yaml", "decode:\n  min_contrast: high\n"),
    ),
    Case(
        "config-nested",
        "Config",
        "nested 5,000 deep",
        ("decode", *S),
        "SESSION/config.yaml: not valid YAML: nested deeper than 32 levels at line 1, column 41",
        2,
        write_text("config.yaml", "decode: " + DEEP + "\n"),
    ),
    Case(
        "config-huge-int",
        "Config",
        "an integer of 5,000 digits",
        ("decode", *S),
        "SESSION/config.yaml: not valid YAML: Exceeds the limit (4300 digits) for integer string conversion: value "
        "has 5000 digits; use sys.set_int_max_str_digits() to increase the limit",
        2,
        write_text("config.yaml", "decode:\n  threads: " + HUGE_INT + "\n"),
    ),
    Case(
        "config-list",
        "Config",
        "config.yaml holds a list",
        ("decode", *S),
        "SESSION/config.yaml: must hold a mapping of sections (decode:, cloud:, …)",
        2,
        write_text("config.yaml", "- decode\n- cloud\n"),
    ),
    Case(
        "config-alias",
        "Config",
        "YAML aliases (a 'billion laughs' file)",
        ("decode", *S),
        "SESSION/config.yaml: not valid YAML: aliases (*name) are not allowed in a config at line 2, column 8",
        2,
        write_text("config.yaml", "a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a]\n"),
    ),
    Case(
        "set-nan",
        "Config",
        "--set decode.min_contrast=nan",
        ("decode", *S, "--set", "decode.min_contrast=nan"),
        "decode.min_contrast: must be a finite number, got 'nan' (from --set decode.min_contrast=nan)",
        2,
    ),
    Case(
        "set-inf",
        "Config",
        "--set decode.min_contrast=.inf",
        ("decode", *S, "--set", "decode.min_contrast=.inf"),
        "decode.min_contrast: must be a finite number, got '.inf' (from --set decode.min_contrast=.inf)",
        2,
    ),
    Case(
        "set-no-equals",
        "Config",
        "--set without =",
        ("decode", *S, "--set", "decode.min_contrast"),
        "--set 'decode.min_contrast' must look like section.key=value",
        2,
    ),
    Case(
        "set-unknown-section",
        "Config",
        "--set naming no stage",
        ("decode", *S, "--set", "polish.level=3"),
        "polish: unknown key (from --set polish.level=3)",
        2,
    ),
    Case(
        "set-invalid-yaml",
        "Config",
        "--set with a value that is not YAML",
        ("decode", *S, "--set", "decode.min_contrast=[1,"),
        "--set 'decode.min_contrast=[1,': the value is not valid YAML (expected the node content, but found "
        "'<stream end>' at line 1, column 4)",
        2,
    ),
    Case(
        "set-huge-int",
        "Config",
        "--set with an integer of 5,000 digits",
        ("decode", *S, "--set", "decode.threads=" + HUGE_INT),
        "--set 'decode.threads=" + "9" * 63 + "…: the value is not valid YAML (Exceeds the limit (4300 digits) for "
        "integer string conversion: value has 5000 digits; use sys.set_int_max_str_digits() to increase the "
        "limit)",
        2,
    ),
    Case(
        "set-not-utf8",
        "Config",
        "--set with bytes that are not UTF-8 (an arg from a Latin-1 shell)",
        ("decode", *S, "--set", "decode.channel=gr\udce9en"),
        "--set 'decode.channel=gr\\udce9en': the value is not valid YAML (unacceptable character #xdce9: special "
        'characters are not allowed in "<unicode string>", position 2)',
        2,
    ),
    Case(
        "profile-unknown",
        "Config",
        "--profile naming no file",
        ("decode", *S, "--profile", "nosuch"),
        "CONFIGS/nosuch.yaml: no such profile 'nosuch'; known profiles: PROFILES",
        2,
    ),
    # -- paths --------------------------------------------------------------------------------
    Case(
        "path-missing",
        "Paths",
        "a session folder that does not exist",
        ("decode", "SESSION/nowhere"),
        "SESSION/nowhere: session folder does not exist",
        2,
    ),
    Case(
        "path-file",
        "Paths",
        "a file given as the session folder",
        ("decode", "SESSION/session.json"),
        "SESSION/session.json: is a file, not a session folder",
        2,
    ),
    Case(
        "path-spaces",
        "Paths",
        "a folder with spaces and non-ASCII letters: the message names it exactly",
        ("decode", *S),
        "SESSION/views/001/07.png: view is incomplete: image missing (pattern set gray10-lineshift8 needs 20 images)",
        2,
        remove("views/001/07.png"),
        folder="scan 2 – café ü",
    ),
    # -- disk ---------------------------------------------------------------------------------
    Case(
        "readonly-status",
        "Disk",
        "a processed session on read-only media: status works",
        ("status", *S),
        "",
        0,
        base="processed",
        disk="readonly",
    ),
    Case(
        "readonly-fresh-run",
        "Disk",
        "a processed session on read-only media: a run of fresh stages works",
        ("run", *S, "--to", "cloud"),
        "",
        0,
        base="processed",
        disk="readonly",
    ),
    Case(
        "readonly-force",
        "Disk",
        "a processed session on read-only media: --force",
        ("decode", *S, "--force"),
        "SESSION/work/decode/view-000.npz: cannot write: the file system is read-only; earlier outputs are untouched",
        6,
        base="processed",
        disk="readonly",
    ),
    Case(
        "disk-full",
        "Disk",
        "the disk full when decode writes",
        ("decode", *S, "--force"),
        "SESSION/work/decode/view-000.npz: cannot write: no space left on the device; earlier outputs are untouched",
        6,
        base="processed",
        disk="full",
    ),
    Case(
        "file-size-limit",
        "Disk",
        "a file-size limit (ulimit -f 64) when decode writes",
        ("decode", *S, "--force"),
        "SESSION/work/decode/view-000.npz: cannot write: the file would exceed the "
        "size limit (ulimit -f); earlier outputs are untouched",
        6,
        base="processed",
        disk="fsize",
    ),
    # -- merge (docs/merge.md) ----------------------------------------------------------------
    Case(
        "merge-pass-missing",
        "Merge",
        "a pass that does not exist",
        ("merge", "PARENT/m", *S, "PARENT/gone"),
        "PARENT/m/merge.json [passes[1].session]: pass ../gone: the session does not exist (moved or deleted?)",
        2,
    ),
    Case(
        "merge-pass-moved",
        "Merge",
        "a pass moved away after the merge was made",
        ("merge", "PARENT/m"),
        "PARENT/m/merge.json [passes[1].session]: pass ../b: the session does not exist (moved or deleted?)",
        2,
        moved_after_merging,
    ),
    Case(
        "merge-pass-moved-status",
        "Merge",
        "the same, p3d status of the merge",
        ("status", "PARENT/m"),
        "PARENT/m/merge.json [passes[1].session]: pass ../b: the session does not exist (moved or deleted?)",
        2,
        moved_after_merging,
    ),
    Case(
        "merge-pass-moved-report",
        "Merge",
        "the same, p3d report of the merge",
        ("report", "PARENT/m"),
        "PARENT/m/merge.json [passes[1].session]: pass ../b: the session does not exist (moved or deleted?)",
        2,
        moved_after_merging,
    ),
    Case(
        "merge-pass-not-a-session",
        "Merge",
        "a pass that is a folder without session.json",
        ("merge", "PARENT/m", *S, "PARENT/b"),
        "PARENT/m/merge.json [passes[1].session]: pass ../b: not a session (no session.json)",
        2,
        lambda r: (r.parent / "b").mkdir(),
    ),
    Case(
        "merge-pass-twice",
        "Merge",
        "the same session named twice",
        ("merge", "PARENT/m", *S, *S),
        "PARENT/m/merge.json [passes[1].session]: pass ../s is the same session as pass ../s",
        2,
    ),
    Case(
        "merge-one-pass",
        "Merge",
        "one session only",
        ("merge", "PARENT/m", *S),
        "PARENT/m/merge.json: a merge needs at least two sessions (passes)",
        2,
    ),
    Case(
        "merge-other-units",
        "Merge",
        "a pass whose calibration is in other units (inches)",
        ("merge", "PARENT/m", *S, "PARENT/b"),
        "PARENT/m/merge.json [passes[1].session]: pass ../b: PARENT/b/calibration.json [units]: Input should be 'mm', "
        "got 'in'",
        2,
        sibling("b", set_key("calibration.json", "units", "in")),
    ),
    Case(
        "merge-other-object",
        "Merge",
        "a pass of another object (the vase beside the bust): no overlap",
        ("merge", "PARENT/m", *S, "PARENT/vase"),
        "PARENT/m/merge.json: pass ../vase cannot be merged: it overlaps the passes before it too little (<n>% "
        "of its points within <n> mm after alignment, min_overlap is 25%)",
        3,
        another_object,
        base="processed",
    ),
    Case(
        "merge-into-a-session",
        "Merge",
        "a session named as the merge folder",
        ("merge", *S, *S, "PARENT/b"),
        "SESSION: is a session, not a merge folder: name a new folder for the merge",
        2,
    ),
    # -- import -------------------------------------------------------------------------------
    Case(
        "import-source-missing",
        "Import",
        "a capture folder that does not exist",
        ("import", "SOURCE/nowhere", "SOURCE/out"),
        "SOURCE/nowhere: capture folder does not exist",
        2,
        base="source",
    ),
    Case(
        "import-no-calibration",
        "Import",
        "a capture without calibration_result.xml",
        ("import", "SOURCE", "SOURCE/../out"),
        "SOURCE/calibration_result.xml: calibration file is missing (expected the tool's calibration_result.xml)",
        2,
        import_source,
        base="source",
    ),
    Case(
        "import-dest-exists",
        "Import",
        "a destination folder that exists",
        ("import", "SOURCE", "SOURCE/../taken"),
        "SOURCE/../taken: already exists; import into a new session folder",
        2,
        both(import_source, lambda r: (r.parent / "taken").mkdir()),
        base="source",
    ),
    Case(
        "import-dest-inside",
        "Import",
        "a destination inside the capture folder",
        ("import", "SOURCE", "SOURCE"),
        "SOURCE: is inside the capture folder, which an import never writes to",
        2,
        import_source,
        base="source",
    ),
]


# -- running a case ------------------------------------------------------------------------------


def snapshot(folder: Path) -> dict[str, str]:
    """Relative path → sha256 (files) or "dir" (folders) of everything under ``folder``.

    ``work/raw-digests.json`` is left out: it caches the digests of the captured files by
    their stat signature, and any command that reads them may refresh it (it is no output).
    """
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        if rel == "work/raw-digests.json":
            continue
        out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


#: In a case's message, a figure the command measures (it follows the data, not the case).
FIGURE = "<n>"


def substitute(text: str, root: Path) -> str:
    from pipeline.config import configs_dir

    profiles = ", ".join(sorted(p.stem for p in configs_dir().glob("*.yaml") if not p.stem.startswith("rig-")))
    return (
        text.replace("SESSION", str(root))
        .replace("PARENT", str(root.parent))
        .replace("SOURCE", str(root))
        .replace("CONFIGS", str(configs_dir()))
        .replace("PROFILES", profiles)
    )


@contextlib.contextmanager
def tmpfs(where: Path, size_kb: int):
    """A tmpfs mounted at ``where`` (root only); unmounted afterwards."""
    where.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(where)], check=True)
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def fill(folder: Path) -> None:
    """Write zeros into ``folder`` until its file system is full (to the last byte)."""
    fd = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        for size in (1 << 20, 4096, 1):
            with contextlib.suppress(OSError):
                while os.write(fd, b"\0" * size) == size:
                    pass
    finally:
        os.close(fd)


def can_mount() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount") is not None


def invoke(args: list[str], capfd) -> tuple[int, str, BaseException | None]:
    """Run ``p3d args`` in this process: (exit code, stderr with what C libraries printed, exception)."""
    from typer.testing import CliRunner

    from pipeline.cli import app

    capfd.readouterr()
    result = CliRunner().invoke(app, args)
    native = capfd.readouterr()
    return result.exit_code, result.stderr + native.err, result.exception


def invoke_with_fsize_limit(args: list[str], limit_bytes: int) -> tuple[int, str]:
    """Run ``p3d args`` in a child process under RLIMIT_FSIZE (Python ignores SIGXFSZ, so a write past
    the limit fails with EFBIG)."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", *args],
        capture_output=True,
        text=True,
        preexec_fn=limit,
        env=env,
        cwd=ROOT,
        timeout=300,
    )
    return proc.returncode, proc.stderr


def render_catalogue() -> str:
    """``docs/errors.md``, from :data:`CASES`."""
    lines = [
        "# Bad input: what p3d says",
        "",
        "Generated from `tests/test_errors_catalogue.py` (`.venv/bin/python tests/test_errors_catalogue.py > "
        "docs/errors.md`); a test runs every case and keeps this page equal to the table.",
        "",
        "Every problem a user can fix is one line on stderr, `error: <file> [<key>]: <what is wrong>`, and an "
        "exit code: **2** bad input (session, views, images, calibration, config), **3** a stage cannot run on "
        "what it was given (a damaged file under work/ included), **6** the machine refused a write (disk "
        "full, read-only, a size limit), **7** the session is in use by another p3d process (`--no-wait`), "
        "**1** anything else p3d reports (4 and 5 are the capture's device errors, `docs/capture.md`). Nothing is half-written in any case: outputs are written under a temporary "
        "name and renamed, the stamp last, so the earlier outputs and stamps stay as they were (each case's test "
        "checks that no file under the session changed). `--debug` shows the traceback instead. In a message, "
        f"`{FIGURE}` stands for a figure the command measured on the data.",
        "",
        "Decisions the cases rely on:",
        "",
        '- **Strict types** in session.json, view.json and calibration.json: no `"3"` or `true` for an '
        'integer, no `"yes"` for a bool, no NaN or Infinity anywhere; an integer is a valid number.',
        "- **Unknown keys** in session.json, view.json and calibration.json are kept and ignored (other tools "
        "add their own); in config files and `--set` they are errors (a misspelt parameter must not be silently "
        "ignored).",
        "- **Physical calibration**, checked when a session is opened (every `run`, stage and `status`): focal "
        "lengths within 0.1 … 100 × the image's longer side (fields of view 157° … 0.57°), the principal point "
        "within one image size of the image (projectors often have it at their edge), skew below fx, R a "
        "rotation (|RᵀR − I| ≤ 1e-6, det +1), the turntable axis a unit vector, sizes equal to session.json's.",
        "- **Angles**: `angle_deg` finite and within ±3600° (ten turns; a capture records the table's angle "
        "from its start). Image sides at most 100 000 pixels, view indices 0 … 999.",
        "- **Images**: PNG (TIFF also read), the size from the header checked before decoding (a forged size "
        "allocates nothing), the chunks' lengths before any view is computed; libpng's own messages are "
        "swallowed so that ours is the only line.",
        "- **Config files** are at most 1 MiB, UTF-8, without YAML aliases, nested at most 32 deep; every number "
        "finite. Manifests are at most 16 MiB and nested at most 200 deep.",
        "- A view missing between others (000, 002) is accepted: views are numbered in capture order and a "
        "deleted bad view leaves a gap.",
        "- **Read-only media**: a processed session can be inspected and run when everything is fresh (nothing "
        "is rewritten unless it changes).",
        "",
        f"{len(CASES)} cases. `SESSION` is the session folder, `PARENT` its parent (where a merge's other passes "
        "and the merge folder lie), `SOURCE` a capture folder to import, `CONFIGS` the shipped configs folder.",
        "",
    ]
    group = None
    for case in CASES:
        if case.group != group:
            group = case.group
            lines += [f"## {group}", "", "| case | command | exit | message |", "|---|---|---|---|"]
        args = " ".join(a if " " not in a and len(a) < 60 else repr(a[:40] + "…") for a in case.args)
        message = f"`error: {case.message}`".replace("|", "\\|") if case.message else "(accepted)"
        what = case.what + (f" (folder `{case.folder}`)" if case.folder != "s" else "")
        lines.append(f"| {what} | `p3d {args}` | {case.code} | {message} |")
        if case is CASES[-1] or CASES[CASES.index(case) + 1].group != group:
            lines.append("")
    # An argument that is not UTF-8 (a lone surrogate) is shown as its escape.
    return "\n".join(lines).encode("utf-8", "backslashreplace").decode("utf-8")


# -- the tests -----------------------------------------------------------------------------------

import pytest  # noqa: E402


@pytest.fixture(scope="module")
def bases(tmp_path_factory) -> dict[str, Path]:
    """The raw two-view session and the same with decode and cloud run (read-only: copied per case)."""
    from pipeline import actions

    root = tmp_path_factory.mktemp("catalogue")
    raw = root / "raw"
    shutil.copytree(
        SAMPLE,
        raw,
        ignore=shutil.ignore_patterns(
            "work", "exports", *[v.name for v in (SAMPLE / "views").iterdir() if v.name not in VIEWS]
        ),
    )
    processed = root / "processed"
    shutil.copytree(raw, processed)
    actions.run(processed, ["decode", "cloud"])
    return {"raw": raw, "processed": processed}


def _place(case: Case, bases: dict[str, Path], where: Path) -> Path:
    root = where / case.folder
    if case.base == "source":
        root.mkdir(parents=True)
    else:
        shutil.copytree(bases[case.base], root, symlinks=True)
    case.setup(root)
    return root


#: p3d's own progress lines (``register: fresh (1/1)``, ``decode view 000: fresh (1/2)``): a merge brings
#: its passes up to date before it finds what is wrong with them, and says so as it goes.
PROGRESS = re.compile(r"^(decode|cloud|register|align|fuse|simplify|mesh|export|render)( view \d{3})?: .*\(\d+/\d+\)$")


def without_progress(err: str) -> str:
    return "".join(line for line in err.splitlines(keepends=True) if not PROGRESS.match(line.rstrip("\n")))


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_case(case: Case, bases, tmp_path, capfd):
    stack = contextlib.ExitStack()
    with stack:
        where = tmp_path
        if case.disk in ("full", "readonly") and can_mount():
            size = 4 * sum(p.stat().st_size for p in bases[case.base].rglob("*") if p.is_file()) // 1024 + 1024
            where = stack.enter_context(tmpfs(tmp_path / "mnt", size))
        elif case.disk == "full":
            pytest.skip("a full disk needs a tmpfs, and mounting one needs root")
        root = _place(case, bases, where)
        if case.disk == "full":
            fill(where)
        elif case.disk == "readonly":
            if can_mount():
                subprocess.run(["mount", "-o", "remount,ro", str(where)], check=True)
            else:
                subprocess.run(["chmod", "-R", "a-w", str(root)], check=True)
                stack.callback(subprocess.run, ["chmod", "-R", "u+w", str(root)], check=False)
        # A merge's case: nothing beside the session changes either (no merge folder, the other passes intact).
        around = (lambda: {p.name: snapshot(p) for p in where.iterdir()}) if case.group == "Merge" else dict
        before, before_around = snapshot(root), around()
        args = [substitute(a, root) for a in case.args]
        if case.disk == "fsize":
            code, err, exc = *invoke_with_fsize_limit(args, 64 * 1024), None
        else:
            code, err, exc = invoke(args, capfd)
        err = without_progress(err)
        assert exc is None or isinstance(exc, SystemExit), f"uncaught {type(exc).__name__}: {exc}"
        assert "Traceback" not in err, err
        if case.message:
            expected = f"error: {substitute(case.message, root)}\n"
            if FIGURE in expected:  # a measured figure: any number there
                pattern = re.escape(expected).replace(re.escape(FIGURE), r"[0-9]+(?:\.[0-9]+)?")
                assert re.fullmatch(pattern, err), err
            else:
                assert err == expected, err
        else:
            assert "error" not in err, err
        assert code == case.code, err
        assert snapshot(root) == before, "the session changed"
        assert around() == before_around, "a folder beside the session changed"
        if case.base == "source":
            assert not (root / "out").exists() and not (root.parent / "out").exists()


def _stamps_vouch_for_their_outputs(root: Path) -> None:
    """Every stamp names outputs that exist with the size it recorded; no temporary is left."""
    for stamp_path in (root / "work").rglob("*.stamp.json"):
        stamp = json.loads(stamp_path.read_text())
        for rel, size in stamp["output_sizes"].items():
            assert (root / rel).stat().st_size == size, (stamp_path, rel)
    leftovers = [p for p in root.rglob("*") if ".tmp-" in p.name]
    assert not leftovers, leftovers


@pytest.mark.skipif(not can_mount(), reason="a full disk needs a tmpfs, and mounting one needs root")
def test_a_full_disk_at_any_fill_level_is_one_clear_line(bases, tmp_path, capfd):
    """decode --force with 0 bytes … 1.5 outputs' worth of space free: each run succeeds or
    stops with the one-line DiskError; either way every stamp still vouches for its outputs."""
    npz = bases["processed"] / "work" / "decode" / "view-000.npz"
    size = npz.stat().st_size
    codes = []
    for level, free in enumerate((0, 4096, size // 2, size + 8192, 3 * size // 2, 3 * size)):
        with tmpfs(
            tmp_path / f"mnt{level}",
            4 * sum(p.stat().st_size for p in bases["processed"].rglob("*") if p.is_file()) // 1024 + 1024,
        ) as where:
            root = where / "s"
            shutil.copytree(bases["processed"], root)
            fill(where)
            os.truncate(where / "filler", max(0, (where / "filler").stat().st_size - free))
            code, err, exc = invoke(["decode", str(root), "--force"], capfd)
            assert exc is None or isinstance(exc, SystemExit), f"free {free}: uncaught {exc!r}"
            lines = [line for line in err.splitlines() if not line.startswith("decode view")]
            if code == 0:
                assert not lines, err
            else:
                assert code == 6 and len(lines) == 1 and "no space left on the device" in lines[0], err
                assert lines[0].startswith(f"error: {root}/work/"), err
            _stamps_vouch_for_their_outputs(root)
            codes.append(code)
    assert codes[0] == 6 and codes[-1] == 0, codes  # the levels do span failure and success


def test_library_noise_is_swallowed_and_the_rest_kept(capfd):
    """What C code prints during an image read: libpng's lines go, anything else comes out after."""
    from pipeline.decode.images import native_stderr_quiet

    capfd.readouterr()
    with native_stderr_quiet():
        os.write(2, b"libpng warning: iCCP: known incorrect sRGB profile\n")
        with native_stderr_quiet():  # nested (another reader thread)
            os.write(2, b"[ WARN:0@0.048] global grfmt_png.cpp:792 readFromStreamOrBuffer\n")
        os.write(2, b"something else\n")
    os.write(2, b"after\n")
    assert capfd.readouterr().err == "something else\nafter\n"


def test_catalogue_covers_the_issue():
    """At least 40 cases, names unique, every kind of bad input the issue lists present."""
    assert len(CASES) >= 40
    assert len({c.name for c in CASES}) == len(CASES)
    groups = {c.group for c in CASES}
    assert {"Images", "Views", "session.json", "calibration.json", "Config", "Paths", "Disk", "Merge"} <= groups
    assert all("\n" not in c.message for c in CASES)


def test_doc_matches_the_table():
    doc = ROOT / "docs" / "errors.md"
    assert doc.read_text(encoding="utf-8") == render_catalogue(), (
        "docs/errors.md is out of date: .venv/bin/python tests/test_errors_catalogue.py > docs/errors.md"
    )


if __name__ == "__main__":
    print(render_catalogue(), end="")
