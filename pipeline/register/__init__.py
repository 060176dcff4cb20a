"""Register stage: per-view clouds (camera frames) to camera→object poses.

``register_views`` runs the whole method on :class:`Scan` objects (pairs of neighbouring
views, chaining, global adjustment); its pieces are plain functions: ``match``,
``robust_weights``, ``linearised``, ``kabsch`` (ICP steps), ``search_angle`` and
:class:`TurntableModel` (the turntable motion model), ``estimate_normals_pca``. The stage
module (``pipeline.register.stage``) reads the clouds and writes ``poses.json``. See
``docs/register.md``.
"""

from pipeline.register.icp import Matches, Sample, Scan, kabsch, linearised, match, robust_weights, sample_indices
from pipeline.register.adjust import FreeModel, run_icp
from pipeline.register.loop import Axis, PairResult, Registration, register_views, ring_pairs
from pipeline.register.normals import estimate_normals_pca
from pipeline.register.params import RegisterParams
from pipeline.register.turntable import TurntableModel, initial_poses, search_angle, turntable_angle_deg

__all__ = ["Axis", "FreeModel", "Matches", "PairResult", "RegisterParams", "Registration", "Sample", "Scan",
           "TurntableModel", "estimate_normals_pca", "initial_poses", "kabsch", "linearised", "match",
           "register_views", "ring_pairs", "robust_weights", "run_icp", "sample_indices", "search_angle",
           "turntable_angle_deg"]
