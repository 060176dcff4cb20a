"""E57 (ASTM E2807): a point cloud with intensity and normals, the exchange format of
metrology and surveying tools (CloudCompare, PolyWorks, GOM Inspect read it).

Written through libE57Format, the format's reference implementation (the ``libe57``
bindings of ``pye57``): one ``data3D`` scan, identity pose, coordinates ``cartesianX/Y/Z``
as 64-bit floats in **metres** (E57's unit; 1e-3 of our mm, so no precision is lost),
``intensity`` as 32-bit floats 0…1 (the cloud's grey), and the surface normals in the
``nor:`` extension (``nor:normalX/Y/Z``, http://www.libe57.org/E57_NOR_surface_normals.txt)
that CloudCompare and libE57Format's tools read.
"""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np

from pipeline.cache import atomic_path
from pipeline.formats._common import check_normals, check_points

NORMALS_URI = "http://www.libe57.org/E57_NOR_surface_normals.txt"
#: Points handed to libE57Format per write call (bounds the buffers' memory).
CHUNK = 1_000_000


def write_e57(path: Path | str, points, normals=None, grey=None, name: str = "p3d") -> Path:
    """Write a cloud as E57 atomically.

    points : (n, 3) float, mm. normals : (n, 3) unit or None. grey : (n,) 0…1 or None
    (written as intensity). Returns the path written.
    """
    from pye57 import libe57

    path = Path(path)
    points = check_points(path, points)
    normals = check_normals(path, normals, len(points))
    if len(points) == 0:
        raise ValueError(f"{path}: an E57 scan needs at least one point")
    if grey is not None:
        grey = np.asarray(grey, dtype=np.float64).reshape(-1)
        if len(grey) != len(points) or not np.all(np.isfinite(grey)):
            raise ValueError(f"{path}: grey must hold one finite value per point")
    metres = points * 1e-3
    with atomic_path(path) as tmp:
        imf = libe57.ImageFile(str(tmp), "w")
        try:
            _write(imf, libe57, metres, normals, grey, name)
        except BaseException:
            imf.cancel()
            raise
        imf.close()
    return path


def _write(imf, libe57, xyz: np.ndarray, normals, grey, name: str) -> None:
    root = imf.root()
    imf.extensionsAdd("", libe57.E57_V1_0_URI)
    if normals is not None:
        imf.extensionsAdd("nor", NORMALS_URI)
    root.set("formatName", libe57.StringNode(imf, "ASTM E57 3D Imaging Data File"))
    root.set("guid", libe57.StringNode(imf, f"{{{uuid.uuid4()}}}"))
    root.set("versionMajor", libe57.IntegerNode(imf, 1))
    root.set("versionMinor", libe57.IntegerNode(imf, 0))
    root.set("coordinateMetadata", libe57.StringNode(imf, ""))
    data3d = libe57.VectorNode(imf, True)
    root.set("data3D", data3d)
    root.set("images2D", libe57.VectorNode(imf, True))

    scan = libe57.StructureNode(imf)
    scan.set("guid", libe57.StringNode(imf, f"{{{uuid.uuid4()}}}"))
    scan.set("name", libe57.StringNode(imf, name))
    scan.set("description", libe57.StringNode(imf, "p3d structured-light scan, object frame"))
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    bounds = libe57.StructureNode(imf)
    for k, axis in enumerate("xyz"):
        bounds.set(f"{axis}Minimum", libe57.FloatNode(imf, float(lo[k])))
        bounds.set(f"{axis}Maximum", libe57.FloatNode(imf, float(hi[k])))
    scan.set("cartesianBounds", bounds)
    proto = libe57.StructureNode(imf)
    fields: dict[str, tuple[np.ndarray, str]] = {}
    for k, axis in enumerate("XYZ"):
        proto.set(
            f"cartesian{axis}", libe57.FloatNode(imf, float(lo[k]), libe57.E57_DOUBLE, float(lo[k]), float(hi[k]))
        )
        fields[f"cartesian{axis}"] = (xyz[:, k], "d")
    if grey is not None:
        g_lo, g_hi = float(grey.min()), float(grey.max())
        proto.set("intensity", libe57.FloatNode(imf, g_lo, libe57.E57_SINGLE, g_lo, g_hi))
        limits = libe57.StructureNode(imf)
        limits.set("intensityMinimum", libe57.FloatNode(imf, g_lo))
        limits.set("intensityMaximum", libe57.FloatNode(imf, g_hi))
        scan.set("intensityLimits", limits)
        fields["intensity"] = (grey, "f")
    if normals is not None:
        for k, axis in enumerate("XYZ"):
            proto.set(f"nor:normal{axis}", libe57.FloatNode(imf, 0.0, libe57.E57_SINGLE, -1.0, 1.0))
            fields[f"nor:normal{axis}"] = (normals[:, k], "f")
    codecs = libe57.VectorNode(imf, True)
    cv = libe57.CompressedVectorNode(imf, proto, codecs)
    scan.set("points", cv)
    data3d.append(scan)

    n = len(xyz)
    capacity = min(CHUNK, n)
    buffers = libe57.VectorSourceDestBuffer()
    staging = {}
    for field, (_, dtype) in fields.items():
        arr = np.empty(capacity, dtype)
        staging[field] = arr
        buffers.append(libe57.SourceDestBuffer(imf, field, arr, capacity, True, True))
    writer = cv.writer(buffers)
    for start in range(0, n, capacity):
        stop = min(n, start + capacity)
        for field, (values, _) in fields.items():
            staging[field][: stop - start] = values[start:stop]
        writer.write(stop - start)
    writer.close()


def read_e57(path: Path | str) -> dict[str, np.ndarray]:
    """Read the first scan of an E57 file: ``points`` (n, 3) mm, and ``grey`` (n,) and
    ``normals`` (n, 3) where the file has them (libE57Format's reader)."""
    from pye57 import libe57

    path = Path(path)
    imf = libe57.ImageFile(str(path), "r")
    try:
        scan = libe57.StructureNode(libe57.VectorNode(imf.root().get("data3D")).get(0))
        cv = libe57.CompressedVectorNode(scan.get("points"))
        proto = libe57.StructureNode(cv.prototype())
        n = cv.childCount()
        names = [f"cartesian{a}" for a in "XYZ"]
        if proto.isDefined("intensity"):
            names.append("intensity")
        if proto.isDefined("nor:normalX"):
            names += [f"nor:normal{a}" for a in "XYZ"]
        arrays, buffers = {}, libe57.VectorSourceDestBuffer()
        for field in names:
            arrays[field] = np.empty(n, "d" if field.startswith("cartesian") else "f")
            buffers.append(libe57.SourceDestBuffer(imf, field, arrays[field], n, True, True))
        reader = cv.reader(buffers)
        reader.read()
        reader.close()
    finally:
        imf.close()
    out = {"points": np.column_stack([arrays[f"cartesian{a}"] for a in "XYZ"]) * 1e3}
    if "intensity" in arrays:
        out["grey"] = arrays["intensity"]
    if "nor:normalX" in arrays:
        out["normals"] = np.column_stack([arrays[f"nor:normal{a}"] for a in "XYZ"]).astype(np.float64)
    return out
