"""Calibrated artefacts for the virtual rig: the acceptance test of VDI/VDE 2634 Part 2.

A matte sphere, a ball bar (two spheres on a thin rod) and a flat plate, each placed at a
chosen position and orientation in the working volume on a thin post, then rendered like the
bust (``capture.sim.render``) in one view at the table's zero angle. The artefact's own
surfaces are the scene's *object* (they carry the truth samples); the post, the rod and the
turntable disc are the clutter the pipeline has to segment away.

Turntable (= object) frame at angle 0: mm, z up the axis from the table top, x toward the
camera. The session's ``session.json`` names the artefact with its nominal sizes
(``"artefact": {"type": "sphere", "diameter_mm": 25.0}``, see ``docs/session-format.md``); the
truth beside it adds ``artefact.json`` with the true centres, the plane and the pose.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import trimesh

from capture.devices.patterns import PATTERN_SET
from capture.session_writer import SessionWriter, has_views
from capture.sim import truth
from capture.sim.params import SimRigParams
from capture.sim.render import build_scene, render_view
from capture.sim.rig import DISC_RADIUS_MM, DISC_THICKNESS_MM, default_rig_calibration, turntable_disc_mesh
from pipeline.cache import write_json_atomic
from pipeline.errors import SessionError

RIG_NAME = "p3d virtual rig (capture.sim), artefact acceptance test"
#: Diffuse reflectance of the artefacts: matte white-grey coating, like a sprayed sphere.
ARTEFACT_ALBEDO = 0.7
#: Icosphere subdivisions: level 7 gives edges of about 0.11 mm on a 25 mm sphere, a chord
#: (sagitta) error under 0.15 µm, far below the 10 µm the quantities are read to.
SPHERE_SUBDIVISIONS = 7
#: Grid spacing of the plate's faces, mm (flat, so only the shading needs it).
PLATE_SPACING_MM = 2.0
POST_DIAMETER_MM = 6.0
ROD_DIAMETER_MM = 3.0


@dataclass
class ArtefactPose:
    """One placement of an artefact: what the session manifest says and where it truly is.

    kind : "sphere", "ball_bar" or "plane".
    centre : (3,) mm, turntable frame: the sphere's centre, the bar's midpoint, the plate's
        front-face centre.
    direction : (3,) unit: the bar's axis (sphere A → B) or the plate's front normal.
    long_axis : (3,) unit, plate only: the direction of its length (orthogonal to direction).
    sizes : the nominal sizes named in session.json (diameter_mm, diameters_mm,
        centre_distance_mm, length_mm, width_mm).
    name : a label for tables (``sphere-centre``, ``bar-diagonal-1``, …).
    """

    kind: str
    centre: tuple[float, float, float]
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    long_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    sizes: dict[str, Any] = field(default_factory=dict)
    name: str = ""

    def manifest(self) -> dict[str, Any]:
        """The ``artefact`` object of session.json (nominal sizes only, no pose)."""
        return {"type": self.kind, **self.sizes}


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def sphere_mesh(centre, diameter_mm: float, subdivisions: int = SPHERE_SUBDIVISIONS) -> trimesh.Trimesh:
    """A closed icosphere of ``diameter_mm`` about ``centre`` (3,) mm, vertices on the sphere."""
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=diameter_mm / 2.0)
    s.apply_translation(np.asarray(centre, dtype=np.float64))
    return s


def _frame(z_axis) -> np.ndarray:
    """(3, 3) rotation whose third column is ``z_axis``."""
    z = _unit(z_axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = _unit(np.cross(helper, z))
    return np.column_stack([x, np.cross(z, x), z])


def cylinder_between(a, b, diameter_mm: float, sections: int = 48) -> trimesh.Trimesh:
    """A closed cylinder from point ``a`` to point ``b`` (3,) mm."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    c = trimesh.creation.cylinder(radius=diameter_mm / 2.0, height=length, sections=sections)
    T = np.eye(4)
    T[:3, :3] = _frame(b - a)
    T[:3, 3] = (a + b) / 2.0
    c.apply_transform(T)
    return c


