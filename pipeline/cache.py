"""Content digests, canonical JSON and atomic writes: the one place that knows the cache.

A stage output is written to ``<name>.tmp-<random><suffix>`` and renamed into place with
``os.replace``; its provenance stamp is written the same way, last, so a stamp
on disk proves that every output it lists is whole.

Readers of cache files open them with :func:`open_input`: while the runner watches a file
(an upstream output whose digest a stamp records), the bytes are hashed as the reader
reads them, so damage on disk is found at no extra pass over the file.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import io
import json
import os
import secrets
import threading
from pathlib import Path
from typing import Any, BinaryIO, Iterator

import numpy as np

_CHUNK = 1 << 20


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no whitespace, floats as repr: equal values give equal text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def digest_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def digest_json(value: Any) -> str:
    return digest_bytes(canonical_json(value).encode())


def digest_file(path: Path) -> str:
    """sha256 of a file's content (not its name, not its time)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


#: Marks a temporary sibling: ``view-003.tmp-1a2b3c4d.ply``.
TEMPORARY_MARK = ".tmp-"


def temporary_name(path: Path) -> Path:
    """A sibling of ``path`` that no other writer will pick: ``name.tmp-<hex><suffix>``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.tmp-{secrets.token_hex(4)}{path.suffix}")


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path to write; rename it onto ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes_atomic(path: Path, data: bytes, durable: bool = True) -> None:
    """Write ``data`` to ``path`` atomically; ``durable`` also forces it to disk before the rename.

    Stamps are durable; bulk cache outputs need not be (their size is in the
    stamp, so a file that a power cut left short is seen as missing).
    """
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())


def write_text_atomic(path: Path, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: Path, value: Any) -> None:
    write_text_atomic(path, json.dumps(value, indent=2, sort_keys=True, allow_nan=False) + "\n")


def write_npz_atomic(path: Path, compressed: bool = False, **arrays: np.ndarray) -> None:
    """.npz of plain arrays (no object arrays, so it loads without pickle).

    Uncompressed by default: loading is then ~10x faster, which matters for caches
    read by every downstream stage; ``compressed`` suits archives such as truth.
    """
    for name, arr in arrays.items():
        if np.asarray(arr).dtype == object:
            raise TypeError(f"array {name!r} has dtype object; it would need pickle to load")
    with atomic_path(path) as tmp:
        # Straight to the file: an in-memory copy first costs as much as the write.
        (np.savez_compressed if compressed else np.savez)(tmp, **arrays)


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """Load an .npz written by :func:`write_npz_atomic` (never with pickle)."""
    with open_input(path) as f, np.load(f, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def remove_temporaries(path: Path) -> list[Path]:
    """Delete the temporaries of ``path`` a killed writer left (``<stem>.tmp-*``); returns them.

    Only for a file no one else is writing now (a stage output under the session lock).
    """
    path = Path(path)
    removed = []
    for leftover in path.parent.glob(glob.escape(path.stem) + TEMPORARY_MARK + "*"):
        try:
            leftover.unlink()
            removed.append(leftover)
        except FileNotFoundError:
            pass
    return removed


# -- reading with a digest ----------------------------------------------------------------

#: Absolute path → the digests its readers saw (one per complete read), while watched.
_watched: dict[str, list[str]] = {}
_watch_lock = threading.Lock()


@contextlib.contextmanager
def watch_reads(paths: list[Path]) -> Iterator[dict[str, list[str]]]:
    """While the block runs, :func:`open_input` of ``paths`` hashes what it reads.

    Yields path (as ``str(Path.absolute())``) → the sha256 of each read of it that was
    closed; the caller compares them with the digests it expects. Threads see the watch too
    (a stage may read its inputs from a pool).
    """
    keys = [str(Path(p).absolute()) for p in paths]
    seen: dict[str, list[str]] = {}
    with _watch_lock:
        for key in keys:
            seen[key] = _watched.setdefault(key, [])
    try:
        yield seen
    finally:
        with _watch_lock:
            for key in keys:
                _watched.pop(key, None)


def open_input(path: Path | str) -> BinaryIO:
    """Open a file to read, binary: hashing what is read when the runner watches it."""
    key = str(Path(path).absolute())
    with _watch_lock:
        sink = _watched.get(key)
    if sink is None:
        return open(path, "rb")
    return io.BufferedReader(_HashingReader(path, sink), buffer_size=_CHUNK)


class _HashingReader(io.RawIOBase):
    """A raw file that hashes its bytes as they are read, in any order of reads and seeks.

    Bytes are hashed once, in file order, up to a high-water mark; a read beyond the mark
    first hashes the gap (a reader that seeks forward, a zip's directory at the end). On
    close the rest of the file is hashed and the digest handed to the watch.
    """

    def __init__(self, path: Path | str, sink: list[str]):
        super().__init__()
        self._file = open(path, "rb", buffering=0)
        self._sink = sink
        self._hash = hashlib.sha256()
        self._mark = 0  # bytes [0, mark) are hashed

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return self._file.seek(offset, whence)

    def tell(self) -> int:
        return self._file.tell()

    def fileno(self) -> int:
        return self._file.fileno()

    def _hash_to(self, end: int) -> None:
        fd = self._file.fileno()
        while self._mark < end:
            chunk = os.pread(fd, min(_CHUNK, end - self._mark), self._mark)
            if not chunk:
                break
            self._hash.update(chunk)
            self._mark += len(chunk)

    def readinto(self, buffer) -> int:
        start = self._file.tell()
        n = self._file.readinto(buffer)
        if n:
            if start > self._mark:
                self._hash_to(start)
            if start + n > self._mark >= start:
                self._hash.update(memoryview(buffer)[self._mark - start:n])
                self._mark = start + n
        return n

    def close(self) -> None:
        if not self.closed:
            try:
                self._hash_to(os.fstat(self._file.fileno()).st_size)
                with _watch_lock:
                    self._sink.append(self._hash.hexdigest())
            finally:
                self._file.close()
        super().close()
