"""Normals (pipeline.cloud.normals) against known truth: a tilted plane sampled on the
(camera row, projector column) grid, with holes, a depth step, repeated cells, off-grid
observations, any order and a very wide column range; and the PCA fallback's
neighbourhoods against a kd-tree of every point.

On a plane every difference of grid neighbours is a tangent, so every normal (grid or
PCA) is the plane's normal to rounding; which points get a grid normal follows from
the cells that are present, which the tests work out independently with a dict.
"""

from __future__ import annotations

import numpy as np

from pipeline.cloud.normals import GRID_NORMAL, NO_NORMAL, PCA_NORMAL, estimate_normals

ORIGIN = np.array([-12.0, -4.0, 500.0])  # mm, camera frame
ROW_STEP = np.array([0.02, 0.13, 0.03])  # mm per camera row
COLUMN_STEP = np.array([0.4, -0.01, 0.12])  # mm per projector column
TRUTH = np.cross(COLUMN_STEP, ROW_STEP)
TRUTH *= -np.sign(TRUTH @ ORIGIN) / np.linalg.norm(TRUTH)  # facing the camera
STEP_COLUMN, STEP_MM = 30, 20.0  # columns from here on lie 20 mm farther away


def plane(rows: int = 40, cols: int = 60, holes: float = 0.2, seed: int = 0):
    """Points of the plane on a grid with a fraction of the cells missing: (points (n, 3),
    row (n,), column (n,)), sorted by (row, column)."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    keep = np.random.default_rng(seed).random(r.shape) >= holes
    r, c = r[keep], c[keep]
    return at(r, c), r, c


def at(r, c):
    """The plane's point of grid cell (r, c); beyond the step it is moved along z."""
    r, c = np.asarray(r, dtype=float), np.asarray(c, dtype=float)
    step = np.where(c >= STEP_COLUMN, STEP_MM, 0.0)
    return ORIGIN + r[:, None] * ROW_STEP + c[:, None] * COLUMN_STEP + step[:, None] * [0.0, 0.0, 1.0]


def expected_grid(r, c):
    """Whether each point has a row and a column neighbour on its side of the step."""
    cells = set(zip(r.tolist(), c.tolist()))
    side = lambda col: col >= STEP_COLUMN  # noqa: E731
    out = []
    for y, x in zip(r.tolist(), c.tolist()):
        col = any((y, x + d) in cells and side(x + d) == side(x) for d in (-1, 1))
        row = any((y + d, x) in cells for d in (-1, 1))
        out.append(col and row)
    return np.array(out)


def test_plane_with_holes_and_a_depth_step():
    points, r, c = plane()
    normals, source = estimate_normals(points, r, c)
    grid = expected_grid(r, c)
    assert 0.5 < grid.mean() < 0.95  # holes leave points without a row or column neighbour
    assert np.array_equal(source == GRID_NORMAL, grid)
    assert (source[~grid] == PCA_NORMAL).all()  # the plane around them is dense enough
    assert np.abs(normals - TRUTH).max() < 1e-6  # no normal taken across the step


def test_any_order_gives_the_same_normals():
    points, r, c = plane(seed=1)
    normals, source = estimate_normals(points, r, c)
    order = np.random.default_rng(2).permutation(len(points))
    shuffled, s_source = estimate_normals(points[order], r[order], c[order])
    assert np.array_equal(s_source, source[order])
    assert np.array_equal(shuffled, normals[order])
    # Float rows and columns holding whole numbers are the same grid.
    as_float, f_source = estimate_normals(points, r.astype(float), c.astype(np.float32))
    assert np.array_equal(f_source, source) and np.array_equal(as_float, normals)


def test_repeated_cell_stands_as_its_last_observation():
    points, r, c = plane(holes=0.0, seed=3)
    # Cell (10, 20) is the only column neighbour of (10, 21) and the only row neighbour
    # of (11, 20) once (10, 22) and (12, 20) are gone.
    keep = ~(((r == 10) & (c == 22)) | ((r == 12) & (c == 20)))
    points, r, c = points[keep], r[keep], c[keep]
    normals, source = estimate_normals(points, r, c)
    lean = ((r == 10) & (c == 21)) | ((r == 11) & (c == 20))
    assert (source[lean] == GRID_NORMAL).all()
    # A second observation of cell (10, 20), 5 mm off the plane, listed before the first:
    # as a neighbour the cell is its last observation (the one on the plane), so every
    # other point keeps its normal; the far one gets none from the grid.
    i = int(np.flatnonzero((r == 10) & (c == 20))[0])
    far = points[i] + [0.0, 0.0, 5.0]
    n2, s2 = estimate_normals(np.vstack([far, points]), np.r_[10, r], np.r_[20, c])
    assert np.array_equal(s2[1:], source) and np.array_equal(n2[1:], normals)
    assert s2[0] == NO_NORMAL  # nothing within 1.5 mm
    # Listed after it, the far observation stands for the cell: the two points that
    # lean on it lose their grid normal (and take a PCA one); the others keep theirs.
    n3, s3 = estimate_normals(np.vstack([points, far]), np.r_[r, 10], np.r_[c, 20])
    assert (s3[:-1][lean] == PCA_NORMAL).all() and (s3[:-1][~lean] == source[~lean]).all()
    assert np.abs(n3[:-1] - TRUTH).max() < 1e-6


