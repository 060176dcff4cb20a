"""Device backends (camera, projector, turntable) and :func:`build_rig`, which makes them from a rig config.

``protocols`` says what each device must do; one module per backend implements it.
Hardware libraries (pygame, harvesters, pyserial) are imported only by the backend that uses them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from capture.devices.protocols import Camera, DeviceError, Projector, Turntable
from pipeline.errors import CalibrationError
from pipeline.session import Calibration, load_json_model


@dataclass
class Rig:
    """The three devices of one rig, its calibration and what goes into session.json.

    hooks : an object with ``begin_session(path, resume)`` and ``before_view_written(path, index)``
    (the virtual rig writes its ground truth there), or None.
    """

    name: str
    camera: Camera
    projector: Projector
    turntable: Turntable
    calibration: Calibration
    extra: dict[str, Any] = field(default_factory=dict)
    hooks: Any = None
    _opened: list = field(default_factory=list, repr=False)

    def open(self) -> None:
        """Open every device; on a failure close the ones already open and re-raise."""
        try:
            for dev in (self.turntable, self.projector, self.camera):
                dev.open()
                self._opened.append(dev)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        while self._opened:
            dev = self._opened.pop()
            try:
                dev.close()
            except Exception:  # noqa: BLE001 - closing must not hide the error that got us here
                pass


def build_rig(config, config_file: Path | None = None, calibration: Path | None = None) -> Rig:
    """The devices a :class:`~capture.rig_config.RigConfig` names (not opened yet).

    calibration : a calibration.json overriding the config's (real rigs need one of the two).
    """
    from capture.rig_config import calibration_path

    if config.simulated:
        from capture.devices.sim_backends import SimRig

        sim = SimRig(config.sim_params())
        cal = sim.calibration
        if calibration is not None:
            raise CalibrationError(
                "the virtual rig has its own calibration; --calibration is for real rigs", calibration
            )
        return Rig(
            name=_sim_name(),
            camera=sim.camera,
            projector=sim.projector,
            turntable=sim.turntable,
            calibration=cal,
            extra={"simulated": True, "supersample": sim.params.supersample},
            hooks=sim,
        )

    cal_file = calibration or calibration_path(config, config_file)
    if cal_file is None:
        raise CalibrationError(
            "a real rig needs its calibration: set calibration: in the rig config or pass --calibration", config_file
        )
    cal = load_json_model(Path(cal_file), Calibration, CalibrationError)
    pw, ph = cal.projector.width, cal.projector.height
    return Rig(
        name=config.name,
        camera=_camera(config.camera),
        projector=_projector(config.projector, pw, ph),
        turntable=_turntable(config.turntable),
        calibration=cal,
        extra={
            "camera": config.camera.backend,
            "projector": config.projector.backend,
            "turntable": config.turntable.backend,
        },
    )


def _sim_name() -> str:
    from capture.sim.capture import RIG_NAME

    return RIG_NAME


def _settings(section) -> dict[str, Any]:
    return section.model_dump(exclude={"backend"})


def _camera(c) -> Camera:
    if c.backend == "opencv":
        from capture.devices.camera_opencv import OpenCVCamera

        return OpenCVCamera(**_settings(c))
    from capture.devices.camera_genicam import GenICamCamera

    return GenICamCamera(**_settings(c))


def _projector(p, width: int, height: int) -> Projector:
    if p.backend == "sdl":
        from capture.devices.projector_sdl import SDLProjector

        return SDLProjector(width, height, **_settings(p))
    from capture.devices.projector_fb import FramebufferProjector

    return FramebufferProjector(width, height, **_settings(p))


def _turntable(t) -> Turntable:
    from capture.devices.turntable_serial import SerialTurntable

    return SerialTurntable(**_settings(t))


__all__ = ["Camera", "DeviceError", "Projector", "Rig", "Turntable", "build_rig"]
