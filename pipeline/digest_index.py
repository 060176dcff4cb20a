"""The digests of a session's captured files, kept by their stat signature as git's index does.

``work/raw-digests.json`` maps each captured file (path relative to the session) to its
sha256 and the signature it had when hashed: size, modification and change times (ns),
inode and device. A file whose signature is unchanged is not read again, so ``p3d status``
on a session of 200 MB of images costs a ``stat`` per file. Copying or moving the session
changes the inodes: everything is hashed once more, then trusted again.

Racy entries (git's term): a file changed within the timestamp granularity of its hashing
could keep its signature. An entry is trusted only if the file's times are older than the
moment its hashing began by :data:`RACY_NS`; a younger one is hashed again next time.

The index is a cache, never a source of truth: unreadable, it is rebuilt; unwritable (a
read-only session), the digests are computed and used all the same.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from pipeline.cache import digest_file, write_bytes_atomic
from pipeline.errors import DiskError

INDEX_NAME = "raw-digests.json"
INDEX_FORMAT = "p3d-raw-digests/1"
#: How much older than its hashing a file must be for its entry to be trusted, ns (covers
#: coarse file-system clocks: 2 s on FAT, a scheduler tick elsewhere).
RACY_NS = 2_000_000_000


def _signature(st: os.stat_result) -> list[int]:
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev]


class DigestIndex:
    """Digests of captured files under ``root``, cached in ``work_dir/raw-digests.json``.

    verify : hash every file again, trusting no entry (``p3d status --verify``).
    """

    def __init__(self, root: Path, work_dir: Path, verify: bool = False):
        self.root = Path(root)
        self.path = Path(work_dir) / INDEX_NAME
        self.verify = verify
        self.hashed = 0  #: files read and hashed by this object
        self._changed = False
        self._entries: dict[str, list] = {}
        try:
            doc = json.loads(self.path.read_bytes())
            if isinstance(doc, dict) and doc.get("format") == INDEX_FORMAT and isinstance(doc.get("entries"), dict):
                self._entries = doc["entries"]
        except (OSError, ValueError):
            pass  # no index yet, or a damaged one: rebuilt as files are hashed

    def digest(self, path: Path) -> str:
        """sha256 of ``path``'s content, from the index when its signature is unchanged.

        Raises OSError (FileNotFoundError) as :func:`os.stat` does.
        """
        path = Path(path)
        try:
            rel = path.relative_to(self.root).as_posix()
        except ValueError:  # outside the session: not indexed
            self.hashed += 1
            return digest_file(path)
        st = os.stat(path)
        sig = _signature(st)
        entry = self._entries.get(rel)
        if (
            not self.verify
            and isinstance(entry, list)
            and len(entry) == 3
            and entry[0] == sig
            and max(st.st_mtime_ns, st.st_ctime_ns) + RACY_NS < entry[1]
        ):
            return entry[2]
        started = time.time_ns()
        digest = digest_file(path)
        self.hashed += 1
        after = _signature(os.stat(path))
        # Changed while being read: not recorded, so it is hashed again next time.
        if after == sig:
            new = [sig, started, digest]
            if new != entry:
                self._entries[rel] = new
                self._changed = True
        return digest

    def save(self) -> bool:
        """Write the index if it changed (atomically); False when it could not be written."""
        if not self._changed:
            return True
        doc = {"format": INDEX_FORMAT, "entries": dict(sorted(self._entries.items()))}
        try:
            if not self.path.parent.is_dir():
                return False  # no work/ yet: nothing computed, nothing worth keeping
            write_bytes_atomic(self.path, json.dumps(doc, separators=(",", ":")).encode(), durable=False)
        except (OSError, DiskError):  # atomic writes report the machine's refusal as DiskError
            return False  # a read-only session: inspected all the same
        self._changed = False
        return True
