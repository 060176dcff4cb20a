"""IGES 5.3 (ASCII, fixed 80-column records): the cloud as Point entities (type 116).

Every record is 80 columns: 72 of data, the section letter in column 73 (S start, G
global, D directory entry, P parameter data, T terminate) and the record's number within
its section in columns 74–80. Each point is one entity: a directory entry of two records
(entity type 116, a pointer to its parameter record, form 0, one parameter record) and one
parameter record ``116,x,y,z,0;`` (the 0: no display symbol) whose columns 66–72 point
back to the entry. The global section declares millimetres (unit flag 2), the
``,``/``;`` delimiters, the precision and the largest coordinate. Sequence numbers have
seven digits, so a file holds at most 4,999,999 points (two directory records each).
Coordinates with :data:`~pipeline.formats._common.DECIMALS` decimals.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from pipeline import __version__
from pipeline.cache import atomic_path
from pipeline.formats import text
from pipeline.formats._common import DECIMALS, check_points

CHUNK = 100_000
#: Directory records are numbered with seven digits, two per point.
MAX_POINTS = 9_999_999 // 2
POINT = 116


def _hollerith(value: str, longest: int = 48) -> str:
    """An IGES string ``nH…``: ASCII, cut to ``longest`` characters so it fits one record."""
    value = value.encode("ascii", errors="replace").decode("ascii")[:longest]
    return f"{len(value)}H{value}"


def _records(letter: str, payload: list[str]) -> list[str]:
    """Lines of 72 data columns + section letter + 7-digit sequence number."""
    return [f"{line:<72}{letter}{n:>7}\n" for n, line in enumerate(payload, start=1)]


def _wrap(params: list[str], width: int = 72) -> list[str]:
    """Global parameters joined by ``,`` and ended by ``;``, broken between parameters only."""
    lines, line = [], ""
    for i, p in enumerate(params):
        token = p + (";" if i == len(params) - 1 else ",")
        if len(token) > width:
            raise ValueError(f"an IGES global parameter is longer than {width} columns: {p!r}")
        if len(line) + len(token) > width:
            lines.append(line)
            line = ""
        line += token
    return lines + [line]


def write_iges(
    path: Path | str, points, name: str = "p3d", file_name: str | None = None, description: str = "point cloud"
) -> Path:
    """Write points as IGES Point entities, atomically.

    points : (n, 3) float, mm; n ≤ :data:`MAX_POINTS`.
    name : the product name in the global section.
    file_name : the file name recorded in the global section (default: ``path``'s name).
    description : the start section's text.
    Returns the path written.
    """
    path = Path(path)
    points = check_points(path, points)
    n = len(points)
    if n > MAX_POINTS:
        raise ValueError(
            f"{path}: IGES numbers records with 7 digits; {n} points exceed the {MAX_POINTS} one file can hold"
        )
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d.%H%M%S")
    largest = float(np.abs(points).max()) if n else 0.0
    start = _records("S", [f"p3d {__version__}: {description}, {n} points (IGES 116), mm"[:72]])
    glob = _records(
        "G",
        _wrap(
            [
                "1H,",
                "1H;",
                _hollerith(name),
                _hollerith(file_name or path.name),
                _hollerith("p3d"),
                _hollerith(f"p3d {__version__}"),
                "32",
                "38",
                "6",
                "308",
                "15",  # integer bits, single and double precision
                _hollerith(name),
                "1.0",
                "2",
                "2HMM",  # receiver's product, model scale, unit flag 2 = mm
                "1",
                "1.0",
                _hollerith(stamp),  # line weights, their width, creation date
                f"{10.0**-DECIMALS:.{DECIMALS}f}",
                repr(max(largest, 1.0)),
                "",
                "",
                "11",
                "0",
                _hollerith(stamp),  # author, organisation, version 11 = IGES 5.3
            ]
        ),
    )
    # Directory entry templates: fields of 8 columns (pointer and sequence filled per point).
    de1 = np.frombuffer(
        f"{POINT:>8}{0:>8}{0:>8}{0:>8}{0:>8}{0:>8}{0:>8}{0:>8}{'00000000':>8}D{0:>7}\n".encode("ascii"), dtype=np.uint8
    )
    de2 = np.frombuffer(
        f"{POINT:>8}{0:>8}{0:>8}{1:>8}{0:>8}{'':>8}{'':>8}{'':>8}{0:>8}D{0:>7}\n".encode("ascii"), dtype=np.uint8
    )
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write("".join(start + glob).encode("ascii"))
        for a, b in text.chunks(n, CHUNK):
            index = np.arange(a, b, dtype=np.int64)
            rec = np.empty((b - a, 2, 81), dtype=np.uint8)
            rec[:, 0], rec[:, 1] = de1, de2
            rec[:, 0, 8:16] = text.right_justify(text.integers(index + 1), 8)  # its parameter record
            rec[:, 0, 73:80] = text.right_justify(text.integers(2 * index + 1), 7)
            rec[:, 1, 73:80] = text.right_justify(text.integers(2 * index + 2), 7)
            f.write(rec.tobytes())
        for a, b in text.chunks(n, CHUNK):
            index = np.arange(a, b, dtype=np.int64)
            xyz = text.fixed(points[a:b], DECIMALS)
            data = text.join(b - a, [f"{POINT},".encode(), xyz[:, 0], b",", xyz[:, 1], b",", xyz[:, 2], b",0;"])
            try:
                data = text.left_justify(data, 64)
            except ValueError:
                raise ValueError(
                    f"{path}: a point's coordinates do not fit one IGES parameter "
                    f"record (64 columns); |x|, |y|, |z| must stay below 1e8 mm"
                ) from None
            f.write(
                text.join(
                    b - a,
                    [
                        data,
                        b" ",
                        text.right_justify(text.integers(2 * index + 1), 7),
                        b"P",
                        text.right_justify(text.integers(index + 1), 7),
                        b"\n",
                    ],
                ).tobytes()
            )
        f.write(f"{f'S{len(start):>7}G{len(glob):>7}D{2 * n:>7}P{n:>7}':<72}T{1:>7}\n".encode("ascii"))
    return path
