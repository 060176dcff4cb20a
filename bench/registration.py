"""Registration accuracy: the virtual rig against its truth, and the Stanford bunny against bun.conf.

``python -m bench.registration SESSION``: per view rotation and translation error of the register
stage against the virtual rig's true poses.

``python -m bench.registration --bunny [STARTS]``: the six ring scans of the Stanford bunny
registered (free mode) from STARTS (default 8) starts, each the bun.conf poses perturbed by 5°
and 5 mm in random directions. Prints per scan: the distance of the solution to bun.conf, its
spread over the starts (repeatability), and the mean pair residual of our poses and of
bun.conf's; then, per scan, the direction in which ours and bun.conf differ and how weakly the
data constrain that direction (the smallest eigenvalues of the point-to-plane normal matrix).
"""

from __future__ import annotations

import gzip
import json
import sys
import time
from pathlib import Path

import numpy as np

from capture.sim.truth import load_truth
from pipeline import actions
from pipeline.formats.ply import read_ply
from pipeline.geometry import object_from_camera, transform

ROOT = Path(__file__).resolve().parent.parent
BUNNY = ROOT.parent / "shared" / "data" / "external" / "stanford_bunny_range_scans"
#: Lever (mm) that turns a rotation (radians) into a length: about the bunny's radius.
LEVER = 50.0
RING = ["bun000", "bun045", "bun090", "bun180", "bun270", "bun315"]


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
        if entry.get("excluded"):
            rows.append({"view": i, "status": "excluded", "rotation_deg": float("nan"),
                         "translation_um": float("nan"),
                         "reported_error_deg": float(entry["angle_reported_deg"] - truth.true_angles_deg[i])})
            continue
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


# -- the Stanford bunny ------------------------------------------------------------------------

def load_bunny_scan(name: str, folder: Path = BUNNY) -> np.ndarray:
    """(n, 3) points of one range scan in its scanner frame, mm (the files are in metres)."""
    with gzip.open(folder / f"{name}.ply.gz", "rt") as f:
        count = 0
        for line in f:
            if line.startswith("element vertex"):
                count = int(line.split()[2])
            if line.startswith("end_header"):
                break
        rows = [next(f) for _ in range(count)]
    return np.array(" ".join(rows).split(), dtype=np.float64).reshape(count, 3) * 1000.0


def bunny_conf_poses(folder: Path = BUNNY) -> dict[str, np.ndarray]:
    """bun.conf as 4x4 scan→world poses in mm: p_world = Rᵀ·p_scan + t, R from (x, y, z, w) (SOURCE.md)."""
    from pipeline.register.rigid import rigid

    out = {}
    for line in (folder / "bun.conf").read_text().splitlines():
        w = line.split()
        if not w or w[0] != "bmesh":
            continue
        t = np.array(w[2:5], dtype=float) * 1000.0
        x, y, z, q = (float(v) for v in w[5:9])
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * q), 2 * (x * z + y * q)],
                      [2 * (x * y + z * q), 1 - 2 * (x * x + z * z), 2 * (y * z - x * q)],
                      [2 * (x * z - y * q), 2 * (y * z + x * q), 1 - 2 * (x * x + y * y)]])
        out[w[1].removesuffix(".ply")] = rigid(R.T, t)
    return out


def perturbed(true: np.ndarray, rng: np.random.Generator, degrees: float = 5.0, mm: float = 5.0) -> np.ndarray:
    """Poses (N, 4, 4): every pose but the first moved by ``degrees`` and ``mm`` in random directions."""
    from pipeline.register.rigid import rigid, rotation_from_vector

    start = true.copy()
    for k in range(1, len(true)):
        turn, shift = rng.normal(size=3), rng.normal(size=3)
        start[k] = rigid(rotation_from_vector(turn / np.linalg.norm(turn) * np.deg2rad(degrees)),
                         shift / np.linalg.norm(shift) * mm) @ true[k]
    return start


#: The parameter sets compared (free mode, the bunny's schedule): the old 12-step cap, the
#: defaults, and Tukey's weight, which the test uses.
BUNNY_SETTINGS = {
    "huber, 12 steps (old default)": {"iterations": 12},
    "huber, 50 steps (default)": {},
    "tukey, 50 steps": {"robust": "tukey", "robust_k": 4.685, "iterations": 50},
}


def bunny_params(**changes):
    from pipeline.register import RegisterParams

    return RegisterParams(mode="free", distances_mm=[20.0, 10.0, 5.0, 2.0, 1.0], global_from_mm=2.0, **changes)


