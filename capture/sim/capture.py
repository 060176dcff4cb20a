"""Capture a whole session with the virtual rig: the images, and the truth beside them."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from capture.devices.patterns import PATTERN_SET
from capture.session_writer import SessionWriter, has_views
from capture.sim import truth
from capture.sim.objects import make_object
from capture.sim.params import SimRigParams
from capture.sim.poses import posed_object, posed_paint
from capture.sim.render import build_scene, render_view, render_view_colour
from capture.sim.rig import (
    DISC_RADIUS_MM,
    DISC_THICKNESS_MM,
    projector_aim_distance,
    rig_calibration,
    rig_geometry,
    turntable_disc_mesh,
)
from pipeline import patterns as pattern_registry
from pipeline.errors import SessionError

RIG_NAME = "p3d virtual rig (capture.sim): 2010-style camera, 800x600 DLP projector, 25 cm turntable"


def view_angles(params: SimRigParams) -> tuple[np.ndarray, np.ndarray]:
    """True and reported turntable angles of every view, degrees, (views,) each.

    true = nominal + error, the error uniform in magnitude between ``angle_jitter_min_deg``
    and ``angle_jitter_deg`` with a random sign; view 000 is exactly 0. Reported = true
    rounded to ``reported_angle_step_deg``.
    """
    rng = np.random.default_rng([params.seed, 1])  # its own stream: angles don't depend on the noise
    nominal = params.step_deg * np.arange(params.views)
    magnitude = rng.uniform(params.angle_jitter_min_deg, params.angle_jitter_deg, params.views)
    sign = rng.choice([-1.0, 1.0], params.views)
    true = nominal + sign * magnitude
    true[0] = 0.0
    step = params.reported_angle_step_deg
    reported = np.round(true / step) * step
    reported[0] = 0.0
    return true, reported + 0.0  # + 0.0 turns -0.0 into 0.0


def capture_sim_session(
    session_path: Path,
    params: SimRigParams,
    progress: Callable[[int, int], None] | None = None,
    pattern_set: str = PATTERN_SET,
    pattern: dict | None = None,
) -> Path:
    """Render and write a whole simulated session, and its truth in ``<session>.truth``.

    session_path : the session folder to create (it must not hold views).
    progress : called as ``progress(view_index, n_views)`` after each view is written.
    pattern_set, pattern : the pattern set projected and its parameters (``pipeline.patterns``).
    Returns the session folder. Raises SessionError if it already holds views.
    """
    session_path = Path(session_path)
    if has_views(session_path):
        raise SessionError("already holds views; capture into a new session folder", session_path / "views")
    calib = rig_calibration(params)
    codec = pattern_registry.build(pattern_set, pattern, *params.projector_size)
    if "scan" not in codec.kinds:
        raise SessionError(f"pattern set {pattern_set} is not for scans", session_path / "session.json", "pattern_set")
    colour = (
        {
            "manifest_extra": {"colour": {"white": "white-rgb.png"}},
            "calibration_extra": {"colour": sim_photometry(params, calib)},
        }
        if params.colour
        else {}
    )
    writer = SessionWriter(
        session_path,
        calib,
        RIG_NAME,
        pattern_set=pattern_set,
        kind="scan",
        pattern=pattern,
        rig_extra={"simulated": True, "supersample": params.supersample},
        **colour,
    ).create()
    true, reported = view_angles(params)

    obj = make_object(params)
    mesh, albedo, pose = posed_object(
        obj.mesh(params.mesh_spacing_mm), obj.albedo, params.object_pose, params.object_pose_seed
    )
    disc = turntable_disc_mesh(DISC_RADIUS_MM, DISC_THICKNESS_MM)
    albedo_rgb = posed_paint(obj.albedo_rgb, pose) if params.colour and obj.albedo_rgb is not None else None
    scene = build_scene(mesh, disc, params.disc_albedo, albedo, albedo_rgb)
    _clear_stale_truth(session_path)
    truth.write_truth_manifest(session_path, true, reported, params, calib, pose)
    truth.write_object(session_path, mesh)

    noise_rngs = [np.random.default_rng([params.seed, 2, i]) for i in range(params.views)]
    for i in range(params.views):
        colour_image = None
        if params.colour:  # the colour image's noise has a stream of its own: the grey images stay the same
            images, colour_image, samples = render_view_colour(
                scene, calib, params, float(true[i]), noise_rngs[i], np.random.default_rng([params.seed, 3, i]), codec
            )
        else:
            images, samples = render_view(scene, calib, params, float(true[i]), noise_rngs[i], codec)
        truth.write_view_truth(session_path, i, samples)  # before the view: a whole view has truth
        writer.write_view(i, images, float(reported[i]), colour=colour_image)
        if progress is not None:
            progress(i, params.views)
    return session_path


def sim_photometry(params: SimRigParams, calib) -> dict:
    """The virtual rig's true photometric calibration (calibration.json's ``colour``).

    ``white_dn``: white minus black in DN for albedo 1 at normal incidence, ``reference_mm``
    from the projector, on the image's axis (the rig's projector lights its field evenly);
    its black pattern leaks ``projector_black_level`` of white. ``vignetting``: cos⁴ when on.
    """
    focus = params.projector_focus_mm or projector_aim_distance(calib, rig_geometry(params).aim_height_mm)
    dn = 255.0 * params.exposure * (1.0 - params.projector_black_level)
    return {
        "white_dn": [dn, dn, dn],
        "reference_mm": float(focus),
        "vignetting": "cos4" if params.camera_vignetting else "none",
    }


def _clear_stale_truth(session_path: Path) -> None:
    """Remove view truth files left by an earlier simulation into the same (empty) session."""
    folder = truth.truth_dir(session_path)
    if folder.is_dir():
        for old in folder.glob("view-[0-9][0-9][0-9].npz"):
            old.unlink()
