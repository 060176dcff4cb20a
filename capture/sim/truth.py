"""Ground truth of a simulated session, kept BESIDE the session, never inside it.

``<parent>/<name>.truth/`` for the session ``<parent>/<name>/``::

    truth.json      true and reported angles, the SimRigParams used, the true calibration
    object.ply      the bust mesh, object frame, mm (binary PLY)
    view-NNN.npz    per view: points (n, 3) float64 mm object frame, normals (n, 3),
                    pixels (n, 2) int32 (i, j), projector_uv (n, 2) float64 px,
                    shadow_pixels (m, 2) int32; with SimRigParams.colour also
                    albedo_rgb (n, 3) the points' true linear RGB albedo

The pipeline must never see it (it would be cheating), so it lives outside the session folder.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np
import trimesh

from capture.sim.params import SimRigParams
from capture.sim.render import TruthSamples
from pipeline.cache import atomic_path, load_npz, write_json_atomic, write_npz_atomic
from pipeline.errors import SessionError
from pipeline.session import Calibration

TRUTH_FORMAT = "p3d-sim-truth/1"


def truth_dir(session_path: Path | str) -> Path:
    """The truth folder of a session: its sibling ``<session name>.truth``."""
    p = Path(os.path.abspath(session_path))  # normalises "..", keeps symlinked folders
    return p.parent / f"{p.name}.truth"


def view_truth_path(session_path: Path | str, index: int) -> Path:
    return truth_dir(session_path) / f"view-{index:03d}.npz"


def write_truth_manifest(
    session_path: Path | str,
    true_angles_deg: np.ndarray,
    reported_angles_deg: np.ndarray,
    params: SimRigParams,
    calibration: Calibration,
    object_pose: np.ndarray | None = None,
) -> Path:
    """Write ``truth.json``. Angles : (n_views,) degrees. object_pose : (4, 4) the pass's pose,
    object frame → turntable frame, mm (``capture.sim.poses``; None: upright, the identity)."""
    path = truth_dir(session_path) / "truth.json"
    pose = np.eye(4) if object_pose is None else np.asarray(object_pose, dtype=np.float64)
    write_json_atomic(
        path,
        {
            "format": TRUTH_FORMAT,
            "true_angles_deg": [float(a) for a in true_angles_deg],
            "reported_angles_deg": [float(a) for a in reported_angles_deg],
            "params": params.model_dump(mode="json"),
            "calibration": calibration.model_dump(mode="json"),
            "object_pose": [[float(x) for x in row] for row in pose],
        },
    )
    return path


def write_object(session_path: Path | str, mesh: trimesh.Trimesh) -> Path:
    """Write the bust as ``object.ply`` (binary, object frame, mm)."""
    path = truth_dir(session_path) / "object.ply"
    with atomic_path(path) as tmp:
        tmp.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
    return path


def write_view_truth(session_path: Path | str, index: int, samples: TruthSamples) -> Path:
    """Write ``view-NNN.npz`` from a view's truth samples."""
    path = view_truth_path(session_path, index)
    # float32 keeps 10 nm at 200 mm, far below what the truth is used for (0.5 mm coverage
    # radius, µm statistics come from the mesh); it halves the files of the sample sessions.
    arrays = {k: (v.astype(np.float32) if v.dtype == np.float64 else v) for k, v in samples.arrays().items()}
    write_npz_atomic(path, compressed=True, **arrays)
    return path


@dataclass
class SimTruth:
    """What ``load_truth`` returns. views[i] is None where view i's truth file is missing."""

    path: Path
    true_angles_deg: np.ndarray
    reported_angles_deg: np.ndarray
    params: SimRigParams
    calibration: Calibration
    views: list[TruthSamples | None]
    #: (4, 4) the pass's object pose: the object's own frame → this session's turntable frame, mm.
    object_pose: np.ndarray = field(default_factory=lambda: np.eye(4))

    def mesh(self) -> trimesh.Trimesh:
        """The object's mesh (loaded on demand: it is large).

        Checked-in sample sessions leave ``object.ply`` out (tens of MB); the mesh is
        then rebuilt by the same deterministic code that rendered the session.
        """
        path = self.path / "object.ply"
        if path.is_file():
            return cast(trimesh.Trimesh, trimesh.load(path, process=False))  # object.ply: a mesh (write_object)
        from capture.sim.objects import make_object
        from capture.sim.poses import posed_object

        obj = make_object(self.params)
        mesh = obj.mesh(self.params.mesh_spacing_mm)
        return posed_object(mesh, obj.albedo, self.params.object_pose, self.params.object_pose_seed)[0]


def load_view_truth(session_path: Path | str, index: int) -> TruthSamples:
    """Read one view's truth samples."""
    path = view_truth_path(session_path, index)
    if not path.is_file():
        raise SessionError("truth of the view is missing", path)
    a = load_npz(path)
    return TruthSamples(
        points=a["points"],
        normals=a["normals"],
        pixels=a["pixels"],
        projector_uv=a["projector_uv"],
        shadow_pixels=a["shadow_pixels"],
        albedo_rgb=a["albedo_rgb"] if "albedo_rgb" in a else None,
    )


def find_truth(session_path: Path | str) -> SimTruth | None:
    """The truth of a simulated session, or None when the session has none (a real capture)."""
    if not (truth_dir(session_path) / "truth.json").is_file():
        return None
    return load_truth(session_path)


def load_truth(session_path: Path | str) -> SimTruth:
    """Read the truth of a simulated session (``truth.json`` and every ``view-NNN.npz``)."""
    root = truth_dir(session_path)
    path = root / "truth.json"
    if not path.is_file():
        raise SessionError("truth.json is missing (not a simulated session?)", path)
    data = json.loads(path.read_text(encoding="utf-8"))
    if data.get("format") != TRUTH_FORMAT:
        raise SessionError(f"format is {data.get('format')!r}, expected {TRUTH_FORMAT!r}", path, "format")
    true = np.asarray(data["true_angles_deg"], dtype=np.float64)
    views = [
        load_view_truth(session_path, i) if view_truth_path(session_path, i).is_file() else None
        for i in range(len(true))
    ]
    return SimTruth(
        path=root,
        true_angles_deg=true,
        reported_angles_deg=np.asarray(data["reported_angles_deg"], dtype=np.float64),
        params=SimRigParams.model_validate(data["params"]),
        calibration=Calibration.model_validate(data["calibration"]),
        views=views,
        object_pose=np.asarray(data.get("object_pose", np.eye(4)), dtype=np.float64),
    )
