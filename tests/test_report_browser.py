"""The report in a real browser: headless Chromium (Debian's ``chromium``) driven by Playwright.

The page loads from a file URL with no console errors, the WebGL viewer draws (the canvas
is not blank), the mode buttons switch modes (the pictures differ and the viewer's state
says so), dragging turns the view and "Reset view" undoes it, and the numbers on the page
equal the stamps. Without Chromium the test FAILS (CI must have it); set
``P3D_NO_BROWSER=1`` to skip it on a developer machine. ``P3D_CHROMIUM`` names another binary.
"""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest
from support import copy_session

from pipeline.formats.ply import write_ply
from pipeline.report_html import ReportOptions, write_report
from pipeline.report_html.browser import CHROMIUM_ARGS, chromium_executable


def chromium_path() -> str:
    if os.environ.get("P3D_NO_BROWSER") == "1":
        pytest.skip("P3D_NO_BROWSER=1: browser test skipped on request")
    path = chromium_executable()
    if path is None:
        pytest.fail(
            "Chromium not found (looked at $P3D_CHROMIUM, chromium on the PATH, /usr/bin/chromium): "
            "install Debian's chromium package (make system-deps), or set P3D_NO_BROWSER=1 to skip "
            "this test on a developer machine"
        )
    return path


def open_page(context, url: str) -> tuple[object, list[str]]:
    """A new page at ``url`` and the list its console errors, page errors and outside requests go to."""
    page = context.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on(
        "request",
        lambda r: errors.append(f"network request: {r.url}") if not r.url.startswith(("file:", "data:")) else None,
    )
    page.goto(url)
    return page, errors


@pytest.fixture(scope="module")
def chromium(tmp_path_factory):
    """A headless Chromium context (fresh profile), WebGL on SwiftShader."""
    path = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("the playwright package is missing: pip install -e '.[test]'")
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=path,
            args=CHROMIUM_ARGS,
            headless=True,
            viewport={"width": 1280, "height": 900},
        )
        yield context
        context.close()


@pytest.fixture(scope="module")
def browser_page(chromium, simplified_sample, tmp_path_factory):
    """(page, console errors, session) for the sample's report with a mesh beside its clouds."""
    from capture.sim.bust import make_bust_mesh

    session = copy_session(simplified_sample, tmp_path_factory.mktemp("browser") / "s", with_work=True, with_truth=True)
    mesh = make_bust_mesh(2.0)  # a closed bust in the object frame stands in for the mesh stage
    write_ply(session / "work" / "mesh" / "mesh.ply", mesh.vertices, faces=mesh.faces)
    out, _ = write_report(session, options=ReportOptions())
    page, errors = open_page(chromium, out.as_uri())
    page.wait_for_function("() => window.p3dViewer && window.p3dViewer.frames > 0", timeout=30_000)
    yield page, errors, session
    page.close()


def canvas_picture(page) -> np.ndarray:
    png = page.locator("#p3d-viewer canvas").screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.int16)


def settle(page) -> dict:
    page.wait_for_function("() => !window.p3dViewer.state().pending && !window.p3dViewer.state().interacting")
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
    return page.evaluate("() => window.p3dViewer.state()")


def drawn_share(picture: np.ndarray) -> float:
    """Share of the canvas whose colour differs from the background (the corner pixel)."""
    return float(np.mean(np.abs(picture - picture[2, 2]).sum(axis=2) > 30))


def test_page_loads_from_a_file_without_errors_and_draws(browser_page):
    page, errors, _ = browser_page
    state = settle(page)
    assert state["webgl"] and state["mode"] == "surface" and state["drawn"]["triangles"] > 0, state
    assert drawn_share(canvas_picture(page)) > 0.05
    assert errors == []


def test_mode_buttons_switch_modes(browser_page):
    page, errors, _ = browser_page
    pictures = {}
    for mode in ("points", "wireframe", "surface"):
        page.click(f'button[data-mode="{mode}"]')
        state = settle(page)
        assert state["mode"] == mode, state
        assert page.get_attribute("#p3d-viewer", "data-mode") == mode
        assert page.get_attribute(f'button[data-mode="{mode}"]', "aria-pressed") == "true"
        pictures[mode] = canvas_picture(page)
        assert drawn_share(pictures[mode]) > 0.05, mode
    assert state["drawn"]["triangles"] > 0
    for a, b in (("points", "wireframe"), ("wireframe", "surface"), ("points", "surface")):
        assert np.mean(np.abs(pictures[a] - pictures[b])) > 2.0, (a, b)
    # Per-view colours on the registered clouds differ from their grey.
    page.click('button[data-mode="points"]')
    page.click('button[data-layer="views"]')
    page.click('button[data-colour="grey"]')
    settle(page)
    grey = canvas_picture(page)
    page.click('button[data-colour="view"]')
    state = settle(page)
    assert state["colour"] == "view" and state["drawn"]["points"] > 0
    coloured = canvas_picture(page)
    saturation = lambda im: np.mean(im.max(axis=2) - im.min(axis=2))  # noqa: E731
    assert saturation(coloured) > saturation(grey) + 2
    assert errors == []


