"""How the object rests on the virtual turntable for one pass: upright, upside down, on a side, or a
random rest pose.

A pass of a whole-object scan turns the object over between passes. ``SimRigParams.object_pose``
names the pose; :func:`object_pose_matrix` gives the rigid (4, 4) transform from the object's own
frame (``capture.sim.objects``: z up, standing on z = 0) to the turntable frame of the pass, and
:func:`posed_object` the mesh and paint moved by it. ``upright`` is the identity, exactly: the
mesh is not touched, so a default session renders bit for bit as before poses existed.

The poses (a rotation, then the object put back on the table: its lowest point on z = 0 and the
centre of its footprint's bounding box on the axis):

- ``upside-down``: half a turn about x;
- ``on-side``: a quarter turn about x (lying on its front or back);
- ``random``: one of the statically stable rest poses of the convex hull (``trimesh.poses``),
  drawn by ``object_pose_seed`` with the probability that a dropped object ends there, and
  turned about z by an angle from the same seed.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import trimesh

POSES = ("upright", "upside-down", "on-side", "random")


def _rotation_x(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rotation_z(radians: float) -> np.ndarray:
    c, s = np.cos(radians), np.sin(radians)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _on_the_table(rotation: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(4, 4): ``rotation`` then the translation that puts the lowest point on z = 0 and the
    footprint's bounding-box centre on the axis. vertices : (n, 3) mm, object frame."""
    moved = vertices @ rotation.T
    low, high = moved.min(axis=0), moved.max(axis=0)
    t = np.array([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, -low[2]])
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = t
    return out


def object_pose_matrix(pose: str, seed: int, mesh: trimesh.Trimesh) -> np.ndarray:
    """(4, 4) float64: object frame → the pass's turntable frame, mm, for the pose named ``pose``."""
    if pose == "upright":
        return np.eye(4)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if pose == "upside-down":
        return _on_the_table(_rotation_x(180.0), vertices)
    if pose == "on-side":
        return _on_the_table(_rotation_x(90.0), vertices)
    if pose == "random":
        rng = np.random.default_rng([seed, 18])
        hull = mesh.convex_hull
        transforms, probabilities = trimesh.poses.compute_stable_poses(hull, n_samples=1)
        p = np.asarray(probabilities, dtype=np.float64)
        pick = int(rng.choice(len(p), p=p / p.sum()))
        rotation = _rotation_z(rng.uniform(0.0, 2 * np.pi)) @ np.asarray(transforms[pick])[:3, :3]
        return _on_the_table(rotation, vertices)
    raise ValueError(f"unknown object pose {pose!r}; known: {', '.join(POSES)}")


def posed_object(mesh: trimesh.Trimesh, albedo: Callable[[np.ndarray], np.ndarray], pose: str,
                 seed: int) -> tuple[trimesh.Trimesh, Callable[[np.ndarray], np.ndarray], np.ndarray]:
    """The mesh moved into the pass's pose, its paint moved with it, and the pose (4, 4).

    albedo : reflectance at (n, 3) object-frame points; the returned one takes turntable-frame
    points (the paint stays on the surface as the object turns over). ``upright`` returns the
    inputs themselves.
    """
    matrix = object_pose_matrix(pose, seed, mesh)
    if pose == "upright":
        return mesh, albedo, matrix
    rotation, t = matrix[:3, :3], matrix[:3, 3]
    posed = trimesh.Trimesh(np.asarray(mesh.vertices) @ rotation.T + t, np.asarray(mesh.faces), process=False)

    def posed_albedo(points: np.ndarray) -> np.ndarray:
        return albedo((np.asarray(points, dtype=np.float64) - t) @ rotation)

    return posed, posed_albedo, matrix
