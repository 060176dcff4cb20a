"""Content digests, canonical JSON and atomic writes: the one place that knows the cache.

A stage output is written to ``<name>.tmp-<random><suffix>`` and renamed into place with
``os.replace``; its provenance stamp is written the same way, last, so a stamp
on disk proves that every output it lists is whole.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
from pathlib import Path
from typing import Any, Callable, Iterator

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
        save: Callable[..., None] = np.savez_compressed if compressed else np.savez
        save(tmp, **arrays)


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """Load an .npz written by :func:`write_npz_atomic` (never with pickle)."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}
