"""Stage registry and runner: content-keyed freshness, atomic commit, provenance stamps.

A stage is data (:class:`StageSpec`) plus a work function. Its cache key is the
sha256 of canonical JSON of (stage name, version, its cache-relevant parameters,
the content digests of what it reads: raw captured files, upstream outputs as
recorded in their stamps, the calibration). Per-view stages have one key per
view. A stage whose key matches its stamp is fresh and skipped.

Commit protocol for one unit (a view of a per-view stage, or a whole merged
stage): the work function writes to temporary paths; the runner removes the old
stamp, renames the outputs into place, then writes the new stamp last. A unit
that fails leaves its previous outputs and stamp untouched.
"""

from __future__ import annotations

import json
import resource
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from pydantic import BaseModel

from pipeline import __version__
from pipeline.cache import canonical_json, digest_file, digest_json, temporary_name, write_json_atomic
from pipeline.config import PipelineConfig, cache_relevant
from pipeline.errors import P3dError, StageError
from pipeline.session import Session, view_name


@dataclass
class StageContext:
    """What a work function gets: the session, its own parameters, one view (or None)."""

    session: Session
    spec: "StageSpec"
    params: BaseModel
    view: int | None
    views: list[int]
    _temporaries: dict[str, Path] = field(default_factory=dict)

    def output(self, name: str) -> Path:
        """Temporary path to write the declared output ``name`` to (renamed on success)."""
        final = self.spec.output_path(self.session, name, self.view)
        if name not in self._temporaries:
            final.parent.mkdir(parents=True, exist_ok=True)
            self._temporaries[name] = temporary_name(final)
        return self._temporaries[name]

    def input(self, stage: str, name: str, view: int | None = None) -> Path:
        """Final path of an upstream stage's output (already fresh when this runs)."""
        spec = STAGES[stage]
        return spec.output_path(self.session, name, view if spec.per_view else None)


@dataclass(frozen=True)
class StageSpec:
    """A stage declared as data.

    name : also the config section and the folder under ``work/``.
    version : bump when the code changes results; it is part of every key.
    per_view : one unit of work per view (decode, cloud) or one for the session.
    needs : upstream stages whose outputs it reads.
    outputs : output name → path template under ``work/<name>/`` (``{view}`` is the view folder
        name, ``{session}`` the session folder's name).
    raw_inputs : files it reads from the captured session, per unit (relative digests go in the key).
    uses_calibration : whether calibration.json is part of the key.
    work : the function that computes a unit; returns metrics for the stamp.
    preflight : cheap checks of every unit's inputs, run before any stage computes
        anything, so bad input is reported without writing a single output.
    active_outputs : for a stage whose outputs depend on its parameters (export: the
        chosen formats), the names of ``outputs`` it writes under those parameters.
    output_root : the folder its outputs go to when not ``work/<name>/`` (export:
        ``exports/``); stamps stay under ``work/<name>/`` either way.
    """

    name: str
    version: int
    per_view: bool
    needs: tuple[str, ...]
    outputs: dict[str, str]
    work: Callable[[StageContext], dict[str, Any]]
    raw_inputs: Callable[[Session, int | None], list[Path]] = lambda session, view: []
    uses_calibration: bool = False
    description: str = ""
    preflight: Callable[[Session, list[int]], None] | None = None
    active_outputs: Callable[[BaseModel], tuple[str, ...]] | None = None
    output_root: Callable[[Session], Path] | None = None

    def output_names(self, params: BaseModel) -> tuple[str, ...]:
        """The outputs this stage writes under ``params``."""
        return tuple(self.active_outputs(params)) if self.active_outputs else tuple(self.outputs)

    def output_path(self, session: Session, name: str, view: int | None) -> Path:
        template = self.outputs[name]
        root = self.output_root(session) if self.output_root else session.stage_dir(self.name)
        return root / template.format(view=view_name(view) if view is not None else "", session=session.name)

    def stamp_path(self, session: Session, view: int | None) -> Path:
        stem = f"view-{view_name(view)}" if view is not None else "stage"
        return session.stage_dir(self.name) / f"{stem}.stamp.json"

    def params_for(self, config: PipelineConfig) -> BaseModel:
        return getattr(config, self.name)


#: Registry of stages, in pipeline order. Stage modules add themselves via :func:`register`.
STAGES: dict[str, StageSpec] = {}


def register(spec: StageSpec) -> StageSpec:
    for need in spec.needs:
        if need not in STAGES:
            raise RuntimeError(f"stage {spec.name} needs {need}, which is not registered before it")
    STAGES[spec.name] = spec
    return spec


def stage_order() -> list[str]:
    return list(STAGES)


