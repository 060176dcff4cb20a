"""The Stanford bunny's range scans (``stanford_bunny_range_scans``, third-party data read in
place): one scan's points (:func:`load_bunny_scan`) and ``bun.conf``'s poses
(:func:`bunny_conf_poses`, in the convention SOURCE.md gives; :data:`CONF_CONVENTIONS`
holds the others it was checked against). The registration benchmark and tests use them.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np

#: The six scans around the bunny, in turn.
RING = ["bun000", "bun045", "bun090", "bun180", "bun270", "bun315"]
#: The ring's pairs: each scan with the next, bun315 with bun000 (the loop closure).
RING_PAIRS = [(k, (k + 1) % len(RING)) for k in range(len(RING))]


def load_bunny_scan(name: str, folder: Path, trim_px: int = 0) -> np.ndarray:
    """(n, 3) points of one range scan in its scanner frame, mm (the files are in metres).

    trim_px : drop the points within this many pixels of the range image's border (its outline
    and the rims of its holes, 8-connected), read from the file's ``range_grid`` (512 × 400 cells,
    row-major, 0 or 1 vertex each); 0 keeps every point.
    """
    with gzip.open(folder / f"{name}.ply.gz", "rt") as f:
        count, cols, rows = 0, 0, 0
        for line in f:
            if line.startswith("obj_info num_cols"):
                cols = int(line.split()[2])
            if line.startswith("obj_info num_rows"):
                rows = int(line.split()[2])
            if line.startswith("element vertex"):
                count = int(line.split()[2])
            if line.startswith("end_header"):
                break
        lines = [next(f) for _ in range(count)]
        points = np.array(" ".join(lines).split(), dtype=np.float64).reshape(count, 3) * 1000.0
        if trim_px <= 0:
            return points
        cell = np.full(count, -1)
        for c, line in enumerate(f):
            w = line.split()
            if w[0] != "0":
                cell[int(w[1])] = c
    from scipy.ndimage import binary_erosion

    gridded = cell >= 0  # a vertex no grid cell names has no border to judge: dropped
    seen = np.zeros(rows * cols, bool)
    seen[cell[gridded]] = True
    kept = binary_erosion(seen.reshape(rows, cols), np.ones((3, 3), bool), iterations=trim_px).ravel()
    return points[gridded & kept[np.maximum(cell, 0)]]


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """(3, 3) the standard rotation matrix of the unit quaternion w + xi + yj + zk."""
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def bunny_conf_lines(folder: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """bun.conf's ``bmesh`` lines as {scan: (t (3,) mm, the four quaternion fields (4,) as written)}."""
    out = {}
    for line in (folder / "bun.conf").read_text().splitlines():
        w = line.split()
        if w and w[0] == "bmesh":
            out[w[1].removesuffix(".ply")] = (np.array(w[2:5], dtype=float) * 1000.0, np.array(w[5:9], dtype=float))
    return out


def _conf(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    from pipeline.register.rigid import rigid

    return rigid(quaternion_matrix(*q).T, t)


#: bun.conf's pose convention (SOURCE.md, first) and the alternatives it is checked against:
#: scan→world 4x4 from (t mm, quaternion fields f).
CONF_CONVENTIONS = {
    "p_w = Rᵀ·p + t (SOURCE.md)": _conf,
    "p_w = R·p + t": lambda t, f: _conf(t, f * [-1, -1, -1, 1]),
    "p_w = R·(p − t) (inverse of the first)": lambda t, f: _inverse(_conf(t, f)),
    "p_w = Rᵀ·(p − t) (inverse of the second)": lambda t, f: _inverse(_conf(t, f * [-1, -1, -1, 1])),
    "(w, x, y, z) order, p_w = Rᵀ·p + t": lambda t, f: _conf(t, f[[1, 2, 3, 0]]),
    "(w, x, y, z) order, p_w = R·p + t": lambda t, f: _conf(t, f[[1, 2, 3, 0]] * [-1, -1, -1, 1]),
}


def _inverse(T: np.ndarray) -> np.ndarray:
    from pipeline.register.rigid import invert

    return invert(T)


def bunny_conf_poses(folder: Path) -> dict[str, np.ndarray]:
    """bun.conf as 4x4 scan→world poses in mm: p_world = Rᵀ·p_scan + t, R from (x, y, z, w) (SOURCE.md)."""
    return {name: _conf(t, q) for name, (t, q) in bunny_conf_lines(folder).items()}
