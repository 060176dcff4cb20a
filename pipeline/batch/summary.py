"""A finished batch for people: the summary table's rows and ``batch.html``.

Key figures come from the stamps on disk (their metrics), so a unit that was fresh shows the
figures of the run that computed it.
"""

from __future__ import annotations

import html
import os
from pathlib import Path

from pipeline.batch.run import BatchResult
from pipeline.registry import STAGES
from pipeline.stages import read_stamp, units_of

#: The figures of a stage that say whether a session went well: (metric, label, how the
#: views' values combine). A stage not named shows the first of ``_FALLBACK`` it has.
KEY_FIGURES: dict[str, tuple[tuple[str, str, str], ...]] = {
    "decode": (("observations", "observations", "sum"),),
    "cloud": (("points", "points", "sum"),),
    "register": (
        ("registered", "views registered", "one"),
        ("max_residual_rms_mm", "worst residual rms, mm", "one"),
        ("loop_misclosure_deg", "loop misclosure, °", "one"),
    ),
    "fuse": (("points", "fused points", "one"), ("band_um", "band, µm", "one")),
}
_FALLBACK = ("points", "faces", "vertices", "triangles")


def summary_rows(result: BatchResult) -> list[list[str]]:
    """Session × stage: computed, fresh, failed (skipped counts as failed: it did not run), and
    the seconds its computed units worked; a session that failed before any unit, one row."""
    rows = []
    for i, plan in enumerate(result.plans):
        if plan.error:
            rows.append([str(plan.path), "(all)", "0", "0", "-", "-", plan.error])
            continue
        for stage in dict.fromkeys(u.stage for u in plan.units):
            mine = [o for o in result.outcomes if o.session == i and o.stage == stage]
            count = {s: sum(o.status == s for o in mine) for s in ("computed", "fresh", "failed", "skipped")}
            failed = next((o for o in mine if o.status == "failed"), None)
            note = f"{failed.name}: {failed.error}" if failed else ("upstream failed" if count["skipped"] else "")
            seconds = sum(o.seconds for o in mine if o.status == "computed")
            rows.append(
                [
                    str(plan.path),
                    stage,
                    str(count["computed"]),
                    str(count["fresh"]),
                    str(count["failed"] + count["skipped"]),
                    f"{seconds:.2f}",
                    note,
                ]
            )
    return rows


SUMMARY_HEADER = ["session", "stage", "computed", "fresh", "failed", "seconds", "error"]


def key_figures(session_dir: Path) -> dict[str, str]:
    """Label → value of every stage's key figures, from the session's stamps (none: no entry)."""
    from pipeline.errors import P3dError
    from pipeline.session import Session

    try:
        session = Session(session_dir)
        views = session.view_indices()
    except P3dError:  # a session that cannot be read has no figures
        return {}
    figures: dict[str, str] = {}
    for name, spec in STAGES.items():
        stamps = [read_stamp(spec.stamp_path(session, v)) for v in units_of(spec, views)]
        metrics = [s.get("metrics", {}) for s in stamps if s is not None]
        if not metrics:
            continue
        wanted = KEY_FIGURES.get(name) or tuple((k, k, "one") for k in _FALLBACK if k in metrics[0])[:1]
        for key, label, how in wanted:
            values = [m[key] for m in metrics if isinstance(m.get(key), (int, float))]
            if values:
                value = sum(values) if how == "sum" else values[0]
                figures[f"{name}: {label}"] = f"{value:,}" if isinstance(value, int) else f"{value:.4g}"
    return figures


def batch_html(result: BatchResult, where: Path) -> str:
    """The page: every session with its outcome, a link to its report (when it has one) and its
    key figures; links are relative to ``where``, the folder the page is written to."""
    rows = []
    for i, plan in enumerate(result.plans):
        error = result.session_error(i)
        report = Path(plan.path) / "report.html"
        link = os.path.relpath(report, where) if report.is_file() else None
        name = html.escape(str(plan.path))
        title = f'<a href="{html.escape(link)}">{name}</a>' if link else name
        mine = [o for o in result.outcomes if o.session == i]
        done = (
            f"{sum(o.status == 'computed' for o in mine)} computed, {sum(o.status == 'fresh' for o in mine)} fresh"
            + (f", {sum(o.status in ('failed', 'skipped') for o in mine)} failed" if error else "")
        )
        state = f'<span class="bad">failed</span>: {html.escape(error)}' if error else '<span class="ok">ok</span>'
        figures = "".join(
            f"<li>{html.escape(k)}: <b>{html.escape(v)}</b></li>" for k, v in key_figures(Path(plan.path)).items()
        )
        rows.append(
            f"<tr><td>{title}{'' if link else ' <small>(no report: p3d report SESSION)</small>'}</td>"
            f"<td>{state}<br><small>{done}</small></td><td><ul>{figures}</ul></td></tr>"
        )
    failed = len(result.failed)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>p3d batch</title>
<style>body{{font-family:system-ui,sans-serif;margin:2em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:.4em .7em;vertical-align:top;text-align:left}}ul{{margin:0;padding-left:1.2em}}
.ok{{color:#070}}.bad{{color:#b00;font-weight:bold}}</style></head><body>
<h1>p3d batch</h1>
<p>{len(result.plans)} sessions, {len(result.plans) - failed} ok, {failed} failed; {len(result.outcomes)} units in
{result.seconds:.1f} s on {html.escape(result.cluster)}.</p>
<table><tr><th>session</th><th>outcome</th><th>key figures</th></tr>
{chr(10).join(rows)}
</table></body></html>
"""


def write_batch_html(result: BatchResult, path: Path) -> Path:
    """``batch.html`` at ``path``, written atomically."""
    from pipeline.cache import write_text_atomic

    path = Path(path)
    write_text_atomic(path, batch_html(result, path.absolute().parent))
    return path
