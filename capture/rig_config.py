"""The rig config (``configs/rig-*.yaml``): which devices capture, their settings, the capture plan.

::

    name: "UVC camera, HDMI DLP, contact-counting angle sensor"
    calibration: ../calibration/rig.json      # relative to this file; real rigs need one
    camera:    {backend: opencv, device: 0, width: 2048, height: 1536, exposure: 300}
    projector: {backend: sdl, display: 1}
    turntable: {backend: serial, url: /dev/ttyACM0, baudrate: 9600, motorised: false}
    capture:   {mode: interactive, views: 8, step_deg: 45, rate_hz: 5, settle_s: 0.1}

The virtual rig is ``backend: sim`` for all three devices plus a ``sim:`` section
(``capture.sim.params.SimRigParams``). A file that holds only SimRigParams keys (the older
flat ``rig-sim.yaml``) still reads as the virtual rig. Unknown keys are rejected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from capture.sim.params import SimRigParams
from pipeline.config import load_yaml_mapping
from pipeline.errors import ConfigError, validation_problem


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


# -- camera ------------------------------------------------------------------------------
class SimCameraConfig(_Section):
    backend: Literal["sim"] = Field(description="The virtual rig's camera (capture.sim).")


class OpenCVCameraConfig(_Section):
    backend: Literal["opencv"] = Field(description="A UVC/V4L2 camera through OpenCV's VideoCapture.")
    device: Union[int, str] = Field(0, description="Camera index (0 is /dev/video0) or a device path.")
    api: Literal["any", "v4l2", "gstreamer", "dshow", "msmf", "avfoundation"] = Field(
        "v4l2", description="OpenCV capture API to open it with."
    )
    width: int = Field(
        gt=0, description="Frame width to ask for, pixels; it must equal the calibration's camera width."
    )
    height: int = Field(gt=0, description="Frame height to ask for, pixels.")
    fourcc: Optional[str] = Field(
        None, min_length=4, max_length=4, description="Pixel format, e.g. MJPG or YUYV; null leaves the driver's."
    )
    exposure: Optional[float] = Field(
        None,
        description="Manual exposure in the driver's units (V4L2: 100 microsecond steps); null leaves auto exposure on.",
    )
    manual_exposure_value: float = Field(
        1.0, description="The CAP_PROP_AUTO_EXPOSURE value that means manual (V4L2: 1, DirectShow: 0.25)."
    )
    gain: Optional[float] = Field(None, description="Sensor gain in the driver's units; null leaves it.")
    buffer_frames: int = Field(1, ge=1, description="Driver buffers to ask for (CAP_PROP_BUFFERSIZE).")
    flush_frames: int = Field(
        4,
        ge=0,
        description="Frames read and dropped before each kept one, so that none exposed before the pattern changed is kept; at least the driver's queue depth.",
    )
    freshness: Literal["flush", "timestamp"] = Field(
        "flush",
        description="How a fresh frame is told: by dropping flush_frames, or by its V4L2 timestamp being after the request.",
    )
    timeout_s: float = Field(
        2.0, gt=0, description="Seconds without a frame before the view is abandoned as a camera timeout."
    )
    channels: Literal["gray", "color"] = Field(
        "gray", description="Store frames as one grey channel or as the camera's 3 channels."
    )


class GenICamCameraConfig(_Section):
    backend: Literal["genicam"] = Field(
        description="A GenICam (USB3/GigE Vision) camera through harvesters (extra 'genicam')."
    )
    cti: str = Field(description="Path of the GenTL producer (.cti) file.")
    serial_number: Optional[str] = Field(None, description="The camera's serial number; null takes the first found.")
    width: Optional[int] = Field(None, gt=0, description="Frame width, pixels; null keeps the camera's.")
    height: Optional[int] = Field(None, gt=0, description="Frame height, pixels; null keeps the camera's.")
    exposure_us: Optional[float] = Field(
        None, gt=0, description="ExposureTime in microseconds (auto exposure is switched off); null leaves it."
    )
    gain_db: Optional[float] = Field(None, description="Gain in dB (auto gain is switched off); null leaves it.")
    pixel_format: str = Field("Mono8", description="GenICam PixelFormat, e.g. Mono8 or Mono12 (16-bit PNGs).")
    timeout_s: float = Field(2.0, gt=0, description="Seconds to wait for a triggered frame.")


# -- projector ---------------------------------------------------------------------------
class SimProjectorConfig(_Section):
    backend: Literal["sim"] = Field(description="The virtual rig's projector.")


class SDLProjectorConfig(_Section):
    backend: Literal["sdl"] = Field(description="A full-screen SDL2 window (pygame, extra 'projector').")
    display: int = Field(
        1,
        ge=0,
        description="Which display the projector is (0 is the first); the window is a full-screen mode of the calibration's projector size.",
    )


class FramebufferProjectorConfig(_Section):
    backend: Literal["fb"] = Field(description="The Linux framebuffer, written with numpy (no desktop needed).")
    device: str = Field("/dev/fb0", description="The framebuffer device.")
    x: int = Field(0, ge=0, description="Left column of the projector image in the framebuffer.")
    y: int = Field(0, ge=0, description="Top row of the projector image in the framebuffer.")
    sysfs_root: str = Field("/sys/class/graphics", description="Where the fbN mode folders are.")


# -- turntable ---------------------------------------------------------------------------
class SimTurntableConfig(_Section):
    backend: Literal["sim"] = Field(description="The virtual rig's motorised turntable.")


class SerialTurntableConfig(_Section):
    backend: Literal["serial"] = Field(description="A turntable on a serial line (docs/capture.md has the protocol).")
    url: str = Field(description="Serial port or pyserial URL: /dev/ttyACM0, socket://host:port, loop://.")
    baudrate: int = Field(9600, gt=0, description="Line speed, baud.")
    motorised: bool = Field(
        False, description="A table that turns on R commands; false: an angle sensor turned by hand."
    )
    timeout_s: float = Field(3.0, gt=0, description="Seconds of silence before an angle request fails.")
    move_timeout_s: float = Field(30.0, gt=0, description="Seconds a commanded turn may take before OK.")
    stale_s: float = Field(
        1.5,
        gt=0,
        description="A sensor's last angle is used if at most this old, seconds (it sends at least once a second).",
    )
    require_checksum: bool = Field(
        False, description="Treat lines without a *HH checksum as garbage (and send commands with one)."
    )
    reconnect_attempts: int = Field(
        3, ge=0, description="Times a lost port is reopened before the table counts as disconnected."
    )
    reconnect_delay_s: float = Field(0.5, ge=0, description="Seconds between reopening attempts.")
    max_garbage: int = Field(20, ge=1, description="Garbage lines in a row that count as a fault (a wrong baud rate).")


CameraConfig = Annotated[
    Union[SimCameraConfig, OpenCVCameraConfig, GenICamCameraConfig], Field(discriminator="backend")
]
ProjectorConfig = Annotated[
    Union[SimProjectorConfig, SDLProjectorConfig, FramebufferProjectorConfig], Field(discriminator="backend")
]
TurntableConfig = Annotated[Union[SimTurntableConfig, SerialTurntableConfig], Field(discriminator="backend")]


class CaptureSettings(_Section):
    """The capture plan and timing; ``capture.flow`` follows it."""

    @model_validator(mode="after")
    def _known_pattern_set(self) -> "CaptureSettings":
        from pipeline import patterns as registry

        if self.pattern_set not in registry.MODULES:
            raise ValueError(f"unknown pattern set {self.pattern_set!r}; known: {', '.join(registry.NAMES)}")
        return self

    mode: Literal["auto", "interactive"] = Field(
        "auto",
        description="auto: a motorised table turns step_deg between views; interactive: the operator turns the table and presses Enter for each view.",
    )
    views: int = Field(8, ge=1, description="Views to capture (interactive: the capture ends there, or earlier on q).")
    step_deg: float = Field(
        45.0,
        description="Table turn between views in auto mode, degrees (counter-clockwise positive); interactive mode uses it for the coverage display.",
    )
    rate_hz: Optional[float] = Field(
        5.0, gt=0, description="Patterns per second (the original ran 5); null goes as fast as the devices allow."
    )
    settle_s: float = Field(
        0.1,
        ge=0,
        description="Seconds between showing a pattern and grabbing its frame (projector latency and the exposure).",
    )
    table_settle_s: float = Field(
        0.5, ge=0, description="Seconds to wait after the table stopped before a view starts."
    )
    max_angle_change_deg: float = Field(
        0.5,
        ge=0,
        description="Largest change of the reported angle between a view's first and last pattern; more means the table moved and the view is discarded.",
    )
    pattern_set: str = Field(
        "gray10-lineshift8",
        description="The pattern set a scan projects (pipeline.patterns: gray10-lineshift8, phase-gray, gray-colrow-inv; docs/pattern-sets.md).",
    )
    pattern: Optional[dict[str, Any]] = Field(
        None,
        description="The pattern set's parameters, written to session.json's pattern (phase-gray: steps and period, e.g. {steps: 8, period: 8}).",
    )
    exposure_check: Literal["off", "warn", "reject"] = Field(
        "warn",
        description="What the white/black exposure check does with a bad view: nothing, print advice, or discard it.",
    )
    dark_level: float = Field(
        0.25,
        gt=0,
        lt=1,
        description="The white frame is too dark when its 99th percentile is below this fraction of full scale.",
    )
    saturated_fraction: float = Field(
        0.02,
        gt=0,
        lt=1,
        description="The white frame is saturated when more than this fraction of its pixels is at full scale.",
    )
    min_contrast: float = Field(
        0.5,
        gt=0,
        lt=1,
        description="Too little contrast when the median of (white - black) / white over the lit pixels is below this.",
    )


_RIG_KEYS = {"name", "calibration", "camera", "projector", "turntable", "capture", "sim"}


class RigConfig(_Section):
    """A whole rig: its three devices, the capture plan, the virtual rig's parameters when simulated."""

    name: str = Field("p3d rig", description="Free-form device description, written to session.json's rig.name.")
    calibration: Optional[str] = Field(
        None,
        description="The rig's calibration.json, relative to this file (real rigs need it; --calibration overrides).",
    )
    camera: CameraConfig = Field(
        default_factory=lambda: SimCameraConfig(backend="sim"), description="The camera backend and its settings."
    )
    projector: ProjectorConfig = Field(
        default_factory=lambda: SimProjectorConfig(backend="sim"), description="The projector backend and its settings."
    )
    turntable: TurntableConfig = Field(
        default_factory=lambda: SimTurntableConfig(backend="sim"), description="The turntable backend and its settings."
    )
    capture: CaptureSettings = Field(default_factory=CaptureSettings, description="The capture plan and timing.")
    sim: Optional[SimRigParams] = Field(
        None, description="The virtual rig's parameters (capture.sim.params); views and step_deg come from capture."
    )

    @model_validator(mode="after")
    def _check(self) -> "RigConfig":
        kinds = {self.camera.backend == "sim", self.projector.backend == "sim", self.turntable.backend == "sim"}
        if len(kinds) > 1:
            raise ValueError(
                "the virtual rig's camera, projector and turntable work together: use backend sim "
                "for all three or for none"
            )
        if self.sim is not None and {"views", "step_deg"} & self.sim.model_fields_set:
            raise ValueError("set views and step_deg under capture:, not sim:")
        return self

    @property
    def simulated(self) -> bool:
        return self.camera.backend == "sim"

    def sim_params(self) -> SimRigParams:
        """The virtual rig's parameters with the capture plan's views and step."""
        base = self.sim or SimRigParams()
        return base.model_copy(update={"views": self.capture.views, "step_deg": self.capture.step_deg})


