"""Capturing a session from start to end: the rig config and its overrides, the devices, the
per-view flow (``capture.flow``) and, optionally, processing in the background (``capture.background``).

``p3d capture`` and ``p3d capture-calibration`` call these; so do the tests and benches.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

from pipeline.config import configs_dir, resolve_config
from pipeline.errors import ConfigError
from pipeline.session import Session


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


def with_overrides(
    config,
    views: int | None,
    width: int | None,
    seed: int | None,
    mode: str | None,
    step_deg: float | None,
    where: Path | None,
    pattern_set: str | None = None,
    pattern: dict | None = None,
    object_pose: str | None = None,
):
    """The rig config with the command line's overrides applied (and validated again).

    pattern_set without ``pattern`` takes that set's default parameters (``pipeline.patterns``).
    object_pose : the virtual rig's object pose, ``upright``, ``upside-down``, ``on-side`` or
    ``random:SEED`` (``capture.sim.poses``).
    """
    from capture.rig_config import dump_rig, rig_from_mapping
    from pipeline import patterns as pattern_registry

    data = dump_rig(config)
    plan = data["capture"]
    for key, value in (("views", views), ("mode", mode), ("step_deg", step_deg)):
        if value is not None:
            plan[key] = value
    if pattern_set is not None:
        if pattern_set not in pattern_registry.MODULES:
            raise ConfigError(
                f"unknown pattern set {pattern_set!r}; known: {', '.join(pattern_registry.NAMES)}",
                None,
                "--pattern-set",
            )
        plan["pattern_set"] = pattern_set
        plan["pattern"] = pattern if pattern is not None else pattern_registry.codec_class(pattern_set).default_pattern
    elif pattern is not None:
        plan["pattern"] = pattern
    if width is not None or seed is not None or object_pose is not None:
        if not config.simulated:
            raise ConfigError("--width, --seed and --object-pose are settings of the virtual rig only", where)
        sim = dict(data["sim"] or {})
        if width is not None:
            sim.update(camera_width=width, camera_height=width * 3 // 4)
        if seed is not None:
            sim["seed"] = seed
        if object_pose is not None:
            sim.update(object_pose_fields(object_pose))
        data["sim"] = sim
    return rig_from_mapping(data, where or "--rig")


def object_pose_fields(text: str) -> dict:
    """``"upside-down"`` → ``{"object_pose": "upside-down"}``; ``"random:7"`` → a random rest pose of seed 7."""
    from capture.sim.poses import POSES

    name, sep, seed = text.partition(":")
    if name not in POSES or (sep and name != "random"):
        raise ConfigError(f"--object-pose takes {', '.join(POSES[:-1])} or random:SEED, not {text!r}")
    fields: dict = {"object_pose": name}
    if name == "random":
        try:
            fields["object_pose_seed"] = int(seed) if sep else 0
        except ValueError:
            raise ConfigError(f"--object-pose random:SEED takes an integer seed, not {seed!r}") from None
    return fields


def pattern_from_text(items: list[str]) -> dict:
    """``["steps=8", "period=8"]`` → ``{"steps": 8, "period": 8}`` (numbers where they parse)."""
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--pattern takes KEY=VALUE, not {item!r}")
        text = value.strip()
        parsed: str | int | float = text
        for kind in (int, float):
            try:
                parsed = kind(text)
                break
            except ValueError:
                pass
        out[key.strip()] = parsed
    return out


def capture_mode(
    path: Path | str, rig: str = "sim", rig_config: Path | None = None, resume: bool = False, mode: str | None = None
) -> str:
    """``auto`` or ``interactive``: how :func:`capture_session` with these options will run."""
    if mode is not None:
        return mode
    return load_rig(rig, rig_config, Path(path), resume)[0].capture.mode


def capture_session(
    path: Path | str,
    rig: str = "sim",
    views: int | None = None,
    width: int | None = None,
    seed: int | None = None,
    rig_config: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    resume: bool = False,
    mode: str | None = None,
    step_deg: float | None = None,
    process: bool = False,
    process_mode: str = "process",
    profile: str | None = None,
    sets: Sequence[str] = (),
    calibration: Path | str | None = None,
    say: Callable[[str], None] | None = None,
    operator=None,
    rig_factory=None,
    board: dict | None = None,
    pattern_set: str | None = None,
    pattern: dict | None = None,
    object_pose: str | None = None,
    colour: bool = False,
):
    """Capture a session at ``path`` with a rig (``docs/capture.md``); returns a ``capture.flow.CaptureResult``.

    rig / rig_config : ``configs/rig-<rig>.yaml`` or the given file (on ``resume`` the config
    recorded in session.json unless a file is given). views, width, seed, mode, step_deg :
    overrides of the config. process : decode, cloud and register each view in the
    background while the next is captured (``profile``/``sets`` as for ``p3d run``).
    operator : who drives ``interactive`` mode (default: the terminal). rig_factory :
    builds the devices from the config (tests wrap them to inject faults). board : capture a
    calibration session of this board instead of a scan (see :func:`board_from_text`):
    interactive, the 42 gray-colrow-inv patterns, no background processing. pattern_set,
    pattern : the scan's pattern set and its parameters (override the config's capture.pattern_set).
    object_pose : the virtual rig's object pose for this pass (:func:`object_pose_fields`).
    colour : the virtual rig only: paint the object in colour and write each view's colour
    white image (:func:`capture_colour_sim`).
    """
    from capture.background import BackgroundProcessor
    from capture.devices import build_rig
    from capture.flow import CaptureFlow, CaptureResult, ConsoleOperator, prepare_session
    from capture.rig_config import dump_rig

    root = Path(path)
    config, config_file = load_rig(rig, rig_config, root, resume)
    config = with_overrides(config, views, width, seed, mode, step_deg, config_file, pattern_set, pattern, object_pose)
    if colour:
        return capture_colour_sim(root, config, progress, resume=resume, process=process, board=board)
    if board is not None:
        if config.simulated:
            raise ConfigError("the virtual rig renders calibration sessions with `p3d capture-calibration`")
        if config.capture.mode != "interactive":
            raise ConfigError(
                "a calibration capture is interactive (--interactive): the operator moves the board between views"
            )
        if process:
            raise ConfigError(
                "--process runs the scan stages; a calibration session is calibrated with "
                "`p3d calibrate` after the capture"
            )
    if process:
        resolve_config(profile, None, list(sets or ()))  # a bad --set fails now, not in the worker
    if rig_factory is not None:
        devices = rig_factory(config)
    else:
        cal = calibration
        if cal is None and resume and not config.simulated and Session(root).calibration_path.is_file():
            cal = Session(root).calibration_path  # the session keeps the calibration it was captured with
        devices = build_rig(config, config_file, None if cal is None else Path(cal))
    plan_record = {
        "capture": {"mode": config.capture.mode, "views": config.capture.views, "step_deg": config.capture.step_deg},
        "config": dump_rig(config),
    }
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


def capture_colour_sim(root: Path, config, progress=None, resume: bool = False, process: bool = False, board=None):
    """A colour session from the virtual rig: the object in colour paint, each view's colour
    white image beside its patterns, session.json naming it, the true albedo with the truth
    (``capture.sim.capture_sim_session`` with ``SimRigParams(colour=True)``, as ``make bench-colour``
    renders). The whole session is rendered at once, so it is a new, automatic capture.
    Returns a ``capture.flow.CaptureResult``."""
    from capture.flow import CaptureResult
    from capture.sim.capture import capture_sim_session, view_angles

    if not config.simulated:
        raise ConfigError("--colour is a setting of the virtual rig only (a real rig's colour camera is not supported)")
    refused = [
        name
        for name, on in (
            ("--resume", resume),
            ("--process", process),
            ("--interactive", config.capture.mode != "auto"),
            ("--board", board is not None),
        )
        if on
    ]
    if refused:
        raise ConfigError(f"--colour renders the whole session at once; it does not take {', '.join(refused)}")
    params = config.sim_params().model_copy(update={"colour": True})
    capture_sim_session(root, params, progress, pattern_set=config.capture.pattern_set, pattern=config.capture.pattern)
    _, reported = view_angles(params)
    return CaptureResult(
        path=root, views=list(range(params.views)), angles=[float(a) for a in reported], last_view_at=None
    )


def board_from_text(text: str) -> dict:
    """``"9x6x20"`` (inner corners across, down; square side in mm) → session.json's ``board``."""
    import re

    match = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*x\s*(\d+(?:\.\d*)?)\s*", text)
    if not match or int(match.group(1)) < 2 or int(match.group(2)) < 2 or float(match.group(3)) <= 0:
        raise ConfigError(
            f"--board {text!r} must look like 9x6x20: inner corners across and down (at least 2 "
            "each), then the square side in mm"
        )
    return {
        "type": "chessboard",
        "inner_corners": [int(match.group(1)), int(match.group(2))],
        "square_mm": float(match.group(3)),
    }


def capture_calibration_sim(
    path: Path | str,
    width: int = 2048,
    seed: int = 0,
    free_views: int = 14,
    table_angles_deg: tuple[float, ...] = (-40.0, -20.0, 0.0, 20.0, 40.0),
    progress: Callable[[int, int], None] | None = None,
) -> Path:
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
    return capture_calibration_session(
        Path(path), params, free_views=free_views, table_angles_deg=tuple(table_angles_deg), progress=progress
    )
