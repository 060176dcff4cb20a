"""A merge folder: its manifest (``merge.json``) and the session-like object the stage runner takes.

Layout::

    OUT/merge.json          MergeManifest: the passes, by path relative to OUT
    OUT/work/<stage>/...    align, fuse, simplify, mesh, export, render: stamps and outputs
    OUT/exports/...         the merged cloud and mesh

The passes are sessions processed on their own (each with its own calibration and registration);
the merge reads their clouds and poses where they are and writes nothing into them. The first
pass named is fixed: every merged output is in its object frame.
"""

from __future__ import annotations

import os
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field

from pipeline.errors import CalibrationError, SessionError
from pipeline.session import Session, WorkFolder, load_json_model

if TYPE_CHECKING:
    from pipeline.registry import StageSpec

MERGE_FORMAT = "p3d-merge/1"
MANIFEST_NAME = "merge.json"


class PassEntry(BaseModel):
    model_config = ConfigDict(extra="allow")

    session: str = Field(min_length=1)


class MergeManifest(BaseModel):
    """``merge.json``: the passes in order (the first is fixed), each a session by relative path."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    format: Literal["p3d-merge/1"]
    passes: list[PassEntry] = Field(min_length=2)
    created: str | None = None


def is_merge(path: Path | str) -> bool:
    """Whether ``path`` is a merge folder (holds ``merge.json``)."""
    return (Path(path) / MANIFEST_NAME).is_file()


def open_pass(manifest_path: Path, root: Path, index: int, rel: str) -> Session:
    """The pass session ``rel`` (relative to ``root``), its manifest validated; SessionError naming the
    merge manifest and the pass when it is missing or not a session."""
    key = f"passes[{index}].session"
    folder = Path(os.path.normpath(os.path.abspath(root / rel)))  # root may not exist yet (a new merge)
    if not folder.is_dir():
        what = "is a file, not a session folder" if folder.exists() else "does not exist (moved or deleted?)"
        raise SessionError(f"pass {rel}: the session {what}", manifest_path, key)
    session = Session(folder)
    if not session.manifest_path.is_file():
        raise SessionError(f"pass {rel}: not a session (no session.json)", manifest_path, key)
    try:
        session.manifest  # noqa: B018 - validate now
        if session.calibration_path.is_file():
            session.calibration  # noqa: B018
    except (SessionError, CalibrationError) as exc:
        raise SessionError(f"pass {rel}: {exc}", manifest_path, key) from None
    return session


class MergeSession(WorkFolder):
    """A merge folder as the stage runner sees a session: its own stages, work/ and exports/.

    passes : [(relative path, Session)], in manifest order. ``views`` are none: every merge stage
    is one unit for the whole merge.
    """

    def __init__(self, root: Path | str):
        self.root = Path(root)
        if not self.root.is_dir():
            raise SessionError("merge folder does not exist", self.root)

    @property
    def manifest_path(self) -> Path:
        return self.root / MANIFEST_NAME

    @cached_property
    def manifest(self) -> MergeManifest:
        manifest: MergeManifest = load_json_model(self.manifest_path, MergeManifest)
        return manifest

    @cached_property
    def passes(self) -> list[tuple[str, Session]]:
        passes = [
            (e.session, open_pass(self.manifest_path, self.root, i, e.session))
            for i, e in enumerate(self.manifest.passes)
        ]
        check_passes(self.manifest_path, passes)
        return passes

    @property
    def stages(self) -> dict[str, StageSpec]:
        from pipeline.merge.registry import MERGE_STAGES

        return MERGE_STAGES

    def relative(self, path: Path) -> str:
        """``path`` relative to the merge folder, POSIX style; a pass's files lie beside it (``../a/…``)."""
        return Path(os.path.relpath(os.path.abspath(path), os.path.abspath(self.root))).as_posix()

    def view_indices(self) -> list[int]:
        return []

    @property
    def calibration(self):  # pragma: no cover - no merge stage uses a calibration of its own
        raise SessionError("a merge has no calibration of its own: each pass keeps its own", self.manifest_path)


def check_passes(manifest_path: Path, passes: list[tuple[str, Session]]) -> None:
    """Passes that cannot be merged: the same session twice, or calibrations in different units."""
    seen: dict[str, str] = {}
    for i, (rel, s) in enumerate(passes):
        real = os.path.realpath(s.root)
        if real in seen:
            raise SessionError(
                f"pass {rel} is the same session as pass {seen[real]}", manifest_path, f"passes[{i}].session"
            )
        seen[real] = rel
    units = {rel: s.calibration.units for rel, s in passes if s.calibration_path.is_file()}
    if len(set(units.values())) > 1:
        first = next(iter(units))
        other = next(r for r, u in units.items() if u != units[first])
        raise SessionError(
            f"pass {other} is in {units[other]}, pass {first} in {units[first]}: a merge needs one unit",
            manifest_path,
            f"passes[{[r for r, _ in passes].index(other)}].session",
        )