# -- keys and stamps -------------------------------------------------------------------

def read_stamp(path: Path) -> dict[str, Any] | None:
    """A stamp, or None when missing or unreadable (an unreadable stamp means: recompute)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):  # RecursionError: nested thousands deep
        return None


def _calibration_digest(session: Session) -> str:
    # The validated model, canonically serialised: reformatting the file changes nothing.
    return digest_json(session.calibration.model_dump(mode="json"))


def unit_inputs(spec: StageSpec, session: Session, view: int | None, views: list[int]) -> dict[str, str]:
    """Relative path → content digest of everything a unit reads.

    Upstream outputs are taken from their stamps (digested when written), so a
    key is cheap; an upstream unit without a stamp raises StageError.
    """
    inputs: dict[str, str] = {}
    for path in spec.raw_inputs(session, view):
        if not path.is_file():
            raise StageError("input file is missing", path)
        inputs[session.relative(path)] = digest_file(path)
    if spec.uses_calibration:
        inputs["calibration"] = _calibration_digest(session)
    for need in spec.needs:
        up = STAGES[need]
        up_views = [view] if (up.per_view and spec.per_view) else (views if up.per_view else [None])
        for v in up_views:
            stamp = read_stamp(up.stamp_path(session, v))
            if stamp is None:
                raise StageError(f"stage {need} has not run for {'view ' + view_name(v) if v is not None else 'this session'}; "
                                 f"run `p3d {need}` first", up.stamp_path(session, v))
            inputs.update(stamp["outputs"])
    return inputs


def unit_key(spec: StageSpec, params: BaseModel, inputs: dict[str, str]) -> str:
    return digest_json({"stage": spec.name, "version": spec.version,
                        "params": cache_relevant(params), "inputs": inputs})


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MB.

    /proc's VmHWM belongs to the process's own address space; Linux's ``ru_maxrss``
    keeps a parent's peak across fork + exec, so a child started by a big process
    would be charged for it.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB elsewhere too


# -- running ---------------------------------------------------------------------------

@dataclass
class UnitResult:
    stage: str
    view: int | None
    status: str  # "computed" | "fresh"
    seconds: float = 0.0
    metrics: dict[str, Any] = field(default_factory=dict)


ProgressFn = Callable[[str, int | None, int, int, str], None]


def units_of(spec: StageSpec, views: list[int]) -> list[int | None]:
    return list(views) if spec.per_view else [None]


def run_unit(spec: StageSpec, session: Session, config: PipelineConfig, view: int | None,
             views: list[int], force: bool = False) -> UnitResult:
    """Compute one unit if it is not fresh, committing outputs then stamp."""
    params = spec.params_for(config)
    inputs = unit_inputs(spec, session, view, views)
    key = unit_key(spec, params, inputs)
    stamp_path = spec.stamp_path(session, view)
    old = read_stamp(stamp_path)
    if not force and old is not None and old.get("key") == key and _outputs_present(spec, session, view, old, params):
        return UnitResult(spec.name, view, "fresh", metrics=old.get("metrics", {}))

    ctx = StageContext(session=session, spec=spec, params=params, view=view, views=views)
    started = time.perf_counter()
    try:
        metrics = spec.work(ctx) or {}
        missing = [n for n in spec.output_names(params)
                   if n not in ctx._temporaries or not ctx._temporaries[n].is_file()]
        if missing:
            raise StageError(f"stage {spec.name} did not write its output(s) {', '.join(missing)}")
        seconds = time.perf_counter() - started
        outputs, sizes = {}, {}
        # The old stamp goes first: new outputs beside an old stamp must never look fresh.
        stamp_path.unlink(missing_ok=True)
        for name, tmp in ctx._temporaries.items():
            final = spec.output_path(session, name, view)
            tmp.replace(final)
            outputs[session.relative(final)] = digest_file(final)
            sizes[session.relative(final)] = final.stat().st_size
        if spec.output_root is None:
            # Outputs of other parameters (mesh's trimmed.ply after a switch from poisson) must
            # not linger under work/, where a later stage could read them; user-facing files in
            # exports/ stay.
            for name in set(spec.outputs) - set(spec.output_names(params)):
                spec.output_path(session, name, view).unlink(missing_ok=True)
    finally:
        for tmp in ctx._temporaries.values():
            if tmp.exists():
                tmp.unlink()
    stamp = {
        "stage": spec.name, "version": spec.version, "view": view, "key": key,
        "params": params.model_dump(mode="json"), "inputs": inputs, "outputs": outputs, "output_sizes": sizes,
        "metrics": metrics, "seconds": round(seconds, 4), "peak_rss_mb": round(peak_rss_mb(), 1),
        "p3d_version": __version__, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    write_json_atomic(stamp_path, stamp)
    return UnitResult(spec.name, view, "computed", seconds, metrics)


def _outputs_present(spec: StageSpec, session: Session, view: int | None, stamp: dict[str, Any],
                     params: BaseModel) -> bool:
    """Every output exists with the size its stamp recorded (a cheap check for a short file)."""
    sizes = stamp.get("output_sizes", {})
    for name in spec.output_names(params):
        path = spec.output_path(session, name, view)
        if not path.is_file() or path.stat().st_size != sizes.get(session.relative(path), -1):
            return False
    return True


def save_resolved_config(session: Session, config: PipelineConfig) -> Path:
    """``work/config.resolved.json``, rewritten only when it changes: a processed session on
    read-only media still runs when everything is fresh."""
    path = session.work_dir / "config.resolved.json"
    value = config.model_dump(mode="json")
    try:
        if json.loads(path.read_text(encoding="utf-8")) == value:
            return path
    except (OSError, ValueError):
        pass
    write_json_atomic(path, value)
    return path


def select_stages(start: str | None = None, stop: str | None = None) -> list[str]:
    order = stage_order()
    for name in (start, stop):
        if name is not None and name not in STAGES:
            raise P3dError(f"unknown stage {name!r}; stages: {', '.join(order)}")
    i = order.index(start) if start else 0
    j = order.index(stop) + 1 if stop else len(order)
    if i >= j:
        raise P3dError(f"--from {start} comes after --to {stop}")
    return order[i:j]


def run_stages(session: Session, config: PipelineConfig, names: list[str], force: bool = False,
               progress: ProgressFn | None = None) -> list[UnitResult]:
    """Run the named stages in order over every complete view; fresh units are skipped."""
    views = session.view_indices()
    for name in names:
        spec = STAGES[name]
        if spec.uses_calibration:
            session.calibration  # noqa: B018 - validate before anything is written
        if spec.preflight is not None:
            spec.preflight(session, views)
    save_resolved_config(session, config)
    results = []
    for name in names:
        spec = STAGES[name]
        units = units_of(spec, views)
        for n, view in enumerate(units):
            if progress:
                progress(name, view, n, len(units), "start")
            res = run_unit(spec, session, config, view, views, force=force)
            results.append(res)
            if progress:
                progress(name, view, n + 1, len(units), res.status)
    return results


# -- status ----------------------------------------------------------------------------

@dataclass
class UnitStatus:
    stage: str
    view: int | None
    state: str  # "fresh" | "stale" | "missing"
    reason: str = ""


def session_status(session: Session, config: PipelineConfig) -> list[UnitStatus]:
    """Every stage (and view) as fresh, stale or missing, without computing anything.

    A unit whose upstream is not fresh is stale even if its own key still
    matches: running would recompute upstream and then it.
    """
    views = session.view_indices()
    rows: list[UnitStatus] = []
    state_of: dict[tuple[str, int | None], str] = {}
    for name in stage_order():
        spec = STAGES[name]
        for view in units_of(spec, views):
            stamp = read_stamp(spec.stamp_path(session, view))
            ups = []
            for need in spec.needs:
                up = STAGES[need]
                ups += [(need, v) for v in ([view] if up.per_view and spec.per_view else
                                            (views if up.per_view else [None]))]
            bad_up = [u for u in ups if state_of.get(u) != "fresh"]
            if stamp is None or not _outputs_present(spec, session, view, stamp, spec.params_for(config)):
                row = UnitStatus(name, view, "missing", "never computed" if stamp is None else "an output is missing")
            elif bad_up:
                row = UnitStatus(name, view, "stale", f"upstream {bad_up[0][0]} is not fresh")
            else:
                try:
                    key = unit_key(spec, spec.params_for(config), unit_inputs(spec, session, view, views))
                except StageError as exc:
                    row = UnitStatus(name, view, "stale", exc.message)
                else:
                    if key == stamp.get("key"):
                        row = UnitStatus(name, view, "fresh")
                    else:
                        row = UnitStatus(name, view, "stale", _stale_reason(spec, config, stamp))
            state_of[(name, view)] = row.state
            rows.append(row)
    return rows


def _stale_reason(spec: StageSpec, config: PipelineConfig, stamp: dict[str, Any]) -> str:
    if stamp.get("version") != spec.version:
        return f"stage version {stamp.get('version')} → {spec.version}"
    relevant = cache_relevant(spec.params_for(config))
    stored = stamp.get("params", {})
    if canonical_json(relevant) != canonical_json({k: stored.get(k) for k in relevant}):
        return "parameters changed"
    return "inputs changed"
