"""PCA simplification against the voxel grid at the same point count: detail kept in the curved regions.

``python -m bench.simplify_detail [SESSION] [--fused PLY] [--ratios 0.1 0.25 0.5] [--seeds 3]``

SESSION (default ``build/bench/full-8v``, its truth beside it) gives the true bust; the cloud is
its ``work/fuse/fused.ply`` unless ``--fused`` names another (read only). For each ratio, PCA
(``SimplifyParams``' defaults, as ``simplify_cloud`` runs it) runs with ``--seeds`` seed orders
and the voxel grid with as many grid offsets, matched to PCA's count; the table gives the mean and, as the measure's noise, the
spread (standard deviation) over them, of ``pipeline.simplify.detail_report``: RMS distance to
the true surface overall and in the curved regions (top 10 % of the true surface variation),
share of the points there, mean gap from a (curved) true vertex to the nearest point. Also CPU
seconds of one PCA simplification (``time.process_time``, all threads).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from bench.results import Results
from capture.sim.truth import load_truth
from pipeline.formats.ply import read_ply
from pipeline.metrics import SurfaceDistance
from pipeline.simplify import SimplifyParams, curved_regions, detail_report, pca_for_target, summarise, voxel_size_for

ROOT = Path(__file__).resolve().parent.parent
KEYS = ("rms_um", "rms_curved_um", "curved_share", "gap_um", "gap_curved_um")


def voxel_labels_shifted(points: np.ndarray, size: float, offset: np.ndarray) -> np.ndarray:
    """(n,) labels of a voxel grid of side ``size`` shifted by ``offset`` (3,) mm."""
    cell = np.floor((points - points.min(axis=0) + offset) / size).astype(np.int64)
    return np.unique((cell[:, 0] << 42) | (cell[:, 1] << 21) | cell[:, 2], return_inverse=True)[1].reshape(-1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session", nargs="?", type=Path, default=ROOT / "build" / "bench" / "full-8v")
    ap.add_argument("--fused", type=Path, default=None)
    ap.add_argument("--ratios", type=float, nargs="+", default=[0.1, 0.25, 0.5])
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    results = Results("simplify_detail", "python -m bench.simplify_detail")
    cloud = read_ply(args.fused or args.session / "work" / "fuse" / "fused.ply")
    points, normals = cloud["points"], cloud["normals"]
    mesh = load_truth(args.session).mesh()
    surface = SurfaceDistance(mesh.vertices, mesh.faces)
    regions = curved_regions(np.asarray(mesh.vertices), points)
    params = SimplifyParams()
    base = detail_report(points, surface, regions)
    print(f"{len(points):,} points in: RMS {base['rms_um']:.1f} µm, in curved regions {base['rms_curved_um']:.1f} µm")
    print(
        f"{'kept':>5} {'method':7} {'points':>8} {'RMS µm':>13} {'RMS curved µm':>14} {'share curved':>13} "
        f"{'gap µm':>12} {'gap curved µm':>14} {'CPU s':>6}"
    )
    for ratio in args.ratios:
        target = int(round(ratio * len(points)))
        rows: dict[str, list] = {"PCA": [], "voxel": []}
        counts: dict[str, list] = {"PCA": [], "voxel": []}
        cpu: list[float] = []
        for seed in range(args.seeds):
            t = time.process_time()
            found = pca_for_target(
                points,
                target,
                params.cluster_spread,
                params.tolerance,
                params.max_evaluations,
                measure_points=params.measure_points,
                seed=seed,
            )
            pca = summarise(points, normals, None, found.labels, lift=params.lift).points
            cpu.append(time.process_time() - t)
            size, _ = voxel_size_for(points, len(pca))
            offset = np.random.default_rng(seed).uniform(0, size, 3) if seed else np.zeros(3)
            voxel = summarise(points, normals, None, voxel_labels_shifted(points, size, offset)).points
            for name, p in (("PCA", pca), ("voxel", voxel)):
                r = detail_report(p, surface, regions)
                rows[name].append([r[k] for k in KEYS])
                counts[name].append(len(p))
        for name, values in rows.items():
            v = np.array(values)
            m, s = v.mean(axis=0), v.std(axis=0, ddof=1) if len(v) > 1 else np.zeros(v.shape[1])
            # The README's: the curved regions' RMS and gap, means over the seeds.
            results.figure(f"{name.lower()}_rms_um_{round(100 * ratio)}", m[1])
            results.figure(f"{name.lower()}_gap_um_{round(100 * ratio)}", m[4])
            cells = [
                f"{m[0]:6.2f} ± {s[0]:4.2f}",
                f"{m[1]:6.2f} ± {s[1]:4.2f}",
                f"{m[2]:6.1%} ± {s[2]:4.1%}",
                f"{m[3]:6.0f} ± {s[3]:3.0f}",
                f"{m[4]:6.0f} ± {s[4]:3.0f}",
            ]
            print(
                f"{ratio:5.0%} {name:7} {int(np.mean(counts[name])):8,} {cells[0]:>13} {cells[1]:>14} "
                f"{cells[2]:>13} {cells[3]:>12} {cells[4]:>14} " + (f"{min(cpu):6.2f}" if name == "PCA" else ""),
                flush=True,
            )
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
