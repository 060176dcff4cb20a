"""Write a whole new session folder, or nothing: build it under a hidden name, rename it into place."""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from pathlib import Path
from typing import Iterator

from pipeline.errors import SessionError


@contextlib.contextmanager
def staged_folder(dest: Path) -> Iterator[Path]:
    """Yield an empty sibling folder of ``dest``; on success it is renamed to ``dest``.

    On any error (or interruption) the sibling is deleted, so ``dest`` either appears
    complete or not at all. Raises :class:`SessionError` when ``dest`` already exists
    or its parent folder does not.
    """
    dest = Path(dest)
    if dest.exists() or dest.is_symlink():
        raise SessionError("already exists; import into a new session folder", dest)
    if not dest.parent.is_dir():
        raise SessionError("parent folder does not exist", dest.parent)
    tmp = dest.parent / f".{dest.name}.tmp-{secrets.token_hex(4)}"
    tmp.mkdir()
    try:
        yield tmp
        if dest.exists():  # appeared while we were building: never replace it
            raise SessionError("appeared while the import ran; nothing was written", dest)
        os.rename(tmp, dest)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
