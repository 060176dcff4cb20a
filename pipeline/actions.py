"""Plain functions behind ``p3d run`` and ``p3d status``: open a session, resolve its config, run or check stages.

Tests, benches and the capture's background worker call these directly; the commands in
``pipeline.commands`` only parse options and report. Capturing lives in ``capture.run``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

from pipeline.config import PipelineConfig, resolve_config
from pipeline.locking import LockHolder
from pipeline.session import Session
from pipeline.stages import ProgressFn, UnitResult, UnitStatus, run_stages, session_status


def open_session(path: Path | str, calibration: Path | str | None = None) -> Session:
    """A session, its manifest validated up front so errors name session.json first, then its
    calibration if it has one (an impossible calibration is reported now, not by a late stage)."""
    session = Session(path, calibration)
    session.manifest  # noqa: B018 - validate now
    if calibration is not None or session.calibration_path.is_file():
        session.calibration  # noqa: B018
    return session


def session_config(session: Session, profile: str | None, sets: list[str]) -> PipelineConfig:
    return resolve_config(profile, session.config_path, sets)


def run(
    path: Path | str,
    names: list[str],
    profile: str | None = None,
    sets: Sequence[str] = (),
    force: bool = False,
    calibration: Path | str | None = None,
    progress: ProgressFn | None = None,
    wait: bool = True,
    on_wait: Callable[[LockHolder], None] | None = None,
) -> list[UnitResult]:
    """Run ``names`` (stages, in order) on the session at ``path``, holding its lock.

    wait / on_wait : when another process runs on the session, wait for it (``on_wait`` is
    told who it is first) or, with ``wait=False``, raise SessionBusyError at once.
    """
    session = open_session(path, calibration)
    config = session_config(session, profile, list(sets))
    return run_stages(session, config, names, force=force, progress=progress, wait=wait, on_wait=on_wait)


def status(
    path: Path | str,
    profile: str | None = None,
    sets: Sequence[str] = (),
    calibration: Path | str | None = None,
    verify: bool = False,
) -> list[UnitStatus]:
    """Every unit as fresh, stale or missing; ``verify`` re-digests every file (no lock taken).
    A merge folder (``merge.json``, ``pipeline.merge``) reports its merge stages."""
    from pipeline.merge.session import is_merge

    if is_merge(path):
        from pipeline.merge.run import merge_status

        return merge_status(path, profile, sets, verify)
    session = open_session(path, calibration)
    return session_status(session, session_config(session, profile, list(sets)), verify=verify)
