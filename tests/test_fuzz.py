"""Seeded fuzzing of every loader of untrusted input.

Each loader gets a valid file of its format and ``CASES_PER_LOADER`` damaged versions of it
(bytes inverted, cut short, bytes inserted, a span repeated, and forged headers: huge
counts, sizes and nesting). For every one the loader must either return data that holds
its format's invariants, or raise p3d's own error (a :class:`~pipeline.errors.P3dError`)
whose message names the file. Anything else (a ``KeyError``, ``zipfile.BadZipFile``,
``RecursionError``, ``UnicodeDecodeError``, …) fails the test, as does a case that takes
more than :data:`MAX_SECONDS` or raises the process's resident memory by more than
:data:`MAX_ALLOC_BYTES` (forged sizes must be checked against the file before allocating).

A watchdog (``faulthandler.dump_traceback_later``) ends the run with a traceback should a
case hang in C code, where no Python timer could interrupt it.
"""

from __future__ import annotations

import faulthandler
import json
import os
import re
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest

from pipeline.errors import P3dError

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "sessions" / "sample-bust"
#: The seed and the cases per loader; ``P3D_FUZZ_SEED`` / ``P3D_FUZZ_CASES`` change them for a
#: longer run by hand (CI runs the defaults: 14 loaders × 100 cases).
SEED = int(os.environ.get("P3D_FUZZ_SEED", 20261222))
CASES_PER_LOADER = int(os.environ.get("P3D_FUZZ_CASES", 100))
#: Longest a single case may take, seconds.
MAX_SECONDS = 10.0
#: Most a single case may raise the process's peak resident memory, bytes. The largest valid
#: input here decodes to 0.2 MB; a forged header that made a loader allocate what it
#: declares would take gigabytes.
MAX_ALLOC_BYTES = 256 << 20


# -- mutations -------------------------------------------------------------------------------------


def flip(rng, data: bytes) -> bytes:
    out = bytearray(data)
    for _ in range(int(rng.integers(1, 9))):
        i = int(rng.integers(len(out)))
        out[i] ^= int(rng.integers(1, 256))
    return bytes(out)


def truncate(rng, data: bytes) -> bytes:
    return data[: int(rng.integers(len(data)))]


def insert(rng, data: bytes) -> bytes:
    i = int(rng.integers(len(data) + 1))
    return data[:i] + rng.bytes(int(rng.integers(1, 64))) + data[i:]


def repeat(rng, data: bytes) -> bytes:
    i = int(rng.integers(len(data)))
    j = min(len(data), i + int(rng.integers(1, 4096)))
    return data[:j] + data[i:j] * int(rng.integers(1, 4)) + data[j:]


def overwrite_number(rng, data: bytes) -> bytes:
    """Replace one run of ASCII digits by a huge, negative or non-numeric value."""
    runs = [m.span() for m in re.finditer(rb"\d+", data[: 1 << 16])]
    if not runs:
        return flip(rng, data)
    a, b = runs[int(rng.integers(len(runs)))]
    value = [
        b"9" * 5000,
        b"4294967295",
        b"18446744073709551616",
        b"-1",
        b"0",
        b"1e308",
        b"NaN",
        b"Infinity",
        b"2147483648",
        b'"3"',
        b"true",
        b"[]",
    ][int(rng.integers(12))]
    return data[:a] + value + data[b:]


GENERIC = (flip, truncate, insert, repeat, overwrite_number)


def mutate(rng, data: bytes, forgeries: tuple[Callable, ...]) -> tuple[str, bytes]:
    ops = GENERIC + forgeries
    op = ops[int(rng.integers(len(ops)))]
    return op.__name__, op(rng, data)


# -- forged headers, by format ---------------------------------------------------------------------


def deep_json(rng, data: bytes) -> bytes:
    depth = int(rng.choice([300, 5000, 100000]))
    return b'{"deep": ' + b"[" * depth + b"]" * depth + b", " + data.lstrip()[1:]


def nan_json(rng, data: bytes) -> bytes:
    return re.sub(rb"\d+\.\d+", [b"NaN", b"Infinity", b"-Infinity", b"1e400"][int(rng.integers(4))], data, count=1)


