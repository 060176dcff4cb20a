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
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, Callable, Iterator

from pipeline.errors import P3dError, StageError, one_line, write_failed

if TYPE_CHECKING:  # numpy is imported where arrays are read or written: p3d status needs none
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
    return path.with_name(f"{path.stem}{TEMPORARY_MARK}{secrets.token_hex(4)}{path.suffix}")


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path to write; rename it onto ``path`` only if the block succeeds.

    A full disk, a read-only folder or a file-size limit raises :class:`DiskError` naming
    ``path`` (``path`` itself is then untouched).
    """
    path = Path(path)
    tmp = temporary_name(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        disk = write_failed(exc, path)
        if disk is None:
            raise
        raise disk from None
    finally:
        with contextlib.suppress(OSError):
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
    import numpy as np

    for name, arr in arrays.items():
        if np.asarray(arr).dtype == object:
            raise TypeError(f"array {name!r} has dtype object; it would need pickle to load")
    with atomic_path(path) as tmp:
        # Straight to the file: an in-memory copy first costs as much as the write.
        save: Callable[..., None] = np.savez_compressed if compressed else np.savez
        save(tmp, **arrays)


#: Largest .npz member accepted, bytes: a cache file of today's sessions holds ~20 MB; a
#: forged header declaring more is refused before numpy allocates it.
MAX_NPZ_MEMBER_BYTES = 4 << 30


def load_npz(path: Path, error: type[P3dError] = StageError) -> dict[str, np.ndarray]:
    """Load an .npz written by :func:`write_npz_atomic` (never with pickle).

    Raises ``error`` naming the file, in one line, when it is missing, not a zip archive,
    damaged (a member's CRC, a truncated member), holds something other than ``.npy``
    arrays, or a member's header declares a shape its bytes cannot hold. Every member is
    read whole and checked here, not lazily later.
    """
    path = Path(path)
    try:
        with open_input(path) as f, zipfile.ZipFile(f) as archive:
            members = archive.infolist()
            out: dict[str, np.ndarray] = {}
            for info in members:
                name = info.filename
                if not name.endswith(".npy") or info.flag_bits & 0x1:
                    raise error(f"holds {name!r}, which is not an .npy array", path)
                if info.file_size > MAX_NPZ_MEMBER_BYTES:
                    raise error(
                        f"member {name!r} declares {info.file_size} bytes, over the "
                        f"{MAX_NPZ_MEMBER_BYTES >> 30} GiB limit",
                        path,
                    )
                with archive.open(info) as member:
                    out[name[:-4]] = _read_npy_member(member, info.file_size, name, path, error)
            return out
    except FileNotFoundError:
        raise error("file is missing", path) from None
    except IsADirectoryError:
        raise error("is a folder, not an .npz file", path) from None
    except P3dError:
        raise
    except (
        zipfile.BadZipFile,
        zipfile.LargeZipFile,
        EOFError,
        ValueError,
        OSError,
        OverflowError,
        NotImplementedError,
        RuntimeError,
        zlib.error,
    ) as exc:
        raise error(f"is damaged or not an .npz file ({one_line(exc, 100)})", path) from None


def _read_npy_member(member, size: int, name: str, path: Path, error: type[P3dError]) -> np.ndarray:
    """One ``.npy`` member: header parsed, declared size checked against ``size``, then read."""
    import numpy as np

    version = np.lib.format.read_magic(member)
    read_header = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}.get(
        version
    )
    if read_header is None:
        raise error(f"member {name!r} has .npy format version {version}, which p3d does not write", path)
    shape, fortran, dtype = read_header(member, max_header_size=10000)
    if dtype.hasobject:
        raise error(f"member {name!r} holds Python objects (it would need pickle)", path)
    count = int(np.prod(shape, dtype=object))
    header_end = member.tell()
    if count * dtype.itemsize != size - header_end:
        raise error(
            f"member {name!r} declares {shape} {dtype} ({count * dtype.itemsize} bytes) but holds "
            f"{size - header_end} bytes",
            path,
        )
    array = np.empty(count, dtype=dtype)
    if count and member.readinto(array.view(np.uint8).data) != count * dtype.itemsize:
        raise error(f"member {name!r} is truncated", path)
    if member.read(1):  # also makes zipfile check the member's CRC, at its end
        raise error(f"member {name!r} is longer than its header says", path)
    return array.reshape(shape[::-1]).T if fortran else array.reshape(shape)


def require_arrays(
    data: dict[str, np.ndarray],
    schema: dict[str, tuple[str, int]],
    path: Path,
    error: type[P3dError] = StageError,
    same_length: tuple[str, ...] = (),
    finite: tuple[str, ...] = (),
) -> None:
    """Check arrays loaded by :func:`load_npz` against what their writer stores.

    schema : name → (dtype kind(s), ndim), e.g. ``"f"`` and 1 for a float vector (``"iu"``
        for any integer; ``"U"`` text). same_length : names that must share their first axis.
    finite : float arrays that may hold no NaN or infinity. Raises ``error`` naming the
    file and the array.
    """
    import numpy as np

    for name, (kinds, ndim) in schema.items():
        if name not in data:
            raise error(f"lacks the array {name!r}", path)
        arr = data[name]
        if arr.dtype.kind not in kinds or arr.ndim != ndim:
            raise error(f"array {name!r} is {arr.ndim}-d {arr.dtype}; expected {ndim}-d of kind {kinds!r}", path)
    lengths = {name: len(data[name]) for name in same_length}
    if len(set(lengths.values())) > 1:
        raise error(f"arrays {', '.join(same_length)} differ in length ({', '.join(map(str, lengths.values()))})", path)
    for name in finite:
        if not np.all(np.isfinite(data[name])):
            raise error(f"array {name!r} holds NaN or infinity", path)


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
                self._hash.update(memoryview(buffer)[self._mark - start : n])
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
