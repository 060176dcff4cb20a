"""The turntable motion model: every view is the reference view turned about one axis.

In the object frame (session format, Frames) the calibrated axis is the z axis through
the origin, and a view at angle ``θ`` has the pose ``Rz(-θ) · T_tt`` where ``T_tt`` maps
camera coordinates to the turntable frame. Written relative to a base view (view 000,
whose pose defines the object frame and is never moved)::

    T_i = L(point, direction, -(θ_i - θ_base)) · T_base

with ``L`` the rotation about the line through ``point`` along ``direction``. The unknowns
are the angles and, optionally, the line (two tilts and two shifts across it), so a
slightly wrong axis calibration is absorbed instead of smearing the merged cloud.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.geometry import object_from_camera, transform
from pipeline.register.icp import Scan, workers_for
from pipeline.register.rigid import invert, rotation_about_line, twist_between

#: Step of the central differences of the axis derivatives (radians of tilt / mm of shift).
_AXIS_EPS = 1e-6


def initial_poses(origin: np.ndarray, axis: np.ndarray, angles_deg: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera→object poses from the calibrated axis and the reported angles (degrees)."""
    return np.stack([object_from_camera(origin, axis, float(a)) for a in angles_deg])


def _across(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) that complete ``direction`` to an orthonormal basis."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(direction, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(direction, e1)


@dataclass
class TurntableModel:
    """Poses of N views as rotations of a base pose about one line (object frame).

    T_base : (4, 4) the base view's pose; theta_base : its angle, radians.
    thetas : (N,) every view's angle, radians (current estimate).
    point, direction : (3,) the axis line, object frame, mm and unit.
    solve : indices of the views whose angle is an unknown (the others stay put).
    refine_axis : whether the line is an unknown too (four more parameters).
    """

    T_base: np.ndarray
    theta_base: float
    thetas: np.ndarray
    point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    solve: list[int] = field(default_factory=list)
    refine_axis: bool = False

    def pose(self, i: int, point: np.ndarray | None = None, direction: np.ndarray | None = None) -> np.ndarray:
        p = self.point if point is None else point
        d = self.direction if direction is None else direction
        return rotation_about_line(p, d, -(self.thetas[i] - self.theta_base)) @ self.T_base

    def poses(self) -> np.ndarray:
        """(N, 4, 4) current poses."""
        return np.stack([self.pose(i) for i in range(len(self.thetas))])

    def _moved_axis(self, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The line after a step (2 tilts in radians, 2 shifts in mm) across the current one."""
        e1, e2 = _across(self.direction)
        d = self.direction + delta[0] * e1 + delta[1] * e2
        return self.point + delta[2] * e1 + delta[3] * e2, d / np.linalg.norm(d)

    def basis(self) -> np.ndarray:
        """(6N, P) how each parameter moves each view's pose, as object-frame twists."""
        n = len(self.thetas)
        cols = []
        # d/dθ_i of L(p, d, -(θ_i - θ_base)): a turn by -dθ about the line, twist (-d, -p × d).
        turn = np.concatenate([-self.direction, -np.cross(self.point, self.direction)])
        for i in self.solve:
            c = np.zeros(6 * n)
            c[6 * i : 6 * i + 6] = turn
            cols.append(c)
        if self.refine_axis:
            for k in range(4):
                step = np.zeros(4)
                step[k] = _AXIS_EPS
                plus, minus = self._moved_axis(step), self._moved_axis(-step)
                c = np.concatenate(
                    [twist_between(self.pose(i, *plus), self.pose(i, *minus)) / (2 * _AXIS_EPS) for i in range(n)]
                )
                cols.append(c)
        return np.stack(cols, axis=1) if cols else np.zeros((6 * n, 0))

    def step(self, delta: np.ndarray) -> None:
        """Apply a parameter step (the order of :meth:`basis`'s columns)."""
        k = len(self.solve)
        self.thetas[self.solve] += delta[:k]
        if self.refine_axis:
            self.point, self.direction = self._moved_axis(delta[k : k + 4])


def search_angle(
    target: Scan,
    T_target: np.ndarray,
    probe: np.ndarray,
    T_source: np.ndarray,
    point: np.ndarray,
    direction: np.ndarray,
    half_range_deg: float,
    step_deg: float,
    distance_mm: float,
) -> tuple[float, float]:
    """Coarse 1-D search of the source view's turntable angle against a target view.

    The source view's ``probe`` points (m, 3, its camera frame), placed by its pose
    ``T_source``, are turned about the axis line (object frame, through ``point`` along
    ``direction``) by each offset in ``-half_range_deg … +half_range_deg`` (step ``step_deg``). Each
    offset is scored by how well the overlapping points fit: ``Σ max(0, 1 - (d/s)²)``
    over the nearest target distances ``d`` (``s = distance_mm``), divided by the number
    of points within ``3 s``. Dividing by the overlap matters: a plain overlap count
    prefers offsets that swing more of the source over the target, several degrees off
    on a roundish object. Offsets whose overlap is below half the best overlap are not
    considered, so a few lucky points cannot win. All offsets go through the kd-tree in
    one query.

    Returns (best offset in degrees, the share of probe points overlapping there).
    """
    offsets = np.arange(-half_range_deg, half_range_deg + 0.5 * step_deg, step_deg)
    to_target = invert(T_target)
    pts = probe
    if len(pts) == 0:
        return 0.0, 0.0
    moved = np.concatenate(
        [transform(to_target @ rotation_about_line(point, direction, -np.deg2rad(o)) @ T_source, pts) for o in offsets]
    )
    wide = 3.0 * distance_mm
    dist, _ = target.tree.query(moved, k=1, distance_upper_bound=wide, workers=workers_for(len(moved)))
    dist = dist.reshape(len(offsets), len(pts))
    near = np.isfinite(dist)
    fit = np.where(dist < distance_mm, 1.0 - (np.minimum(dist, distance_mm) / distance_mm) ** 2, 0.0).sum(axis=1)
    overlap = near.sum(axis=1)
    score = np.where(overlap >= 0.5 * overlap.max(), fit / np.maximum(overlap, 1), -1.0)
    # Ties (flat scores, e.g. no overlap at all) go to the offset nearest zero.
    best = int(np.lexsort((np.abs(offsets), -score))[0])
    return float(offsets[best]), float(overlap[best] / len(pts))


def turntable_angle_deg(pose: np.ndarray, basis: np.ndarray) -> float:
    """The turntable angle (degrees) that best explains a pose's rotation.

    pose : (4, 4) camera→object; basis : (3, 3) the turntable frame's axes as rows
    (:func:`pipeline.geometry.turntable_basis`). For a pure turntable pose
    ``R = Rz(-θ) · M`` this returns θ exactly; for a free pose, the turn about z of ``R Mᵀ``.
    """
    A = pose[:3, :3] @ basis.T
    return float(np.degrees(-np.arctan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1])))
