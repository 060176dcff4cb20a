"""Our pairwise ICP against Open3D's point-to-plane ``registration_icp``, side by side.

``python -m bench.register_vs_open3d [SESSION] [--views 0 1] [--distance 1.0] [--repeat 3]``

Two neighbouring full-resolution views of the 8-view benchmark session (default
``build/bench/full-8v``, its truth beside it): their clouds (camera frames, every point
kept, ~240 k each; normals from the cloud stage), starting from the turntable poses at the
reported angles as the register stage computes them. View A stays put, view B is refined
(six degrees of freedom) by

- **ours**: :func:`pipeline.register.run_icp` with a :class:`~pipeline.register.FreeModel`,
  one level at the given correspondence distance (the register stage's robust weights,
  normal test, rim rejection and sample sizes; the kd-trees built inside the timing);
- **Open3D**: ``registration_icp`` with ``TransformationEstimationPointToPlane`` at the same
  distance, the target's normals set from our cloud, every source point used.

Each is run with 1, 2, 3, … iterations; every result is scored by one evaluator — every
point of B placed in A's frame, its nearest point of A within the distance, the RMS of
the point-to-plane residuals (A's normals) — and against the true relative pose (rotation
angle, RMS displacement of B's points). The table gives, for each method, the fewest
iterations (and their time, best of ``--repeat``) that reach the *common* residual: the
larger of the two methods' converged residuals (+0.1 %), so both are timed to the same fit.

Open3D is a benchmark-only extra (``pip install .[bench]``), never a dependency of p3d.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bench.results import Results, Target
from capture.sim.truth import load_truth
from pipeline.formats.ply import read_ply
from pipeline.register import FreeModel, RegisterParams, Scan, initial_poses, run_icp
from pipeline.register.rigid import displacement_rms, invert, rotation_angle_deg
from pipeline.session import Session

ROOT = Path(__file__).resolve().parent.parent


def load(session: Path, view: int) -> tuple[np.ndarray, np.ndarray]:
    c = read_ply(session / "work" / "cloud" / f"view-{view:03d}.ply")
    n = c["normals"].astype(np.float64)
    return c["points"], n / np.linalg.norm(n, axis=1, keepdims=True)


class Evaluator:
    """The one residual both methods are scored by (point-to-plane, B onto A, within ``distance``)."""

    def __init__(self, a_points: np.ndarray, a_normals: np.ndarray, b_points: np.ndarray, distance: float):
        self.tree = cKDTree(a_points)
        self.a_normals, self.b, self.distance = a_normals, b_points, distance

    def __call__(self, rel: np.ndarray) -> tuple[float, float]:
        """(RMS point-to-plane residual in µm, share of B matched) for B's pose ``rel`` in A's frame."""
        p = self.b @ rel[:3, :3].T + rel[:3, 3]
        d, i = self.tree.query(p, k=1, distance_upper_bound=self.distance, workers=-1)
        ok = np.isfinite(d)
        r = np.einsum("ij,ij->i", p[ok] - self.tree.data[i[ok]], self.a_normals[i[ok]])
        return float(np.sqrt(np.mean(r * r)) * 1e3), float(ok.mean())


def ours(
    a, b, start_a: np.ndarray, start_b: np.ndarray, distance: float, iterations: int, params: RegisterParams
) -> tuple[np.ndarray, float, int]:
    """Our ICP: relative pose (4, 4) B → A, seconds (trees and sampling included), steps run."""
    t = time.perf_counter()
    scans = [Scan.build(a[0], a[1]), Scan.build(b[0], b[1])]
    rng = np.random.default_rng(params.seed)
    samples = [s.sample(params.sample_points, rng) for s in scans]
    model = FreeModel(np.stack([start_a, start_b]), solve=[1])
    steps = run_icp(
        scans,
        samples,
        model,
        [(0, 1)],
        [distance],
        params.model_copy(update={"iterations": iterations, "tolerance_mm": 1e-9}),
    )
    seconds = time.perf_counter() - t
    poses = model.poses()
    return invert(poses[0]) @ poses[1], seconds, steps


def open3d_icp(a, b, start_rel: np.ndarray, distance: float, iterations: int) -> tuple[np.ndarray, float]:
    """Open3D's point-to-plane ICP: relative pose B → A and seconds (its own kd-tree included)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a[0]))
    target.normals = o3d.utility.Vector3dVector(a[1])
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(b[0]))
    t = time.perf_counter()
    result = reg.registration_icp(
        source,
        target,
        distance,
        start_rel,
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(relative_fitness=0.0, relative_rmse=0.0, max_iteration=iterations),
    )
    return np.asarray(result.transformation), time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session", nargs="?", type=Path, default=ROOT / "build" / "bench" / "full-8v")
    ap.add_argument("--views", type=int, nargs=2, default=[0, 1])
    ap.add_argument("--distance", type=float, default=1.0, help="max correspondence distance, mm")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--max-iterations", type=int, default=12)
    args = ap.parse_args()

    session, (va, vb), d = args.session, args.views, args.distance
    s = Session(session)
    tt = s.calibration.turntable
    assert tt is not None  # the virtual rig's calibration always has its turntable
    reported = np.array([s.view_manifest(v).angle_deg for v in (va, vb)])
    truth = load_truth(session)
    start = initial_poses(tt.origin_array, tt.axis_array, reported)
    true = initial_poses(tt.origin_array, tt.axis_array, np.array([truth.true_angles_deg[v] for v in (va, vb)]))
    true_rel, start_rel = invert(true[0]) @ true[1], invert(start[0]) @ start[1]
    a, b = load(session, va), load(session, vb)
    evaluate = Evaluator(a[0], a[1], b[0], d)
    params = RegisterParams()

    def score(rel):
        rms, share = evaluate(rel)
        return rms, share, rotation_angle_deg(rel[:3, :3] @ true_rel[:3, :3].T), displacement_rms(rel, true_rel, b[0])

    runs: dict[str, list] = {"ours": [], "open3d": []}
    for k in range(1, args.max_iterations + 1):
        best = {"ours": np.inf, "open3d": np.inf}
        for _ in range(args.repeat):
            rel, sec, steps = ours(a, b, start[0], start[1], d, k, params)
            best["ours"] = min(best["ours"], sec)
            rel_o, sec_o = open3d_icp(a, b, start_rel, d, k)
            best["open3d"] = min(best["open3d"], sec_o)
        runs["ours"].append((k, best["ours"], *score(rel)))
        runs["open3d"].append((k, best["open3d"], *score(rel_o)))
    start_score = score(start_rel)
    common = max(runs["ours"][-1][2], runs["open3d"][-1][2]) * 1.001

    print(
        f"\nViews {va:03d} and {vb:03d} of {session.name}: {len(a[0]):,} and {len(b[0]):,} points, "
        f"max correspondence distance {d} mm; start (reported angles): residual {start_score[0]:.1f} µm, "
        f"{start_score[2]:.3f}° / {start_score[3] * 1e3:.0f} µm from the truth"
    )
    print(
        f"Common residual: {common:.2f} µm (the larger converged residual + 0.1 %); "
        f"times best of {args.repeat}, this machine (2 shared cores: noisy)"
    )
    header = f"{'method':8} {'iterations':>10} {'time s':>7} {'RMS µm':>7} {'matched':>7} {'rot err °':>9} {'trans err µm':>12}"
    print(header)
    print("-" * len(header))
    results = Results("register_vs_open3d", "make bench-stages", [Target("ours_over_open3d", "<=", 1.0)])
    for name, rows in runs.items():
        reached = next((r for r in rows if r[2] <= common), rows[-1])
        k, sec, rms, share, rot, trans = reached
        print(f"{name:8} {k:>10} {sec:7.3f} {rms:7.2f} {share:7.1%} {rot:9.4f} {trans * 1e3:12.1f}")
        for key, value in (
            ("s", sec),
            ("iterations", k),
            ("rms_um", rms),
            ("rotation_deg", rot),
            ("translation_um", trans * 1e3),
        ):
            results.figure(f"{name}_{key}", value)
    results.figure("ours_over_open3d", results.figures["ours_s"] / results.figures["open3d_s"])
    print("\nEvery iteration count (time s / RMS µm / rotation error ° / translation error µm):")
    for name, rows in runs.items():
        print(
            f"  {name}: "
            + "; ".join(f"{k}: {sec:.2f}/{rms:.2f}/{rot:.4f}/{trans * 1e3:.1f}" for k, sec, rms, _, rot, trans in rows)
        )
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
