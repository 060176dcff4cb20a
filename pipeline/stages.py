"""The stage runner: content-keyed freshness, atomic commit, provenance stamps.

A stage is data (:class:`~pipeline.registry.StageSpec`, declared in ``pipeline.registry``)
plus a work function. Its cache key is the sha256 of canonical JSON of (stage name, the
digest of its code and the p3d version, its cache-relevant parameters, the content digests
of what it reads: raw captured files, upstream outputs as recorded in their stamps, the
calibration). Per-view stages have one key per view. A stage whose key matches its stamp
is fresh and skipped.

Commit protocol for one unit (a view of a per-view stage, or a whole merged
stage): the work function writes to temporary paths; the runner removes the old
stamp, renames the outputs into place, then writes the new stamp last. A unit
that fails leaves its previous outputs and stamp untouched. The upstream files a
unit reads are hashed as they are read and checked against their stamps: a file
changed on disk after it was written is recomputed, never used.
"""

from __future__ import annotations

import errno
import json
import os
import resource
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Generic, TypeVar

from pydantic import BaseModel

from pipeline import __version__
from pipeline.cache import (
    canonical_json,
    digest_file,
    digest_json,
    remove_temporaries,
    temporary_name,
    watch_reads,
    write_json_atomic,
)
from pipeline.config import PipelineConfig, cache_relevant
from pipeline.digest_index import DigestIndex
from pipeline.errors import P3dError, StageError
from pipeline.locking import LockHolder, session_lock
from pipeline.registry import STAGES, StageSpec
from pipeline.session import Session, view_name

P = TypeVar("P", bound=BaseModel)


def stages_of(session: Any) -> dict[str, StageSpec]:
    """The stage registry a session runs: its own ``stages`` (a merge of several sessions,
    ``pipeline.merge``) or the scan stages of :data:`pipeline.registry.STAGES`."""
    registry: dict[str, StageSpec] = getattr(session, "stages", STAGES)
    return registry


@dataclass
class StageContext(Generic[P]):
    """What a work function gets: the session, its own parameters, one view (or None).

    A work function declares its parameter type, ``ctx: StageContext[DecodeParams]``, so
    its use of them is checked.
    """

    session: Session
    spec: StageSpec
    params: P
    view: int | None
    views: list[int]
    _temporaries: dict[str, Path] = field(default_factory=dict)
    _inputs: set[Path] = field(default_factory=set)  #: upstream files asked for, verified after the work

    def output(self, name: str) -> Path:
        """Temporary path to write the declared output ``name`` to (renamed on success)."""
        final = self.spec.output_path(self.session, name, self.view)
        if name not in self._temporaries:
            final.parent.mkdir(parents=True, exist_ok=True)
            self._temporaries[name] = temporary_name(final)
        return self._temporaries[name]

    def input(self, stage: str, name: str, view: int | None = None) -> Path:
        """Final path of an upstream stage's output (already fresh when this runs)."""
        spec = stages_of(self.session)[stage]
        path = spec.output_path(self.session, name, view if spec.per_view else None)
        self._inputs.add(path)
        return path


# -- keys and stamps -------------------------------------------------------------------


def read_stamp(path: Path) -> dict[str, Any] | None:
    """A stamp, or None when missing or unreadable (an unreadable stamp means: recompute)."""
    try:
        stamp = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):  # RecursionError: nested thousands deep
        return None
    return stamp if isinstance(stamp, dict) and isinstance(stamp.get("outputs"), dict) else None


def _calibration_digest(session: Session) -> str:
    # The validated model, canonically serialised: reformatting the file changes nothing.
    return digest_json(session.calibration.model_dump(mode="json"))


def upstream_units(
    spec: StageSpec, view: int | None, views: list[int], stages: dict[str, StageSpec] = STAGES
) -> list[tuple[str, int | None]]:
    """(stage, view) of every upstream unit whose outputs the unit ``view`` of ``spec`` reads."""
    units = []
    for need in spec.needs:
        up = stages[need]
        up_views = [view] if (up.per_view and spec.per_view) else (views if up.per_view else [None])
        units += [(need, v) for v in up_views]
    return units


@dataclass
class UnitInputs:
    """What a unit reads: ``digests`` (relative path or ``calibration`` → content digest, the
    key's inputs) and ``producers`` (each upstream output's relative path → its (stage, view))."""

    digests: dict[str, str]
    producers: dict[str, tuple[str, int | None]]


