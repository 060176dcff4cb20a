"""The report of a merge folder (``p3d report OUT``): the passes in their own colours, where each was
placed, the seams between them, and the coverage of the model before (each pass alone) and after merging.

Like the session's page (:mod:`.page`) it computes no stage: it reads ``merge.json``, the align
stage's ``alignment.json``, the passes' clouds (placed by the alignment's per-view poses) and the
merge's fused cloud, mesh, exports and previews. The coverage is measured here (:mod:`.coverage`)
from those files, with no truth.
"""

from __future__ import annotations

import json
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.report_html import figures
from pipeline.report_html import sections as h
from pipeline.report_html.collect import Summary, exports, mesh_summary, read_json, renders, stage_run
from pipeline.report_html.coverage import RADIUS_SPACINGS, Coverage, coverage, coverage_picture, mesh_samples
from pipeline.report_html.options import Report, ReportOptions, asset_css
from pipeline.report_html.sections import card, esc, fmt, num, section, table
from pipeline.report_html.viewer import asset, cloud_layer, mesh_layer, passes_layer, scene_json

#: Colours of the passes in the SVG chart (the viewer's palette).
PASS_HEX = ("#1f77b5", "#ff800d", "#2ba12b", "#d62629", "#9467bd", "#8c5749")


def merge_summary(merge) -> Summary:
    """The merge's stage stamps as a :class:`Summary` (the session page's sections read it)."""
    from pipeline.merge.registry import MERGE_STAGES

    stages = {}
    for name in MERGE_STAGES:
        run = stage_run(merge, name, [])
        if run is not None:
            stages[name] = run
    return Summary(
        root=merge.root,
        name=merge.name,
        manifest=merge.manifest.model_dump(mode="json"),
        views=[],
        angles_deg={},
        stages=stages,
        missing=[n for n in MERGE_STAGES if n not in stages],
        decode=[],
        cloud=[],
        registration=None,
        calibration={},
        exports=exports(merge, stages.get("export")),
        renders=renders(merge, stages.get("render")),
    )


def placed_clouds(merge, alignment: dict[str, Any]) -> list[tuple[int, int, dict[str, np.ndarray], np.ndarray]]:
    """[(pass, view, its cloud (camera frame), (4, 4) camera → merged frame)] of every placed view."""
    from pipeline.fuse.stage import read_view_cloud
    from pipeline.registry import STAGES

    sessions = dict(merge.passes)
    out = []
    for k, entry in enumerate(alignment.get("passes", [])):
        if entry.get("status") != "aligned" or entry.get("session") not in sessions:
            continue
        for v in entry.get("views", []):
            if v.get("matrix") is None:
                continue
            cloud = read_view_cloud(STAGES["cloud"].output_path(sessions[entry["session"]], "cloud", v["index"]))
            if cloud is not None:
                out.append((k, int(v["index"]), cloud, np.asarray(v["matrix"], dtype=np.float64)))
    return out


def measure_coverage(
    clouds: list[tuple[int, int, dict[str, np.ndarray], np.ndarray]],
    n_passes: int,
    mesh,
    fused: dict[str, np.ndarray] | None,
    spacing_mm: float,
) -> Coverage | None:
    """The model (the watertight mesh, else the fused cloud) measured by each pass within 3 spacings."""
    if mesh is not None:
        samples, weights = mesh_samples(mesh.vertices, mesh.faces)
        model = "mesh"
    elif fused is not None:
        samples, weights, model = fused["points"], np.ones(len(fused["points"])), "fused cloud"
    else:
        return None
    per_pass: list[list[np.ndarray]] = [[] for _ in range(n_passes)]
    for k, _, cloud, T in clouds:
        per_pass[k].append(cloud["points"] @ T[:3, :3].T + T[:3, 3])
    points = [np.concatenate(p) if p else np.zeros((0, 3)) for p in per_pass]
    return coverage(samples, weights, points, RADIUS_SPACINGS * spacing_mm, model)


