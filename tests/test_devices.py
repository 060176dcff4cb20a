"""Device backends without hardware: the serial protocol against a fake peer, the framebuffer
against a regular file, SDL under the dummy video driver, OpenCV and GenICam against fakes."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections import deque
from pathlib import Path

import cv2
import numpy as np
import pytest
import serial

from capture.devices.camera_genicam import GenICamCamera
from capture.devices.camera_opencv import OpenCVCamera
from capture.devices.patterns import pattern_images
from capture.devices.projector_fb import FramebufferProjector
from capture.devices.protocols import (
    CameraDisconnected,
    CameraError,
    CameraTimeout,
    ProjectorError,
    TurntableDisconnected,
    TurntableError,
    TurntableTimeout,
)
from capture.devices.turntable_serial import Message, SerialTurntable, checksum, frame, parse_line
from capture.rig_config import load_rig_config, rig_from_mapping
from pipeline.decode.graycode import gray_to_binary
from pipeline.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent


# -- patterns ------------------------------------------------------------------------------
def test_pattern_images_follow_the_contract():
    # (The virtual rig projects these same columns: capture.sim.render.pattern_columns calls lit_columns.)
    images = pattern_images(800, 600)
    assert len(images) == 20 and images[0].shape == (600, 800) and images[0].dtype == np.uint8
    assert images[0].min() == 255 and images[1].max() == 0
    # The bit planes 02 … 11 (most significant first), read back as a Gray code, name every column.
    bits = np.stack([images[2 + b][0] > 0 for b in range(10)]).astype(np.int64)
    gray = (bits << np.arange(9, -1, -1)[:, None]).sum(axis=0)
    assert np.array_equal(gray_to_binary(gray), np.arange(800))
    assert np.flatnonzero(images[12 + 3][5])[:3].tolist() == [3, 11, 19]


# -- the serial line protocol ------------------------------------------------------------
def test_parse_line_accepts_good_lines_and_rejects_garbage():
    assert parse_line(b"A 123") == Message("A", 123.0)
    assert parse_line(b"A 7.25\r") == Message("A", 7.25)
    assert parse_line(b"P 359.99") == Message("P", 359.99)
    assert parse_line(b"OK") == Message("OK")
    assert parse_line(b"ERR stalled") == Message("ERR", "stalled")
    body = "A 45"
    assert parse_line(f"{body}*{checksum(body)}".encode()) == Message("A", 45.0)
    assert frame("P?", with_checksum=True) == f"P?*{checksum('P?')}\n".encode()
    for bad in (
        b"A 360",
        b"A -5",
        b"A 12.345",
        b"A  12",
        b"a 12",
        b"A 12 ",
        b"A12",
        b"\xff\xfe",
        b"",
        b"OKAY",
        b"A 45*00",
        b"A " + b"1" * 40,
        b"ERR " + b"x" * 30,
    ):
        assert parse_line(bad) is None, bad
    assert parse_line(b"A 45", require_checksum=True) is None


class Peer:
    """A fake turntable on a local TCP port; pyserial reaches it as ``socket://127.0.0.1:PORT``.

    script(conn, n) serves the n-th connection (0, 1, …) and returns when it is done with it.
    """

    def __init__(self, script):
        self.script = script
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen()
        self.srv.settimeout(5.0)
        self.url = f"socket://127.0.0.1:{self.srv.getsockname()[1]}"
        self.connections = 0
        self.closed = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        while not self.closed.is_set():
            try:
                conn, _ = self.srv.accept()
            except OSError:
                return
            n, self.connections = self.connections, self.connections + 1
            time.sleep(0.1)  # pyserial drops what arrives while it opens the port
            try:
                self.script(conn, n)
            except OSError:
                pass
            finally:
                conn.close()

    def close(self):
        self.closed.set()
        try:
            self.srv.shutdown(socket.SHUT_RDWR)  # wakes the accept() in progress, so nothing more connects
        except OSError:
            pass
        self.srv.close()


@pytest.fixture
def peers():
    made = []

    def make(script):
        made.append(Peer(script))
        return made[-1]

    yield make
    for p in made:
        p.close()


def _table(url, **kw):
    kw.setdefault("timeout_s", 0.5)
    kw.setdefault("reconnect_delay_s", 0.05)
    return SerialTurntable(url, **kw)


def test_sensor_angle_with_garbage_between(peers):
    def script(conn, n):
        conn.sendall(b"A 12\n#noise\x00\xff\nA 13*" + checksum("A 13").encode() + b"\nA 14*00\nA 999\n")
        time.sleep(0.1)
        conn.sendall(b"A 123\n")
        time.sleep(1.0)

    peer = peers(script)
    table = _table(peer.url)
    table.open()
    try:
        deadline = time.monotonic() + 2.0
        while table.angle() != 123.0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert table.angle() == 123.0
        assert table.garbage == 3  # the noise, the bad checksum, the angle out of range
    finally:
        table.close()


def test_sensor_silence_times_out(peers):
    peer = peers(lambda conn, n: time.sleep(2.0))
    table = _table(peer.url, timeout_s=0.3)
    table.open()
    t = time.monotonic()
    with pytest.raises(TurntableTimeout, match=r"no angle line .* in 0.3 s"):
        table.angle()
    assert 0.25 < time.monotonic() - t < 1.5
    table.close()


def test_garbage_flood_is_a_fault_naming_the_baud_rate(peers):
    peer = peers(lambda conn, n: (conn.sendall(b"\x8f\x03~~\n" * 30), time.sleep(1.0)))
    table = _table(peer.url, max_garbage=20, baudrate=9600)
    table.open()
    with pytest.raises(TurntableError, match="20 garbage lines in a row .* 9600 baud"):
        table.angle()
    table.close()


def test_reconnects_after_the_line_drops(peers):
    def script(conn, n):
        conn.sendall(b"A 10\n" if n == 0 else b"A 200\n")
        time.sleep(0.1 if n == 0 else 1.0)  # the first connection drops

    peer = peers(script)
    table = _table(peer.url, stale_s=0.05)
    table.open()
    assert table.angle() == 10.0
    time.sleep(0.3)  # dropped by now; the old angle is stale
    assert table.angle() == 200.0
    assert table.reconnects == 1 and peer.connections == 2
    table.close()


def test_gives_up_when_the_port_stays_gone(peers):
    peer = peers(lambda conn, n: conn.sendall(b"A 10\n"))
    table = _table(peer.url, reconnect_attempts=2, stale_s=0.01)
    table.open()
    assert table.angle() == 10.0
    peer.close()
    time.sleep(0.2)
    with pytest.raises(TurntableDisconnected, match="could not reopen it in 2 tries"):
        table.angle()
    table.close()


def test_open_fails_with_the_port_named():
    with pytest.raises(TurntableError, match="/nonexistent/ttyUSB9"):
        _table("/nonexistent/ttyUSB9").open()


def _motor(conn, n, state):
    buf = b""
    while True:
        data = conn.recv(64)
        if not data:
            return
        buf += data
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            cmd = line.decode()
            state["commands"].append(cmd)
            if cmd == "P?":
                conn.sendall(f"P {state['pos']:.2f}\n".encode())
            elif cmd.startswith("R "):
                step = float(cmd[2:])
                if abs(step) > 180:
                    conn.sendall(b"ERR too far\n")
                    continue
                for k in (1, 2):  # progress while it turns, then OK
                    conn.sendall(f"A {(state['pos'] + step * k / 2) % 360:.2f}\n".encode())
                state["pos"] = (state["pos"] + step) % 360
                conn.sendall(b"garbage while stopping\nOK\n")
            elif cmd == "Z":
                state["pos"] = 0.0
                conn.sendall(b"OK\n")
            else:
                conn.sendall(b"ERR unknown\n")


def test_motorised_round_trip(peers):
    state = {"pos": 10.0, "commands": []}
    peer = peers(lambda conn, n: _motor(conn, n, state))
    table = _table(peer.url, motorised=True)
    table.open()
    try:
        assert table.angle() == 10.0
        assert table.rotate_by(45.0) == 55.0
        assert table.rotate_by(-60.5) == pytest.approx(354.5)
        with pytest.raises(TurntableError, match=r"refused `R \+200.00`: too far"):
            table.rotate_by(200)
        table.zero()
        assert table.angle() == 0.0
    finally:
        table.close()
    assert state["commands"][:3] == ["P?", "R +45.00", "P?"]
    assert table.garbage >= 2


def test_sensor_refuses_to_rotate_and_loop_url_works():
    port = serial.serial_for_url("loop://", timeout=0.05)
    port.write(b"A 33\n")
    table = SerialTurntable("loop://", opener=lambda *a, **k: port, timeout_s=0.3)
    table.open()
    assert table.angle() == 33.0
    with pytest.raises(TurntableError, match="turn it by hand"):
        table.rotate_by(10)
    table.close()


# -- framebuffer ---------------------------------------------------------------------------
def _fake_fb(tmp_path, vw, vh, bpp, stride):
    sysfs = tmp_path / "sys" / "fb1"
    sysfs.mkdir(parents=True)
    (sysfs / "virtual_size").write_text(f"{vw},{vh}\n")
    (sysfs / "bits_per_pixel").write_text(f"{bpp}\n")
    (sysfs / "stride").write_text(f"{stride}\n")
    dev = tmp_path / "fb1"
    dev.write_bytes(b"\xaa" * (stride * vh))
    return dev, sysfs.parent


def test_framebuffer_32bpp_writes_only_the_projector_rectangle(tmp_path):
    dev, sysfs = _fake_fb(tmp_path, vw=16, vh=8, bpp=32, stride=80)  # 16 bytes of line padding
    proj = FramebufferProjector(12, 6, device=str(dev), x=2, y=1, sysfs_root=str(sysfs))
    proj.open()
    image = pattern_images(12, 6)[12]  # line shift 0: columns 0 and 8 lit
    proj.show(image)
    proj.close()
    fb = np.frombuffer(dev.read_bytes(), np.uint8).reshape(8, 80)
    pix = fb[1:7, 8 : 8 + 48].reshape(6, 12, 4)
    assert np.array_equal(pix[..., 0], image) and np.array_equal(pix[..., 2], image)
    assert np.all(pix[..., 3] == 255)
    outside = fb.copy()
    outside[1:7, 8:56] = 0xAA
    assert np.all(outside == 0xAA)


def test_framebuffer_16bpp_full_lines_rgb565(tmp_path):
    dev, sysfs = _fake_fb(tmp_path, vw=8, vh=4, bpp=16, stride=16)
    proj = FramebufferProjector(8, 4, device=str(dev), sysfs_root=str(sysfs))
    proj.open()
    image = np.array([[0, 255, 128, 8, 0, 255, 128, 8]] * 4, np.uint8)
    proj.show(image)
    words = np.frombuffer(dev.read_bytes(), "<u2").reshape(4, 8)
    assert words[0].tolist() == [0x0000, 0xFFFF, (16 << 11) | (32 << 5) | 16, (1 << 11) | (2 << 5) | 1] * 2
    proj.close()


def test_framebuffer_errors(tmp_path):
    dev, sysfs = _fake_fb(tmp_path, vw=8, vh=4, bpp=32, stride=32)
    with pytest.raises(ProjectorError, match="does not fit"):
        FramebufferProjector(800, 600, device=str(dev), sysfs_root=str(sysfs)).open()
    with pytest.raises(ProjectorError, match="could not read the framebuffer mode"):
        FramebufferProjector(8, 4, device=str(tmp_path / "fb7"), sysfs_root=str(sysfs)).open()
    proj = FramebufferProjector(8, 4, device=str(dev), sysfs_root=str(sysfs))
    proj.open()
    os.close(proj._fd)
    proj._fd = os.open(dev, os.O_RDONLY)  # a device that refuses writes
    with pytest.raises(ProjectorError, match="writing to .* failed"):
        proj.show(np.zeros((4, 8), np.uint8))
    proj.close()


# -- SDL -----------------------------------------------------------------------------------
def test_sdl_projector_under_the_dummy_driver(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    pygame = pytest.importorskip("pygame")
    from capture.devices.projector_sdl import SDLProjector

    try:
        pygame.display.init()
        pygame.display.quit()
    except pygame.error as exc:  # pragma: no cover - depends on the SDL build
        pytest.skip(f"pygame cannot initialise the dummy video driver: {exc}")
    with pytest.raises(ProjectorError, match="display 3 does not exist"):
        SDLProjector(64, 48, display=3).open()
    # The dummy driver's one display is 1024x768: full screen at any other size is refused.
    with pytest.raises(ProjectorError, match="gave a 1024x768 full-screen window, not the projector's 800x600"):
        SDLProjector(800, 600, display=0).open()
    proj = SDLProjector(1024, 768, display=0)
    proj.open()
    try:
        images = pattern_images(1024, 768)
        for k in (0, 1, 5, 11, 15):
            proj.show(images[k])
            shown = proj.shown()
            assert shown.shape == (768, 1024, 3)
            assert np.array_equal(shown[..., 1], images[k]) and np.array_equal(shown[..., 0], images[k]), k
    finally:
        proj.close()


# -- OpenCV camera -------------------------------------------------------------------------
class FakeCapture:
    """A streaming UVC camera: a queue of ``depth`` driver buffers refilled with what the
    projector shows now, so the first ``depth`` frames after a change are stale."""

    def __init__(self, depth=3, size=(64, 48), fail=False, opened=True):
        self.depth, self.size, self.fail, self.opened = depth, size, fail, opened
        self.scene = 0
        self.now_ms = 0.0
        self.queue = deque((self.scene, -1.0) for _ in range(depth))
        self.props = {}
        self.last_ts = 0.0

    def isOpened(self):
        return self.opened

    def set(self, prop, value):
        self.props[prop] = value
        return True

    def get(self, prop):
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return self.size[0]
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return self.size[1]
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.last_ts
        return self.props.get(prop, 0)

    def show(self, scene):
        self.scene = scene

    def grab(self):
        if self.fail or not self.opened:
            return False
        value, ts = self.queue.popleft()
        self.queue.append((self.scene, time.monotonic() * 1000.0))
        self.last_ts = ts
        self._value = value
        return True

    def read(self):
        if not self.grab():
            return False, None
        return True, np.full((self.size[1], self.size[0], 3), self._value, np.uint8)

    def release(self):
        self.opened = False


def _camera(fake, **kw):
    return OpenCVCamera(device=0, width=64, height=48, capture_factory=lambda *a: fake, **kw)


@pytest.mark.parametrize("freshness", ["flush", "timestamp"])
def test_opencv_camera_never_returns_a_stale_frame(freshness):
    fake = FakeCapture(depth=3)
    cam = _camera(fake, flush_frames=3, freshness=freshness, exposure=120, gain=2)
    cam.open()
    assert fake.props[cv2.CAP_PROP_AUTO_EXPOSURE] == 1 and fake.props[cv2.CAP_PROP_EXPOSURE] == 120
    assert fake.props[cv2.CAP_PROP_BUFFERSIZE] == 1
    for scene in (50, 100, 150):
        time.sleep(0.002)
        fake.show(scene)
        frame = cam.grab()
        assert frame.shape == (48, 64) and int(frame[0, 0]) == scene
    cam.close()


def test_opencv_camera_without_flushing_sees_the_old_pattern():
    # The queue is real: with too few frames dropped the kept one predates the pattern.
    fake = FakeCapture(depth=3)
    cam = _camera(fake, flush_frames=1)
    cam.open()
    fake.show(200)
    assert int(cam.grab()[0, 0]) == 0
    cam.close()


def test_opencv_camera_timeout_disconnect_and_size():
    cam = _camera(FakeCapture(fail=True), timeout_s=0.2)
    cam.open()
    t = time.monotonic()
    with pytest.raises(CameraTimeout, match="no frame from camera /dev/video0 in 0.2 s"):
        cam.grab()
    assert time.monotonic() - t < 1.0
    fake = FakeCapture()
    cam = _camera(fake)
    cam.open()
    fake.opened = False
    with pytest.raises(CameraDisconnected, match="disconnected"):
        cam.grab()
    with pytest.raises(CameraError, match="gives 640x480 frames, the rig config asks for 64x48"):
        _camera(FakeCapture(size=(640, 480))).open()
    with pytest.raises(CameraError, match="could not open camera"):
        _camera(FakeCapture(opened=False)).open()


# -- GenICam -------------------------------------------------------------------------------
class _Node:
    def __init__(self, value=None, log=None, name=""):
        self.value, self._log, self._name = value, log, name

    def execute(self):
        self._log.append(self._name)


class _FakeHarvester:
    """Just what GenICamCamera uses of harvesters' Harvester and ImageAcquirer."""

    def __init__(self):
        self.log = []
        nodes = {
            n: _Node()
            for n in ("PixelFormat", "ExposureAuto", "ExposureTime", "GainAuto", "Gain", "TriggerMode", "TriggerSource")
        }
        nodes["Width"], nodes["Height"] = _Node(32), _Node(16)
        nodes["TriggerSoftware"] = _Node(log=self.log, name="trigger")
        self.node_map = type("NodeMap", (), nodes)()
        self.remote_device = self

    def add_file(self, path):
        self.log.append(("cti", path))

    def update(self):
        pass

    def create(self, key):
        self.log.append(("create", key))
        return self

    def start(self):
        self.log.append("start")

    def fetch(self, timeout):
        log = self.log

        class _Buffer:
            def __enter__(self):
                log.append("fetch")
                comp = type("C", (), {"data": np.arange(32 * 16, dtype=np.uint16), "width": 32, "height": 16})
                return type("B", (), {"payload": type("P", (), {"components": [comp]})})

            def __exit__(self, *exc):
                return False

        return _Buffer()

    def destroy(self):
        pass

    def reset(self):
        pass


