"""Fuse stage: registered per-view clouds to one cloud without double layers (object frame, mm).

``view_in_object_frame`` takes a view's camera-frame cloud to the object frame with
per-point confidences; ``fuse_views`` fuses the views one after another by the 2010
device's centre-of-gravity-constrained method (``find_pairs``, ``meet_in_the_middle``,
``centre_of_gravity``) and drops unfused points that contradict the fused surface
(``contradicting``); ``load_poses`` reads and checks ``work/register/poses.json``;
``overlap_report`` measures a fusion against a true surface. See
``docs/fuse-and-simplify.md``. The stage itself is ``pipeline.fuse.stage``.
"""

from pipeline.fuse.clean import contradicting
from pipeline.fuse.cloud import WeightedCloud, incidence_weight, view_in_object_frame
from pipeline.fuse.fusion import FusionResult, FusionSettings, fuse_into, fuse_views, median_spacing
from pipeline.fuse.gravity import centre_of_gravity
from pipeline.fuse.measure import overlap_report
from pipeline.fuse.overlap import Pairs, find_pairs, meet_in_the_middle
from pipeline.fuse.params import FuseParams
from pipeline.fuse.poses import ViewPose, load_poses

__all__ = ["FuseParams", "FusionResult", "FusionSettings", "Pairs", "ViewPose", "WeightedCloud",
           "centre_of_gravity", "contradicting", "find_pairs", "fuse_into", "fuse_views", "incidence_weight",
           "load_poses", "median_spacing", "meet_in_the_middle", "overlap_report", "view_in_object_frame"]
