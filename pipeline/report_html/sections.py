"""The report's sections as HTML fragments, one function each, from a :class:`~.collect.Summary`.

Every number taken from a stamp is written by :func:`num` as
``<span class="num" data-key="…" data-value="…">``: ``data-value`` holds the stamp's value
exactly (JSON), the text the rounded figure a person reads; the tests check the page
against the stamps through these.
"""

from __future__ import annotations

import base64
import html
import json
from typing import Any

import numpy as np

from pipeline.report_html import figures
from pipeline.report_html.accuracy import TruthReport
from pipeline.report_html.collect import CLOUD_DROPS, MeshSummary, Summary
from pipeline.report_html.layers import LayerThickness
from pipeline.session import view_name

STAGE_TITLES = {
    "align": "Align passes",
    "decode": "Decode",
    "cloud": "Cloud",
    "register": "Register",
    "fuse": "Fuse",
    "simplify": "Simplify",
    "mesh": "Mesh",
    "export": "Export",
    "render": "Render",
}
#: Colours of the decode outcomes in the stacked bars.
PEAK_COLOURS = {
    "kept": "#3b8f5a",
    "not_dominant": "#e0a030",
    "bad_profile": "#c0504d",
    "duplicate": "#8064a2",
    "near_invalid": "#4bacc6",
    "saturated": "#f79646",
    "code_offset": "#7f7f7f",
    "column_range": "#a5a5a5",
}


# -- small HTML helpers -------------------------------------------------------------------


def esc(text: Any) -> str:
    return html.escape(str(text))


def fmt(value: Any, digits: int = 0) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if not np.isfinite(value):
            return "n/a"
        return f"{value:,.{digits}f}"
    return esc(value)


def num(key: str, value: Any, digits: int = 0, scale: float = 1.0, unit: str = "") -> str:
    """A number the test can find: ``data-value`` is the stamp's value, the text is ``value * scale``."""
    shown = value * scale if isinstance(value, (int, float)) and not isinstance(value, bool) and scale != 1.0 else value
    text = fmt(shown, digits) + (f" {unit}" if unit and value is not None else "")
    return f'<span class="num" data-key="{esc(key)}" data-value="{esc(json.dumps(value))}">{text}</span>'


def table(head: list[str], rows: list[list[str]], text_cols: tuple[int, ...] = ()) -> str:
    th = "".join(f'<th class="text">{h}</th>' if i in text_cols else f"<th>{h}</th>" for i, h in enumerate(head))
    body = "".join(
        "<tr>"
        + "".join(f'<td class="text">{c}</td>' if i in text_cols else f"<td>{c}</td>" for i, c in enumerate(r))
        + "</tr>"
        for r in rows
    )
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def card(big: str, what: str) -> str:
    return f'<div class="card"><div class="big">{big}</div><div class="what">{what}</div></div>'


def section(sid: str, title: str, lead: str, body: str) -> str:
    return f'<section id="{sid}"><h2>{esc(title)}</h2><p class="lead">{lead}</p>{body}</section>'


def verdict(ok: bool | None, yes: str = "yes", no: str = "no") -> str:
    if ok is None:
        return '<span class="muted">n/a</span>'
    return f'<span class="good">{yes}</span>' if ok else f'<span class="bad">{no}</span>'


# -- sections -------------------------------------------------------------------------------


