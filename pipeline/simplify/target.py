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
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from pipeline.simplify.pca import MIN_MEASURED, PcaClustering, PcaStats

#: σ lies in [0, 1/3]; thresholds are searched in [TAU_MIN, TAU_MAX].
TAU_MIN, TAU_MAX = 1e-9, 1.0 / 3.0
#: Points per later-round cluster before a clustering has measured it: about 0.7 k_max^0.63
#: on the simulated bust at both resolutions (3.3 at k_max 12, 5.9 at 30).
def fragment_points(k_max: int) -> float:
    return max(1.0, 0.7 * k_max ** 0.63)


#: Above this target ratio the flattest rule cannot keep enough points (its clusters hold
#: four points or more), so the search starts with the 2010 rule.
SINGLE_ABOVE_RATIO = 0.3


@dataclass
class PcaSearch:
    labels: np.ndarray  # (n,) cluster labels
    stats: PcaStats
    threshold: float
    k_max: int
    detail: str  # "flattest" or "single" (see PcaClustering.labels)
    evaluations: int  # full clusterings run


def solve_decreasing(count: Callable[[float], float], target: float, x0: float, lo: float, hi: float,
                     tolerance: float, iterations: int, slope: float) -> tuple[float, float]:
    """x in [lo, hi] with ``count(x)`` ≈ target, for a count falling with x roughly as a power.

    Secant steps in log-log (``slope`` the initial d log count / d log x), bisection of the
    bracket when a step leaves it. Returns (x, count) of the closest evaluation.
    """
    x = min(max(x0, lo), hi)
    below = above = None  # x giving too many / too few
    history, best = [], None
    for _ in range(iterations):
        c = float(count(x))
        history.append((x, c))
        if best is None or abs(c - target) < abs(best[1] - target):
            best = (x, c)
        if abs(c - target) <= tolerance * target:
            break
        if c > target:
            below = x if below is None else max(below, x)
        else:
            above = x if above is None else min(above, x)
        s = slope
        if len(history) >= 2:
            (x0_, c0), (x1, c1) = history[-2], history[-1]
            if x0_ != x1 and c0 > 0 and c1 > 0 and c0 != c1:
                s = min((np.log(c1) - np.log(c0)) / (np.log(x1) - np.log(x0_)), -0.02)
        step = x * float(np.exp((np.log(target) - np.log(max(c, 1e-12))) / s))
        if below is not None and above is not None and not below < step < above:
            step = float(np.sqrt(below * above))
        step = min(max(step, lo), hi)
        if step == x:
            break  # pinned at a bound
        x = step
    return best


def pca_for_target(points: np.ndarray, target: int, spread: float = 3.0, tolerance: float = 0.05,
                   max_evaluations: int = 3, tree: cKDTree | None = None) -> PcaSearch:
    """PCA clustering of ``points`` (n, 3) into about ``target`` clusters.

    The largest cluster is ``spread`` times the mean size n / target; the threshold is
    searched (module docstring). When even the smallest threshold leaves too few clusters
    (every seed at its flattest size, four points or more: about a third of the points at
    most), seeds too curved at every size are kept alone instead (the 2010 rule) and the
    search runs again.
    """
    n = len(points)
    target = int(min(max(target, 1), n))
    k_max = int(max(MIN_MEASURED, round(spread * n / target)))
    clustering = PcaClustering(points, k_max, tree=tree)
    seeds = clustering.first_round_seeds()
    sigma = clustering.first_round_sigma()
    top = sigma[:, -1] if sigma.shape[1] else np.array([])
    tau0 = float(np.nanmedian(top)) if np.isfinite(top).any() else 1e-3
    best: tuple | None = None
    evaluations = 0
    rules = ("single",) if target > SINGLE_ABOVE_RATIO * n else ("flattest", "single")
    for detail in rules:
        f = fragment_points(k_max)
        tau = tau0
        previous = None
        for _ in range(max_evaluations):
            def model(t: float, f=f, detail=detail) -> float:
                return seeds + clustering.first_round_free(t, detail) / f

            tau, _ = solve_decreasing(model, target, tau, TAU_MIN, TAU_MAX, tolerance / 3, 6, -0.3)
            if previous is not None and abs(np.log(tau / previous[0])) < 0.01:
                break  # the model points back at the last clustering: this rule has converged
            labels, stats = clustering.labels(tau, detail)
            evaluations += 1
            if best is None or abs(stats.clusters - target) < abs(best[1].clusters - target):
                best = (labels, stats, tau, detail)
            # At the smallest threshold every seed takes its flattest size: the threshold no
            # longer shapes the clusters, so that result only stands if the 2010 rule fails.
            active = detail == "single" or tau > 10 * TAU_MIN
            if active and abs(stats.clusters - target) <= tolerance * target:
                return PcaSearch(labels, stats, tau, k_max, detail, evaluations)
            if stats.clusters < target and (tau <= TAU_MIN * 1.0001 or (
                    previous is not None and tau < previous[0] and stats.clusters < 1.01 * previous[1])):
                break  # a smaller threshold no longer adds clusters: this rule cannot reach the target
            previous = (tau, stats.clusters)
            later = stats.clusters - seeds
            if later <= 0:
                break
            f = max(clustering.first_round_free(tau, detail) / later, 1.0)
        if best[1].clusters >= target * (1 - tolerance) and (best[3] == "single" or best[2] > 10 * TAU_MIN):
            break
    labels, stats, tau, detail = best
    return PcaSearch(labels, stats, tau, k_max, detail, evaluations)
