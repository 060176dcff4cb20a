"""The one exception family of p3d.

Every problem the user can fix (a bad file, a bad option) is raised as a
:class:`P3dError` naming the file and what is wrong; ``pipeline.cli`` turns it
into a one-line message and a non-zero exit code, no traceback.
"""

from __future__ import annotations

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


def validation_problem(exc) -> tuple[str, str]:
    """(dotted key, message) of the first problem in a pydantic ``ValidationError``.

    One wording for every typed file (manifests, calibration, configs): a missing key,
    an unknown key, or pydantic's own message for a wrong value.
    """
    first = exc.errors()[0]
    key = ".".join(str(p) for p in first["loc"]) or "(top level)"
    kind = first["type"]
    if kind == "missing":
        return key, "missing required key"
    if kind == "extra_forbidden":
        return key, "unknown key"
    return key, first["msg"]
