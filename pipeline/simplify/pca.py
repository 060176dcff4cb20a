"""PCA clustering with curvature-adaptive cluster sizes (the 2010 method).

A seed point takes its k nearest points as a cluster, k chosen by the surface variation
``σ = λ_min / (λ1 + λ2 + λ3)`` (λ the eigenvalues of a neighbourhood's covariance; 0 on
a plane, 1/3 at most): k grows while the cluster's σ stays at or below the threshold τ,
so flat areas get big clusters and curved or detailed ones small clusters. Points taken
into a cluster leave the seed pool.

σ is measured at one fixed scale, ``measure_points`` (48) points about the seed, and
scaled to a cluster of k points as σ_k = σ_m · k / measure_points: the curvature part of
σ grows with a cluster's area (ρ²/(24 R²) for a cap of radius ρ on a sphere of radius R),
and measured on the cluster itself it drowns in the scanner's noise (2σ_n²/ρ²) once
clusters hold a few points. The largest k with σ_k ≤ τ is then
``clip(floor(τ · measure_points / σ_m), 1, k_max)``. σ_m is measured at a subsample (one
point per cube of two measuring radii) and each seed reads its nearest sample's.

Vectorised in rounds instead of seed by seed: each round draws seeds spread over the
unassigned points (one per grid cell), takes each seed's ``k_max`` nearest points from
one kd-tree over the whole cloud and keeps those still unassigned in distance order. A
point claimed by several seeds of one round goes to the nearest. After the last round the
points left join the cluster of their nearest assigned point (15–21 % of them at 25–50 % on
the bust: a cell yields one cluster per round, and small clusters leave most of it).

:class:`PcaClustering` keeps what does not depend on the threshold (the kd-tree, the seed
grid, σ_m, the first round's neighbourhoods), so searching the threshold that meets a
target point count costs little more than one clustering.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.sym3 import smallest_eigen

#: Points in the neighbourhood at which σ is measured: about 0.5 mm radius at the rig's
#: full resolution, where a bend of a few mm radius outweighs the noise.
MEASURE_POINTS = 48
#: σ_m is measured at one point per cube of this many measuring radii (a curved region of the
#: bust spans several; finer costs more than it changes).
SAMPLE_SPACING = 2.0


@dataclass
class PcaStats:
    clusters: int
    rounds: int
    leftovers: int  # points that joined a neighbouring cluster after the last round
    singles: int  # seeds whose σ_1 already exceeds the threshold: a cluster of one point


def triangle_entries(c: np.ndarray):
    """(…, 6) upper triangles (xx, xy, xz, yy, yz, zz) → the six entries of :func:`smallest_eigen`."""
    return c[..., 0], c[..., 3], c[..., 5], c[..., 1], c[..., 2], c[..., 4]


def smallest_eigenvalue(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """λ_min and the trace of symmetric 3×3 matrices given as (…, 6) upper triangles."""
    a, b, cc, d, e, f = triangle_entries(c)
    l0, _, _ = smallest_eigen(a, b, cc, d, e, f)
    return l0, a + b + cc


def smallest_eigenvalue_share(c: np.ndarray) -> np.ndarray:
    """σ = λ_min / (λ1 + λ2 + λ3) of symmetric 3×3 matrices given as (…, 6) upper triangles."""
    lam, trace = smallest_eigenvalue(c)
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma = lam / trace
    return np.clip(np.nan_to_num(sigma, nan=0.0), 0.0, 1.0 / 3.0)


def neighbourhood_variation(
    points: np.ndarray, centres: np.ndarray, tree: cKDTree, k: int, chunk: int = 20000
) -> np.ndarray:
    """(m,) σ of the ``k`` points nearest each of ``centres`` (m, 3), from ``tree`` over ``points``."""
    k = int(min(k, len(points)))
    out = np.empty(len(centres))
    iu = np.triu_indices(3)
    for s in range(0, len(centres), chunk):
        c = centres[s : s + chunk]
        _, idx = tree.query(c, k=k, workers=-1)
        rel = points[idx.reshape(len(c), k)] - c[:, None, :]  # relative: no precision lost far out
        mean = rel.mean(axis=1)
        second = np.einsum("nki,nkj->nij", rel, rel)[:, iu[0], iu[1]] / k
        out[s : s + chunk] = smallest_eigenvalue_share(second - mean[:, iu[0]] * mean[:, iu[1]])
    return out


def grid_order(points: np.ndarray, cell: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Point indices sorted by cube of side ``cell`` (random order inside each), and where each
    cube's run starts: the first entry of a run is a random point of that cube."""
    c = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    key = (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]
    perm = np.random.default_rng(seed).permutation(len(points))
    order = perm[np.argsort(key[perm], kind="stable")]
    sorted_key = key[order]
    return order, np.flatnonzero(np.concatenate([[True], sorted_key[1:] != sorted_key[:-1]]))


