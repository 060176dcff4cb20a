"""ASCII XYZ: one point a line, ``x y z`` or ``x y z nx ny nz``, mm, space-separated.

No header (the readers of this format expect none). Coordinates and normals with
:data:`~pipeline.formats._common.DECIMALS` decimals.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.cache import atomic_path
from pipeline.formats import text
from pipeline.formats._common import DECIMALS, check_normals, check_points

#: Points formatted per block: bounds the memory of the text (about 80 bytes a point).
CHUNK = 200_000


def write_xyz(path: Path | str, points, normals=None) -> Path:
    """Write an ASCII XYZ file atomically.

    points : (n, 3) float, mm.
    normals : (n, 3) float or None; written as three more columns.
    Returns the path written.
    """
    path = Path(path)
    points = check_points(path, points)
    normals = check_normals(path, normals, len(points))
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        for a, b in text.chunks(len(points), CHUNK):
            values = points[a:b] if normals is None else np.hstack([points[a:b], normals[a:b]])
            block = text.fixed(values, DECIMALS)
            f.write(text.squeeze(text.join(b - a, text.fields(block, b" ") + [b"\n"])))
    return path
