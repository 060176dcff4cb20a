"""Each session of a batch opened, configured, checked and planned before anything runs."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from pipeline.errors import P3dError
from pipeline.stages import PlannedUnit, check_inputs, plan_units


@dataclass
class SessionPlan:
    """One session of a batch: its folder, resolved config (as JSON data, what workers get)
    and units; or ``error`` (one line) and ``exit_code`` when it cannot run at all."""

    path: Path
    config: dict[str, Any] | None = None
    units: list[PlannedUnit] = field(default_factory=list)
    error: str | None = None
    exit_code: int = 0


def plan_session(path: Path, names: list[str], profile: str | None, sets: list[str]) -> SessionPlan:
    """Open the session, resolve its config and run the pre-flight checks (nothing is
    written); a bad session becomes a plan with its error, the others are not affected."""
    from pipeline import actions

    try:
        session = actions.open_session(path)
        config = actions.session_config(session, profile, list(sets))
        views = check_inputs(session, names)
    except P3dError as exc:
        return SessionPlan(path, error=str(exc), exit_code=exc.exit_code)
    return SessionPlan(path, config.model_dump(mode="json"), plan_units(names, views))


def plan_batch(
    paths: list[Path], names: list[str], profile: str | None = None, sets: Sequence[str] = ()
) -> list[SessionPlan]:
    """A plan per distinct session (the same folder named twice is planned once), in order."""
    seen, plans = set(), []
    for path in map(Path, paths):
        real = os.path.realpath(path)
        if real not in seen:
            seen.add(real)
            plans.append(plan_session(path, names, profile, list(sets)))
    return plans
