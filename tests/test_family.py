"""The family of virtual rigs: its parameters span what the issue asks for, the new rig
fields do what they say, the vase is a closed near-surface of revolution."""

from __future__ import annotations

import numpy as np
import pytest

from bench.family import CONFIGS, HELD_OUT, sim_params
from capture.sim import SimRigParams
from capture.sim.objects import OBJECTS, make_object, object_height_mm, paint_albedo
from capture.sim.rig import default_rig_calibration, rig_calibration
from capture.sim.vase import KNOBS, VASE_HEIGHT_MM, make_vase_mesh, profile_radius


def _all():
    return [*CONFIGS, HELD_OUT]


def test_the_family_spans_the_issue_ranges():
    params = [sim_params(c, 512, 1) for c in _all()]
    assert len(CONFIGS) >= 6 and HELD_OUT.name not in {c.name for c in CONFIGS}
    angles = [p.triangulation_angle_deg for p in params]
    assert min(angles) <= 12 and max(angles) >= 30
    assert {p.projector_side for p in params} == {"left", "right"}
    assert max(abs(p.camera_k1) for p in params) >= 0.3 and max(abs(p.projector_k1) for p in params) >= 0.3
    tilts = [p.camera_tilt_deg for p in params]
    assert min(tilts) <= 10 and max(tilts) >= 30
    heights = [object_height_mm(p) for p in params]
    assert min(heights) <= 110 and max(heights) >= 250
    assert {p.object for p in params} >= {"bust", "vase"}
    albedo = [p.albedo_mean for p in params]
    assert min(albedo) <= 0.2 and max(albedo) >= 0.85 and max(p.albedo_texture for p in params) > 0
    exposure = [p.exposure for p in params]
    assert min(exposure) <= 0.4 and max(exposure) >= 1.2
    assert len({p.seed for p in params}) == len(params)  # each its own fixed seed


def test_defaults_are_the_2010_rig():
    assert rig_calibration(SimRigParams()).model_dump() == default_rig_calibration().model_dump()


def _projector_centre(cal) -> np.ndarray:
    return -cal.projector_from_camera.R_array.T @ cal.projector_from_camera.t_array


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("angle", [12.0, 30.0])
def test_rig_geometry_follows_the_params(side, angle):
    p = SimRigParams(projector_side=side, triangulation_angle_deg=angle, camera_tilt_deg=25.0)
    cal = rig_calibration(p)
    centre = _projector_centre(cal)
    assert np.sign(centre[0]) == (1 if side == "right" else -1)  # camera x points right
    # The angle between the two devices' views of the aim point.
    aim = cal.turntable.origin_array + 70.0 * cal.turntable.axis_array
    a, b = aim, aim - centre
    cos = a @ b / np.linalg.norm(a) / np.linalg.norm(b)
    assert np.degrees(np.arccos(cos)) == pytest.approx(angle, abs=1e-6)
    # The table's axis is tilted toward the camera by the tilt (camera y points down).
    axis = cal.turntable.axis_array
    assert np.degrees(np.arccos(-axis[1])) == pytest.approx(25.0, abs=1e-6)


def test_object_height_scales_shape_and_fields():
    small = SimRigParams(object="vase", object_height_mm=120.0)
    mesh = make_object(small).mesh(2.0)
    assert mesh.bounds[1, 2] == pytest.approx(120.0)
    big = rig_calibration(SimRigParams(object_height_mm=228.0))
    base = default_rig_calibration()
    assert big.camera.K[0][0] == pytest.approx(base.camera.K[0][0] / 1.5)  # a wider lens, same sensor


def test_vase_is_closed_and_nearly_turned():
    mesh = make_vase_mesh(1.0)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert mesh.bounds[1, 2] == pytest.approx(VASE_HEIGHT_MM)
    # Away from the knobs and the box every slice is a circle of the profile's radius.
    v = np.asarray(mesh.vertices)
    levels = np.unique(v[:, 2])
    z = levels[np.argmin(np.abs(levels - 150.0))]  # one ring of the grid
    rho = np.hypot(*v[v[:, 2] == z][:, :2].T)
    assert np.ptp(rho) < 1e-6 and rho[0] == pytest.approx(profile_radius(np.array([z]))[0])
    # The knobs and the box stand out of the turned body.
    for z0, phi0, _, height in KNOBS:
        r = profile_radius(np.array([z0]))[0]
        p = np.array([r * np.cos(phi0), r * np.sin(phi0), z0])
        d = np.min(np.linalg.norm(v - p, axis=1))
        assert d > 0.5 * height


def test_paint_dark_bright_and_textured():
    pts = np.random.default_rng(0).uniform(-80, 80, (20000, 3))
    dark = paint_albedo(pts, mean=0.2, amplitude=0.1)
    bright = paint_albedo(pts, mean=0.85, amplitude=0.1, texture=0.3)
    assert 0.15 < dark.mean() < 0.25 and 0.8 < bright.mean() < 0.9
    assert bright.min() >= 0.02 and bright.max() <= 0.98
    # Texture adds fine grain: neighbours 0.5 mm apart differ far more.
    offset = pts + [0.5, 0.0, 0.0]
    plain = np.abs(paint_albedo(pts, 0.6, 0.3) - paint_albedo(offset, 0.6, 0.3)).mean()
    grain = np.abs(paint_albedo(pts, 0.6, 0.3, 0.3) - paint_albedo(offset, 0.6, 0.3, 0.3)).mean()
    assert grain > 5 * plain


def test_unknown_object_is_named():
    with pytest.raises(ValueError, match="unknown object 'teapot'"):
        make_object(SimRigParams(object="teapot"))
    assert set(OBJECTS) >= {"bust", "vase"}