def overview(s: Summary, truth: TruthReport | None, mesh: MeshSummary | None) -> str:
    pills = "".join(f'<span class="pill-done">✓ {STAGE_TITLES[n]}</span>' for n in s.stages) + "".join(
        f'<span class="pill-missing">✗ {STAGE_TITLES[n]} not run</span>' for n in s.missing
    )
    cards = [card(num("session.views", len(s.views)), "views around the turntable")]
    if s.cloud:
        cards.append(card(num("cloud.points_total", sum(c.points for c in s.cloud)), "points measured, all views"))
    reg = s.metrics("register")
    if reg:
        cards.append(
            card(
                num("register.max_residual_rms_mm", reg.get("max_residual_rms_mm"), 1, 1e3, "µm"),
                "worst registration residual (RMS between overlapping views)",
            )
        )
    fuse = s.metrics("fuse")
    if fuse:
        cards.append(card(num("fuse.points", fuse.get("points")), "points after fusing the views"))
    simp = s.metrics("simplify")
    if simp:
        cards.append(card(num("simplify.points", simp.get("points")), "points after simplification"))
    if mesh is not None:
        cards.append(
            card(verdict(mesh.watertight, "watertight", "has holes"), f"mesh of {fmt(len(mesh.faces))} triangles")
        )
    if truth is not None:
        best = truth.merged.get("simplified") or truth.merged.get("fused")
        if best:
            cards.append(card(f"{best['median_um']:.1f} µm", "median distance to the true shape (virtual rig)"))
    missing = ""
    if s.missing:
        missing = (
            f'<p class="note">Not in this report because the stage has not run: '
            f"{', '.join(STAGE_TITLES[n] for n in s.missing)}. Run <code>p3d run {esc(s.root)}</code> "
            f"and then <code>p3d report {esc(s.root)}</code> again.</p>"
        )
    return (
        f'<section id="overview"><h2>At a glance</h2><div class="pills">{pills}</div>'
        f'<div class="cards" style="margin-top:12px">{"".join(cards)}</div>{missing}</section>'
    )


def viewer_section(layers: list[dict[str, Any]], has_mesh: bool) -> str:
    counts = []
    for layer in layers:
        what = "triangles" if layer["kind"] == "mesh" else "points"
        thinned = " (thinned for display)" if layer["shown"] < layer["total"] else ""
        counts.append(
            f"<li>{esc(layer['label'])}: "
            f'<span class="num" data-key="viewer.{esc(layer["name"])}.shown" data-value="{layer["shown"]}">'
            f"{layer['shown']:,}</span> of "
            f'<span class="num" data-key="viewer.{esc(layer["name"])}.total" data-value="{layer["total"]}">'
            f"{layer['total']:,}</span> {what} shown{thinned}</li>"
        )
    mesh_note = (
        ""
        if has_mesh
        else (
            '<p class="note">No mesh yet, so only the point clouds can be shown '
            "(Wireframe and Surface need <code>p3d mesh</code>).</p>"
        )
    )
    return (
        f'<section id="viewer"><h2>The scan in 3-D</h2>'
        f'<p class="lead">Drag to turn the object, shift-drag (or right-drag) to move it, use the wheel to zoom; '
        f"double-click or “Reset view” to start again. Units are millimetres; the turntable axis is vertical.</p>"
        f'<div id="p3d-viewer"><div class="viewer-toolbar"></div><canvas aria-label="3-D view of the scan">'
        f'</canvas><div class="viewer-legend"></div><div class="viewer-note">Loading the 3-D view…</div></div>'
        f'{mesh_note}<ul class="note">{"".join(counts)}</ul></section>'
    )


