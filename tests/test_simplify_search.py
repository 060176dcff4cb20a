"""The one scale search both simplify methods use (voxel side, PCA threshold)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.simplify.search import solve_decreasing
from pipeline.simplify.voxel import voxel_count, voxel_size_for


def test_a_power_law_count_is_met_in_a_step_or_two():
    calls = []

    def count(x):
        calls.append(x)
        return 1e6 * x**-1.7

    x, c = solve_decreasing(count, 5000.0, 1.0, 1e-6, 1e6, 1e-9, 20, slope=-2.0)
    assert c == pytest.approx(5000.0, rel=1e-9) and x == pytest.approx((1e6 / 5000.0) ** (1 / 1.7))
    assert len(calls) <= 5  # the secant learns the slope after one step


def test_a_staircase_count_keeps_the_closest_evaluation():
    def count(x):  # integer steps: the target itself is never hit
        return float(np.floor(1000.0 / x) * 2 + 1)

    x, c = solve_decreasing(count, 500.0, 1.0, 1e-3, 1e3, 0.0, 30, slope=-1.0)
    assert c in (499.0, 501.0) and count(x) == c


def test_the_search_stops_pinned_at_a_bound():
    calls = []

    def count(x):
        calls.append(x)
        return 10.0 / x

    x, c = solve_decreasing(count, 1.0, 2.0, 0.5, 4.0, 1e-3, 30, slope=-1.0)
    assert (x, c) == (4.0, 2.5) and calls == [2.0, 4.0]


def test_the_search_needs_an_evaluation():
    with pytest.raises(ValueError, match="at least one evaluation"):
        solve_decreasing(lambda x: 1.0 / x, 1.0, 1.0, 0.1, 10.0, 0.01, 0, slope=-1.0)


def test_voxel_size_for_meets_the_target_on_a_sphere():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50_000, 3))
    points = 50.0 * v / np.linalg.norm(v, axis=1, keepdims=True)
    for target in (500, 5_000):
        size, count = voxel_size_for(points, target, tolerance=0.01)
        assert isinstance(count, int) and count == voxel_count(points, size)
        assert abs(count - target) <= 0.01 * target