def deep_yaml(rng, data: bytes) -> bytes:
    depth = int(rng.choice([40, 5000]))
    return data + b"\nextra: " + b"[" * depth + b"]" * depth + b"\n"


def alias_yaml(rng, data: bytes) -> bytes:
    return data + b"\nx: &a [1, 1, 1, 1]\ny: &b [*a, *a, *a, *a]\nz: [*b, *b, *b, *b]\n"


def non_finite_yaml(rng, data: bytes) -> bytes:
    return re.sub(
        rb": \d+(\.\d+)?", [b": .nan", b": .inf", b": -.inf", b": 1e999"][int(rng.integers(4))], data, count=1
    )


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def huge_png(rng, data: bytes) -> bytes:
    """IHDR declaring up to 2^31 − 1 pixels a side, with a correct CRC."""
    w, h = (int(v) for v in rng.choice([1 << 16, (1 << 31) - 1, 0, 513], size=2))
    ihdr = struct.pack(">II", w, h) + data[24:29]
    return data[:8] + png_chunk(b"IHDR", ihdr) + data[33:]


def huge_chunk_png(rng, data: bytes) -> bytes:
    """The first IDAT's length field set to ~2 GiB."""
    i = data.find(b"IDAT") - 4
    return data[:i] + struct.pack(">I", int(rng.choice([0x7FFFFFFF, 0xFFFFFFFF, 1 << 24]))) + data[i + 4 :]


def huge_tiff(rng, data: bytes) -> bytes:
    """The first IFD's width and height tags set to ~2^31."""
    out = bytearray(data)
    order = "<" if data[:2] == b"II" else ">"
    ifd = struct.unpack(order + "I", data[4:8])[0]
    n = struct.unpack(order + "H", data[ifd : ifd + 2])[0]
    for k in range(n):
        e = ifd + 2 + 12 * k
        tag, kind = struct.unpack(order + "HH", data[e : e + 4])
        if tag in (256, 257, 273, 278, 279):  # size, strip offsets, rows per strip, strip byte counts
            value = int(rng.choice([(1 << 31) - 1, 1 << 20, 0]))
            if kind == 3:
                out[e + 8 : e + 10] = struct.pack(order + "H", min(value, 0xFFFF))
            elif kind == 4:
                out[e + 8 : e + 12] = struct.pack(order + "I", value)
    return bytes(out)


def huge_ply_count(rng, data: bytes) -> bytes:
    value = [b"99999999999999999999", b"4294967296", b"2147483647", b"0", b"1"][int(rng.integers(5))]
    return re.sub(rb"element (vertex|face) \d+", lambda m: b"element " + m.group(1) + b" " + value, data, count=1)


def npz_forged_shape(rng, data: bytes) -> bytes:
    """An .npy header inside the zip declaring a huge shape (same header length, so offsets hold)."""
    m = re.search(rb"'shape': \((\d+),\)", data)
    if not m:
        return flip(rng, data)
    digits = len(m.group(1))
    forged = str(int(rng.choice([10 ** max(digits, 12) - 1, 0, 1]))).encode()[: max(digits, 1)]
    forged = forged.ljust(digits, b"9") if len(forged) < digits else forged
    return data[: m.start(1)] + forged + data[m.end(1) :]


def npz_member_size(rng, data: bytes) -> bytes:
    """A central-directory entry declaring a ~4 GiB member."""
    i = data.find(b"PK\x01\x02")
    if i < 0:
        return flip(rng, data)
    field = i + int(rng.choice([20, 24]))  # compressed or uncompressed size
    return data[:field] + struct.pack("<I", 0xFFFFFFF0) + data[field + 4 :]


# -- loaders ---------------------------------------------------------------------------------------


@dataclass
class Loader:
    """A loader of untrusted input: ``seed`` makes a valid file in a folder and returns its path;
    ``load`` reads it and checks what it returned; ``forgeries`` are its format's own mutations."""

    name: str
    seed: Callable[[Path], Path]
    load: Callable[[Path], None]
    forgeries: tuple[Callable, ...] = ()


