"""The stages of a merge, in order: the one place they are declared.

``align`` and ``fuse`` are the merge's own (they read the passes' clouds and poses); ``simplify``,
``mesh``, ``export`` and ``render`` are the scan stages themselves (the same specs, so the same code
and cache keys), reading the merge's fused cloud under ``OUT/work/``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.lazy import Ref
from pipeline.registry import STAGES, StageSpec, _in_order

if TYPE_CHECKING:
    from pipeline.merge.session import MergeSession


def _pass_inputs(session: MergeSession, view: int | None) -> list[Path]:
    """align: the manifest, and every pass's poses and clouds (a pass re-registered re-aligns the merge)."""
    from pipeline.merge.passes import pass_files

    return [session.manifest_path, *(f for _, s in session.passes for f in pass_files(s))]


def _pass_clouds(session: MergeSession, view: int | None) -> list[Path]:
    """fuse: every pass's clouds (their poses come from the alignment)."""
    from pipeline.merge.passes import pass_files

    return [f for _, s in session.passes for f in pass_files(s)[1:]]


#: The merge's stages, in pipeline order.
MERGE_STAGES: dict[str, StageSpec] = _in_order(
    [
        StageSpec(
            name="align",
            per_view=False,
            needs=(),
            params=Ref("pipeline.merge.params:AlignParams"),
            outputs={"alignment": "alignment.json"},
            work=Ref("pipeline.merge.stage:align_work"),
            raw_inputs=_pass_inputs,  # type: ignore[arg-type]
            description="Place every pass in the first one's object frame: FPFH + RANSAC with no prior, robust "
            "point-to-plane per pass, then every view of every pass refined jointly.",
        ),
        StageSpec(
            name="fuse",
            per_view=False,
            needs=("align",),
            params=Ref("pipeline.fuse.params:FuseParams"),
            outputs={"fused": "fused.ply"},
            work=Ref("pipeline.merge.stage:fuse_work"),
            raw_inputs=_pass_clouds,  # type: ignore[arg-type]
            description="Fuse every view of every aligned pass into one cloud, overlaps averaged onto a single layer.",
        ),
        STAGES["simplify"],
        STAGES["mesh"],
        STAGES["export"],
        STAGES["render"],
    ]
)