def passes_section(alignment: dict[str, Any] | None, names: list[str]) -> str:
    if alignment is None:
        rows = [[str(k + 1), esc(n), "not aligned yet", "", "", "", ""] for k, n in enumerate(names)]
        return section(
            "passes",
            "Passes",
            "The align stage has not run: <code>p3d merge OUT</code>.",
            table(["pass", "session", "status", "views", "overlap", "RMS", "candidates"], rows, (1, 2)),
        )
    rows = []
    for k, e in enumerate(alignment["passes"]):
        swatch = f'<span class="swatch" style="background:{PASS_HEX[k % len(PASS_HEX)]}"></span>'
        status = esc(e["status"]) + (f": {esc(e['reason'])}" if e.get("reason") else "")
        rows.append(
            [
                f"{swatch}{k + 1}",
                esc(e["session"]),
                status,
                fmt(sum(1 for v in e["views"] if v.get("matrix") is not None)),
                "fixed" if k == 0 else num(f"align.passes.{k}.overlap", e.get("overlap"), 1, 100, "%"),
                "" if k == 0 else num(f"align.passes.{k}.rms_mm", e.get("rms_mm"), 1, 1e3, "µm"),
                "" if k == 0 else fmt(len(e.get("candidates") or [])),
            ]
        )
    joint = alignment.get("joint") or {}
    seams = ""
    if joint.get("ran"):
        w, a = joint.get("within_rms_mm") or {}, joint.get("across_rms_mm") or {}
        seams = "<h3>Seams: every view of every pass refined together</h3>" + table(
            ["view pairs", "pairs", "RMS before", "RMS after"],
            [
                [
                    "within a pass (its turntable ring)",
                    fmt(joint.get("pairs_within")),
                    num("align.joint.within_before_mm", w.get("before"), 1, 1e3, "µm"),
                    num("align.joint.within_after_mm", w.get("after"), 1, 1e3, "µm"),
                ],
                [
                    "across passes (the seams)",
                    fmt(joint.get("pairs_across")),
                    num("align.joint.across_before_mm", a.get("before"), 1, 1e3, "µm"),
                    num("align.joint.across_after_mm", a.get("after"), 1, 1e3, "µm"),
                ],
            ],
            (0,),
        )
        seams += (
            f'<p class="note">The joint step was {"kept" if joint.get("accepted") else "rejected"}: its largest '
            f"move {fmt(1e3 * float(joint.get('max_move_mm') or 0.0), 1)} µm (limit "
            f"{fmt(1e3 * float(joint.get('limit_mm') or 0.0), 1)} µm).</p>"
        )
    scales = alignment.get("scales_mm") or {}
    lead = (
        f"Each pass is placed in the first one's object frame ({esc(names[0])}, fixed) with no prior pose: "
        f"features (FPFH) and RANSAC at a {fmt(scales.get('voxel_mm'), 2)} mm voxel, then robust point-to-plane "
        f"down to {fmt(scales.get('fine_mm'), 3)} mm. Overlap: the share of the pass's points matched at the end."
    )
    return section(
        "passes",
        "Passes and their placement",
        lead,
        table(["pass", "session", "status", "views", "overlap", "RMS", "candidates"], rows, (1, 2)) + seams,
    )


def coverage_section(c: Coverage | None, names: list[str]) -> str:
    if c is None:
        return section("coverage", "Coverage", "Needs the merged cloud or mesh: the fuse stage has not run.", "")
    labels = [f"pass {k + 1} alone" for k in range(len(names))] + ["merged"]
    values: list[float | None] = [100 * float(a) for a in [*c.alone, c.merged]]
    chart = figures.svg_bars(
        labels, values, "%", f"Share of the merged {c.model}'s surface measured", 1, key="coverage.bars"
    )
    rows = [
        [
            f'<span class="swatch" style="background:{PASS_HEX[k % len(PASS_HEX)]}"></span>{k + 1}',
            esc(n),
            num(f"coverage.pass.{k}.alone", round(float(c.alone[k]), 6), 1, 100, "%"),
            num(f"coverage.pass.{k}.only", round(float(c.only[k]), 6), 1, 100, "%"),
        ]
        for k, n in enumerate(names)
    ]
    rows.append(["", "<b>merged</b>", num("coverage.merged", round(c.merged, 6), 1, 100, "%"), ""])
    rows.append(
        ["", "measured by no pass (closed by the mesh)", num("coverage.none", round(c.unmeasured, 6), 1, 100, "%"), ""]
    )
    pic = figures.png_uri(coverage_picture(c))
    return section(
        "coverage",
        "Coverage before and after merging",
        f"The merged {c.model}'s surface (area-weighted) that each pass measured on its own, and all of them "
        f"together: a place counts as measured by a pass when one of its points lies within "
        f"{c.radius_mm:.2f} mm ({RADIUS_SPACINGS:g} point spacings) of it. Measured here, with no truth.",
        '<div class="cards">'
        + "".join(card(f"{100 * float(a):.1f} %", f"pass {k + 1} alone") for k, a in enumerate(c.alone))
        + card(num("coverage.merged.card", round(c.merged, 6), 1, 100, "%"), "merged")
        + "</div>"
        + chart
        + table(["pass", "session", "measured, this pass alone", "measured by this pass only"], rows, (1,))
        + f'<figure><img class="figure" src="{pic}" alt="coverage map"><figcaption>The merged {c.model} from '
        "the front (+x), the back and from below, each place in the colour of the one pass that measured it, "
        "grey where several did, red where none did (the mesh closed it with no data).</figcaption></figure>",
    )


def fuse_line(s: Summary) -> str:
    m = s.metrics("fuse")
    if not m:
        return section("fuse", "Fusion", "The fuse stage has not run.", "")
    views = m.get("views", [])
    passes = sorted({v["pass"] for v in views})
    return section(
        "fuse",
        "Fusion of every pass",
        "Every placed view of every pass averaged along the normal into one layer where they overlap.",
        f"<p>{num('fuse.points_in', m.get('points_in'))} points from {len(views)} views of {len(passes)} passes "
        f"became {num('fuse.points', m.get('points'))}; {num('fuse.fused_points', m.get('fused_points'))} of them "
        f"merge overlapping views. Point spacing {num('fuse.spacing_mm', m.get('spacing_mm'), 3, unit='mm')}, "
        f"fusion radius {num('fuse.radius_mm', m.get('radius_mm'), 3, unit='mm')}, inlier band "
        f"{num('fuse.band_um', m.get('band_um'), 1, unit='µm')}.</p>",
    )


