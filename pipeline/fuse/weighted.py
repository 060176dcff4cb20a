"""An oriented cloud with per-point confidence, in the object frame: the unit of fusion."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry import incidence_cosine


@dataclass
class WeightedCloud:
    """Points with unit normals, a confidence and (optionally) a grey value.

    points : (n, 3) float64, mm, object frame.
    normals : (n, 3) float64, unit, facing out of the object (toward the camera that saw them).
    weight : (n,) float64 > 0, the evidence behind each point: the incidence confidence of a
        measured point, more for a fused one (see :func:`pipeline.fuse.fusion.fuse_into`).
    grey : (n,) float32 or None, the white image's grey value.
    colour : (n, 4) float32 premultiplied colour or None (``pipeline.colour.carry``).
    """

    points: np.ndarray
    normals: np.ndarray
    weight: np.ndarray
    grey: np.ndarray | None = None
    colour: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)

    def take(self, index: np.ndarray) -> "WeightedCloud":
        """The points at ``index`` (an integer or boolean array)."""
        return WeightedCloud(
            self.points[index],
            self.normals[index],
            self.weight[index],
            None if self.grey is None else self.grey[index],
            None if self.colour is None else self.colour[index],
        )

    @staticmethod
    def concat(parts: list["WeightedCloud"]) -> "WeightedCloud":
        """The clouds one after another (grey kept only if every part has it)."""
        grey = None
        if all(p.grey is not None for p in parts):
            grey = np.concatenate([p.grey for p in parts]).astype(np.float32)
        colour = None
        if all(p.colour is not None for p in parts):
            colour = np.concatenate([p.colour for p in parts]).astype(np.float32)
        return WeightedCloud(
            np.concatenate([p.points for p in parts]),
            np.concatenate([p.normals for p in parts]),
            np.concatenate([p.weight for p in parts]),
            grey,
            colour,
        )


def incidence_weight(points: np.ndarray, normals: np.ndarray, centre: np.ndarray, min_weight: float) -> np.ndarray:
    """Confidence of measured points: cos of the angle between normal and viewing direction.

    A surface seen head-on is triangulated best (its light stripes are sharpest, its
    depth best conditioned); at grazing incidence noise grows roughly as 1/cos. The
    weight is ``clip(cos θ, min_weight, 1)`` with θ between the normal and the direction
    from the point to the camera centre. (The 2010 text wrote w = θ/π, which rises with
    the angle; it meant the opposite.)

    points, normals : (n, 3) float64, one frame; centre : (3,) the camera centre in it.
    Returns (n,) float64 in [min_weight, 1].
    """
    return np.clip(incidence_cosine(points, normals, centre), min_weight, 1.0)


def view_in_object_frame(
    points: np.ndarray,
    normals: np.ndarray,
    grey: np.ndarray | None,
    matrix: np.ndarray,
    min_weight: float = 0.05,
    weighting: str = "incidence",
    colour: np.ndarray | None = None,
) -> WeightedCloud:
    """A view's camera-frame cloud taken to the object frame, with confidence weights.

    points : (n, 3) mm, camera frame; normals : (n, 3) facing the camera (the origin);
    grey : (n,) or None; colour : (n, 4) premultiplied or None; matrix : (4, 4) camera → object;
    weighting : "incidence"
    (:func:`incidence_weight`) or "uniform" (every point 1).
    """
    R, t = matrix[:3, :3], matrix[:3, 3]
    p = np.asarray(points, dtype=np.float64) @ R.T + t
    n = np.asarray(normals, dtype=np.float64) @ R.T
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)  # normals are stored as float32
    if weighting == "uniform":
        w = np.ones(len(p))
    else:
        w = incidence_weight(p, n, t, min_weight)  # the camera centre (camera-frame origin) is t
    return WeightedCloud(
        p,
        n,
        w,
        None if grey is None else np.asarray(grey, dtype=np.float32),
        None if colour is None else np.asarray(colour, dtype=np.float32),
    )
