"""The capture flow with the virtual rig and with fake devices that fail: views written whole,
faults that discard only the current view, --resume, processing while capturing."""

from __future__ import annotations

import dataclasses
import errno
import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from capture.devices import build_rig
from capture.devices.protocols import CameraTimeout, ProjectorError
from capture.devices.turntable_serial import SerialTurntable
from capture.flow import CaptureAborted, check_exposure, coverage
from capture.rig_config import CaptureSettings, load_rig_config
from capture.run import board_from_text, capture_session
from capture.session_writer import existing_views
from capture.sim import SimRigParams, capture_sim_session, load_truth, view_angles
from pipeline import actions
from pipeline.cli import app
from pipeline.session import Session

SMALL = dict(camera_width=256, camera_height=192, supersample=2, mesh_spacing_mm=0.8, seed=11)
VIEWS = 4


def rig_yaml(folder: Path, views: int = VIEWS, **capture) -> Path:
    """A small virtual rig config (fast renders) in ``folder``."""
    data = {
        "name": "small virtual rig",
        "camera": {"backend": "sim"},
        "projector": {"backend": "sim"},
        "turntable": {"backend": "sim"},
        "sim": SMALL,
        "capture": {"views": views, "rate_hz": None, "settle_s": 0.0, "table_settle_s": 0.0, **capture},
    }
    path = folder / "rig-small.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def images(session: Path, index: int) -> list[bytes]:
    return [p.read_bytes() for p in Session(session).image_paths(index)]


def angles(session: Path) -> list[float]:
    s = Session(session)
    return [s.view_manifest(i).angle_deg for i in s.view_indices()]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """Four views through the flow with processing in a background process."""
    folder = tmp_path_factory.mktemp("flow")
    result = capture_session(folder / "s", rig_config=rig_yaml(folder), process=True)
    return folder / "s", result


class Failing:
    """Wraps a device; its ``method`` raises ``exc`` on call number ``at`` (1-based)."""

    def __init__(self, inner, method: str, at: int, exc: Exception):
        self.inner, self.method, self.at, self.exc, self.calls = inner, method, at, exc, 0

    def __getattr__(self, name):
        attr = getattr(self.inner, name)
        if name != self.method:
            return attr

        def call(*args, **kwargs):
            self.calls += 1
            if self.calls == self.at:
                raise self.exc
            return attr(*args, **kwargs)

        return call


def test_flow_writes_what_capture_sim_session_writes(uninterrupted, tmp_path):
    session, result = uninterrupted
    ref = capture_sim_session(tmp_path / "ref", SimRigParams(views=VIEWS, **SMALL))
    assert result.views == [0, 1, 2, 3]
    assert angles(session) == angles(ref) == result.angles
    for i in range(VIEWS):
        assert images(session, i) == images(ref, i), i
    truth, truth_ref = load_truth(session), load_truth(ref)
    assert np.array_equal(truth.true_angles_deg, truth_ref.true_angles_deg)
    assert all(v is not None for v in truth.views)
    assert np.array_equal(truth.views[2].points, truth_ref.views[2].points)
    rig = json.loads((session / "session.json").read_text())["rig"]
    assert rig["capture"] == {"mode": "auto", "views": 4, "step_deg": 45.0} and rig["simulated"] is True
    vm = json.loads((session / "views" / "001" / "view.json").read_text())
    assert vm["exposure"]["advice"] == [] and 0.3 < vm["exposure"]["white_p99"] < 1.0


def test_processing_while_capturing_leaves_nothing_to_compute(uninterrupted):
    session, result = uninterrupted
    rep = result.processing
    assert rep.registered and rep.views == [0, 1, 2, 3] and not rep.errors
    assert rep.computed["decode"] == 4 and rep.computed["cloud"] == 4 and rep.computed["register"] >= 1
    assert rep.ready_at >= result.last_view_at
    again = actions.run(session, ["decode", "cloud", "register"])
    assert {(r.stage, r.status) for r in again} == {("decode", "fresh"), ("cloud", "fresh"), ("register", "fresh")}
    poses = json.loads((session / "work" / "register" / "poses.json").read_text())
    assert [v["index"] for v in poses["views"]] == [0, 1, 2, 3]


