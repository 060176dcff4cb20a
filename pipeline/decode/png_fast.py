"""Grey PNGs decoded in about half libpng's time: libdeflate's inflate, a compiled unfilter.

A view's PNG decoding is most of its work (20 images of 2048×1536, ~27 ms each through
OpenCV's libpng), and nearly all of that is zlib's inflate. libdeflate inflates the same
stream about 2.5x faster (it releases the GIL, so the reader threads still run side by
side) and the five PNG row filters are a short compiled loop. The result is the very
array OpenCV gives (``cv2.IMREAD_UNCHANGED``): ``tests/test_png_fast.py`` checks it
pixel for pixel on every filter, 8 and 16 bits, split and unsplit image data.

Only the plain kind of file cameras and the virtual rig write goes this way: grey
(colour type 0), 8 or 16 bits, not interlaced, with no chunk that could change what
libpng returns (transparency, palette, significant bits, …). Anything else, and any
file with something wrong in it (a failed CRC or Adler-32, a short or overlong stream,
an unknown filter), gets None: the caller decodes it with OpenCV as before, which then
also words the error.
"""

from __future__ import annotations

import deflate
import numpy as np

from pipeline.jit import kernel

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Chunks that leave the pixels OpenCV returns as they are (text, time, physical size).
_HARMLESS = frozenset({b"tEXt", b"zTXt", b"iTXt", b"tIME", b"pHYs"})


def decode_grey_png(data: np.ndarray | bytes) -> np.ndarray | None:
    """The pixels of a plain grey PNG, or None (module docstring: then use OpenCV).

    data : the file's bytes, (n,) uint8 or bytes.
    Returns (H, W) uint8 or uint16 (native byte order), as ``cv2.imdecode(data,
    cv2.IMREAD_UNCHANGED)`` gives it.
    """
    buf = np.ascontiguousarray(np.frombuffer(data, np.uint8) if isinstance(data, bytes) else data).data
    n = len(buf)
    if n < 8 + 25 or bytes(buf[:8]) != _SIGNATURE:
        return None
    pos = 8
    header: bytes | None = None
    pieces: list[memoryview] = []
    last_was_idat = False
    while True:
        if pos + 12 > n:
            return None
        length = int.from_bytes(buf[pos : pos + 4], "big")
        kind = bytes(buf[pos + 4 : pos + 8])
        end = pos + 12 + length
        if length > 0x7FFFFFFF or end > n:
            return None
        body = buf[pos + 8 : pos + 8 + length]
        if kind in (b"IHDR", b"IDAT", b"IEND"):
            # libpng refuses a critical chunk whose CRC fails: so must this path.
            if deflate.crc32(buf[pos + 4 : pos + 8 + length]) != int.from_bytes(buf[end - 4 : end], "big"):
                return None
            if kind == b"IHDR":
                if header is not None or pos != 8 or length != 13:
                    return None
                header = bytes(body)
            elif kind == b"IDAT":
                if header is None or (pieces and not last_was_idat):
                    return None  # image data must be one run of chunks
                pieces.append(body)
            else:
                break
        elif kind not in _HARMLESS or header is None:
            return None
        last_was_idat = kind == b"IDAT"
        pos = end
    if header is None or not pieces:
        return None
    width, height = int.from_bytes(header[:4], "big"), int.from_bytes(header[4:8], "big")
    depth, colour, compression, filtering, interlace = header[8:13]
    if colour != 0 or depth not in (8, 16) or compression or filtering or interlace or not (width and height):
        return None
    bpp = depth // 8
    stride = width * bpp
    expected = height * (stride + 1)
    stream = pieces[0] if len(pieces) == 1 else b"".join(pieces)
    try:
        raw = deflate.zlib_decompress(stream, expected)
    except deflate.DeflateError:
        return None
    if len(raw) != expected:
        return None
    out = np.empty((height, stride), np.uint8)
    if not _unfilter(np.frombuffer(raw, np.uint8), height, stride, bpp, out):
        return None
    if bpp == 2:
        return out.view(">u2").astype(np.uint16)
    return out


@kernel
def _unfilter(raw, height, stride, bpp, out):  # pragma: no cover - compiled
    """Undo the PNG row filters (None, Sub, Up, Average, Paeth) of raw (height · (stride + 1),)
    into out (height, stride); False at an unknown filter type. The bytes to the left are
    carried in locals (``bpp`` of them): a reload of the byte just stored would wait on it."""
    for r in range(height):
        src = r * (stride + 1) + 1
        kind = raw[src - 1]
        row = out[r]
        prior = out[r - 1] if r > 0 else out[r]  # (not read on row 0)
        if kind == 0 or (kind == 2 and r == 0):
            for i in range(stride):
                row[i] = raw[src + i]
        elif kind == 2:
            for i in range(stride):
                row[i] = (np.int32(raw[src + i]) + np.int32(prior[i])) & 255
        elif kind > 4:
            return False
        elif bpp == 1:
            _unfilter_row(raw, src, stride, kind, r > 0, prior, row, 0, 1)
        else:  # each byte lane of a sample (high, low) is filtered on its own
            for lane in range(bpp):
                _unfilter_row(raw, src, stride, kind, r > 0, prior, row, lane, bpp)
    return True


@kernel(inline="always")
def _unfilter_row(raw, src, stride, kind, has_prior, prior, row, lane, bpp):  # pragma: no cover - compiled
    """Sub (1), Average (3) or Paeth (4) on the bytes lane, lane + bpp, … of one row."""
    a = np.int32(0)  # the byte to the left, as unfiltered
    c = np.int32(0)  # the byte above that one
    for i in range(lane, stride, bpp):
        x = np.int32(raw[src + i])
        if kind == 1:
            a = (x + a) & 255
        else:
            b = np.int32(prior[i]) if has_prior else np.int32(0)
            if kind == 3:
                a = (x + ((a + b) >> 1)) & 255
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                if pa <= pb and pa <= pc:
                    pred = a
                elif pb <= pc:
                    pred = b
                else:
                    pred = c
                a = (x + pred) & 255
            c = b
        row[i] = a
