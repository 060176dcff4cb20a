"""Assemble the report: one HTML file with its style, script, pictures and geometry inside.

:func:`build_report` reads the session (:mod:`.collect`), compares it with the truth when
there is one (:mod:`.accuracy`), measures the layer thickness (:mod:`.layers`), packs the
viewer's geometry (:mod:`.viewer`) and joins the sections (:mod:`.sections`);
:func:`write_report` writes the page atomically.
"""

from __future__ import annotations

import json
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from pipeline.cache import write_text_atomic
from pipeline.geometry import transform
from pipeline.metrology.report import metrology_section
from pipeline.report_html import sections as h
from pipeline.report_html.accuracy import truth_report
from pipeline.report_html.collect import Summary, collect, mesh_summary
from pipeline.report_html.layers import layer_thickness
from pipeline.report_html.options import Report, ReportOptions, asset_css
from pipeline.report_html.sections import esc
from pipeline.report_html.viewer import (
    asset,
    cloud_layer,
    mesh_layer,
    scene_json,
    view_clouds_layer,
)
from pipeline.session import view_name

# -- assembly -------------------------------------------------------------------------------


def _read_clouds(s: Summary) -> dict[int, dict[str, np.ndarray]]:
    from pipeline.formats.ply import read_ply

    out = {}
    for c in s.cloud:
        path = s.root / "work" / "cloud" / f"view-{view_name(c.view)}.ply"
        if path.is_file():
            out[c.view] = read_ply(path)
    return out


def build_report(path: Path | str, options: ReportOptions | None = None) -> Report:
    """Read the session (or merge folder: :mod:`.merge_page`) at ``path`` and build its page (nothing is written)."""
    from pipeline.formats.ply import read_ply
    from pipeline.merge.session import is_merge

    options = options or ReportOptions()
    if is_merge(path):
        from pipeline.report_html.merge_page import build_merge_report

        return build_merge_report(path, options)
    started = time.perf_counter()
    s = collect(path)
    clouds = _read_clouds(s)
    # Views the register stage left out keep a matrix (their turntable pose) but are not placed.
    placed = (
        {int(v["index"]) for v in s.registration.views if v.get("status", "registered") == "registered"}
        if s.registration
        else set()
    )
    matrices = {v: m for v, m in (s.registration.matrices if s.registration else {}).items() if v in placed}
    merged: dict[str, np.ndarray] = {}
    simplified = fused = None
    if "simplify" in s.stages and (s.root / "work/simplify/simplified.ply").is_file():
        simplified = read_ply(s.root / "work/simplify/simplified.ply")
        merged["simplified"] = simplified["points"]
    if "fuse" in s.stages and (s.root / "work/fuse/fused.ply").is_file():
        fused = read_ply(s.root / "work/fuse/fused.ply")
        merged["fused"] = fused["points"]
    mesh = mesh_summary(s.root / "work" / "mesh" / "mesh.ply")
    if mesh is not None:
        merged["mesh"] = mesh.vertices
    ground = options.truth(s.root) if options.truth is not None else None
    truth = truth_report(ground, clouds, matrices, merged, options.truth_sample) if ground is not None else None

    thickness = None
    if fused is not None and "fused" in fused and "normals" in fused and matrices:
        view_points = [transform(matrices[v], c["points"]) for v, c in clouds.items() if v in matrices]
        thickness = layer_thickness(
            view_points,
            fused["points"],
            fused["normals"],
            fused["fused"],
            float(s.metrics("fuse").get("spacing_mm") or 0.1),
        )

    layers = []
    if clouds and matrices:
        views = view_clouds_layer(clouds, matrices, options.max_points)
        layers.append(views)
    if simplified is not None:
        layers.append(
            cloud_layer(
                "simplified",
                "simplified cloud",
                simplified,
                options.max_points,
                truth.simplified_error_mm if truth else None,
            )
        )
    elif fused is not None:
        layers.append(cloud_layer("fused", "fused cloud", fused, options.max_points))
    if mesh is not None:
        layers.append(
            mesh_layer(
                mesh.vertices, mesh.faces, options.max_faces, truth.mesh_error_mm if truth else None, rgb=mesh.rgb
            )
        )
    scene = scene_json(layers, truth.error_limit_um if truth else None)
    for layer in scene["layers"]:
        for r in layer.get("ranges", []):
            r["angle"] = s.angles_deg.get(r["view"])

    body = "".join(
        [
            h.overview(s, truth, mesh),
            h.viewer_section(scene["layers"], mesh is not None),
            h.decode_section(s),
            h.calibration_section(s),
            h.cloud_section(s),
            h.register_section(s, truth),
            h.fuse_section(s, thickness),
            h.simplify_section(s),
            h.mesh_section(s, mesh),
            h.export_section(s),
            h.render_section(s),
            h.truth_section(s, truth, simplified["points"] if simplified is not None else None),
            metrology_section(s.root),
            h.stages_section(s),
        ]
    )
    created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    nav = "".join(
        f'<a href="#{sid}">{t}</a>'
        for sid, t in (
            ("overview", "Overview"),
            ("viewer", "3-D"),
            ("decode", "Decode"),
            ("calibration", "Calibration"),
            ("cloud", "Cloud"),
            ("register", "Registration"),
            ("fuse", "Fusion"),
            ("simplify", "Simplify"),
            ("mesh", "Mesh"),
            ("exports", "Exports"),
            ("truth", "Accuracy"),
            ("metrology", "Metrology"),
            ("stages", "Time"),
        )
    )
    rig = s.manifest.get("rig", {}).get("name", "")
    scene_text = json.dumps(scene, separators=(",", ":")).replace("</", "<\\/")
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; img-src data:; '
        "style-src 'unsafe-inline'; script-src 'unsafe-inline'\">"
        f"<title>p3d report: {esc(s.name)}</title><style>{asset_css()}</style></head><body>"
        f'<header><h1>Scan report: {esc(s.name)}</h1><div class="sub">{len(s.views)} views · camera '
        f"{s.manifest['camera']['width']}×{s.manifest['camera']['height']} · projector "
        f"{s.manifest['projector']['width']}×{s.manifest['projector']['height']}"
        f"{' · patterns ' + esc(s.pattern_set) if s.pattern_set else ''}"
        f"{' · ' + esc(rig) if rig else ''} · report made {esc(created)}</div></header>"
        f"<nav>{nav}</nav><main>{body}</main>"
        f'<script type="application/json" id="p3d-scene">{scene_text}</script>'
        f"<script>{asset('viewer.js')}</script></body></html>\n"
    )
    return Report(html=page, summary=s, truth=truth, layers=scene["layers"], seconds=time.perf_counter() - started)


def write_report(
    path: Path | str, output: Path | str | None = None, options: ReportOptions | None = None
) -> tuple[Path, Report]:
    """Build the report of the session (or merge folder) at ``path`` and write it atomically (default
    ``SESSION/report.html``)."""
    report = build_report(path, options)
    out = Path(output) if output is not None else Path(path) / "report.html"
    write_text_atomic(out, report.html)
    return out, report
