"""Read what the stages left in a session into a typed summary, computing nothing new.

Every number here is copied from a stage stamp (``work/<stage>/*.stamp.json``) or read
from a stage output; the page shows these numbers and the browser test checks the page
against the stamps. A stage that has not run is simply absent (``Summary.missing``).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import SessionError
from pipeline.registry import STAGES
from pipeline.session import Session, view_name

#: Stage order of the full pipeline, and the stages with one stamp per view (the registry's).
PIPELINE_ORDER = tuple(STAGES)
PER_VIEW = tuple(name for name, spec in STAGES.items() if spec.per_view)


@dataclass
class StageRun:
    """One stage's provenance: what ran, how long it took, how much memory it used.

    units : stamps found (views for a per-view stage, else 1).
    seconds : summed over the units, s. peak_rss_mb : the largest unit's peak, MB.
    per_view : view → (seconds, peak_rss_mb) for a per-view stage.
    """

    name: str
    version: str | None  #: the first 12 hex digits of the code digest its stamps record
    units: int
    seconds: float
    peak_rss_mb: float
    created: str
    metrics: dict[str, Any]
    output_sizes: dict[str, int]
    per_view: dict[int, tuple[float, float]] = field(default_factory=dict)


@dataclass
class ViewDecode:
    """Decode of one view (stamp metrics and the observations file).

    column_preview : (h, w) int16 projector column every ``preview_step`` pixels, -1 invalid.
    obs_xy : (n, 2) float32 camera pixel of each observation; obs_column : (n,) int32.
    """

    view: int
    angle_deg: float | None
    observations: int
    rejected: dict[str, int]
    valid_pixels: int
    image_shape: tuple[int, int]
    column_preview: np.ndarray
    preview_step: int
    obs_xy: np.ndarray
    obs_column: np.ndarray


@dataclass
class ViewCloud:
    """Cloud of one view: the points kept and why the others were dropped (stamp metrics)."""

    view: int
    observations: int
    points: int
    dropped: dict[str, int]


@dataclass
class Registration:
    """``work/register/poses.json``: per-view poses, the pair residuals and the loop.

    views : one dict per view (index, status, reason, angle_reported_deg, angle_refined_deg,
        angle_correction_deg, residual_rms_mm, overlap). matrices : view → (4, 4) camera→object.
    """

    views: list[dict[str, Any]]
    pairs: list[dict[str, Any]]
    loop: dict[str, Any]
    axis: dict[str, Any]
    matrices: dict[int, np.ndarray]
    mode: str
    method: str


@dataclass
class ExportFile:
    name: str
    size_bytes: int


@dataclass
class Summary:
    """Everything the page shows, read from one session.

    stages : the stages that have run (a stamp exists), in pipeline order.
    missing : the stages that have not, in pipeline order.
    calibration : flattened numeric quality figures found in calibration.json (none if the
        file holds only the model).
    calibration_report : the text report ``p3d calibrate`` wrote beside calibration.json
        (``<name>.report.txt``), or None; calibration_views its per-view reprojection RMS.
    """

    root: Path
    name: str
    manifest: dict[str, Any]
    views: list[int]
    angles_deg: dict[int, float | None]
    stages: dict[str, StageRun]
    missing: list[str]
    decode: list[ViewDecode]
    cloud: list[ViewCloud]
    registration: Registration | None
    calibration: dict[str, Any]
    exports: list[ExportFile]
    renders: list[Path]
    calibration_report: str | None = None
    calibration_views: list[dict[str, Any]] = field(default_factory=list)
    #: The pattern set with its parameters and image count (``pipeline.patterns``).
    pattern_set: str = ""

    def metrics(self, stage: str) -> dict[str, Any]:
        run = self.stages.get(stage)
        return run.metrics if run is not None else {}


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON file, or None when it is missing; a broken file is an error naming it."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise SessionError(f"cannot be read as JSON ({exc})", path) from None


def stage_run(session: Session, name: str, views: list[int]) -> StageRun | None:
    """The stamps of one stage folded into a :class:`StageRun`, or None if it never ran."""
    folder = session.stage_dir(name)
    if name in PER_VIEW:
        read = {v: read_json(folder / f"view-{view_name(v)}.stamp.json") for v in views}
        stamps = {v: s for v, s in read.items() if s is not None}
        if not stamps:
            return None
        first = next(iter(stamps.values()))
        sizes: dict[str, int] = {}
        for s in stamps.values():
            sizes.update(s.get("output_sizes", {}))
        return StageRun(
            name=name,
            version=(first.get("code") or "")[:12] or None,
            units=len(stamps),
            seconds=float(sum(s.get("seconds", 0.0) for s in stamps.values())),
            peak_rss_mb=float(max(s.get("peak_rss_mb", 0.0) for s in stamps.values())),
            created=max(s.get("created", "") for s in stamps.values()),
            metrics={},
            output_sizes=sizes,
            per_view={v: (float(s.get("seconds", 0.0)), float(s.get("peak_rss_mb", 0.0))) for v, s in stamps.items()},
        )
    stamp = read_json(folder / "stage.stamp.json")
    if stamp is None:
        return None
    return StageRun(
        name=name,
        version=(stamp.get("code") or "")[:12] or None,
        units=1,
        seconds=float(stamp.get("seconds", 0.0)),
        peak_rss_mb=float(stamp.get("peak_rss_mb", 0.0)),
        created=stamp.get("created", ""),
        metrics=stamp.get("metrics", {}) or {},
        output_sizes=stamp.get("output_sizes", {}) or {},
    )


def view_decode(session: Session, view: int, angle: float | None) -> ViewDecode | None:
    """A view's decode figures: counts from its stamp, pictures from its observations."""
    from pipeline.decode.observations import Observations

    stamp = read_json(session.stage_dir("decode") / f"view-{view_name(view)}.stamp.json")
    path = session.stage_dir("decode") / f"view-{view_name(view)}.npz"
    if stamp is None or not path.is_file():
        return None
    obs = Observations.load(path)
    m = stamp.get("metrics", {})
    return ViewDecode(
        view=view,
        angle_deg=angle,
        observations=int(m.get("observations", len(obs))),
        rejected={k: int(v) for k, v in (m.get("rejected") or obs.rejected).items()},
        valid_pixels=int(obs.valid_pixels),
        image_shape=obs.image_shape,
        column_preview=obs.column_preview,
        preview_step=obs.preview_step,
        obs_xy=np.column_stack([obs.x, obs.y]).astype(np.float32),
        obs_column=obs.column.astype(np.int32),
    )


