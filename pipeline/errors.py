"""The one exception family of p3d.

Every problem the user can fix (a bad file, a bad option) is raised as a
:class:`P3dError` naming the file and what is wrong; ``pipeline.cli`` turns it
into a one-line message and a non-zero exit code, no traceback.
"""

from __future__ import annotations

import errno
import re
from pathlib import Path


class P3dError(Exception):
    """A problem with the input that the user can fix.

    Parameters
    ----------
    message : what is wrong, as a sentence.
    path : the file or folder at fault, if any.
    key : the key inside that file (dotted), if any.
    """

    exit_code = 1

    def __init__(self, message: str, path: Path | str | None = None, key: str | None = None):
        self.message = message
        self.path = Path(path) if path is not None else None
        self.key = key
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = f"{self.path}"
            if self.key:
                where += f" [{self.key}]"
            where += ": "
        elif self.key:
            where = f"{self.key}: "
        return where + self.message


class SessionError(P3dError):
    """A session folder, manifest or captured image is missing or malformed."""

    exit_code = 2


class CalibrationError(P3dError):
    """calibration.json is missing, malformed or physically impossible."""

    exit_code = 2


class ConfigError(P3dError):
    """A config file or a --set option is malformed or names an unknown key."""

    exit_code = 2


class StageError(P3dError):
    """A stage cannot run: its inputs are missing, empty or inconsistent."""

    exit_code = 3


class DiskError(P3dError):
    """Writing an output failed for a reason of the machine, not of the input: the disk is
    full, the folder is read-only, a size limit (``ulimit -f``) was reached. Nothing is
    half-written (outputs go to a temporary name first), so earlier outputs stay valid.
    Exit code 6 (4 and 5 are the capture's device errors)."""

    exit_code = 6


#: errno → what it means for a write, in words.
WRITE_PROBLEMS: dict[int, str] = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "the disk quota is exhausted",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EFBIG: "the file would exceed the size limit (ulimit -f)",
}


def write_failed(exc: OSError, path: Path | str | None = None) -> DiskError | None:
    """The :class:`DiskError` for an ``OSError`` raised while writing ``path``; None when
    ``exc`` is not one of :data:`WRITE_PROBLEMS` (then it is a bug, not the machine)."""
    problem = WRITE_PROBLEMS.get(exc.errno) if exc.errno is not None else None
    if problem is None:
        return None
    target = path or exc.filename
    if target is not None:  # name the file the user knows, not its temporary sibling (cache.temporary_name)
        target = Path(target)
        target = target.with_name(_TEMPORARY.sub("", target.name))
    return DiskError(f"cannot write: {problem}; earlier outputs are untouched", target)


_TEMPORARY = re.compile(r"\.tmp-[0-9a-f]{8}")


def one_line(text: object, limit: int = 200) -> str:
    """``text`` as one line of at most ``limit`` characters (for messages quoting foreign text)."""
    flat = " ".join(str(text).split())
    return flat if len(flat) <= limit else flat[: limit - 1] + "…"


def validation_problem(exc) -> tuple[str | None, str]:
    """(dotted key, message) of the first problem in a pydantic ``ValidationError``.

    One wording for every typed file (manifests, calibration, configs): a missing key,
    an unknown key, or pydantic's own message for a wrong value followed by the value
    found (shortened). The key is None for a problem with the whole document.
    """
    first = exc.errors()[0]
    key = ".".join(str(p) for p in first["loc"]) or None
    kind = first["type"]
    if kind == "missing":
        return key, "missing required key"
    if kind == "extra_forbidden":
        return key, "unknown key"
    msg = "holds a non-finite number" if kind == "finite_number" else first["msg"]
    if kind.startswith("json_"):
        return key, one_line(msg)
    if (
        "input" in first
        and not isinstance(first["input"], (dict, list))
        and kind not in ("value_error", "assertion_error")
    ):
        msg += f", got {one_line(repr(first['input']), 40)}"
    if kind == "value_error" and msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    return key, one_line(msg)