def _session_json(folder: Path) -> Path:
    path = folder / "session.json"
    path.write_bytes((SAMPLE / "session.json").read_bytes())
    return path


def _view_json(folder: Path) -> Path:
    path = folder / "view.json"
    path.write_bytes((SAMPLE / "views" / "001" / "view.json").read_bytes())
    return path


def _calibration_json(folder: Path) -> Path:
    path = folder / "calibration.json"
    path.write_bytes((SAMPLE / "calibration.json").read_bytes())
    return path


def _load_manifest(model_name: str):
    def load(path: Path) -> None:
        from pipeline import session as s
        from pipeline.errors import CalibrationError, SessionError

        model = getattr(s, model_name)
        error = CalibrationError if model_name == "Calibration" else SessionError
        value = s.load_json_model(path, model, error)
        assert isinstance(value, model)

    return load


def _config_yaml(folder: Path) -> Path:
    path = folder / "config.yaml"
    path.write_text(
        "decode:\n  min_contrast: 12\n  channel: green\ncloud:\n  z_min_mm: 2.5\n"
        "register:\n  distances_mm: [5.0, 2.0, 1.0]\n  iterations: 40\n# a comment\n",
        encoding="utf-8",
    )
    return path


def _load_config(path: Path) -> None:
    from pipeline.config import PipelineConfig, resolve_config

    assert isinstance(resolve_config(None, path, []), PipelineConfig)


def _set_option(folder: Path) -> Path:
    path = folder / "set.txt"
    path.write_text("decode.min_contrast=12", encoding="utf-8")
    return path


def _load_set(path: Path) -> None:
    """A --set option as the shell would pass it (bytes not UTF-8 become surrogates)."""
    from pipeline.config import resolve_config
    from pipeline.errors import ConfigError

    text = path.read_bytes().decode("utf-8", "surrogateescape")
    try:
        resolve_config(None, None, [text])
    except ConfigError as exc:  # --set names no file: the message must quote the option instead
        assert exc.path is None and ("--set" in str(exc) or exc.key), exc
        raise _Named(str(exc), path) from None


class _Named(P3dError):
    """A P3dError re-raised with the fuzzed file as its path (for loaders whose input is not a file)."""


def _png(folder: Path) -> Path:
    path = folder / "05.png"
    path.write_bytes((SAMPLE / "views" / "000" / "05.png").read_bytes())
    return path


def _load_png(path: Path) -> None:
    from pipeline.decode.images import check_png_header, read_image

    check_png_header(path, 512, 384)
    image = read_image(path, 512, 384)
    assert image.shape == (384, 512) and image.dtype in (np.uint8, np.uint16)


def _tiff(folder: Path) -> Path:
    path = folder / "05.tif"
    image = cv2.imread(str(SAMPLE / "views" / "000" / "05.png"), cv2.IMREAD_UNCHANGED)
    path.write_bytes(cv2.imencode(".tif", image)[1].tobytes())
    return path


def _load_tiff(path: Path) -> None:
    from pipeline.decode.images import read_image

    image = read_image(path, 512, 384)
    assert image.shape == (384, 512) and image.dtype in (np.uint8, np.uint16)


