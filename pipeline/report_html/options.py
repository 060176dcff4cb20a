"""What a report includes (:class:`ReportOptions`) and what building one gives (:class:`Report`), shared by
the session's page (:mod:`.page`) and a merge's (:mod:`.merge_page`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pipeline.report_html.accuracy import GroundTruth, TruthReport
from pipeline.report_html.collect import Summary
from pipeline.report_html.viewer import MAX_FACES, MAX_POINTS


@dataclass
class ReportOptions:
    """What the report includes and how big its geometry may get.

    max_points : points drawn per cloud in the viewer (more are thinned at random).
    max_faces : mesh triangles drawn (more are merged by vertex clustering).
    truth : where a session's ground truth comes from: a function of the session folder that
        returns it, or None when there is none (``capture.sim.truth.find_truth`` for the
        virtual rig); None: no comparison.
    truth_sample : points per cloud measured against the truth.
    """

    max_points: int = MAX_POINTS
    max_faces: int = MAX_FACES
    truth: Callable[[Path], GroundTruth | None] | None = None
    truth_sample: int = 50_000


@dataclass
class Report:
    """The page and what went into it (for the command's summary and the tests)."""

    html: str
    summary: Summary
    truth: TruthReport | None
    layers: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    #: A merge's coverage before and after merging (:class:`~.coverage.Coverage`); None for a session.
    coverage: Any = None


def asset_css() -> str:
    """The page's style sheet (``style.css`` beside this module)."""
    return (Path(__file__).parent / "style.css").read_text(encoding="utf-8")