def decode_section(s: Summary) -> str:
    if not s.decode:
        return section("decode", "Decode", "The decode stage has not run.", "")
    pw = s.manifest["projector"]["width"]
    cloud_of = {c.view: c for c in s.cloud}
    rows, labels, stacks = [], [], []
    for d in s.decode:
        rejected = sum(d.rejected.values())
        key = f"decode.{view_name(d.view)}"
        pixels = d.image_shape[0] * d.image_shape[1]
        rows.append(
            [
                f"{view_name(d.view)}",
                fmt(d.angle_deg, 1) + "°",
                num(f"{key}.valid_pixels", d.valid_pixels)
                + f' <span class="muted">({d.valid_pixels / pixels:.0%})</span>',
                num(f"{key}.observations", d.observations),
                fmt(rejected),
                ", ".join(f"{k.replace('_', ' ')} {num(f'{key}.rejected.{k}', v)}" for k, v in d.rejected.items() if v)
                or "none",
                num(f"cloud.{view_name(d.view)}.points", cloud_of[d.view].points) if d.view in cloud_of else "n/a",
            ]
        )
        labels.append(f"view {view_name(d.view)}")
        stacks.append([("kept", d.observations)] + sorted(d.rejected.items()))
    chart = figures.svg_stacked(labels, stacks, PEAK_COLOURS, "Where each view's line peaks went")
    legend = "".join(
        f'<span class="sw" style="background:{c}"></span>{k.replace("_", " ")}' for k, c in PEAK_COLOURS.items()
    )
    cards = []
    for d in s.decode:
        cmap = figures.png_uri(figures.column_map(d.column_preview, pw))
        shift = figures.png_uri(
            figures.line_shift_map(d.image_shape, d.column_preview, d.preview_step, d.obs_xy, d.obs_column)
        )
        detail = figures.png_uri(figures.line_shift_detail(d.obs_xy, d.obs_column))
        cards.append(
            f'<div class="view"><h4>View {view_name(d.view)} · {fmt(d.angle_deg, 1)}° · '
            f'{d.observations:,} observations</h4><div class="pics">'
            f'<figure><img src="{cmap}" alt="decoded column map of view {view_name(d.view)}">'
            f"<figcaption>Projector column decoded at each pixel (blue = left, red = right; grey = not "
            f"lit or too dark)</figcaption></figure>"
            f'<figure><img src="{shift}" alt="line observations of view {view_name(d.view)}">'
            f"<figcaption>Line centres found, coloured by line shift 0–7; dark = valid pixels</figcaption>"
            f'</figure><figure><img src="{detail}" alt="line detail of view {view_name(d.view)}">'
            f"<figcaption>The middle of the view at full resolution: one stripe per line "
            f"image, shifts 0–7 repeating</figcaption></figure></div></div>"
        )
    body = (
        table(
            ["view", "angle", "valid pixels", "observations", "rejected peaks", "rejected by reason", "cloud points"],
            rows,
            (5,),
        )
        + f'{chart}<div class="legend-row note">{legend}</div><h3>Per view</h3><div class="views">{"".join(cards)}</div>'
    )
    return section(
        "decode",
        "Decode: what the camera saw",
        "For every view, which projector column lights each camera pixel (Gray code), and the "
        "sub-pixel line centres of the eight line-shift images. A clean view shows a smooth colour "
        "ramp over the object and dense lines; holes and speckle mark shadows, dark or shiny spots.",
        body,
    )


def calibration_section(s: Summary) -> str:
    body = ""
    if s.calibration:
        rows = [
            [
                esc(k),
                num(f"calibration.{k}", v, 4) if not isinstance(v, list) else esc(", ".join(f"{x:.4g}" for x in v)),
            ]
            for k, v in s.calibration.items()
        ]
        body += table(["figure", "value"], rows, (0,))
    if s.calibration_views:
        labels = [f"{r['view']}" for r in s.calibration_views]
        body += (
            '<div class="charts">'
            + figures.svg_bars(
                labels,
                [r["camera_px"] for r in s.calibration_views],
                "px",
                "Camera reprojection RMS per calibration view",
                3,
                key="chart.calibration.camera",
            )
            + figures.svg_bars(
                labels,
                [r["projector_px"] for r in s.calibration_views],
                "px",
                "Projector reprojection RMS per calibration view",
                3,
                colour="#d08a2b",
                key="chart.calibration.projector",
            )
            + "</div>"
        )
    if s.calibration_report:
        body += f"<details open><summary>The calibration run's report</summary><pre>{esc(s.calibration_report)}</pre></details>"
    if not body:
        body = (
            '<p class="note">No reprojection errors to show: calibration.json holds the rig model only and no '
            "<code>calibration.report.txt</code> from <code>p3d calibrate</code> lies beside it (the virtual "
            "rig writes its exact calibration).</p>"
        )
    return section("calibration", "Calibration", "How well the rig model fits the calibration images.", body)


