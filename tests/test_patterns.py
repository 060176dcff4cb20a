"""Pattern sets as codecs (pipeline.patterns): images per the contract, decoders against known
projector coordinates, bad session.json pattern parameters, and a phase-gray scan end to end."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import yaml

from pipeline import patterns as registry
from pipeline.cloud.pixels import triangulate_pixels
from pipeline.cloud.triangulate import triangulate_exact
from pipeline.decode.params import DecodeParams
from pipeline.errors import SessionError
from pipeline.session import Session

H, W = 120, 200


# -- the images ------------------------------------------------------------------------------


def test_image_counts_follow_the_contract():
    assert registry.build("gray10-lineshift8", None, 800, 600).image_count == 20
    assert registry.build("phase-gray", {"steps": 4, "period": 16}, 800, 600).image_count == 13  # the example
    assert registry.build("phase-gray", {"steps": 8, "period": 8}, 800, 600).image_count == 18
    assert registry.build("gray-colrow-inv", None, 800, 600).image_count == 42
    assert registry.build("gray-colrow-inv", None, 1280, 720).image_count == 44
    for name in registry.NAMES:
        codec = registry.build(name, registry.codec_class(name).default_pattern, 800, 600)
        images = codec.images()
        assert len(images) == codec.image_count and all(
            im.shape == (600, 800) and im.dtype == np.uint8 for im in images
        )
        if not name.startswith("fringe-"):  # SLStudio's phase sets have no white or black image
            assert (images[0] == 255).all() and (images[1] == 0).all()  # white, black


def test_phase_gray_images_are_the_contracts_formula():
    codec = registry.build("phase-gray", {"steps": 4, "period": 16}, 800, 600)
    images = codec.images()
    c = np.arange(800)
    for k in range(4):
        expected = np.rint(255 * (0.5 + 0.5 * np.cos(2 * np.pi * c / 16 - 2 * np.pi * k / 4)))
        assert np.array_equal(images[2 + k][0], expected) and (images[2 + k] == images[2 + k][0]).all()
    gray = c ^ (c >> 1)
    for i, bit in enumerate(range(9, 2, -1)):  # B - 1 = 9 down to b - 1 = 3
        assert np.array_equal(images[6 + i][0] == 255, ((gray >> bit) & 1) == 1)


def test_gray_colrow_inv_images_and_their_inverses():
    codec = registry.build("gray-colrow-inv", None, 1280, 720)
    images = codec.images()
    c, r = np.arange(1280), np.arange(720)
    for i, bit in enumerate(range(10, -1, -1)):
        assert np.array_equal(images[2 + i][0] == 255, (((c ^ (c >> 1)) >> bit) & 1) == 1)
        assert np.array_equal(images[2 + 11 + i], 255 - images[2 + i])
    for i, bit in enumerate(range(9, -1, -1)):
        assert np.array_equal(images[24 + i][:, 0] == 255, (((r ^ (r >> 1)) >> bit) & 1) == 1)
        assert np.array_equal(images[34 + i], 255 - images[24 + i])


# -- decoders on images of a known projector coordinate ----------------------------------------


def warp(x, y):
    """Projector u of camera (x, y): a smooth surface, about 0.4 columns a camera pixel, and a
    depth edge at x = 120 where u jumps by 9.3 columns (another surface behind)."""
    u = 150.0 + 0.41 * x + 0.03 * y + 2e-4 * x * x - 1e-4 * x * y
    return u + np.where(x >= 120, 9.3, 0.0)


def shoot(codec, gamma: float = 2.2, noise: float = 1.0, seed: int = 0) -> np.ndarray:
    """Camera images of ``codec``'s patterns through :func:`warp`: each pixel averages 5 × 5
    samples of the projected light (sent value ** gamma, projector pixels as boxes), then a
    Gaussian blur of 0.6 px, 15 + 180 · light + noise, 8-bit. Returns (n, H, W) uint8."""
    s = (np.arange(5) + 0.5) / 5 - 0.5
    ys = np.arange(H)[:, None, None, None] + s[None, None, :, None]
    xs = np.arange(W)[None, :, None, None] + s[None, None, None, :]
    u = warp(np.broadcast_to(xs, (H, W, 5, 5)), np.broadcast_to(ys, (H, W, 5, 5)))
    col = np.clip(np.floor(u + 0.5).astype(int), 0, codec.projector_width - 1)
    row = np.clip(np.floor(np.broadcast_to(ys, (H, W, 5, 5)) * 0.5 + 100.5).astype(int), 0, codec.projector_height - 1)
    rng = np.random.default_rng(seed)
    out = []
    for p in codec.profiles():
        light = (p.values.astype(float) / 255.0) ** gamma
        lit = light[col] if p.axis == "columns" else light[row]
        img = cv2.GaussianBlur(lit.mean(axis=(2, 3)).astype(np.float32), (0, 0), 0.6)
        out.append(np.clip(np.rint(15 + 180 * img + rng.normal(0, noise, (H, W))), 0, 255).astype(np.uint8))
    return np.stack(out)


def test_phase_gray_decodes_every_pixel_to_its_column_and_rejects_the_depth_edge():
    codec = registry.build("phase-gray", {"steps": 8, "period": 8}, 800, 600)
    images = shoot(codec)
    obs = codec.decode(images, DecodeParams())
    assert obs.kind == "pixel" and np.array_equal(obs.x, np.rint(obs.x)) and np.array_equal(obs.y, np.rint(obs.y))
    err = obs.column - warp(obs.x, obs.y)
    # Every pixel away from the edge and the image border is decoded, to a small fraction of a column.
    inner = (np.abs(obs.x - 119.5) > 3) & (obs.x > 1) & (obs.x < W - 2) & (obs.y > 1) & (obs.y < H - 2)
    assert inner.sum() >= 0.99 * (W - 10) * (H - 4)
    assert np.sqrt(np.mean(err[inner] ** 2)) < 0.012 and np.abs(err[inner]).max() < 0.05
    # At the depth edge: no wrong fringe order (P = 8 columns), the pixels that mix both
    # surfaces rejected; the next ones, whose light the blur mixes by up to a fifth, stay
    # within a quarter column (a 3 x 3 window cannot tell that from a slope).
    assert np.abs(err).max() < 0.3
    assert not np.isin(obs.x, (119, 120)).any()
    assert obs.rejected["inconsistent"] >= 2 * (H - 2)
    # The 3 x 3 estimator averages the per-pixel noise down.
    plain = codec.decode(images, DecodeParams(phase_window="1x1"))
    e1 = (plain.column - warp(plain.x, plain.y))[(np.abs(plain.x - 119.5) > 3)]
    assert np.sqrt(np.mean(err[inner] ** 2)) < 0.6 * np.sqrt(np.mean(e1[np.abs(e1) < 1] ** 2))


def test_phase_gray_with_four_steps_and_gamma_learns_its_phase_error():
    """N = 4 aliases gamma's 3rd and 5th harmonics into the phase: the table learned from the
    view's own residuals takes most of that error out."""
    import pipeline.patterns.phase_decode as phase_decode

    codec = registry.build("phase-gray", {"steps": 4, "period": 16}, 800, 600)
    images = shoot(codec, gamma=2.2, noise=0.3)
    inner = None
    rms = {}
    for table in (False, True):
        phase_decode.PHASE_TABLE = table
        try:
            obs = codec.decode(images, DecodeParams())
        finally:
            phase_decode.PHASE_TABLE = True
        err = obs.column - warp(obs.x, obs.y)
        inner = (np.abs(obs.x - 119.5) > 3) & (obs.x > 1) & (obs.x < W - 2)
        rms[table] = np.sqrt(np.mean(err[inner] ** 2))
    assert rms[True] < 0.7 * rms[False], rms


