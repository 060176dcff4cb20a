"""Reading ``work/register/poses.json`` for fusion, with every check a hand edit can break."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.cache import open_input
from pipeline.errors import StageError

#: Largest deviation of RᵀR from the identity (and of det R from 1) accepted as a rotation.
ROTATION_TOLERANCE = 1e-6


@dataclass
class ViewPose:
    """One view's entry: ``matrix`` (4, 4) camera → object (None unless registered)."""

    index: int
    status: str  # "registered" | "excluded"
    matrix: np.ndarray | None
    reason: str | None = None


def check_pose_matrix(value, path: Path, key: str) -> np.ndarray:
    """A 4×4 rigid transform (rotation + translation, last row 0 0 0 1), or StageError naming ``key``."""
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise StageError("is not a 4x4 matrix of numbers", path, key) from None
    if m.shape != (4, 4):
        raise StageError(f"must be a 4x4 matrix, got shape {m.shape}", path, key)
    if not np.all(np.isfinite(m)):
        raise StageError("holds a non-finite number", path, key)
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise StageError(f"last row must be [0, 0, 0, 1], got {m[3].tolist()}", path, key)
    R = m[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > ROTATION_TOLERANCE or abs(float(np.linalg.det(R)) - 1.0) > ROTATION_TOLERANCE:
        raise StageError(
            f"its upper-left 3x3 block is not a rotation (|RᵀR − I| = {err:.2g}, det = {float(np.linalg.det(R)):.6g})",
            path,
            key,
        )
    return m


def load_poses(path: Path, views: list[int]) -> dict[int, ViewPose]:
    """Every view's pose from a register stage's ``poses.json``.

    path : the file; views : the session's view indices, each of which must have an entry.
    Raises StageError naming the file and the key for a missing or unreadable file, a
    missing or malformed entry, an unknown status (or an ``excluded`` flag that contradicts
    it), or a registered view whose matrix is missing or not a finite rigid transform.
    Excluded views (``"excluded": true``, matrix null) come back with ``matrix`` None.
    """
    try:
        with open_input(path) as f:  # hashed as it is read when the stage runner watches it
            doc = json.loads(f.read().decode("utf-8"))
    except FileNotFoundError:
        raise StageError("poses file is missing; run `p3d register` first", path) from None
    except (OSError, ValueError, RecursionError) as exc:  # RecursionError: nested thousands deep
        raise StageError(f"is not readable JSON ({str(exc).splitlines()[0][:120]})", path) from None
    entries = doc.get("views") if isinstance(doc, dict) else None
    if not isinstance(entries, list):
        raise StageError("must hold a list of per-view entries", path, "views")
    poses: dict[int, ViewPose] = {}
    for pos, entry in enumerate(entries):
        where = f"views[{pos}]"
        if not isinstance(entry, dict):
            raise StageError("must be an object", path, where)
        for name in ("index", "status"):
            if name not in entry:
                raise StageError(f"lacks {name!r}", path, f"{where}.{name}")
        index = entry["index"]
        if not isinstance(index, int) or isinstance(index, bool) or index < 0:
            raise StageError(f"must be a view index (an integer ≥ 0), got {index!r}", path, f"{where}.index")
        if index in poses:
            raise StageError(f"view {index:03d} appears twice", path, f"{where}.index")
        status = entry["status"]
        if status not in ("registered", "excluded"):
            raise StageError(f"must be 'registered' or 'excluded', got {status!r}", path, f"{where}.status")
        flag = entry.get("excluded", status == "excluded")
        if flag is not (status == "excluded"):
            raise StageError(f"is {flag!r} but the status is {status!r}", path, f"{where}.excluded")
        if status == "registered" and "matrix" not in entry:
            raise StageError("lacks 'matrix'", path, f"{where}.matrix")
        # An excluded view has no pose (register writes null): whatever is there is never used.
        matrix = check_pose_matrix(entry["matrix"], path, f"{where}.matrix") if status == "registered" else None
        poses[index] = ViewPose(index, status, matrix, entry.get("reason"))
    missing = [v for v in views if v not in poses]
    if missing:
        raise StageError(
            f"has no entry for view {missing[0]:03d} (views of the session: "
            f"{', '.join(f'{v:03d}' for v in views)}); run `p3d register` again",
            path,
            "views",
        )
    return poses
