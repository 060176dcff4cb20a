"""Every mesh method on the full-resolution benchmark session at 200k points, against the truth.

    python -m bench.mesh [--session build/bench/full-8v] [--points 200000] [--methods ...]

The benchmark session's fused cloud is simplified (PCA clusters) to about ``--points``
points in a scratch copy (the session itself is only read), then each method runs as
``p3d mesh`` in its own process, so its wall time, CPU time and peak memory are its own.
Each mesh is compared with the true bust (``pipeline.mesh.measure``): mesh-to-truth and
seen-truth-to-mesh distances, and the share of the seen true surface within 0.1 mm.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from bench.results import Results, Target
from bench.run import table
from capture.sim.truth import load_truth, truth_dir
from pipeline import actions
from pipeline.formats.ply import read_ply, read_ply_header
from pipeline.mesh.measure import compare, seen_truth
from pipeline.metrics import SurfaceDistance

ROOT = Path(__file__).resolve().parent.parent
METHODS = ("poisson", "cocone", "crust", "ball_pivoting")


def scratch_copy(session: Path, dst: Path) -> Path:
    """session.json, calibration.json and work/fuse of ``session``; views/ as a link to its own
    (the pipeline only reads captured data, and checks that every image is there)."""
    dst.mkdir(parents=True)
    for name in ("session.json", "calibration.json"):
        shutil.copy2(session / name, dst / name)
    (dst / "views").symlink_to((session / "views").resolve(), target_is_directory=True)
    shutil.copytree(session / "work" / "fuse", dst / "work" / "fuse")
    return dst


def run_method(session: Path, method: str, sets: list[str]) -> dict:
    """``p3d mesh`` in a child process; the stamp's metrics plus wall, CPU and peak memory."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    args = [str(ROOT / ".venv" / "bin" / "p3d"), "mesh", str(session), "--force", "--set", f"mesh.method={method}"]
    for s in sets:
        args += ["--set", s]
    subprocess.run(args, check=True, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    stamp = json.loads((session / "work" / "mesh" / "stage.stamp.json").read_text())
    return {
        "wall_s": wall,
        "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
        "stage_s": stamp["seconds"],
        "peak_mb": stamp["peak_rss_mb"],
        "metrics": stamp["metrics"],
    }


def row(
    name: str,
    mesh_path: Path,
    run: dict,
    quality: dict,
    truth: SurfaceDistance,
    seen: np.ndarray,
    measured: dict | None = None,
) -> list[str]:
    """The table's cells of one mesh; ``measured`` (when given) receives the comparison's figures."""
    mesh = read_ply(mesh_path)
    r = compare(mesh["points"], mesh["faces"], truth, seen)
    if measured is not None:
        measured.update(r)
    yes = {True: "yes", False: "no"}
    return [
        name,
        f"{len(mesh['points']):,}",
        f"{len(mesh['faces']):,}",
        f"{r['mesh_rms_um']:.1f}",
        f"{r['mesh_p95_um']:.1f}",
        f"{r['truth_rms_um']:.1f}",
        f"{r['truth_p95_um']:.1f}",
        f"{100 * r['covered']:.2f}",
        yes[quality["watertight"]],
        yes[quality["manifold"]],
        str(quality.get("holes", "")),
        str(quality.get("self_intersecting_faces", "")),
        f"{run['stage_s']:.1f}",
        f"{run['cpu_s']:.1f}",
        f"{run['peak_mb']:.0f}",
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--session",
        type=Path,
        default=ROOT / "build" / "bench" / "full-8v",
        help="A full-resolution virtual session run through fuse, with its truth beside it.",
    )
    parser.add_argument("--points", type=int, default=200_000, help="Points to simplify the fused cloud to.")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, help="Methods to run.")
    parser.add_argument(
        "--set", dest="sets", action="append", default=[], help="Extra mesh.* settings for every method (repeatable)."
    )
    parser.add_argument("--keep", action="store_true", help="Keep the scratch session and print its path.")
    args = parser.parse_args()

    scratch = Path(tempfile.mkdtemp(prefix="p3d-bench-mesh-"))
    try:
        session = scratch_copy(args.session, scratch / "s")
        fused = read_ply_header(session / "work" / "fuse" / "fused.ply").elements[0].count
        actions.run(session, ["simplify"], sets=[f"simplify.target_ratio={min(1.0, args.points / fused):.6f}"])
        points = read_ply_header(session / "work" / "simplify" / "simplified.ply").elements[0].count
        print(f"simplified {fused:,} fused points to {points:,}")

        truth = load_truth(args.session)
        true_mesh = trimesh.load_mesh(truth_dir(args.session) / "object.ply", process=False)
        surface = SurfaceDistance(true_mesh.vertices, true_mesh.faces)
        seen = seen_truth(np.asarray(true_mesh.vertices), [v.points for v in truth.views if v is not None])
        print(f"seen true surface: {len(seen):,} of {len(true_mesh.vertices):,} true vertices")

        results = Results(
            "mesh",
            "make bench-stages",
            [
                Target("trimmed_rms_um", "<=", 40.0),
                Target("covered_pct", ">=", 98.0),
                Target("stage_s", "<=", 30.0),
                Target("closed", ">=", 1),
            ],
        )
        results.figure("points_k", points / 1000)
        rows = []
        for method in args.methods:
            run = run_method(session, method, args.sets)
            m = run["metrics"]
            print(f"{method}: {run['wall_s']:.1f} s wall, {json.dumps(m['seconds'])}", flush=True)
            rows.append(
                row(
                    method + (" (mesh.ply)" if method == "poisson" else ""),
                    session / "work" / "mesh" / "mesh.ply",
                    run,
                    m,
                    surface,
                    seen,
                )
            )
            if method == "poisson":
                t = m["trimmed"]
                trimmed: dict = {}
                rows.append(
                    row(
                        f"poisson trimmed ({m['trim_limit_mm']:.2f} mm)",
                        session / "work" / "mesh" / "trimmed.ply",
                        run,
                        {**t, "watertight": t["boundary_edges"] == 0},
                        surface,
                        seen,
                        trimmed,
                    )
                )
                # The README's row: the default method, its trimmed surface and its closed mesh.ply.
                closed = bool(m["watertight"] and m["manifold"] and not m.get("self_intersecting_faces"))
                results.figure("trimmed_rms_um", trimmed["mesh_rms_um"])
                results.figure("covered_pct", 100 * trimmed["covered"])
                results.figure("closed", int(closed))
                results.figure(
                    "checks",
                    "watertight, manifold, no self-intersections"
                    if closed
                    else f"watertight {m['watertight']}, manifold {m['manifold']}, "
                    f"{m.get('self_intersecting_faces')} self-intersecting faces",
                )
                results.figure("stage_s", run["stage_s"])
                results.figure("peak_mb", run["peak_mb"])
        rows.append(["target (default)", "", "", "≤ 40", "", "", "", "≥ 98", "yes", "yes", "", "", "≤ 30", "", ""])
        table(
            f"Mesh methods at {points:,} points (virtual rig 2048x1536, 8 views; distances to the true bust)",
            [
                "method",
                "vertices",
                "faces",
                "mesh→truth RMS µm",
                "p95 µm",
                "truth→mesh RMS µm",
                "p95 µm",
                "covered %",
                "watertight",
                "manifold",
                "holes",
                "self-int. faces",
                "stage s",
                "CPU s",
                "peak MB",
            ],
            rows,
            results,
        )
        print(
            "covered %: share of the seen true surface (true vertices within 0.3 mm of a view's truth "
            "samples) within 0.1 mm of the mesh; stage s: the stage's own wall time, CPU s: the child "
            "process's user + system time."
        )
    finally:
        if args.keep:
            print(f"scratch session: {scratch / 's'}")
        else:
            shutil.rmtree(scratch, ignore_errors=True)
    return results.finish()


if __name__ == "__main__":
    main()
