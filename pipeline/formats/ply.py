"""PLY (Stanford polygon format): binary writer and a reader of the common variants.

``write_ply`` writes binary little-endian PLY through numpy structured arrays (2 M points
in a fraction of a second), atomically. Points are stored as ``double`` so micrometres
survive at any coordinate; normals and the grey value as ``float``; faces as
``list uchar int vertex_indices``.

``read_ply`` reads what ``write_ply`` writes and, more generally, ASCII, binary
little-endian and binary big-endian files with any scalar vertex properties and list
faces. A malformed, truncated or damaged file raises :class:`PlyError` (a ``StageError``,
a ``SessionError`` and a ``ValueError``) naming the file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Iterable, Mapping

import numpy as np

from pipeline.cache import atomic_path, open_input
from pipeline.errors import SessionError, StageError, one_line

#: PLY scalar type names (both spellings) to numpy type codes, without byte order.
PLY_TYPES: dict[str, str] = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
#: numpy type codes to the classic PLY names written by :func:`write_ply`.
PLY_NAMES: dict[str, str] = {
    "i1": "char",
    "u1": "uchar",
    "i2": "short",
    "u2": "ushort",
    "i4": "int",
    "u4": "uint",
    "f4": "float",
    "f8": "double",
}
FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
#: The numpy byte order of each binary format.
BYTE_ORDER = {"binary_little_endian": "<", "binary_big_endian": ">"}

#: Vertex property names that hold the grey value (the first found is read as "grey").
GREY_NAMES = ("intensity", "grey", "gray", "scalar_intensity")
#: Names the reader gives the standard vertex properties, and so reserves.
_STANDARD = {"x", "y", "z", "nx", "ny", "nz"}
#: Largest header accepted (comments included); beyond it the file is surely not PLY.
MAX_HEADER_BYTES = 1 << 20


class PlyError(StageError, SessionError, ValueError):
    """A PLY file is malformed, truncated or damaged; the message names the file.

    A :class:`StageError` (exit code 3) because the PLYs p3d reads are mostly stage outputs
    under ``work/``, and a :class:`SessionError` and ``ValueError`` for callers that read
    other files."""


@dataclass
class PlyProperty:
    """One property: ``dtype`` its numpy code; ``count_dtype`` set for a list property."""

    name: str
    dtype: str
    count_dtype: str | None = None


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list[PlyProperty] = field(default_factory=list)


@dataclass
class PlyHeader:
    """A parsed header; ``data_offset`` is where the body starts, in bytes."""

    format: str
    elements: list[PlyElement]
    comments: list[str]
    data_offset: int


# -- writing ---------------------------------------------------------------------------


def write_ply(
    path: Path | str,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    grey: np.ndarray | None = None,
    faces: np.ndarray | None = None,
    extra: Mapping[str, np.ndarray] | None = None,
    comments: Iterable[str] = (),
    durable: bool = False,
) -> Path:
    """Write a binary little-endian PLY file atomically.

    ``durable`` forces the data to disk before the rename, for a file no stamp guards;
    stage outputs, exports included, are guarded by the size in their stamp instead.

    path : the file to write (its folder is created).
    points : (n, 3) float, mm; stored as double x, y, z.
    normals : (n, 3) float or None; stored as float nx, ny, nz.
    grey : (n,) float or None; stored as float ``intensity``.
    faces : (m, k) int or None, vertex indices; stored as list uchar int vertex_indices.
    extra : more per-vertex properties, name -> (n,) array of an integer, float or bool
        dtype (bool is stored as uchar, int64 as int, float64 as double).
    comments : header comment lines (no line breaks).
    Returns the path written.
    """
    path = Path(path)
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path}: points must have shape (n, 3), got {points.shape}")
    n = len(points)
    # Groups of properties stored side by side: (names, type code, (n,) or (n, k) values).
    # A group is one sub-array field, so filling it is one strided copy, not k of them.
    groups: list[tuple[tuple[str, ...], str, np.ndarray]] = [(("x", "y", "z"), "f8", points)]
    if normals is not None:
        normals = np.asarray(normals)
        if normals.shape != (n, 3):
            raise ValueError(f"{path}: normals must have shape ({n}, 3), got {normals.shape}")
        groups.append((("nx", "ny", "nz"), "f4", normals))
    if grey is not None:
        groups.append((("intensity",), "f4", _per_vertex(path, "grey", grey, n)))
    for name, values in (extra or {}).items():
        values = _per_vertex(path, name, values, n)
        taken = {nm for names, _, _ in groups for nm in names}
        if not name.isidentifier() or name in taken:
            raise ValueError(f"{path}: extra property name {name!r} is not a free identifier")
        code = _storage_code(path, name, values.dtype)
        if values.dtype.kind in "iu" and values.size and values.dtype.itemsize > np.dtype(code).itemsize:
            info = np.iinfo(code)
            if values.min() < info.min or values.max() > info.max:
                raise ValueError(f"{path}: extra property {name!r} exceeds the range of PLY {PLY_NAMES[code]}")
        groups.append(((name,), code, values))
    vertex = np.empty(
        n,
        dtype=[
            (f"g{i}", "<" + code, (len(names),) if len(names) > 1 else ()) for i, (names, code, _) in enumerate(groups)
        ],
    )
    for i, (_, _, values) in enumerate(groups):
        vertex[f"g{i}"] = values

    face_block = None
    if faces is not None:
        face_block = _face_records(path, faces, n)

    lines = ["ply", "format binary_little_endian 1.0"]
    for text in comments:
        text = str(text)
        if "\n" in text or "\r" in text:
            raise ValueError(f"{path}: a PLY comment cannot hold a line break: {text!r}")
        lines.append(f"comment {text}".rstrip())
    lines.append(f"element vertex {n}")
    lines += [f"property {PLY_NAMES[code]} {name}" for names, code, _ in groups for name in names]
    if face_block is not None:
        lines += [f"element face {len(face_block)}", "property list uchar int vertex_indices"]
    lines.append("end_header")
    header = ("\n".join(lines) + "\n").encode("ascii")

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            vertex.tofile(f)
            if face_block is not None:
                face_block.tofile(f)
            if durable:
                f.flush()
                os.fsync(f.fileno())
    return path


def _per_vertex(path: Path, name: str, values, n: int) -> np.ndarray:
    values = np.asarray(values)
    if values.shape != (n,):
        raise ValueError(f"{path}: {name} must have shape ({n},), got {values.shape}")
    return values


def _storage_code(path: Path, name: str, dtype: np.dtype) -> str:
    """PLY type code for an extra property's dtype (64-bit integers narrowed to 32)."""
    if dtype == np.bool_:
        return "u1"
    if dtype.kind in "iu":
        return f"{dtype.kind}{min(dtype.itemsize, 4)}"
    if dtype.kind == "f":
        return "f8" if dtype.itemsize >= 8 else "f4"
    raise ValueError(f"{path}: extra property {name!r} has dtype {dtype}, which PLY cannot store")