#: Cloud stamp metrics that count observations dropped, and what each means on the page
#: (``outside_volume`` is the sum of the three volume reasons, so it is not listed).
CLOUD_DROPS = {
    "not_triangulated": "ray and plane did not meet",
    "outside_radius": "beyond the turntable's radius",
    "below": "below the table top (the table itself)",
    "above": "above the working height",
    "no_normal": "no normal (isolated)",
}


def view_cloud(session: Session, view: int) -> ViewCloud | None:
    stamp = read_json(session.stage_dir("cloud") / f"view-{view_name(view)}.stamp.json")
    if stamp is None:
        return None
    m = stamp.get("metrics", {})
    dropped = {k: int(m[k]) for k in CLOUD_DROPS if isinstance(m.get(k), (int, float))}
    if not m.get("no_normal_dropped", True):
        dropped.pop("no_normal", None)
    return ViewCloud(
        view=view, observations=int(m.get("observations", 0)), points=int(m.get("points", 0)), dropped=dropped
    )


def registration(session: Session) -> Registration | None:
    data = read_json(session.stage_dir("register") / "poses.json")
    if data is None:
        return None
    views, matrices = [], {}
    for v in data.get("views", []):
        row = {k: val for k, val in v.items() if k != "matrix"}
        views.append(row)
        if v.get("matrix") is not None:
            matrices[int(v["index"])] = np.asarray(v["matrix"], dtype=np.float64)
    return Registration(
        views=views,
        pairs=list(data.get("pairs", [])),
        loop=dict(data.get("loop", {})),
        axis=dict(data.get("axis", {})),
        matrices=matrices,
        mode=str(data.get("mode", "")),
        method=str(data.get("method", "")),
    )


