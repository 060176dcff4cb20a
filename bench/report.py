"""Size and opening time of the session report against the targets (< 30 MB, < 5 s in Chromium).

    .venv/bin/python -m bench.report [SESSION] [--runs N] [--out FILE]

SESSION defaults to ``build/bench/full-8v`` (the 8-view full-resolution virtual session,
processed through whatever stages have run). The report is written to ``--out`` (default
``build/bench/report-full-8v.html``), never into the session. Opening is timed in headless
Chromium with SwiftShader (software WebGL, as in the browser test): from navigation to
the viewer's first drawn frame, in a fresh profile each run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from bench.results import Results, Target

ROOT = Path(__file__).resolve().parent.parent
SIZE_TARGET_MB = 30.0
OPEN_TARGET_S = 5.0


def open_times(path: Path, runs: int) -> list[dict]:
    """Per run: seconds from navigation to the first frame, and to the load event (Python's clock)."""
    from playwright.sync_api import sync_playwright

    from pipeline.report_html.browser import CHROMIUM_ARGS, chromium_executable

    chromium = chromium_executable()
    if chromium is None:
        raise SystemExit("Chromium not found: install Debian's chromium package or set P3D_CHROMIUM")
    out = []
    with sync_playwright() as p:
        for _ in range(runs):
            with tempfile.TemporaryDirectory() as profile:
                context = p.chromium.launch_persistent_context(
                    profile,
                    executable_path=chromium,
                    args=CHROMIUM_ARGS,
                    headless=True,
                    viewport={"width": 1280, "height": 900},
                )
                page = context.new_page()
                errors: list[str] = []
                # The handlers run only while this page is open, inside this iteration.
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)  # noqa: B023
                page.on("pageerror", lambda e: errors.append(str(e)))  # noqa: B023
                started = time.perf_counter()
                page.goto(path.resolve().as_uri(), wait_until="load", timeout=120_000)
                loaded = time.perf_counter() - started
                page.wait_for_function("() => window.p3dViewer && window.p3dViewer.presentedMs > 0", timeout=120_000)
                polled = time.perf_counter() - started
                state = page.evaluate("() => window.p3dViewer.state()")
                out.append(
                    {
                        "load_s": loaded,
                        "polled_s": polled,
                        "drawn_s": state["presentedMs"] / 1e3,
                        "first_frame_s": state["firstFrameMs"] / 1e3,
                        "setup_ms": state["setupMs"],
                        "errors": errors,
                        "mode": state["mode"],
                    }
                )
                context.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session", nargs="?", default=str(ROOT / "build" / "bench" / "full-8v"))
    ap.add_argument("--runs", type=int, default=3, help="How many times to open the page.")
    ap.add_argument("--out", default=None, help="Where to write the report.")
    args = ap.parse_args()

    from capture.sim.truth import find_truth
    from pipeline.report_html import ReportOptions, write_report

    session = Path(args.session)
    out = Path(args.out) if args.out else ROOT / "build" / "bench" / f"report-{session.name}.html"
    started = time.perf_counter()
    path, report = write_report(session, out, ReportOptions(truth=find_truth))
    build_s = time.perf_counter() - started
    size_mb = path.stat().st_size / 1e6
    runs = open_times(path, args.runs)

    layers = ", ".join(f"{x['label']} {x['shown']:,}/{x['total']:,}" for x in report.layers)
    print(f"report of {session} → {path}")
    print(f"stages: {', '.join(report.summary.stages)}; not run: {', '.join(report.summary.missing) or 'none'}")
    print(f"viewer layers (shown/total): {layers}")
    print()
    print("| what | measured | target |")
    print("|---|---|---|")
    print(f"| file size | {size_mb:.1f} MB | < {SIZE_TARGET_MB:.0f} MB |")

    def median(key: str) -> float:
        values = sorted(r[key] for r in runs)
        return values[len(values) // 2]

    drawn = sorted(r["drawn_s"] for r in runs)
    print(
        f"| open to the first frame on screen (median of {len(runs)}; min–max) | {median('drawn_s'):.2f} s "
        f"({drawn[0]:.2f}–{drawn[-1]:.2f}) | < {OPEN_TARGET_S:.0f} s |"
    )
    print(f"| … page load event | {median('load_s'):.2f} s | |")
    print(f"| … viewer set-up (base64 decode, normals, upload) | {median('setup_ms'):.0f} ms | |")
    print(f"| … first frame issued | {median('first_frame_s'):.2f} s | |")
    print(f"| … seen by the test driver (Playwright polls once per frame) | {median('polled_s'):.2f} s | |")
    print(f"| building the report (Python) | {build_s:.1f} s | |")
    errors = sorted({e for r in runs for e in r["errors"]})
    print(f"| console errors | {len(errors)} | 0 |")
    for e in errors:
        print("  ", e)
    results = Results(
        "report",
        "make bench-stages",
        [
            Target("size_mb", "<", SIZE_TARGET_MB),
            Target("open_s", "<", OPEN_TARGET_S),
            Target("console_errors", "<=", 0),
        ],
    )
    for key, value in (
        ("size_mb", size_mb),
        ("open_s", median("drawn_s")),
        ("load_s", median("load_s")),
        ("build_s", build_s),
        ("console_errors", len(errors)),
        ("runs", len(runs)),
    ):
        results.figure(key, value)
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
