"""Numbers to ASCII with numpy: the text formats (XYZ, OBJ, ASCII STL, DXF, IGES) build their
lines from these blocks instead of formatting one value at a time in Python.

A *block* is an ``(n, w)`` uint8 array holding one ASCII field per row, right-aligned, the
unused bytes on the left set to 0 ("holes"). Blocks and constant byte strings are joined
side by side into records (:func:`join`); :func:`squeeze` drops the holes to give the
text, :func:`left_justify` and :func:`right_justify` turn a record into a fixed-width field
padded with spaces (IGES). 2 M points × 6 values format in about a second.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

_ZERO, _DOT, _MINUS, _SPACE = ord("0"), ord("."), ord("-"), ord(" ")
#: Largest magnitude accepted once scaled to an integer (well inside int64).
_MAX_SCALED = 10**17


def fixed(values: np.ndarray, decimals: int) -> np.ndarray:
    """Fixed-point text of every value, like ``f"{v:.{decimals}f}"``.

    values : (n,) or (n, k) float (or int); must be finite.
    decimals : digits after the point (0: an integer, no point).
    Returns (n, w) or (n, k, w) uint8: one right-aligned field per value, 0 where unused.
    The scaled magnitude ``|v| · 10^d`` is rounded to the nearest integer (``np.rint``), so
    a value can differ from Python's correctly rounded text by one unit in the last place at
    an exact tie; a value that rounds to zero is written without a sign.
    """
    v = np.asarray(values)
    if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
        raise ValueError("cannot write non-finite numbers (NaN or infinity) as text")
    if v.dtype.kind in "iu" and decimals == 0:
        q = np.abs(v.astype(np.int64))
    else:
        q = np.rint(np.abs(v.astype(np.float64)) * 10.0**decimals)
        if q.size and q.max() >= _MAX_SCALED:
            raise ValueError(f"a value of magnitude {np.abs(v).max():.3g} is too large for {decimals}-decimal text")
        q = q.astype(np.int64)
    neg = (v < 0) & (q > 0)
    # Digits of each value: at least decimals + 1, so that 0.5 reads "0.500000".
    ndig = np.full(q.shape, decimals + 1, dtype=np.int64)
    top = int(q.max()) if q.size else 0
    power = 10 ** (decimals + 1)
    while power <= top:
        ndig += q >= power
        power *= 10
    most = int(ndig.max()) if q.size else decimals + 1
    point = 1 if decimals else 0
    width = most + point + (1 if neg.any() else 0)
    # Narrow integers divide faster; most coordinates in micrometres fit 32 bits.
    rest = q.astype(np.int32) if top < 2**31 else q
    # Built column-major (one contiguous plane per character), transposed once at the end.
    planes = np.zeros((width,) + q.shape, dtype=np.uint8)
    col = width - 1
    for j in range(most):
        if point and j == decimals:
            planes[col] = _DOT
            col -= 1
        quotient = rest // 10
        planes[col] = rest - quotient * 10 + _ZERO
        if j > decimals:  # a leading zero is a hole
            planes[col][ndig <= j] = 0
        rest = quotient
        col -= 1
    if neg.any():
        sign_col = width - 1 - point - ndig
        index = np.nonzero(neg)
        planes[(sign_col[index],) + index] = _MINUS
    return np.ascontiguousarray(np.moveaxis(planes, 0, -1))


def integers(values: np.ndarray) -> np.ndarray:
    """Decimal text of integers: (n,) or (n, k) int → (n, w) or (n, k, w) uint8 block."""
    return fixed(np.asarray(values), 0)


def join(n: int, parts: Sequence[bytes | np.ndarray]) -> np.ndarray:
    """Records side by side: each part a constant byte string or an (n, w) block (or (n, k, w),
    taken as k fields one after the other). Returns (n, total width) uint8."""
    cols = []
    for part in parts:
        if isinstance(part, (bytes, bytearray)):
            cols.append(np.broadcast_to(np.frombuffer(bytes(part), dtype=np.uint8), (n, len(part))))
        else:
            part = np.asarray(part, dtype=np.uint8)
            cols.append(part.reshape(n, -1))
    return np.concatenate(cols, axis=1)


def fields(block: np.ndarray, separator: bytes) -> list[bytes | np.ndarray]:
    """The k fields of an (n, k, w) block with ``separator`` between them, as parts for :func:`join`."""
    parts: list[bytes | np.ndarray] = []
    for i in range(block.shape[1]):
        if i:
            parts.append(separator)
        parts.append(block[:, i])
    return parts


def squeeze(records: np.ndarray) -> bytes:
    """The text of records with their holes dropped (row after row)."""
    flat = records.reshape(-1)
    return flat[flat != 0].tobytes()


def left_justify(records: np.ndarray, width: int) -> np.ndarray:
    """Each record's characters moved to the left of a ``width``-wide field padded with spaces.

    Raises ValueError when a record is longer than ``width``.
    """
    mask = records != 0
    count = mask.sum(axis=1)
    if count.size and count.max() > width:
        raise ValueError(f"a record of {int(count.max())} characters does not fit a {width}-column field")
    out = np.full((len(records), width), _SPACE, dtype=np.uint8)
    # The i-th character of the text goes to row r, column i - (characters before row r).
    before = np.cumsum(count) - count
    where = np.arange(int(count.sum())) + np.repeat(np.arange(len(records)) * width - before, count)
    out.reshape(-1)[where] = records[mask]
    return out


def right_justify(block: np.ndarray, width: int) -> np.ndarray:
    """A right-aligned (n, w) block as an (n, width) field padded with spaces on the left.

    Raises ValueError when a value needs more than ``width`` characters.
    """
    n, w = block.shape
    if w > width:
        used = block[:, : w - width]
        if np.any(used != 0):
            raise ValueError(f"a value needs more than {width} columns")
        block = block[:, w - width :]
        w = width
    out = np.full((n, width), _SPACE, dtype=np.uint8)
    out[:, width - w :] = np.where(block == 0, _SPACE, block)
    return out


def chunks(n: int, size: int):
    """(start, stop) ranges covering 0 … n in steps of ``size`` (one empty range when n is 0)."""
    if n == 0:
        yield 0, 0
        return
    for start in range(0, n, size):
        yield start, min(n, start + size)