class PcaClustering:
    """PCA clustering of one cloud, for any threshold.

    points : (n, 3) mm; k_max : largest cluster; area_per_point : mm² of surface per
    point (the seed grid spacing is a k_max cluster's diameter), estimated when None;
    measure_points : the neighbourhood at which σ is measured (module docstring).
    """

    def __init__(
        self,
        points: np.ndarray,
        k_max: int,
        area_per_point: float | None = None,
        tree: cKDTree | None = None,
        max_rounds: int = 4,
        leftover_share: float = 0.02,
        chunk: int = 20000,
        seed: int = 0,
        measure_points: int = MEASURE_POINTS,
    ):
        self.points = np.asarray(points, dtype=np.float64)
        n = len(self.points)
        self.tree = tree or cKDTree(self.points, balanced_tree=False, compact_nodes=False)
        self.area_per_point = area_per_point or estimate_area_per_point(self.points, self.tree)
        self.k_max = int(max(1, min(k_max, n)))
        self.max_rounds, self.leftover_share, self.chunk = max_rounds, leftover_share, chunk
        # Seed grid: each round's seeds (the first unassigned point of every cell) cost one pass, no sort.
        self.grid_order, self.cell_start = grid_order(
            self.points, 2.0 * np.sqrt(self.k_max * self.area_per_point / np.pi), seed
        )
        # σ_m at one point per cube of SAMPLE_SPACING measuring radii; a seed reads its nearest sample's.
        self.measure_points = int(max(3, min(measure_points, n)))
        # A cube holds ~60 points: a sixteenth of them (~4 a cube) still finds nearly every cube,
        # and the seeds of a cube missed read a neighbouring sample.
        rng = np.random.default_rng(seed + 1)
        few = self.points[rng.choice(n, size=n // 16, replace=False)] if n > 16 * 4096 else self.points
        order, start = grid_order(
            few, SAMPLE_SPACING * np.sqrt(self.measure_points * self.area_per_point / np.pi), seed + 1
        )
        samples = few[order[start]]
        self._sample_sigma = neighbourhood_variation(self.points, samples, self.tree, self.measure_points, chunk)
        self._sample_tree = cKDTree(samples)
        self._first_round: list[tuple] | None = None

    def _seeds(self, labels: np.ndarray) -> np.ndarray:
        """The first unassigned point, in the fixed order, of every cell that has one."""
        order, cell_start = self.grid_order, self.cell_start
        free = labels[order] < 0
        n = len(free)
        position = np.where(free, np.arange(n), n)
        first = np.minimum.reduceat(position, cell_start)
        return order[first[first < n]]

    def seed_sigma(self, seeds: np.ndarray) -> np.ndarray:
        """(m,) σ_m, the surface variation at ``measure_points`` points, about each seed."""
        _, j = self._sample_tree.query(self.points[seeds], k=1, workers=-1)
        return self._sample_sigma[j]

    def _neighbourhoods(self, seeds: np.ndarray, labels: np.ndarray) -> list[tuple]:
        """Per chunk of seeds: (seeds, dist (m, K), idx (m, K), avail (m, K), σ_m (m,))."""
        out = []
        K = self.k_max
        for s in range(0, len(seeds), self.chunk):
            sd = seeds[s : s + self.chunk]
            dist, idx = self.tree.query(self.points[sd], k=K, workers=-1)
            dist, idx = dist.reshape(len(sd), K), idx.reshape(len(sd), K)
            out.append((sd, dist, idx, labels[idx] < 0, self.seed_sigma(sd)))
        return out

    def _first(self) -> list[tuple]:
        if self._first_round is None:  # the first round's seeds do not depend on the threshold
            labels = np.full(len(self.points), -1, np.int64)
            self._first_round = self._neighbourhoods(self._seeds(labels), labels)
        return self._first_round

    def first_round_sigma(self) -> np.ndarray:
        """(m,) σ_m of the first round's seeds."""
        return np.concatenate([h[4] for h in self._first()])

    def first_round_seeds(self) -> int:
        return int(sum(len(h[0]) for h in self._first()))

    def cluster_sizes(self, sigma: np.ndarray, threshold: float) -> np.ndarray:
        """(m,) the size k a seed of σ_m ``sigma`` (m,) takes: the largest k ≤ k_max whose scaled
        σ_k = σ_m · k / measure_points stays at or below ``threshold``, at least 1."""
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.floor(threshold * self.measure_points / sigma)
        return np.clip(np.nan_to_num(k, nan=self.k_max, posinf=self.k_max), 1, self.k_max).astype(np.int64)

    def _claim(self, hoods: list[tuple], labels: np.ndarray, threshold: float, first_label: int) -> tuple[int, int]:
        """One round: every seed claims its chosen neighbours, each point goes to its nearest
        claiming seed. Writes ``labels``; returns (seeds, singles) of the round."""
        best = np.full(len(labels), np.inf)
        claims = []
        seeds = singles = 0
        for sd, dist, idx, avail, sigma in hoods:
            k_star = self.cluster_sizes(sigma, threshold)
            singles += int((k_star == 1).sum())
            take = avail & (np.cumsum(avail, axis=1) <= k_star[:, None])
            r, c = np.nonzero(take)
            point, d = idx[r, c], dist[r, c]
            np.minimum.at(best, point, d)
            claims.append((point, r + first_label + seeds, d))
            seeds += len(sd)
        for point, owner, d in claims:
            win = d <= best[point]
            labels[point[win]] = owner[win]
        return seeds, singles

    def first_round_free(self, threshold: float) -> int:
        """Points left unassigned by the first round alone at ``threshold`` (cheap: cached)."""
        labels = np.full(len(self.points), -1, np.int64)
        self._claim(self._first(), labels, threshold, 0)
        return int((labels < 0).sum())

    def _nearest_label(self, rest: np.ndarray, labels: np.ndarray, k: int = 8, passes: int = 4) -> np.ndarray:
        """The label of each leftover point's nearest assigned point, from the cloud's own tree.

        Leftovers come in small clumps, so a clump's inside learns its label from its rim
        over a few passes; whatever is still unlabelled then asks a tree of assigned points.
        """
        labels = labels.copy()
        k = min(k, len(self.points))
        todo = rest
        for _ in range(passes):
            _, idx = self.tree.query(self.points[todo], k=k, workers=-1)
            lab = labels[idx.reshape(len(todo), k)]
            hit = lab >= 0
            got = hit.any(axis=1)
            labels[todo[got]] = lab[got, np.argmax(hit[got], axis=1)]
            todo = todo[~got]
            if todo.size == 0:
                break
        if todo.size:
            done = np.flatnonzero(labels >= 0)
            _, j = cKDTree(self.points[done]).query(self.points[todo], k=1, workers=-1)
            labels[todo] = labels[done[j]]
        return labels[rest]

    def labels(self, threshold: float) -> tuple[np.ndarray, PcaStats]:
        """Cluster labels (n,) in 0 … c−1 for the surface-variation ``threshold``, and stats."""
        n = len(self.points)
        labels = np.full(n, -1, np.int64)
        clusters = rounds = singles = 0
        while rounds < self.max_rounds and (labels < 0).sum() > self.leftover_share * n:
            hoods = self._first() if rounds == 0 else self._neighbourhoods(self._seeds(labels), labels)
            rounds += 1
            seeds, alone = self._claim(hoods, labels, threshold, clusters)
            clusters += seeds
            singles += alone
        rest = np.flatnonzero(labels < 0)
        if rest.size:
            labels[rest] = self._nearest_label(rest, labels)
        # A seed whose every point went to nearer seeds leaves its label unused: renumber.
        used, labels = np.unique(labels, return_inverse=True)
        return labels.reshape(-1), PcaStats(len(used), rounds, int(rest.size), singles)


def estimate_area_per_point(
    points: np.ndarray, tree: cKDTree, samples: int = 2000, k: int = 16, seed: int = 0
) -> float:
    """mm² of surface per point: π r_k² / k, with r_k the median distance to the k-th neighbour."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(points), size=min(samples, len(points)), replace=False)
    d, _ = tree.query(points[pick], k=min(k + 1, len(points)), workers=-1)
    d = np.atleast_2d(d)
    return float(np.pi * np.median(d[:, -1]) ** 2 / max(d.shape[1] - 1, 1))
