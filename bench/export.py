"""Export speed and completeness: a 2 M-point cloud and a 1 M-face mesh in every format.

``python -m bench.export [--points 2000000] [--grid 709] [--repeat 1] [--no-read] [--skip-read iges]
[--compare] [--out DIR]``

The cloud: points near an 80 mm sphere 100 mm off the origin, with normals and grey. The
mesh: a wavy height field on a ``--grid`` × ``--grid`` lattice (709: 502,681 vertices,
1,002,528 triangles), vertices and faces in random order (the worst case for the 3DS
split). Each file is written by our writer (the best time of ``--repeat`` writes, size, peak
of the memory numpy and Python allocate, from tracemalloc) and read back whole by a reader that is not ours (ezdxf and
assimp for DXF, numpy-stl for STL, gmsh's OpenCASCADE for IGES, trimesh for OBJ and PLY,
assimp for 3DS, numpy's loadtxt for XYZ, pye57 for E57, pygltflib for glTF, lib3mf for 3MF);
the table gives the count read and the largest coordinate difference against the written
precision (6 decimals in text, float32 in STL and 3DS, float32 about the box centre in glTF,
lib3mf's own float32 for 3MF). ``--compare`` times trimesh's OBJ and STL writers and pymeshlab's DXF writer on the
same mesh. Reading the 2 M-point IGES file back takes OpenCASCADE minutes and gigabytes.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench.results import Results, Target
from bench.run import table
from pipeline.formats.dxf import write_dxf
from pipeline.formats.e57 import write_e57
from pipeline.formats.gltf import write_glb
from pipeline.formats.iges import write_iges
from pipeline.formats.obj import write_obj
from pipeline.formats.ply import write_ply
from pipeline.formats.stl import write_stl
from pipeline.formats.tds import write_3ds
from pipeline.formats.tmf import write_3mf
from pipeline.formats.xyz import write_xyz

TEXT_TOL = 5e-7


def make_cloud(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = normals * 80.0 + [100.0, -40.0, 90.0] + rng.normal(scale=0.01, size=(n, 3))
    return points, normals, rng.uniform(0, 1, n).astype(np.float32)


def make_mesh(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n) * 0.3, np.arange(n) * 0.3)
    x, y = x.ravel() - 100.0, y.ravel() - 100.0
    vertices = np.column_stack([x, y, 150.0 + 8.0 * np.sin(x / 11.0) * np.cos(y / 13.0)])
    corner = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)).ravel()
    faces = np.concatenate(
        [np.column_stack([corner, corner + 1, corner + n + 1]), np.column_stack([corner, corner + n + 1, corner + n])]
    )
    perm = rng.permutation(len(vertices))
    return vertices[perm], np.argsort(perm)[faces][rng.permutation(len(faces))]


# -- independent readers: (count read, largest coordinate difference in mm) -------------------


def triangle_error(vertices, faces, read_vertices, read_faces) -> tuple[int, float]:
    """Read triangles matched to ours corner for corner (by nearest vertex); inf if any differs."""
    from scipy.spatial import cKDTree

    distance, index = cKDTree(vertices).query(read_vertices)

    def canonical(f):
        shift = np.argmin(f, axis=1)
        rolled = f[np.arange(len(f))[:, None], (shift[:, None] + np.arange(3)) % 3]
        return rolled[np.lexsort(rolled.T[::-1])]

    same = len(read_faces) == len(faces) and np.array_equal(canonical(index[read_faces]), canonical(faces))
    return len(read_faces), float(distance.max()) if same else float("inf")


def assimp_read(path: Path, work: Path, vertices, faces) -> tuple[int, float]:
    out = work / f"{path.stem}-assimp.obj"
    subprocess.run(["assimp", "export", str(path), str(out)], check=True, capture_output=True)
    import trimesh

    read = trimesh.load_mesh(out, process=False)
    v = np.asarray(read.vertices)
    v = np.column_stack([v[:, 0], -v[:, 2], v[:, 1]])  # assimp's y-up back to the files' z-up
    out.unlink()
    return triangle_error(vertices, faces, v, np.asarray(read.faces))


def read_xyz(path, points, **_):
    data = np.loadtxt(path)
    return len(data), float(np.abs(data[:, :3] - points).max())


def read_ply_trimesh(path, points, **_):
    import trimesh

    read = trimesh.load(path, process=False)
    return len(read.vertices), float(np.abs(np.asarray(read.vertices) - points).max())


def read_dxf_points(path, points, **_):
    from ezdxf.addons import iterdxf

    # opendxf streams the entities from the file (low memory); its single_pass_modelspace
    # loses the first entity of an R12 file with a TABLES section (ezdxf 1.4).
    doc = iterdxf.opendxf(str(path))
    try:
        found = np.array([e.dxf.location for e in doc.modelspace(types=["POINT"])])
    finally:
        doc.close()
    return len(found), float(np.abs(found - points).max()) if len(found) == len(points) else float("inf")


def read_iges(path, points, **_):
    import gmsh

    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.importShapes(str(path))
        gmsh.model.occ.synchronize()
        found = np.array([gmsh.model.getValue(0, t, []) for _, t in gmsh.model.getEntities(0)])
    finally:
        gmsh.finalize()
    return len(found), float(np.abs(found - points).max()) if len(found) == len(points) else float("inf")


def read_stl(path, vertices, faces, **_):
    from stl import mesh

    read = mesh.Mesh.from_file(str(path))
    return len(read.vectors), float(np.abs(read.vectors - vertices[faces]).max())


def read_ply_mesh(path, vertices, faces, **_):
    import trimesh

    read = trimesh.load(path, process=False)
    same = np.array_equal(read.faces, faces)
    return len(read.faces), float(np.abs(np.asarray(read.vertices) - vertices).max()) if same else float("inf")


def read_obj(path, vertices, faces, **_):
    import trimesh

    read = trimesh.load(path, process=False)
    same = np.array_equal(read.faces, faces)
    return len(read.faces), float(np.abs(read.vertices - vertices).max()) if same else float("inf")


def read_e57_pye57(path, points, **_):
    import pye57

    e = pye57.E57(str(path))
    raw = e.read_scan_raw(0, ignore_unsupported_fields=True)
    e.close()
    found = np.column_stack([raw["cartesianX"], raw["cartesianY"], raw["cartesianZ"]]) * 1e3  # metres → mm
    return len(found), float(np.abs(found - points).max()) if len(found) == len(points) else float("inf")


def read_glb_pygltflib(path, vertices, faces, **_):
    import pygltflib

    g = pygltflib.GLTF2().load(str(path))
    prim, blob = g.meshes[0].primitives[0], g.binary_blob()

    def accessor(i, dtype, width):
        a = g.accessors[i]
        view = g.bufferViews[a.bufferView]
        return np.frombuffer(blob, dtype, a.count * width, view.byteOffset + (a.byteOffset or 0)).reshape(
            a.count, width
        )

    found = (accessor(prim.attributes.POSITION, "<f4", 3) + np.asarray(g.nodes[0].translation)) * 1e3  # m → mm
    tri = accessor(prim.indices, "<u4", 1).reshape(-1, 3)
    same = np.array_equal(tri, faces)
    return len(tri), float(np.abs(found - vertices).max()) if same else float("inf")


def read_3mf_lib3mf(path, vertices, faces, **_):
    import lib3mf

    model = lib3mf.get_wrapper().CreateModel()
    model.QueryReader("3mf").ReadFromFile(str(path))
    objects = model.GetMeshObjects()
    objects.MoveNext()
    obj = objects.GetCurrentMeshObject()
    tri = np.array([t.Indices[0:3] for t in obj.GetTriangleIndices()])
    found = np.array([p.Coordinates[0:3] for p in obj.GetVertices()])
    same = np.array_equal(tri, faces)
    return len(tri), float(np.abs(found - vertices).max()) if same else float("inf")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=2_000_000, help="points in the cloud")
    parser.add_argument("--grid", type=int, default=709, help="mesh lattice side (2 (n-1)^2 triangles)")
    parser.add_argument("--repeat", type=int, default=1, help="writes per format; the best time is shown")
    parser.add_argument("--no-read", action="store_true", help="only write, do not read back")
    parser.add_argument("--skip-read", default="", help="comma-separated formats not to read back (e.g. iges)")
    parser.add_argument("--compare", action="store_true", help="also time trimesh's and pymeshlab's writers")
    parser.add_argument("--out", type=Path, help="folder for the files (default: a temporary one, removed)")
    args = parser.parse_args(argv)
    skip = {s.strip() for s in args.skip_read.split(",") if s.strip()}
    if shutil.which("assimp") is None and not args.no_read:
        sys.exit("the assimp command (Debian assimp-utils) is needed to read DXF and 3DS back")

    t = time.perf_counter()
    points, normals, grey = make_cloud(args.points)
    vertices, faces = make_mesh(args.grid)
    print(
        f"cloud {len(points):,} points, mesh {len(vertices):,} vertices / {len(faces):,} triangles "
        f"(made in {time.perf_counter() - t:.1f} s)"
    )
    work = args.out or Path(tempfile.mkdtemp(prefix="p3d-bench-export-"))
    work.mkdir(parents=True, exist_ok=True)
    cloud = dict(points=points)
    mesh = dict(vertices=vertices, faces=faces)
    cases: list[tuple[str, str, Callable[[Path], object], Callable, str, dict[str, Any]]] = [
        ("xyz", "cloud.xyz", lambda p: write_xyz(p, points, normals), read_xyz, "numpy loadtxt", cloud),
        (
            "ply",
            "cloud.ply",
            lambda p: write_ply(p, points, normals=normals, grey=grey),
            read_ply_trimesh,
            "trimesh",
            cloud,
        ),
        ("dxf", "cloud.dxf", lambda p: write_dxf(p, points=points), read_dxf_points, "ezdxf (opendxf)", cloud),
        ("iges", "cloud.igs", lambda p: write_iges(p, points), read_iges, "gmsh / OpenCASCADE", cloud),
        (
            "dxf",
            "mesh.dxf",
            lambda p: write_dxf(p, vertices=vertices, faces=faces),
            lambda p, **kw: assimp_read(p, work, **kw),
            "assimp",
            mesh,
        ),
        ("stl", "mesh.stl", lambda p: write_stl(p, vertices, faces), read_stl, "numpy-stl", mesh),
        ("stl", "mesh-ascii.stl", lambda p: write_stl(p, vertices, faces, ascii=True), read_stl, "numpy-stl", mesh),
        ("obj", "mesh.obj", lambda p: write_obj(p, vertices, faces), read_obj, "trimesh", mesh),
        (
            "3ds",
            "mesh.3ds",
            lambda p: write_3ds(p, vertices, faces),
            lambda p, **kw: assimp_read(p, work, **kw),
            "assimp",
            mesh,
        ),
        ("ply", "mesh.ply", lambda p: write_ply(p, vertices, faces=faces), read_ply_mesh, "trimesh", mesh),
        (
            "e57",
            "cloud.e57",
            lambda p: write_e57(p, points, normals, grey),
            read_e57_pye57,
            "pye57 (libE57Format)",
            cloud,
        ),
        ("glb", "mesh.glb", lambda p: write_glb(p, vertices, faces), read_glb_pygltflib, "pygltflib", mesh),
        ("3mf", "mesh.3mf", lambda p: write_3mf(p, vertices, faces), read_3mf_lib3mf, "lib3mf (float32)", mesh),
    ]
    rows = []
    written: list[tuple[str, float, float]] = []  # (format, write s, MB)
    counts_equal, max_error = True, 0.0
    try:
        for fmt, name, write, read, reader, data in cases:
            path = work / name
            times = []
            for _ in range(max(1, args.repeat)):
                tracemalloc.start()
                t = time.perf_counter()
                write(path)
                times.append(time.perf_counter() - t)
                peak = tracemalloc.get_traced_memory()[1] / 2**20
                tracemalloc.stop()
            seconds = min(times)
            size = path.stat().st_size / 2**20
            expected = len(data["faces"] if "faces" in data else data["points"])
            if args.no_read or fmt in skip:
                got, err, rs, reader = "-", "-", "-", "(not read)"
            else:
                t = time.perf_counter()
                n, e = read(path, **data)
                rs = f"{time.perf_counter() - t:.1f}"
                got = f"{n:,}" + ("" if n == expected else " MISSING")
                err = f"{e * 1e3:.4f}" if np.isfinite(e) else "MISMATCH"
                counts_equal &= n == expected
                max_error = max(max_error, e * 1e3) if np.isfinite(e) else float("inf")
            rows.append(
                [fmt, name, f"{expected:,}", f"{seconds:.2f}", f"{size:.0f}", f"{peak:.0f}", reader, got, err, rs]
            )
            written.append((fmt, seconds, size))
            print(f"  {name}: {seconds:.2f} s, {size:.0f} MB", flush=True)
            if not args.out:
                path.unlink()
        results = Results(
            "export", "make bench-stages", [Target("counts_equal", ">=", 1), Target("max_error_um", "<=", 0.01)]
        )
        table(
            f"export: write time (best of {max(1, args.repeat)}), size and read-back",
            [
                "format",
                "file",
                "entities",
                "write s",
                "MB",
                "peak MB",
                "read back by",
                "read",
                "max error µm",
                "read s",
            ],
            rows,
            results,
        )
        fastest, slowest = min(written, key=lambda w: w[1]), max(written, key=lambda w: w[1])
        for key, value in (
            ("counts_equal", int(counts_equal)),
            ("max_error_um", max_error),
            ("read_back", "all counts equal" if counts_equal else "counts differ"),
            ("fastest_s", fastest[1]),
            ("fastest_format", fastest[0].upper()),
            ("slowest_s", slowest[1]),
            ("slowest_format", slowest[0].upper()),
            ("slowest_mb", slowest[2]),
        ):
            results.figure(key, value)
        if args.compare:
            compare(work, vertices, faces, max(1, args.repeat))
    finally:
        if not args.out:
            shutil.rmtree(work, ignore_errors=True)
    return results.finish()


def compare(work: Path, vertices: np.ndarray, faces: np.ndarray, repeat: int = 1) -> None:
    """Other libraries' writers on the same mesh, for scale (best of ``repeat``)."""
    import pymeshlab
    import trimesh

    m = trimesh.Trimesh(vertices, faces, process=False)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, faces))
    ours = {
        "obj": lambda p: write_obj(p, vertices, faces),
        "stl": lambda p: write_stl(p, vertices, faces),
        "dxf": lambda p: write_dxf(p, vertices=vertices, faces=faces),
    }
    others = {
        "obj": ("trimesh", lambda p: m.export(p)),
        "stl": ("trimesh", lambda p: m.export(p)),
        "dxf": ("pymeshlab", lambda p: ms.save_current_mesh(str(p))),
    }
    rows = []
    for fmt in ("obj", "stl", "dxf"):
        row = [fmt]
        for label, write in (("p3d", ours[fmt]), others[fmt]):
            path = work / f"cmp-{label}.{fmt}"
            times = []
            for _ in range(repeat):
                t = time.perf_counter()
                write(path)
                times.append(time.perf_counter() - t)
            row += [label, f"{min(times):.2f}", f"{path.stat().st_size / 2**20:.0f}"]
            path.unlink()
        rows.append(row)
    table(
        f"the same {len(faces):,}-triangle mesh by other writers",
        ["format", "ours", "s", "MB", "other", "s", "MB"],
        rows,
    )


if __name__ == "__main__":
    sys.exit(main())
