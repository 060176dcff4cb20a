"""A turntable on a serial line: an angle sensor or a motorised table (docs/capture.md).

The line protocol, ASCII, one message per line:

- a line ends with ``\\n`` (a ``\\r`` before it is dropped) and holds at most 32 characters;
- it may end in ``*HH``, two upper-case hex digits of the XOR of every byte before the ``*``
  (NMEA style); ``checksum: required`` makes lines without one garbage;
- device → host: ``A <deg>`` the absolute angle (sent on every change and at least once a
  second), ``P <deg>`` the position (reply to ``P?``), ``OK`` (a command is done),
  ``ERR <why>`` (it failed); ``<deg>`` is 0 ≤ deg < 360 with at most two decimals;
- host → motorised table: ``P?`` (where are you), ``R <±deg>`` (turn by, e.g. ``R +45.00``;
  ``OK`` once it stands still), ``Z`` (call this position 0; ``OK``).

Anything else is garbage: rejected, counted, and fatal only when ``max_garbage`` lines in a
row are garbage (a wrong baud rate). A silent line times out. A port that goes away
(``SerialException``: USB unplugged, socket closed) is reopened up to
``reconnect_attempts`` times before the table counts as disconnected.
``serial.serial_for_url`` opens the port, so ``loop://`` and ``socket://host:port`` work too.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from typing import Callable

from capture.devices.protocols import TurntableDisconnected, TurntableError, TurntableTimeout

MAX_LINE = 32
_ANGLE = re.compile(r"(A|P) (\d{1,3}(?:\.\d{1,2})?)")
_ERR = re.compile(r"ERR(?: ([ -~]{1,24}))?")
_CHECKSUM = re.compile(r"(.*)\*([0-9A-F]{2})")


def checksum(body: str) -> str:
    """The two hex digits of the XOR of ``body``'s bytes."""
    x = 0
    for b in body.encode("ascii"):
        x ^= b
    return f"{x:02X}"


def frame(body: str, with_checksum: bool = False) -> bytes:
    """A message as bytes on the wire: ``body[*HH]\\n``."""
    return (f"{body}*{checksum(body)}" if with_checksum else body).encode("ascii") + b"\n"


@dataclass(frozen=True)
class Message:
    """One valid line: kind is 'A', 'P', 'OK' or 'ERR'; value the angle (A, P) or the reason (ERR)."""

    kind: str
    value: float | str | None = None

    @property
    def angle_deg(self) -> float:
        """The angle of an A or P line, degrees."""
        if not isinstance(self.value, float):
            raise ValueError(f"a {self.kind} line carries no angle")
        return self.value


def parse_line(raw: bytes, require_checksum: bool = False) -> Message | None:
    """A message from one line without its ``\\n``, or None if the line is garbage."""
    if len(raw) > MAX_LINE:
        return None
    try:
        line = raw.decode("ascii")
    except UnicodeDecodeError:
        return None
    if line.endswith("\r"):
        line = line[:-1]
    m = _CHECKSUM.fullmatch(line)
    if m:
        if checksum(m.group(1)) != m.group(2):
            return None
        line = m.group(1)
    elif require_checksum:
        return None
    if line == "OK":
        return Message("OK")
    m = _ANGLE.fullmatch(line)
    if m:
        value = float(m.group(2))
        return Message(m.group(1), value) if value < 360.0 else None
    m = _ERR.fullmatch(line)
    if m:
        return Message("ERR", m.group(1) or "")
    return None


