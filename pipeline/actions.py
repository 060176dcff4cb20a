"""Plain functions behind the commands (OpenSfM's commands-over-actions shape).

Tests call these directly; ``pipeline.cli`` only parses options and reports.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from pipeline.all_stages import STAGES  # noqa: F401  (registers every stage)
from pipeline.config import PipelineConfig, configs_dir, resolve_config
from pipeline.errors import ConfigError
from pipeline.locking import LockHolder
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
        progress: ProgressFn | None = None, wait: bool = True,
        on_wait: Callable[[LockHolder], None] | None = None) -> list[UnitResult]:
    """Run ``names`` (stages, in order) on the session at ``path``, holding its lock.

    wait / on_wait : when another process runs on the session, wait for it (``on_wait`` is
    told who it is first) or, with ``wait=False``, raise SessionBusyError at once.
    """
    session = open_session(path, calibration)
    config = session_config(session, profile, list(sets))
    return run_stages(session, config, names, force=force, progress=progress, wait=wait, on_wait=on_wait)


def status(path: Path | str, profile: str | None = None, sets: list[str] = (),
           calibration: Path | str | None = None, verify: bool = False) -> list[UnitStatus]:
    """Every unit as fresh, stale or missing; ``verify`` re-digests every file (no lock taken)."""
    session = open_session(path, calibration)
    return session_status(session, session_config(session, profile, list(sets)), verify=verify)


def load_rig(rig: str, rig_config: Path | None, session: Path | None = None, resume: bool = False):
    """The rig config to capture with, and its file: ``--rig-config``, else (on ``--resume``) the
    config recorded in the session's session.json, else ``configs/rig-<rig>.yaml``."""
    from capture.rig_config import RigConfig, load_rig_config, rig_from_mapping

    if rig_config is not None:
        return load_rig_config(rig_config), Path(rig_config)
    if resume and session is not None:
        s = Session(session)
        if s.manifest_path.is_file() and isinstance(s.manifest.rig.get("config"), dict):
            return rig_from_mapping(s.manifest.rig["config"], s.manifest_path), None
    path = configs_dir() / f"rig-{rig}.yaml"
    if path.is_file():
        return load_rig_config(path), path
    if rig == "sim":
        return RigConfig(), None
    raise ConfigError(f"unknown rig {rig!r}: no such rig config (pass --rig-config FILE)", path)


