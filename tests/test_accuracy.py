"""Decode + cloud against the virtual rig's ground truth, on the checked-in sample session.

The sample is rendered at 512x384 (a quarter of the default rig's resolution) to stay
small, so the bounds are looser than the full-resolution targets that ``make bench``
measures: there a camera pixel is 0.14 mm, here 0.55 mm, and adjacent line shifts lie
0.6 px apart, so many lines fail the dominance test.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.accuracy import cloud_accuracy


@pytest.fixture(scope="module")
def rows(processed_sample):
    return cloud_accuracy(processed_sample)


def test_every_view_is_measured(rows):
    assert [r["view"] for r in rows] == list(range(8))
    assert all(r["n"] > 10_000 for r in rows)


def test_points_lie_on_the_true_surface(rows):
    for r in rows:
        assert r["median_um"] < 35.0, r
        assert r["rms_um"] < 60.0, r
        assert r["beyond_share"] < 0.005, r
        assert abs(r["bias_um"]) < 10.0, r  # no systematic offset along the normal


def test_the_lit_surface_is_covered(rows):
    # Measured 52-58 % at this resolution (95-97 %, facing 99.3 %, at full resolution); a broken
    # decoder or a wrong crop would fall far below.
    assert min(r["completeness"] for r in rows) > 0.45
    assert np.mean([r["completeness_facing"] for r in rows]) > 0.5


def test_clouds_have_unit_normals_facing_the_camera(processed_sample):
    from pipeline.formats.ply import read_ply

    cloud = read_ply(processed_sample / "work" / "cloud" / "view-000.ply")
    n, p = cloud["normals"], cloud["points"]
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert np.all(np.einsum("ij,ij->i", n, p) < 0)  # camera at the origin
    assert np.all(cloud["grey"] > 0)
