"""Fuse stage: registered per-view clouds to one cloud without double layers (object frame, mm).

``view_in_object_frame`` takes a view's camera-frame cloud to the object frame with
per-point confidences; ``fuse_views`` fuses the views one after another by the 2010
device's centre-of-gravity-constrained method (``find_pairs``, ``meet_in_the_middle``,
``centre_of_gravity``) and drops unfused points that contradict the fused surface
(``contradicting``); ``load_poses`` reads and checks ``work/register/poses.json``;
``overlap_report`` measures a fusion against a true surface. See
``docs/fuse-and-simplify.md``. The stage itself is ``pipeline.fuse.stage``.
"""

# The names below load on first use (pipeline.lazy): importing the package, or its light
# params module, must not pull in the numerics.

from __future__ import annotations

from typing import Any

from pipeline.lazy import lazy_attribute

#: Public name → the module that defines it.
_EXPORTS = {
    "contradicting": "clean",
    "WeightedCloud": "weighted",
    "incidence_weight": "weighted",
    "view_in_object_frame": "weighted",
    "FusionResult": "fusion",
    "FusionSettings": "fusion",
    "fuse_into": "fusion",
    "fuse_views": "fusion",
    "median_spacing": "fusion",
    "centre_of_gravity": "gravity",
    "overlap_report": "measure",
    "Pairs": "overlap",
    "find_pairs": "overlap",
    "meet_in_the_middle": "overlap",
    "FuseParams": "params",
    "ViewPose": "poses",
    "load_poses": "poses",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    return lazy_attribute(__name__, _EXPORTS, name)
