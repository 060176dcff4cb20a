"""Reading a view's pattern images: checked, one channel, in parallel.

PNG decoding is the floor of a view's work (about 27 ms an image at 2048×1536 through
OpenCV, about 11 ms for the plain grey PNGs that ``pipeline.decode.png_fast`` takes), and
both release the GIL while they decode, so images are read in a small thread pool
and handed over as each one arrives (:func:`iter_view_images`): the caller decodes
the first images while the others are still being read.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
import zlib
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any, Iterator, Literal, Sequence

import cv2
import numpy as np

from pipeline.decode.params import Channel
from pipeline.errors import SessionError

#: Index of each colour in OpenCV's BGR order.
_BGR_INDEX = {"blue": 0, "green": 1, "red": 2}


def select_channel(image: np.ndarray, channel: Channel, path: Path | str = "") -> np.ndarray:
    """One channel of an image as OpenCV decodes it.

    image : (H, W) or (H, W, C) uint8/uint16, colour in BGR(A) order (OpenCV's).
    channel : "green", "red", "blue" or "gray" (luma of BGR); ignored for
        single-channel images, and for gray+alpha images the gray plane is used.
    Returns (H, W) contiguous array of the same dtype.
    """
    if image.ndim == 2:
        return image
    n = image.shape[2]
    if n == 1 or n == 2:
        return np.ascontiguousarray(image[:, :, 0])
    if n not in (3, 4):
        raise SessionError(f"image has {n} channels; expected 1, 3 or 4", path)
    if channel == "gray":
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if n == 3 else cv2.COLOR_BGRA2GRAY)
    return np.ascontiguousarray(image[:, :, _BGR_INDEX[channel]])


def read_image(path: Path | str, width: int, height: int, channel: Channel = "green") -> np.ndarray:
    """Read one pattern image (PNG, or TIFF) and check it.

    Returns (height, width) uint8 or uint16. Raises :class:`SessionError` naming the
    file, in one line, when it is missing, unreadable, not a PNG or TIFF, declares
    another size than ``width`` × ``height`` (checked in the header, before anything is
    allocated, so a forged size costs nothing), is truncated or damaged, or is not
    8/16-bit. What libpng or libtiff would print about a damaged file is swallowed
    (:func:`native_stderr_quiet`): our message is the only one.
    """
    path = Path(path)
    data = _read_bytes(path)
    kind = _check_header(data, path, width, height)
    # Plain grey PNGs (what cameras and the virtual rig write) decode in half the time
    # without libpng; anything else, or anything wrong, goes through OpenCV as before.
    # (Imported here: it brings numba, which the commands that only check headers never need.)
    from pipeline.decode.png_fast import decode_grey_png

    image = decode_grey_png(data) if kind == "png" else None
    if image is None:
        with native_stderr_quiet():
            try:
                image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
            except cv2.error:
                image = None
    if image is None:
        problem = png_damage(data) if kind == "png" else None
        raise SessionError(f"cannot decode image: {problem or 'the compressed pixel data is damaged'}", path)
    if image.dtype not in (np.uint8, np.uint16):
        raise SessionError(f"image samples are {image.dtype}; expected 8-bit or 16-bit", path)
    found_h, found_w = image.shape[:2]
    if (found_w, found_h) != (width, height):
        raise SessionError(
            f"image is {found_w}×{found_h} pixels; expected {width}×{height} (the camera size in session.json)",
            path,
        )
    return select_channel(image, channel, path)


def _read_bytes(path: Path) -> np.ndarray:
    """The file's bytes, (n,) uint8; SessionError for a missing, unreadable or empty file."""
    if path.is_dir():
        raise SessionError("is a folder, not an image", path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise SessionError("image is missing", path) from None
    except OSError as exc:
        raise SessionError(f"cannot read image: {exc.strerror or exc}", path) from None
    if not data.size:
        raise SessionError("cannot decode image: the file is empty", path)
    return data


def _check_header(data: np.ndarray, path: Path, width: int, height: int) -> str:
    """``"png"`` or ``"tiff"`` after checking the size the header declares (and, for a PNG,
    that its chunks are whole); SessionError otherwise."""
    head = data[:64].tobytes()
    if head.startswith(_PNG_SIGNATURE):
        if len(head) < 33 or head[12:16] != b"IHDR":
            raise SessionError("cannot decode image: the PNG header is truncated or damaged", path)
        w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        kind = "png"
    elif head[:4] in (b"II*\0", b"MM\0*"):
        w, h = _tiff_size(data, path)
        kind = "tiff"
    else:
        raise SessionError("is not a PNG image (nor a TIFF): bad signature", path)
    if (w, h) != (width, height):
        raise SessionError(
            f"image is {w}×{h} pixels; expected {width}×{height} (the camera size in session.json)", path
        )
    if kind == "png":
        problem = png_damage(data, check_crc=False)
        if problem:
            raise SessionError(f"cannot decode image: {problem}", path)
    return kind


def png_damage(data: np.ndarray | bytes, check_crc: bool = True) -> str | None:
    """What is structurally wrong with a PNG's bytes (a chunk running past the end of the
    file, a missing IEND, a failed CRC when ``check_crc``), or None if nothing is.

    Only the 8-byte chunk headers are visited unless ``check_crc`` (then every chunk is
    checksummed: about a millisecond a megabyte).
    """
    buf = np.asarray(data, dtype=np.uint8).reshape(-1).data if not isinstance(data, bytes) else memoryview(data)
    n, pos = len(buf), len(_PNG_SIGNATURE)
    while True:
        if pos + 12 > n:
            return f"the PNG is truncated (it ends at byte {n} without an IEND chunk)"
        length = int.from_bytes(buf[pos : pos + 4], "big")
        kind = bytes(buf[pos + 4 : pos + 8])
        if length > 0x7FFFFFFF or pos + 12 + length > n:
            name = kind.decode("latin-1") if kind.isalpha() else repr(kind)
            return (
                f"the PNG is truncated or damaged (chunk {name} at byte {pos} declares {length} bytes, "
                f"the file ends at byte {n})"
            )
        if check_crc:
            crc = int.from_bytes(buf[pos + 8 + length : pos + 12 + length], "big")
            if zlib.crc32(buf[pos + 4 : pos + 8 + length]) != crc:
                name = kind.decode("latin-1") if kind.isalpha() else repr(kind)
                return f"the PNG is damaged (chunk {name} at byte {pos} fails its CRC check)"
        pos += 12 + length
        if kind == b"IEND":
            return None


def _tiff_size(data: np.ndarray, path: Path) -> tuple[int, int]:
    """(width, height) from a classic TIFF's first image directory; SessionError if it has none."""
    buf = data.tobytes() if data.size <= 1 << 16 else data[: 1 << 16].tobytes()
    order: Literal["little", "big"] = "little" if buf[:2] == b"II" else "big"
    bad = SessionError("cannot decode image: the TIFF header is truncated or damaged", path)
    if len(buf) < 8:
        raise bad
    ifd = int.from_bytes(buf[4:8], order)
    if ifd + 2 > data.size:
        raise bad
    block = data[ifd : ifd + 2 + 12 * 4096].tobytes()
    count = int.from_bytes(block[:2], order)
    size: dict[int, int] = {}
    for i in range(min(count, (len(block) - 2) // 12)):
        entry = block[2 + 12 * i : 14 + 12 * i]
        tag, kind = int.from_bytes(entry[:2], order), int.from_bytes(entry[2:4], order)
        if tag in (256, 257) and kind in (3, 4):
            size[tag] = int.from_bytes(entry[8:10] if kind == 3 else entry[8:12], order)
    if 256 not in size or 257 not in size:
        raise bad
    return size[256], size[257]


_QUIET_LOCK = threading.Lock()
_QUIET: dict[str, Any] = {"depth": 0, "saved": -1, "file": None}
#: Lines the image libraries print on their own; anything else captured is passed on.
_NATIVE_NOISE = (b"libpng ", b"libpng:", b"TIFF", b"OpenCV TIFF", b"[ WARN:", b"[ERROR:")


@contextlib.contextmanager
def native_stderr_quiet() -> Iterator[None]:
    """Swallow what C libraries (libpng, libtiff, OpenCV's logger) print to file descriptor 2.

    They print before we can raise (``libpng error: IHDR: CRC error``), so a user would see
    two messages for one problem. While any thread is inside, fd 2 points to a temporary
    file; when the last one leaves it is restored and whatever was captured that is not
    such library noise is written out after all.
    """
    with _QUIET_LOCK:
        if _QUIET["depth"] == 0:
            try:
                sys.stderr.flush()
            except (AttributeError, ValueError):
                pass
            if _QUIET["file"] is None:  # one file for the process: creating one per image costs
                _QUIET["file"] = tempfile.TemporaryFile()
            capture = _QUIET["file"]
            capture.seek(0)
            capture.truncate()
            _QUIET["saved"] = os.dup(2)
            os.dup2(capture.fileno(), 2)
        _QUIET["depth"] += 1
    try:
        yield
    finally:
        with _QUIET_LOCK:
            _QUIET["depth"] -= 1
            if _QUIET["depth"] == 0:
                saved, capture = _QUIET["saved"], _QUIET["file"]
                os.dup2(saved, 2)
                os.close(saved)
                capture.seek(0)
                kept = [
                    line
                    for line in capture.read().splitlines(keepends=True)
                    if not line.lstrip().startswith(_NATIVE_NOISE)
                ]
                if kept:
                    os.write(2, b"".join(kept))


def iter_view_images(
    paths: Sequence[Path | str],
    width: int,
    height: int,
    channel: Channel = "green",
    threads: int = 2,
) -> Iterator[tuple[int, np.ndarray]]:
    """Read images in parallel and yield ``(index into paths, image)`` as each arrives.

    Images arrive roughly in the order of ``paths`` (put the ones needed first, such
    as white and black, first) but not exactly. Every image has the dtype of the
    first one yielded; a file of another bit depth raises :class:`SessionError`, as
    does any bad file (:func:`read_image`). On an error, reads not yet started are
    cancelled.

    images : (height, width) uint8 or uint16 each.
    """
    paths = [Path(p) for p in paths]
    dtype: np.dtype | None = None
    seen: dict[int, np.dtype] = {}
    with ThreadPoolExecutor(max_workers=max(1, threads), thread_name_prefix="p3d-read") as pool:
        pending: dict[Future, int] = {
            pool.submit(read_image, p, width, height, channel): i for i, p in enumerate(paths)
        }
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                # Yield finished reads in path order so that ties stay deterministic.
                for future in sorted(done, key=pending.__getitem__):
                    index = pending.pop(future)
                    image = future.result()
                    seen[index] = image.dtype
                    if dtype is None:
                        dtype = image.dtype
                    elif image.dtype != dtype:
                        raise _mixed_depths(paths, seen, pending)
                    yield index, image
        finally:
            for future in pending:
                future.cancel()


def read_view_stack(
    paths: Sequence[Path | str],
    width: int,
    height: int,
    channel: Channel = "green",
    threads: int = 2,
) -> np.ndarray:
    """Read all images of a view into one array.

    Returns (len(paths), height, width) uint8 or uint16, in the order of ``paths``.
    Raises :class:`SessionError` naming the file for a missing, corrupt, wrongly
    sized or differently deep image.
    """
    stack: np.ndarray | None = None
    for index, image in iter_view_images(paths, width, height, channel, threads):
        if stack is None:
            stack = np.empty((len(paths), height, width), dtype=image.dtype)
        stack[index] = image
    if stack is None:
        return np.empty((0, height, width), dtype=np.uint8)
    return stack


def _mixed_depths(paths: list[Path], seen: dict[int, np.dtype], pending: dict[Future, int]) -> SessionError:
    """The error for a view of mixed bit depths, the same whatever order the reads finished in:
    the first file (in path order) whose depth differs from the first file's."""
    for future, index in pending.items():  # an error path: let the started reads finish
        try:
            seen[index] = future.result().dtype
        except Exception:  # noqa: BLE001 - a bad file elsewhere does not decide this message
            pass
    order = sorted(seen)
    reference = seen[order[0]]
    offender = next(i for i in order if seen[i] != reference)
    return SessionError(
        f"image is {_bits(seen[offender])}-bit but {paths[order[0]].name} is {_bits(reference)}-bit; "
        "all images of a view must have one bit depth",
        paths[offender],
    )


def _bits(dtype: np.dtype) -> int:
    return np.dtype(dtype).itemsize * 8


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_header(path: Path | str) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) of a PNG from its first 33 bytes.

    Raises SessionError naming the file when it is missing, unreadable or not a PNG.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(33)
    except FileNotFoundError:
        raise SessionError("image is missing", path) from None
    except OSError as exc:
        raise SessionError(f"cannot read image: {exc.strerror or exc}", path) from None
    if len(head) < 33 or not head.startswith(_PNG_SIGNATURE) or head[12:16] != b"IHDR":
        raise SessionError("is not a PNG image (bad signature or header)", path)
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big"), head[24], head[25]


def check_png_header(path: Path | str, width: int, height: int) -> None:
    """Check a PNG's signature, size and bit depth from its first 33 bytes.

    A cheap pre-flight over every image of a session, so that a wrong or broken
    file is reported before any view is computed. Damage further into the file
    is found when the image is decoded.
    """
    path = Path(path)
    w, h, depth, colour = png_header(path)
    if (w, h) != (width, height):
        raise SessionError(
            f"image is {w}×{h} pixels; expected {width}×{height} (the camera size in session.json)", path
        )
    if depth not in (8, 16) or colour not in (0, 2, 4, 6):
        raise SessionError(f"PNG is {depth}-bit with colour type {colour}; expected 8- or 16-bit grey or RGB", path)
    problem = _png_chunks_damage(path)
    if problem:
        raise SessionError(f"cannot decode image: {problem}", path)


def _png_chunks_damage(path: Path) -> str | None:
    """:func:`png_damage` without CRCs, reading only the chunk headers (a seek and 8 bytes each)."""
    try:
        with open(path, "rb") as f:
            n = os.fstat(f.fileno()).st_size
            pos = len(_PNG_SIGNATURE)
            while True:
                f.seek(pos)
                head = f.read(8)
                if len(head) < 8 or pos + 12 > n:
                    return f"the PNG is truncated (it ends at byte {n} without an IEND chunk)"
                length, kind = int.from_bytes(head[:4], "big"), head[4:]
                if length > 0x7FFFFFFF or pos + 12 + length > n:
                    name = kind.decode("latin-1") if kind.isalpha() else repr(kind)
                    return (
                        f"the PNG is truncated or damaged (chunk {name} at byte {pos} declares {length} bytes, "
                        f"the file ends at byte {n})"
                    )
                pos += 12 + length
                if kind == b"IEND":
                    return None
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
