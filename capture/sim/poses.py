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
- ``random``: one of the statically stable rest poses of the convex hull (:func:`stable_faces`),
  drawn by ``object_pose_seed`` with the chance that a dropped object ends there, and turned about
  z by an angle from the same seed.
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


def _turn_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the shortest rotation taking unit vector ``a`` onto unit vector ``b``."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)  # half a turn about an axis normal to a
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def stable_faces(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """The resting faces of the object: outward unit normals (k, 3) of the convex hull's planes on
    which it stands still, and the chance (k,) of coming to rest on each.

    A hull plane is a rest pose when the centre of mass, projected onto it, falls inside one of its
    triangles; its chance is the solid angle its triangles span seen from the centre of mass (a
    dropped object's quasi-static rest, without rolling). Coplanar triangles are one plane.
    """
    hull = mesh.convex_hull
    com = np.asarray(mesh.center_mass, dtype=np.float64)
    tri = np.asarray(hull.vertices, dtype=np.float64)[np.asarray(hull.faces)] - com
    n = np.asarray(hull.face_normals, dtype=np.float64)
    # Solid angle of each triangle from the centre of mass (Van Oosterom & Strackee 1983).
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = (
        la * lb * lc
        + np.einsum("ij,ij->i", a, b) * lc
        + np.einsum("ij,ij->i", a, c) * lb
        + np.einsum("ij,ij->i", b, c) * la
    )
    solid = np.abs(2 * np.arctan2(det, den))
    # The centre of mass projected onto each face's plane, inside the triangle?
    depth = np.einsum("ij,ij->i", a, n)
    q = -depth[:, None] * n  # the foot of the perpendicular, relative to the centre of mass
    inside = np.ones(len(tri), bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, q - u), n) >= -1e-9
    planes = np.round(np.column_stack([n, depth]) * 1e6).astype(np.int64)
    _, label = np.unique(planes, axis=0, return_inverse=True)
    label = label.ravel()
    weight = np.bincount(label, solid)
    stable = np.zeros(len(weight), bool)
    stable[label[inside]] = True
    first = np.full(len(weight), -1)
    first[label[::-1]] = np.arange(len(label))[::-1]
    keep = np.flatnonzero(stable)
    return n[first[keep]], weight[keep]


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
        normals, weights = stable_faces(mesh)
        n = normals[int(rng.choice(len(weights), p=weights / weights.sum()))]
        rotation = _rotation_z(rng.uniform(0.0, 2 * np.pi)) @ _turn_onto(n, np.array([0.0, 0.0, -1.0]))
        return _on_the_table(rotation, vertices)
    raise ValueError(f"unknown object pose {pose!r}; known: {', '.join(POSES)}")


def posed_object(
    mesh: trimesh.Trimesh, albedo: Callable[[np.ndarray], np.ndarray], pose: str, seed: int
) -> tuple[trimesh.Trimesh, Callable[[np.ndarray], np.ndarray], np.ndarray]:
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
    return posed, posed_paint(albedo, matrix), matrix


def posed_paint(paint: Callable[[np.ndarray], np.ndarray], matrix: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """``paint`` (of (n, 3) object-frame points: grey or RGB) as a function of turntable-frame
    points of the object moved by ``matrix`` (4, 4); the identity returns ``paint`` itself."""
    if np.array_equal(matrix, np.eye(4)):
        return paint
    rotation, t = matrix[:3, :3], matrix[:3, 3]

    def moved(points: np.ndarray) -> np.ndarray:
        return paint((np.asarray(points, dtype=np.float64) - t) @ rotation)

    return moved
