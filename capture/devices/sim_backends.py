"""The virtual rig (``capture.sim``) behind the camera, projector and turntable protocols.

``render_view`` draws all the images of a view in one pass: the ray casts and shading are
shared by every pattern and only the projector's light differs. So the virtual camera
renders a table position once, on the first frame asked for there, and then hands out the
frame of whichever pattern the virtual projector shows (recognised by its pixels).
Rendering per pattern would repeat the ray casting 20 times and draw the sensor noise in
another order, i.e. give other images; this way a capture through the flow writes
exactly the images that ``capture_sim_session`` writes (same seed, same noise stream per
view), which ``tests/test_capture_flow.py`` checks.

The table is motorised; position p (view p's slot) stands at its TRUE angle
``view_angles(params)[0][p]`` and reports the rounded one, as the real sensor did. A move
lands on the nearest slot (a multiple of ``step_deg`` within a quarter step).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from capture.devices.protocols import CameraError, ProjectorError, TurntableError
from capture.sim.params import SimRigParams
from capture.sim.rig import default_rig_calibration
from pipeline import patterns as pattern_registry

if TYPE_CHECKING:
    from capture.sim.render import TruthSamples


@lru_cache(maxsize=1)
def _scene(mesh_spacing_mm: float, disc_albedo: float, pose: str = "upright", pose_seed: int = 0):
    """The bust mesh in the pass's pose (``capture.sim.poses``), its Embree scene and the pose (4, 4)
    (seconds to build; kept for the next rig in this process)."""
    from capture.sim.bust import albedo, make_bust_mesh
    from capture.sim.poses import posed_object
    from capture.sim.render import build_scene
    from capture.sim.rig import DISC_RADIUS_MM, DISC_THICKNESS_MM, turntable_disc_mesh

    mesh, posed_albedo, matrix = posed_object(make_bust_mesh(mesh_spacing_mm), albedo, pose, pose_seed)
    disc = turntable_disc_mesh(DISC_RADIUS_MM, DISC_THICKNESS_MM)
    return mesh, build_scene(mesh, disc, disc_albedo, posed_albedo), matrix


class SimRig:
    """One virtual rig: its three devices share the table position and the pattern shown."""

    def __init__(self, params: SimRigParams):
        from capture.sim.capture import view_angles

        self.params = params
        self.calibration = default_rig_calibration(params.camera_size, params.projector_size)
        self.true_deg, self.reported_deg = view_angles(params)
        self.slot = 0
        self.pattern: int | None = None
        self._rendered: tuple[int, np.ndarray, TruthSamples] | None = None
        self.use_pattern_set(pattern_registry.build(pattern_registry.DEFAULT, None, *params.projector_size))
        self.camera = SimCamera(self)
        self.projector = SimProjector(self)
        self.turntable = SimTurntable(self)

    @property
    def _scene_key(self) -> tuple[float, float, str, int]:
        p = self.params
        return (p.mesh_spacing_mm, p.disc_albedo, p.object_pose, p.object_pose_seed)

    def use_pattern_set(self, codec: "pattern_registry.PatternSet") -> None:
        """Project ``codec``'s images from now on (recognised by their first row and column)."""
        self.codec = codec
        self._rendered = None
        self._rows = {_signature(image): k for k, image in enumerate(codec.images())}

    def frames(self) -> np.ndarray:
        """The images of the current slot, (n, H, W) uint8, rendered on first use."""
        if self._rendered is None or self._rendered[0] != self.slot:
            from capture.sim.render import render_view

            _, scene, _ = _scene(*self._scene_key)
            rng = np.random.default_rng([self.params.seed, 2, self.slot])  # capture_sim_session's stream
            images, samples = render_view(
                scene, self.calibration, self.params, float(self.true_deg[self.slot]), rng, self.codec
            )
            self._rendered = (self.slot, images, samples)
        return self._rendered[1]

    # -- truth beside the session (capture_sim_session's layout) ----------------------------
    def begin_session(self, session_path: Path, resume: bool) -> None:
        """Write truth.json and object.ply for a new session (kept as they are on --resume), and
        take the session's pattern set."""
        from capture.sim import truth
        from capture.sim.capture import _clear_stale_truth
        from pipeline.session import Session

        self.use_pattern_set(Session(session_path).codec)
        if resume and (truth.truth_dir(session_path) / "truth.json").is_file():
            return
        mesh, _, pose = _scene(*self._scene_key)
        _clear_stale_truth(session_path)
        truth.write_truth_manifest(session_path, self.true_deg, self.reported_deg, self.params, self.calibration, pose)
        truth.write_object(session_path, mesh)

    def before_view_written(self, session_path: Path, index: int) -> None:
        """Write view ``index``'s truth (before the view: a whole view has truth)."""
        from capture.sim import truth

        if self._rendered is not None:
            truth.write_view_truth(session_path, index, self._rendered[2])


class _SimDevice:
    """What the three virtual devices share: the rig, and nothing to open or close."""

    def __init__(self, rig: SimRig):
        self.rig = rig

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass


class SimCamera(_SimDevice):
    """The virtual camera: the current slot's frame for the pattern on show."""

    @property
    def size(self) -> tuple[int, int]:
        return self.rig.params.camera_size

    def grab(self) -> np.ndarray:
        if self.rig.pattern is None:
            raise CameraError("the virtual projector shows nothing the virtual camera can render")
        return self.rig.frames()[self.rig.pattern]


class SimProjector(_SimDevice):
    """The virtual projector: it only shows the images of the session's pattern set (and remembers which)."""

    @property
    def size(self) -> tuple[int, int]:
        return self.rig.params.projector_size

    def show(self, image: np.ndarray) -> None:
        w, h = self.size
        if image.shape != (h, w):
            raise ProjectorError(f"the virtual projector is {w}x{h}, got an image of shape {image.shape}")
        self.rig.pattern = self.rig._rows.get(_signature(image))
        if self.rig.pattern is None:
            raise ProjectorError(
                f"the virtual projector can only show the {self.rig.codec.image_count} images of "
                f"{self.rig.codec.describe()}"
            )


class SimTurntable(_SimDevice):
    """The virtual motorised table: slots at multiples of step_deg, true angles with jitter."""

    motorised = True

    def angle(self) -> float:
        return float(self.rig.reported_deg[self.rig.slot])

    def rotate_by(self, degrees: float) -> float:
        p = self.rig.params
        target = self.rig.slot * p.step_deg + degrees
        slot = int(round(target / p.step_deg))
        if abs(target - slot * p.step_deg) > 0.25 * abs(p.step_deg) or not 0 <= slot < p.views:
            raise TurntableError(
                f"the virtual table stands at slots 0 … {p.views - 1} (steps of {p.step_deg:g}°); "
                f"a turn by {degrees:+.2f}° from slot {self.rig.slot} lands on none"
            )
        self.rig.slot = slot
        return self.angle()


def _signature(image: np.ndarray) -> bytes:
    """What tells the pattern images apart: the first row and the first column (each image is
    one row or one column repeated)."""
    return image[0].tobytes() + image[:, 0].tobytes()
