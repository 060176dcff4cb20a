"""Steps 5 and 6 of the fusion: one fused point per kernel, from its neighbourhood.

Neighbourhoods are dense: (k, K) member indices, one row per kernel, padded with the
member count (a k-nearest search capped at the radius; K is the largest neighbourhood,
about 1.5× the mean at the default radius, so padding costs less than the scattered
``np.bincount`` sums of a flat layout). The weighted sums are one sparse matrix product.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix

from pipeline.fuse.weighted import WeightedCloud


def weighted_median(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per row, the weighted median of its entries (every row needs some weight > 0).

    values, weights : (k, K); an entry of weight 0 is padding and never chosen. Returns
    (k,): the first value, in ascending order, at which the row's cumulative weight
    reaches half its total.
    """
    k, K = values.shape
    order = np.argsort(np.where(weights > 0, values, np.inf), axis=1)
    flat = order + (np.arange(k) * K)[:, None]  # a flat gather is ~3× faster than take_along_axis
    cum = np.cumsum(weights.ravel()[flat], axis=1)
    first = np.argmax(cum >= (0.5 - 1e-12) * cum[:, -1:], axis=1)
    return values.ravel()[flat[np.arange(k), first]]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def centre_of_gravity(
    kernels: np.ndarray,
    kernel_normals: np.ndarray,
    moved: np.ndarray,
    members: WeightedCloud,
    from_new: np.ndarray,
    neighbours: np.ndarray,
    band: float,
) -> tuple[WeightedCloud, np.ndarray]:
    """One fused point per kernel from the originals behind its neighbourhood.

    kernels : (k, 3) mm, the kernels' moved positions (each is a point of ``moved``);
    kernel_normals : (k, 3) unit, their original normals. moved : (s, 3) mm, S_mid, the
    moved points of both layers; members : (s,) the originals behind them; from_new : (s,)
    bool, which came from the new view. neighbours : (k, K) int, kernel i's members in
    ``moved``, padded with s; every kernel has at least one member (itself). band : mm.

    The fused normal is ``normalise(Σ w N)``; the fused point is the kernel moved along it
    to the weighted centre of gravity: ``K + ((Σ w P)/(Σ w) − K)·N N``. The 2010 sums take
    every neighbour; here a neighbour whose *moved* point lies farther than ``band`` along
    the kernel's normal from the neighbourhood's weighted median is left out. After the
    move two layers a registration residual apart coincide, so they still average to
    their middle, while a pair with one view's gross error sticks out of its neighbours
    and is voted down instead of averaged in. The normal and the centre are then taken
    over the rest. A fused point's weight is the sum of each layer's mean weight among
    its inliers (evidence adds up: two agreeing views outweigh either); its grey the
    weighted mean. Returns the (k,) fused points and (k,) bool: whether each kernel itself
    lies inside its neighbourhood's inlier band (its offset from the median is ``|median|``).
    """
    k, s = len(kernels), len(moved)
    width = neighbours.shape[1]
    j = np.minimum(neighbours, s - 1)  # padding reads a real member; its weight is zeroed
    w = np.where(neighbours < s, members.weight[j], 0.0)
    # The inlier test on the moved points, along the kernel's own normal (it only has to be
    # robust): (m − K)·n = m·n − K·n, from the coordinates as contiguous columns (three 1-D
    # gathers beat one (k, K, 3) gather).
    n_k = kernel_normals
    columns = np.ascontiguousarray(moved.T)
    h = columns[0][j] * n_k[:, 0:1]
    h += columns[1][j] * n_k[:, 1:2]
    h += columns[2][j] * n_k[:, 2:3]
    h -= np.einsum("ij,ij->i", kernels, n_k)[:, None]
    median = weighted_median(h, w)
    w[np.abs(h - median[:, None]) > band] = 0.0  # the median's own entry always stays

    # Every weighted sum at once, as one sparse (k × s) product: Σ w N, Σ w (P − o), Σ w grey,
    # Σ w [from new]; o (the kernels' mean) keeps the sums small.
    origin = kernels.mean(axis=0)
    grey = members.grey is not None
    colour = members.colour is not None  # premultiplied: its weighted mean folds in the colour weights
    table = np.empty((s, 7 + grey + 4 * colour))
    table[:, 0:3] = members.normals
    table[:, 3:6] = members.points - origin
    table[:, 6] = from_new
    if grey:
        table[:, 7] = members.grey
    if colour:
        table[:, 7 + grey :] = members.colour
    sums = csr_matrix((w.ravel(), j.ravel(), np.arange(0, k * width + 1, width)), shape=(k, s)) @ table
    wsum = w.sum(axis=1)
    normal = _unit(sums[:, 0:3])
    centre = sums[:, 3:6] / wsum[:, None] - (kernels - origin)
    points = kernels + np.einsum("ij,ij->i", centre, normal)[:, None] * normal

    inlier = w > 0
    n_new = (inlier & from_new[j]).sum(axis=1)
    w_new = sums[:, 6]
    weight = (wsum - w_new) / np.maximum(inlier.sum(axis=1) - n_new, 1) + w_new / np.maximum(n_new, 1)
    fused = WeightedCloud(
        points,
        normal,
        weight,
        (sums[:, 7] / wsum).astype(np.float32) if grey else None,
        (sums[:, 7 + grey :] / wsum[:, None]).astype(np.float32) if colour else None,
    )
    return fused, np.abs(median) <= band
