"""``p3d verify``: run decode and cloud, evaluate every view, write ``work/verify/``.

Outputs (each written to a temporary name and renamed; ``verify.json`` last, so a
``verify.json`` always has its maps beside it)::

    work/verify/residuals-view-NNN[-a|-b].png   residual map of each fitted feature
    work/verify/verify.json                     the quantities, their MPEs, pass/fail
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

from pipeline.cache import write_bytes_atomic, write_json_atomic
from pipeline.errors import StageError
from pipeline.session import Session, view_name

VERIFY_FORMAT = "p3d-verify/1"


def session_artefact(session: Session):
    """The typed artefact of the session's session.json (SessionError if absent or unknown)."""
    from pipeline.metrology.artefact import parse_artefact

    extra = session.manifest.model_extra or {}
    return parse_artefact(extra.get("artefact"), session.manifest_path)


def verify_dir(session: Session) -> Path:
    return session.work_dir / "verify"


def run_verify(
    path: Path | str,
    profile: str | None = None,
    sets: Sequence[str] = (),
    force: bool = False,
    calibration: Path | str | None = None,
    progress=None,
) -> tuple[Path, dict[str, Any]]:
    """Verify the session at ``path``; returns (verify.json's path, its content).

    The artefact is read and the config resolved before anything runs, so a bad session
    writes nothing. Raises SessionError / ConfigError / StageError.
    """
    import cv2

    from pipeline import actions
    from pipeline.formats.ply import read_ply
    from pipeline.metrology.maps import camera_view_map
    from pipeline.metrology.verify import verify_view

    session = actions.open_session(path, calibration)
    artefact = session_artefact(session)
    config = actions.session_config(session, profile, list(sets))
    params = config.verify
    started = time.perf_counter()
    actions.run(
        path,
        ["decode", "cloud"],
        profile=profile,
        sets=list(sets),
        force=force,
        calibration=calibration,
        progress=progress,
    )
    views: list[dict[str, Any]] = []
    pictures: dict[str, bytes] = {}
    for index in session.view_indices():
        cloud_path = session.stage_dir("cloud") / f"view-{view_name(index)}.ply"
        cloud = read_ply(cloud_path)
        points = cloud.get("points")
        if points is None:
            raise StageError("the cloud holds no points", cloud_path)
        record, feats = verify_view(points, artefact, params, str(cloud_path))
        maps = []
        for k, f in enumerate(feats):
            suffix = "" if len(feats) == 1 else f"-{'ab'[k]}"
            name = f"residuals-view-{view_name(index)}{suffix}.png"
            title = f"view {view_name(index)}{suffix}: residual, {len(f.indices)} points"
            img = camera_view_map(points[f.indices], f.residuals, params.map_limit_um, title)
            ok, data = cv2.imencode(".png", img)
            if not ok:  # pragma: no cover
                raise StageError("could not encode the residual map", name)
            pictures[name] = data.tobytes()
            maps.append(name)
        views.append({"view": index, "cloud": session.relative(cloud_path), "maps": maps, **record})
    if not views:
        raise StageError("the session has no views to verify", session.views_dir)
    result = {
        "format": VERIFY_FORMAT,
        "artefact": artefact.model_dump(mode="json"),
        "guideline": "VDI/VDE 2634 Part 2 (2012): PF, PS on a sphere, SD on a ball bar, F on a plane",
        "params": params.model_dump(mode="json"),
        "views": views,
        "pass": all(v["pass"] for v in views),
        "seconds": round(time.perf_counter() - started, 3),
    }
    folder = verify_dir(session)
    for name, png in pictures.items():
        write_bytes_atomic(folder / name, png, durable=False)
    out = folder / "verify.json"
    write_json_atomic(out, result)
    return out, result


QUANTITY_NAMES = {
    "PF": "probing error, form",
    "PS": "probing error, size",
    "SD": "sphere-spacing error",
    "F": "flatness measurement error",
}