def _face_records(path: Path, faces, n: int) -> np.ndarray:
    """(m,) structured records: uchar count, then int32 indices."""
    faces = np.asarray(faces)
    if faces.ndim != 2 or not 3 <= faces.shape[1] <= 255 or faces.dtype.kind not in "iu":
        raise ValueError(
            f"{path}: faces must be an (m, k) integer array with 3 <= k <= 255, "
            f"got shape {faces.shape}, dtype {faces.dtype}"
        )
    if faces.size and (faces.min() < 0 or faces.max() >= n):
        raise ValueError(f"{path}: face vertex indices must lie in 0 .. {n - 1}")
    k = faces.shape[1]
    block = np.empty(len(faces), dtype=[("count", "u1"), ("indices", "<i4", (k,))])
    block["count"] = k
    block["indices"] = faces
    return block


# -- reading ---------------------------------------------------------------------------


def read_ply(path: Path | str) -> dict[str, np.ndarray]:
    """Read a PLY file (ASCII, binary little- or big-endian).

    Returns arrays by name, in native byte order:

    - ``points`` (n, 3) float64, from x, y, z;
    - ``normals`` (n, 3) from nx, ny, nz, if present;
    - ``grey`` (n,) from the first of ``intensity``, ``grey``, ``gray``, ``scalar_intensity``;
    - ``faces`` (m, k) int64 from the face element's vertex_indices (or vertex_index)
      list; faces of mixed sizes are split into triangles (fans);
    - every other vertex property under its own name (``red``, ``quality``, …), and the
      scalar properties of other elements as ``"<element>.<property>"``.

    Raises :class:`PlyError` naming the file if it is missing, malformed, truncated, longer
    than its header declares, or holds values no PLY of points may hold: a non-finite
    coordinate or normal, a face index outside the vertices, a face of fewer than three.
    The header's counts are checked against the file's size before anything is allocated,
    so a forged count costs nothing.
    """
    path = Path(path)
    if path.is_dir():
        raise PlyError("is a folder, not a PLY file", path)
    try:
        with open_input(path) as f:  # hashed as it is read when the stage runner watches it
            header = _read_header(f, path)
            body = os.fstat(f.fileno()).st_size - header.data_offset
            _check_declared_size(header, body, path)
            f.seek(header.data_offset)
            if header.format == "ascii":
                raw = _read_ascii_body(f, header, path)
            else:
                raw = _read_binary_body(f, header, BYTE_ORDER[header.format], path)
                _check_nothing_follows(f, path)
    except OSError as exc:
        raise PlyError(f"cannot be read ({exc.strerror or exc})", path) from None
    return _assemble(raw, path)