def test_drag_turns_the_view_and_reset_restores_it(browser_page):
    page, _, _ = browser_page
    page.click('button[data-action="reset"]')
    before = settle(page)
    start = canvas_picture(page)
    box = page.locator("#p3d-viewer canvas").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 150, y + 20, steps=5)
    page.mouse.up()
    turned = settle(page)
    assert turned["camera"]["yaw"] != before["camera"]["yaw"]
    assert np.mean(np.abs(canvas_picture(page) - start)) > 1.0
    page.mouse.wheel(0, -400)
    assert settle(page)["camera"]["distance"] < turned["camera"]["distance"]
    page.click('button[data-action="reset"]')
    assert settle(page)["camera"] == before["camera"]


def test_numbers_on_the_page_match_the_stamps(browser_page):
    page, _, session = browser_page
    nums = page.evaluate("""() => Object.fromEntries([...document.querySelectorAll('[data-key]')]
                             .filter(e => e.dataset.value !== undefined)
                             .map(e => [e.dataset.key, JSON.parse(e.dataset.value)]))""")
    work = session / "work"
    for v in range(8):
        decode = json.loads((work / f"decode/view-{v:03d}.stamp.json").read_text())
        cloud = json.loads((work / f"cloud/view-{v:03d}.stamp.json").read_text())
        assert nums[f"decode.{v:03d}.observations"] == decode["metrics"]["observations"]
        assert nums[f"stage.decode.{v:03d}.seconds"] == decode["seconds"]
        assert nums[f"cloud.{v:03d}.points"] == cloud["metrics"]["points"]
    poses = json.loads((work / "register/poses.json").read_text())
    for v in poses["views"]:
        assert nums[f"register.{v['index']:03d}.angle_correction_deg"] == v["angle_correction_deg"]
    for name in ("register", "fuse", "simplify"):
        st = json.loads((work / f"{name}/stage.stamp.json").read_text())
        assert nums[f"stage.{name}.seconds"] == st["seconds"]
        assert nums[f"stage.{name}.peak_rss_mb"] == st["peak_rss_mb"]
    simp = json.loads((work / "simplify/stage.stamp.json").read_text())["metrics"]
    assert nums["simplify.points"] == simp["points"] and nums["simplify.ratio"] == simp["ratio"]
    # What the viewer says it shows is what it draws.
    page.click('button[data-mode="points"]')
    page.click('button[data-layer="views"]')
    assert settle(page)["drawn"]["points"] == nums["viewer.views.shown"]
    text = page.inner_text("#p3d-viewer .viewer-note")
    assert f"{nums['viewer.views.shown']:,}" in text


def test_a_session_through_cloud_only_opens_cleanly(chromium, processed_sample, tmp_path):
    session = copy_session(processed_sample, tmp_path / "s", with_work=True)
    out, _ = write_report(session, options=ReportOptions())
    page, errors = open_page(chromium, out.as_uri())
    page.wait_for_function("() => window.p3dViewer !== undefined", timeout=30_000)
    assert page.evaluate("() => window.p3dViewer.state().mode") is None
    assert "Nothing to show in 3-D yet" in page.inner_text("#p3d-viewer .viewer-note")
    assert page.is_disabled('button[data-mode="surface"]') and page.is_disabled('button[data-mode="points"]')
    assert "The register stage has not run." in page.inner_text("#register")
    assert errors == []
    page.close()


def test_a_merge_report_colours_each_pass(chromium, whole_merge, tmp_path):
    """The merge's page: "Per pass" paints the upright pass blue and the flipped one orange (the
    viewer's palette), the legend names both, and "Natural" takes the colours away again."""
    out, _ = whole_merge
    path, _ = write_report(out, tmp_path / "merge.html", ReportOptions())
    page, errors = open_page(chromium, path.as_uri())
    page.wait_for_function("() => window.p3dViewer && window.p3dViewer.frames > 0", timeout=30_000)

    def hues() -> tuple[float, float]:
        pic = canvas_picture(page)  # BGR
        b, r = pic[..., 0], pic[..., 2]
        return float(np.mean(b > r + 50)), float(np.mean(r > b + 80))

    page.click("button[data-mode=points]")
    page.click("button[data-colour=pass]")
    state = settle(page)
    assert state["layer"] == "passes" and state["colour"] == "pass", state
    legend = page.inner_text(".viewer-legend")
    assert "upright" in legend and "flipped" in legend, legend
    blue, orange = hues()
    assert blue > 0.01 and orange > 0.01, (blue, orange)
    page.click("button[data-colour=grey]")
    assert settle(page)["colour"] == "grey"
    assert max(hues()) < 0.002
    assert errors == []
    page.close()
