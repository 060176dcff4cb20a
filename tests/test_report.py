"""The session report: collected numbers equal the stamps, the page is self-contained and
states them, the geometry survives packing, mesh topology and truth figures are right.

The browser checks are in ``test_report_browser.py``.
"""

from __future__ import annotations

import base64
import html
import json
import re
from pathlib import Path

import numpy as np
import pytest
from support import copy_session
from typer.testing import CliRunner

from capture.sim.truth import find_truth
from pipeline.formats.ply import read_ply, write_ply
from pipeline.mesh.display import cluster_vertices
from pipeline.report_html import ReportOptions, build_report, write_report
from pipeline.report_html.collect import collect, mesh_summary
from pipeline.report_html.figures import SHIFT_COLOURS_BGR, column_map, line_shift_detail, line_shift_map, svg_bars
from pipeline.report_html.viewer.scene import layer_json, quantise, view_clouds_layer


def stamp(session: Path, rel: str) -> dict:
    return json.loads((session / "work" / rel).read_text())


def page_numbers(text: str) -> dict[str, object]:
    """data-key → data-value (JSON) of every number on the page."""
    return {
        html.unescape(k): json.loads(html.unescape(v))
        for k, v in re.findall(r'data-key="([^"]+)" data-value="([^"]*)"', text)
    }


@pytest.fixture(scope="module")
def report(simplified_sample):
    """The sample session through simplify (its truth beside it) and its report, built once."""
    return build_report(simplified_sample, ReportOptions(truth=find_truth))


# -- collect ----------------------------------------------------------------------------------


def test_collect_copies_the_stamps(simplified_sample):
    s = collect(simplified_sample)
    assert list(s.stages) == ["decode", "cloud", "register", "fuse", "simplify"]
    assert s.missing == ["mesh", "export", "render"]
    for d in s.decode:
        st = stamp(simplified_sample, f"decode/view-{d.view:03d}.stamp.json")
        assert d.observations == st["metrics"]["observations"] == len(d.obs_column)
        assert d.rejected == st["metrics"]["rejected"]
    for c in s.cloud:
        st = stamp(simplified_sample, f"cloud/view-{c.view:03d}.stamp.json")["metrics"]
        assert c.points == st["points"] and c.observations == st["observations"]
        # The reasons shown account for every observation that did not become a point.
        assert c.points + sum(c.dropped.values()) == c.observations
    decode_stamps = [stamp(simplified_sample, f"decode/view-{v:03d}.stamp.json") for v in s.views]
    run = s.stages["decode"]
    assert run.units == len(s.views)
    assert run.seconds == pytest.approx(sum(x["seconds"] for x in decode_stamps))
    assert run.peak_rss_mb == max(x["peak_rss_mb"] for x in decode_stamps)
    for name in ("register", "fuse", "simplify"):
        st = stamp(simplified_sample, f"{name}/stage.stamp.json")
        assert s.stages[name].metrics == st["metrics"] and s.stages[name].seconds == st["seconds"]
    poses = json.loads((simplified_sample / "work/register/poses.json").read_text())
    for mine, theirs in zip(s.registration.views, poses["views"]):
        assert mine["residual_rms_mm"] == theirs["residual_rms_mm"]
        assert mine["angle_correction_deg"] == theirs["angle_correction_deg"]
        np.testing.assert_array_equal(s.registration.matrices[theirs["index"]], theirs["matrix"])


def test_a_session_through_decode_only_says_what_is_missing(processed_sample, tmp_path):
    s = copy_session(processed_sample, tmp_path / "s", with_work=True)
    report = build_report(s, ReportOptions())
    assert report.summary.missing == ["register", "fuse", "simplify", "mesh", "export", "render"]
    assert "The register stage has not run." in report.html and "The fuse stage has not run." in report.html
    # Per-view clouds without poses cannot be placed together: the viewer has nothing to draw.
    assert report.layers == []


# -- the page ---------------------------------------------------------------------------------


def test_page_numbers_equal_the_stamps(report, simplified_sample):
    nums = page_numbers(report.html)
    for v in report.summary.views:
        d = stamp(simplified_sample, f"decode/view-{v:03d}.stamp.json")["metrics"]
        c = stamp(simplified_sample, f"cloud/view-{v:03d}.stamp.json")["metrics"]
        assert nums[f"decode.{v:03d}.observations"] == d["observations"]
        assert nums[f"cloud.{v:03d}.points"] == c["points"]
        assert nums[f"cloud.{v:03d}.below"] == c["below"]
    poses = json.loads((simplified_sample / "work/register/poses.json").read_text())
    for v in poses["views"]:
        assert nums[f"register.{v['index']:03d}.residual_rms_mm"] == v["residual_rms_mm"]
        assert nums[f"register.{v['index']:03d}.angle_refined_deg"] == v["angle_refined_deg"]
    assert nums["register.loop.misclosure_deg"] == poses["loop"]["misclosure_deg"]
    fuse = stamp(simplified_sample, "fuse/stage.stamp.json")
    simp = stamp(simplified_sample, "simplify/stage.stamp.json")
    assert nums["fuse.points"] == fuse["metrics"]["points"] and nums["fuse.band_um"] == fuse["metrics"]["band_um"]
    assert nums["simplify.ratio"] == simp["metrics"]["ratio"]
    assert nums["stage.fuse.seconds"] == fuse["seconds"] and nums["stage.simplify.peak_rss_mb"] == simp["peak_rss_mb"]
    # The text a person reads is the same number, rounded.
    m = re.search(r'data-key="simplify.points" data-value="\d+">([\d,]+)<', report.html)
    assert int(m.group(1).replace(",", "")) == simp["metrics"]["points"]