def test_genicam_triggers_before_each_fetch_and_needs_harvesters():
    fake = _FakeHarvester()
    cam = GenICamCamera(
        "/opt/producer.cti",
        serial_number="123",
        exposure_us=800,
        gain_db=0.0,
        pixel_format="Mono12",
        harvester_factory=lambda: fake,
    )
    cam.open()
    assert cam.size == (32, 16)
    assert fake.node_map.TriggerSource.value == "Software" and fake.node_map.ExposureAuto.value == "Off"
    frame = cam.grab()
    assert frame.shape == (16, 32) and frame.dtype == np.uint16 and frame[1, 0] == 32
    assert fake.log[-2:] == ["trigger", "fetch"] and ("create", {"serial_number": "123"}) in fake.log
    cam.close()
    try:
        import harvesters  # noqa: F401
    except ImportError:
        with pytest.raises(CameraError, match=r"pip install 'p3d\[genicam\]'"):
            GenICamCamera("/opt/producer.cti").open()


# -- rig configs ---------------------------------------------------------------------------
def test_every_checked_in_rig_config_validates():
    files = sorted((ROOT / "configs").glob("rig-*.yaml"))
    assert {f.name for f in files} >= {"rig-sim.yaml", "rig-uvc-serial.yaml", "rig-fb-motor.yaml"}
    kinds = {f.name: load_rig_config(f) for f in files}
    assert kinds["rig-sim.yaml"].simulated and kinds["rig-sim.yaml"].sim_params().views == 8
    uvc = kinds["rig-uvc-serial.yaml"]
    assert (uvc.camera.backend, uvc.projector.backend, uvc.turntable.backend) == ("opencv", "sdl", "serial")
    assert uvc.capture.mode == "interactive" and uvc.capture.rate_hz == 5
    fb = kinds["rig-fb-motor.yaml"]
    assert fb.projector.backend == "fb" and fb.turntable.motorised and fb.capture.mode == "auto"


