"""The mesh stage's finishing controls, each measured on the virtual rig: ``python -m bench.mesh_finish``.

``[--session sessions/sample-bust] [--work build/bench/finish]``

The session is run through simplify (a copy under ``--work``), meshed once with the defaults
(screened Poisson), then each finishing step is applied on its own and all together to
``mesh.ply`` and ``trimmed.ply``. Per variant: faces, boundary edges (0 = closed), connected
pieces, the distance of the vertices to the true bust (median / RMS / 99th percentile, µm),
and the time. No targets: the table says what each control does, so the defaults stay off.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.run import table


def pieces(faces: np.ndarray, n_vertices: int) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    used = np.unique(faces)
    _, labels = connected_components(g, directed=False)
    return len(np.unique(labels[used]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path, default=Path("sessions/sample-bust"))
    ap.add_argument("--work", type=Path, default=Path("build/bench/finish"))
    args = ap.parse_args(argv)

    from capture.sim.truth import load_truth, truth_dir
    from pipeline import actions
    from pipeline.formats.ply import read_ply
    from pipeline.mesh.finish import _boundary_loops, finish
    from pipeline.mesh.params import MeshParams
    from pipeline.mesh.reconstruct import reconstruct
    from pipeline.metrics import SurfaceDistance

    work = args.work / args.session.name
    if not (work / "work" / "simplify" / "simplified.ply").is_file():
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(truth_dir(work), ignore_errors=True)
        shutil.copytree(args.session, work, ignore=shutil.ignore_patterns("work", "exports"))
        shutil.copytree(truth_dir(args.session), truth_dir(work))
        actions.run(work, ["decode", "cloud", "register", "fuse", "simplify"])
    cloud = read_ply(work / "work" / "simplify" / "simplified.ply")
    base = MeshParams()
    t = time.perf_counter()
    result = reconstruct(cloud["points"], cloud["normals"], cloud.get("grey"), base)
    t_mesh = time.perf_counter() - t
    truth = load_truth(work).mesh()
    distance = SurfaceDistance(truth.vertices, truth.faces)
    variants: list[tuple[str, dict[str, Any]]] = [
        ("defaults (none)", {}),
        ("remove_pieces_mm=5", {"remove_pieces_mm": 5.0}),
        ("fill_holes_mm=3", {"fill_holes_mm": 3.0}),
        ("taubin_steps=10", {"taubin_steps": 10}),
        ("target_faces=50000", {"target_faces": 50_000}),
        ("all four", {"remove_pieces_mm": 5.0, "fill_holes_mm": 3.0, "taubin_steps": 10, "target_faces": 50_000}),
    ]
    rows = []
    for which in ("trimmed", "mesh"):
        surface = getattr(result, which)
        for label, over in variants:
            t = time.perf_counter()
            s = surface if not over else finish(surface, base.model_copy(update=over))[0]
            seconds = time.perf_counter() - t
            d = distance(s.vertices)[0] * 1e3
            rows.append(
                [
                    f"{which}.ply",
                    label,
                    f"{len(s.faces):,}",
                    f"{_boundary_loops(s.faces):,}",
                    str(pieces(s.faces, len(s.vertices))),
                    f"{np.median(d):.1f}",
                    f"{np.sqrt(np.mean(d**2)):.1f}",
                    f"{np.percentile(d, 99):.1f}",
                    f"{seconds:.2f}",
                ]
            )
    table(
        f"Mesh finishing on {args.session.name} ({len(cloud['points']):,} simplified points; Poisson "
        f"{t_mesh:.1f} s): each control alone and all together",
        ["surface", "finishing", "faces", "boundary edges", "pieces", "median µm", "RMS µm", "99 % µm", "s"],
        rows,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
