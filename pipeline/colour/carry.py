"""Per-point colour as the stages carry it, and as PLY files store it.

In memory a cloud's colour is **premultiplied**: (n, 4) float32 ``[w·r, w·g, w·b, w]`` with
``w`` the colour's weight (0: no colour measured there) and ``r, g, b`` linear albedo. Every
weighted mean a stage takes of its points (fusion's centre of gravity, a cluster's mean) is
then, column by column, the colour's weighted mean with each point's colour weight folded in;
points without colour add nothing. PLY files store it plainly (``COLOUR_PROPERTIES``): the
albedo ``albedo_r, albedo_g, albedo_b`` (float), its weight ``colour_weight`` (float) and,
for viewers, 8-bit sRGB ``red, green, blue`` (mid grey where the weight is 0).
"""

from __future__ import annotations

import numpy as np

from pipeline.colour.space import srgb8

COLOUR_PROPERTIES = ("red", "green", "blue", "albedo_r", "albedo_g", "albedo_b", "colour_weight")


def premultiply(albedo: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """albedo (n, 3), weight (n,) → (n, 4) float32 premultiplied colour."""
    w = np.asarray(weight, dtype=np.float32)
    return np.concatenate([np.asarray(albedo, np.float32) * w[:, None], w[:, None]], axis=1)


def unpremultiply(colour: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 4) premultiplied → albedo (n, 3) float32 (0 where the weight is 0) and weight (n,) float32."""
    w = colour[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        albedo = np.where(w[:, None] > 0, colour[:, :3] / w[:, None], 0.0)
    return albedo.astype(np.float32), w.astype(np.float32)


def ply_properties(colour: np.ndarray | None) -> dict[str, np.ndarray]:
    """The PLY vertex properties of premultiplied ``colour`` (n, 4); {} for None (no colour)."""
    if colour is None:
        return {}
    albedo, weight = unpremultiply(colour)
    shown = srgb8(albedo)
    shown[weight <= 0] = 128  # no colour measured: shown neutral grey, not black
    return {
        "red": shown[:, 0],
        "green": shown[:, 1],
        "blue": shown[:, 2],
        "albedo_r": albedo[:, 0],
        "albedo_g": albedo[:, 1],
        "albedo_b": albedo[:, 2],
        "colour_weight": weight,
    }


def from_ply(cloud: dict[str, np.ndarray]) -> np.ndarray | None:
    """Premultiplied (n, 4) colour of a cloud read by ``read_ply``, or None when it has none."""
    if not {"albedo_r", "albedo_g", "albedo_b", "colour_weight"} <= cloud.keys():
        return None
    albedo = np.column_stack([cloud["albedo_r"], cloud["albedo_g"], cloud["albedo_b"]])
    return premultiply(albedo, cloud["colour_weight"])


class ColourSamples:
    """Coloured samples to colour other points from (a mesh's vertices from its cloud).

    points : (n, 3) mm; colour : (n, 4) premultiplied. The k-d tree and the samples' median
    spacing ``s`` are built once; :meth:`at` then serves any number of target sets.
    """

    def __init__(self, points: np.ndarray, colour: np.ndarray):
        from scipy.spatial import cKDTree

        self.points, self.colour = np.asarray(points, dtype=np.float64), np.asarray(colour, dtype=np.float32)
        self.tree = cKDTree(self.points) if len(self.points) else None
        self.spacing = 1.0
        if self.tree is not None and len(self.points) > 1:
            sample = self.points[:: max(1, len(self.points) // 4000)]
            self.spacing = max(float(np.median(self.tree.query(sample, k=2)[0][:, 1])), 1e-9)

    def at(self, targets: np.ndarray, k: int = 6) -> np.ndarray:
        """Premultiplied colour (m, 4) at ``targets`` (m, 3): the mean of the ``k`` nearest
        samples weighted by their colour weight and by ``1 / (distance + s)`` (a target on a
        sample takes mostly its colour, one between samples their blend). Targets whose
        neighbours carry no colour get weight 0."""
        if self.tree is None or len(targets) == 0:
            return np.zeros((len(targets), 4), np.float32)
        k = min(k, len(self.points))
        dist, idx = self.tree.query(targets, k=k, workers=-1)
        if k == 1:
            dist, idx = dist[:, None], idx[:, None]
        w = (1.0 / (dist + self.spacing)).astype(np.float32)
        out = np.einsum("mk,mkc->mc", w, self.colour[idx]) / w.sum(axis=1, keepdims=True)
        return out.astype(np.float32)


def colour_at(targets: np.ndarray, points: np.ndarray, colour: np.ndarray, k: int = 6) -> np.ndarray:
    """Premultiplied colour (m, 4) at ``targets`` (m, 3) from coloured samples ``points`` (n, 3)
    with premultiplied ``colour`` (n, 4): :meth:`ColourSamples.at`."""
    return ColourSamples(points, colour).at(targets, k)