def test_camera_timeout_mid_view_keeps_completed_views_and_resume_completes(uninterrupted, tmp_path):
    folder = tmp_path
    config = rig_yaml(folder)
    timeout = CameraTimeout("no frame from camera /dev/video0 in 2 s")

    def faulty(cfg):
        rig = build_rig(cfg)
        return dataclasses.replace(rig, camera=Failing(rig.camera, "grab", 2 * 20 + 8, timeout))

    with pytest.raises(CaptureAborted) as err:
        capture_session(folder / "s", rig_config=config, rig_factory=faulty)
    msg = str(err.value)
    assert "view 002 discarded: no frame from camera /dev/video0 in 2 s" in msg
    assert "views 000–001 are kept" in msg and f"p3d capture {folder / 's'} --resume" in msg
    assert err.value.exit_code == 5
    assert sorted(p.name for p in (folder / "s" / "views").iterdir()) == ["000", "001"]

    result = capture_session(folder / "s", resume=True)  # the rig config recorded in session.json
    assert result.views == [2, 3]
    whole, _ = uninterrupted
    assert Session(folder / "s").view_indices() == [0, 1, 2, 3]
    assert angles(folder / "s") == angles(whole)
    for i in (1, 2, 3):
        assert images(folder / "s", i) == images(whole, i), i
    again = capture_session(folder / "s", resume=True, say=(said := []).append)
    assert again.views == [] and "already has 4 of 4 views" in said[0]


def test_disk_full_discards_the_view_cleanly(tmp_path, monkeypatch):
    import capture.session_writer as sw

    real, calls = sw.cv2.imwrite, []

    def imwrite(path, img):
        calls.append(path)
        if len(calls) == 20 + 6:  # view 001's sixth image
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, img)

    monkeypatch.setattr(sw.cv2, "imwrite", imwrite)
    with pytest.raises(CaptureAborted, match=r"view 001 discarded: the disk is full .* view 000 is kept"):
        capture_session(tmp_path / "s", rig_config=rig_yaml(tmp_path, views=2), process=True, process_mode="thread")
    assert sorted(p.name for p in (tmp_path / "s" / "views").iterdir()) == ["000"]


def test_projector_failure_names_the_projector(tmp_path):
    def faulty(cfg):
        rig = build_rig(cfg)
        exc = ProjectorError("writing to /dev/fb0 failed: Input/output error")
        return dataclasses.replace(rig, projector=Failing(rig.projector, "show", 21 + 3, exc))

    with pytest.raises(CaptureAborted, match="view 001 discarded: writing to /dev/fb0 failed"):
        capture_session(tmp_path / "s", rig_config=rig_yaml(tmp_path, views=3), rig_factory=faulty)
    assert existing_views(tmp_path / "s") == [0]
    assert not list((tmp_path / "s" / "views").glob(".tmp-*"))


def test_exposure_reject_discards_a_dark_view(tmp_path):
    cfg = rig_yaml(tmp_path, views=2, exposure_check="reject", dark_level=0.99)
    with pytest.raises(CaptureAborted, match=r"view 000 discarded: the exposure check failed \(too dark"):
        capture_session(tmp_path / "s", rig_config=cfg)
    assert existing_views(tmp_path / "s") == []


class SensorPeer:
    """An angle sensor on a local TCP port sending ``A <deg>`` every 20 ms while ``on``."""

    def __init__(self):
        self.angle, self.on = 0.0, True
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen()
        self.url = f"socket://127.0.0.1:{self.srv.getsockname()[1]}"
        self.stop = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        conn, _ = self.srv.accept()
        while not self.stop.is_set():
            if self.on:
                conn.sendall(f"A {self.angle:.0f}\n".encode() + (b"\x00garbage\n" if self.angle == 45 else b""))
            time.sleep(0.02)
        conn.close()

    def close(self):
        self.stop.set()
        self.srv.close()


class ScriptedOperator:
    """Answers polls from a script: strings are commands, callables run first (the hand on the table)."""

    def __init__(self, script):
        self.script, self.said, self.statuses = list(script), [], []

    def status(self, text):
        self.statuses.append(text)

    def say(self, text):
        self.said.append(text)

    def poll(self, timeout_s):
        step = self.script.pop(0) if self.script else "q"
        if callable(step):
            step()
            return None
        return step


def _mixed_rig(cfg, table):
    rig = build_rig(cfg)
    return dataclasses.replace(rig, turntable=table)


def test_interactive_with_a_serial_sensor_that_goes_silent(tmp_path):
    peer = SensorPeer()
    table = SerialTurntable(peer.url, timeout_s=0.3, stale_s=0.1, reconnect_delay_s=0.05)
    op = ScriptedOperator(
        [
            lambda: time.sleep(0.15),
            "",  # view 000 at 0°
            lambda: setattr(peer, "angle", 45.0),
            lambda: time.sleep(0.15),
            "",  # turned to 45° (with garbage)
            "hello",
            "+10",
            lambda: setattr(peer, "on", False),
            lambda: time.sleep(0.2),
            "",  # the sensor falls silent
        ]
    )
    cfg = rig_yaml(tmp_path, views=8, mode="interactive")
    try:
        with pytest.raises(CaptureAborted) as err:
            capture_session(tmp_path / "s", rig_config=cfg, operator=op, rig_factory=lambda c: _mixed_rig(c, table))
    finally:
        peer.close()
    assert "view 002 discarded: no angle line (A <deg>) from the turntable" in str(err.value)
    assert "views 000–001 are kept" in str(err.value)
    assert angles(tmp_path / "s") == [0.0, 45.0]
    assert table.garbage > 0
    assert any("unknown command 'hello'" in s for s in op.said)
    assert any("turned by hand" in s for s in op.said)
    assert any("view 001 written at 45.0°" in s for s in op.said)
    assert any("angle   45.0°" in s and "views 2/8" in s for s in op.statuses)
    assert any("---" in s and "no angle line" in s for s in op.statuses)