def quantity_rows(result: dict[str, Any]) -> list[tuple[str, str, float, float, bool]]:
    """(view, quantity, value µm, MPE µm, pass) for every quantity of a verify.json."""
    rows = []
    for v in result["views"]:
        for key, value in v.items():
            if isinstance(value, dict) and "mpe_um" in value:
                rows.append((view_name(v["view"]), key, value["value_um"], value["mpe_um"], value["pass"]))
    return rows


# --- p3d compare ----------------------------------------------------------------------------
COMPARE_FORMAT = "p3d-compare/1"
#: compare.scan → (the stage to run up to, its output's path under work/).
_SCAN_SOURCES = {
    "fused": ("fuse", "fuse/fused.ply"),
    "simplified": ("simplify", "simplify/simplified.ply"),
    "mesh": ("mesh", "mesh/mesh.ply"),
}


def compare_dir(session: Session) -> Path:
    return session.work_dir / "compare"


def run_compare(
    path: Path | str,
    reference_path: Path | str,
    units: str = "mm",
    profile: str | None = None,
    sets: Sequence[str] = (),
    force: bool = False,
    calibration: Path | str | None = None,
    progress=None,
) -> tuple[Path, dict[str, Any]]:
    """Compare the session's scan with a reference model; returns (compare.json's path, content).

    The reference is read and checked (format, triangles, units against the scan) before
    anything is written; a reference that does not overlap the scan writes nothing either.
    """
    import cv2
    import numpy as np

    from pipeline import actions
    from pipeline.formats.ply import read_ply
    from pipeline.metrology.compare import MeshDistance, compare_points
    from pipeline.metrology.maps import histogram
    from pipeline.metrology.reference import check_units, read_reference, units_scale
    from pipeline.report_html.figures import error_map

    session = actions.open_session(path, calibration)
    config = actions.session_config(session, profile, list(sets))
    params = config.compare
    units_scale(units)
    reference = read_reference(reference_path, units)  # before any stage runs: a bad file computes nothing
    started = time.perf_counter()
    stage, rel = _SCAN_SOURCES[params.scan]
    from pipeline.stages import select_stages

    actions.run(
        path,
        select_stages(None, stage),
        profile=profile,
        sets=list(sets),
        force=force,
        calibration=calibration,
        progress=progress,
    )
    scan_path = session.work_dir / rel
    scan = read_ply(scan_path)
    points = scan.get("points")
    if points is None or len(points) == 0:
        raise StageError("the scan holds no points", scan_path)
    check_units(reference, points, units)
    distance = MeshDistance(reference.vertices, reference.faces)
    result = compare_points(points, distance, reference.vertices, params, where=str(reference.path))
    limit = params.map_limit_um
    pictures = {
        "deviation-map.png": error_map(result.aligned, result.deviation_mm, limit),
        "histogram.png": histogram(result.deviation_mm * 1e3, params.tolerance_um, limit),
    }
    encoded = {}
    for name, img in pictures.items():
        ok, data = cv2.imencode(".png", img)
        if not ok:  # pragma: no cover
            raise StageError("could not encode a picture", name)
        encoded[name] = data.tobytes()
    out = {
        "format": COMPARE_FORMAT,
        "reference": str(Path(reference_path).resolve()),
        "units": units,
        "reference_triangles": len(reference.faces),
        "scan": session.relative(scan_path),
        "scan_kind": params.scan,
        "params": params.model_dump(mode="json"),
        "alignment": {
            "matrix": np.round(result.alignment.matrix, 12).tolist(),
            "iterations": result.alignment.iterations,
            "rms_um": result.alignment.rms_um,
            "pairs": result.alignment.pairs,
            "overlap": result.overlap,
        },
        "deviation": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in result.summary.items()},
        "pictures": list(encoded),
        "deviations_file": "deviations.npz",
        "seconds": round(time.perf_counter() - started, 3),
    }
    from pipeline.cache import write_npz_atomic

    folder = compare_dir(session)
    write_npz_atomic(
        folder / "deviations.npz",
        points=result.aligned.astype(np.float32),
        deviation_mm=result.deviation_mm.astype(np.float32),
    )
    for name, png in encoded.items():
        write_bytes_atomic(folder / name, png, durable=False)
    final = folder / "compare.json"
    write_json_atomic(final, out)
    return final, out
