"""Reading small text files of untrusted origin (manifests, configs) with one-line errors."""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import P3dError


def read_small_text(
    path: Path | str,
    max_bytes: int,
    error: type[P3dError],
    kind: str,
    missing: str = "file is missing",
    folder: str = "a file",
) -> str:
    """The UTF-8 text of ``path``, read once and never more than ``max_bytes + 1`` bytes.

    Raises ``error`` naming the file, in one line, when it is a folder (``folder``: what it should
    have been), missing (``missing``),
    unreadable, over ``max_bytes`` (``kind``: what such a file is, e.g. "a manifest") or not
    UTF-8 (with the first bad byte and its offset).
    """
    path = Path(path)
    if path.is_dir():
        raise error(f"is a folder, not {folder}", path)
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except FileNotFoundError:
        raise error(missing, path) from None
    except OSError as exc:
        raise error(f"cannot be read ({exc.strerror or exc})", path) from None
    if len(data) > max_bytes:
        raise error(f"is larger than {max_bytes >> 20} MiB; not {kind}", path)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})", path) from None
