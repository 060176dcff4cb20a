"""The truth of a merge of simulated passes: where each pass and view really lies in the first pass's frame.

Each pass's truth records its object pose (``truth.json``'s ``object_pose``: the object's own frame →
that pass's turntable frame); a pass's pipeline frame is its turntable frame, so pass B lies in pass
A's frame by ``T_A · T_B⁻¹``, and its view ``i`` by that times the view's true camera → turntable pose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.sim.truth import load_truth
from pipeline.geometry import object_from_camera


def true_pass_matrix(fixed: Path | str, moving: Path | str) -> np.ndarray:
    """(4, 4): the moving pass's frame → the fixed pass's frame, mm."""
    return load_truth(fixed).object_pose @ np.linalg.inv(load_truth(moving).object_pose)


def true_view_pose(fixed: Path | str, session: Path | str, view: int) -> np.ndarray:
    """(4, 4): view ``view`` of pass ``session``, camera → the fixed pass's frame (true calibration and angle)."""
    truth = load_truth(session)
    tt = truth.calibration.turntable
    assert tt is not None  # the virtual rig always has its turntable
    own = object_from_camera(tt.origin_array, tt.axis_array, float(truth.true_angles_deg[view]))
    return true_pass_matrix(fixed, session) @ own


def pose_error(est: np.ndarray, true: np.ndarray, points: np.ndarray) -> tuple[float, float]:
    """(rotation °, RMS displacement µm of ``points`` (n, 3) mm) between two (4, 4) poses."""
    from pipeline.register.rigid import rotation_angle_deg

    angle = rotation_angle_deg(est[:3, :3] @ true[:3, :3].T)
    d = points @ (est[:3, :3] - true[:3, :3]).T + (est[:3, 3] - true[:3, 3])
    return float(angle), float(np.sqrt(np.mean(np.sum(d * d, axis=1))) * 1e3)
