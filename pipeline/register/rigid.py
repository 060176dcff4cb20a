"""Small rigid-motion helpers: 4x4 matrices, twists, rotation about a line.

A *twist* ``xi = (omega, v)`` (6,) is a small motion applied on the left of a pose,
in the frame the pose maps to (the object frame): ``X -> X + omega × X + v`` to first
order; ``omega`` in radians, ``v`` in mm.
"""

from __future__ import annotations

import numpy as np


def rotation_from_vector(omega: np.ndarray) -> np.ndarray:
    """(3, 3) rotation by ``|omega|`` radians about ``omega`` (Rodrigues)."""
    omega = np.asarray(omega, dtype=np.float64)
    angle = float(np.linalg.norm(omega))
    if angle < 1e-15:
        return np.eye(3)
    k = omega / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 matrix from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def apply_twist(xi: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``[R(omega) | v] · T``: the pose ``T`` (4, 4) moved by the twist ``xi`` (6,)."""
    return rigid(rotation_from_vector(xi[:3]), xi[3:]) @ T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform (exact, without a general inverse)."""
    R = T[:3, :3]
    return rigid(R.T, -R.T @ T[:3, 3])


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle in degrees of a (3, 3) rotation, accurate for tiny angles too.

    ``arccos((trace - 1) / 2)`` loses half the digits near zero; the skew part keeps them.
    """
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    c = 0.5 * (np.trace(R) - 1.0)
    return float(np.degrees(np.arctan2(s, c)))


def twist_between(T_new: np.ndarray, T_old: np.ndarray) -> np.ndarray:
    """The twist (6,) ``xi`` with ``[R(omega) | v] · T_old ≈ T_new`` (first order in omega)."""
    D = T_new @ invert(T_old)
    R = D[:3, :3]
    omega = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return np.concatenate([omega, D[:3, 3]])


def rotation_about_line(point: np.ndarray, direction: np.ndarray, angle_rad: float) -> np.ndarray:
    """4x4 rotation by ``angle_rad`` (right-hand rule) about the line through ``point`` along ``direction``."""
    d = np.asarray(direction, dtype=np.float64)
    R = rotation_from_vector(d / np.linalg.norm(d) * angle_rad)
    c = np.asarray(point, dtype=np.float64)
    return rigid(R, c - R @ c)


def displacement_rms(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> float:
    """RMS distance in mm between ``points`` (n, 3) mapped by ``T_a`` and by ``T_b``."""
    d = points @ (T_a[:3, :3] - T_b[:3, :3]).T + (T_a[:3, 3] - T_b[:3, 3])
    return float(np.sqrt(np.mean(np.einsum("ij,ij->i", d, d)))) if len(points) else 0.0