def _numeric_leaves(value: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(value, dict):
        for k, v in value.items():
            out.update(_numeric_leaves(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        out[prefix] = value
    elif isinstance(value, list) and value and all(isinstance(v, (int, float)) for v in value) and len(value) <= 64:
        out[prefix] = value
    return out


#: Words in a calibration.json key that mark a quality figure rather than the model itself.
CALIBRATION_QUALITY_WORDS = ("rms", "reprojection", "error", "residual", "views_used", "boards")


def calibration_quality(session: Session) -> dict[str, Any]:
    """Reprojection errors and other quality figures that a calibration run stored in calibration.json.

    The model (K, dist, R, t, the axis) is not quality; any other key whose name holds one of
    :data:`CALIBRATION_QUALITY_WORDS` is, e.g. ``camera.rms_px`` or ``quality.per_view_rms_px``.
    """
    data = read_json(session.calibration_path) or {}
    leaves = _numeric_leaves(data)
    return {k: v for k, v in leaves.items() if any(w in k.lower() for w in CALIBRATION_QUALITY_WORDS)}


def calibration_report(session: Session) -> tuple[str | None, list[dict[str, Any]]]:
    """The calibration run's text report beside calibration.json, and its per-view rows.

    Rows come from the report's table ``view  kind  camera px  projector px  status``:
    {"view", "kind", "camera_px", "projector_px", "status"} (px None where "-").
    """
    cal = session.calibration_path
    path = cal.with_name(cal.stem + ".report.txt")
    if not path.is_file():
        return None, []
    text = path.read_text(encoding="utf-8", errors="replace")
    rows, in_table = [], False
    for line in text.splitlines():
        if line.startswith("view ") and "camera px" in line:
            in_table = True
            continue
        if in_table:
            m = re.match(r"^(\S+)\s+(free|table [+-]?[\d.]+°)\s+(\S+)\s+(\S+)\s+(.*)$", line)
            if not m:
                break
            px = [None if v == "-" else float(v) for v in (m.group(3), m.group(4))]
            rows.append(
                {
                    "view": m.group(1),
                    "kind": m.group(2),
                    "camera_px": px[0],
                    "projector_px": px[1],
                    "status": m.group(5).strip(),
                }
            )
    return text, rows


def exports(session: Session, run: StageRun | None) -> list[ExportFile]:
    """The export stage's files with the sizes its stamp recorded (or, without a stamp, none)."""
    if run is None:
        return []
    return [ExportFile(name=Path(rel).name, size_bytes=int(size)) for rel, size in sorted(run.output_sizes.items())]


def renders(session: Session, run: StageRun | None) -> list[Path]:
    """The render stage's pictures as its stamp lists them (older pictures of other settings are not
    shown); the contact sheet alone when there is one, since it holds every view."""
    if run is None:
        return []
    pngs = [session.root / rel for rel in sorted(run.output_sizes) if rel.endswith(".png")]
    pngs = [p for p in pngs if p.is_file()]
    sheet = [p for p in pngs if p.name == "contact-sheet.png"]
    return sheet or pngs


def collect(path: Path | str) -> Summary:
    """Read a session's stamps and outputs. Raises SessionError if it is not a session."""
    session = Session(path)
    manifest = session.manifest.model_dump(mode="json")
    views = session.view_indices()
    angles = {v: session.view_manifest(v).angle_deg for v in views}
    stages: dict[str, StageRun] = {}
    for name in PIPELINE_ORDER:
        run = stage_run(session, name, views)
        if run is not None:
            stages[name] = run
    decode = [d for d in (view_decode(session, v, angles[v]) for v in views) if d is not None]
    cloud = [c for c in (view_cloud(session, v) for v in views) if c is not None]
    cal_text, cal_views = calibration_report(session)
    return Summary(
        root=session.root,
        name=session.root.resolve().name,
        manifest=manifest,
        views=views,
        angles_deg=angles,
        stages=stages,
        missing=[n for n in PIPELINE_ORDER if n not in stages],
        decode=decode,
        cloud=cloud,
        registration=registration(session) if "register" in stages else None,
        calibration=calibration_quality(session),
        exports=exports(session, stages.get("export")),
        renders=renders(session, stages.get("render")),
        calibration_report=cal_text,
        calibration_views=cal_views,
        pattern_set=session.codec.describe(),
    )


@dataclass
class MeshSummary:
    """``work/mesh/mesh.ply`` measured here, beside what the mesh stage's stamp says.

    vertices : (v, 3) float64 mm; faces : (f, 3) int64. boundary_edges / nonmanifold_edges :
    edges with one face / more than two. holes : closed loops of boundary edges.
    """

    vertices: np.ndarray
    faces: np.ndarray
    watertight: bool
    edge_manifold: bool
    boundary_edges: int
    nonmanifold_edges: int
    holes: int
    components: int
    area_mm2: float
    #: (v, 3) uint8 sRGB vertex colours of a colour session (``pipeline.colour``), or None.
    rgb: np.ndarray | None = None


def mesh_summary(path: Path) -> MeshSummary | None:
    """Topology of a triangle mesh file (the mesh stage's own checks, :func:`pipeline.mesh.quality.topology`),
    or None if it is missing or holds no faces."""
    from pipeline.formats.ply import read_ply
    from pipeline.mesh.quality import topology

    if not path.is_file():
        return None
    data = read_ply(path)
    faces = data.get("faces")
    if faces is None or len(faces) == 0 or faces.shape[1] != 3:
        return None
    vertices = data["points"]
    top = topology(faces, len(vertices))
    tri = vertices[faces]
    area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    return MeshSummary(
        vertices=vertices,
        faces=faces,
        watertight=top["watertight"],
        edge_manifold=top["nonmanifold_edges"] == 0,
        boundary_edges=top["boundary_edges"],
        nonmanifold_edges=top["nonmanifold_edges"],
        holes=top["holes"],
        components=top["components"],
        area_mm2=area,
        rgb=ply_rgb(data),
    )


def ply_rgb(data: dict[str, np.ndarray]) -> np.ndarray | None:
    """(n, 3) uint8 sRGB from a read PLY's ``red, green, blue`` (a colour session's), or None."""
    if not {"red", "green", "blue"} <= data.keys():
        return None
    return np.column_stack([data["red"], data["green"], data["blue"]]).astype(np.uint8)
