"""Topological and geometric checks of a triangle mesh: closed, manifold, oriented, intersecting."""

from __future__ import annotations

import numpy as np
import pymeshlab
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pipeline.mesh.manifold import edges_of


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) component label of each node of the graph with edges a-b."""
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def topology(faces: np.ndarray, n_vertices: int) -> dict:
    """Counts that decide whether a mesh is a closed, oriented 2-manifold.

    faces : (f, 3) int. Returns a dict: faces, vertices (used), edges, boundary_edges (one
    face), nonmanifold_edges (more than two), nonmanifold_vertices (whose faces form more than
    one fan), holes (boundary loops), components, euler (V - E + F), oriented (every shared
    edge traversed both ways), watertight (no boundary or non-manifold edge), manifold (no
    non-manifold edge or vertex).
    """
    faces = np.asarray(faces, dtype=np.int64)
    m = len(faces)
    if m == 0:
        return {
            "faces": 0,
            "vertices": 0,
            "edges": 0,
            "boundary_edges": 0,
            "nonmanifold_edges": 0,
            "nonmanifold_vertices": 0,
            "holes": 0,
            "components": 0,
            "euler": 0,
            "oriented": True,
            "watertight": False,
            "manifold": False,
        }
    unique, inverse, counts = edges_of(faces)
    used = np.unique(faces)
    slot_count = counts[inverse]
    start = faces.ravel()  # slot 3f+k starts at corner k
    # Pair the two slots of every edge with exactly two faces.
    pair = np.flatnonzero(slot_count == 2)
    order = pair[np.argsort(inverse[pair], kind="stable")]
    s1, s2 = order[0::2], order[1::2]
    oriented = bool(np.all(start[s1] != start[s2]))

    # Fans: corners (incidences) 3f+k are linked across every two-face edge, at both its ends.
    def corner(slot: np.ndarray, vertex: np.ndarray) -> np.ndarray:
        f, k = slot // 3, slot % 3
        return np.where(faces[f, k] == vertex, slot, 3 * f + (k + 1) % 3)

    links_a, links_b = [], []
    for end in (0, 1):
        x = unique[inverse[s1], end]
        links_a.append(corner(s1, x))
        links_b.append(corner(s2, x))
    fan = _components(3 * m, np.concatenate(links_a), np.concatenate(links_b))
    fans = np.unique(start * (3 * m) + fan)  # distinct (vertex, fan) pairs
    per_vertex = np.bincount(fans // (3 * m))
    nonmanifold_vertices = int(np.sum(per_vertex > 1))

    border = unique[counts == 1]
    holes = 0
    if len(border):
        ids, flat = np.unique(border, return_inverse=True)
        flat = flat.reshape(-1, 2)
        holes = int(len(np.unique(_components(len(ids), flat[:, 0], flat[:, 1]))))
    # Faces are connected through shared edges: link each face's three slots, and every slot
    # to the first slot of its edge.
    tri = np.arange(0, 3 * m, 3)
    first_slot = np.full(len(unique), -1, dtype=np.int64)
    first_slot[inverse[::-1]] = np.arange(3 * m)[::-1]
    comp = _components(
        3 * m, np.concatenate([tri, tri, np.arange(3 * m)]), np.concatenate([tri + 1, tri + 2, first_slot[inverse]])
    )
    result = {
        "faces": int(m),
        "vertices": int(len(used)),
        "edges": int(len(unique)),
        "boundary_edges": int(np.sum(counts == 1)),
        "nonmanifold_edges": int(np.sum(counts > 2)),
        "nonmanifold_vertices": nonmanifold_vertices,
        "holes": holes,
        "components": int(len(np.unique(comp))),
        "euler": int(len(used) - len(unique) + m),
        "oriented": oriented,
    }
    result["watertight"] = result["boundary_edges"] == 0 and result["nonmanifold_edges"] == 0
    result["manifold"] = result["nonmanifold_edges"] == 0 and nonmanifold_vertices == 0
    return result


def self_intersections(vertices: np.ndarray, faces: np.ndarray) -> int:
    """Number of faces that intersect another face of the same mesh (pymeshlab's test)."""
    if len(faces) == 0:
        return 0
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.ascontiguousarray(vertices, dtype=np.float64),
            face_matrix=np.ascontiguousarray(faces, dtype=np.int32),
        )
    )
    ms.compute_selection_by_self_intersections_per_face()
    return int(ms.current_mesh().selected_face_number())
