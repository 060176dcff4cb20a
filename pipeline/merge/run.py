"""Plain functions behind ``p3d merge`` and ``p3d status`` of a merge folder.

:func:`merge` writes (or checks) ``OUT/merge.json``, brings every pass up to date through its own
``register`` (each with its own calibration and config), then runs the merge's stages
(:data:`pipeline.merge.registry.MERGE_STAGES`) with the same runner, cache and stamps as a session.
Bad input (a pass missing, not a session, the same twice, other units, or no overlap) stops with
one line naming the manifest and the pass; a merge folder this call created is removed again, so
nothing is left half-written.
"""

from __future__ import annotations

import os
import shutil
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Sequence

from pipeline.errors import ConfigError, P3dError, SessionError
from pipeline.merge.session import MANIFEST_NAME, MERGE_FORMAT, MergeSession, open_pass

#: The scan stages every pass is brought up to before it is merged.
PASS_STAGES = ["decode", "cloud", "register"]


class MergeConfig:
    """The merge's configuration: the pipeline's sections (fuse, simplify, mesh, export, render) and ``align``.

    The runner reads a stage's section as an attribute (``config.fuse``) and saves
    ``model_dump`` as ``work/config.resolved.json``.
    """

    def __init__(self, pipeline: Any, align: Any):
        self.pipeline = pipeline
        self.align = align

    def __getattr__(self, name: str) -> Any:
        return getattr(self.pipeline, name)

    def model_dump(self, mode: str = "json") -> dict[str, Any]:
        return {**self.pipeline.model_dump(mode=mode), "align": self.align.model_dump(mode=mode)}


def split_sets(sets: Sequence[str]) -> tuple[list[str], list[str]]:
    """``--set`` items for the ``align`` section, and the rest (the pipeline's)."""
    align = [s for s in sets if s.strip().startswith("align.")]
    return align, [s for s in sets if s not in align]


def merge_config(merge: MergeSession, profile: str | None, sets: Sequence[str]) -> MergeConfig:
    from pydantic import ValidationError

    from pipeline.config import deep_merge, parse_set, resolve_config
    from pipeline.errors import validation_problem
    from pipeline.merge.params import AlignParams

    align_sets, others = split_sets(sets)
    data: dict[str, Any] = {}
    for s in align_sets:
        data = deep_merge(data, parse_set(s))
    try:
        align = AlignParams.model_validate(data.get("align", {}), strict=False)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        raise ConfigError(msg, None, f"align.{key}") from None
    return MergeConfig(resolve_config(profile, merge.config_path, list(others)), align)


def write_manifest(out: Path, sessions: Sequence[Path | str]) -> MergeSession:
    """Create ``out`` with ``merge.json`` naming ``sessions`` by relative path, or check an existing one.

    Every pass is validated first (nothing is written if one is bad). An existing merge folder naming
    the same passes keeps its manifest (and so its cache); other passes rewrite it.
    """
    from pipeline.cache import write_json_atomic

    out = Path(out)
    if (out / "session.json").is_file():
        raise SessionError("is a session, not a merge folder: name a new folder for the merge", out)
    if len(sessions) < 2:
        raise SessionError("a merge needs at least two sessions (passes)", out / MANIFEST_NAME)
    rel = [os.path.relpath(os.path.abspath(s), os.path.abspath(out)) for s in sessions]
    rel = [Path(r).as_posix() for r in rel]
    manifest_path = out / MANIFEST_NAME
    passes = [(r, open_pass(manifest_path, out, i, r)) for i, r in enumerate(rel)]
    from pipeline.merge.session import check_passes

    check_passes(manifest_path, passes)
    if manifest_path.is_file():
        old = MergeSession(out)
        if [e.session for e in old.manifest.passes] == rel:
            return old
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(
        manifest_path,
        {
            "format": MERGE_FORMAT,
            "passes": [{"session": r} for r in rel],
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        },
    )
    return MergeSession(out)


def merge(
    out: Path | str,
    sessions: Sequence[Path | str] | None = None,
    start: str | None = None,
    stop: str | None = None,
    profile: str | None = None,
    sets: Sequence[str] = (),
    force: bool = False,
    progress: Callable | None = None,
    wait: bool = True,
    on_wait: Callable | None = None,
    pass_progress: Callable | None = None,
) -> list:
    """Merge ``sessions`` into ``out`` (or rerun the merge ``out`` names when ``sessions`` is None).

    start / stop : the first and last merge stage to run (``--from`` / ``--to``). Returns the
    runner's UnitResults of the merge stages.
    """
    from pipeline.config import resolve_config
    from pipeline.merge.registry import MERGE_STAGES
    from pipeline.stages import run_stages, select_stages

    out = Path(out)
    created = not out.exists()
    try:
        merge_session = write_manifest(out, sessions) if sessions else MergeSession(out)
        names = select_stages(start, stop, MERGE_STAGES)
        config = merge_config(merge_session, profile, sets)
        _, pass_sets = split_sets(sets)
        for _, s in merge_session.passes:
            # Each pass with its own calibration and its own config.yaml, as `p3d run` would.
            run_stages(
                s,
                resolve_config(profile, s.config_path, pass_sets),
                PASS_STAGES,
                progress=pass_progress,
                wait=wait,
                on_wait=on_wait,
            )
        # A merge folder is a session to the runner (its stages, work/, relative paths); the config likewise.
        return run_stages(
            merge_session,  # type: ignore[arg-type]
            config,  # type: ignore[arg-type]
            names,
            force=force,
            progress=progress,
            wait=wait,
            on_wait=on_wait,
        )
    except P3dError:
        if created and out.is_dir():
            shutil.rmtree(out)  # this call made it: leave nothing behind
        raise


def merge_status(out: Path | str, profile: str | None = None, sets: Sequence[str] = (), verify: bool = False) -> list:
    """Every merge stage as fresh, stale or missing (the runner's ``session_status``), computing nothing."""
    from pipeline.stages import session_status

    merge_session = MergeSession(out)
    merge_session.passes  # noqa: B018 - a pass missing is reported first
    return session_status(merge_session, merge_config(merge_session, profile, sets), verify=verify)  # type: ignore[arg-type]