def test_gray_colrow_inv_stripe_edges_lie_at_their_half_columns():
    codec = registry.build("gray-colrow-inv", None, 800, 600)
    images = shoot(codec, gamma=2.2, noise=1.0)
    obs = codec.decode(images, DecodeParams())
    assert obs.kind == "line" and np.array_equal(obs.column - 0.5, np.rint(obs.column - 0.5))
    err = obs.column - warp(obs.x, obs.y)
    away = np.abs(obs.x - 119.5) > 2
    assert away.sum() > 0.9 * H * (W * 0.41 - 12)  # about one edge per column per row
    assert np.sqrt(np.mean(err[away] ** 2)) < 0.06
    assert np.all(np.diff(obs.y) >= 0)  # sorted by row


def test_pixel_triangulation_is_the_exact_solver():
    from capture.sim.rig import default_rig_calibration

    calib = default_rig_calibration((512, 384), (800, 600))
    rng = np.random.default_rng(3)
    x = rng.integers(0, 512, 5000).astype(float)
    y = rng.integers(0, 384, 5000).astype(float)
    x[:500] += rng.random(500)  # off the pixel grid (stripe edges)
    c = rng.uniform(-20, 820, 5000)
    p, v = triangulate_pixels(x, y, c, calib)
    pe, ve = triangulate_exact(x, y, c, calib)
    assert np.array_equal(v, ve) and v.sum() > 3000
    assert np.abs(p[v] - pe[v]).max() < 1e-7