def test_page_is_one_self_contained_file(report, simplified_sample, tmp_path):
    text = report.html
    assert not re.search(r'<(script|img|link|iframe)[^>]+(src|href)="(?!data:)', text)
    assert "http://" not in text and "https://" not in text
    assert text.count("data:image/png;base64,") >= 2 * len(report.summary.views)  # column and line maps
    out, _ = write_report(copy_session(simplified_sample, tmp_path / "s", with_work=True), options=ReportOptions())
    assert out == tmp_path / "s" / "report.html" and out.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert [p.name for p in out.parent.iterdir() if ".tmp-" in p.name] == []


def test_cli_writes_the_report_and_names_a_bad_session(simplified_sample, tmp_path):
    from pipeline.cli import app

    runner = CliRunner()
    out = tmp_path / "r.html"
    res = runner.invoke(app, ["report", str(simplified_sample), "-o", str(out), "--no-truth", "--max-points", "5000"])
    assert res.exit_code == 0, res.output
    assert str(out) in res.output and "not run yet: mesh, export, render" in res.output
    assert page_numbers(out.read_text())["viewer.views.shown"] <= 5000
    res = runner.invoke(app, ["report", str(tmp_path / "nowhere")])
    assert res.exit_code == 2 and res.output.strip().startswith("error:") and "nowhere" in res.output
    assert not (tmp_path / "nowhere").exists()


# -- geometry for the viewer --------------------------------------------------------------------


def test_positions_survive_quantisation_and_base64(simplified_sample):
    p = read_ply(simplified_sample / "work/simplify/simplified.ply")["points"]
    codes, origin, step = quantise(p)
    assert np.max(np.abs(origin + codes * step - p)) <= 0.5 * step.max() + 1e-9
    assert step.max() < 0.005  # mm: under 5 µm over the bust
    from pipeline.report_html.viewer.scene import Layer

    packed = layer_json(Layer("c", "c", "points", p, len(p), len(p)))
    back = np.frombuffer(base64.b64decode(packed["positions"]), "<u2").reshape(-1, 3)
    np.testing.assert_array_equal(back, codes)


def test_view_clouds_are_thinned_evenly_and_placed_by_their_poses(simplified_sample):
    s = collect(simplified_sample)
    clouds = {v: read_ply(simplified_sample / f"work/cloud/view-{v:03d}.ply") for v in s.views}
    layer = view_clouds_layer(clouds, s.registration.matrices, max_points=20_000)
    assert layer.total == sum(len(c["points"]) for c in clouds.values())
    assert abs(layer.shown - 20_000) <= len(s.views)
    for view, _, count in layer.ranges:
        assert count == pytest.approx(len(clouds[view]["points"]) * 20_000 / layer.total, abs=1)
    # Registered views overlap: a point of view 1 lies within a few spacings of view 0's points.
    from scipy.spatial import cKDTree

    (v0, f0, c0), (v1, f1, c1) = layer.ranges[:2]
    d, _ = cKDTree(layer.positions[f0 : f0 + c0]).query(layer.positions[f1 : f1 + c1])
    assert np.median(d) < 2.0


def test_vertex_clustering_meets_the_face_budget():
    from capture.sim.bust import make_bust_mesh

    mesh = make_bust_mesh(2.0)
    v, f = cluster_vertices(np.asarray(mesh.vertices), np.asarray(mesh.faces), 4.0)
    assert len(f) < len(mesh.faces) / 2 and f.max() < len(v)
    assert np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]))
    from pipeline.report_html.viewer.scene import mesh_layer

    layer = mesh_layer(mesh.vertices, mesh.faces, max_faces=10_000)
    assert layer.shown <= 10_000 and layer.total == len(mesh.faces) and layer.decimated


# -- mesh topology and figures -------------------------------------------------------------------


