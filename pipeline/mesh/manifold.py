"""From candidate Delaunay triangles to an oriented surface without non-manifold edges.

Flat tetrahedra (slivers) lying in the surface contribute all four faces to the Crust and
Cocone candidates: a closed bubble whose rim edges carry three triangles. The manifold
extraction of Amenta et al. walks the outside of the candidate complex; here the same choice
is made edge by edge: at an edge with more than two triangles, of those on each side of
the edge (in the tangent plane of its two samples) the one rising highest along their normal
is kept, which is the outer face of a sliver.
"""

from __future__ import annotations

import numpy as np


def face_normals(points: np.ndarray, faces: np.ndarray, unit: bool = True) -> np.ndarray:
    """(m, 3) normals of triangles (right-hand rule), unit or area-weighted (twice the area long)."""
    p = points[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    if unit:
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-300
    return n


def orient(points: np.ndarray, normals: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces reordered so that each normal agrees with the sum of its corners' normals."""
    faces = faces.copy()
    flip = np.einsum("ij,ij->i", face_normals(points, faces, unit=False), normals[faces].sum(axis=1)) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


def normal_filter(points: np.ndarray, normals: np.ndarray, faces: np.ndarray, max_angle_rad: float) -> np.ndarray:
    """(m,) bool: triangles whose (unoriented) normal is within ``max_angle_rad`` of every corner's normal."""
    n = face_normals(points, faces)
    cos = np.abs(np.einsum("ij,ikj->ik", n, normals[faces]))
    return np.all(cos >= np.cos(max_angle_rad), axis=1)


def circumradii(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) circumradius of each triangle, mm (inf for a degenerate one)."""
    p = points[faces]
    a, b, c = (np.linalg.norm(p[:, k] - p[:, (k + 1) % 3], axis=1) for k in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = a * b * c / (2.0 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1))
    return np.where(np.isfinite(r), r, np.inf)


def edges_of(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges of triangles: (unique (e, 2) sorted pairs, (3m,) edge of each face corner
    slot k -> row 3*face + k for the edge (corner k, corner k+1), (e,) triangle count per edge)."""
    e = np.sort(np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2), axis=1).astype(np.int64)
    base = int(e.max()) + 1 if e.size else 1
    # One int64 key per edge: sorting integers is far faster than np.unique(axis=0) on rows.
    keys, inverse, counts = np.unique(e[:, 0] * base + e[:, 1], return_inverse=True, return_counts=True)
    return np.stack([keys // base, keys % base], axis=1), inverse.ravel(), counts


def extract_manifold(
    points: np.ndarray, normals: np.ndarray, faces: np.ndarray, rounds: int = 8
) -> tuple[np.ndarray, dict]:
    """Drop triangles until no edge has more than two, orient by the normals, close small holes.

    points, normals : (n, 3); faces : (m, 3) int candidate triangles.
    Returns (faces (k, 3) int64, {"overfull_edges": edges with > 2 triangles before,
    "dropped": triangles removed, "holes_closed": loops of 3 or 4 edges patched}).
    """
    faces = np.unique(np.sort(np.asarray(faces, dtype=np.int64), axis=1), axis=0)
    m0 = len(faces)
    overfull0 = None
    for _ in range(rounds):
        if len(faces) == 0:
            break
        unique, inverse, counts = edges_of(faces)
        over = counts[inverse] > 2
        if overfull0 is None:
            overfull0 = int(np.sum(counts > 2))
        if not np.any(over):
            break
        slot = np.flatnonzero(over)
        face, k = slot // 3, slot % 3
        edge = inverse[slot]
        u, v = faces[face, k], faces[face, (k + 1) % 3]
        w = faces[face, (k + 2) % 3]
        pu, pv, pw = points[u], points[v], points[w]
        e = pv - pu
        e /= np.linalg.norm(e, axis=1, keepdims=True) + 1e-300
        m = normals[u] + normals[v]
        m -= np.einsum("ij,ij->i", m, e)[:, None] * e
        m /= np.linalg.norm(m, axis=1, keepdims=True) + 1e-300
        # Both slots of an edge must use the same side axis: orient e from the smaller index.
        e_ref = np.where((u < v)[:, None], e, -e)
        s = np.cross(e_ref, m)
        r = pw - pu
        side = np.einsum("ij,ij->i", r, s) >= 0
        rise = np.arctan2(np.einsum("ij,ij->i", r, m), np.abs(np.einsum("ij,ij->i", r, s)))
        order = np.lexsort((-rise, side, edge))
        key = edge[order] * 2 + side[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = key[1:] != key[:-1]
        drop = np.zeros(len(faces), dtype=bool)
        drop[face[order[~first]]] = True
        faces = faces[~drop]
    faces = drop_folds(points, normals, orient(points, normals, faces))
    dropped = m0 - len(faces)
    faces, closed = close_small_holes(points, faces)
    return faces, {"overfull_edges": overfull0 or 0, "dropped": int(dropped), "holes_closed": closed}


def drop_folds(points: np.ndarray, normals: np.ndarray, faces: np.ndarray, max_cos: float = -0.5) -> np.ndarray:
    """Drop one triangle of every folded pair: two oriented faces sharing an edge whose normals
    are more than 120° apart lie back to back (a flap); of the two, the one agreeing less with
    its corners' normals goes.

    faces : (m, 3) int oriented. Returns the remaining faces.
    """
    if len(faces) == 0:
        return faces
    _, inverse, counts = edges_of(faces)
    pair = np.flatnonzero(counts[inverse] == 2)
    order = pair[np.argsort(inverse[pair], kind="stable")]
    f1, f2 = order[0::2] // 3, order[1::2] // 3
    fn = face_normals(points, faces)
    folded = np.einsum("ij,ij->i", fn[f1], fn[f2]) < max_cos
    if not np.any(folded):
        return faces
    vn = normals[faces].sum(axis=1)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-300
    agree = np.einsum("ij,ij->i", fn, vn)
    a, b = f1[folded], f2[folded]
    drop = np.zeros(len(faces), dtype=bool)
    drop[np.where(agree[a] < agree[b], a, b)] = True
    return faces[~drop]


def close_small_holes(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int]:
    """Close boundary loops of three or four edges (a triangle the cocone test missed, or one
    dropped at an over-full edge) with one or two triangles, the quad split along its shorter
    diagonal.

    faces : (m, 3) int, consistently oriented. Returns (faces with the patches, holes closed).
    """
    if len(faces) == 0:
        return faces, 0
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    _, inverse, counts = edges_of(faces)
    border = directed[counts[inverse] == 1]
    if len(border) == 0:
        return faces, 0
    # Walk a boundary loop against the faces' direction: next[v] follows the border edge (w, v).
    start, end = border[:, 1], border[:, 0]
    out_degree = np.bincount(start, minlength=len(points))
    simple = out_degree[start] == 1
    nxt = np.full(len(points), -1, dtype=np.int64)
    nxt[start[simple]] = end[simple]
    a = start[simple]
    b = nxt[a]
    c = np.where(b >= 0, nxt[np.maximum(b, 0)], -1)
    d = np.where(c >= 0, nxt[np.maximum(c, 0)], -1)
    e = np.where(d >= 0, nxt[np.maximum(d, 0)], -1)
    tri = (c >= 0) & (d == a) & (a < b) & (a < c)
    quad = (d >= 0) & (e == a) & (a < b) & (a < c) & (a < d) & (c != a) & (b != d)
    patches = [np.stack([a[tri], b[tri], c[tri]], axis=1)]
    qa, qb, qc, qd = a[quad], b[quad], c[quad], d[quad]
    ac = np.linalg.norm(points[qa] - points[qc], axis=1) <= np.linalg.norm(points[qb] - points[qd], axis=1)
    patches.append(np.where(ac[:, None], np.stack([qa, qb, qc], 1), np.stack([qa, qb, qd], 1)))
    patches.append(np.where(ac[:, None], np.stack([qa, qc, qd], 1), np.stack([qb, qc, qd], 1)))
    added = np.concatenate(patches).astype(np.int64)
    return np.concatenate([faces, added]), int(tri.sum() + quad.sum())