@pytest.mark.parametrize("k1", [0.0, 0.3, -0.3])
def test_pixels_dropped_unsolved_are_outside_the_volume(k1):
    """What ``volume`` drops before the solver is below (1) or above (2) the working volume
    wherever the solver would have put it; the others get the same points. With strong barrel
    distortion (k1 = -0.3) the projector's columns fold back within the volume's height on
    most rays: those are not certified, and nothing wrong may be dropped there either."""
    from capture.sim.rig import default_rig_calibration
    from pipeline.cloud.params import CloudParams
    from pipeline.cloud.volume import Cylinder, resolve_volume
    from pipeline.session import Calibration

    calib = default_rig_calibration((512, 384), (800, 600))
    if k1:  # a strongly distorted projector: its columns are curved across the volume
        raw = calib.model_dump()
        raw["projector"]["dist"][0] = k1
        calib = Calibration.model_validate(raw)
    cylinder = Cylinder(calib.turntable, *resolve_volume(CloudParams(), calib))
    rng = np.random.default_rng(5)
    n = 40000
    x = rng.integers(0, 512, n).astype(float)
    y = rng.integers(0, 384, n).astype(float)
    c = rng.uniform(-20, 820, n)
    p, v = triangulate_pixels(x, y, c, calib)
    outside = np.zeros(n, np.uint8)
    pd, vd = triangulate_pixels(x, y, c, calib, volume=cylinder, outside=outside)
    inside = np.empty(n, bool)
    cylinder.block(p[:, 0], p[:, 1], p[:, 2], inside)
    h = (p - cylinder.origin) @ cylinder.axis
    dropped = outside > 0
    below = v & (h < cylinder.z_min)
    if k1 >= 0:  # most of what the solver puts below the volume never reaches it
        assert (outside[below] == 1).mean() > 0.9 and dropped.sum() > 0.2 * n
    assert not (inside & dropped).any()
    assert np.all(~v[outside == 1] | (h[outside == 1] < cylinder.z_min))
    assert np.all(~v[outside == 2] | (h[outside == 2] > cylinder.z_max))
    assert not vd[dropped].any() and np.array_equal(vd[~dropped], v[~dropped])
    kept = ~dropped & v
    assert np.abs(pd[kept] - p[kept]).max() < 1e-7  # (the solver's tolerance: warm starts differ)


# -- bad pattern parameters -------------------------------------------------------------------


def phase_session(raw_session, tmp_path, pattern, images: int | None = None):
    """The sample session relabelled as phase-gray with ``pattern``; view 000 holds ``images``
    PNGs (the 20 of the sample, trimmed)."""
    root = tmp_path / "phase"
    shutil.copytree(raw_session, root)
    manifest = json.loads((root / "session.json").read_text())
    manifest["pattern_set"] = "phase-gray"
    if pattern is None:
        manifest.pop("pattern", None)
    else:
        manifest["pattern"] = pattern
    (root / "session.json").write_text(json.dumps(manifest))
    if images is not None:
        for view in (root / "views").iterdir():
            for png in view.glob("*.png"):
                if int(png.stem) >= images:
                    png.unlink()
    return root


