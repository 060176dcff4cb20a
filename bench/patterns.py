"""The pattern-set table: each pattern set (and a few phase-gray N, P) on one view of the virtual rig.

``python -m bench.patterns`` (``make bench-patterns``, part of ``make bench``) renders, where
missing, one full-resolution view (view 000 of the default rig, projector gamma 2.2) per
configuration under ``build/bench/patterns/`` (3–6 minutes each on 2 cores), then per
configuration: images per view, capture time at the device's 5 patterns a second, points
and their spacing, median / RMS distance to the true surface, the share beyond 0.5 mm,
completeness (share of the lit, visible true surface with a point within 0.5 mm), and the
time of read + decode + cloud against only reading the images (best of ``--repeat``,
alternating). Clouds are cropped at 0.5 mm above the table for every set (the default
1 mm leaves the object's lowest millimetre uncovered, the same for every set; the
completeness at the default crop is given too, and over the steeply lit surface alone: the
true samples the projector lights within 78° of their normal, which leaves out the grazed
surface whose pixels get under 3 grey levels of contrast). The targets of issue 16 stand beside the
phase-gray N = 8, P = 8 row; the exit status is non-zero when it misses one.

``--family`` (``make bench-patterns-family``) runs phase-gray N = 8, P = 8 instead on one
full-resolution view of each rig of ``bench.family.CONFIGS`` (rendered where missing under
``build/bench/patterns/family-*``, 1–4 minutes each), the same figures per rig with the
targets checked on every one; ``--held-out`` adds ``bench.family.HELD_OUT`` on its own line
(kept out of all tuning; its misses count too). Results: ``build/bench/results/patterns.json``
or ``patterns_family.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bench.one_view import read_only
from bench.results import Results, Target
from pipeline.cloud.build import build_cloud
from pipeline.cloud.params import CloudParams
from pipeline.decode.params import DecodeParams
from pipeline.geometry import object_from_camera, transform
from pipeline.metrics import SurfaceDistance, completeness, distance_summary
from pipeline.session import Session

ROOT = Path("build/bench/patterns")
RATE_HZ = 5.0
#: Cloud crop for every set (see the module docstring).
Z_MIN_MM = 0.5
DEFAULT_Z_MIN_MM = CloudParams().z_min_mm

#: Issue 16's targets for phase-gray, N = 8, P = 8 (18 images).
TARGETS = {"completeness": 0.995, "median_um": 8.0, "rms_um": 16.0, "beyond_share": 0.0005, "ratio": 1.5}
#: The same as bench.results targets on the figures this bench records.
RESULT_TARGETS = [
    Target("phase_gray_completeness_pct", ">=", 99.5),
    Target("phase_gray_median_um", "<=", 8.0),
    Target("phase_gray_rms_um", "<=", 16.0),
    Target("phase_gray_beyond_pct", "<=", 0.05),
    Target("phase_gray_speed_ratio", "<=", 1.5),
]
HEADER = [
    "set",
    "images",
    "capture at 5 fps",
    "points",
    "spacing mm",
    "median um",
    "RMS um",
    "beyond 0.5 mm",
    "completeness (default crop)",
    "completeness of the steeply lit surface (its share)",
    "read s",
    "read+decode+cloud s",
    "ratio",
    "misses",
]


@dataclass(frozen=True)
class Config:
    label: str
    pattern_set: str
    pattern: dict | None = None
    decode: dict | None = None  # DecodeParams overrides
    session: str = ""  # session folder name (configurations may share one)
    target: bool = False


CONFIGS = (
    Config("gray10-lineshift8 (original)", "gray10-lineshift8", session="gray10-lineshift8"),
    Config("gray-colrow-inv, stripe edges", "gray-colrow-inv", session="gray-colrow-inv"),
    Config("phase-gray N=8 P=8", "phase-gray", {"steps": 8, "period": 8}, session="phase-gray-n8-p8", target=True),
    Config(
        "phase-gray N=8 P=8, 1x1 (no window)",
        "phase-gray",
        {"steps": 8, "period": 8},
        {"phase_window": "1x1"},
        session="phase-gray-n8-p8",
    ),
    Config("phase-gray N=4 P=16", "phase-gray", {"steps": 4, "period": 16}, session="phase-gray-n4-p16"),
    Config("phase-gray N=16 P=8", "phase-gray", {"steps": 16, "period": 8}, session="phase-gray-n16-p8"),
)


def session_path(config: Config, width: int) -> Path:
    return ROOT / f"{config.session}-{width}"


def ensure_session(config: Config, width: int) -> Path:
    """The configuration's one-view session, rendered if missing."""
    path = session_path(config, width)
    if not (path / "views" / "000" / "view.json").is_file():
        from capture.sim.capture import capture_sim_session
        from capture.sim.params import SimRigParams

        print(f"rendering {path} (one view, {width} px wide) …", file=sys.stderr, flush=True)
        params = SimRigParams(camera_width=width, camera_height=width * 3 // 4, views=1)
        capture_sim_session(path, params, pattern_set=config.pattern_set, pattern=config.pattern)
    return path


#: The configuration the family table runs on every rig.
FAMILY_CONFIG = next(c for c in CONFIGS if c.target)


def family_session(rig, width: int) -> Path:
    """One view of ``rig`` (a ``bench.family.RigConfig``) captured with FAMILY_CONFIG's pattern
    set, rendered if missing."""
    from bench.family import sim_params

    path = ROOT / f"family-{rig.name}-{FAMILY_CONFIG.session}-{width}"
    if not (path / "views" / "000" / "view.json").is_file():
        from capture.sim.capture import capture_sim_session

        print(f"rendering {path} (one view, {width} px wide) …", file=sys.stderr, flush=True)
        capture_sim_session(
            path, sim_params(rig, width, 1), pattern_set=FAMILY_CONFIG.pattern_set, pattern=FAMILY_CONFIG.pattern
        )
    return path


def measure(config: Config, width: int, repeat: int, path: Path | None = None) -> dict:
    """One row of the table (module docstring); ``path``: the one-view session (default
    the configuration's own on the default rig)."""
    from capture.sim.truth import load_truth

    path = path or ensure_session(config, width)
    session = Session(path)
    m, codec = session.manifest, session.codec
    decode = DecodeParams(**(config.decode or {}))
    cloud_params = CloudParams(z_min_mm=Z_MIN_MM)
    paths = session.image_paths(0)
    reads, wholes = [], []
    cloud = None
    for _ in range(repeat):  # alternating, so both see the same load
        reads.append(read_only(paths))
        t = time.perf_counter()
        obs = codec.decode_files(paths, m.camera.width, m.camera.height, decode)
        cloud = build_cloud(
            obs.x,
            obs.y,
            obs.column,
            obs.quality,
            obs.white,
            session.calibration,
            cloud_params,
            grid_column=obs.grid_column(),
        )
        wholes.append(time.perf_counter() - t)
    truth = load_truth(path)
    tt = truth.calibration.turntable
    assert tt is not None and cloud is not None and truth.views[0] is not None  # the virtual rig has all three
    T = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[0])
    points = transform(T, cloud.points)
    mesh = truth.mesh()
    dist, _ = SurfaceDistance(mesh.vertices, mesh.faces)(points)
    true_points = truth.views[0].points.astype(np.float64)
    steep = steeply_lit(truth, T)
    sample = points[:: max(1, len(points) // 20000)]
    spacing, _ = cKDTree(points).query(sample, k=2)
    return {
        "label": config.label,
        "target": config.target,
        "images": codec.image_count,
        "capture_s": codec.image_count / RATE_HZ,
        "points": len(points),
        "spacing_mm": float(np.median(spacing[:, 1])),
        **distance_summary(dist),
        "completeness": completeness(true_points, points, 0.5),
        "completeness_default_crop": completeness(true_points, points[points[:, 2] >= DEFAULT_Z_MIN_MM], 0.5),
        "completeness_steep": completeness(true_points[steep], points, 0.5),
        "steep_share": float(steep.mean()),
        "read_s": min(reads),
        "decode_cloud_s": min(wholes),
        "ratio": min(wholes) / min(reads),
    }


#: Cosine of the projector's incidence above which a true surface sample counts as steeply lit
#: (78°): the extra completeness column leaves out the surface the projector grazes, whose
#: pixels get a few grey levels of contrast at most (the decoders' floor, not the rig's).
STEEP_COS = 0.2


def steeply_lit(truth, object_from_cam: np.ndarray) -> np.ndarray:
    """(n,) bool over view 000's true samples: lit by the projector within 78° of their normal."""
    pose = truth.calibration.projector_from_camera
    centre = transform(object_from_cam, (-pose.R_array.T @ pose.t_array)[None])[0]
    view = truth.views[0]
    to_projector = centre - view.points
    cos = np.abs(np.sum(to_projector * view.normals, axis=1)) / np.linalg.norm(to_projector, axis=1)
    return cos >= STEEP_COS


def misses(row: dict) -> list[str]:
    """The targets a row misses (only the target row has targets)."""
    if not row["target"]:
        return []
    out = []
    for key, limit in TARGETS.items():
        value = row[key]
        ok = value >= limit if key == "completeness" else value <= limit
        if not ok:
            out.append(key)
    return out


def table_title() -> str:
    t = TARGETS
    return (
        f"Pattern sets on view 000 of the virtual rig (projector gamma 2.2), clouds cropped {Z_MIN_MM} mm "
        f"above the table; targets (phase-gray N=8 P=8): completeness >= {100 * t['completeness']:.1f} %, "
        f"median <= {t['median_um']:g} um, RMS <= {t['rms_um']:g} um, beyond 0.5 mm <= "
        f"{100 * t['beyond_share']:.2f} %, decode+cloud <= {t['ratio']:g} x read"
    )


def table_rows(rows: list[dict]) -> list[list[str]]:
    out = []
    for r in rows:
        miss = misses(r)
        out.append(
            [
                r["label"],
                str(r["images"]),
                f"{r['capture_s']:.1f} s",
                f"{r['points']:,}",
                f"{r['spacing_mm']:.3f}",
                f"{r['median_um']:.1f}",
                f"{r['rms_um']:.1f}",
                f"{100 * r['beyond_share']:.3f} %",
                f"{100 * r['completeness']:.2f} % ({100 * r['completeness_default_crop']:.2f} %)",
                f"{100 * r['completeness_steep']:.2f} % ({100 * r['steep_share']:.2f} %)",
                f"{r['read_s']:.3f}",
                f"{r['decode_cloud_s']:.3f}",
                f"{r['ratio']:.2f}",
                (", ".join(miss) or "none") if r["target"] else "",
            ]
        )
    return out


def print_table(rows: list[dict]) -> None:
    print("\n" + table_title())
    print("| " + " | ".join(HEADER) + " |")
    print("|" + "---|" * len(HEADER))
    for cells in table_rows(rows):
        print("| " + " | ".join(cells) + " |")


FAMILY_HEADER = ["rig", *HEADER[1:]]
#: The figures recorded per rig, with the TARGETS key and comparison each is checked by.
FAMILY_FIGURES = (
    ("completeness_pct", "completeness", ">=", 100.0),
    ("median_um", "median_um", "<=", 1.0),
    ("rms_um", "rms_um", "<=", 1.0),
    ("beyond_pct", "beyond_share", "<=", 100.0),
    ("speed_ratio", "ratio", "<=", 1.0),
)


def family_main(args) -> int:
    """The family table (module docstring): one row per rig, the targets on every row."""
    from bench.family import CONFIGS as RIGS
    from bench.family import HELD_OUT

    rigs = [r for r in RIGS if not args.only or any(o in r.name for o in args.only)]
    if args.held_out:
        rigs.append(HELD_OUT)
    rows = []
    for rig in rigs:
        row = measure(FAMILY_CONFIG, args.width, args.repeat, family_session(rig, args.width))
        row["label"] = rig.name + (" (held out)" if rig is HELD_OUT else "")
        row["rig"] = rig.name
        rows.append(row)
        print(row, file=sys.stderr, flush=True)
    title = table_title().replace(
        "on view 000 of the virtual rig", f"{FAMILY_CONFIG.label}, one view of each rig of the family (bench.family)"
    )
    cells = table_rows(rows)
    print("\n" + title)
    print("| " + " | ".join(FAMILY_HEADER) + " |")
    print("|" + "---|" * len(FAMILY_HEADER))
    for c in cells:
        print("| " + " | ".join(c) + " |")
    targets = [
        Target(f"{r['rig']}_{name}", op, scale * TARGETS[key]) for r in rows for name, key, op, scale in FAMILY_FIGURES
    ]
    results = Results("patterns_family", "make bench-patterns-family", targets)
    results.table(title, FAMILY_HEADER, cells)
    for r in rows:
        for name, key, _, scale in FAMILY_FIGURES:
            results.figure(f"{r['rig']}_{name}", scale * r[key])
        results.figure(f"{r['rig']}_points", r["points"])
        results.figure(f"{r['rig']}_spacing_mm", r["spacing_mm"])
        results.figure(f"{r['rig']}_completeness_default_crop_pct", 100 * r["completeness_default_crop"])
        results.figure(f"{r['rig']}_completeness_steep_pct", 100 * r["completeness_steep"])
    return results.finish()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=2048, help="camera width of the rendered views (full: 2048)")
    ap.add_argument("--repeat", type=int, default=3, help="timing runs per configuration (best taken)")
    ap.add_argument("--only", nargs="*", help="labels (substrings) of the configurations (or rigs) to run")
    ap.add_argument("--family", action="store_true", help="phase-gray N=8 P=8 on each rig of bench.family")
    ap.add_argument("--held-out", action="store_true", help="with --family: add the held-out rig")
    args = ap.parse_args(argv)
    if args.family:
        return family_main(args)
    rows = []
    for config in CONFIGS:
        if args.only and not any(o in config.label for o in args.only):
            continue
        rows.append(measure(config, args.width, args.repeat))
        print(rows[-1], file=sys.stderr, flush=True)
    print_table(rows)
    results = Results("patterns", "make bench-patterns", RESULT_TARGETS if not args.only else [])
    results.table(table_title(), HEADER, table_rows(rows))
    for r in rows:
        if r["target"]:
            results.figure("phase_gray_completeness_pct", 100 * r["completeness"])
            results.figure("phase_gray_completeness_default_crop_pct", 100 * r["completeness_default_crop"])
            results.figure("phase_gray_median_um", r["median_um"])
            results.figure("phase_gray_rms_um", r["rms_um"])
            results.figure("phase_gray_beyond_pct", 100 * r["beyond_share"])
            results.figure("phase_gray_speed_ratio", r["ratio"])
            results.figure("phase_gray_points", r["points"])
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
