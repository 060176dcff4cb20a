"""Speed of the render stage on a 1 M-face mesh and a 1 M-point cloud (``python -m bench.render``).

The bust of the virtual rig at 0.43 mm spacing (1.04 M faces) and 1 M points sampled on
it (with the faces' normals) are drawn with the default parameters (800 × 600, three
modes × six viewpoints and the contact sheet). Prints one table: the time to prepare each
mode's scene, the time per picture, and the whole run; and the peak memory. Wall-clock
and CPU seconds (every thread of the process) are both shown: on a shared machine the
wall clock mostly measures the other processes.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import trimesh

from bench.results import Results
from bench.run import table
from capture.sim.bust import make_bust_mesh
from pipeline.render.params import RenderParams
from pipeline.render.previews import Cloud, Mesh, render_previews
from pipeline.render.sheet import encode_png
from pipeline.stages import peak_rss_mb


def inputs(spacing_mm: float, n_points: int) -> tuple[Mesh, Cloud]:
    bust = make_bust_mesh(spacing_mm)
    points, face = trimesh.sample.sample_surface(bust, n_points, seed=0)
    normals = np.asarray(bust.face_normals)[face]
    mesh = Mesh(np.asarray(bust.vertices), np.asarray(bust.faces, dtype=np.int64))
    return mesh, Cloud(np.asarray(points), normals, None, "sampled")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacing", type=float, default=0.43, help="mesh spacing of the bust, mm (0.43: 1.04 M faces)")
    parser.add_argument("--points", type=int, default=1_000_000, help="points sampled on the bust")
    args = parser.parse_args()
    mesh, cloud = inputs(args.spacing, args.points)
    params = RenderParams()
    start, cpu = time.perf_counter(), time.process_time()
    result = render_previews(params, mesh, cloud, title="bench")
    for image in [*result.pictures.values(), result.sheet]:
        encode_png(image)
    total, total_cpu = time.perf_counter() - start, time.process_time() - cpu
    wall, cpu_s = result.stats["seconds"], result.stats["cpu_seconds"]
    n = len(params.views)
    rows = [
        ["prepare (BVH, wireframe thinning, point spacing)", f"{wall['prepare']:.2f}", f"{cpu_s['prepare']:.2f}", ""]
    ]
    for mode in params.modes:
        rows.append([mode, f"{wall[mode]:.2f}", f"{cpu_s[mode]:.2f}", f"{wall[mode] / n:.2f} / {cpu_s[mode] / n:.2f}"])
    rows += [
        ["contact sheet", f"{wall['sheet']:.2f}", f"{cpu_s['sheet']:.2f}", ""],
        [
            f"all: {len(result.pictures)} pictures + sheet, PNG encoding included",
            f"{total:.2f}",
            f"{total_cpu:.2f}",
            "",
        ],
    ]
    results = Results("render", "make bench-stages")
    peak = peak_rss_mb()
    table(
        f"render: {len(mesh.faces)} faces, {len(cloud.points)} points, {params.width}x{params.height}, "
        f"{n} viewpoints (peak memory {peak:.0f} MB)",
        ["what", "wall s", "CPU s", "per picture, wall / CPU"],
        rows,
        results,
    )
    for key, value in (
        ("total_s", total),
        ("total_cpu_s", total_cpu),
        ("pictures", len(result.pictures)),
        ("faces", len(mesh.faces)),
        ("points", len(cloud.points)),
        ("peak_mb", peak),
    ):
        results.figure(key, value)
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
