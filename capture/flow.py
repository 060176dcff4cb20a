"""The capture flow: per view project → settle → grab × 20, check the exposure, write the view whole.

A view's frames stay in memory until all 20 are in; only then does the session writer put
them under ``views/.tmp-NNN-…`` and rename the folder into place. So when a device fails
mid-view (a camera timeout, silence on the serial line, a projector that fails, a full
disk) nothing of that view is on disk, the completed views are untouched, and the error
(:class:`CaptureAborted`) says which view, what happened and how to go on:
``p3d capture SESSION --resume`` continues with the next index (``prepare_session``).

Two modes: ``auto`` (a motorised table turns ``step_deg`` between views) and
``interactive`` (the operator turns the table, watches the live angle and the coverage so
far, and presses Enter for each view).
"""

from __future__ import annotations

import errno
import re
import select
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from capture.devices import Rig
from capture.devices.patterns import BLACK, CALIBRATION_PATTERN_SET, PATTERN_SET, WHITE
from capture.devices.patterns import kinds as pattern_kinds
from capture.devices.protocols import DeviceError, TurntableError
from capture.rig_config import CaptureSettings
from capture.session_writer import SessionWriter, existing_views
from pipeline.errors import P3dError, SessionError
from pipeline.session import Session, view_name


class CaptureAborted(P3dError):
    """A view failed; completed views are kept and the message says how to go on."""

    exit_code = 5


class TableMoved(DeviceError):
    """The reported angle changed while the patterns ran."""


class ExposureRejected(DeviceError):
    """The exposure check failed and the rig config says to discard such views."""


# -- exposure ----------------------------------------------------------------------------
@dataclass
class ExposureReport:
    """What the white and black frames say about the exposure (fractions of full scale)."""

    white_p99: float
    saturated: float
    contrast: float | None
    advice: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "white_p99": round(self.white_p99, 4),
            "saturated": round(self.saturated, 5),
            "contrast": None if self.contrast is None else round(self.contrast, 4),
            "advice": self.advice,
        }


def _grey(frame: np.ndarray) -> np.ndarray:
    return frame[..., 1] if frame.ndim == 3 else frame  # green, as the decode stage reads by default


def check_exposure(white: np.ndarray, black: np.ndarray, settings: CaptureSettings) -> ExposureReport:
    """Check the white (pattern 00) and black (01) frames: too dark, saturated, too little contrast.

    white, black : (H, W) or (H, W, 3), uint8 or uint16. The contrast is the median of
    (white - black) / white over the lit pixels (white at least half its 99th percentile).
    """
    full = 65535.0 if white.dtype == np.uint16 else 255.0
    w = _grey(white).astype(np.float32)
    b = _grey(black).astype(np.float32)
    p99 = float(np.percentile(w, 99)) / full
    saturated = float(np.mean(w >= full))
    lit = w >= 0.5 * p99 * full
    contrast = float(np.median((w[lit] - b[lit]) / np.maximum(w[lit], 1.0))) if lit.any() and p99 > 0 else None
    advice = []
    if p99 < settings.dark_level:
        advice.append(
            f"too dark: the brightest 1 % of the white frame reaches only {100 * p99:.0f} % of full "
            "scale; raise the camera's exposure or gain, or open the aperture"
        )
    if saturated > settings.saturated_fraction:
        advice.append(
            f"saturated: {100 * saturated:.1f} % of the white frame is at full scale; lower the "
            "camera's exposure or gain"
        )
    if contrast is not None and contrast < settings.min_contrast and p99 >= settings.dark_level:
        advice.append(
            f"too little contrast: black is {100 * (1 - contrast):.0f} % of white where the object is lit; "
            "darken the room or raise the projector's brightness"
        )
    return ExposureReport(white_p99=p99, saturated=saturated, contrast=contrast, advice=advice)


