"""Centre-of-gravity-constrained fusion of views, one after another (the 2010 method).

For each new view, against the cloud accumulated so far:

1. overlap: pairs of a new point and its nearest accumulated point (:func:`find_pairs`);
2. both points of a pair move half the gap along the pair normal (:func:`meet_in_the_middle`);
3. the moved accumulated points are the kernels;
4. each kernel's neighbourhood: the moved points (both layers) within radius r;
5. fused normal: ``normalise(Σ w·N)`` over the original points behind the neighbourhood;
6. fused position: the kernel moved along the fused normal onto the plane through the
   weighted centroid of those originals, ``K + ((Σ w·P)/(Σ w) − K)·N_f N_f`` — the centre of
   gravity fixes the position along the normal, the kernel keeps the sampling across it;
7. the overlapping originals of both clouds are replaced by the fused points (one per
   kernel); points outside the overlap are kept as they are.

Two additions (see ``docs/fuse-and-simplify.md``): in steps 5-6 a neighbour whose moved
point lies outside an inlier band about the neighbourhood's weighted median is left out
(:func:`pipeline.fuse.gravity.centre_of_gravity`), and after the last view unfused points
that contradict the fused surface beside them are dropped (:mod:`pipeline.fuse.clean`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from pipeline.fuse.clean import contradicting
from pipeline.fuse.gravity import centre_of_gravity
from pipeline.fuse.overlap import Pairs, find_pairs, meet_in_the_middle
from pipeline.fuse.params import FuseParams
from pipeline.fuse.weighted import WeightedCloud


@dataclass
class FusionSettings:
    """Resolved fusion settings (lengths in mm): see :class:`pipeline.fuse.params.FuseParams`."""

    max_gap_mm: float
    radius_mm: float
    max_normal_angle_deg: float = 60.0
    outlier_sigmas: float = 3.0
    clean_sigmas: float = 3.0
    min_band_mm: float = 0.005  # the inlier band never narrows below this, whatever the noise
    clean: bool = True
    absorb: bool = False

    @classmethod
    def from_params(cls, params: FuseParams, spacing_mm: float) -> "FusionSettings":
        """Settings from the stage's parameters; ``spacing_mm`` sets the radius when it is null."""
        radius = params.radius_mm if params.radius_mm is not None else params.radius_spacings * spacing_mm
        return cls(
            max_gap_mm=params.max_gap_mm,
            radius_mm=float(radius),
            max_normal_angle_deg=params.max_normal_angle_deg,
            outlier_sigmas=params.outlier_sigmas,
            clean_sigmas=params.clean_sigmas,
            clean=params.clean,
            absorb=params.absorb,
        )


