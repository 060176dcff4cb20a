"""Running independent pieces of one job on a few threads.

numpy, OpenCV and the compiled kernels (``pipeline.jit``, ``nogil``) release the GIL on
large arrays, so threads share the cores without processes and without copying data.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Sequence, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def _cores() -> int:
    """The cores this process may use: ``P3D_THREADS`` when set (a batch worker's share of
    the machine, set by ``p3d batch``), else the machine's."""
    share = os.environ.get("P3D_THREADS", "").strip()
    if share.isdigit() and int(share) > 0:
        return int(share)
    return os.cpu_count() or 1


#: Cores this process may use (see :func:`_cores`).
CORES = _cores()
#: Threads a job splits into by default: its cores, at most 2 (the target device has 2;
#: more pieces only add hand-offs there).
DEFAULT_THREADS = max(1, min(2, CORES))


def run_parallel(
    work: Callable[[T], R], items: Sequence[T], threads: int = DEFAULT_THREADS, name: str = "p3d"
) -> list[R]:
    """``[work(item) for item in items]``, on up to ``threads`` threads (in order)."""
    if threads > 1 and len(items) > 1:
        with ThreadPoolExecutor(max_workers=min(threads, len(items)), thread_name_prefix=name) as pool:
            return list(pool.map(work, items))
    return [work(item) for item in items]


def split_range(n: int, parts: int) -> list[tuple[int, int]]:
    """``parts`` contiguous (start, stop) ranges covering 0 … n, of nearly equal size
    (fewer when n is small; one empty range when n is 0)."""
    parts = max(1, min(int(parts), n))
    edges = [n * i // parts for i in range(parts + 1)]
    return list(zip(edges[:-1], edges[1:]))