def cloud_section(s: Summary) -> str:
    if not s.cloud:
        return section("cloud", "Cloud", "The cloud stage has not run.", "")
    names = [k for k in CLOUD_DROPS if any(k in c.dropped for c in s.cloud)]
    rows = []
    for c in s.cloud:
        key = f"cloud.{view_name(c.view)}"
        rows.append(
            [
                view_name(c.view),
                num(f"{key}.observations", c.observations),
                num(f"{key}.points", c.points),
                f"{c.points / max(c.observations, 1):.0%}",
            ]
            + [num(f"{key}.{k}", c.dropped.get(k, 0)) for k in names]
        )
    return section(
        "cloud",
        "Cloud: observations to 3-D points",
        "Each observation becomes a point where the camera ray meets the projector's light plane; "
        "points outside the working volume (the table, the background) are dropped.",
        table(["view", "observations", "points", "kept"] + [esc(CLOUD_DROPS[k]) for k in names], rows),
    )


def register_section(s: Summary, truth: TruthReport | None) -> str:
    r = s.registration
    if r is None:
        return section("register", "Registration", "The register stage has not run.", "")
    true_of = {row["view"]: row for row in (truth.registration if truth else [])}
    ref = next((v for v in r.views if v.get("index") == 0), None)
    rows, labels, residual, correction = [], [], [], []
    for v in r.views:
        i = int(v["index"])
        key = f"register.{view_name(i)}"
        extra = []
        if truth is not None:
            t = true_of.get(i)
            if t is not None and ref is not None:
                err = (v["angle_refined_deg"] - ref["angle_refined_deg"]) - (
                    t["true_deg"] - true_of.get(0, t)["true_deg"]
                )
                extra = [f"{t['true_deg']:.3f}°", f"{err:+.4f}°", f"{t['displacement_um']:.1f} µm"]
            else:
                extra = ["n/a"] * 3
        rows.append(
            [
                view_name(i),
                esc(v.get("status", "")) + (f" ({esc(v['reason'])})" if v.get("reason") else ""),
                num(f"{key}.angle_reported_deg", v.get("angle_reported_deg"), 2, unit="°"),
                num(f"{key}.angle_refined_deg", v.get("angle_refined_deg"), 3, unit="°"),
                num(f"{key}.angle_correction_deg", v.get("angle_correction_deg"), 3, unit="°"),
                num(f"{key}.residual_rms_mm", v.get("residual_rms_mm"), 1, 1e3, "µm"),
                num(f"{key}.overlap", v.get("overlap"), 1, 100, "%"),
            ]
            + extra
        )
        labels.append(f"view {view_name(i)}")
        residual.append(None if v.get("residual_rms_mm") is None else v["residual_rms_mm"] * 1e3)
        correction.append(v.get("angle_correction_deg"))
    head = ["view", "status", "reported angle", "refined angle", "correction", "residual RMS", "overlap"]
    if truth is not None:
        head += ["true angle", "angle error", "point shift vs truth"]
    charts = figures.svg_bars(
        labels, residual, "µm", "Residual after registration (RMS, per view)", 1, key="chart.register.residual"
    ) + figures.svg_bars(
        labels,
        correction,
        "°",
        "Angle correction against the reported angle",
        3,
        signed=True,
        colour="#d08a2b",
        key="chart.register.correction",
    )
    loop = r.loop
    pair_rows = [
        [
            f"{view_name(p['views'][0])} → {view_name(p['views'][1])}",
            verdict(p.get("accepted")),
            num(
                f"register.pair.{view_name(p['views'][0])}-{view_name(p['views'][1])}.rms_mm",
                p.get("rms_mm"),
                1,
                1e3,
                "µm",
            ),
            num(
                f"register.pair.{view_name(p['views'][0])}-{view_name(p['views'][1])}.overlap",
                p.get("overlap"),
                1,
                100,
                "%",
            ),
            fmt(p.get("angle_correction_deg"), 3) + "°",
        ]
        for p in r.pairs
    ]
    loop_text = ""
    if loop:
        loop_text = (
            f"<p>Around the loop ({'closed' if loop.get('closed') else 'open'}): misclosure "
            f"{num('register.loop.misclosure_deg', loop.get('misclosure_deg'), 4, unit='°')}, mean pair residual "
            f"{num('register.loop.mean_pair_rms_mm', loop.get('mean_pair_rms_mm'), 1, 1e3, 'µm')}. "
            f"The misclosure is how far the chain of pairwise angles misses a full turn before it is "
            f"spread over the views.</p>"
        )
    axis = r.axis
    axis_text = ""
    if axis:
        axis_text = (
            f'<p class="note">Turntable axis {"refined" if axis.get("refined") else "as calibrated"}: tilted by '
            f"{num('register.axis.tilt_deg', axis.get('tilt_deg'), 4, unit='°')} and moved by "
            f"{num('register.axis.shift_mm', axis.get('shift_mm'), 1, 1e3, 'µm')} from the calibration.</p>"
        )
    return section(
        "register",
        "Registration: putting the views together",
        f"Each view is turned by its refined turntable angle ({esc(r.mode)}, {esc(r.method)} ICP). The residual is "
        "the RMS gap between a view and its overlapping neighbours; the correction is how far the "
        "measured angle differs from the angle the turntable reported.",
        table(head, rows)
        + f'<div class="charts">{charts}</div>'
        + loop_text
        + "<h3>Neighbouring pairs</h3>"
        + table(["pair", "accepted", "RMS", "overlap", "pair correction"], pair_rows)
        + axis_text,
    )


