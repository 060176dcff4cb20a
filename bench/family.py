"""``make bench-family``: the pipeline's defaults scored on a family of virtual rigs.

    python -m bench.family [--width 2048] [--views 8] [--configs NAME ...] [--held-out]
                           [--stages decode|register|fuse|mesh] [--json PATH]

Each configuration (:data:`CONFIGS`) is one rig of the family: geometry (triangulation angle,
projector side, tilt), optics (camera and projector distortion, projector defocus and how fast
it grows with depth, camera PSF), sensor (signal level, shot and read noise, 8-bit) and object
(bust or vase, height, albedo and texture), each with its own fixed seed. Every one is
rendered once (cached under ``build/family/``, keyed by its parameters), run through the
pipeline with its defaults (no profile, no ``--set``), and scored against its truth:

- one view (true pose, so decode + cloud alone), the worst view of the session: median and
  RMS distance to the true surface, the share beyond 0.5 mm, and completeness over the
  ``completeness_line_bound`` (what finding every line exactly would give);
- registration (≥ 3 views), worst view: rotation (°) and displacement (µm) from the truth;
- the fused cloud's RMS distance to the truth;
- the default mesh: RMS to the truth where backed by data (area samples within 0.5 mm of a
  fused point) and the share of the seen true surface within 0.1 mm of it.

:data:`HELD_OUT` is kept out of all tuning: it runs only with ``--held-out`` (or ``--all``)
and is reported on its own line. The table prints each figure with its target and the
worst over the configurations; the exit status is 1 when a target is missed.
Full resolution is 2048 × 1536 with 8 views (about 4 minutes of rendering a configuration
on 2 cores); ``--width 512 --views 2`` is a quick look.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.accuracy import cloud_accuracy

ROOT = Path(__file__).resolve().parent.parent
FAMILY_DIR = ROOT / "build" / "family"


@dataclass(frozen=True)
class RigConfig:
    """One rig of the family: a name, what it stands for, and its SimRigParams fields."""

    name: str
    note: str
    params: dict = field(default_factory=dict)


#: The family used to choose defaults. Seeds are fixed so runs compare.
CONFIGS: tuple[RigConfig, ...] = (
    RigConfig("bust-2010", "the project's own rig (the 2010 device): 20°, right, 12° tilt", {"seed": 2010}),
    RigConfig(
        "vase-left-steep",
        "vase 200 mm, projector left, 25°, 22° tilt, strong barrel, textured mid-grey",
        {
            "object": "vase",
            "object_height_mm": 200.0,
            "projector_side": "left",
            "triangulation_angle_deg": 25.0,
            "camera_tilt_deg": 22.0,
            "camera_k1": -0.25,
            "camera_k2": 0.1,
            "projector_k1": 0.12,
            "projector_k2": 0.0,
            "projector_blur_sigma_px": 0.6,
            "projector_defocus_px_per_mm": 0.018,
            "camera_psf_sigma_px": 0.8,
            "exposure": 0.8,
            "albedo_mean": 0.45,
            "albedo_amplitude": 0.2,
            "albedo_texture": 0.2,
            "seed": 101,
        },
    ),
    RigConfig(
        "bust-narrow-dark",
        "bust 110 mm, 12° (narrow), 10° tilt, pincushion, sharp, dark paint",
        {
            "object_height_mm": 110.0,
            "triangulation_angle_deg": 12.0,
            "camera_tilt_deg": 10.0,
            "camera_k1": 0.15,
            "camera_k2": -0.05,
            "projector_k1": -0.2,
            "projector_k2": 0.05,
            "projector_blur_sigma_px": 0.35,
            "projector_defocus_px_per_mm": 0.005,
            "camera_psf_sigma_px": 0.5,
            "albedo_mean": 0.2,
            "albedo_amplitude": 0.1,
            "exposure": 1.1,
            "read_noise_e": 12.0,
            "seed": 102,
        },
    ),
    RigConfig(
        "vase-wide-bright",
        "vase 250 mm, 30° (wide), 30° tilt, k1 -0.3 / +0.3, blurred, bright textured",
        {
            "object": "vase",
            "object_height_mm": 250.0,
            "triangulation_angle_deg": 30.0,
            "camera_tilt_deg": 30.0,
            "camera_k1": -0.3,
            "camera_k2": 0.12,
            "projector_k1": 0.3,
            "projector_k2": -0.1,
            "projector_blur_sigma_px": 1.0,
            "projector_defocus_px_per_mm": 0.01,
            "camera_psf_sigma_px": 1.0,
            "albedo_mean": 0.85,
            "albedo_amplitude": 0.1,
            "albedo_texture": 0.3,
            "exposure": 1.2,
            "seed": 103,
        },
    ),
    RigConfig(
        "bust-defocused-low",
        "bust 180 mm, projector left, 18°, σ 1.1 px at focus to 1.5 at the ends, low signal",
        {
            "object_height_mm": 180.0,
            "projector_side": "left",
            "triangulation_angle_deg": 18.0,
            "camera_tilt_deg": 18.0,
            "camera_k1": -0.2,
            "camera_k2": 0.05,
            "projector_blur_sigma_px": 1.1,
            "projector_defocus_px_per_mm": 0.01,
            "camera_psf_sigma_px": 0.7,
            "albedo_texture": 0.4,
            "exposure": 0.5,
            "full_well_e": 6000.0,
            "seed": 104,
        },
    ),
    RigConfig(
        "vase-small-noisy",
        "vase 120 mm, left, 22°, 14° tilt, k1 +0.3 / -0.3, depth-varying defocus, dim",
        {
            "object": "vase",
            "object_height_mm": 120.0,
            "projector_side": "left",
            "triangulation_angle_deg": 22.0,
            "camera_tilt_deg": 14.0,
            "camera_k1": 0.3,
            "camera_k2": -0.1,
            "projector_k1": -0.3,
            "projector_k2": 0.1,
            "projector_blur_sigma_px": 0.5,
            "projector_defocus_px_per_mm": 0.02,
            "camera_psf_sigma_px": 0.6,
            "albedo_mean": 0.3,
            "albedo_amplitude": 0.15,
            "albedo_texture": 0.15,
            "exposure": 0.4,
            "read_noise_e": 15.0,
            "seed": 105,
        },
    ),
)

#: Never looked at while choosing parameters: run only with --held-out, reported on its own line.
HELD_OUT = RigConfig(
    "held-out-bust",
    "bust 230 mm, left, 27°, 26° tilt, mixed optics (held out of tuning)",
    {
        "object_height_mm": 230.0,
        "projector_side": "left",
        "triangulation_angle_deg": 27.0,
        "camera_tilt_deg": 26.0,
        "camera_k1": -0.18,
        "camera_k2": 0.05,
        "projector_k1": 0.2,
        "projector_k2": -0.05,
        "projector_blur_sigma_px": 0.8,
        "projector_defocus_px_per_mm": 0.015,
        "camera_psf_sigma_px": 0.9,
        "albedo_mean": 0.5,
        "albedo_amplitude": 0.25,
        "albedo_texture": 0.25,
        "exposure": 0.8,
        "seed": 99,
    },
)

#: figure → (target, "max" or "min": which way the figure must stay).
TARGETS = {
    "median_um": (12.0, "max"),
    "rms_um": (25.0, "max"),
    "beyond_pct": (0.05, "max"),
    "completeness_of_bound_pct": (98.0, "min"),
    "reg_rotation_deg": (0.01, "max"),
    "reg_translation_um": (10.0, "max"),
    "fused_rms_um": (15.0, "max"),
    "mesh_rms_um": (30.0, "max"),
    "mesh_covered_pct": (99.0, "min"),
}


def sim_params(config: RigConfig, width: int, views: int, **extra):
    """The SimRigParams of ``config`` at camera ``width`` (4:3) with ``views`` views."""
    from capture.sim.params import SimRigParams

    return SimRigParams(
        **{**config.params, "camera_width": width, "camera_height": width * 3 // 4, "views": views, **extra}
    )


def session_path(config: RigConfig, params) -> Path:
    """Where a configuration's session is cached: its name, size and a digest of its params."""
    digest = hashlib.sha256(json.dumps(params.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()[:10]
    return FAMILY_DIR / f"{config.name}-{params.camera_width}-{params.views}v-{digest}"


def render(config: RigConfig, params) -> Path:
    """The configuration's session, rendered on first use (with its truth beside it)."""
    from capture.sim.capture import capture_sim_session
    from capture.sim.truth import truth_dir

    session = session_path(config, params)
    if (truth_dir(session) / "truth.json").is_file() and (session / "views" / f"{params.views - 1:03d}").is_dir():
        return session
    for p in (session, truth_dir(session)):
        shutil.rmtree(p, ignore_errors=True)
    t = time.perf_counter()
    capture_sim_session(
        session, params, progress=lambda i, n: print(f"  {config.name}: rendered view {i + 1}/{n}", flush=True)
    )
    print(
        f"  {config.name}: {params.views} views at {params.camera_width}x{params.camera_height} "
        f"in {time.perf_counter() - t:.0f} s",
        flush=True,
    )
    return session


def one_view_figures(session: Path) -> dict:
    """The worst view's decode + cloud figures (true pose): see the module docstring."""
    from pipeline import actions

    actions.run(session, ["decode", "cloud"])
    rows = cloud_accuracy(session)
    ratio = [r["completeness"] / r["completeness_line_bound"] for r in rows]
    return {
        "median_um": max(r["median_um"] for r in rows),
        "rms_um": max(r["rms_um"] for r in rows),
        "beyond_pct": 100 * max(r["beyond_share"] for r in rows),
        "completeness_pct": 100 * min(r["completeness"] for r in rows),
        "completeness_of_bound_pct": 100 * min(ratio),
        "points": int(sum(r["n"] for r in rows) / len(rows)),
        "per_view": rows,
    }


def registration_figures(session: Path) -> dict:
    """Worst view's rotation (°) and displacement (µm) of the register stage from the truth."""
    from bench.registration import registration_errors

    rows, _ = registration_errors(session)
    ok = [r for r in rows if r["status"] != "excluded"]
    if len(ok) < len(rows):
        return {
            "reg_rotation_deg": float("inf"),
            "reg_translation_um": float("inf"),
            "reg_excluded": len(rows) - len(ok),
        }
    return {
        "reg_rotation_deg": max(r["rotation_deg"] for r in ok),
        "reg_translation_um": max(r["translation_um"] for r in ok),
    }


def fused_figures(session: Path, surface) -> dict:
    """RMS distance (µm) of the fuse stage's cloud to the true surface."""
    from pipeline import actions
    from pipeline.formats.ply import read_ply
    from pipeline.metrics import distance_summary

    actions.run(session, ["fuse"])
    points = read_ply(session / "work" / "fuse" / "fused.ply")["points"]
    d, _ = surface(points)
    return {"fused_rms_um": distance_summary(d)["rms_um"], "fused_points": int(len(points))}


def mesh_figures(session: Path, surface, truth, backed_mm: float = 0.5, cover_mm: float = 0.1) -> dict:
    """The default mesh: RMS (µm) to the truth of its area samples within ``backed_mm`` of a
    fused point, the same over the whole mesh, and the share of the seen true surface
    within ``cover_mm`` of it."""
    from scipy.spatial import cKDTree

    from pipeline import actions
    from pipeline.formats.ply import read_ply
    from pipeline.mesh.measure import area_samples, seen_truth
    from pipeline.metrics import SurfaceDistance, distance_summary

    actions.run(session, ["simplify", "mesh"])
    mesh = read_ply(session / "work" / "mesh" / "mesh.ply")
    fused = read_ply(session / "work" / "fuse" / "fused.ply")["points"]
    samples = area_samples(mesh["points"], mesh["faces"], 300_000)
    near, _ = cKDTree(fused).query(samples, k=1, distance_upper_bound=backed_mm, workers=-1)
    backed = np.isfinite(near)
    d, _ = surface(samples)
    true_mesh = truth.mesh()
    seen = seen_truth(np.asarray(true_mesh.vertices), [v.points for v in truth.views if v is not None])
    d_truth, _ = SurfaceDistance(mesh["points"], mesh["faces"])(seen)
    return {
        "mesh_rms_um": distance_summary(d[backed])["rms_um"],
        "mesh_all_rms_um": distance_summary(d)["rms_um"],
        "mesh_covered_pct": 100 * float(np.mean(d_truth <= cover_mm)),
    }


STAGES = ("decode", "register", "fuse", "mesh")


def score(config: RigConfig, width: int, views: int, upto: str, supersample: int | None = None) -> dict:
    """Render (if needed) and score one configuration up to stage ``upto`` (:data:`STAGES`)."""
    from capture.sim.truth import load_truth
    from pipeline.metrics import SurfaceDistance

    extra = {"supersample": supersample} if supersample else {}
    params = sim_params(config, width, views, **extra)
    session = render(config, params)
    t = time.perf_counter()
    out = {"name": config.name, "note": config.note, "width": width, "views": views, "session": str(session)}
    out.update(one_view_figures(session))
    level = STAGES.index(upto)
    if views >= 3 and level >= 1:
        out.update(registration_figures(session))
        if level >= 2:
            truth = load_truth(session)
            mesh = truth.mesh()
            surface = SurfaceDistance(mesh.vertices, mesh.faces)
            out.update(fused_figures(session, surface))
            if level >= 3:
                out.update(mesh_figures(session, surface, truth))
    out["seconds"] = time.perf_counter() - t
    return out


def met(key: str, value: float) -> bool:
    target, way = TARGETS[key]
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return False
    return value <= target if way == "max" else value >= target


COLUMNS = (
    ("median_um", "median µm", "{:.1f}"),
    ("rms_um", "RMS µm", "{:.1f}"),
    ("beyond_pct", ">0.5mm %", "{:.3f}"),
    ("completeness_of_bound_pct", "compl/bound %", "{:.2f}"),
    ("reg_rotation_deg", "reg °", "{:.4f}"),
    ("reg_translation_um", "reg µm", "{:.1f}"),
    ("fused_rms_um", "fused µm", "{:.1f}"),
    ("mesh_rms_um", "mesh µm", "{:.1f}"),
    ("mesh_covered_pct", "covered %", "{:.2f}"),
)


def print_table(results: list[dict], held_out: dict | None) -> bool:
    """The family table with the targets and the worst beside; True when every target is met."""
    from bench.run import table

    def cells(r: dict) -> list[str]:
        out = []
        for key, _, fmt in COLUMNS:
            v = r.get(key)
            out.append("—" if v is None else fmt.format(v) + ("" if met(key, v) else " ✗"))
        return out

    rows = [[r["name"], f"{r['width']}/{r['views']}v", f"{r['completeness_pct']:.2f}", *cells(r)] for r in results]
    ok = all(met(k, r[k]) for r in results for k, _, _ in COLUMNS if r.get(k) is not None)
    if results:
        worst = {}
        for key, _, _ in COLUMNS:
            vals = [r[key] for r in results if r.get(key) is not None]
            if vals:
                worst[key] = max(vals) if TARGETS[key][1] == "max" else min(vals)
        rows.append(["worst of the family", "", f"{min(r['completeness_pct'] for r in results):.2f}", *cells(worst)])
    if held_out is not None:
        rows.append(
            [
                f"{held_out['name']} (held out)",
                f"{held_out['width']}/{held_out['views']}v",
                f"{held_out['completeness_pct']:.2f}",
                *cells(held_out),
            ]
        )
        ok = ok and all(met(k, held_out[k]) for k, _, _ in COLUMNS if held_out.get(k) is not None)
    rows.append(
        ["target", "", "", *[("≤ " if TARGETS[k][1] == "max" else "≥ ") + f"{TARGETS[k][0]:g}" for k, _, _ in COLUMNS]]
    )
    table(
        "Family of virtual rigs (pipeline defaults; one-view figures are the worst view, true poses)",
        ["configuration", "size", "complete %", *[h for _, h, _ in COLUMNS]],
        rows,
    )
    print(
        "compl/bound %: completeness over completeness_line_bound (finding every line exactly); reg: the "
        "worst view against the true pose; mesh µm: where backed by data (within 0.5 mm of a fused point); "
        "covered %: seen true surface within 0.1 mm of the mesh; ✗: target missed; —: not run."
    )
    for r in [*results, *([held_out] if held_out else [])]:
        print(f"  {r['name']}: {r['note']}")
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=2048, help="camera width in px (height is 3/4 of it)")
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--configs", nargs="+", default=None, help="names of CONFIGS to run (default: all)")
    ap.add_argument("--held-out", action="store_true", help="also run the held-out configuration")
    ap.add_argument("--only-held-out", action="store_true", help="run only the held-out configuration")
    ap.add_argument("--stages", choices=STAGES, default="mesh", help="score up to this stage")
    ap.add_argument("--supersample", type=int, default=None, help="override the renderer's supersampling")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here (default build/family/...)")
    args = ap.parse_args(argv)
    names = {c.name: c for c in CONFIGS}
    chosen = [] if args.only_held_out else [names[n] for n in (args.configs or names)]
    results = []
    for config in chosen:
        results.append(score(config, args.width, args.views, args.stages, args.supersample))
        print(f"  {config.name}: scored in {results[-1]['seconds']:.0f} s", flush=True)
    held = None
    if args.held_out or args.only_held_out:
        held = score(HELD_OUT, args.width, args.views, args.stages, args.supersample)
    ok = print_table(results, held)
    path = args.json or FAMILY_DIR / f"results-{args.width}-{args.views}v.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"configs": results, "held_out": held}, indent=1, default=float))
    print(f"figures: {path}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
