"""The command line: help everywhere, clean errors with exit codes, work/ untouched on bad input."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
from typer.testing import CliRunner

from pipeline.cli import app

runner = CliRunner()


def tree_digest(folder: Path) -> dict[str, str]:
    """Relative path → sha256 of every file under ``folder`` (empty if it does not exist)."""
    if not folder.exists():
        return {}
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def p3d(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def test_every_command_and_option_has_help():
    import typer.main

    group = typer.main.get_command(app)
    assert {"decode", "cloud", "run", "status", "capture"} <= set(group.commands)
    for name, command in group.commands.items():
        assert command.help and command.help.strip().endswith("."), name
        for param in command.params:
            assert param.help and len(param.help.split()) >= 3, f"{name} {param.name}"
    assert p3d("decode", "--help").exit_code == 0


def test_run_and_status_through_the_cli(raw_session):
    res = p3d("run", raw_session, "--to", "decode")
    assert res.exit_code == 0, res.output
    status = p3d("status", raw_session)
    assert status.exit_code == 0
    assert "decode     view 000  fresh" in status.output and "cloud      view 000  missing" in status.output


def test_unknown_stage_and_unknown_config_key(raw_session):
    res = p3d("run", raw_session, "--from", "polish")
    assert res.exit_code != 0 and "unknown stage 'polish'" in res.output
    res = p3d("decode", raw_session, "--set", "decode.min_contrats=3")
    assert res.exit_code == 2 and "decode.min_contrats" in res.output and "unknown key" in res.output


# -- bad input: a clear message naming the file, non-zero exit, work/ as it was -------------


def _expect_failure(session: Path, *expected: str, args: tuple[str, ...] = ()) -> str:
    before = tree_digest(session / "work")
    res = p3d("run", session, *args)
    assert res.exit_code != 0, res.output
    assert "Traceback" not in res.output
    for text in expected:
        assert text in res.output, res.output
    assert tree_digest(session / "work") == before
    return res.output


def test_missing_image(processed_session):
    img = processed_session / "views" / "002" / "07.png"
    img.unlink()
    _expect_failure(processed_session, str(img), "image missing")


def test_corrupt_image(processed_session):
    img = processed_session / "views" / "004" / "13.png"
    data = img.read_bytes()
    img.write_bytes(data[: len(data) // 3])  # truncated mid-stream
    _expect_failure(processed_session, str(img))


def test_garbage_image(processed_session):
    img = processed_session / "views" / "001" / "00.png"
    img.write_bytes(b"this is not a png at all")
    _expect_failure(processed_session, str(img))


def test_image_of_wrong_size(processed_session):
    img = processed_session / "views" / "005" / "03.png"
    cv2.imwrite(str(img), np.zeros((100, 120), np.uint8))
    _expect_failure(processed_session, str(img), "120×100", "expected 512×384")


def test_missing_calibration(processed_session):
    cal = processed_session / "calibration.json"
    cal.unlink()
    _expect_failure(processed_session, str(cal), "missing")


def test_malformed_calibration(processed_session):
    cal = processed_session / "calibration.json"
    cal.write_text("{ not json")
    _expect_failure(processed_session, str(cal), "not valid JSON")


def test_calibration_missing_key(processed_session):
    cal = processed_session / "calibration.json"
    data = json.loads(cal.read_text())
    del data["projector"]["K"]
    cal.write_text(json.dumps(data))
    _expect_failure(processed_session, str(cal), "projector.K", "missing required key")


def test_non_finite_number_in_calibration(processed_session):
    cal = processed_session / "calibration.json"
    data = json.loads(cal.read_text())
    data["camera"]["dist"][0] = float("nan")
    cal.write_text(json.dumps(data))  # json writes NaN, which Python's reader accepts
    _expect_failure(processed_session, str(cal), "camera.dist", "non-finite")


def test_unknown_pattern_set(processed_session):
    manifest = processed_session / "session.json"
    data = json.loads(manifest.read_text())
    data["pattern_set"] = "phase-shift-4"
    manifest.write_text(json.dumps(data))
    _expect_failure(processed_session, str(manifest), "pattern_set", "unknown pattern set")


def test_incomplete_view(processed_session):
    vj = processed_session / "views" / "006" / "view.json"
    data = json.loads(vj.read_text())
    data["complete"] = False
    vj.write_text(json.dumps(data))
    _expect_failure(processed_session, str(vj), "incomplete")


def test_missing_session_folder(tmp_path):
    res = p3d("run", tmp_path / "nope")
    assert res.exit_code == 2 and "session folder does not exist" in res.output


def test_capture_refuses_a_session_with_views(raw_session):
    res = p3d("capture", raw_session, "--width", "64", "--views", "1")
    assert res.exit_code != 0 and "already holds views" in res.output


def test_capture_then_run_small(tmp_path):
    session = tmp_path / "tiny"
    res = p3d("capture", session, "--width", "320", "--views", "2", "--seed", "3")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "tiny.truth" / "truth.json").is_file()
    assert not any(p.name.endswith(".truth") for p in session.iterdir())
    # Two views 45 degrees apart at 320 px overlap too little to register (the later
    # stages are tested on the 8-view sample); this checks capture feeds the stages.
    res = p3d("run", session, "--to", "cloud")
    assert res.exit_code == 0, res.output
    assert (session / "work" / "cloud" / "view-001.ply").is_file()


def test_bad_last_view_in_fresh_session_writes_nothing(raw_session):
    # Pre-flight checks every image header before any view is decoded.
    img = raw_session / "views" / "007" / "19.png"
    cv2.imwrite(str(img), np.zeros((384, 500), np.uint8))
    res = p3d("run", raw_session)
    assert res.exit_code == 2 and str(img) in res.output
    assert not (raw_session / "work").exists()


def test_calibration_checked_before_decode_runs(raw_session):
    cal = raw_session / "calibration.json"
    data = json.loads(cal.read_text())
    data["turntable"]["axis"] = [0.0, 0.0, 2.0]
    cal.write_text(json.dumps(data))
    res = p3d("run", raw_session)
    assert res.exit_code == 2 and "unit vector" in res.output and str(cal) in res.output
    assert not (raw_session / "work").exists()


def test_a_start_that_names_its_command_builds_only_that_one():
    """``p3d status …`` builds the status command alone; ``--help`` first, no command or an unknown
    name get the whole command line, which lists (or refuses) them as before."""
    import typer.main

    from pipeline import cli

    assert cli.invoked_command(["status", "s"]) == "status"
    assert cli.invoked_command(["--debug", "decode", "s", "--force"]) == "decode"
    assert cli.invoked_command(["--help", "status"]) is None
    assert cli.invoked_command([]) is None and cli.invoked_command(["nosuch"]) is None
    whole = typer.main.get_command(cli.build_app())
    alone = typer.main.get_command(cli.build_app("status"))
    assert set(alone.commands) == {"status"}
    assert set(whole.commands) == set(cli._all_commands())
    assert {p.name for p in alone.commands["status"].params} == {p.name for p in whole.commands["status"].params}
    sample = Path(__file__).resolve().parent.parent / "sessions" / "sample-bust"
    result = runner.invoke(cli.build_app("status"), ["status", str(sample)])
    assert result.exit_code == 0 and "gray10-lineshift8" in result.output, result.output