class HandTurnedTable:
    """A sensor table the test turns; ``script`` holds the next readings, then ``value`` holds."""

    motorised = False

    def __init__(self):
        self.value, self.script = 0.0, []

    def open(self):
        pass

    def close(self):
        pass

    def angle(self):
        return self.script.pop(0) if self.script else self.value

    def rotate_by(self, degrees):
        raise AssertionError("a hand-turned table is never commanded")


def test_table_moved_during_a_view_is_retried_and_auto_needs_a_motor(tmp_path):
    table = HandTurnedTable()

    def jolt():  # the next readings: the status line, the view's start, its end (moved)
        table.script = [0.0, 0.0, 3.0]

    op = ScriptedOperator([jolt, "", "", "q"])
    cfg = rig_yaml(tmp_path, views=3, mode="interactive")
    result = capture_session(tmp_path / "s", rig_config=cfg, operator=op, rig_factory=lambda c: _mixed_rig(c, table))
    assert result.views == [0]
    assert any(
        "view 000 discarded: the table turned +3.0° while the patterns ran" in s and "try again" in s for s in op.said
    )
    with pytest.raises(CaptureAborted, match="view 001 discarded: auto mode needs a motorised table"):
        capture_session(tmp_path / "s", resume=True, mode="auto", rig_factory=lambda c: _mixed_rig(c, table))
    assert existing_views(tmp_path / "s") == [0]


def test_cli_capture_resume_and_errors(tmp_path):
    runner = CliRunner()
    cfg = rig_yaml(tmp_path, views=2)
    s = tmp_path / "s"
    res = runner.invoke(app, ["capture", str(s), "--rig-config", str(cfg), "--process"])
    assert res.exit_code == 0, res.output
    assert "registered cloud of 2 views ready" in res.output
    (s / "views" / ".tmp-002-dead").mkdir()  # what a killed capture leaves behind
    res = runner.invoke(app, ["capture", str(s), "--resume", "--views", "3"])
    assert res.exit_code == 0, res.output
    assert "1 view(s) written now" in res.output and existing_views(s) == [0, 1, 2]
    assert not list((s / "views").glob(".tmp-*"))
    assert angles(s) == list(view_angles(SimRigParams(views=3, **SMALL))[1])
    res = runner.invoke(app, ["capture", str(s), "--resume", "--views", "4", "--width", "320"])
    assert res.exit_code == 2 and "was captured with a 256x192 camera; this rig's is 320x240" in res.output
    res = runner.invoke(app, ["capture", str(tmp_path / "t"), "--rig", "nosuch"])
    assert res.exit_code == 2 and "unknown rig 'nosuch'" in res.output
    res = runner.invoke(
        app, ["capture", str(tmp_path / "t"), "--rig-config", "configs/rig-uvc-serial.yaml", "--width", "320"]
    )
    assert res.exit_code == 2 and "virtual rig only" in res.output


def test_real_rig_without_calibration_is_refused(tmp_path):
    cfg = load_rig_config(Path(__file__).resolve().parent.parent / "configs" / "rig-uvc-serial.yaml")
    cfg = cfg.model_copy(update={"calibration": None})
    with pytest.raises(Exception, match="needs its calibration"):
        build_rig(cfg)


