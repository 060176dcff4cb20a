"""Colour on the virtual rig: per-point albedo against the truth, seams between views, cost.

Renders a colour session (``SimRigParams(colour=True)``, 8 views; ``--width`` sets the camera
size, the height 3/4 of it), runs it through export, and a grey-only copy of it (the same
images, session.json without ``colour``) for the time colour adds. Figures:

- ``albedo_de_median`` / ``albedo_de_p95``: CIEDE2000 between each coloured point's albedo
  in the per-view clouds and the paint's true albedo at that point (the true pose), all views;
- ``seam_de_median``: between neighbouring points (within half the sampling) of different
  views, registered into the object frame: one surface point seen in two views;
- ``fused_de_median``: the fused cloud's colour against the truth (registered pose of view 000);
- ``added_time_pct``: the time colour adds to the stages it touches (decode + cloud of
  every view, fuse, simplify, mesh, export), against their time on the grey copy (best of two
  alternate runs): the colour work of the cloud stage, fuse's and simplify's own computation
  with and without colour, the mesh's vertex colouring (each best of 3, in-process: whole-stage
  times on the shared machine vary by more than colour costs), export's stage-time difference;
  without the textured mesh, which is timed on its own:
- the textured mesh (``export.formats`` ``texture``, one more export run): ``texel_mm`` against
  ``camera_pixel_mm`` (the camera pixel's footprint on the surface; target: the texel no
  coarser), ``texture_de_median`` / ``_p95``: CIEDE2000 between the texture read where each
  coloured fused point lies on the textured mesh (bilinear, as a viewer reads it) and that
  point's own colour (target: median ≤ 2), ``texture_truth_de_median`` against the paint, and
  ``texture_seconds`` (its four files in the export stamp) with ``texture_added_pct`` against
  the grey copy's touched stages.

``python -m bench.colour [--width 1024] [--keep DIR]`` (``make bench-colour``; the sessions go to
``build/bench/colour/``, a rendered one is reused); exit 1 on a missed target.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.results import ROOT, Results, Target

STAGES = ["decode", "cloud", "register", "fuse", "simplify", "mesh", "export"]
TOUCHED = ("decode", "cloud", "fuse", "simplify", "mesh", "export")


def _grey_copy(src: Path, dst: Path) -> None:
    """The session without colour: its files hard-linked, session.json without ``colour``."""
    (dst / "views").mkdir(parents=True)
    shutil.copy(src / "calibration.json", dst / "calibration.json")
    manifest = json.loads((src / "session.json").read_text())
    manifest.pop("colour")
    (dst / "session.json").write_text(json.dumps(manifest))
    for view in sorted((src / "views").iterdir()):
        (dst / "views" / view.name).mkdir()
        for f in view.iterdir():
            if f.name != "white-rgb.png":
                (dst / "views" / view.name / f.name).hardlink_to(f)


def _seconds(results, stage: str) -> float:
    return sum(r.seconds for r in results if r.stage == stage)


def _best(fn, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def colour_costs(sess, poses) -> dict[str, float]:
    """Seconds the colour adds to fuse, simplify and mesh: each stage's own computation run on the
    session's data with and without the colour arrays, best of 3, interleaved (whole-stage times
    on a shared machine vary by more than the colour costs)."""
    from pipeline.colour.carry import ColourSamples, from_ply
    from pipeline.formats.ply import read_ply
    from pipeline.fuse.fusion import FusionSettings, fuse_views, median_spacing
    from pipeline.fuse.params import FuseParams
    from pipeline.fuse.weighted import view_in_object_frame
    from pipeline.simplify.params import SimplifyParams
    from pipeline.simplify.simplify import simplify_cloud

    fp = FuseParams()
    coloured: list = []
    grey: list = []
    for v in sess.view_indices():
        if poses[v].matrix is None:
            continue
        c = read_ply(sess.stage_dir("cloud") / f"view-{v:03d}.ply")
        for out, colour in ((coloured, from_ply(c)), (grey, None)):
            out.append(
                view_in_object_frame(
                    c["points"],
                    c["normals"],
                    c.get("grey"),
                    poses[v].matrix,
                    fp.min_weight,
                    fp.weighting,
                    colour=colour,
                )
            )
    settings = FusionSettings.from_params(fp, median_spacing(grey[0].points))
    fused = read_ply(sess.stage_dir("fuse") / "fused.ply")
    simplified = read_ply(sess.stage_dir("simplify") / "simplified.ply")
    mesh = read_ply(sess.stage_dir("mesh") / "mesh.ply")
    trimmed = sess.stage_dir("mesh") / "trimmed.ply"
    targets = [mesh["points"]] + ([read_ply(trimmed)["points"]] if trimmed.is_file() else [])
    sp = SimplifyParams()
    fc, sc = from_ply(fused), from_ply(simplified)

    assert sc is not None

    def samples() -> None:
        s = ColourSamples(simplified["points"], sc)
        for t in targets:
            s.at(t)

    return {
        "fuse": _best(lambda: fuse_views(coloured, settings)) - _best(lambda: fuse_views(grey, settings)),
        "simplify": (
            _best(lambda: simplify_cloud(fused["points"], fused["normals"], fused.get("grey"), sp, colour=fc))
            - _best(lambda: simplify_cloud(fused["points"], fused["normals"], fused.get("grey"), sp))
        ),
        "mesh": _best(samples),
    }


def texture_figures(session: Path, sess, fused: dict, fcol: np.ndarray, to_true: np.ndarray, obj) -> dict:
    """Export the textured mesh once more (``texture`` alone) and measure it (module docstring)."""
    import cv2
    import trimesh

    from pipeline.actions import run
    from pipeline.colour.carry import unpremultiply
    from pipeline.colour.space import delta_e00_linear
    from pipeline.texture.sample import texture_at

    run(session, ["export"], sets=['export.formats=["texture"]'], force=True)
    stamp = json.loads((sess.stage_dir("export") / "stage.stamp.json").read_text())
    tex = stamp["metrics"]["texture"]
    name = sess.name
    mesh: Any = trimesh.load(sess.exports_dir / f"{name}-textured.obj", force="mesh", process=False)
    png = cv2.imread(str(sess.exports_dir / f"{name}-textured.png"), cv2.IMREAD_UNCHANGED)
    assert png is not None
    image = png[:, :, ::-1]
    uv = np.asarray(mesh.visual.uv)
    uv = np.column_stack([uv[:, 0], 1 - uv[:, 1]])  # trimesh reads OBJ's lower-left origin
    albedo, weight = unpremultiply(fcol)
    ok = weight > 0
    reach = 4 * tex["camera_pixel_mm"]
    colour, hit = texture_at(
        fused["points"][ok], fused["normals"][ok], np.asarray(mesh.vertices), np.asarray(mesh.faces), uv, image, reach
    )
    de = delta_e00_linear(colour[hit], albedo[ok][hit])
    p = fused["points"][ok][hit] @ to_true[:3, :3].T + to_true[:3, 3]
    de_true = delta_e00_linear(colour[hit], obj.albedo_rgb(p))
    return {
        "texture_size": "x".join(str(v) for v in tex["texture_size"]),
        "texel_mm": tex["texel_mm"],
        "camera_pixel_mm": tex["camera_pixel_mm"],
        "texels_per_camera_pixel": tex["texels_per_camera_pixel"],
        "texture_charts": tex["charts"],
        "texture_texels_from_views": tex["texels_from_views"],
        "texture_points_hit": round(float(hit.mean()), 4),
        "texture_de_median": round(float(np.median(de)), 3),
        "texture_de_p95": round(float(np.percentile(de, 95)), 3),
        "texture_truth_de_median": round(float(np.median(de_true)), 3),
        "texture_seconds": round(sum(v for k, v in stamp["metrics"]["seconds"].items() if "-textured." in k), 3),
        "texture_phase_seconds": tex["seconds"],
    }


def measure(root: Path, width: int) -> tuple[dict, list]:
    from scipy.spatial import cKDTree

    from capture.sim import SimRigParams, capture_sim_session, load_truth
    from capture.sim.objects import make_object
    from pipeline.actions import run
    from pipeline.colour.carry import from_ply, unpremultiply
    from pipeline.colour.space import delta_e00_linear
    from pipeline.colour.view import view_colour
    from pipeline.formats.ply import read_ply
    from pipeline.fuse.poses import load_poses
    from pipeline.geometry import object_from_camera
    from pipeline.session import Session

    session = root / f"colour-{width}"
    if not (session / "views").is_dir():
        capture_sim_session(session, SimRigParams(camera_width=width, camera_height=width * 3 // 4, colour=True))
    grey = root / f"grey-{width}"
    if grey.exists():
        shutil.rmtree(grey)
    _grey_copy(session, grey)
    sets = ['export.formats=["ply","obj","glb"]']
    best_c: dict[str, float] = {}
    best_g: dict[str, float] = {}
    for _ in range(2):  # alternately, best of two per stage: the machine's load drifts
        for path, best in ((grey, best_g), (session, best_c)):
            res = run(path, STAGES, sets=sets, force=True)
            for s in STAGES:
                best[s] = min(best.get(s, np.inf), _seconds(res, s))

    truth = load_truth(session)
    obj = make_object(truth.params)
    assert obj.albedo_rgb is not None
    tt = truth.calibration.turntable
    sess = Session(session)
    poses = load_poses(sess.stage_dir("register") / "poses.json", sess.view_indices())
    errors, registered, colour_seconds = [], [], []
    for v in sess.view_indices():
        cloud = read_ply(sess.stage_dir("cloud") / f"view-{v:03d}.ply")
        colour = from_ply(cloud)
        assert colour is not None
        albedo, weight = unpremultiply(colour)
        ok = weight > 0
        T = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[v])
        p = cloud["points"][ok] @ T[:3, :3].T + T[:3, 3]
        errors.append(delta_e00_linear(albedo[ok], obj.albedo_rgb(p)))
        M = poses[v].matrix
        if M is not None:
            registered.append((v, cloud["points"][ok] @ M[:3, :3].T + M[:3, 3], albedo[ok]))
        colour_seconds.append(_best(lambda v=v, c=cloud: view_colour(sess, v, c["points"], c["normals"], c["grey"])))
    de = np.concatenate(errors)

    seam = []
    spacing = float(np.median(cKDTree(registered[0][1]).query(registered[0][1][::50], k=2)[0][:, 1]))
    for (_, pa, ca), (_, pb, cb) in zip(registered, registered[1:] + registered[:1]):
        d, j = cKDTree(pb).query(pa, distance_upper_bound=0.5 * spacing)
        hit = np.isfinite(d)
        if hit.any():
            seam.append(delta_e00_linear(ca[hit], cb[j[hit]]))
    seam_de = np.concatenate(seam) if seam else np.array([np.nan])

    fused = read_ply(sess.stage_dir("fuse") / "fused.ply")
    fcol = from_ply(fused)
    assert fcol is not None
    fa, fw = unpremultiply(fcol)
    M0 = poses[0].matrix
    assert M0 is not None
    T0 = object_from_camera(tt.origin_array, tt.axis_array, 0.0)
    to_true = T0 @ np.linalg.inv(M0)  # registered object frame → true object frame
    fok = fw > 0
    fp = fused["points"][fok] @ to_true[:3, :3].T + to_true[:3, 3]
    fused_de = delta_e00_linear(fa[fok], obj.albedo_rgb(fp))

    grey_total = sum(best_g[s] for s in TOUCHED)
    texture = texture_figures(session, sess, fused, fcol, to_true, obj)
    texture["texture_added_pct"] = round(texture["texture_seconds"] / grey_total * 100, 2)
    costs = colour_costs(sess, poses)
    costs["export"] = max(best_c["export"] - best_g["export"], 0.0)  # small either way
    extra_other = sum(max(c, 0.0) for c in costs.values())
    added = (sum(colour_seconds) + max(extra_other, 0.0)) / grey_total * 100
    cloud_pct = sum(colour_seconds) / (best_g["decode"] + best_g["cloud"]) * 100
    figures = {
        "resolution": f"{width}x{width * 3 // 4}",
        "points_coloured": int(de.size),
        "albedo_de_median": round(float(np.median(de)), 3),
        "albedo_de_p95": round(float(np.percentile(de, 95)), 3),
        "seam_de_median": round(float(np.nanmedian(seam_de)), 3),
        "seam_pairs": int(np.isfinite(seam_de).sum()),
        "fused_de_median": round(float(np.median(fused_de)), 3),
        "fused_coloured_share": round(float(fok.mean()), 4),
        "colour_cloud_seconds": round(sum(colour_seconds), 3),
        "other_stages_extra_seconds": round(extra_other, 3),
        **{f"colour_{k}_seconds": round(v, 3) for k, v in costs.items()},
        "grey_touched_seconds": round(grey_total, 3),
        "added_time_pct": round(added, 2),
        "added_decode_cloud_pct": round(cloud_pct, 2),
        **texture,
    }
    rows = [[s, f"{best_g[s]:.2f}", f"{best_c[s]:.2f}"] for s in STAGES]
    return figures, rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1024, help="camera width in pixels (height 3/4 of it)")
    ap.add_argument(
        "--keep",
        type=Path,
        default=ROOT / "build" / "bench" / "colour",
        help="folder for the sessions (a rendered one is reused)",
    )
    args = ap.parse_args(argv)
    root = args.keep
    root.mkdir(parents=True, exist_ok=True)
    figures, rows = measure(root, args.width)
    targets = [
        Target("albedo_de_median", "<=", 2.0),
        Target("albedo_de_p95", "<=", 5.0),
        Target("seam_de_median", "<=", 1.5),
        Target("added_time_pct", "<=", 15.0),
        Target("texels_per_camera_pixel", ">=", 1.0),
        Target("texture_de_median", "<=", 2.0),
    ]
    out = Results("colour", f"python -m bench.colour --width {args.width}", targets)
    for k, v in figures.items():
        out.figure(k, v)
    table = [
        [
            "per-point albedo ΔE00, median / p95",
            f"{figures['albedo_de_median']} / {figures['albedo_de_p95']}",
            "≤ 2 / ≤ 5",
        ],
        ["seam ΔE00 (neighbours of different views), median", str(figures["seam_de_median"]), "≤ 1.5"],
        ["fused cloud ΔE00 to truth, median", str(figures["fused_de_median"]), "—"],
        ["colour's added time (touched stages)", f"{figures['added_time_pct']} %", "≤ 15 %"],
        ["  of which in decode + cloud (their time)", f"{figures['added_decode_cloud_pct']} %", "—"],
        [
            f"texture {figures['texture_size']}: mm per texel / per camera pixel",
            f"{figures['texel_mm']:.3f} / {figures['camera_pixel_mm']:.3f}",
            "texel ≤ pixel",
        ],
        [
            "textured mesh at the fused points vs their colour, ΔE00 median / p95",
            f"{figures['texture_de_median']} / {figures['texture_de_p95']}",
            "≤ 2 / —",
        ],
        ["textured mesh at the fused points vs the truth, ΔE00 median", str(figures["texture_truth_de_median"]), "—"],
        [
            "time the textured mesh adds (touched stages' time)",
            f"{figures['texture_seconds']:.1f} s, {figures['texture_added_pct']} %",
            "—",
        ],
    ]
    print(f"colour, virtual rig {figures['resolution']}, 8 views, {figures['points_coloured']} coloured points")
    for r in table:
        print(f"  {r[0]:<70} {r[1]:>16}   target {r[2]}")
    print("  stage seconds (grey copy / colour):", "; ".join(f"{a} {b}/{c}" for a, b, c in rows))
    out.table("colour", ["what", "measured", "target"], table)
    out.table("stage seconds", ["stage", "grey", "colour"], rows)
    return out.finish()


if __name__ == "__main__":
    sys.exit(main())