# -- coverage ----------------------------------------------------------------------------
def coverage(angles_deg: list[float], halfwidth_deg: float, cells: int = 36) -> tuple[str, float]:
    """A ring of ``cells`` characters ('#' = within ``halfwidth_deg`` of a view) and the largest
    angular gap between neighbouring views, degrees (360 with fewer than two)."""
    centres = (np.arange(cells) + 0.5) * 360.0 / cells
    if not angles_deg:
        return "." * cells, 360.0
    a = np.mod(np.asarray(angles_deg, float), 360.0)
    d = np.abs((centres[:, None] - a[None, :] + 180.0) % 360.0 - 180.0).min(axis=1)
    bar = "".join("#" if x <= halfwidth_deg else "." for x in d)
    s = np.sort(a)
    gaps = np.diff(np.concatenate([s, [s[0] + 360.0]]))
    return bar, float(gaps.max()) if len(s) > 1 else 360.0


def _angle_difference(a: float, b: float) -> float:
    """a - b wrapped to (-180, 180], degrees."""
    return (a - b + 180.0) % 360.0 - 180.0


# -- the session -------------------------------------------------------------------------
class ResumableWriter(SessionWriter):
    """A session writer that can also reopen a session it created, to add the views it lacks."""

    def reopen(self) -> "ResumableWriter":
        self._session = Session(self.root)
        self._written = set(existing_views(self.root))
        return self


@dataclass
class Plan:
    """Where a capture starts: the writer, the first new index, the angle of view 000 (if any)
    and the pattern set it projects (scans, or a calibration session's gray-colrow-inv)."""

    writer: ResumableWriter
    first: int
    start_angle: float | None
    pattern_set: str = PATTERN_SET


def prepare_session(
    root: Path,
    rig: Rig,
    settings: CaptureSettings,
    resume: bool,
    rig_record: dict[str, Any] | None = None,
    board: dict[str, Any] | None = None,
) -> Plan:
    """Create the session (or, with ``resume``, reopen it), ready for the next view.

    rig_record : more keys for session.json's ``rig`` (the capture plan, the rig config).
    board : session.json's ``board`` for a calibration session (pattern set gray-colrow-inv);
    None captures a scan. Resuming continues the session's own kind, checks that it was
    captured with this rig's sizes and calibration, removes what a killed capture left under
    ``views/.tmp-*``, and continues after the last complete view (views must be 000 … k-1).
    """
    root = Path(root)
    pattern_set, kind = (CALIBRATION_PATTERN_SET, "calibration") if board else (settings.pattern_set, "scan")
    pattern = None if board else settings.pattern
    if kind not in pattern_kinds(pattern_set):
        raise SessionError(
            f"pattern set {pattern_set} is not for {kind} sessions", Session(root).manifest_path, "pattern_set"
        )
    if resume and Session(root).manifest_path.is_file():
        m = Session(root).manifest
        pattern_set, kind, pattern = m.pattern_set, m.kind, m.pattern
    writer = ResumableWriter(
        root,
        rig.calibration,
        rig.name,
        pattern_set=pattern_set,
        kind=kind,
        rig_extra={**rig.extra, **(rig_record or {})},
        manifest_extra={"board": board} if board else None,
        pattern=pattern,
    )
    if not resume:
        if existing_views(root):
            raise SessionError(
                "already holds views; capture into a new session folder, or continue this one with --resume",
                Session(root).views_dir,
            )
        writer.create()
        return Plan(writer, 0, None, pattern_set)
    session = Session(root)
    if not session.manifest_path.is_file():
        raise SessionError("is not a session (no session.json); nothing to resume — capture without --resume", root)
    m = session.manifest
    cal = rig.calibration
    if m.kind not in pattern_kinds(m.pattern_set):
        raise SessionError(
            f"is a {m.kind} session of pattern set {m.pattern_set}, which this capture cannot project",
            session.manifest_path,
        )
    for dev, size in (("camera", m.camera), ("projector", m.projector)):
        c = getattr(cal, dev)
        if (c.width, c.height) != (size.width, size.height):
            raise SessionError(
                f"was captured with a {size.width}x{size.height} {dev}; this rig's is {c.width}x{c.height}",
                session.manifest_path,
                f"{dev}.width",
            )
    if session.calibration.model_dump(mode="json") != cal.model_dump(mode="json"):
        raise SessionError(
            "holds another calibration than this rig's; one session is captured with one calibration",
            session.calibration_path,
        )
    for leftover in session.views_dir.glob(".tmp-*"):
        shutil.rmtree(leftover, ignore_errors=True)  # a view a killed capture did not finish
    have = existing_views(root)
    if have != list(range(len(have))):
        missing = sorted(set(range(max(have) + 1)) - set(have))
        raise SessionError(
            f"views are not 000 … {view_name(max(have))} in a row (missing: "
            f"{', '.join(map(view_name, missing))}); --resume only appends",
            session.views_dir,
        )
    start = session.view_manifest(0).angle_deg if have else None
    return Plan(writer.reopen(), len(have), start, m.pattern_set)