def _ply_binary(folder: Path) -> Path:
    from pipeline.formats.ply import write_ply

    rng = np.random.default_rng(1)
    points = rng.normal(size=(60, 3)) * 20
    normals = rng.normal(size=(60, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    faces = rng.integers(0, 60, size=(40, 3))
    return write_ply(
        folder / "cloud.ply",
        points,
        normals=normals,
        grey=rng.random(60) * 255,
        faces=faces,
        comments=("p3d fuzz seed",),
    )


def _ply_ascii(folder: Path) -> Path:
    path = folder / "ascii.ply"
    rng = np.random.default_rng(2)
    lines = [
        "ply",
        "format ascii 1.0",
        "comment hand made",
        "element vertex 30",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "element face 12",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    lines += [
        f"{x:.4f} {y:.4f} {z:.4f} {int(r)}"
        for x, y, z, r in np.column_stack([rng.normal(size=(30, 3)), rng.integers(0, 256, 30)])
    ]
    lines += ["3 " + " ".join(str(int(v)) for v in rng.integers(0, 30, 3)) for _ in range(12)]
    path.write_text("\n".join(lines) + "\n", encoding="ascii")
    return path


def _load_ply(path: Path) -> None:
    from pipeline.formats.ply import read_ply

    data = read_ply(path)
    points = data["points"]
    assert points.ndim == 2 and points.shape[1] == 3 and np.all(np.isfinite(points))
    if "faces" in data and data["faces"].size:
        assert data["faces"].min() >= 0 and data["faces"].max() < len(points)
    if "normals" in data:
        assert data["normals"].shape == points.shape


def _npz(folder: Path) -> Path:
    from pipeline.decode.observations import Observations

    rng = np.random.default_rng(3)
    n = 200
    obs = Observations(
        x=rng.random(n) * 512,
        y=np.floor(rng.random(n) * 384),
        column=rng.integers(0, 800, n),
        quality=rng.random(n).astype(np.float32),
        white=rng.random(n).astype(np.float32) * 255,
        image_shape=(384, 512),
        rejected={"weak": 3, "ambiguous": 1},
        valid_pixels=4000,
        column_preview=rng.integers(-1, 800, (6, 8)).astype(np.int16),
    )
    path = folder / "view-000.npz"
    obs.save(path)
    return path


def _load_npz(path: Path) -> None:
    from pipeline.decode.observations import Observations

    obs = Observations.load(path)
    n = len(obs)
    assert obs.y.shape == obs.column.shape == obs.quality.shape == obs.white.shape == (n,)


def _kamino_xml(folder: Path) -> Path:
    path = folder / "calibration_result.xml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("img_shape", np.array([[12.0], [16.0]]))
    fs.write("rms", 0.3)
    fs.write("cam_int", np.array([[40.0, 0, 8], [0, 40.0, 6], [0, 0, 1]]))
    fs.write("cam_dist", np.array([[0.01, -0.02, 0.0, 0.0, 0.0]]))
    fs.write("proj_int", np.array([[2400.0, 0, 1024], [0, 2400.0, 1500], [0, 0, 1]]))
    fs.write("proj_dist", np.array([[0.0, 0.0, 0.0, 0.0, 0.0]]))
    fs.write("roration", np.eye(3))
    fs.write("translation", np.array([[100.0], [0.0], [10.0]]))
    fs.release()
    return path


def _load_kamino_xml(path: Path) -> None:
    from pipeline.importers.kamino410 import read_calibration_xml
    from pipeline.session import Calibration

    assert isinstance(read_calibration_xml(path, (1024, 768), 2.0), Calibration)


def _load_import_image(path: Path) -> None:
    from pipeline.importers.kamino410 import _check_image

    _check_image(path, 512, 384)


def _poses_json(folder: Path) -> Path:
    path = folder / "poses.json"
    matrix = [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 5.0], [0, 0, 0, 1.0]]
    path.write_text(
        json.dumps(
            {
                "views": [
                    {"index": 0, "status": "registered", "matrix": matrix},
                    {"index": 1, "status": "excluded", "excluded": True, "matrix": None, "reason": "too few points"},
                ]
            },
            indent=1,
        )
    )
    return path


def _load_poses(path: Path) -> None:
    from pipeline.fuse.poses import load_poses

    poses = load_poses(path, [0, 1])
    assert set(poses) >= {0, 1}


def _load_stamp(path: Path) -> None:
    """A provenance stamp: unreadable means "recompute" (None), never an exception."""
    from pipeline.stages import read_stamp

    read_stamp(path)


LOADERS = [
    Loader("session.json", _session_json, _load_manifest("SessionManifest"), (deep_json, nan_json)),
    Loader("view.json", _view_json, _load_manifest("ViewManifest"), (deep_json, nan_json)),
    Loader("calibration.json", _calibration_json, _load_manifest("Calibration"), (deep_json, nan_json)),
    Loader("config.yaml", _config_yaml, _load_config, (deep_yaml, alias_yaml, non_finite_yaml)),
    Loader("--set", _set_option, _load_set, (non_finite_yaml,)),
    Loader("png", _png, _load_png, (huge_png, huge_chunk_png)),
    Loader("tiff", _tiff, _load_tiff, (huge_tiff,)),
    Loader("ply-binary", _ply_binary, _load_ply, (huge_ply_count,)),
    Loader("ply-ascii", _ply_ascii, _load_ply, (huge_ply_count,)),
    Loader("npz", _npz, _load_npz, (npz_forged_shape, npz_member_size)),
    Loader("kamino410-xml", _kamino_xml, _load_kamino_xml),
    Loader("kamino410-png", _png, _load_import_image, (huge_png, huge_chunk_png)),
    Loader("poses.json", _poses_json, _load_poses, (deep_json, nan_json)),
    Loader("stamp.json", _poses_json, _load_stamp, (deep_json,)),
]


# -- running ---------------------------------------------------------------------------------------


def _rss_bytes(field: str) -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    return 0


def _reset_peak() -> bool:
    """Reset the kernel's peak-RSS counter (VmHWM) of this process; False where it cannot be."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


@dataclass
class Outcome:
    accepted: int = 0
    rejected: int = 0
    unchanged: int = 0
    slowest: float = 0.0
    most_alloc: int = 0


@pytest.mark.parametrize("loader", LOADERS, ids=[ld.name for ld in LOADERS])
def test_fuzzed_loader(loader: Loader, tmp_path):
    rng = np.random.default_rng([SEED, LOADERS.index(loader)])
    good = loader.seed(tmp_path)
    loader.load(good)  # the unmutated file is read
    original = good.read_bytes()
    outcome, failures = Outcome(), []
    measure_memory = _reset_peak()
    try:
        for case in range(CASES_PER_LOADER):
            faulthandler.dump_traceback_later(MAX_SECONDS * 3, exit=True)  # re-armed for every case
            op, data = mutate(rng, original, loader.forgeries)
            if data == original:
                outcome.unchanged += 1
                continue
            path = tmp_path / f"case-{case:04d}{good.suffix}"
            path.write_bytes(data)
            if measure_memory:
                _reset_peak()
                before = _rss_bytes("VmRSS")
            started = time.perf_counter()
            try:
                loader.load(path)
                outcome.accepted += 1
            except P3dError as exc:
                outcome.rejected += 1
                if str(path) not in str(exc) or "\n" in str(exc):
                    failures.append(f"{op} #{case}: message does not name the file in one line: {exc}")
            except Exception as exc:  # noqa: BLE001 - the point of the test
                failures.append(f"{op} #{case}: uncaught {type(exc).__name__}: {str(exc)[:200]}")
            seconds = time.perf_counter() - started
            outcome.slowest = max(outcome.slowest, seconds)
            if seconds > MAX_SECONDS:
                failures.append(f"{op} #{case}: took {seconds:.1f} s")
            if measure_memory:
                grown = _rss_bytes("VmHWM") - before
                outcome.most_alloc = max(outcome.most_alloc, grown)
                if grown > MAX_ALLOC_BYTES:
                    failures.append(f"{op} #{case}: raised peak memory by {grown >> 20} MiB")
            path.unlink()
    finally:
        faulthandler.cancel_dump_traceback_later()
    print(
        f"\n{loader.name}: {CASES_PER_LOADER} cases, {outcome.rejected} rejected with p3d's error, "
        f"{outcome.accepted} read as valid data, {outcome.unchanged} mutations changed nothing; "
        f"slowest {outcome.slowest * 1e3:.0f} ms, most memory {outcome.most_alloc / 2**20:.1f} MiB"
    )
    assert not failures, "\n".join(failures[:20])
    if loader.name != "stamp.json":  # a stamp is never refused: unreadable means recompute
        assert outcome.rejected > CASES_PER_LOADER // 4  # the mutations do reach the checks


def test_at_least_a_thousand_cases():
    assert len(LOADERS) * CASES_PER_LOADER >= 1000
