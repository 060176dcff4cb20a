"""Decode + cloud against the virtual rig's ground truth, on the checked-in sample session.

The sample is rendered at 512x384 (a quarter of the default rig's resolution) to stay
small, so the bounds are looser than the full-resolution targets that ``make bench``
measures: there a camera pixel is 0.14 mm, here 0.55 mm, and adjacent line shifts lie
0.6 px apart, so many lines fail the dominance test.
"""

from __future__ import annotations

import numpy as np
import pytest

from capture.sim.accuracy import cloud_accuracy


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
    # Measured 51-57 % at this resolution (95.3-97.8 %, facing 98.6-99.9 %, at full resolution);
    # a broken decoder or a wrong crop would fall far below.
    assert min(r["completeness"] for r in rows) > 0.45
    assert np.mean([r["completeness_facing"] for r in rows]) > 0.5
    # Every line found exactly would cover 91-94 % here (96.1-98.2 % at full resolution): the
    # lines lie too far apart on the surface where the light grazes it. No decoder of line
    # centres gets above that (but for lines beyond a row's last lit pixel centre).
    for r in rows:
        assert 0.85 < r["completeness_line_bound"] < 0.98, r
        assert r["completeness"] <= r["completeness_line_bound"] + 0.005, r


def test_line_centre_points_lie_where_the_true_column_is_whole():
    from types import SimpleNamespace

    from capture.sim.accuracy import line_centre_points

    # A plane seen by 10 x 3 pixels 0.2 mm apart; u = 0.4 i + 0.1 crosses columns 1, 2, 3 at
    # i = 2.25, 4.75, 7.25. Between i = 4 and 5 the surface steps 2 mm back: no point there.
    i, j = np.meshgrid(np.arange(10), np.arange(3))
    i, j = i.ravel(), j.ravel()
    points = np.stack([0.2 * i, 0.2 * j, np.where(i >= 5, 2.0, 0.0)], axis=1)
    samples = SimpleNamespace(
        points=points,
        pixels=np.stack([i, j], axis=1).astype(np.int32),
        projector_uv=np.stack([0.4 * i + 0.1, j], axis=1),
    )
    got = line_centre_points(samples, width=10)
    want = np.array([[0.2 * x, 0.2 * y, z] for y in range(3) for x, z in ((2.25, 0.0), (7.25, 2.0))])
    order = np.lexsort((got[:, 0], got[:, 1]))
    np.testing.assert_allclose(got[order], want, atol=1e-12)


def test_clouds_have_unit_normals_facing_the_camera(processed_sample):
    from pipeline.formats.ply import read_ply

    cloud = read_ply(processed_sample / "work" / "cloud" / "view-000.ply")
    n, p = cloud["normals"], cloud["points"]
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert np.all(np.einsum("ij,ij->i", n, p) < 0)  # camera at the origin
    assert np.all(cloud["grey"] > 0)
