"""Plain functions behind the commands (OpenSfM's commands-over-actions shape).

Tests call these directly; ``pipeline.cli`` only parses options and reports.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from pipeline.all_stages import STAGES  # noqa: F401  (registers every stage)
from pipeline.config import PipelineConfig, configs_dir, load_yaml_mapping, resolve_config
from pipeline.errors import ConfigError, P3dError, validation_problem
from pipeline.session import Session
from pipeline.stages import ProgressFn, UnitResult, UnitStatus, run_stages, session_status


def open_session(path: Path | str, calibration: Path | str | None = None) -> Session:
    """A session, its manifest validated up front so errors name session.json first."""
    session = Session(path, calibration)
    session.manifest  # noqa: B018 - validate now
    return session


def session_config(session: Session, profile: str | None, sets: list[str]) -> PipelineConfig:
    return resolve_config(profile, session.config_path, sets)


def run(path: Path | str, names: list[str], profile: str | None = None, sets: list[str] = (),
        force: bool = False, calibration: Path | str | None = None,
        progress: ProgressFn | None = None) -> list[UnitResult]:
    """Run ``names`` (stages, in order) on the session at ``path``."""
    session = open_session(path, calibration)
    config = session_config(session, profile, list(sets))
    return run_stages(session, config, names, force=force, progress=progress)


def status(path: Path | str, profile: str | None = None, sets: list[str] = (),
           calibration: Path | str | None = None) -> list[UnitStatus]:
    session = open_session(path, calibration)
    return session_status(session, session_config(session, profile, list(sets)))


def load_rig_params(rig: str, rig_config: Path | None, overrides: dict[str, Any]):
    """The virtual rig's parameters from ``configs/rig-<rig>.yaml`` (or a given file) plus overrides."""
    from pydantic import ValidationError

    from capture.sim.params import SimRigParams

    path = rig_config or configs_dir() / f"rig-{rig}.yaml"
    data = load_yaml_mapping(path) if path.is_file() or rig_config else {}
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return SimRigParams.model_validate(data)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        raise ConfigError(msg, path, key) from exc


def capture(path: Path | str, rig: str = "sim", views: int | None = None, width: int | None = None,
            seed: int | None = None, rig_config: Path | None = None,
            progress: Callable[[int, int], None] | None = None) -> Path:
    """Capture a new session at ``path`` with the named rig."""
    if rig != "sim":
        raise P3dError(f"unknown rig {rig!r}; this build captures with: sim")
    from capture.sim.capture import capture_sim_session

    overrides: dict[str, Any] = {"views": views, "seed": seed}
    if width is not None:
        overrides.update(camera_width=width, camera_height=width * 3 // 4)
    params = load_rig_params(rig, rig_config, overrides)
    return capture_sim_session(Path(path), params, progress=progress)