def fuse_section(s: Summary, thickness: LayerThickness | None = None) -> str:
    m = s.metrics("fuse")
    if not m:
        return section("fuse", "Fusion", "The fuse stage has not run.", "")
    rows = [
        [
            view_name(st["view"]),
            num(f"fuse.step.{view_name(st['view'])}.points", st.get("points")),
            num(f"fuse.step.{view_name(st['view'])}.pairs", st.get("pairs")),
            f"{st.get('pairs', 0) / max(st.get('points', 1), 1):.0%}",
            num(f"fuse.step.{view_name(st['view'])}.gap_rms_um", st.get("gap_rms_um"), 1, unit="µm"),
            num(f"fuse.step.{view_name(st['view'])}.band_um", st.get("band_um"), 1, unit="µm"),
        ]
        for st in m.get("steps", [])
    ]
    skipped = "".join(f"<li>view {view_name(x['view'])}: {esc(x['reason'])}</li>" for x in m.get("skipped", []))
    body = (
        f"<p>{num('fuse.points_in', m.get('points_in'))} points from {len(m.get('views', []))} views became "
        f"{num('fuse.points', m.get('points'))}; {num('fuse.fused_points', m.get('fused_points'))} of them merge "
        f"overlapping views, {num('fuse.cleaned', m.get('cleaned'))} outliers were removed. Point spacing "
        f"{num('fuse.spacing_mm', m.get('spacing_mm'), 3, unit='mm')}, fusion radius "
        f"{num('fuse.radius_mm', m.get('radius_mm'), 3, unit='mm')}, final inlier band "
        f"{num('fuse.band_um', m.get('band_um'), 1, unit='µm')}.</p>"
        + table(
            [
                "view added",
                "its points",
                "overlapping the cloud so far",
                "overlap",
                "layer gap before (RMS)",
                "inlier band",
            ],
            rows,
        )
        + '<p class="note">The layer gap is the RMS distance, along the normal, between a new view\'s points and '
        "the cloud they overlap: the thickness of the double layer that fusion merges into one.</p>"
        + (
            f"<p>Layer thickness in the overlaps (RMS residual of the points within "
            f"{thickness.radius_mm:.2f} mm from a local quadric, at {thickness.places:,} places; median, 95th percentile): "
            f"before fusion {num('fuse.thickness_before_um', round(thickness.before_median_um, 2), 1, unit='µm')} "
            f"({thickness.before_p95_um:.1f} µm), after "
            f"{num('fuse.thickness_after_um', round(thickness.after_median_um, 2), 1, unit='µm')} "
            f"({thickness.after_p95_um:.1f} µm). Measured here from the registered views and the fused cloud, "
            f"with no truth: a seam between misplaced views thickens the first figure.</p>"
            if thickness
            else ""
        )
        + (f"<p>Skipped:</p><ul>{skipped}</ul>" if skipped else "")
    )
    return section(
        "fuse",
        "Fusion: one layer where views overlap",
        "Where two views saw the same surface their points are averaged along the normal into one layer.",
        body,
    )


