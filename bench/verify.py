"""Acceptance test of the virtual rig with artefacts (VDI/VDE 2634 Part 2): ``make verify-sim``.

``python -m bench.verify [--width 2048] [--supersample 3] [--out build/verify-sim] [--only NAME …]``

Renders every placement of ``capture.sim.artefacts.acceptance_poses`` (3 sphere positions,
7 ball-bar positions, 6 plate positions; one view each, table at angle 0) as its own session,
runs ``p3d verify`` on each (decode, cloud, segmentation, fits) and prints two tables: every
placement's quantities, and per quantity the worst placement against the target, with the
noise each implies: a range over 99.7 % of Gaussian points spans about ±3σ, so a 60 µm range
means σ ≈ 10 µm. Also checks the fits against the truth (true centres and centre distance).
Exit status 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.results import Results, Target
from bench.run import table

TARGETS_UM = {"PS": 10.0, "PF": 60.0, "SD": 20.0, "F": 60.0}
RANGE_SIGMAS = 6.0  # 99.7 % of a Gaussian lie within ±3σ: a range of 6σ


def render(out: Path, width: int, supersample: int, only: list[str]) -> list[tuple[str, Path]]:
    from capture.sim.artefacts import acceptance_poses, capture_artefact_session
    from capture.sim.params import SimRigParams
    from capture.sim.truth import truth_dir

    params = SimRigParams(camera_width=width, camera_height=width * 3 // 4, supersample=supersample)
    sessions = []
    for pose in acceptance_poses():
        if only and pose.name not in only:
            continue
        path = out / pose.name
        tj = truth_dir(path) / "truth.json"
        fresh = (
            tj.is_file()
            and json.loads(tj.read_text())["params"] == params.model_copy(update={"views": 1}).model_dump(mode="json")
            and (path / "views" / "000").is_dir()
        )
        if not fresh:
            for p in (path, truth_dir(path)):
                shutil.rmtree(p, ignore_errors=True)
            t = time.perf_counter()
            capture_artefact_session(path, pose, params)
            print(f"  rendered {pose.name} at {width}x{width * 3 // 4} in {time.perf_counter() - t:.1f} s", flush=True)
        sessions.append((pose.name, path))
    return sessions


def truth_check(path: Path, view: dict) -> str:
    """Fitted centres against the true ones (camera frame → turntable frame at angle 0), µm."""
    from capture.sim.truth import load_truth, truth_dir
    from pipeline.geometry import object_from_camera

    art = json.loads((truth_dir(path) / "artefact.json").read_text())
    if "centres_mm" not in art:
        return ""
    cal = load_truth(path).calibration
    assert cal.turntable is not None  # the virtual rig always has a turntable
    T = object_from_camera(cal.turntable.origin_array, cal.turntable.axis_array, 0.0)
    fitted = [view["sphere"]] if "sphere" in view else view["spheres"]
    errs = []
    for f in fitted:  # each fitted sphere against the nearest true one (A and B are alike)
        c = T[:3, :3] @ np.asarray(f["centre_mm"]) + T[:3, 3]
        errs.append(min(np.linalg.norm(c - np.asarray(true)) for true in art["centres_mm"]) * 1e3)
    return "/".join(f"{e:.1f}" for e in errs)


def report(sessions, args, profile: str, results: Results) -> bool:
    """Verify every session with ``profile``, print its two tables and record them and the worst
    figures (``<profile>_<quantity>_um``, signed, and ``…_abs_um``) in ``results``; True if a
    target is missed."""
    from pipeline.metrology.actions import run_verify

    rows: list[Any] = []
    worst: dict[str, Any] = {}
    for name, path in sessions:
        t = time.perf_counter()
        _, result = run_verify(path, profile=None if profile == "default" else profile)
        v = result["views"][0]
        feats = [v["sphere"]] if "sphere" in v else v.get("spheres") or [v["plane"]]
        pts = "/".join(str(f["points"]) for f in feats)
        excl = "/".join(str(f["excluded"]) for f in feats)
        rms = "/".join(f"{f['rms_um']:.1f}" for f in feats)
        for key, q in v.items():
            if not (isinstance(q, dict) and "mpe_um" in q):
                continue
            base = key.split("_")[0]
            value = q["value_um"]
            rows.append(
                [
                    name,
                    key,
                    f"{value:+.1f}",
                    f"{TARGETS_UM[base]:g}",
                    "yes" if abs(value) <= TARGETS_UM[base] else "NO",
                    pts,
                    excl,
                    rms,
                    truth_check(path, v),
                    f"{time.perf_counter() - t:.1f}",
                ]
            )
            if base not in worst or abs(value) > abs(worst[base][0]):
                sigma = max(f["rms_um"] for f in feats)
                worst[base] = (value, name, sigma)
    table(
        f"VDI/VDE 2634-2 on the virtual rig, profile {profile}, one view each, {args.width}x{args.width * 3 // 4}, "
        f"supersample {args.supersample}: every placement",
        [
            "placement",
            "quantity",
            "µm",
            "target µm",
            "met",
            "points",
            "left out (0.3 %)",
            "RMS resid. µm",
            "centre vs truth µm",
            "s",
        ],
        rows,
    )
    summary, missed = [], False
    for base, target in TARGETS_UM.items():
        if base not in worst:
            continue
        value, name, sigma = worst[base]
        ok = abs(value) <= target
        missed |= not ok
        if base in ("PF", "F"):
            implied = f"σ ≈ {target / RANGE_SIGMAS:.0f} µm (range over 99.7 % ≈ ±3σ)"
            seen = f"range/6 = {value / RANGE_SIGMAS:.1f} µm; RMS {sigma:.1f} µm"
        else:
            implied = "bias (a mean over all points)"
            seen = f"RMS resid. {sigma:.1f} µm"
        summary.append(
            [
                base,
                f"|{base}| ≤ {target:g} µm" if base in ("PS", "SD") else f"{base} ≤ {target:g} µm",
                f"{value:+.1f} µm ({name})",
                "yes" if ok else "NO",
                implied,
                seen,
            ]
        )
    summary_header = ["quantity", "target", "worst measured", "met", "noise the target implies", "noise measured"]
    table(f"Profile {profile}: the worst placement per quantity against the target", summary_header, summary)
    results.table(f"VDI/VDE 2634-2, profile {profile}: worst placement per quantity", summary_header, summary)
    for base, (value, name, _) in worst.items():
        results.figure(f"{profile}_{base}_um", round(float(value), 1))
        results.figure(f"{profile}_{base}_abs_um", round(abs(float(value)), 1))
        results.figure(f"{profile}_{base}_placement", name)
    return missed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=2048)
    ap.add_argument("--supersample", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("build/verify-sim"))
    ap.add_argument("--only", nargs="*", default=[])
    ap.add_argument(
        "--profile",
        action="append",
        default=None,
        help="A config profile to verify with (repeatable; 'default' is configs/default.yaml alone).",
    )
    args = ap.parse_args(argv)
    profiles = args.profile or ["default"]

    started = time.perf_counter()
    sessions = render(args.out, args.width, args.supersample, args.only)
    missed = False
    # The acceptance targets hold for the default profile over every placement (a subset or a
    # lower resolution is a trial run: no targets, so its file says nothing passed).
    full = not args.only and args.width == 2048 and "default" in profiles
    targets = [Target(f"default_{q}_abs_um", "<=", limit) for q, limit in TARGETS_UM.items()] if full else []
    results = Results("verify", "make verify-sim", targets)
    for profile in profiles:
        missed |= report(sessions, args, profile, results)
    results.figure("placements", len(sessions))
    print(f"\n{len(sessions)} sessions in {time.perf_counter() - started:.0f} s under {args.out}")
    status = results.finish()
    return 1 if missed or status else 0


if __name__ == "__main__":
    sys.exit(main())