def gather_inputs(
    spec: StageSpec, session: Session, view: int | None, views: list[int], index: DigestIndex | None = None
) -> UnitInputs:
    """Everything a unit reads, with content digests.

    Raw files are digested through ``index`` (re-hashed only when their stat signature
    changed); upstream outputs are taken from their stamps (digested when written), so a key
    is cheap. An upstream unit without a stamp raises StageError.
    """
    digests: dict[str, str] = {}
    producers: dict[str, tuple[str, int | None]] = {}
    for path in spec.raw_inputs(session, view):
        try:
            digests[session.relative(path)] = index.digest(path) if index is not None else digest_file(path)
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
            raise StageError("input file is missing", path) from None
    if spec.uses_calibration:
        digests["calibration"] = _calibration_digest(session)
    stages = stages_of(session)
    for need, v in upstream_units(spec, view, views, stages):
        up = stages[need]
        stamp = read_stamp(up.stamp_path(session, v))
        if stamp is None:
            raise StageError(
                f"stage {need} has not run for {'view ' + view_name(v) if v is not None else 'this session'}; "
                f"run `p3d {need}` first",
                up.stamp_path(session, v),
            )
        digests.update(stamp["outputs"])
        producers.update({rel: (need, v) for rel in stamp["outputs"]})
    return UnitInputs(digests, producers)


def unit_inputs(
    spec: StageSpec, session: Session, view: int | None, views: list[int], index: DigestIndex | None = None
) -> dict[str, str]:
    """Relative path → content digest of everything a unit reads (see :func:`gather_inputs`)."""
    return gather_inputs(spec, session, view, views, index).digests


def unit_key(spec: StageSpec, params: BaseModel, inputs: dict[str, str]) -> str:
    return digest_json(
        {
            "stage": spec.name,
            "code": spec.code_digest(),
            "p3d": __version__,
            "params": cache_relevant(params),
            "inputs": inputs,
        }
    )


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


class DamagedInputError(StageError):
    """Upstream files a unit read differ from the digests their stamps record.

    damaged : relative path → the (stage, view) that wrote it.
    """

    def __init__(self, session: Session, damaged: dict[str, tuple[str, int | None]]):
        self.damaged = damaged
        first = next(iter(damaged))
        more = f" (and {len(damaged) - 1} more)" if len(damaged) > 1 else ""
        super().__init__(
            f"differs from the digest its stamp records (changed on disk after it was written){more}",
            session.root / first,
        )


def units_of(spec: StageSpec, views: list[int]) -> list[int | None]:
    return list(views) if spec.per_view else [None]


def _unit_name(stage: str, view: int | None) -> str:
    return f"{stage} view {view_name(view)}" if view is not None else stage


def run_unit(
    spec: StageSpec,
    session: Session,
    config: PipelineConfig,
    view: int | None,
    views: list[int],
    force: bool = False,
    index: DigestIndex | None = None,
) -> UnitResult:
    """Compute one unit if it is not fresh, committing outputs then stamp.

    An upstream file found damaged while the unit reads it (:class:`DamagedInputError`) is
    recomputed, with its unit, and the unit runs again; damage that survives that stops
    with the error. Call it holding the session lock (:func:`pipeline.locking.session_lock`).
    """
    warnings: list[str] = []
    for attempt in range(3):
        try:
            result = _run_unit_once(spec, session, config, view, views, force, index)
        except DamagedInputError as exc:
            if attempt == 2:
                raise
            for rel, (stage, v) in dict.fromkeys(exc.damaged.items()):
                warnings.append(f"{rel} had changed on disk since it was written; recomputed {_unit_name(stage, v)}")
            for stage, v in dict.fromkeys(exc.damaged.values()):
                run_unit(stages_of(session)[stage], session, config, v, views, force=True, index=index)
            continue
        if warnings:
            result.metrics = {**result.metrics, "warnings": [*result.metrics.get("warnings", []), *warnings]}
        return result
    raise AssertionError("unreachable")