def _with_overrides(config, views: int | None, width: int | None, seed: int | None, mode: str | None,
                    step_deg: float | None, where: Path | None):
    """The rig config with the command line's overrides applied (and validated again)."""
    from capture.rig_config import dump_rig, rig_from_mapping

    data = dump_rig(config)
    plan = data["capture"]
    for key, value in (("views", views), ("mode", mode), ("step_deg", step_deg)):
        if value is not None:
            plan[key] = value
    if width is not None or seed is not None:
        if not config.simulated:
            raise ConfigError("--width and --seed are settings of the virtual rig only", where)
        sim = dict(data["sim"] or {})
        if width is not None:
            sim.update(camera_width=width, camera_height=width * 3 // 4)
        if seed is not None:
            sim["seed"] = seed
        data["sim"] = sim
    return rig_from_mapping(data, where or "--rig")


def capture_mode(path: Path | str, rig: str = "sim", rig_config: Path | None = None, resume: bool = False,
                 mode: str | None = None) -> str:
    """``auto`` or ``interactive``: how :func:`capture` with these options will run."""
    if mode is not None:
        return mode
    return load_rig(rig, rig_config, Path(path), resume)[0].capture.mode


def capture(path: Path | str, rig: str = "sim", views: int | None = None, width: int | None = None,
            seed: int | None = None, rig_config: Path | None = None,
            progress: Callable[[int, int], None] | None = None, resume: bool = False, mode: str | None = None,
            step_deg: float | None = None, process: bool = False, process_mode: str = "process",
            profile: str | None = None, sets: list[str] = (), calibration: Path | str | None = None,
            say: Callable[[str], None] | None = None, operator=None, rig_factory=None,
            board: dict | None = None):
    """Capture a session at ``path`` with a rig (``docs/capture.md``); returns a ``capture.flow.CaptureResult``.

    rig / rig_config : ``configs/rig-<rig>.yaml`` or the given file (on ``resume`` the config
    recorded in session.json unless a file is given). views, width, seed, mode, step_deg :
    overrides of the config. process : decode, cloud and register each view in the
    background while the next is captured (``profile``/``sets`` as for ``p3d run``).
    operator : who drives ``interactive`` mode (default: the terminal). rig_factory :
    builds the devices from the config (tests wrap them to inject faults). board : capture a
    calibration session of this board instead of a scan (see :func:`board_from_text`):
    interactive, the 42 gray-colrow-inv patterns, no background processing.
    """
    from capture.background import BackgroundProcessor
    from capture.devices import build_rig
    from capture.flow import CaptureFlow, CaptureResult, ConsoleOperator, prepare_session
    from capture.rig_config import dump_rig

    root = Path(path)
    config, config_file = load_rig(rig, rig_config, root, resume)
    config = _with_overrides(config, views, width, seed, mode, step_deg, config_file)
    if board is not None:
        if config.simulated:
            raise ConfigError("the virtual rig renders calibration sessions with `p3d capture-calibration`")
        if config.capture.mode != "interactive":
            raise ConfigError("a calibration capture is interactive (--interactive): the operator moves the "
                              "board between views")
        if process:
            raise ConfigError("--process runs the scan stages; a calibration session is calibrated with "
                              "`p3d calibrate` after the capture")
    if process:
        resolve_config(profile, None, list(sets or ()))  # a bad --set fails now, not in the worker
    if rig_factory is not None:
        devices = rig_factory(config)
    else:
        cal = calibration
        if cal is None and resume and not config.simulated and Session(root).calibration_path.is_file():
            cal = Session(root).calibration_path  # the session keeps the calibration it was captured with
        devices = build_rig(config, config_file, None if cal is None else Path(cal))
    plan_record = {"capture": {"mode": config.capture.mode, "views": config.capture.views,
                               "step_deg": config.capture.step_deg},
                   "config": dump_rig(config)}
    plan = prepare_session(root, devices, config.capture, resume, plan_record, board=board)
    total = config.capture.views
    if plan.first >= total:
        if say:
            say(f"{root} already has {plan.first} of {total} views; nothing to capture")
        return CaptureResult(path=root, views=[], angles=[], last_view_at=None)
    processor = None
    if process:
        processor = BackgroundProcessor(root, profile, tuple(sets or ()), mode=process_mode).start()
        if plan.first > 0:
            processor.view_added(plan.first - 1)  # the views kept from before --resume
    flow = CaptureFlow(devices, plan, config.capture, processor=processor, say=say, progress=progress)
    try:
        devices.open()
        try:
            if devices.hooks is not None:
                devices.hooks.begin_session(root, resume)
            if config.capture.mode == "auto":
                result = flow.run_auto(total, config.capture.step_deg)
            else:
                result = flow.run_interactive(total, operator or ConsoleOperator())
        finally:
            devices.close()
    except BaseException:
        if processor is not None:
            processor.stop()
        raise
    if processor is not None:
        result.processing = processor.finish()
    return result


def board_from_text(text: str) -> dict:
    """``"9x6x20"`` (inner corners across, down; square side in mm) → session.json's ``board``."""
    import re

    match = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*x\s*(\d+(?:\.\d*)?)\s*", text)
    if not match or int(match.group(1)) < 2 or int(match.group(2)) < 2 or float(match.group(3)) <= 0:
        raise ConfigError(f"--board {text!r} must look like 9x6x20: inner corners across and down (at least 2 "
                          "each), then the square side in mm")
    return {"type": "chessboard", "inner_corners": [int(match.group(1)), int(match.group(2))],
            "square_mm": float(match.group(3))}


def capture_calibration_sim(path: Path | str, width: int = 2048, seed: int = 0, free_views: int = 14,
                            table_angles_deg: tuple[float, ...] = (-40.0, -20.0, 0.0, 20.0, 40.0),
                            progress: Callable[[int, int], None] | None = None) -> Path:
    """Render a calibration session (pattern set gray-colrow-inv) with the virtual rig.

    width : camera width in pixels (height 3/4 of it, same field of view); free_views : hand-held
    board poses; table_angles_deg : turntable angles of the board-on-table views (none: no axis).
    The true calibration goes beside the session, in ``<session>.truth/truth.json``.
    """
    from capture.sim.calibration_session import capture_calibration_session
    from capture.sim.params import SimRigParams

    if width < 256 or width % 4:
        raise ConfigError(f"--width {width}: the virtual camera needs a width of at least 256 that divides by 4")
    if free_views + len(table_angles_deg) < 3:
        raise ConfigError("a calibration needs at least 3 board poses (free views plus table views)")
    params = SimRigParams(camera_width=width, camera_height=width * 3 // 4, seed=seed)
    return capture_calibration_session(Path(path), params, free_views=free_views,
                                       table_angles_deg=tuple(table_angles_deg), progress=progress)
