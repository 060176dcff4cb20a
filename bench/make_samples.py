"""Render the small sample sessions checked in under ``sessions/`` (``make samples``).

Reduced camera resolution keeps them small (the repository holds ≤ 25 MB of
them); the truth mesh is left out because ``SimTruth.mesh()`` rebuilds it from
the same code.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from capture.sim.capture import capture_sim_session
from capture.sim.params import SimRigParams
from capture.sim.truth import truth_dir

ROOT = Path(__file__).resolve().parent.parent / "sessions"

#: name → virtual-rig parameters of each checked-in sample session.
SAMPLES: dict[str, dict] = {
    "sample-bust": {"camera_width": 512, "camera_height": 384, "views": 8, "seed": 7},
}


def make_sample(name: str, overrides: dict) -> Path:
    session = ROOT / name
    for path in (session, truth_dir(session)):
        if path.exists():
            shutil.rmtree(path)
    capture_sim_session(
        session, SimRigParams(**overrides), progress=lambda i, n: print(f"{name}: view {i + 1}/{n}", flush=True)
    )
    (truth_dir(session) / "object.ply").unlink()
    return session


if __name__ == "__main__":
    for sample, params in SAMPLES.items():
        print(make_sample(sample, params))
