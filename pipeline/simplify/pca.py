"""PCA clustering with curvature-adaptive cluster sizes (the 2010 method).

A seed point takes its k nearest points as a cluster, k chosen by the neighbourhood's
surface variation ``σ = λ_min / (λ1 + λ2 + λ3)`` (λ the eigenvalues of its covariance;
0 on a plane, 1/3 at most): k grows while σ stays at or below the threshold, so flat
areas get big clusters and curved or detailed ones small clusters. Points taken into a
cluster leave the seed pool.

Vectorised in rounds instead of seed by seed: each round draws seeds spread over the
unassigned points (one per grid cell), takes each seed's ``k_max`` nearest points from
one kd-tree over the whole cloud, keeps those still unassigned in distance order, and
evaluates σ for a handful of candidate k at once from cumulative moment sums and
closed-form eigenvalues of the (seeds × candidates) 3×3 covariances. A point claimed by
several seeds of one round goes to the nearest. After the last round the few points left
join the cluster of their nearest assigned point.

:class:`PcaClustering` keeps what does not depend on the threshold (the kd-tree, the seed
grid, the first round's neighbourhoods and their σ), so searching the threshold that
meets a target point count costs little more than one clustering.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.sym3 import smallest_eigen

#: The smallest neighbourhood whose σ means something (3 points are always coplanar).
MIN_MEASURED = 4


@dataclass
class PcaStats:
    clusters: int
    rounds: int
    leftovers: int  # points that joined a neighbouring cluster after the last round
    details: int  # seeds whose every candidate size exceeded the threshold (shrunk to the flattest)


def candidate_sizes(k_max: int, count: int = 6) -> np.ndarray:
    """Cluster sizes tried for every seed: about ``count`` from MIN_MEASURED to k_max, geometric."""
    if k_max < MIN_MEASURED:
        return np.array([], dtype=np.int64)
    return np.unique(np.round(np.geomspace(MIN_MEASURED, k_max, count)).astype(np.int64))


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


def smallest_eigenvector(c: np.ndarray) -> np.ndarray:
    """(…, 3) unit eigenvector of λ_min of symmetric 3×3 matrices given as (…, 6) upper triangles.

    Where λ_min is not simple (a line or a point, no plane) the result is arbitrary.
    """
    return smallest_eigen(*triangle_entries(c))[2]


def surface_variation(rel: np.ndarray, avail: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """σ of the first ``k`` available neighbours of each seed, for every k in ``sizes``.

    rel : (m, K, 3) neighbour offsets from the seed, nearest first; avail : (m, K) bool,
    which neighbours may join; sizes : (c,) ints ≤ K. Returns (m, c), NaN where a seed
    has fewer than k available neighbours.
    """
    m, K, _ = rel.shape
    a = avail[:, :, None]
    rank = np.cumsum(avail, axis=1)  # (m, K): available neighbours among the first j+1
    iu = np.triu_indices(3)
    moments = np.concatenate([rel, rel[:, :, iu[0]] * rel[:, :, iu[1]]], axis=2) * a  # (m, K, 9)
    cum = np.cumsum(moments, axis=1)
    # Where the k-th available neighbour sits: rank is non-decreasing along each row.
    pos = np.stack([(rank < k).sum(axis=1) for k in sizes], axis=1)  # (m, c)
    ok = pos < K
    at = cum[np.arange(m)[:, None], np.minimum(pos, K - 1)] / sizes[None, :, None]  # (m, c, 9)
    mean, second = at[..., :3], at[..., 3:]
    cov = second - mean[..., iu[0]] * mean[..., iu[1]]
    return np.where(ok, smallest_eigenvalue_share(cov), np.nan)


def choose_sizes(sigma: np.ndarray, sizes: np.ndarray, threshold: float, available: np.ndarray) -> np.ndarray:
    """Per seed the cluster size whose σ comes closest to ``threshold`` without exceeding it.

    sigma : (m, c) as from :func:`surface_variation`; available : (m,) available neighbours
    of each seed. The size grows while σ stays at or below the threshold: the largest such
    candidate is taken. Where every candidate exceeds it (a bend, or noise, already at
    MIN_MEASURED points) the size shrinks to the candidate of least σ, the scale at which
    the neighbourhood is closest to a plane. A seed with fewer than MIN_MEASURED available
    neighbours (a fragment between clusters) takes them all.
    """
    if sigma.shape[1] == 0:
        return np.maximum(np.minimum(available, 1), 1)
    good = sigma <= threshold  # NaN compares False
    last = good.shape[1] - 1 - np.argmax(good[:, ::-1], axis=1)
    flattest = np.argmin(np.where(np.isnan(sigma), np.inf, sigma), axis=1)
    k = sizes[np.where(good.any(axis=1), last, flattest)]
    return np.where(available < MIN_MEASURED, np.maximum(available, 1), k)


class PcaClustering:
    """PCA clustering of one cloud, for any threshold.

    points : (n, 3) mm; k_max : largest cluster; area_per_point : mm² of surface per
    point (the seed grid spacing is a k_max cluster's diameter), estimated when None.
    """

    def __init__(self, points: np.ndarray, k_max: int, area_per_point: float | None = None,
                 tree: cKDTree | None = None, max_rounds: int = 4, leftover_share: float = 0.02,
                 chunk: int = 20000, seed: int = 0):
        self.points = np.asarray(points, dtype=np.float64)
        n = len(self.points)
        self.tree = tree or cKDTree(self.points, balanced_tree=False, compact_nodes=False)
        self.area_per_point = area_per_point or estimate_area_per_point(self.points, self.tree)
        self.k_max = int(max(1, min(k_max, n)))
        self.sizes = candidate_sizes(self.k_max)
        self.max_rounds, self.leftover_share, self.chunk = max_rounds, leftover_share, chunk
        # Seed grid: points sorted by cell, a fixed random order inside each cell, so each
        # round's seeds (the first unassigned point of every cell) cost one pass, no sort.
        cell = 2.0 * np.sqrt(self.k_max * self.area_per_point / np.pi)
        c = np.floor((self.points - self.points.min(axis=0)) / cell).astype(np.int64)
        key = (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]
        perm = np.random.default_rng(seed).permutation(n)
        self.grid_order = perm[np.argsort(key[perm], kind="stable")]  # random order inside each cell
        sorted_key = key[self.grid_order]
        self.cell_start = np.flatnonzero(np.concatenate([[True], sorted_key[1:] != sorted_key[:-1]]))
        self._first_round: list[tuple] | None = None

    def _seeds(self, labels: np.ndarray) -> np.ndarray:
        """The first unassigned point, in the fixed order, of every cell that has one."""
        free = labels[self.grid_order] < 0
        n = len(free)
        position = np.where(free, np.arange(n), n)
        first = np.minimum.reduceat(position, self.cell_start)
        return self.grid_order[first[first < n]]

    def _neighbourhoods(self, seeds: np.ndarray, labels: np.ndarray) -> list[tuple]:
        """Per chunk of seeds: (seeds, dist (m, K), idx (m, K), avail, σ (m, c))."""
        out = []
        K = self.k_max
        for s in range(0, len(seeds), self.chunk):
            sd = seeds[s:s + self.chunk]
            dist, idx = self.tree.query(self.points[sd], k=K, workers=-1)
            dist, idx = dist.reshape(len(sd), K), idx.reshape(len(sd), K)
            avail = labels[idx] < 0
            sigma = (surface_variation(self.points[idx] - self.points[sd][:, None, :], avail, self.sizes)
                     if len(self.sizes) else np.zeros((len(sd), 0)))
            out.append((sd, dist, idx, avail, sigma))
        return out

    def _first(self) -> list[tuple]:
        if self._first_round is None:  # the first round's seeds do not depend on the threshold
            labels = np.full(len(self.points), -1, np.int64)
            self._first_round = self._neighbourhoods(self._seeds(labels), labels)
        return self._first_round

    def first_round_sigma(self) -> np.ndarray:
        """(m, c) σ of the first round's seeds at every candidate size (NaN where too few points)."""
        return np.concatenate([h[4] for h in self._first()])

    def first_round_seeds(self) -> int:
        return int(sum(len(h[0]) for h in self._first()))

    def _claim(self, hoods: list[tuple], labels: np.ndarray, threshold: float, detail: str,
               first_label: int) -> tuple[int, int]:
        """One round: every seed claims its chosen neighbours, each point goes to its nearest
        claiming seed. Writes ``labels``; returns (seeds, details) of the round."""
        best = np.full(len(labels), np.inf)
        claims = []
        seeds = details = 0
        for sd, dist, idx, avail, sigma in hoods:
            available = avail.sum(axis=1)
            k_star = choose_sizes(sigma, self.sizes, threshold, available)
            bent = np.nan_to_num(sigma, nan=np.inf).min(axis=1, initial=np.inf) > threshold
            if detail == "single":  # the 2010 rule: too curved even at the smallest size → a point alone
                k_star = np.where(bent & (available >= MIN_MEASURED), 1, k_star)
            details += int(bent.sum())
            take = avail & (np.cumsum(avail, axis=1) <= k_star[:, None])
            r, c = np.nonzero(take)
            point, d = idx[r, c], dist[r, c]
            np.minimum.at(best, point, d)
            claims.append((point, r + first_label + seeds, d))
            seeds += len(sd)
        for point, owner, d in claims:
            win = d <= best[point]
            labels[point[win]] = owner[win]
        return seeds, details

    def first_round_free(self, threshold: float, detail: str = "flattest") -> int:
        """Points left unassigned by the first round alone at ``threshold`` (cheap: cached)."""
        labels = np.full(len(self.points), -1, np.int64)
        self._claim(self._first(), labels, threshold, detail, 0)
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

    def labels(self, threshold: float, detail: str = "flattest") -> tuple[np.ndarray, PcaStats]:
        """Cluster labels (n,) in 0 … c−1 for surface-variation ``threshold``, and stats.

        detail : what a seed too curved at every candidate size becomes: "flattest" takes
        the size of least σ; "single" (the 2010 rule) keeps the seed as a cluster of one,
        which is what lets a cloud keep more than about a third of its points.
        """
        n = len(self.points)
        labels = np.full(n, -1, np.int64)
        clusters = rounds = details = 0
        while rounds < self.max_rounds and (labels < 0).sum() > self.leftover_share * n:
            hoods = self._first() if rounds == 0 else self._neighbourhoods(self._seeds(labels), labels)
            rounds += 1
            seeds, bent = self._claim(hoods, labels, threshold, detail, clusters)
            clusters += seeds
            details += bent
        rest = np.flatnonzero(labels < 0)
        if rest.size:
            labels[rest] = self._nearest_label(rest, labels)
        # A seed whose every point went to nearer seeds leaves its label unused: renumber.
        used, labels = np.unique(labels, return_inverse=True)
        return labels.reshape(-1), PcaStats(len(used), rounds, int(rest.size), details)


def estimate_area_per_point(points: np.ndarray, tree: cKDTree, samples: int = 2000, k: int = 16,
                            seed: int = 0) -> float:
    """mm² of surface per point: π r_k² / k, with r_k the median distance to the k-th neighbour."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(points), size=min(samples, len(points)), replace=False)
    d, _ = tree.query(points[pick], k=min(k + 1, len(points)), workers=-1)
    d = np.atleast_2d(d)
    return float(np.pi * np.median(d[:, -1]) ** 2 / max(d.shape[1] - 1, 1))