def test_off_grid_observations_have_no_grid_neighbours():
    points, r, c = plane(seed=4)
    normals, source = estimate_normals(points, r, c)
    # Observations between the cells (column 20.5, row 7.25): not grid points, and no
    # grid point's neighbour.
    extra = at([12, 7.25], [20.5, 15])
    p2 = np.vstack([points, extra])
    n2, s2 = estimate_normals(p2, np.r_[r, 12, 7.25], np.r_[c.astype(float), 20.5, 15])
    grid = source == GRID_NORMAL  # (PCA neighbourhoods now include the extra points)
    assert np.array_equal(s2[:-2], source) and np.array_equal(n2[:-2][grid], normals[grid])
    assert (s2[-2:] == PCA_NORMAL).all() and np.abs(n2 - TRUTH).max() < 1e-6


def test_very_wide_column_range_needs_no_table():
    """Two patches a billion columns apart: neighbours are found without a (row, column)
    table (which would have ~10^11 cells)."""
    points, r, c = plane(rows=20, cols=25, holes=0.1, seed=5)
    far_c = c + 10**9
    pts = np.vstack([points, at(r, c) + [0.0, 0.0, 40.0]])  # a parallel patch, farther away
    normals, source = estimate_normals(pts, np.r_[r, r], np.r_[c, far_c])
    grid = expected_grid(r, c)
    assert np.array_equal(source == GRID_NORMAL, np.r_[grid, grid])
    assert np.abs(normals - TRUTH).max() < 1e-6


def test_lone_points_get_no_normal():
    points, r, c = plane(rows=3, cols=3, holes=0.0)
    lone = np.array([[200.0, 200.0, 800.0]])
    normals, source = estimate_normals(np.vstack([points, lone]), np.r_[r, 50], np.r_[c, 50])
    assert source[-1] == NO_NORMAL and (normals[-1] == 0).all()
    assert source[4] == GRID_NORMAL  # the centre of the 3x3 patch


def test_pca_neighbourhoods_are_those_of_a_kd_tree(monkeypatch):
    """The voxel search finds the same neighbourhoods as a kd-tree of every point (k
    nearest below the radius), also when the grid has to take larger voxels."""
    from scipy.spatial import cKDTree

    import pipeline.cloud.normals as nm

    rng = np.random.default_rng(5)
    uv = rng.uniform(0, 40, size=(20000, 2))
    pts = np.column_stack([uv, 500.0 + 0.05 * uv[:, 0] + 0.3 * np.sin(uv[:, 1] / 3)])
    pts = np.vstack([pts, pts[:50] + [0.0, 0.0, 0.7], [[20.0, 20.0, 530.0]]])  # a second layer, a lone point
    which = np.r_[rng.choice(np.flatnonzero(uv[:, 0] < 6), 300, replace=False), np.arange(50), len(pts) - 1]
    dist, idx = cKDTree(pts).query(pts[which], k=12, distance_upper_bound=1.5)
    found = np.isfinite(dist)
    nb = np.where(found[:, :, None], pts[np.minimum(idx, len(pts) - 1)], np.nan)
    mean = np.nanmean(nb, axis=1)
    d = np.nan_to_num(nb - mean[:, None])
    truth = np.einsum("mki,mkj->mij", d, d)
    for cells_per_point in (4, 1e-3):  # the usual grid, then one of ~20 voxels
        monkeypatch.setattr(nm, "_VOXELS_PER_POINT", cells_per_point)
        shift, inv, dims = nm._voxel_grid(pts[which], 1.5, len(pts))
        assert (inv * 1.5 < 0.9) == (cells_per_point < 1)  # larger voxels only where told
        cov, count = nm._neighbourhoods(pts, which, 12, 1.5**2, shift, inv, dims)
        assert np.array_equal(count, found.sum(axis=1))
        assert count[-1] == 1 and count.max() == 12
        full = cov[[0, 3, 4, 3, 1, 5, 4, 5, 2]].T.reshape(-1, 3, 3)
        assert np.abs(full - truth).max() < 1e-12


def test_threads_do_not_change_the_normals():
    # Pieces of the walk start their cursors part-way (by binary search): every split must
    # give what one walk gives, also with repeated cells and holes.
    points, r, c = plane(rows=30, cols=50, seed=3)
    r, c, points = np.r_[r, r[::7]], np.r_[c, c[::7]], np.r_[points, points[::7] + 0.01]
    one, one_source = estimate_normals(points, r, c, threads=1)
    for threads in (2, 3, 7):
        many, source = estimate_normals(points, r, c, threads=threads)
        assert np.array_equal(source, one_source) and np.array_equal(many, one)