def simplify_section(s: Summary) -> str:
    m = s.metrics("simplify")
    if not m:
        return section("simplify", "Simplification", "The simplify stage has not run.", "")
    body = (
        f"<p>Method {esc(m.get('method'))}: {num('simplify.points_in', m.get('points_in'))} points → "
        f"{num('simplify.points', m.get('points'))}, a ratio of {num('simplify.ratio', m.get('ratio'), 3)} "
        f"(target {fmt(m.get('target'))} points)."
        + (
            f" Largest cluster {num('simplify.largest_cluster', m.get('largest_cluster'))} points."
            if "largest_cluster" in m
            else ""
        )
        + "</p>"
    )
    return section(
        "simplify", "Simplification", "Flat areas are thinned more than curved ones, which keep their detail.", body
    )


def mesh_section(s: Summary, mesh: MeshSummary | None) -> str:
    m = s.metrics("mesh")
    if mesh is None and not m:
        return section("mesh", "Mesh", "The mesh stage has not run (no work/mesh/mesh.ply).", "")
    rows = []
    if mesh is not None:
        rows += [
            ["vertices", fmt(len(mesh.vertices))],
            ["triangles", fmt(len(mesh.faces))],
            ["watertight (closed, no holes)", verdict(mesh.watertight)],
            ["edge-manifold (no edge shared by 3+ triangles)", verdict(mesh.edge_manifold)],
            ["holes (boundary loops)", fmt(mesh.holes)],
            ["boundary edges", fmt(mesh.boundary_edges)],
            ["non-manifold edges", fmt(mesh.nonmanifold_edges)],
            ["separate pieces", fmt(mesh.components)],
            ["surface area", f"{mesh.area_mm2 / 100:,.1f} cm²"],
        ]
    stamp_rows = [
        [esc(k), num(f"mesh.{k}", v, 4 if isinstance(v, float) else 0)]
        for k, v in _flat(m).items()
        if not k.startswith("seconds")
    ]
    body = ""
    if rows:
        body += "<h3>Measured on work/mesh/mesh.ply</h3>" + table(["", ""], rows, (0,))
    if stamp_rows:
        body += "<h3>As the mesh stage reported</h3>" + table(["figure", "value"], stamp_rows, (0,))
    return section("mesh", "Mesh", "The surface through the simplified points.", body)