def plate_mesh(
    centre,
    normal,
    long_axis,
    length_mm: float,
    width_mm: float,
    thickness_mm: float,
    spacing_mm: float = PLATE_SPACING_MM,
) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """A rectangular plate: its front face (a fine grid, its own vertices) and the rest of the box.

    The front face's vertices are shared with nothing, so its smooth vertex normals are the
    face normal exactly (a shared box corner would tilt the shading of the whole face).
    centre : the front face's centre; normal : its outward normal; long_axis : the length's
    direction. Returns (front, back_and_sides), each (mm, turntable frame).
    """
    n = _unit(normal)
    u = _unit(np.asarray(long_axis, float) - np.dot(long_axis, n) * n)
    v = np.cross(n, u)
    centre = np.asarray(centre, float)
    nu = max(2, int(np.ceil(length_mm / spacing_mm)) + 1)
    nv = max(2, int(np.ceil(width_mm / spacing_mm)) + 1)
    su, sv = np.meshgrid(
        np.linspace(-length_mm / 2, length_mm / 2, nu), np.linspace(-width_mm / 2, width_mm / 2, nv), indexing="ij"
    )
    verts = centre + su.reshape(-1, 1) * u + sv.reshape(-1, 1) * v
    k = (np.arange(nu - 1)[:, None] * nv + np.arange(nv - 1)).ravel()
    faces = np.concatenate([np.column_stack([k, k + nv, k + nv + 1]), np.column_stack([k, k + nv + 1, k + 1])])
    front = trimesh.Trimesh(verts, faces, process=False)
    if np.dot(front.face_normals.mean(axis=0), n) < 0:
        front.faces = front.faces[:, ::-1]
    box = trimesh.creation.box(extents=(length_mm, width_mm, thickness_mm))
    T = np.eye(4)
    T[:3, :3] = np.column_stack([u, v, n])
    T[:3, 3] = centre - n * (thickness_mm / 2.0 + 1e-3)  # 1 µm behind: the front face is the grid's
    box.apply_transform(T)
    return front, box


