"""The report's metrology section: ``work/verify/verify.json`` and ``work/compare/compare.json``
with their pictures, when ``p3d verify`` / ``p3d compare`` have run."""

from __future__ import annotations

import base64
import json
from pathlib import Path

from pipeline.report_html.sections import esc, section, table, verdict


def _img(path: Path, alt: str) -> str:
    if not path.is_file():
        return ""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f'<figure><img class="figure" src="data:image/png;base64,{data}" alt="{esc(alt)}"><figcaption>'
        f"{esc(alt)}</figcaption></figure>"
    )


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def verify_body(root: Path) -> str:
    folder = root / "work" / "verify"
    v = _read(folder / "verify.json")
    if v is None:
        return ""
    rows = []
    for view in v["views"]:
        feats = [view["sphere"]] if "sphere" in view else view.get("spheres") or [view.get("plane")]
        left = "/".join(str(f["excluded"]) for f in feats if f)
        pts = "/".join(str(f["points"]) for f in feats if f)
        for key, q in view.items():
            if isinstance(q, dict) and "mpe_um" in q:
                rows.append(
                    [
                        f"{view['view']:03d}",
                        esc(key),
                        f"{q['value_um']:+.1f}",
                        f"{q['mpe_um']:g}",
                        verdict(q["pass"], "pass", "fail"),
                        pts,
                        left,
                    ]
                )
    art = v["artefact"]
    sizes = ", ".join(f"{k} {val}" for k, val in art.items() if k != "type")
    body = table(["view", "quantity", "µm", "MPE µm", "", "points", "left out (largest 0.3 %)"], rows)
    for view in v["views"]:
        body += "".join(_img(folder / m, f"residuals of view {view['view']:03d} ({m})") for m in view.get("maps", []))
    return (
        f"<h3>Acceptance test: {esc(art['type'])} ({esc(sizes)}) — "
        f"{'pass' if v['pass'] else 'FAIL'}</h3><p>{esc(v['guideline'])}. PF and F are ranges of the residuals "
        f"after the largest {v['params']['exclude_fraction']:.1%} are left out; PS and SD are fitted minus "
        f"calibrated sizes.</p>" + body
    )


def compare_body(root: Path) -> str:
    folder = root / "work" / "compare"
    c = _read(folder / "compare.json")
    if c is None:
        return ""
    d = c["deviation"]
    rows = [
        [
            esc(Path(c["reference"]).name),
            f"{d['n']:,}",
            f"{d['median_um']:+.1f}",
            f"{d['rms_um']:.1f}",
            f"{d['p5_um']:+.1f} … {d['p95_um']:+.1f}",
            f"{d['within_tolerance']:.1%} (±{d['tolerance_um']:g} µm)",
            f"{c['alignment']['overlap']:.1%}",
        ]
    ]
    return (
        "<h3>Deviation from the reference model</h3>"
        + table(["reference", "points", "median µm", "RMS µm", "5–95 % µm", "within tolerance", "overlap"], rows)
        + "".join(_img(folder / p, p) for p in c.get("pictures", []))
    )


def metrology_section(root: Path) -> str:
    """The whole section ('' when neither has run)."""
    body = verify_body(Path(root)) + compare_body(Path(root))
    if not body:
        return ""
    return section(
        "metrology",
        "Metrology",
        "Acceptance test with artefacts (p3d verify) and deviation from a reference model (p3d compare).",
        body,
    )