def _flat(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Scalar stamp metrics, nested dicts one level down as ``outer.inner``."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict) and not prefix:
            out.update(_flat(v, name + "."))
        elif isinstance(v, (int, float, bool)) or (isinstance(v, str) and len(v) < 60):
            out[name] = v
    return out


def export_section(s: Summary) -> str:
    if "export" not in s.stages:
        return section("exports", "Exports", "The export stage has not run.", "")
    rows = [
        [
            esc(f.name),
            esc(f.name.rsplit(".", 1)[-1].upper()),
            num(f"export.{f.name}.size_bytes", f.size_bytes),
            human_size(f.size_bytes),
        ]
        for f in s.exports
    ]
    total = sum(f.size_bytes for f in s.exports)
    return section(
        "exports",
        "Exports",
        "Files written to exports/ for other programs.",
        table(["file", "format", "bytes", "size"], rows, (0, 1))
        + f'<p class="note">{len(s.exports)} files, {human_size(total)} in all.</p>'
        + texture_note(s.metrics("export").get("texture")),
    )


def texture_note(tex: Any) -> str:
    """The textured mesh's resolution against the camera's sampling (the export stamp's figures)."""
    if not isinstance(tex, dict) or "texel_mm" not in tex:
        return ""
    w, h = tex["texture_size"]
    return (
        f'<p class="note">Textured mesh: texture {w} × {h} texels, {tex["texel_mm"]:.3f} mm per texel; the '
        f"camera samples the surface at {tex['camera_pixel_mm']:.3f} mm per pixel "
        f"({tex['texels_per_camera_pixel']:.2f} texels per camera pixel), {tex['charts']} charts, "
        f"{100 * tex['texels_from_views']:.1f} % of the texels coloured from the views.</p>"
    )


def human_size(n: int) -> str:
    for unit, step in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= step:
            return f"{n / step:.1f} {unit}"
    return f"{n} B"


def render_section(s: Summary) -> str:
    if not s.renders:
        return ""
    pics = "".join(
        f'<figure><img class="figure" src="data:image/png;base64,{base64.b64encode(p.read_bytes()).decode()}" '
        f'alt="{esc(p.name)}"><figcaption>{esc(p.name)}</figcaption></figure>'
        for p in s.renders[:12]
    )
    return section("renders", "Previews", "The render stage's pictures of the result.", pics)


def truth_section(s: Summary, t: TruthReport | None, simplified: np.ndarray | None) -> str:
    if t is None:
        return ""
    rows = [
        [
            view_name(r["view"]),
            f"{r['median_um']:.1f}",
            f"{r['rms_um']:.1f}",
            f"{r['p95_um']:.1f}",
            f"{r['bias_um']:+.1f}",
            f"{r['beyond_share']:.3%}",
            f"{r['completeness']:.1%}" if "completeness" in r else "n/a",
        ]
        for r in t.views
    ]
    merged = [
        [
            esc(name),
            f"{r['median_um']:.1f}",
            f"{r['rms_um']:.1f}",
            f"{r['p95_um']:.1f}",
            f"{r['bias_um']:+.1f}",
            f"{r['beyond_share']:.3%}",
            fmt(r["n"]),
        ]
        for name, r in t.merged.items()
    ]
    body = (
        "<h3>Each view's cloud (true angles: decode and triangulation alone)</h3>"
        + table(["view", "median µm", "RMS µm", "95 % µm", "bias µm", "beyond 0.5 mm", "completeness"], rows)
        + "<h3>Merged results (registered poses, relative to view 000)</h3>"
        + table(["cloud", "median µm", "RMS µm", "95 % µm", "bias µm", "beyond 0.5 mm", "points measured"], merged)
    )
    if simplified is not None and t.simplified_error_mm is not None:
        pic = figures.png_uri(figures.error_map(simplified, t.simplified_error_mm, t.error_limit_um))
        body += (
            f'<figure><img class="figure" src="{pic}" alt="error map"><figcaption>Signed distance of every '
            f"simplified point to the true surface, front (left, where view 000's camera stood) and back; "
            f"blue lies inside, red outside, scale ±{t.error_limit_um:g} µm. The viewer's "
            f"“Error vs truth” colouring shows the same in 3-D.</figcaption></figure>"
        )
    return section(
        "truth",
        "Accuracy against the truth (virtual rig)",
        f"This session was captured by the virtual rig, so the true shape is known. Distances are measured "
        f"on {t.sample:,} random points per cloud (every point of the simplified cloud).",
        body,
    )


def stages_section(s: Summary) -> str:
    rows = []
    for name, run in s.stages.items():
        rows.append(
            [
                STAGE_TITLES[name],
                fmt(run.units),
                num(f"stage.{name}.seconds", run.seconds, 2, unit="s"),
                num(f"stage.{name}.peak_rss_mb", run.peak_rss_mb, 0, unit="MB"),
                esc(run.created),
                fmt(run.version),
            ]
        )
    per_view = []
    for name in ("decode", "cloud"):
        found = s.stages.get(name)
        if found is None:
            continue
        run = found
        for v, (sec, mb) in sorted(run.per_view.items()):
            per_view.append(
                [
                    f"{STAGE_TITLES[name]} {view_name(v)}",
                    num(f"stage.{name}.{view_name(v)}.seconds", sec, 2, unit="s"),
                    num(f"stage.{name}.{view_name(v)}.peak_rss_mb", mb, 0, unit="MB"),
                ]
            )
    return section(
        "stages",
        "Time and memory",
        "Per stage, the time spent (summed over views) and the largest peak memory of its runs, from the stage stamps.",
        table(["stage", "units", "time", "peak memory", "last run", "code"], rows)
        + "<details><summary>Per view</summary>"
        + table(["unit", "time", "peak memory"], per_view)
        + "</details>",
    )