def _joined(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """One mesh of ``meshes`` (trimesh types its concatenation as any Geometry; of meshes it is a mesh)."""
    return cast(trimesh.Trimesh, trimesh.util.concatenate(meshes))


def _post(top, radius_clear_mm: float = 0.0) -> trimesh.Trimesh:
    """A vertical post from the table top up to ``top`` (3,) mm."""
    top = np.asarray(top, float)
    return cylinder_between([top[0], top[1], 0.0], top - [0, 0, radius_clear_mm], POST_DIAMETER_MM)


def artefact_meshes(pose: ArtefactPose) -> tuple[trimesh.Trimesh, trimesh.Trimesh, dict[str, Any]]:
    """The artefact's measured surfaces, its clutter (post, rod) and its true geometry.

    Returns (object mesh, clutter mesh, truth dict with ``centres_mm`` or ``plane``).
    """
    c = np.asarray(pose.centre, float)
    d = _unit(pose.direction)
    if pose.kind == "sphere":
        dia = float(pose.sizes["diameter_mm"])
        obj = sphere_mesh(c, dia)
        # The post meets the sphere 0.8 radius below its centre, inside it: no gap, no seam.
        clutter = _post(c - [0, 0, 0.8 * dia / 2])
        return obj, clutter, {"centres_mm": [c.tolist()], "diameters_mm": [dia]}
    if pose.kind == "ball_bar":
        da, db = (float(x) for x in pose.sizes["diameters_mm"])
        half = float(pose.sizes["centre_distance_mm"]) / 2.0
        a, b = c - half * d, c + half * d
        obj = _joined([sphere_mesh(a, da), sphere_mesh(b, db)])
        rod = cylinder_between(a, b, ROD_DIAMETER_MM)
        post = _post(c - [0, 0, ROD_DIAMETER_MM / 4])
        return (
            obj,
            _joined([rod, post]),
            {"centres_mm": [a.tolist(), b.tolist()], "diameters_mm": [da, db], "centre_distance_mm": 2 * half},
        )
    if pose.kind == "plane":
        front, box = plate_mesh(
            c,
            d,
            pose.long_axis,
            float(pose.sizes["length_mm"]),
            float(pose.sizes["width_mm"]),
            float(pose.sizes.get("thickness_mm", 6.0)),
        )
        back_centre = c - d * float(pose.sizes.get("thickness_mm", 6.0))
        clutter = _joined([box, _post(back_centre - [0, 0, 1.0])])
        return front, clutter, {"plane": {"point_mm": c.tolist(), "normal": d.tolist()}}
    raise SessionError(f"unknown artefact type {pose.kind!r}; known: sphere, ball_bar, plane")


def _constant_albedo(value: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda points: np.full(len(points), value)


def capture_artefact_session(session_path: Path, pose: ArtefactPose, params: SimRigParams) -> Path:
    """Render one view of ``pose`` at table angle 0 and write it as a session, truth beside it.

    Only ``camera_width``/``height``, the optics, radiometry and noise of ``params`` are used
    (one view, no turntable motion). Raises SessionError if the folder already holds views.
    """
    session_path = Path(session_path)
    if has_views(session_path):
        raise SessionError("already holds views; capture into a new session folder", session_path / "views")
    params = params.model_copy(update={"views": 1})
    calib = default_rig_calibration(params.camera_size, params.projector_size)
    obj, clutter, true_geometry = artefact_meshes(pose)
    writer = SessionWriter(
        session_path,
        calib,
        RIG_NAME,
        pattern_set=PATTERN_SET,
        kind="scan",
        rig_extra={"simulated": True, "supersample": params.supersample},
        manifest_extra={"artefact": pose.manifest()},
    ).create()
    disc = _joined([turntable_disc_mesh(DISC_RADIUS_MM, DISC_THICKNESS_MM), clutter])
    scene = build_scene(obj, disc, params.disc_albedo, _constant_albedo(ARTEFACT_ALBEDO))
    truth.write_truth_manifest(session_path, np.zeros(1), np.zeros(1), params, calib)
    truth.write_object(session_path, obj)
    write_json_atomic(
        truth.truth_dir(session_path) / "artefact.json",
        {
            "name": pose.name,
            "type": pose.kind,
            "nominal": pose.sizes,
            "centre_mm": list(pose.centre),
            "direction": list(_unit(pose.direction)),
            **true_geometry,
        },
    )
    images, samples = render_view(scene, calib, params, 0.0, np.random.default_rng([params.seed, 2, 0]))
    truth.write_view_truth(session_path, 0, samples)
    writer.write_view(0, images, 0.0)
    return session_path


# --- the acceptance set: positions and orientations in the working volume ------------------
#: The working volume the rig measures in (turntable frame, mm): the part of the camera's and
#: projector's common field within the cloud stage's default 100 mm radius, above the table.
WORKING_VOLUME_MM = {"x": (-50.0, 50.0), "y": (-80.0, 80.0), "z": (20.0, 140.0)}


def acceptance_poses(
    sphere_mm: float = 25.0, bar_mm: float = 110.0, plate_mm: tuple[float, float] = (150.0, 40.0)
) -> list[ArtefactPose]:
    """The VDI/VDE 2634-2 set for the virtual rig: each artefact where the guideline asks.

    - sphere (probing error, form PF and size PS): at the volume's centre and near two
      opposite corners;
    - ball bar (sphere-spacing error SD): 7 positions — along the four space diagonals of
      the volume, and three along the axes of the volume (horizontal across, vertical,
      in depth tilted so the far sphere stays visible);
    - plate (flatness F): 6 positions — facing the rig, tilted ±30° about the vertical,
      tilted 35° up and down about the horizontal, and with its length along a diagonal.
    """
    xv, yv, zv = WORKING_VOLUME_MM["x"], WORKING_VOLUME_MM["y"], WORKING_VOLUME_MM["z"]
    mid = np.array([0.0, 0.0, (zv[0] + zv[1]) / 2])
    poses = [
        ArtefactPose("sphere", tuple(mid), sizes={"diameter_mm": sphere_mm}, name="sphere-centre"),
        ArtefactPose("sphere", (30.0, -55.0, 45.0), sizes={"diameter_mm": sphere_mm}, name="sphere-low-right"),
        ArtefactPose("sphere", (-30.0, 55.0, 115.0), sizes={"diameter_mm": sphere_mm}, name="sphere-high-left"),
    ]
    bar = {"diameters_mm": [sphere_mm, sphere_mm], "centre_distance_mm": bar_mm}
    ex, ey, ez = (xv[1] - xv[0]), (yv[1] - yv[0]), (zv[1] - zv[0])
    diagonals = [(sx * ex, sy * ey, ez) for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
    for k, dvec in enumerate(diagonals, 1):
        poses.append(ArtefactPose("ball_bar", tuple(mid), tuple(_unit(dvec)), sizes=bar, name=f"bar-diagonal-{k}"))
    poses += [
        ArtefactPose("ball_bar", tuple(mid), (0.0, 1.0, 0.0), sizes=bar, name="bar-across"),
        ArtefactPose("ball_bar", tuple(mid), tuple(_unit((0.0, 0.6, 1.0))), sizes=bar, name="bar-upright"),
        ArtefactPose("ball_bar", tuple(mid), tuple(_unit((1.0, 0.6, 0.2))), sizes=bar, name="bar-depth"),
    ]
    plate = {"length_mm": plate_mm[0], "width_mm": plate_mm[1]}
    # The rig's mean viewing direction: between the camera (+x, 12° down) and the projector.
    face = _unit((1.0, 0.18, 0.21))
    up = np.array([0.0, 0.0, 1.0])

    def turned(vec, axis, deg):
        return trimesh.transformations.rotation_matrix(np.radians(deg), axis)[:3, :3] @ vec

    across = _unit(np.cross(up, face))
    for name, normal, long_axis in (
        ("plate-facing", face, across),
        ("plate-turned-left", turned(face, up, 30), turned(across, up, 30)),
        ("plate-turned-right", turned(face, up, -30), turned(across, up, -30)),
        ("plate-tilted-up", turned(face, across, -35), across),
        ("plate-tilted-down", turned(face, across, 35), across),
        ("plate-diagonal", face, turned(across, face, 40)),
    ):
        poses.append(
            ArtefactPose(
                "plane",
                tuple(mid + [10.0, 0, 0]),
                tuple(_unit(normal)),
                tuple(_unit(long_axis)),
                sizes=plate,
                name=name,
            )
        )
    return poses