def dump_rig(config: RigConfig) -> dict[str, Any]:
    """The config as plain JSON data that :func:`rig_from_mapping` reads back to an equal config."""
    data = config.model_dump(mode="json")
    data["sim"] = None if config.sim is None else config.sim.model_dump(mode="json", exclude_unset=True)
    return data


def rig_from_mapping(data: dict[str, Any], where: Path | str) -> RigConfig:
    """Validate a rig config mapping; a flat mapping of SimRigParams keys is the virtual rig."""
    data = dict(data)
    if data and not (_RIG_KEYS & set(data)) and set(data) <= set(SimRigParams.model_fields):
        plan = {k: data.pop(k) for k in ("views", "step_deg") if k in data}
        data = {
            "name": "p3d virtual rig",
            "sim": data,
            "capture": {"rate_hz": None, "settle_s": 0.0, "table_settle_s": 0.0, **plan},
        }
        for device in ("camera", "projector", "turntable"):
            data[device] = {"backend": "sim"}
    try:
        return RigConfig.model_validate(data)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        raise ConfigError(msg, where, key) from exc


def load_rig_config(path: Path | str) -> RigConfig:
    """Read and validate ``configs/rig-*.yaml``; errors name the file and the key."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("rig config file not found", path)
    return rig_from_mapping(load_yaml_mapping(path), path)


def calibration_path(config: RigConfig, config_file: Path | None) -> Path | None:
    """The calibration file a rig config names, resolved against the file's folder."""
    if config.calibration is None:
        return None
    p = Path(config.calibration).expanduser()
    return p if p.is_absolute() or config_file is None else Path(config_file).parent / p