@dataclass
class StepStats:
    """What one view's fusion did."""

    points: int  # points of the new view
    pairs: int  # new points that overlap the accumulated cloud
    kernels: int  # accumulated points in the overlap (= fused points produced)
    gap_rms_um: float  # RMS of the pairs' gaps along the normal before fusion
    mean_neighbours: float  # mean neighbourhood size of a kernel
    band_um: float = float("nan")  # half-width of the inlier band along the normal
    sigma_um: float = float("nan")  # the noise σ of one point, from the pairs' gaps
    absorbed: int = 0  # unpaired points (either cloud) that joined a neighbourhood and gave way
    seconds: float = 0.0

    def as_dict(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


@dataclass
class FusionResult:
    cloud: WeightedCloud
    fused: np.ndarray  # (n,) bool, True where a point was produced by fusion (in an overlap)
    steps: list[StepStats] = field(default_factory=list)
    cleaned: int = 0  # unfused points dropped as contradicting the fused surface
    band_mm: float = float("nan")  # the inlier band used for cleaning


class Accumulator:
    """The cloud fused so far, in buffers sized for every view at once.

    A fusion step overwrites its kernels' slots with the fused points (one each), marks
    the other originals it absorbed as gone (``alive`` False) and appends the new view's
    points outside the overlap, so no step copies the whole accumulated cloud. ``fused``
    marks the points that fusion produced; :meth:`result` leaves out the gone ones.
    """

    def __init__(self, first: WeightedCloud, capacity: int):
        self.points = np.empty((capacity, 3))
        self.normals = np.empty((capacity, 3))
        self.weight = np.empty(capacity)
        self.grey = None if first.grey is None else np.empty(capacity, np.float32)
        self.colour = None if first.colour is None else np.empty((capacity, 4), np.float32)
        self.fused = np.zeros(capacity, bool)
        self.alive = np.zeros(capacity, bool)
        self.size = 0
        self.append(first)

    def cloud(self) -> WeightedCloud:
        """The accumulated cloud (views of the buffers, not copies)."""
        m = self.size
        return WeightedCloud(
            self.points[:m],
            self.normals[:m],
            self.weight[:m],
            None if self.grey is None else self.grey[:m],
            None if self.colour is None else self.colour[:m],
        )

    def append(self, part: WeightedCloud) -> None:
        m, q = self.size, len(part)
        self.points[m : m + q], self.normals[m : m + q], self.weight[m : m + q] = part.points, part.normals, part.weight
        if self.grey is not None:
            if part.grey is None:
                self.grey = None  # grey is kept only if every view has it
            else:
                self.grey[m : m + q] = part.grey
        if self.colour is not None:
            if part.colour is None:
                self.colour = None  # colour is kept only if every view has it
            else:
                self.colour[m : m + q] = part.colour
        self.alive[m : m + q] = True
        self.size = m + q

    def replace(self, index: np.ndarray, part: WeightedCloud) -> None:
        self.points[index], self.normals[index], self.weight[index] = part.points, part.normals, part.weight
        if self.grey is not None and part.grey is not None:
            self.grey[index] = part.grey
        if self.colour is not None and part.colour is not None:
            self.colour[index] = part.colour
        self.fused[index] = True

    def result(self) -> tuple[WeightedCloud, np.ndarray]:
        """The points still alive (a copy) and their ``fused`` flags."""
        alive = self.alive[: self.size]
        return self.cloud().take(alive), self.fused[: self.size][alive]


def radius_neighbourhoods(
    tree: cKDTree, queries: np.ndarray, radius: float, start: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """Every point of ``tree`` within ``radius`` of each query point, dense.

    tree : over (s, 3) points, mm; queries : (q, 3) mm. Returns (distance, index), (q, K)
    each: row i holds query i's neighbours, nearest first, padded with (inf, s); K is the
    largest neighbourhood. A k-nearest search capped at the radius, run on every core:
    rows that fill ``start`` columns are searched again with twice as many until none
    does, so no neighbourhood is cut short.
    """
    n = tree.n
    width = max(2, start)  # k = 1 would return 1-D arrays
    dist, idx = tree.query(queries, k=width, distance_upper_bound=radius, workers=-1)
    while width < n:
        full = np.flatnonzero(idx[:, -1] < n)
        if full.size == 0:
            break
        width *= 2
        more_dist, more = tree.query(queries[full], k=width, distance_upper_bound=radius, workers=-1)
        pad = ((0, 0), (0, width - idx.shape[1]))
        dist, idx = np.pad(dist, pad, constant_values=np.inf), np.pad(idx, pad, constant_values=n)
        dist[full], idx[full] = more_dist, more
    used = max(1, int((idx < n).sum(axis=1).max()))
    return dist[:, :used], idx[:, :used]


def near_cells(points: np.ndarray, queries: np.ndarray, cell: float) -> np.ndarray:
    """(q,) bool: whether each query lies in a cube of side ``cell`` that holds one of
    ``points`` or touches one that does — true for every query within ``cell`` of a point.

    points : (n, 3), n ≥ 1; queries : (q, 3), mm. A dense occupancy grid over the points'
    box, grown by one cube along each axis: a cheap superset of a radius search.
    """
    lo = points.min(axis=0) - cell
    shape = np.floor((points.max(axis=0) - lo) / cell).astype(np.int64) + 2
    occupied = np.zeros(shape, bool)
    c = np.floor((points - lo) / cell).astype(np.int64)
    occupied[c[:, 0], c[:, 1], c[:, 2]] = True
    for axis in range(3):  # separable dilation: each axis in turn
        grown = occupied.copy()
        lead = [slice(None)] * 3
        lag = [slice(None)] * 3
        lead[axis], lag[axis] = slice(1, None), slice(None, -1)
        grown[tuple(lead)] |= occupied[tuple(lag)]
        grown[tuple(lag)] |= occupied[tuple(lead)]
        occupied = grown
    c = np.floor((queries - lo) / cell).astype(np.int64)
    ok = np.all((c >= 0) & (c < shape), axis=1)
    out = np.zeros(len(queries), bool)
    out[ok] = occupied[c[ok, 0], c[ok, 1], c[ok, 2]]
    return out


def _same_side(
    neighbours: np.ndarray, normals: np.ndarray, query_normals: np.ndarray, first: int, min_cos: float
) -> None:
    """Drop (set to padding) the neighbours from index ``first`` on whose normal lies more
    than arccos(min_cos) from the query's: another surface (the far side of a thin part).

    neighbours : (q, K) int, padded with len(normals) (changed in place); normals : (s, 3);
    query_normals : (q, 3).
    """
    row, col = np.nonzero((neighbours >= first) & (neighbours < len(normals)))
    j = neighbours[row, col]
    away = np.einsum("ij,ij->i", normals[j], query_normals[row]) < min_cos
    neighbours[row[away], col[away]] = len(normals)


def fuse_into(acc: Accumulator, new: WeightedCloud, settings: FusionSettings) -> StepStats:
    """Fuse one new view into the accumulated cloud (in place); returns the step's statistics.

    With ``settings.absorb``, the points of either cloud that found no partner but lie
    within the radius of a kernel, on its side (normals within ``max_normal_angle_deg``),
    join its neighbourhood unmoved and are fused too, each as a kernel of its own (its
    neighbourhood in the same S_mid): left as they are they would be one view's raw points
    among the averaged ones. One that the inlier band votes out of its own neighbourhood
    lies off the fused surface beside it and is dropped.
    """
    old = acc.cloud()
    alive = acc.alive[: acc.size]
    min_cos = np.cos(np.deg2rad(settings.max_normal_angle_deg))
    pairs: Pairs = find_pairs(
        old.points, old.normals, new.points, new.normals, settings.max_gap_mm, settings.radius_mm, min_cos, alive
    )
    if len(pairs) == 0:
        acc.append(new)
        return StepStats(len(new), 0, 0, float("nan"), 0.0)
    old_index, old_moved, new_moved = meet_in_the_middle(old.points, new.points, pairs)
    k, p = len(old_index), len(pairs)
    keep_new = np.ones(len(new), bool)
    keep_new[pairs.new] = False
    extra_old = extra_new = np.zeros(0, np.intp)
    if settings.absorb:
        # Candidates: the unpaired points in or beside a cube (of 4 radii: a small grid) that
        # holds a kernel, a superset of those within the radius of one.
        free = alive.copy()
        free[old_index] = False
        extra_old = np.flatnonzero(free)
        extra_old = extra_old[near_cells(old_moved, old.points[extra_old], 4.0 * settings.radius_mm)]
        extra_new = np.flatnonzero(keep_new)
        extra_new = extra_new[near_cells(old_moved, new.points[extra_new], 4.0 * settings.radius_mm)]

    # S_mid: the moved points of both layers, then the unpaired candidates (unmoved); behind
    # each, its original (point, normal, weight).
    members = WeightedCloud.concat([old.take(old_index), new.take(pairs.new), old.take(extra_old), new.take(extra_new)])
    s = len(members)
    moved = np.concatenate([old_moved, new_moved, members.points[k + p :]])
    from_new = np.zeros(s, bool)
    from_new[k : k + p] = True
    from_new[k + p + len(extra_old) :] = True
    # Leaves of 32: ~10 % faster k-nearest searches of ~10 neighbours than the default 16.
    tree = cKDTree(moved, leafsize=32, balanced_tree=False, compact_nodes=False)
    dist, neighbours = radius_neighbourhoods(tree, old_moved, settings.radius_mm)
    # A robust noise scale of one point: the pairs' gaps hold the noise of two points.
    sigma = 1.4826 * np.median(np.abs(pairs.gap - np.median(pairs.gap))) / np.sqrt(2.0)
    band = max(settings.outlier_sigmas * sigma, settings.min_band_mm)
    kernels, kernel_normals = old_moved, members.normals[:k]
    absorbed = np.zeros(0, np.intp)
    if s > k + p:
        _same_side(neighbours, members.normals, kernel_normals, k + p, min_cos)
        # The candidates some kernel took in. Each meets the other layer as its nearest such
        # kernel's pair did: an old one moves by that kernel's shift, a new one by its opposite.
        row, col = np.nonzero((neighbours >= k + p) & (neighbours < s))
        j = neighbours[row, col]
        order = np.lexsort((dist[row, col], j))
        first = order[np.r_[True, j[order][1:] != j[order][:-1]]]
        absorbed, nearest = j[first], row[first]
        shift = old_moved[nearest] - old.points[old_index[nearest]]
        moved = moved.copy()  # the tree holds the unmoved positions: it must not change under it
        moved[absorbed] += np.where(from_new[absorbed, None], -shift, shift)
        # ... and is fused as a kernel of its own.
        own = radius_neighbourhoods(tree, moved[absorbed], settings.radius_mm)[1]
        _same_side(own, members.normals, members.normals[absorbed], 0, min_cos)
        both = np.full((k + len(absorbed), max(neighbours.shape[1], own.shape[1])), s, neighbours.dtype)
        both[:k, : neighbours.shape[1]], both[k:, : own.shape[1]] = neighbours, own
        neighbours = both
        kernels = np.concatenate([old_moved, moved[absorbed]])
        kernel_normals = np.concatenate([kernel_normals, members.normals[absorbed]])
    fused, own_inlier = centre_of_gravity(kernels, kernel_normals, moved, members, from_new, neighbours, band)

    acc.replace(old_index, fused.take(np.arange(k)))
    if absorbed.size:
        extra = fused.take(np.arange(k, len(kernels)))
        # Voted out of its own neighbourhood: it lies off the fused surface beside it.
        on = own_inlier[k:]
        e = absorbed - (k + p)
        from_old = e < len(extra_old)
        acc.replace(extra_old[e[from_old & on]], extra.take(from_old & on))
        acc.alive[extra_old[e[from_old & ~on]]] = False
        keep_new[extra_new[e[~from_old] - len(extra_old)]] = False
        acc.append(new.take(keep_new))
        start = acc.size
        acc.append(extra.take(~from_old & on))
        acc.fused[start : acc.size] = True
    else:
        acc.append(new.take(keep_new))
    return StepStats(
        len(new),
        p,
        k,
        float(np.sqrt(np.mean(pairs.gap**2)) * 1e3),
        float(np.count_nonzero(neighbours[:k] < s) / k),
        float(band * 1e3),
        float(sigma * 1e3),
        absorbed=int(absorbed.size),
    )


def fuse_views(clouds: list[WeightedCloud], settings: FusionSettings) -> FusionResult:
    """Fuse views in the order given: the first is the reference, each next one is fused in.

    clouds : per-view clouds in the object frame, none empty. After the last view, unless
    ``settings.clean`` is off, unfused points contradicting the fused surface are dropped
    (:mod:`pipeline.fuse.clean`), the band being ``clean_sigmas`` times the median of the
    steps' noise σ: a band of its own, so that a tighter inlier band for the fused points
    does not also drop the noise tails of the unfused ones.
    """
    if not clouds:
        raise ValueError("no views to fuse")
    acc = Accumulator(clouds[0], sum(len(c) for c in clouds))
    steps = []
    for new in clouds[1:]:
        t = time.perf_counter()
        stats = fuse_into(acc, new, settings)
        stats.seconds = time.perf_counter() - t
        steps.append(stats)
    cloud, flags = acc.result()
    result = FusionResult(cloud, flags, steps)
    sigmas = [st.sigma_um for st in steps if np.isfinite(st.sigma_um)]
    if settings.clean and sigmas:
        result.band_mm = max(settings.clean_sigmas * float(np.median(sigmas)) * 1e-3, settings.min_band_mm)
        # Judged against the nearest fused points up to max_gap away: gross errors float that far.
        reach = max(2.0 * settings.radius_mm, settings.max_gap_mm)
        drop = contradicting(cloud, flags, reach, result.band_mm, settings.max_gap_mm)
        result.cloud, result.fused, result.cleaned = cloud.take(~drop), flags[~drop], int(drop.sum())
    return result


def median_spacing(points: np.ndarray, samples: int = 4000, seed: int = 0) -> float:
    """Median distance, mm, from a point to its nearest neighbour (on a random sample).

    points : (n, 3) float64, n ≥ 2.
    """
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(points), size=min(samples, len(points)), replace=False)
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    d, _ = tree.query(points[pick], k=2, workers=-1)
    return float(np.median(d[:, 1]))
