"""Helpers the test modules share (no test module imports another, nor bench/).

The sample session and the third-party data (:func:`copy_session`, :func:`require_external`),
independent readers of the exported formats (:func:`assimp_mesh`, :func:`gmsh_points`,
:func:`assert_same_triangles`) and a simulated session's truth as the fusion tests measure
against it (:func:`truth_surface`, :func:`views_with_angles`, :func:`fuse_default`).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from capture.sim.truth import load_truth, truth_dir
from pipeline.formats.ply import read_ply
from pipeline.fuse import FuseParams, FusionSettings, WeightedCloud, fuse_views, median_spacing, view_in_object_frame
from pipeline.geometry import object_from_camera
from pipeline.metrics import SurfaceDistance

# -- the sample session and the third-party data ----------------------------------------------

ROOT = Path(__file__).resolve().parent.parent
SESSIONS = ROOT / "sessions"
SAMPLE = SESSIONS / "sample-bust"
#: Third-party test data, read in place (read-only in CI): ``../shared/data/external``.
EXTERNAL = Path(os.environ.get("P3D_EXTERNAL_DATA", ROOT.parent / "shared" / "data" / "external"))


def copy_session(src: Path, dst: Path, with_work: bool = False, with_truth: bool = False) -> Path:
    """Copy a session (never touching the original); optionally its work/ and its truth."""
    ignore = None if with_work else shutil.ignore_patterns("work", "exports")
    shutil.copytree(src, dst, ignore=ignore)
    if with_truth:
        shutil.copytree(truth_dir(src), truth_dir(dst))
    return dst


def restamp(path: Path) -> Path:
    """Vouch for a stage output a test replaced by hand: the stamp that lists it takes its new
    digest and size, as if its stage had written it (the runner would otherwise find it changed
    on disk since it was written, and recompute it)."""
    import json

    from pipeline.cache import digest_file

    path = Path(path)
    root = next(p for p in path.parents if (p / "session.json").is_file())
    rel = path.relative_to(root).as_posix()
    for stamp_path in (root / "work").glob("*/*.stamp.json"):
        stamp = json.loads(stamp_path.read_text())
        if rel in stamp.get("outputs", {}):
            stamp["outputs"][rel] = digest_file(path)
            stamp["output_sizes"][rel] = path.stat().st_size
            stamp_path.write_text(json.dumps(stamp))
            return path
    raise AssertionError(f"no stamp lists {rel}")


def require_external(*parts: str) -> Path:
    """A folder of the shared third-party data, read in place.

    Absent (a clone outside this workspace): the test is skipped with a message naming the
    folder. Under ``CI=true`` the data is promised beside the clone, so its absence fails.
    """
    folder = EXTERNAL.joinpath(*parts)
    if not folder.is_dir():
        message = f"third-party test data not found: {folder} (put ../shared beside the clone or set P3D_EXTERNAL_DATA)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    return folder


# -- the exported formats, read back independently ---------------------------------------------

TEXT_TOL = 5e-7 + 1e-9  # half the last of 6 decimals, mm


def f32_tol(values: np.ndarray) -> float:
    """Half a float32 step at the largest coordinate, mm."""
    return float(np.spacing(np.float32(np.abs(values).max())))


def canonical(faces: np.ndarray) -> np.ndarray:
    """Triangles rotated to start at their smallest index (orientation kept), rows sorted."""
    faces = np.asarray(faces)
    shift = np.argmin(faces, axis=1)
    rolled = faces[np.arange(len(faces))[:, None], (shift[:, None] + np.arange(3)) % 3]
    return rolled[np.lexsort(rolled.T[::-1])]


def assert_same_triangles(vertices, faces, read_vertices, read_faces, tol):
    """Every read triangle is one of ours, corner for corner and in the same orientation, and
    every one of ours is read: the read corners are matched to our vertices by position."""
    distance, index = cKDTree(vertices).query(read_vertices)
    assert distance.max() <= tol, distance.max()
    assert len(read_faces) == len(faces)
    assert np.array_equal(canonical(index[read_faces]), canonical(faces))


def assimp_mesh(path: Path, tmp_path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """Vertices and faces as Debian's assimp reads ``path`` (converted to OBJ, loaded by trimesh),
    and assimp's ``info`` text. DXF and 3DS come back in our frame: assimp turns their z-up into its
    own y-up, (x, y, z) → (x, z, −y), which is undone here."""
    if shutil.which("assimp") is None:
        pytest.fail("the assimp command (Debian package assimp-utils) is needed to read 3DS and DXF back")
    out = tmp_path / f"{path.stem}-assimp.obj"
    subprocess.run(["assimp", "export", str(path), str(out)], check=True, capture_output=True)
    info = subprocess.run(["assimp", "info", str(path)], check=True, capture_output=True, text=True).stdout
    read = trimesh.load(out, force="mesh", process=False)
    vertices = np.asarray(read.vertices)
    if path.suffix.lower() in (".dxf", ".3ds"):
        vertices = np.column_stack([vertices[:, 0], -vertices[:, 2], vertices[:, 1]])
    return vertices, np.asarray(read.faces), info


def gmsh_points(path: Path) -> np.ndarray:
    """The points OpenCASCADE (through gmsh) reads from an IGES file, in its entity order."""
    import gmsh

    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.importShapes(str(path))
        gmsh.model.occ.synchronize()
        return np.array([gmsh.model.getValue(0, tag, []) for _, tag in gmsh.model.getEntities(0)])
    finally:
        gmsh.finalize()


# -- a simulated session's truth -----------------------------------------------------------------

_SURFACES: dict[tuple, SurfaceDistance] = {}


def truth_surface(session: Path | str) -> SurfaceDistance:
    """The true bust of a simulated session as a distance function, built once per test run.

    Keyed by the mesh, not the session: the copies of the sample session share one bust
    (rebuilt from its parameters, since the checked-in truth leaves object.ply out).
    """
    truth = load_truth(session)
    own = truth.path / "object.ply"
    key = (str(own),) if own.is_file() else ("bust", truth.params.mesh_spacing_mm)
    if key not in _SURFACES:
        mesh = truth.mesh()
        _SURFACES[key] = SurfaceDistance(mesh.vertices, mesh.faces)
    return _SURFACES[key]


def views_with_angles(session: Path, angles: str = "true") -> list[WeightedCloud]:
    """Every view's cloud in the object frame, placed by the true or the reported angles."""
    truth = load_truth(session)
    tt = truth.calibration.turntable
    chosen = truth.true_angles_deg if angles == "true" else truth.reported_angles_deg
    out = []
    for v, angle in enumerate(chosen):
        c = read_ply(session / "work" / "cloud" / f"view-{v:03d}.ply")
        out.append(
            view_in_object_frame(
                c["points"], c["normals"], c.get("grey"), object_from_camera(tt.origin_array, tt.axis_array, angle)
            )
        )
    return out


def fuse_default(views: list[WeightedCloud]):
    return fuse_views(views, FusionSettings.from_params(FuseParams(), median_spacing(views[0].points)))