def test_exposure_check_advice():
    s = CaptureSettings()
    rng = np.random.default_rng(0)
    good_white = np.clip(rng.normal(170, 20, (60, 80)), 0, 254).astype(np.uint8)
    black = (good_white * 0.05).astype(np.uint8)
    assert check_exposure(good_white, black, s).advice == []
    dark = check_exposure((good_white // 5).astype(np.uint8), black // 5, s)
    assert len(dark.advice) == 1 and dark.advice[0].startswith("too dark") and dark.white_p99 < 0.25
    sat = good_white.copy()
    sat[:10] = 255
    assert check_exposure(sat, black, s).advice[0].startswith("saturated: 16.7 %")
    washed = check_exposure(good_white, (good_white * 0.7).astype(np.uint8), s)
    assert washed.advice[0].startswith("too little contrast: black is 70 %") or washed.advice[0].startswith(
        "too little contrast: black is 69 %"
    )
    deep = check_exposure(good_white.astype(np.uint16) * 257, black.astype(np.uint16) * 257, s)
    assert deep.advice == [] and abs(deep.white_p99 - check_exposure(good_white, black, s).white_p99) < 0.01


def test_coverage_ring_and_largest_gap():
    bar, gap = coverage([], 22.5)
    assert bar == "." * 36 and gap == 360.0
    bar, gap = coverage([0.0, 90.0], 22.5)
    # 10° cells centred at 5°, 15°, …: a view covers the four cells within 22.5° of it.
    assert bar == "##" + "." * 5 + "####" + "." * 23 + "##"
    assert gap == 270.0
    bar, gap = coverage([45.0 * k + 0.5 for k in range(8)], 22.5)
    assert bar == "#" * 36 and gap == pytest.approx(45.0)


def test_a_worker_that_dies_is_reported_not_waited_for(tmp_path):
    from capture.background import BackgroundProcessor

    proc = BackgroundProcessor(tmp_path, mode="process").start()
    proc._worker.terminate()  # as if killed for memory
    proc._worker.join()
    t = time.monotonic()
    rep = proc.finish(timeout=30)
    assert time.monotonic() - t < 5
    assert not rep.registered and "background worker ended unexpectedly" in rep.errors[0]


# -- calibration sessions on a (fake) real rig ---------------------------------------------
class _Mirror:
    """Projector + camera in one: the camera sees the projector's image scaled to its sensor, so
    every camera pixel's true projector coordinate is known."""

    def __init__(self, camera_size, projector_size):
        self.camera_size, self.projector_size, self.shown = camera_size, projector_size, None

    def open(self):
        pass

    def close(self):
        pass

    def show(self, image):
        self.shown = image

    def grab(self):
        import cv2

        w, h = self.camera_size
        frame = cv2.resize(self.shown, (w, h), interpolation=cv2.INTER_NEAREST)
        return np.clip(frame.astype(np.int16) * 0.8 + 20, 0, 255).astype(np.uint8)  # black level, gain


class _MirrorProjector:
    def __init__(self, mirror):
        self.mirror, self.size = mirror, mirror.projector_size

    def open(self):
        pass

    def close(self):
        pass

    def show(self, image):
        self.mirror.show(image)


class _MirrorCamera:
    def __init__(self, mirror):
        self.mirror, self.size = mirror, mirror.camera_size

    def open(self):
        pass

    def close(self):
        pass

    def grab(self):
        return self.mirror.grab()


class _FixedTable:
    motorised = False

    def open(self):
        pass

    def close(self):
        pass

    def angle(self):
        return 30.0


def test_calibration_capture_projects_the_42_patterns_and_marks_table_views(tmp_path):
    from capture.devices import Rig
    from capture.flow import CaptureFlow, prepare_session
    from capture.sim.rig import default_rig_calibration
    from pipeline.calibrate.colrow import decode_colrow_files

    cal = default_rig_calibration((320, 240), (160, 120))
    mirror = _Mirror((320, 240), (160, 120))
    rig = Rig("bench mirror", _MirrorCamera(mirror), _MirrorProjector(mirror), _FixedTable(), cal)
    settings = CaptureSettings(mode="interactive", views=2, rate_hz=None, settle_s=0.0, exposure_check="off")
    board = board_from_text("9x6x20")
    plan = prepare_session(tmp_path / "cal", rig, settings, resume=False, board=board)
    op = ScriptedOperator(["", "t"])
    CaptureFlow(rig, plan, settings).run_interactive(2, op)
    s = Session(tmp_path / "cal")
    assert (s.manifest.kind, s.manifest.pattern_set) == ("calibration", "gray-colrow-inv")
    assert tuple(s.manifest.board.inner_corners) == (9, 6) and s.manifest.board.square_mm == 20.0
    assert s.view_manifest(0).angle_deg is None and s.view_manifest(1).angle_deg == 30.0
    assert "view 000 written (hand-held board)" in op.said and "view 001 written at 30.0°" in op.said
    # What was projected decodes back to the projector pixel each camera pixel looks at.
    dec = decode_colrow_files(s.image_paths(0), (160, 120), subpixel=False)
    j, i = np.mgrid[0:240, 0:320]
    assert dec.mask.mean() > 0.99
    assert np.array_equal(dec.u[dec.mask], (i // 2)[dec.mask]) and np.array_equal(dec.v[dec.mask], (j // 2)[dec.mask])

    with pytest.raises(Exception, match="calibration sessions with `p3d capture-calibration`"):
        capture_session(tmp_path / "sim-cal", rig_config=rig_yaml(tmp_path, mode="interactive"), board=board)
    bad = CliRunner().invoke(app, ["capture", str(tmp_path / "x"), "--board", "9x6"])
    assert bad.exit_code == 2 and "must look like 9x6x20" in bad.output
