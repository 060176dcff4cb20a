"""The plumbing of the line-shift decoder: memory kept between views, work split over
threads, and OpenCV's own pool switched off while a view is read and decoded.

None of it changes a result; it is here so that ``lineshift.py`` holds the method only.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager

import cv2
import numpy as np

#: Rows processed together in the per-image passes (their scratch fits in L2 cache).
STRIP_ROWS = 128


class Workspace:
    """Named arrays kept from one view to the next.

    Fresh pages cost page faults and, for numpy's large arrays (which ask for huge
    pages), kernel memory compaction: at 2048×1536 that is often more than the decode
    itself. A decoder takes a workspace in ``_start`` and gives it back when done.
    """

    _pool: list["Workspace"] = []
    _lock = threading.Lock()
    KEEP = 2  # workspaces kept for reuse (views decoded at the same time)

    def __init__(self) -> None:
        self._arrays: dict[str, np.ndarray] = {}

    @classmethod
    def acquire(cls) -> "Workspace":
        with cls._lock:
            return cls._pool.pop() if cls._pool else cls()

    def release(self) -> None:
        with self._lock:
            if len(self._pool) < self.KEEP:
                self._pool.append(self)

    def get(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        """Array ``name`` of this shape and dtype, contents undefined."""
        array = self._arrays.get(name)
        if array is None or array.shape != shape or array.dtype != dtype:
            array = self._arrays[name] = np.empty(shape, dtype)
        return array

    def zeros(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        array = self.get(name, shape, dtype)
        array.fill(0)
        return array


def release_workspaces() -> None:
    """Free the arrays kept between views (about 80 MB at 2048×1536)."""
    with Workspace._lock:
        Workspace._pool.clear()


def strip_rois(valid: np.ndarray, strip_rows: int, margin: int) -> list[tuple[slice, slice]]:
    """(rows, columns) of each strip of rows, cut to the columns holding valid pixels.

    valid : (H, W) uint8 mask. Each strip's column span is widened by ``margin``
    (at least 1) so that filters at its valid pixels stay inside; strips without a
    valid pixel are left out.
    """
    h, w = valid.shape
    rois = []
    for start in range(0, h, strip_rows):
        rows = slice(start, min(start + strip_rows, h))
        cols = np.flatnonzero(cv2.reduce(valid[rows], 0, cv2.REDUCE_MAX).ravel())
        if cols.size:
            lo, hi = max(int(cols[0]) - margin, 0), min(int(cols[-1]) + 1 + margin, w)
            if hi - lo >= 3:
                rois.append((rows, slice(lo, hi)))
    return rois


def row_bands(mask: np.ndarray, n: int) -> list[tuple[int, int]]:
    """Split rows, at strip boundaries, into up to ``n`` bands of about equal numbers
    of set pixels of ``mask`` (H, W) uint8."""
    h = mask.shape[0]
    starts = list(range(0, h, STRIP_ROWS))
    if n <= 1 or len(starts) < 2:
        return [(0, h)]
    counts = np.array([cv2.countNonZero(mask[s : s + STRIP_ROWS]) for s in starts], np.int64)
    cumulative = np.cumsum(counts)
    cuts = np.searchsorted(cumulative, cumulative[-1] * np.arange(1, n) / n, side="right")
    edges = sorted({0, h, *(starts[c] for c in cuts if 0 < c < len(starts))})
    return list(zip(edges[:-1], edges[1:]))


_cv_threads_lock = threading.Lock()
_cv_threads_users = 0
_cv_threads_saved = 0


@contextmanager
def opencv_single_threaded():
    """Run the block with OpenCV's own thread pool off (process-wide, nestable).

    While images are read, the reader threads already fill the cores; OpenCV's pool
    then only adds hand-offs and spinning workers (measured on 2 cores: decode with
    reading 308 → 270 ms, and 550 → 474 ms of CPU).
    """
    global _cv_threads_users, _cv_threads_saved
    with _cv_threads_lock:
        if _cv_threads_users == 0:
            _cv_threads_saved = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _cv_threads_users += 1
    try:
        yield
    finally:
        with _cv_threads_lock:
            _cv_threads_users -= 1
            if _cv_threads_users == 0:
                cv2.setNumThreads(_cv_threads_saved)
