"""What a bench measured, as JSON, and whether it met its targets.

Every bench that a ``make bench*`` target runs ends with :meth:`Results.finish`: it writes
``build/bench/results/<bench>.json`` (:data:`FRESH`) and returns the exit status, 1 when a
target was missed (each miss printed as one line; ``P3D_BENCH_RESULTS`` names another
folder, e.g. for a trial run on a small session). The README's "Measured" table is made
from the checked-in copies under ``bench/results/`` (:data:`CHECKED_IN`) by
``python -m bench.readme_table``, which also copies fresh results over them
(``--update``).

A results file::

    {"bench": "run", "command": "make bench",
     "figures": {"median_um_worst": 12.2, ...},   # named numbers (or short strings)
     "measured": ["median_um_worst", ...],         # the figures this run measured
     "carried": {"precise_view0_median_um": "why"}, # figures this bench does not measure,
                                                   # kept from the checked-in file, with where they come from
     "targets": [{"figure": ..., "op": "<=", "limit": 15, "met": true}, ...],
     "tables": [{"title": ..., "header": [...], "rows": [[...], ...]}]}
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

ROOT = Path(__file__).resolve().parent.parent
CHECKED_IN = ROOT / "bench" / "results"
FRESH = ROOT / "build" / "bench" / "results"


@dataclass(frozen=True)
class Target:
    """A figure's bound: ``figure op limit`` must hold (op ``<=``, ``<``, ``>=`` or ``>``)."""

    figure: str
    op: str
    limit: float

    def met(self, value: float) -> bool:
        if self.op == "<=":
            return value <= self.limit
        if self.op == ">=":
            return value >= self.limit
        if self.op == "<":
            return value < self.limit
        if self.op == ">":
            return value > self.limit
        raise ValueError(f"unknown comparison {self.op!r}")


def load(bench: str, folder: Path = CHECKED_IN) -> dict[str, Any] | None:
    """A bench's results file from ``folder``, or None when there is none."""
    path = folder / f"{bench}.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


class Results:
    """Collects one bench run's figures and tables; :meth:`finish` writes them and checks the targets."""

    def __init__(
        self,
        bench: str,
        command: str,
        targets: Sequence[Target] = (),
        fresh: Path | None = None,
        checked_in: Path = CHECKED_IN,
    ):
        self.bench, self.command, self.targets = bench, command, list(targets)
        self.fresh = fresh or Path(os.environ.get("P3D_BENCH_RESULTS", FRESH))
        self.checked_in = checked_in
        self.figures: dict[str, Any] = {}
        self.tables: list[dict[str, Any]] = []

    def figure(self, name: str, value: Any) -> None:
        """Record a measured figure (a number, a bool or a short string)."""
        if hasattr(value, "item"):  # numpy scalars
            value = value.item()
        self.figures[name] = value

    def table(self, title: str, header: list[str], rows: list[list[str]]) -> None:
        """Record a printed table as it was printed (its cells are text)."""
        self.tables.append({"title": title, "header": list(header), "rows": [list(map(str, r)) for r in rows]})

    def finish(self) -> int:
        """Write ``<fresh>/<bench>.json`` (temporary name, then renamed) and return 1 when a
        target was missed or its figure not measured, else 0."""
        previous = load(self.bench, self.checked_in) or {}
        figures = dict(previous.get("figures", {}))
        carried = {k: v for k, v in previous.get("carried", {}).items() if k not in self.figures}
        figures.update(self.figures)
        checks, missed = [], []
        for t in self.targets:
            value = self.figures.get(t.figure)
            ok = value is not None and t.met(value)
            checks.append({"figure": t.figure, "op": t.op, "limit": t.limit, "met": ok})
            if not ok:
                missed.append(f"target missed: {self.bench}.{t.figure} = {value} (target {t.op} {t.limit})")
        out = {
            "bench": self.bench,
            "command": self.command,
            "source": f"measured by `{self.command}`" + ("; the carried figures as noted" if carried else ""),
            "figures": figures,
            "measured": sorted(self.figures),
            "carried": carried,
            "targets": checks,
            "tables": self.tables,
        }
        self.fresh.mkdir(parents=True, exist_ok=True)
        path = self.fresh / f"{self.bench}.json"
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(out, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
        tmp.replace(path)
        print(f"\nresults: {path}")
        for line in missed:
            print(line, file=sys.stderr)
        return 1 if missed else 0