def _check_declared_size(header: PlyHeader, body: int, path: Path) -> None:
    """The smallest body the header's counts need must fit in the ``body`` bytes there are."""
    need = 0
    for el in header.elements:
        if header.format == "ascii":  # a value and its separator take at least two bytes
            per_record = 2 * len(el.properties)
        else:
            per_record = sum(np.dtype(p.count_dtype or p.dtype).itemsize for p in el.properties)
        need += el.count * per_record
        if need > body + (1 if header.format == "ascii" else 0):
            raise PlyError(
                f"truncated or forged: element {el.name!r} declares {el.count} records, which need "
                f"at least {need} bytes; the body holds {body}",
                path,
            )


def _check_nothing_follows(f: BinaryIO, path: Path) -> None:
    """After the last element of a binary body only line breaks or spaces may follow."""
    rest = f.read(4097)
    if rest.strip(b" \r\n\t\0"):
        raise PlyError(
            f"{'more than 4096' if len(rest) > 4096 else len(rest)} bytes follow the last element "
            "(a count in the header is wrong, or the file is damaged)",
            path,
        )


def read_ply_header(path: Path | str) -> PlyHeader:
    """The parsed header of a PLY file (format, elements, comments)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            return _read_header(f, path)
    except OSError as exc:
        raise PlyError(f"cannot be read ({exc.strerror or exc})", path) from exc


def _read_header(f: BinaryIO, path: Path) -> PlyHeader:
    data = b""
    while True:
        end = _find_end_header(data)
        if end is not None:
            break
        chunk = f.read(65536)
        if not chunk or len(data) > MAX_HEADER_BYTES:
            what = "is empty" if not data else "has no end_header line (not PLY, or truncated)"
            raise PlyError(f"malformed PLY header: {what}", path)
        data += chunk
    text_end, data_offset = end
    try:
        lines = data[:text_end].decode("ascii").splitlines()
    except UnicodeDecodeError as exc:
        raise PlyError("malformed PLY header: not ASCII text", path) from exc
    return _parse_header(lines, data_offset, path)


def _find_end_header(data: bytes) -> tuple[int, int] | None:
    """(end of the header text, start of the body) once ``end_header`` and its line break are in."""
    for marker in (b"\nend_header\r\n", b"\nend_header\n", b"\rend_header\r"):
        i = data.find(marker)
        if i >= 0:
            return i + 1 + len(b"end_header"), i + len(marker)
    return None


def _parse_header(lines: list[str], data_offset: int, path: Path) -> PlyHeader:
    def bad(msg: str, number: int) -> PlyError:
        return PlyError(f"malformed PLY header, line {number}: {msg}", path)

    if not lines or lines[0].strip() != "ply":
        raise PlyError("malformed PLY header: the file does not start with 'ply'", path)
    fmt = None
    elements: list[PlyElement] = []
    comments: list[str] = []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words:
            continue
        key = words[0]
        if key == "comment":
            comments.append(line.strip()[len("comment") :].strip())
        elif key == "obj_info":
            continue
        elif key == "format":
            if len(words) != 3 or words[1] not in FORMATS or words[2] != "1.0":
                raise bad(f"unsupported format line {line.strip()!r}", number)
            fmt = words[1]
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise bad(f"element needs a name and a count: {line.strip()!r}", number)
            elements.append(PlyElement(words[1], int(words[2])))
        elif key == "property":
            if not elements:
                raise bad("property before any element", number)
            elements[-1].properties.append(_parse_property(words, line, number, bad))
        elif key == "end_header":
            break
        else:
            raise bad(f"unknown keyword {key!r}", number)
    if fmt is None:
        raise PlyError("malformed PLY header: no format line", path)
    for el in elements:
        names = [p.name for p in el.properties]
        if len(set(names)) != len(names):
            raise PlyError(f"malformed PLY header: element {el.name!r} repeats a property name", path)
    return PlyHeader(fmt, elements, comments, data_offset)


def _parse_property(words, line, number, bad) -> PlyProperty:
    if len(words) == 3 and words[1] in PLY_TYPES:
        return PlyProperty(words[2], PLY_TYPES[words[1]])
    if len(words) == 5 and words[1] == "list" and words[2] in PLY_TYPES and words[3] in PLY_TYPES:
        if PLY_TYPES[words[2]][0] not in "iu":
            raise bad(f"a list count must have an integer type: {line.strip()!r}", number)
        return PlyProperty(words[4], PLY_TYPES[words[3]], PLY_TYPES[words[2]])
    raise bad(f"malformed property {line.strip()!r}", number)


def _read_binary_body(f: BinaryIO, header: PlyHeader, order: str, path: Path) -> dict[str, dict]:
    """{element: {property: array}}; list properties give a list-of-arrays or (m, k) array."""
    out: dict[str, dict] = {}
    for el in header.elements:
        if all(p.count_dtype is None for p in el.properties):
            dtype = np.dtype([(p.name, order + p.dtype) for p in el.properties])
            records = _read_exact(f, dtype, el.count, el, path)
            out[el.name] = {p.name: records[p.name] for p in el.properties}
        else:
            out[el.name] = _read_binary_lists(f, el, order, path)
    return out


def _read_exact(f: BinaryIO, dtype: np.dtype, count: int, el: PlyElement, path: Path) -> np.ndarray:
    data = f.read(dtype.itemsize * count)
    if len(data) < dtype.itemsize * count:
        raise PlyError(
            f"truncated: element {el.name!r} needs {count} records of {dtype.itemsize} "
            f"bytes, the file holds only {len(data) // max(dtype.itemsize, 1)}",
            path,
        )
    return np.frombuffer(data, dtype=dtype, count=count)


def _read_binary_lists(f: BinaryIO, el: PlyElement, order: str, path: Path) -> dict:
    """An element with list properties. Fast path: every list as long as in the first record."""
    if el.count == 0:
        return {p.name: (np.zeros(0, p.dtype) if p.count_dtype is None else []) for p in el.properties}
    start = f.tell()
    dtype = np.dtype(_first_record_layout(f, el, order, path))
    f.seek(start)
    data = f.read(dtype.itemsize * el.count)
    if len(data) >= dtype.itemsize * el.count:
        records = np.frombuffer(data, dtype=dtype, count=el.count)
        lists = [p for p in el.properties if p.count_dtype is not None]
        if all(np.all(records[p.name + "#count"] == records.dtype[p.name].shape[0]) for p in lists):
            f.seek(start + dtype.itemsize * el.count)
            return {p.name: records[p.name] for p in el.properties}
    f.seek(start)
    return _read_binary_lists_slowly(f, el, order, path)


def _first_record_layout(f: BinaryIO, el: PlyElement, order: str, path: Path):
    """A structured dtype for the element assuming every record is shaped like the first."""
    layout: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    for p in el.properties:
        if p.count_dtype is None:
            size = np.dtype(p.dtype).itemsize
            if len(f.read(size)) < size:
                raise PlyError(f"truncated inside element {el.name!r}", path)
            layout.append((p.name, order + p.dtype))
        else:
            cdt = np.dtype(order + p.count_dtype)
            raw = f.read(cdt.itemsize)
            if len(raw) < cdt.itemsize:
                raise PlyError(f"truncated inside element {el.name!r}", path)
            k = int(np.frombuffer(raw, dtype=cdt)[0])
            if k < 0:
                raise PlyError(f"negative list length in element {el.name!r}", path)
            f.seek(k * np.dtype(p.dtype).itemsize, os.SEEK_CUR)
            layout += [(p.name + "#count", order + p.count_dtype), (p.name, order + p.dtype, (k,))]
    return layout


def _read_binary_lists_slowly(f: BinaryIO, el: PlyElement, order: str, path: Path) -> dict:
    """Record by record, for lists of varying length (rare: mixed polygons)."""
    values: dict[str, list] = {p.name: [] for p in el.properties}
    for _ in range(el.count):
        for p in el.properties:
            if p.count_dtype is None:
                values[p.name].append(_read_exact(f, np.dtype(order + p.dtype), 1, el, path)[0])
            else:
                k = int(_read_exact(f, np.dtype(order + p.count_dtype), 1, el, path)[0])
                if k < 0:
                    raise PlyError(f"negative list length in element {el.name!r}", path)
                values[p.name].append(_read_exact(f, np.dtype(order + p.dtype), k, el, path))
    return {p.name: (np.array(values[p.name]) if p.count_dtype is None else values[p.name]) for p in el.properties}


def _read_ascii_body(f: BinaryIO, header: PlyHeader, path: Path) -> dict[str, dict]:
    text = f.read().decode("ascii", errors="replace")
    tokens = text.split()
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError as exc:
        raise PlyError(f"malformed ASCII PLY body ({one_line(exc, 80)})", path) from None
    out: dict[str, dict] = {}
    pos = 0
    for el in header.elements:
        if all(p.count_dtype is None for p in el.properties):
            width = len(el.properties)
            if pos + width * el.count > values.size:
                raise PlyError(f"truncated: element {el.name!r} needs {el.count} lines of {width} values", path)
            block = values[pos : pos + width * el.count].reshape(el.count, width)
            pos += width * el.count
            out[el.name] = {p.name: _cast(block[:, i], p.dtype, p.name, path) for i, p in enumerate(el.properties)}
        else:
            try:
                out[el.name], pos = _ascii_lists(values, pos, el, path)
            except (ValueError, OverflowError) as exc:  # a list length that is not a count
                if isinstance(exc, PlyError):
                    raise
                raise PlyError(f"malformed list in element {el.name!r} ({exc})", path) from exc
    if pos != values.size:
        raise PlyError(
            f"{values.size - pos} values follow the last element (a count in the header is wrong, "
            "or the file is damaged)",
            path,
        )
    return out


def _cast(values: np.ndarray, dtype: str, name: str, path: Path) -> np.ndarray:
    """ASCII values (float64) as the property's type; an integer property's values must be
    integers within its range (a damaged digit must not wrap around silently)."""
    if np.dtype(dtype).kind in "iu" and values.size:
        info = np.iinfo(dtype)
        if not (
            np.all(np.isfinite(values))
            and values.min() >= info.min
            and values.max() <= info.max
            and np.all(values == np.round(values))
        ):
            raise PlyError(f"property {name!r} holds a value that is not a {np.dtype(dtype).name}", path)
    with np.errstate(over="ignore", invalid="ignore"):  # float narrowing: an overflow becomes inf, checked later
        return values.astype(dtype)


def _ascii_lists(values: np.ndarray, pos: int, el: PlyElement, path: Path):
    """An ASCII element with lists: every record like the first if possible, else one by one."""
    cols: dict[str, list] = {p.name: [] for p in el.properties}
    # Width of the first record, then check that the counts repeat at that stride.
    widths, q = [], pos
    for p in el.properties:
        if q >= values.size:
            break
        k = int(min(max(values[q], 0), values.size)) if p.count_dtype is not None and np.isfinite(values[q]) else 0
        widths.append(1 + k if p.count_dtype is not None else 1)
        q += widths[-1]
    stride = sum(widths)
    if el.count and len(widths) == len(el.properties) and pos + stride * el.count <= values.size:
        block = values[pos : pos + stride * el.count].reshape(el.count, stride)
        offsets = np.cumsum([0] + widths[:-1])
        uniform = all(
            p.count_dtype is None or np.all(block[:, o] == w - 1) for p, o, w in zip(el.properties, offsets, widths)
        )
        if uniform:
            out = {}
            for p, o, w in zip(el.properties, offsets, widths):
                part = block[:, o] if p.count_dtype is None else block[:, o + 1 : o + w]
                out[p.name] = _cast(part, p.dtype, p.name, path)
            return out, pos + stride * el.count
    for _ in range(el.count):
        for p in el.properties:
            if pos >= values.size:
                raise PlyError(f"truncated inside element {el.name!r}", path)
            if p.count_dtype is None:
                cols[p.name].append(values[pos])
                pos += 1
            else:
                k = values[pos]
                if not (0 <= k <= values.size - pos - 1) or k != int(k):
                    raise PlyError(f"truncated inside element {el.name!r}", path)
                k = int(k)
                cols[p.name].append(_cast(values[pos + 1 : pos + 1 + k], p.dtype, p.name, path))
                pos += 1 + k
    return {
        p.name: (np.array(cols[p.name], dtype=p.dtype) if p.count_dtype is None else cols[p.name])
        for p in el.properties
    }, pos


def _assemble(raw: dict[str, dict], path: Path) -> dict[str, np.ndarray]:
    """Name the arrays: points, normals, grey, faces, the rest as they are."""
    out: dict[str, np.ndarray] = {}
    if "vertex" not in raw:  # every PLY p3d reads is a cloud or a mesh
        raise PlyError("has no vertex element", path)
    vertex = raw["vertex"]
    if not {"x", "y", "z"} <= vertex.keys():
        raise PlyError("the vertex element lacks x, y or z", path)
    out["points"] = np.column_stack([vertex[k] for k in "xyz"]).astype(np.float64)
    if not np.all(np.isfinite(out["points"])):
        bad = int(np.flatnonzero(~np.isfinite(out["points"]).all(axis=1))[0])
        raise PlyError(f"vertex {bad} has a non-finite coordinate (the file is damaged)", path)
    if {"nx", "ny", "nz"} <= vertex.keys():
        out["normals"] = _native(np.column_stack([vertex[k] for k in ("nx", "ny", "nz")]))
        if out["normals"].dtype.kind == "f" and not np.all(np.isfinite(out["normals"])):
            bad = int(np.flatnonzero(~np.isfinite(out["normals"]).all(axis=1))[0])
            raise PlyError(f"vertex {bad} has a non-finite normal (the file is damaged)", path)
    grey = next((g for g in GREY_NAMES if g in vertex), None)
    if grey is not None:
        out["grey"] = _native(vertex[grey])
    for name, values in vertex.items():
        if name not in _STANDARD and name != grey:
            out[name] = _native(values) if isinstance(values, np.ndarray) else values
    face = raw.get("face", {})
    key = next((k for k in ("vertex_indices", "vertex_index") if k in face), None)
    if key is not None:
        out["faces"] = _faces_array(face[key], path)
        n = len(out.get("points", ()))
        faces = out["faces"]
        if faces.size and (faces.min() < 0 or faces.max() >= n):
            raise PlyError(
                f"a face refers to vertex {int(faces.max() if faces.max() >= n else faces.min())}, "
                f"but there are {n} vertices (0 … {n - 1})",
                path,
            )
    for el, props in raw.items():
        if el in ("vertex", "face"):
            continue
        for name, values in props.items():
            if isinstance(values, np.ndarray):
                out[f"{el}.{name}"] = _native(values)
    return out


def _faces_array(lists, path: Path) -> np.ndarray:
    """(m, k) int64 faces; lists of mixed lengths become triangle fans. Non-integer or
    non-finite indices and faces of fewer than three vertices are a PlyError."""
    if isinstance(lists, np.ndarray):
        if lists.ndim == 2 and 0 < lists.shape[1] < 3:
            raise PlyError(f"faces have {lists.shape[1]} vertices; a face needs at least 3", path)
        _integral(lists, path)
        return lists.astype(np.int64).reshape(len(lists), -1)
    if not lists:
        return np.zeros((0, 3), dtype=np.int64)
    short = next((i for i, f in enumerate(lists) if len(f) < 3), None)
    if short is not None:
        raise PlyError(f"face {short} has {len(lists[short])} vertices; a face needs at least 3", path)
    for f in lists:
        _integral(f, path)
    tris = [np.stack([np.full(len(f) - 2, f[0]), f[1:-1], f[2:]], axis=1) for f in lists if len(f) >= 3]
    return np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), dtype=np.int64)


def _integral(indices: np.ndarray, path: Path) -> None:
    if (
        indices.dtype.kind == "f"
        and indices.size
        and not (
            np.all(np.isfinite(indices)) and np.all(indices == np.round(indices)) and np.abs(indices).max() < 2**62
        )
    ):
        raise PlyError("a face index is not an integer (the file is damaged)", path)


def _native(a: np.ndarray) -> np.ndarray:
    """A contiguous copy in native byte order."""
    return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("="))