def overview(s: Summary, alignment: dict[str, Any] | None, c: Coverage | None, mesh, names: list[str]) -> str:
    pills = "".join(f'<span class="pill-done">✓ {h.STAGE_TITLES[n]}</span>' for n in s.stages) + "".join(
        f'<span class="pill-missing">✗ {h.STAGE_TITLES[n]} not run</span>' for n in s.missing
    )
    cards = [card(num("merge.passes", len(names)), "passes named in merge.json")]
    if alignment is not None:
        aligned = sum(1 for e in alignment["passes"] if e["status"] == "aligned")
        cards.append(card(num("align.aligned", aligned), "passes placed"))
        across = ((alignment.get("joint") or {}).get("across_rms_mm") or {}).get("after")
        if across is not None:
            cards.append(card(num("align.joint.across_after_card", across, 1, 1e3, "µm"), "seam RMS across passes"))
    if c is not None:
        best = int(np.argmax(c.alone))
        cards.append(
            card(f"{100 * c.alone[best]:.1f} % → {100 * c.merged:.1f} %", "coverage: best pass alone → merged")
        )
    if mesh is not None:
        cards.append(
            card(h.verdict(mesh.watertight, "watertight", "has holes"), f"mesh of {fmt(len(mesh.faces))} triangles")
        )
    return (
        f'<section id="overview"><h2>At a glance</h2><div class="pills">{pills}</div>'
        f'<div class="cards" style="margin-top:12px">{"".join(cards)}</div></section>'
    )


def build_merge_report(path: Path | str, options: ReportOptions) -> Report:
    """Read the merge folder at ``path`` and build its page (nothing is written)."""
    from pipeline.formats.ply import read_ply
    from pipeline.merge.session import MergeSession

    started = time.perf_counter()
    merge = MergeSession(path)
    names = [rel for rel, _ in merge.passes]  # a pass missing or moved: the error names the manifest and it
    s = merge_summary(merge)
    alignment = read_json(merge.stage_dir("align") / "alignment.json") if "align" in s.stages else None
    clouds = placed_clouds(merge, alignment) if alignment is not None else []
    fused = simplified = None
    if "fuse" in s.stages and (merge.stage_dir("fuse") / "fused.ply").is_file():
        fused = read_ply(merge.stage_dir("fuse") / "fused.ply")
    if "simplify" in s.stages and (merge.stage_dir("simplify") / "simplified.ply").is_file():
        simplified = read_ply(merge.stage_dir("simplify") / "simplified.ply")
    mesh = mesh_summary(merge.stage_dir("mesh") / "mesh.ply")
    spacing = float(s.metrics("fuse").get("spacing_mm") or 0.0)
    cov = measure_coverage(clouds, len(names), mesh, fused, spacing) if spacing > 0 and clouds else None

    layers = []
    if clouds:
        layers.append(passes_layer(clouds, names, options.max_points))
    if simplified is not None:
        layers.append(cloud_layer("simplified", "simplified cloud", simplified, options.max_points))
    elif fused is not None:
        layers.append(cloud_layer("fused", "fused cloud", fused, options.max_points))
    if mesh is not None:
        layers.append(mesh_layer(mesh.vertices, mesh.faces, options.max_faces))
    scene = scene_json(layers)

    body = "".join(
        [
            overview(s, alignment, cov, mesh, names),
            h.viewer_section(scene["layers"], mesh is not None),
            passes_section(alignment, names),
            coverage_section(cov, names),
            fuse_line(s),
            h.simplify_section(s),
            h.mesh_section(s, mesh),
            h.export_section(s),
            h.render_section(s),
            h.stages_section(s),
        ]
    )
    nav = "".join(
        f'<a href="#{sid}">{t}</a>'
        for sid, t in (
            ("overview", "Overview"),
            ("viewer", "3-D"),
            ("passes", "Passes"),
            ("coverage", "Coverage"),
            ("fuse", "Fusion"),
            ("mesh", "Mesh"),
            ("exports", "Exports"),
            ("stages", "Time"),
        )
    )
    created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    scene_text = json.dumps(scene, separators=(",", ":")).replace("</", "<\\/")
    views = sum(1 for _ in clouds)
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; img-src data:; '
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'\">"
        f"<title>p3d merge report: {esc(s.name)}</title><style>{asset_css()}</style></head><body>"
        f'<header><h1>Merge report: {esc(s.name)}</h1><div class="sub">{len(names)} passes '
        f"({', '.join(esc(n) for n in names)}) · {views} views placed · report made {esc(created)}</div></header>"
        f"<nav>{nav}</nav><main>{body}</main>"
        f'<script type="application/json" id="p3d-scene">{scene_text}</script>'
        f"<script>{asset('viewer.js')}</script></body></html>\n"
    )
    return Report(
        html=page, summary=s, truth=None, layers=scene["layers"], seconds=time.perf_counter() - started, coverage=cov
    )
