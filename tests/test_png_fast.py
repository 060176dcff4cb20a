"""The fast grey-PNG decoder against OpenCV's libpng, and the files it must leave to OpenCV."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from pipeline.decode.images import read_image
from pipeline.decode.png_fast import decode_grey_png
from pipeline.errors import SessionError

SIGNATURE = b"\x89PNG\r\n\x1a\n"


def chunk(kind: bytes, data: bytes, crc: int | None = None) -> bytes:
    crc = zlib.crc32(kind + data) if crc is None else crc
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)


def paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def filtered(image: np.ndarray, filters: list[int]) -> bytes:
    """The PNG's raw scanlines of (H, W) uint8/uint16, each row with its own filter type
    (the encoder side of the PNG specification, written out plainly)."""
    bpp = image.dtype.itemsize
    rows = image.astype(image.dtype.newbyteorder(">")).view(np.uint8).reshape(image.shape[0], -1)
    out = bytearray()
    for r, kind in enumerate(filters):
        row = rows[r].astype(int)
        prior = rows[r - 1].astype(int) if r else np.zeros_like(row)
        line = []
        for i, x in enumerate(row):
            a = row[i - bpp] if i >= bpp else 0
            b = prior[i]
            c = prior[i - bpp] if i >= bpp else 0
            pred = [0, a, b, (a + b) // 2, paeth(a, b, c)][kind]
            line.append((x - pred) & 255)
        out += bytes([kind]) + bytes(line)
    return bytes(out)


def make_png(
    image: np.ndarray,
    filters: list[int] | None = None,
    *,
    piece: int | None = None,
    before: bytes = b"",
    interlace: int = 0,
    colour: int = 0,
    stream: bytes | None = None,
) -> bytes:
    h, w = image.shape
    filters = filters if filters is not None else [r % 5 for r in range(h)]
    depth = 8 * image.dtype.itemsize
    header = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, interlace)
    data = zlib.compress(filtered(image, filters), 6) if stream is None else stream
    piece = piece or len(data)
    idat = b"".join(chunk(b"IDAT", data[i : i + piece]) for i in range(0, len(data), piece))
    return SIGNATURE + chunk(b"IHDR", header) + before + idat + chunk(b"IEND", b"")


def damaged(stream: bytes) -> bytes:
    """A zlib stream with its header intact and its compressed data flipped (inflate or
    the Adler-32 check fails)."""
    return stream[:6] + bytes(b ^ 0x55 for b in stream[6:])


def opencv(data: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None
    return image


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_every_filter_gives_opencvs_pixels(dtype):
    rng = np.random.default_rng(7)
    high = 256 if dtype == np.uint8 else 65536
    # Smooth structure and noise: predictions that are right, wrong and wrapping.
    base = np.add.outer(np.arange(23) * 9, np.arange(37) * 5)
    image = ((base + rng.integers(0, high, size=base.shape)) % high).astype(dtype)
    # Every filter on every kind of row, the first row (no prior) included.
    for filters in ([r % 5 for r in range(23)], [(r + 2) % 5 for r in range(23)], [4] * 23, [3] * 23):
        data = make_png(image, filters, piece=97, before=chunk(b"tEXt", b"Comment\0p3d"))
        fast = decode_grey_png(np.frombuffer(data, np.uint8))
        assert fast is not None
        reference = opencv(data)
        assert fast.dtype == reference.dtype == dtype
        np.testing.assert_array_equal(fast, reference)
        np.testing.assert_array_equal(fast, image)


def test_opencvs_own_files_and_bytes_input():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, size=(64, 80), dtype=np.uint8)
    ok, encoded = cv2.imencode(".png", image)
    assert ok
    for data in (encoded.ravel(), encoded.tobytes()):
        np.testing.assert_array_equal(decode_grey_png(data), image)


@pytest.mark.parametrize(
    "case",
    ["rgb", "interlaced", "transparency", "bad idat crc", "bad ihdr crc", "damaged stream", "short stream", "filter 5"],
)
def test_files_it_leaves_to_opencv(case):
    image = np.arange(12 * 10, dtype=np.uint8).reshape(12, 10)
    data = {
        "interlaced": lambda: make_png(image, interlace=1),
        "transparency": lambda: make_png(image, before=chunk(b"tRNS", b"\0\5")),
        "damaged stream": lambda: make_png(image, stream=damaged(zlib.compress(filtered(image, [1] * 12)))),
        "short stream": lambda: make_png(image, stream=zlib.compress(filtered(image, [1] * 12)[:-10])),
        "filter 5": lambda: make_png(image, stream=zlib.compress(b"\5" + filtered(image, [1] * 12)[1:])),
    }.get(case, lambda: make_png(image))()
    if case == "rgb":
        ok, encoded = cv2.imencode(".png", np.dstack([image] * 3))
        data = encoded.tobytes()
    elif case == "bad idat crc":
        at = data.index(b"IDAT") + 4
        data = data[:at] + bytes([data[at] ^ 1]) + data[at + 1 :]
    elif case == "bad ihdr crc":
        data = data[:8] + chunk(b"IHDR", data[16:29], crc=0) + data[33:]
    assert decode_grey_png(np.frombuffer(data, np.uint8)) is None


def test_read_image_fast_and_fallback_agree_with_opencv(tmp_path):
    rng = np.random.default_rng(11)
    grey = rng.integers(0, 256, size=(30, 40), dtype=np.uint8)
    path = tmp_path / "grey.png"
    path.write_bytes(make_png(grey))
    np.testing.assert_array_equal(read_image(path, 40, 30), grey)
    colour = rng.integers(0, 256, size=(30, 40, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "colour.png"), colour)
    np.testing.assert_array_equal(read_image(tmp_path / "colour.png", 40, 30, "green"), colour[:, :, 1])
    # A damaged grey file is refused by both paths: OpenCV's words, naming the file.
    path.write_bytes(make_png(grey, stream=damaged(zlib.compress(filtered(grey, [1] * 30)))))
    with pytest.raises(SessionError, match="grey.png"):
        read_image(path, 40, 30)