class SerialTurntable:
    """The :class:`~capture.devices.protocols.Turntable` protocol over a serial URL.

    url : a port (``/dev/ttyACM0``) or a pyserial URL (``socket://localhost:7000``, ``loop://``).
    motorised : a table that turns on ``R`` commands (else a sensor turned by hand).
    timeout_s : how long silence may last before an angle request fails, s.
    move_timeout_s : how long a turn may take before ``OK``, s.
    stale_s : a sensor's last angle is used if it is at most this old, s (heartbeat ≤ 1 s).
    """

    def __init__(
        self,
        url: str,
        baudrate: int = 9600,
        motorised: bool = False,
        timeout_s: float = 3.0,
        move_timeout_s: float = 30.0,
        stale_s: float = 1.5,
        require_checksum: bool = False,
        reconnect_attempts: int = 3,
        reconnect_delay_s: float = 0.5,
        max_garbage: int = 20,
        opener: Callable | None = None,
    ):
        self.url, self.baudrate, self.motorised = url, baudrate, motorised
        self.timeout_s, self.move_timeout_s, self.stale_s = timeout_s, move_timeout_s, stale_s
        self.require_checksum = require_checksum
        self.reconnect_attempts, self.reconnect_delay_s = reconnect_attempts, reconnect_delay_s
        self.max_garbage = max_garbage
        self._opener = opener
        self._port = None
        self._buffer = bytearray()
        self._angle: float | None = None
        self._angle_at = -float("inf")
        self.garbage = 0  #: garbage lines seen so far
        self.last_garbage = b""  #: the latest of them
        self.reconnects = 0  #: successful reopenings of the port
        self._garbage_run = 0

    # -- connection --------------------------------------------------------------------
    def open(self) -> None:
        import serial

        opener = self._opener or serial.serial_for_url
        try:
            self._port = opener(self.url, baudrate=self.baudrate, timeout=0.05, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TurntableError(f"could not open the turntable's serial port {self.url}: {exc}") from exc
        self._buffer.clear()
        self._angle_at = -float("inf")

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except Exception:  # noqa: BLE001 - closing a dead port must not hide the real error
                pass
            self._port = None

    def _reconnect(self, exc: Exception) -> None:
        self.close()
        for _ in range(self.reconnect_attempts):
            time.sleep(self.reconnect_delay_s)
            try:
                self.open()
            except TurntableError:
                continue
            self.reconnects += 1
            return
        raise TurntableDisconnected(
            f"lost the turntable on {self.url} ({exc}) and could not reopen it in {self.reconnect_attempts} "
            "tries; check its cable and power"
        ) from exc

    def _io(self, action: Callable):
        import serial

        if self._port is None:
            self.open()
        try:
            return action(self._port)
        except (serial.SerialException, OSError) as exc:
            self._reconnect(exc)
            return None

    # -- lines -------------------------------------------------------------------------
    def _next_message(self, deadline: float) -> Message | None:
        """The next valid message, or None once ``deadline`` (time.monotonic) has passed."""
        while True:
            nl = self._buffer.find(b"\n")
            if nl >= 0:
                raw = bytes(self._buffer[:nl])
                del self._buffer[: nl + 1]
                msg = parse_line(raw, self.require_checksum)
                if msg is not None:
                    self._garbage_run = 0
                    if msg.kind in ("A", "P"):
                        self._angle, self._angle_at = msg.angle_deg, time.monotonic()
                    return msg
                self._reject(raw)
                continue
            if len(self._buffer) > MAX_LINE:  # no newline in sight: a run of noise
                self._reject(bytes(self._buffer))
                self._buffer.clear()
            waiting = self._io(lambda port: port.in_waiting)
            if not waiting and time.monotonic() >= deadline:
                return None
            # What has arrived is read even past the deadline; otherwise wait up to the port's timeout.
            chunk = self._io(lambda port, waiting=waiting: port.read(max(1, waiting or 0)))
            if chunk:
                self._buffer += chunk

    def _reject(self, raw: bytes) -> None:
        self.garbage += 1
        self._garbage_run += 1
        self.last_garbage = raw
        if self._garbage_run >= self.max_garbage:
            self._garbage_run = 0
            raise TurntableError(
                f"{self.max_garbage} garbage lines in a row from the turntable on {self.url} (last: {raw[:32]!r}); "
                f"is it the right device at {self.baudrate} baud?"
            )

    def _drain(self) -> None:
        """Parse whatever has arrived, without waiting (keeps the latest angle)."""
        while self._next_message(time.monotonic()) is not None:
            pass

    def _send(self, body: str) -> None:
        data = frame(body, self.require_checksum)
        if self._io(lambda port: port.write(data)) is None:  # reconnected: send once more
            self._io(lambda port: port.write(data))

    def _await(self, kinds: tuple[str, ...], timeout_s: float, what: str) -> Message:
        deadline = time.monotonic() + timeout_s
        while True:
            msg = self._next_message(deadline)
            if msg is None:
                raise TurntableTimeout(
                    f"no {what} from the turntable on {self.url} in {timeout_s:g} s "
                    f"({self.garbage} garbage lines so far); is it powered and connected?"
                )
            if msg.kind in kinds:
                return msg

    # -- the protocol ----------------------------------------------------------------------
    def angle(self) -> float:
        if self.motorised:
            self._drain()
            self._send("P?")
            return self._await(("P",), self.timeout_s, "reply to P?").angle_deg
        self._drain()
        if self._angle is not None and time.monotonic() - self._angle_at <= self.stale_s:
            return self._angle
        return self._await(("A", "P"), self.timeout_s, "angle line (A <deg>)").angle_deg

    def rotate_by(self, degrees: float) -> float:
        if not self.motorised:
            raise TurntableError(f"the turntable on {self.url} is an angle sensor (motorised: false); turn it by hand")
        self._drain()
        body = f"R {degrees:+.2f}"
        self._send(body)
        msg = self._await(("OK", "ERR"), self.move_timeout_s, f"OK after `{body}`")
        if msg.kind == "ERR":
            raise TurntableError(f"the turntable on {self.url} refused `{body}`: {msg.value or 'ERR'}")
        return self.angle()

    def zero(self) -> None:
        """Call the current position 0 (motorised tables: ``Z``)."""
        self._drain()
        self._send("Z")
        msg = self._await(("OK", "ERR"), self.timeout_s, "OK after `Z`")
        if msg.kind == "ERR":
            raise TurntableError(f"the turntable on {self.url} refused `Z`: {msg.value or 'ERR'}")