def test_mesh_summary_finds_holes(tmp_path):
    from capture.sim.bust import make_bust_mesh

    mesh = make_bust_mesh(2.0)
    write_ply(tmp_path / "closed.ply", mesh.vertices, faces=mesh.faces)
    closed = mesh_summary(tmp_path / "closed.ply")
    assert closed.watertight and closed.holes == 0 and closed.components == 1 and closed.edge_manifold
    assert closed.area_mm2 == pytest.approx(mesh.area, rel=1e-9)
    # Remove every face around the lowest and the highest vertex: two holes.
    faces = np.asarray(mesh.faces)
    a, b = np.argmin(mesh.vertices[:, 2]), np.argmax(mesh.vertices[:, 2])
    keep = ~np.any((faces == a) | (faces == b), axis=1)
    write_ply(tmp_path / "open.ply", mesh.vertices, faces=faces[keep])
    holed = mesh_summary(tmp_path / "open.ply")
    assert not holed.watertight and holed.holes == 2 and holed.boundary_edges > 0


def test_column_and_line_shift_maps():
    preview = np.full((4, 6), -1, np.int16)
    preview[1:3, 1:5] = [[0, 100, 400, 799], [0, 100, 400, 799]]
    cmap = column_map(preview, 800)
    assert tuple(cmap[0, 0]) == (238, 238, 238) and not np.array_equal(cmap[1, 1], cmap[1, 4])
    xy = np.array([[10.0, 12.0], [30.0, 20.0]], np.float32)
    pic = line_shift_map((32, 48), preview, 8, xy, np.array([3, 13], np.int32))
    assert tuple(pic[12, 10]) == tuple(SHIFT_COLOURS_BGR[3]) and tuple(pic[20, 30]) == tuple(SHIFT_COLOURS_BGR[5])
    assert tuple(pic[0, 0]) == (238, 238, 238) and tuple(pic[12, 16]) == (70, 70, 70)
    detail = line_shift_detail(
        np.array([[100.0, 50.0], [101.0, 50.0], [300.0, 50.0]], np.float32),
        np.array([8, 9, 10], np.int32),
        size=(20, 10),
    )
    # Centred on the median observation (101, 50): (100, 50) lands at (9, 5), (300, 50) outside.
    assert tuple(detail[5, 9]) == tuple(SHIFT_COLOURS_BGR[0]) and tuple(detail[5, 10]) == tuple(SHIFT_COLOURS_BGR[1])
    assert int((detail != 238).any(axis=2).sum()) == 2
    svg = svg_bars(["a", "b"], [1.0, -2.0], "µm", "t", signed=True)
    assert 'data-value="1.0"' in svg and 'data-value="-2.0"' in svg


# -- truth ------------------------------------------------------------------------------------------


def test_truth_figures_agree_with_the_accuracy_bench(report, simplified_sample):
    from capture.sim.accuracy import cloud_accuracy

    t = report.truth
    assert t is not None and len(t.views) == len(report.summary.views)
    bench = {r["view"]: r for r in cloud_accuracy(simplified_sample)}
    for row in t.views:
        # The report measures a 50 k sample (here: every point, the sample views are smaller).
        assert row["median_um"] == pytest.approx(bench[row["view"]]["median_um"], rel=0.05)
        assert row["completeness"] == pytest.approx(bench[row["view"]]["completeness"], abs=0.02)
    # Registration against the truth: the sample's registered views sit within 0.1 mm of their true poses.
    assert all(r["displacement_um"] < 100 for r in t.registration)
    simplified = read_ply(simplified_sample / "work/simplify/simplified.ply")["points"]
    assert t.simplified_error_mm.shape == (len(simplified),)
    assert t.merged["simplified"]["median_um"] < 40  # measured 18.1 µm on the sample
    assert 'id="truth"' in report.html and "data:image/png" in report.html.split('id="truth"')[1]


def test_layer_thickness_sees_a_seam_and_ignores_curvature():
    from pipeline.report_html.layers import layer_thickness

    rng = np.random.default_rng(4)

    def sphere_patch(n, radius, noise_mm, shift_mm=0.0):
        # Points on a 20 mm-radius sphere cap around +z, pushed out by shift_mm, with noise.
        xy = rng.uniform(-6, 6, (n, 2))
        z = np.sqrt(radius**2 - (xy**2).sum(axis=1))
        p = np.column_stack([xy, z])
        normal = p / radius
        return p + normal * (shift_mm + rng.normal(0, noise_mm, n)[:, None]), normal

    a, _ = sphere_patch(40_000, 20.0, 0.010)
    b, _ = sphere_patch(40_000, 20.0, 0.010, shift_mm=0.060)  # a second view 60 µm off: a seam
    fused, normals = sphere_patch(40_000, 20.0, 0.010, shift_mm=0.030)  # one layer in the middle
    t = layer_thickness([a, b], fused, normals, np.ones(len(fused), bool), spacing_mm=0.06, places=500)
    # Before: noise and half the seam, sqrt(10² + 30²) ≈ 31.6 µm; after: the noise, 10 µm.
    assert t.before_median_um == pytest.approx(31.6, rel=0.1)
    assert t.after_median_um == pytest.approx(10.0, rel=0.1)
    assert t.radius_mm == pytest.approx(0.3) and t.places == 500
