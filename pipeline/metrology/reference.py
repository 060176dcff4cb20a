"""Read a reference model for ``p3d compare``: STL, PLY, OBJ (trimesh), STEP and IGES (gmsh).

Every problem is a :class:`~pipeline.errors.StageError` naming the file: missing, not a
mesh (no triangles), empty, unreadable, or — checked against the scan — in other units
than stated.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import ConfigError, StageError

#: Units a reference may be given in, and their size in mm.
UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "um": 1e-3, "in": 25.4}
MESH_SUFFIXES = {".stl", ".ply", ".obj"}
CAD_SUFFIXES = {".step", ".stp", ".iges", ".igs"}


@dataclass
class Reference:
    """A triangle mesh in mm. vertices : (v, 3) float64; faces : (f, 3) int64."""

    path: Path
    vertices: np.ndarray
    faces: np.ndarray

    @property
    def diagonal_mm(self) -> float:
        return float(np.linalg.norm(np.ptp(self.vertices, axis=0)))


def units_scale(units: str) -> float:
    """mm per unit of ``units`` (ConfigError for an unknown one)."""
    if units not in UNITS_MM:
        raise ConfigError(f"unknown units {units!r}; known: {', '.join(UNITS_MM)}", key="--units")
    return UNITS_MM[units]


def _read_mesh_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds for a foreign or broken file
        raise StageError(f"cannot be read as a mesh ({type(exc).__name__}: {exc})", path) from exc
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))))
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    return vertices, faces


def _read_cad_file(path: Path, tolerance_mm: float) -> tuple[np.ndarray, np.ndarray]:
    try:
        import gmsh
    except ImportError as exc:
        raise StageError("STEP and IGES need gmsh (pip install gmsh); export the model as STL instead", path) from exc
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMax", max(tolerance_mm * 20, 0.1))
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 24)
        try:
            gmsh.model.occ.importShapes(str(path))
            gmsh.model.occ.synchronize()
            gmsh.model.mesh.generate(2)
        except Exception as exc:
            raise StageError(f"cannot be read as STEP/IGES ({exc})", path) from exc
        tags, coords, _ = gmsh.model.mesh.getNodes()
        types, _, nodes = gmsh.model.mesh.getElements(2)
        vertices = coords.reshape(-1, 3)
        lookup = np.zeros(int(tags.max()) + 1 if len(tags) else 1, np.int64)
        lookup[tags.astype(np.int64)] = np.arange(len(tags))
        faces = [lookup[n.astype(np.int64)].reshape(-1, 3) for t, n in zip(types, nodes) if t == 2]
        return vertices, (np.concatenate(faces) if faces else np.zeros((0, 3), np.int64))
    finally:
        gmsh.finalize()


def read_reference(path: Path | str, units: str = "mm", cad_tolerance_mm: float = 0.01) -> Reference:
    """The reference model at ``path`` as a triangle mesh in mm (``units`` as given)."""
    path = Path(path)
    scale = units_scale(units)
    if not path.is_file():
        raise StageError("reference model not found", path)
    if path.stat().st_size == 0:
        raise StageError("the reference model is empty (0 bytes)", path)
    suffix = path.suffix.lower()
    if suffix in MESH_SUFFIXES:
        vertices, faces = _read_mesh_file(path)
    elif suffix in CAD_SUFFIXES:
        vertices, faces = _read_cad_file(path, cad_tolerance_mm / scale)
    else:
        raise StageError(
            f"unknown reference format {path.suffix!r}; known: {', '.join(sorted(MESH_SUFFIXES | CAD_SUFFIXES))}", path
        )
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise StageError(
            "holds no triangles: the reference must be a surface mesh (or STEP/IGES solid), not a point cloud", path
        )
    if len(vertices) == 0 or not np.all(np.isfinite(vertices)):
        raise StageError("holds no finite vertex coordinates", path)
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise StageError("has face indices outside its vertex list", path)
    return Reference(path=path, vertices=vertices * scale, faces=faces.astype(np.int64))


def check_units(reference: Reference, scan_points: np.ndarray, units: str) -> None:
    """Refuse a reference whose size differs from the scan's by a units factor (10, 25.4, 1000, …).

    The scan is in mm; its bounding-box diagonal and the reference's must agree within 3×.
    """
    scan_diag = float(np.linalg.norm(np.ptp(scan_points, axis=0)))
    ratio = reference.diagonal_mm / max(scan_diag, 1e-12)
    if 1 / 3 <= ratio <= 3:
        return
    # The unit that would make them agree, relative to the stated one.
    factor = 1.0 / ratio * UNITS_MM[units]
    guess = min(UNITS_MM, key=lambda u: abs(np.log(UNITS_MM[u] / factor)))
    hint = f"; is it in {guess}? pass --units {guess}" if guess != units else ""
    raise StageError(
        f"is {ratio:.3g} times the scan's size ({reference.diagonal_mm:.4g} vs {scan_diag:.4g} mm "
        f"across, read as {units}){hint}",
        reference.path,
    )