def _damaged_inputs(ctx: StageContext, inputs: UnitInputs, seen: dict[str, list[str]]) -> dict[str, tuple]:
    """The upstream files the work asked for whose content is not what their stamps say.

    Each file's digests come from the reads :func:`pipeline.cache.open_input` hashed; a file
    asked for but not read that way is digested here (a reader that does not hash).
    """
    damaged = {}
    for path in ctx._inputs:
        rel = ctx.session.relative(path)
        if rel not in inputs.producers:
            continue  # not an output of an upstream stamp (an output of other parameters)
        expected = inputs.digests[rel]
        got = seen.get(str(path.absolute()), [])
        if not got:
            try:
                got = [digest_file(path)]
            except OSError:
                got = ["missing"]
        if any(d != expected for d in got):
            damaged[rel] = inputs.producers[rel]
    return damaged


def _remove_leftovers(spec: StageSpec, session: Session, view: int | None) -> None:
    """Temporaries of this unit's outputs and stamp that a killed run left behind."""
    for name in spec.outputs:
        remove_temporaries(spec.output_path(session, name, view))
    remove_temporaries(spec.stamp_path(session, view))


def _run_unit_once(
    spec: StageSpec,
    session: Session,
    config: PipelineConfig,
    view: int | None,
    views: list[int],
    force: bool,
    index: DigestIndex | None,
) -> UnitResult:
    params = spec.params_for(config)
    inputs = gather_inputs(spec, session, view, views, index)
    key = unit_key(spec, params, inputs.digests)
    stamp_path = spec.stamp_path(session, view)
    old = read_stamp(stamp_path)
    fresh = (
        not force and old is not None and old.get("key") == key and _outputs_present(spec, session, view, old, params)
    )
    if session.work_dir.is_dir() and os.access(session.work_dir, os.W_OK):
        _remove_leftovers(spec, session, view)
    if fresh:
        assert old is not None  # fresh needs an old stamp
        return UnitResult(spec.name, view, "fresh", metrics=old.get("metrics", {}))

    ctx = StageContext(session=session, spec=spec, params=params, view=view, views=views)
    started = time.perf_counter()
    upstream_files = [session.root / rel for rel in inputs.producers]
    try:
        with watch_reads(upstream_files) as seen:
            try:
                metrics = spec.work(ctx) or {}
            except Exception as exc:
                # The stage may have failed on a damaged file: that is the cause to report.
                damaged = _damaged_inputs(ctx, inputs, seen)
                if damaged:
                    raise DamagedInputError(session, damaged) from exc
                raise
            damaged = _damaged_inputs(ctx, inputs, seen)
        if damaged:
            raise DamagedInputError(session, damaged)
        missing = [
            n
            for n in spec.output_names(params, session)
            if n not in ctx._temporaries or not ctx._temporaries[n].is_file()
        ]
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
            for name in set(spec.outputs) - set(spec.output_names(params, session)):
                spec.output_path(session, name, view).unlink(missing_ok=True)
    finally:
        for tmp in ctx._temporaries.values():
            if tmp.exists():
                tmp.unlink()
    stamp = {
        "stage": spec.name,
        "view": view,
        "key": key,
        "code": spec.code_digest(),
        "params": params.model_dump(mode="json"),
        "inputs": inputs.digests,
        "outputs": outputs,
        "output_sizes": sizes,
        "metrics": metrics,
        "seconds": round(seconds, 4),
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "p3d_version": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    write_json_atomic(stamp_path, stamp)
    return UnitResult(spec.name, view, "computed", seconds, metrics)


def _outputs_present(
    spec: StageSpec, session: Session, view: int | None, stamp: dict[str, Any], params: BaseModel
) -> bool:
    """Every output exists with the size its stamp recorded (a cheap check for a short file)."""
    sizes = stamp.get("output_sizes", {})
    for name in spec.output_names(params, session):
        path = spec.output_path(session, name, view)
        try:
            size = path.stat().st_size
        except OSError:
            return False
        if size != sizes.get(session.relative(path), -1):
            return False
    return True


def save_resolved_config(session: Session, config: PipelineConfig) -> Path:
    """``work/config.resolved.json``, rewritten only when it changes (a read-only session
    whose outputs are fresh can still be run)."""
    path = session.work_dir / "config.resolved.json"
    text = json.dumps(config.model_dump(mode="json"), indent=2, sort_keys=True, allow_nan=False) + "\n"
    try:
        if path.read_text(encoding="utf-8") == text:
            return path
    except (OSError, ValueError):
        pass
    write_json_atomic(path, config.model_dump(mode="json"))
    return path


def select_stages(
    start: str | None = None, stop: str | None = None, stages: dict[str, StageSpec] = STAGES
) -> list[str]:
    order = list(stages)
    for name in (start, stop):
        if name is not None and name not in stages:
            raise P3dError(f"unknown stage {name!r}; stages: {', '.join(order)}")
    i = order.index(start) if start else 0
    j = order.index(stop) + 1 if stop else len(order)
    if i >= j:
        raise P3dError(f"--from {start} comes after --to {stop}")
    return order[i:j]


def raw_index(session: Session, verify: bool = False) -> DigestIndex:
    """The session's index of captured-file digests (``work/raw-digests.json``)."""
    return DigestIndex(session.root, session.work_dir, verify=verify)


def run_stages(
    session: Session,
    config: PipelineConfig,
    names: list[str],
    force: bool = False,
    progress: ProgressFn | None = None,
    wait: bool = True,
    on_wait: Callable[[LockHolder], None] | None = None,
) -> list[UnitResult]:
    """Run the named stages in order over every complete view; fresh units are skipped.

    Checks every input first (nothing is written if one is bad), then holds the session
    lock while it computes: another process on the session is waited for (``on_wait`` is
    told who it is) or, with ``wait=False``, SessionBusyError is raised.
    """
    views = check_inputs(session, names)
    try:
        with session_lock(session.root, wait=wait, on_wait=on_wait):
            return _run_locked(session, config, names, views, force, progress)
    except OSError as exc:
        if exc.errno in _UNWRITABLE:
            # A read-only session or a full disk: the commit protocol kept the previous outputs.
            raise StageError(f"cannot write ({exc.strerror})", exc.filename) from exc
        raise


#: errno values that mean "this folder cannot take what is being written".
_UNWRITABLE = (errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def _run_locked(
    session: Session,
    config: PipelineConfig,
    names: list[str],
    views: list[int],
    force: bool,
    progress: ProgressFn | None,
) -> list[UnitResult]:
    """The body of :func:`run_stages`, under the session lock."""
    save_resolved_config(session, config)
    index = raw_index(session)
    if os.access(session.work_dir, os.W_OK):
        for leftover_of in ("config.resolved.json", index.path.name):
            remove_temporaries(session.work_dir / leftover_of)
    results = []
    stages = stages_of(session)
    plan = plan_units(names, views, stages)
    for name in names:
        units = [u.view for u in plan if u.stage == name]
        for n, view in enumerate(units):
            if progress:
                progress(name, view, n, len(units), "start")
            res = run_unit(stages[name], session, config, view, views, force=force, index=index)
            results.append(res)
            if progress:
                progress(name, view, n + 1, len(units), res.status)
    # Only after success: a failed run leaves work/ as it was.
    index.save()
    return results


# -- status ----------------------------------------------------------------------------


@dataclass
class UnitStatus:
    stage: str
    view: int | None
    state: str  # "fresh" | "stale" | "missing"
    reason: str = ""


def session_status(session: Session, config: PipelineConfig, verify: bool = False) -> list[UnitStatus]:
    """Every stage (and view) as fresh, stale or missing, without computing anything.

    A unit whose upstream is not fresh is stale even if its own key still
    matches: running would recompute upstream and then it. Captured files are digested
    through the session's index (only those whose stat signature changed are read);
    ``verify`` reads and digests every captured file and every output again, and an output
    that differs from its stamp makes its unit stale.
    """
    views = session.view_indices()
    index = raw_index(session, verify=verify)
    rows: list[UnitStatus] = []
    state_of: dict[tuple[str, int | None], str] = {}
    stages = stages_of(session)
    for name in stages:
        spec = stages[name]
        params = spec.params_for(config)
        for view in units_of(spec, views):
            stamp = read_stamp(spec.stamp_path(session, view))
            bad_up = [u for u in upstream_units(spec, view, views, stages) if state_of.get(u) != "fresh"]
            if stamp is None or not _outputs_present(spec, session, view, stamp, params):
                row = UnitStatus(name, view, "missing", "never computed" if stamp is None else "an output is missing")
            else:
                # Its own reason first (code, parameters, inputs), then its upstream's.
                try:
                    inputs = unit_inputs(spec, session, view, views, index)
                except StageError as exc:
                    row = UnitStatus(name, view, "stale", exc.message)
                else:
                    damaged = _damaged_outputs(session, stamp) if verify else None
                    if unit_key(spec, params, inputs) != stamp.get("key"):
                        row = UnitStatus(name, view, "stale", _stale_reason(spec, params, stamp, inputs))
                    elif damaged:
                        row = UnitStatus(
                            name,
                            view,
                            "stale",
                            f"{damaged} differs from its stamp (changed on disk after it was written)",
                        )
                    elif bad_up:
                        row = UnitStatus(name, view, "stale", f"upstream {_unit_name(*bad_up[0])} is not fresh")
                    else:
                        row = UnitStatus(name, view, "fresh")
            state_of[(name, view)] = row.state
            rows.append(row)
    index.save()
    return rows


def _damaged_outputs(session: Session, stamp: dict[str, Any]) -> str | None:
    """The first output (relative path) whose content differs from its stamp's digest."""
    for rel, digest in stamp["outputs"].items():
        try:
            if digest_file(session.root / rel) != digest:
                return rel
        except OSError:
            return rel
    return None


def _stale_reason(spec: StageSpec, params: BaseModel, stamp: dict[str, Any], inputs: dict[str, str]) -> str:
    if stamp.get("code") != spec.code_digest() or stamp.get("p3d_version") != __version__:
        if stamp.get("p3d_version") != __version__:
            return f"code changed (p3d {stamp.get('p3d_version')} → {__version__})"
        return "code changed"
    relevant = cache_relevant(params)
    stored = stamp.get("params", {})
    if canonical_json(relevant) != canonical_json({k: stored.get(k) for k in relevant}):
        return "parameters changed"
    old = stamp.get("inputs", {})
    changed = sorted(k for k in set(old) | set(inputs) if old.get(k) != inputs.get(k))
    if changed:
        more = f" and {len(changed) - 1} more" if len(changed) > 1 else ""
        return f"inputs changed: {changed[0]}{more}"
    return "inputs changed"


# -- one unit at a time: the plan and the unit call that p3d batch distributes ---------


@dataclass(frozen=True)
class PlannedUnit:
    """One unit of a run: ``stage``, ``view`` (None for a merged stage) and ``needs``, the
    (stage, view) of the units of the same run whose outputs it reads."""

    stage: str
    view: int | None
    needs: tuple[tuple[str, int | None], ...]

    @property
    def name(self) -> str:
        return _unit_name(self.stage, self.view)


def plan_units(names: list[str], views: list[int], stages: dict[str, StageSpec] = STAGES) -> list[PlannedUnit]:
    """The units of a run of the stages ``names`` over ``views``, in an order that runs each
    after what it needs. Upstream units of stages outside ``names`` are not dependencies: their
    stamps must exist already (:func:`gather_inputs` says so otherwise)."""
    chosen = set(names)
    return [
        PlannedUnit(name, view, tuple(u for u in upstream_units(stages[name], view, views, stages) if u[0] in chosen))
        for name in names
        for view in units_of(stages[name], views)
    ]


def check_inputs(session: Session, names: list[str]) -> list[int]:
    """The pre-flight checks of :func:`run_stages` (calibration, each stage's ``preflight``):
    bad input raises before anything is written. Returns the session's complete views."""
    views = session.view_indices()
    for name in names:
        spec = stages_of(session)[name]
        if spec.uses_calibration:
            session.calibration  # noqa: B018 - validate before anything is written
        if spec.preflight is not None:
            spec.preflight(session, views)
    return views


def run_planned_unit(
    session: Session,
    config: PipelineConfig,
    stage: str,
    view: int | None,
    force: bool = False,
    wait: bool = True,
    on_wait: Callable[[LockHolder], None] | None = None,
) -> UnitResult:
    """Compute one unit if it is not fresh (outputs committed, stamp last), from any process.

    Holds the session's lock shared and the unit's own lock (:mod:`pipeline.unit_locks`) for
    the unit: units of one session run in several processes at once, one process at a time
    per unit, and never beside a ``p3d run`` of the session. Freshness is decided under those
    locks, so a unit another process has just committed is skipped.
    """
    from pipeline.unit_locks import shared_session_lock, unit_lock

    views = session.view_indices()
    try:
        with shared_session_lock(session.root, wait=wait, on_wait=on_wait), unit_lock(session.root, stage, view):
            save_resolved_config(session, config)
            index = raw_index(session)
            result = run_unit(stages_of(session)[stage], session, config, view, views, force=force, index=index)
            index.save()
            return result
    except OSError as exc:
        if exc.errno in _UNWRITABLE:
            raise StageError(f"cannot write ({exc.strerror})", exc.filename) from exc
        raise