# -- the operator ------------------------------------------------------------------------
class Operator(Protocol):
    """Who drives an interactive capture: sees a live status line, answers with command lines."""

    def status(self, text: str) -> None: ...

    def say(self, text: str) -> None: ...

    def poll(self, timeout_s: float) -> str | None: ...


class ConsoleOperator:
    """The terminal: the status line redrawn on stderr, commands read from stdin without blocking."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()

    def status(self, text: str) -> None:
        if self.tty:
            self.stream.write("\r\x1b[2K" + text)
            self.stream.flush()

    def say(self, text: str) -> None:
        self.stream.write(("\r\x1b[2K" if self.tty else "") + text + "\n")
        self.stream.flush()

    def poll(self, timeout_s: float) -> str | None:
        try:
            ready, _, _ = select.select([sys.stdin], [], [], timeout_s)
        except (OSError, ValueError, AttributeError):  # no file descriptor (an embedded console): block
            ready = [sys.stdin]
        if not ready:
            return None
        line = sys.stdin.readline()
        return "q" if line == "" else line.strip()  # end of input ends the capture


# -- the flow ----------------------------------------------------------------------------
@dataclass
class CaptureResult:
    """What a capture did: the session, the views written now, their angles, when the last was written."""

    path: Path
    views: list[int]
    angles: list[float | None]  #: None for a board view off the turntable
    last_view_at: float | None  #: time.monotonic() when the last view was renamed into place
    advice: list[str] = field(default_factory=list)
    processing: Any = None  #: a ProcessingReport when views were processed while capturing


_TURN = re.compile(r"([+-]\d+(?:\.\d+)?)")


class CaptureFlow:
    """Capture views with one rig into one session (see the module docstring).

    processor : something with ``view_added(index)`` (``capture.background``), or None.
    say : where messages go (advice, what was written). progress : ``progress(index, views)``
    after each view. sleep, clock : injectable for tests.
    """

    def __init__(
        self,
        rig: Rig,
        plan: Plan,
        settings: CaptureSettings,
        processor=None,
        say: Callable[[str], None] | None = None,
        progress: Callable[[int, int], None] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.rig, self.plan, self.settings = rig, plan, settings
        self.processor = processor
        self.say = say or (lambda text: None)
        self.progress = progress
        self.sleep, self.clock = sleep, clock
        w, h = rig.projector.size
        self.patterns = plan.writer.codec.images()
        self.calibrating = plan.pattern_set == CALIBRATION_PATTERN_SET
        self.result = CaptureResult(path=plan.writer.root, views=[], angles=[], last_view_at=None)
        self._angles = self._existing_angles()

    @property
    def root(self) -> Path:
        return self.plan.writer.root

    def _existing_angles(self) -> list[float]:
        s = Session(self.root)
        return [a for a in (s.view_manifest(i).angle_deg for i in range(self.plan.first)) if a is not None]

    # -- one view ------------------------------------------------------------------------
    def capture_view(self, index: int, on_table: bool = True) -> Path:
        """Run the patterns, check the frames and write view ``index`` whole; returns its folder.

        on_table : the view records the turntable angle (a scan; a calibration board fixed on the
        table); False for a hand-held calibration pose, which has none.
        Raises DeviceError (nothing written) or, from the writer, OSError / SessionError.
        """
        cam, proj, table = self.rig.camera, self.rig.projector, self.rig.turntable
        angle = table.angle() if on_table else None
        frames = []
        period = 1.0 / self.settings.rate_hz if self.settings.rate_hz else 0.0
        t0 = self.clock()
        for k, image in enumerate(self.patterns):
            wait = t0 + k * period - self.clock()
            if wait > 0:
                self.sleep(wait)
            proj.show(image)
            if self.settings.settle_s:
                self.sleep(self.settings.settle_s)
            frames.append(cam.grab())
        proj.show(self.patterns[BLACK])
        moved = 0.0 if angle is None else _angle_difference(table.angle(), angle)
        if abs(moved) > self.settings.max_angle_change_deg:
            raise TableMoved(
                f"the table turned {moved:+.1f}° while the patterns ran; keep it still until the view is written"
            )
        w, h = self.rig.calibration.camera.width, self.rig.calibration.camera.height
        if frames[0].shape[:2] != (h, w):
            raise DeviceError(
                f"the camera gives {frames[0].shape[1]}x{frames[0].shape[0]} frames, the calibration "
                f"is for {w}x{h}; set the camera's width and height in the rig config"
            )
        extra = {}
        if self.settings.exposure_check != "off":
            report = check_exposure(frames[WHITE], frames[BLACK], self.settings)
            extra["exposure"] = report.as_dict()
            for line in report.advice:
                self.say(f"view {view_name(index)}: {line}")
                self.result.advice.append(f"view {view_name(index)}: {line}")
            if report.advice and self.settings.exposure_check == "reject":
                raise ExposureRejected("the exposure check failed (" + "; ".join(report.advice) + ")")
        if self.rig.hooks is not None:
            self.rig.hooks.before_view_written(self.root, index)
        folder = self.plan.writer.write_view(index, frames, angle, extra=extra)
        self.result.views.append(index)
        self.result.angles.append(angle)
        self.result.last_view_at = self.clock()
        if angle is not None:
            self._angles.append(angle)
        if self.processor is not None:
            self.processor.view_added(index)
        return folder

    def _guarded(
        self, index: int, total: int, retry_on: tuple[type[P3dError], ...] = (), on_table: bool = True
    ) -> bool:
        """Capture view ``index``; on a fault raise CaptureAborted (or, for ``retry_on``, say why and
        return False so that the operator can try again)."""
        try:
            self.capture_view(index, on_table)
        except retry_on as exc:
            self.say(f"view {view_name(index)} discarded: {exc.message}; press Enter to try again")
            return False
        except DeviceError as exc:
            raise self._aborted(index, exc.message) from exc
        except OSError as exc:
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                raise self._aborted(index, self._disk_full()) from exc
            raise self._aborted(index, f"writing the view failed: {exc}") from exc
        except SessionError as exc:
            if self._disk_nearly_full():
                raise self._aborted(index, self._disk_full()) from exc
            raise
        except KeyboardInterrupt as exc:
            raise self._aborted(index, "interrupted (Ctrl-C)") from exc
        if self.progress is not None:
            self.progress(index, total)
        return True

    def _view_bytes(self) -> int:
        c = self.rig.calibration.camera
        return len(self.patterns) * c.width * c.height  # 8-bit grey, uncompressed: PNGs are smaller

    def _disk_nearly_full(self) -> bool:
        return shutil.disk_usage(self.root).free < 2 * self._view_bytes()

    def _disk_full(self) -> str:
        free = shutil.disk_usage(self.root).free / 1e6
        return (
            f"the disk is full ({free:.0f} MB free on the file system of {self.root}; a view needs up to "
            f"{self._view_bytes() / 1e6:.0f} MB); free some space"
        )

    def _aborted(self, index: int, what: str) -> CaptureAborted:
        kept = existing_views(self.root)
        kept_text = (
            f"views {view_name(kept[0])}–{view_name(kept[-1])} are kept"
            if len(kept) > 1
            else f"view {view_name(kept[0])} is kept"
            if kept
            else "no view was written yet"
        )
        return CaptureAborted(
            f"view {view_name(index)} discarded: {what}. {kept_text}; continue with `p3d capture {self.root} --resume`",
            self.root,
        )

    # -- the modes -------------------------------------------------------------------------
    def run_auto(self, views: int, step_deg: float) -> CaptureResult:
        """Views ``first`` … ``views - 1``, the table turned to ``view 000's angle + i * step_deg``."""
        if self.calibrating:
            raise CaptureAborted(
                "a calibration capture is interactive: the operator moves the board between views (--interactive)",
                self.root,
            )
        table = self.rig.turntable
        start = self.plan.start_angle
        for i in range(self.plan.first, views):
            try:
                if start is None:
                    start = table.angle()
                else:
                    delta = _angle_difference(start + i * step_deg, table.angle())
                    if abs(delta) > self.settings.max_angle_change_deg:
                        if not table.motorised:
                            raise TurntableError(
                                "auto mode needs a motorised table (turntable.motorised: true); "
                                "use --interactive to turn it by hand"
                            )
                        table.rotate_by(delta)
                        if self.settings.table_settle_s:
                            self.sleep(self.settings.table_settle_s)
            except DeviceError as exc:
                raise self._aborted(i, exc.message) from exc
            self._guarded(i, views)
        return self.result

    def run_interactive(self, views: int, operator: Operator) -> CaptureResult:
        """The operator turns the table and presses Enter per view; ``q`` ends, ``±deg`` turns a motorised table.

        Calibration: Enter captures a hand-held board pose (no angle), ``t`` a pose with the board
        fixed on the table (its angle recorded: those views give the turntable axis).
        """
        table = self.rig.turntable
        index = self.plan.first
        self.say = operator.say  # advice and retries go to the operator's screen
        if self.calibrating:
            operator.say(
                f"place the board and press Enter to capture view {view_name(index)} (t: the board is "
                "fixed on the table; its angle is recorded); q ends"
            )
        else:
            operator.say(
                f"turn the table and press Enter to capture view {view_name(index)}; q ends"
                + ("; +deg / -deg turns the table" if table.motorised else "")
            )
        while index < views:
            try:
                shown = f"{table.angle():6.1f}°"
            except TurntableError as exc:
                shown = f"  ---  ({exc.message})"
            bar, gap = coverage(self._angles, abs(self.settings.step_deg) / 2)
            operator.status(f"angle {shown}  [{bar}]  largest gap {gap:3.0f}°  views {index}/{views}")
            cmd = operator.poll(0.2)
            if cmd is None:
                continue
            if cmd.lower() in ("q", "quit"):
                break
            turn = _TURN.fullmatch(cmd)
            if turn:
                if not table.motorised:
                    operator.say("this table is turned by hand")
                    continue
                try:
                    table.rotate_by(float(turn.group(1)))
                except DeviceError as exc:
                    raise self._aborted(index, exc.message) from exc
                continue
            on_table = not self.calibrating or cmd.lower() == "t"
            if cmd and not (self.calibrating and cmd.lower() == "t"):
                operator.say(
                    f"unknown command {cmd!r}: Enter captures, q ends"
                    + (", t captures a board on the table" if self.calibrating else "")
                    + (", +deg / -deg turns" if table.motorised else "")
                )
                continue
            if self._guarded(index, views, retry_on=(TableMoved, ExposureRejected), on_table=on_table):
                angle = self.result.angles[-1]
                operator.say(
                    f"view {view_name(index)} written"
                    + (f" at {angle:.1f}°" if angle is not None else " (hand-held board)")
                )
                index += 1
        return self.result
