"""Meeting a target point count: the scale search of the PCA method.

A PCA clustering's count falls as its threshold rises (clusters grow further before they
bend too much), but one clustering of a million points takes about a second, too long to
bisect over. The first round — the largest, and the only one whose seeds and
neighbourhoods do not depend on the threshold — is cached, and its assignment alone is
cheap, so the count is modelled as

    clusters(τ) ≈ seeds of round 1 + free(τ) / f

with free(τ) the points the first round leaves unassigned and f the points per cluster of
the later rounds (fragments between the first round's clusters). τ is solved on the model,
one full clustering measures f, and the model is solved again until a clustering lands
within the tolerance or the evaluations run out (the closest is kept).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.simplify.pca import PcaClustering, PcaStats
from pipeline.simplify.search import solve_decreasing

#: σ lies in [0, 1/3]; thresholds are searched in [TAU_MIN, TAU_MAX].
TAU_MIN, TAU_MAX = 1e-9, 1.0 / 3.0


#: Points per later-round cluster before a clustering has measured it: about 0.43 k_max^0.86
#: on the simulated bust at full resolution (2.0 at k_max 6, 3.7 at 12, 8.1 at 30).
def fragment_points(k_max: int) -> float:
    return max(1.0, 0.43 * k_max**0.86)


@dataclass
class PcaSearch:
    labels: np.ndarray  # (n,) cluster labels
    stats: PcaStats
    threshold: float
    k_max: int
    evaluations: int  # full clusterings run


def pca_for_target(
    points: np.ndarray,
    target: int,
    spread: float = 3.0,
    tolerance: float = 0.05,
    max_evaluations: int = 3,
    tree: cKDTree | None = None,
    measure_points: int | None = None,
    seed: int = 0,
) -> PcaSearch:
    """PCA clustering of ``points`` (n, 3) into about ``target`` clusters.

    The largest cluster is ``spread`` times the mean size n / target; the threshold is
    searched (module docstring), starting where a seed of median σ_m takes the mean size.
    """
    n = len(points)
    target = int(min(max(target, 1), n))
    k_max = int(max(1, round(spread * n / target)))
    kw = {} if measure_points is None else {"measure_points": measure_points}
    clustering = PcaClustering(points, k_max, tree=tree, seed=seed, **kw)
    seeds = clustering.first_round_seeds()
    sigma = clustering.first_round_sigma()
    tau = float(np.median(sigma)) * (n / target) / clustering.measure_points if sigma.size else 1e-3
    tau = min(max(tau, 10 * TAU_MIN), TAU_MAX)
    best: tuple | None = None
    evaluations = 0
    f = fragment_points(k_max)
    for _ in range(max_evaluations):

        def model(t: float, f=f) -> float:
            return seeds + clustering.first_round_free(t) / f

        # A cluster's size is proportional to τ until it meets k_max or 1: count ~ τ^-0.5 to τ^-1.
        tau, _ = solve_decreasing(model, target, tau, TAU_MIN, TAU_MAX, tolerance / 3, 8, -0.5)
        labels, stats = clustering.labels(tau)
        evaluations += 1
        if best is None or abs(stats.clusters - target) < abs(best[1].clusters - target):
            best = (labels, stats, tau)
        if abs(stats.clusters - target) <= tolerance * target:
            break
        later = stats.clusters - seeds
        if later <= 0:
            break  # the first round alone gives this count: the model cannot be refined
        f = max(clustering.first_round_free(tau) / later, 1.0)
    assert best is not None  # the first evaluation sets it
    labels, stats, tau = best
    return PcaSearch(labels, stats, tau, k_max, evaluations)