def weak_directions(scans, samples, poses, pairs, view: int, params) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (6,) and eigenvectors (6, 6) of the point-to-plane normal matrix of one
    view's twist (the others held), at ``poses``: small eigenvalues are directions the data
    constrain weakly (a patch that can slide). Twists are taken about the view's centroid, their
    rotation scaled by :data:`LEVER` (mm at that lever) so all six are lengths."""
    from pipeline.register.adjust import _all_matches

    min_cos = float(np.cos(np.deg2rad(params.max_normal_angle_deg)))
    found = _all_matches(scans, samples, poses, [p for p in pairs if view in p], 1.0, min_cos)
    centre = transform(poses[view], scans[view].points).mean(axis=0)
    H = np.zeros((6, 6))
    for s, t, m in found:
        P = m.P - centre
        J = np.concatenate([np.cross(P, m.N) / LEVER, m.N], axis=1)
        H += J.T @ J
    vals, vecs = np.linalg.eigh(H)
    return vals, vecs


def bunny(starts: int = 8) -> None:
    from pipeline.register import Scan, register_views
    from pipeline.register.adjust import match_stats
    from pipeline.register.rigid import displacement_rms, invert, rotation_angle_deg, twist_between

    conf = bunny_conf_poses()
    points = [load_bunny_scan(n) for n in RING]
    scans = [Scan.build(p) for p in points]
    true = np.stack([conf[n] for n in RING])
    every = [s.sample(10 ** 6, np.random.default_rng(0)) for s in scans]
    print(f"Stanford bunny ring, {starts} starts 5° / 5 mm off bun.conf (the same starts for every setting); "
          "seconds per registration on this machine (2 shared cores: noisy)")
    print(f"{'setting':28} {'s':>5} {'failed':>6} {'worst vs bun.conf ° / mm':>25} {'spread over starts ° / mm':>26}"
          f" {'mean pair RMS µm':>16}")
    for label, changes in BUNNY_SETTINGS.items():
        params = bunny_params(**changes)
        rng = np.random.default_rng(1)
        solutions, seconds = [], []
        for _ in range(starts):
            t = time.perf_counter()
            reg = register_views(scans, perturbed(true, rng), params)
            seconds.append(time.perf_counter() - t)
            solutions.append(reg.poses)
        pairs = [(p.i, p.j) for p in reg.pairs if p.accepted]
        rot = np.array([[rotation_angle_deg(S[k][:3, :3] @ true[k][:3, :3].T) for k in range(len(RING))]
                        for S in solutions])
        tr = np.array([[displacement_rms(S[k], true[k], points[k]) for k in range(len(RING))] for S in solutions])
        # A start "fails" when it ends more than 1° from bun.conf; the spread is over the others.
        good = rot.max(axis=1) < 1.0
        ref = solutions[int(np.flatnonzero(good)[0])] if good.any() else solutions[0]
        spread_r = max(rotation_angle_deg(S[k][:3, :3] @ ref[k][:3, :3].T)
                       for S, g in zip(solutions, good) if g for k in range(len(RING)))
        spread_t = max(displacement_rms(S[k], ref[k], points[k])
                       for S, g in zip(solutions, good) if g for k in range(len(RING)))
        stats, _ = match_stats(scans, every, ref, pairs, 1.0, params)
        print(f"{label:28} {np.median(seconds):5.1f} {int((~good).sum()):>3}/{starts:<2} "
              f"{rot[good].max():13.3f} / {tr[good].max():.3f}     {spread_r:13.5f} / {spread_t:.5f}"
              f" {np.mean([r for _, r in stats.values()]) * 1e3:16.2f}")
    print(f"\nper scan, {label}: worst over the starts against bun.conf (° / mm)")
    print("  " + ", ".join(f"{n} {rot[good][:, k].max():.3f} / {tr[good][:, k].max():.3f}" for k, n in enumerate(RING)))
    for name, poses in (("ours", ref), ("bun.conf", true)):
        stats, _ = match_stats(scans, every, poses, pairs, 1.0, params)
        print(f"pair RMS at 1 mm, {name:8}: " + ", ".join(f"{RING[i][3:]}-{RING[j][3:]} {r * 1e3:.1f} µm "
                                                         f"({o:.0%})" for (i, j), (o, r) in stats.items())
              + f"; mean {np.mean([r for _, r in stats.values()]) * 1e3:.2f} µm")
    print("where ours and bun.conf differ, against how weakly the data constrain it "
          f"(normal-matrix eigenvalues, rotations at {LEVER:.0f} mm):")
    for k in range(1, len(RING)):
        vals, vecs = weak_directions(scans, every, ref, pairs, k, params)
        centre = transform(ref[k], points[k]).mean(axis=0)
        xi = twist_between(true[k], ref[k])  # the difference, as a twist about the scan's centroid
        d = np.concatenate([xi[:3], xi[3:] + np.cross(xi[:3], centre)]) * np.array([LEVER] * 3 + [1.0] * 3)
        coeff = vecs.T @ (d / np.linalg.norm(d)) if np.linalg.norm(d) else np.zeros(6)
        rel = invert(ref[k]) @ true[k]
        print(f"  {RING[k]}: {rotation_angle_deg(rel[:3, :3]):.3f}°, |Δ| {np.linalg.norm(d):.3f} mm at the lever;"
              f" eigenvalues {' '.join(f'{v:.3g}' for v in vals)}; share of Δ² along the two weakest "
              f"{np.sum(coeff[:2] ** 2):.0%}, the weakest {coeff[0] ** 2:.0%}")


if __name__ == "__main__":
    if sys.argv[1] == "--bunny":
        bunny(int(sys.argv[2]) if len(sys.argv) > 2 else 8)
    else:
        rows, secs = registration_errors(Path(sys.argv[1]))
        for r in rows:
            print(r)
        print(f"decode+cloud+register (fresh units skipped): {secs:.1f} s")
