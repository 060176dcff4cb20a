"""A 1-D search for the scale that gives a target count, for counts that fall with the
scale roughly as a power (the voxel side, the PCA threshold)."""

from __future__ import annotations

from typing import Callable

import numpy as np


def solve_decreasing(
    count: Callable[[float], float],
    target: float,
    x0: float,
    lo: float,
    hi: float,
    tolerance: float,
    iterations: int,
    slope: float,
    flattest: float = -0.02,
) -> tuple[float, float]:
    """x in [lo, hi] with ``count(x)`` ≈ target, for a count falling with x roughly as a power.

    Secant steps in log-log (``slope`` the initial d log count / d log x, and the slope
    when the last two evaluations do not give one; a measured slope flatter than
    ``flattest`` is taken as ``flattest``, so that a flat stretch cannot send the step
    far), bisection of the bracket when a step leaves it. Stops within ``tolerance``
    (relative) of the target, after ``iterations`` evaluations, or pinned at a bound.
    Returns (x, count) of the closest evaluation.
    """
    if iterations < 1:
        raise ValueError(f"the search needs at least one evaluation, got iterations={iterations}")
    x = min(max(x0, lo), hi)
    below = above = None  # x giving too many / too few
    history: list[tuple[float, float]] = []
    best = (x, np.nan)  # (the first evaluation replaces it)
    for _ in range(iterations):
        c = float(count(x))
        history.append((x, c))
        if len(history) == 1 or abs(c - target) < abs(best[1] - target):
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
                s = min((np.log(c1) - np.log(c0)) / (np.log(x1) - np.log(x0_)), flattest)
        step = x * float(np.exp((np.log(target) - np.log(max(c, 1e-12))) / s))
        if below is not None and above is not None and not below < step < above:
            step = float(np.sqrt(below * above))
        step = min(max(step, lo), hi)
        if step == x:
            break  # pinned at a bound
        x = step
    return best
