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
from pipeline.fuse.cloud import WeightedCloud
from pipeline.fuse.gravity import centre_of_gravity
from pipeline.fuse.overlap import Pairs, find_pairs, meet_in_the_middle
from pipeline.fuse.params import FuseParams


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

    @classmethod
    def from_params(cls, params: FuseParams, spacing_mm: float) -> "FusionSettings":
        """Settings from the stage's parameters; ``spacing_mm`` sets the radius when it is null."""
        radius = params.radius_mm if params.radius_mm is not None else params.radius_spacings * spacing_mm
        return cls(max_gap_mm=params.max_gap_mm, radius_mm=float(radius),
                   max_normal_angle_deg=params.max_normal_angle_deg, outlier_sigmas=params.outlier_sigmas,
                   clean_sigmas=params.clean_sigmas, clean=params.clean)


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

    A fusion step overwrites its kernels' slots with the fused points (one each) and
    appends the new view's points outside the overlap, so no step copies the whole
    accumulated cloud. ``fused`` marks the points that fusion produced.
    """

    def __init__(self, first: WeightedCloud, capacity: int):
        self.points = np.empty((capacity, 3))
        self.normals = np.empty((capacity, 3))
        self.weight = np.empty(capacity)
        self.grey = None if first.grey is None else np.empty(capacity, np.float32)
        self.fused = np.zeros(capacity, bool)
        self.size = 0
        self.append(first)

    def cloud(self) -> WeightedCloud:
        """The accumulated cloud (views of the buffers, not copies)."""
        m = self.size
        return WeightedCloud(self.points[:m], self.normals[:m], self.weight[:m],
                             None if self.grey is None else self.grey[:m])

    def append(self, part: WeightedCloud) -> None:
        m, q = self.size, len(part)
        self.points[m:m + q], self.normals[m:m + q], self.weight[m:m + q] = part.points, part.normals, part.weight
        if self.grey is not None:
            if part.grey is None:
                self.grey = None  # grey is kept only if every view has it
            else:
                self.grey[m:m + q] = part.grey
        self.size = m + q

    def replace(self, index: np.ndarray, part: WeightedCloud) -> None:
        self.points[index], self.normals[index], self.weight[index] = part.points, part.normals, part.weight
        if self.grey is not None and part.grey is not None:
            self.grey[index] = part.grey
        self.fused[index] = True


def radius_neighbourhoods(kernels: np.ndarray, others: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Every point of ``kernels`` ∪ ``others`` within ``radius`` of each kernel, flat.

    kernels : (k, 3), others : (p, 3), mm. Returns (row, member), (e,) each: kernel
    ``row[i]`` has the point ``member[i]`` of the concatenation [kernels, others], itself
    included. One ``query_pairs`` over the union is several times faster than a
    k-nearest search capped at the radius.
    """
    k = len(kernels)
    both = np.concatenate([kernels, others])
    ij = cKDTree(both, balanced_tree=False, compact_nodes=False).query_pairs(radius, output_type="ndarray")
    i, j = ij[:, 0], ij[:, 1]
    a, b = i < k, j < k  # pairs are unordered: a kernel may sit on either side
    self_ = np.arange(k)
    return np.concatenate([self_, i[a], j[b]]), np.concatenate([self_, j[a], i[b]])


def fuse_into(acc: Accumulator, new: WeightedCloud, settings: FusionSettings) -> StepStats:
    """Fuse one new view into the accumulated cloud (in place); returns the step's statistics."""
    old = acc.cloud()
    pairs: Pairs = find_pairs(old.points, old.normals, new.points, new.normals, settings.max_gap_mm,
                              settings.radius_mm, np.cos(np.deg2rad(settings.max_normal_angle_deg)))
    if len(pairs) == 0:
        acc.append(new)
        return StepStats(len(new), 0, 0, float("nan"), 0.0)
    old_index, old_moved, new_moved = meet_in_the_middle(old.points, new.points, pairs)
    k = len(old_index)

    # S_mid: the moved points of both layers; behind each, its original (point, normal, weight).
    members = WeightedCloud.concat([old.take(old_index), new.take(pairs.new)])
    from_new = np.concatenate([np.zeros(k, bool), np.ones(len(pairs), bool)])
    row, member = radius_neighbourhoods(old_moved, new_moved, settings.radius_mm)
    # A robust noise scale of one point: the pairs' gaps hold the noise of two points.
    sigma = 1.4826 * np.median(np.abs(pairs.gap - np.median(pairs.gap))) / np.sqrt(2.0)
    band = max(settings.outlier_sigmas * sigma, settings.min_band_mm)
    fused = centre_of_gravity(old_moved, np.concatenate([old_moved, new_moved]), members, from_new, row, member,
                              band)

    keep_new = np.ones(len(new), bool)
    keep_new[pairs.new] = False
    acc.replace(old_index, fused)
    acc.append(new.take(keep_new))
    return StepStats(len(new), len(pairs), k, float(np.sqrt(np.mean(pairs.gap ** 2)) * 1e3),
                     float(len(row) / k), float(band * 1e3), float(sigma * 1e3))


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
    cloud, flags = acc.cloud(), acc.fused[:acc.size]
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