@pytest.mark.parametrize(
    "pattern, key, words",
    [
        (None, "pattern.steps", "missing required key"),
        ({"period": 8}, "pattern.steps", "missing required key"),
        ({"steps": 2, "period": 8}, "pattern.steps", "greater than or equal to 3"),
        ({"steps": 8, "period": 12}, "pattern.period", "power of two"),
        ({"steps": 8, "period": 2048}, "pattern.period", "less than or equal to 1024"),
        ({"steps": 8, "period": 8, "phase": 1}, "pattern.phase", "unknown key"),
    ],
)
def test_bad_pattern_parameters_name_session_json_and_the_key(raw_session, tmp_path, pattern, key, words):
    from typer.testing import CliRunner

    from pipeline.cli import app

    root = phase_session(raw_session, tmp_path, pattern)
    with pytest.raises(SessionError) as err:
        _ = Session(root).manifest
    assert err.value.path.name == "session.json" and err.value.key == key and words in err.value.message
    result = CliRunner().invoke(app, ["run", str(root)])
    assert result.exit_code != 0 and "session.json" in result.output and key in result.output
    assert not (root / "work").exists()  # nothing written


def test_image_count_inconsistent_with_the_parameters(raw_session, tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    # N = 4, P = 16 is 13 images; the views hold 20.
    root = phase_session(raw_session, tmp_path, {"steps": 4, "period": 16})
    with pytest.raises(SessionError) as err:
        Session(root).view_indices()
    assert err.value.path.name == "session.json" and err.value.key == "pattern" and "13 images" in err.value.message
    result = CliRunner().invoke(app, ["run", str(root)])
    assert result.exit_code != 0 and "session.json [pattern]" in result.output
    assert not (root / "work").exists()
    # N = 16, P = 8 is 26 images; the views hold 20: an image is missing.
    root = phase_session(raw_session, tmp_path / "b", {"steps": 16, "period": 8})
    with pytest.raises(SessionError, match="needs 26 images"):
        Session(root).view_indices()


def test_capture_rejects_an_unknown_pattern_set(tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    result = CliRunner().invoke(app, ["capture", str(tmp_path / "s"), "--pattern-set", "moire"])
    assert result.exit_code != 0 and "unknown pattern set 'moire'" in result.output
    assert not (tmp_path / "s").exists()


# -- end to end ---------------------------------------------------------------------------------


def test_phase_gray_scan_with_the_virtual_rig_end_to_end(tmp_path):
    """p3d capture --pattern-set phase-gray on a small virtual rig, then decode and cloud: every
    pixel of the bust measured, close to the true surface."""
    from capture.run import capture_session
    from capture.sim.accuracy import cloud_accuracy

    rig = tmp_path / "rig.yaml"
    rig.write_text(
        yaml.safe_dump(
            {
                "name": "small virtual rig",
                "camera": {"backend": "sim"},
                "projector": {"backend": "sim"},
                "turntable": {"backend": "sim"},
                "sim": dict(camera_width=384, camera_height=288, supersample=2, mesh_spacing_mm=0.8, seed=11),
                "capture": {"views": 1, "rate_hz": None, "settle_s": 0.0, "table_settle_s": 0.0},
            }
        )
    )
    root = tmp_path / "scan"
    capture_session(root, rig_config=rig, pattern_set="phase-gray")
    s = Session(root)
    assert (s.manifest.pattern_set, s.manifest.pattern) == ("phase-gray", {"steps": 8, "period": 8})
    assert len(list((root / "views" / "000").glob("*.png"))) == 18
    from typer.testing import CliRunner

    from pipeline.cli import app

    result = CliRunner().invoke(app, ["run", str(root), "--to", "cloud", "--set", "cloud.z_min_mm=0.5"])
    assert result.exit_code == 0, result.output
    row = cloud_accuracy(root)[0]
    # 384 x 288 px: pixels 5.3 times the full resolution's (full resolution: median 3 um, 99.7 %).
    assert row["median_um"] < 40 and row["beyond_share"] < 0.002 and row["completeness"] > 0.88, row
    status = CliRunner().invoke(app, ["status", str(root)])
    assert "phase-gray (steps 8, period 8): 18 images" in status.output
