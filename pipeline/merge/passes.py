"""One pass of a merge as arrays: its registered views' clouds (camera frames) and poses.

A pass is a session processed through ``register`` on its own (its own calibration, its own
registration): ``work/cloud/view-NNN.ply`` and ``work/register/poses.json``. Its object frame is
its own; the merge places it in the first pass's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import StageError
from pipeline.fuse.fusion import median_spacing
from pipeline.fuse.poses import load_poses
from pipeline.fuse.stage import read_view_cloud
from pipeline.registry import STAGES
from pipeline.session import Session


@dataclass
class PassData:
    """A pass's registered, non-empty views.

    name : the session as the manifest names it. views : (k,) view indices. points, normals,
    grey : per view (n_v, 3) mm camera frame, unit, (n_v,) or None. poses : (k, 4, 4) camera →
    the pass's object frame. residual_mm : median registration residual of its views (the
    noise of one view against its neighbours), NaN when unknown. skipped : {view: reason}.
    """

    name: str
    views: list[int]
    points: list[np.ndarray]
    normals: list[np.ndarray]
    grey: list[np.ndarray | None]
    poses: np.ndarray
    residual_mm: float
    skipped: dict[int, str]

    def object_frame(self, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Every view's points and normals (every ``stride``-th) in the pass's object frame, (n, 3) each
        (the full set computed once and kept)."""
        if stride == 1:
            cached = self.__dict__.get("_object_frame")
            if cached is not None and cached[0] is self.poses:
                return cached[1]
        P, N = [], []
        for pts, nrm, T in zip(self.points, self.normals, self.poses):
            P.append(pts[::stride] @ T[:3, :3].T + T[:3, 3])
            N.append(nrm[::stride] @ T[:3, :3].T)
        out = np.concatenate(P), np.concatenate(N)
        if stride == 1:
            self.__dict__["_object_frame"] = (self.poses, out)
        return out

    @property
    def n_points(self) -> int:
        return int(sum(len(p) for p in self.points))

    def spacing_mm(self) -> float:
        """Median nearest-neighbour distance within one view (the first), mm."""
        return median_spacing(self.points[0]) if len(self.points[0]) > 1 else 1.0


def pass_files(session: Session) -> list[Path]:
    """The files of a pass that a merge reads: its poses and every view's cloud."""
    views = session.view_indices()
    return [
        STAGES["register"].output_path(session, "poses", None),
        *(STAGES["cloud"].output_path(session, "cloud", v) for v in views),
    ]


def load_pass(session: Session, name: str) -> PassData:
    """The registered views of a processed pass; StageError naming the file when one is missing."""
    views = session.view_indices()
    poses_path = STAGES["register"].output_path(session, "poses", None)
    poses = load_poses(poses_path, views)
    entries = {e.get("index"): e for e in json.loads(poses_path.read_text(encoding="utf-8")).get("views", [])}
    used, P, N, G, T, res = [], [], [], [], [], []
    skipped: dict[int, str] = {}
    for v in views:
        pose = poses[v]
        if pose.status != "registered" or pose.matrix is None:
            skipped[v] = f"excluded by its register stage: {pose.reason or 'no reason given'}"
            continue
        cloud = read_view_cloud(STAGES["cloud"].output_path(session, "cloud", v))
        if cloud is None:
            skipped[v] = "empty cloud"
            continue
        used.append(v)
        P.append(np.asarray(cloud["points"], dtype=np.float64))
        N.append(np.asarray(cloud["normals"], dtype=np.float64))
        G.append(cloud.get("grey"))
        T.append(pose.matrix)
        r = entries.get(v, {}).get("residual_rms_mm")
        if isinstance(r, (int, float)) and np.isfinite(r):
            res.append(float(r))
    if not used:
        raise StageError("no registered view with points: nothing of this pass can be merged", poses_path)
    return PassData(name, used, P, N, G, np.stack(T), float(np.median(res)) if res else float("nan"), skipped)
