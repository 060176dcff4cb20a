"""Registration accuracy against the virtual rig's truth (per view rotation and translation error)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from capture.sim.truth import load_truth
from pipeline import actions
from pipeline.formats.ply import read_ply
from pipeline.geometry import object_from_camera, transform


def registration_errors(session: Path) -> tuple[list[dict], float]:
    """Run register; per view the angle of R_est·R_trueᵀ (°) and the RMS displacement of the
    view's own points between estimated and true pose (µm). Also the stage's time (s)."""
    t = time.perf_counter()
    actions.run(session, ["decode", "cloud", "register"])
    seconds = time.perf_counter() - t
    truth = load_truth(session)
    tt = truth.calibration.turntable
    poses = json.loads((session / "work" / "register" / "poses.json").read_text())["views"]
    rows = []
    for entry in poses:
        i = entry["index"]
        est = np.asarray(entry["matrix"])
        true = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[i])
        dR = est[:3, :3] @ true[:3, :3].T
        angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        pts = read_ply(session / "work" / "cloud" / f"view-{i:03d}.ply")["points"]
        disp = np.sqrt(np.mean(np.sum((transform(est, pts) - transform(true, pts)) ** 2, axis=1)))
        rows.append({"view": i, "status": entry["status"], "rotation_deg": float(angle),
                     "translation_um": float(disp * 1e3),
                     "reported_error_deg": float(entry["angle_reported_deg"] - truth.true_angles_deg[i])})
    return rows, seconds


if __name__ == "__main__":
    rows, secs = registration_errors(Path(sys.argv[1]))
    for r in rows:
        print(r)
    print(f"decode+cloud+register (fresh units skipped): {secs:.1f} s")