def test_rig_config_errors_name_the_file_and_key(tmp_path):
    bad = tmp_path / "rig-bad.yaml"
    bad.write_text(
        "camera: {backend: opencv, width: 640, height: 480, exposre: 3}\n"
        "projector: {backend: sdl}\nturntable: {backend: serial, url: loop://}\n"
    )
    with pytest.raises(ConfigError) as err:
        load_rig_config(bad)
    assert str(bad) in str(err.value) and "exposre" in str(err.value) and "unknown key" in str(err.value)
    with pytest.raises(ConfigError, match="use backend sim for all three or for none"):
        rig_from_mapping(
            {"camera": {"backend": "sim"}, "projector": {"backend": "sdl"}, "turntable": {"backend": "sim"}}, "x.yaml"
        )
    with pytest.raises(ConfigError, match="set views and step_deg under capture"):
        rig_from_mapping({"sim": {"views": 4}}, "x.yaml")


def test_flat_sim_params_file_still_reads_as_the_virtual_rig():
    cfg = rig_from_mapping({"views": 5, "step_deg": 72.0, "seed": 3, "camera_width": 320}, "old.yaml")
    assert cfg.simulated and cfg.capture.views == 5 and cfg.capture.rate_hz is None
    params = cfg.sim_params()
    assert (params.views, params.step_deg, params.seed, params.camera_width) == (5, 72.0, 3, 320)
