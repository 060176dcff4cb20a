"""Steps 5 and 6 of the fusion: one fused point per kernel, from its neighbourhood.

Neighbourhoods are kept flat (one entry per kernel-member pair, ``row`` naming the
kernel): a radius search gives a handful of members per kernel but a long tail, so a
padded (kernels × max members) array would be mostly padding. Sums per kernel are
``np.bincount`` over ``row``.
"""

from __future__ import annotations

import numpy as np

from pipeline.fuse.cloud import WeightedCloud


def row_sum(row: np.ndarray, values: np.ndarray, rows: int) -> np.ndarray:
    """Σ of ``values`` ((e,) or (e, c)) per row; returns (rows,) or (rows, c)."""
    if values.ndim == 1:
        return np.bincount(row, weights=values, minlength=rows)
    return np.stack([np.bincount(row, weights=values[:, c], minlength=rows) for c in range(values.shape[1])],
                    axis=1)


def weighted_median(row: np.ndarray, values: np.ndarray, weights: np.ndarray, rows: int) -> np.ndarray:
    """Per row, the weighted median of its entries' ``values`` (every row needs weight > 0).

    row, values, weights : (e,), ``row`` sorted ascending. Returns (rows,): the first
    value, in sorted order, at which the row's cumulative weight reaches half its total.
    """
    # One float sort instead of a lexsort: rows apart by more than the spread of the values.
    span = 2.0 * float(np.abs(values).max()) + 1.0
    order = np.argsort(row * span + values, kind="stable")
    r, v, w = row[order], values[order], weights[order]
    cum = np.cumsum(w)
    start = np.searchsorted(r, np.arange(rows))
    before = np.concatenate([[0.0], cum])[start]  # cumulative weight of the earlier rows
    total = np.bincount(row, weights=weights, minlength=rows)
    reached = np.flatnonzero(cum - before[r] >= (0.5 - 1e-12) * total[r])
    rr = r[reached]  # ascending: the first entry of each row is where the row changes
    first = np.concatenate([[True], rr[1:] != rr[:-1]])
    return v[reached[first]]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def centre_of_gravity(kernels: np.ndarray, moved: np.ndarray, members: WeightedCloud, from_new: np.ndarray,
                      row: np.ndarray, member: np.ndarray, band: float) -> WeightedCloud:
    """One fused point per kernel from the originals behind its neighbourhood.

    kernels : (k, 3) mm, the moved accumulated points (the first k of ``moved``).
    moved : (s, 3) mm, S_mid, the moved points of both layers; members : (s,) the
    originals behind them; from_new : (s,) bool, which came from the new view.
    row, member : (e,) the neighbourhoods, kernel ``row[i]`` has member ``member[i]``;
    every kernel has at least one member (itself). band : mm.

    The fused normal is ``normalise(Σ w N)``; the fused point is the kernel moved along it
    to the weighted centre of gravity: ``K + ((Σ w P)/(Σ w) − K)·N N``. The 2010 sums take
    every neighbour; here a neighbour whose *moved* point lies farther than ``band`` along
    the kernel's normal from the neighbourhood's weighted median is left out. After the
    move two layers a registration residual apart coincide, so they still average to
    their middle, while a pair with one view's gross error sticks out of its neighbours
    and is voted down instead of averaged in. The normal and the centre are then taken
    over the rest. A fused point's weight is the sum of each layer's mean weight among
    its inliers (evidence adds up: two agreeing views outweigh either); its grey the
    weighted mean. Returns the (k,) fused points.
    """
    k = len(kernels)
    w = members.weight[member]
    # The inlier test on the moved points, along the kernel's own normal (it only has to be robust).
    at = kernels[row]
    h = np.einsum("ij,ij->i", moved[member] - at, members.normals[row])
    median = weighted_median(row, h, w, k)
    w = np.where(np.abs(h - median[row]) <= band, w, 0.0)  # the median's own entry always stays
    rel = members.points[member] - at  # offsets: sums of ~200 mm coordinates lose no µm
    nrm = members.normals[member]
    normal = _unit(row_sum(row, w[:, None] * nrm, k))
    h = np.einsum("ij,ij->i", rel, normal[row])
    wsum = row_sum(row, w, k)
    points = kernels + (row_sum(row, w * h, k) / wsum)[:, None] * normal

    inlier = w > 0
    new = from_new[member] & inlier
    old = ~from_new[member] & inlier
    w_new = row_sum(row, w * new, k)
    weight = ((wsum - w_new) / np.maximum(np.bincount(row, weights=old, minlength=k), 1)
              + w_new / np.maximum(np.bincount(row, weights=new, minlength=k), 1))
    grey = None
    if members.grey is not None:
        grey = (row_sum(row, w * members.grey[member], k) / wsum).astype(np.float32)
    return WeightedCloud(points, normal, weight, grey)
