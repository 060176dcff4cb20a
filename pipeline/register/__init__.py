"""Register stage: per-view clouds (camera frames) to camera→object poses.

``register_views`` runs the whole method on :class:`Scan` objects (pairs of neighbouring
views, chaining, global adjustment); its pieces are plain functions: ``match``,
``robust_weights``, ``linearised``, ``kabsch`` (ICP steps), ``search_angle`` and
:class:`TurntableModel` (the turntable motion model), ``estimate_normals_pca``. The stage
module (``pipeline.register.stage``) reads the clouds and writes ``poses.json``. See
``docs/register.md``.
"""

# The names below load on first use (pipeline.lazy): importing the package, or its light
# params module, must not pull in the numerics.

from __future__ import annotations

from typing import Any

from pipeline.lazy import lazy_attribute

#: Public name → the module that defines it.
_EXPORTS = {
    "FreeModel": "adjust",
    "run_icp": "adjust",
    "Matches": "icp",
    "Sample": "icp",
    "Scan": "icp",
    "kabsch": "icp",
    "linearised": "icp",
    "match": "icp",
    "robust_weights": "icp",
    "sample_indices": "icp",
    "Axis": "loop",
    "PairResult": "loop",
    "Registration": "loop",
    "register_views": "loop",
    "ring_pairs": "loop",
    "estimate_normals_pca": "normals",
    "RegisterParams": "params",
    "TurntableModel": "turntable",
    "initial_poses": "turntable",
    "search_angle": "turntable",
    "turntable_angle_deg": "turntable",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    return lazy_attribute(__name__, _EXPORTS, name)
