"""Reading a view's pattern images: checked, one channel, in parallel.

PNG decoding is the floor of a view's work (about 27 ms an image at 2048×1536), and
OpenCV releases the GIL while it decodes, so images are read in a small thread pool
and handed over as each one arrives (:func:`iter_view_images`): the caller decodes
the first images while the others are still being read.
"""

from __future__ import annotations

from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Iterator, Sequence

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
    """Read one pattern image and check it.

    Returns (height, width) uint8 or uint16. Raises :class:`SessionError` naming the
    file when it is missing, unreadable, not a decodable image, not 8/16-bit, or
    not ``width`` × ``height`` pixels.
    """
    path = Path(path)
    # The common case straight from the file (no copy of its bytes first); anything
    # that fails is read again below to say what is wrong.
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None  # (OpenCV warns on a missing file)
    if image is not None and image.dtype in (np.uint8, np.uint16) and image.shape[:2] == (height, width):
        return select_channel(image, channel, path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise SessionError("image is missing", path) from None
    except OSError as exc:
        raise SessionError(f"cannot read image: {exc.strerror or exc}", path) from None
    try:
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    except cv2.error as exc:
        raise SessionError(f"cannot decode image ({exc.err or 'corrupt data'})", path) from None
    if image is None:
        raise SessionError("cannot decode image: the file is empty, truncated or not an image", path)
    if image.dtype not in (np.uint8, np.uint16):
        raise SessionError(f"image samples are {image.dtype}; expected 8-bit or 16-bit", path)
    found_h, found_w = image.shape[:2]
    if (found_w, found_h) != (width, height):
        raise SessionError(
            f"image is {found_w}×{found_h} pixels; expected {width}×{height} (the camera size in session.json)",
            path,
        )
    return select_channel(image, channel, path)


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
    first_path: Path | None = None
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
                    if dtype is None:
                        dtype, first_path = image.dtype, paths[index]
                    elif image.dtype != dtype:
                        assert first_path is not None  # set with dtype
                        raise SessionError(
                            f"image is {_bits(image.dtype)}-bit but {first_path.name} is {_bits(dtype)}-bit; "
                            "all images of a view must have one bit depth",
                            paths[index],
                        )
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
        raise SessionError(f"image is {w}×{h} pixels; expected {width}×{height} (the camera size in session.json)", path)
    if depth not in (8, 16) or colour not in (0, 2, 4, 6):
        raise SessionError(f"PNG is {depth}-bit with colour type {colour}; expected 8- or 16-bit grey or RGB", path)
