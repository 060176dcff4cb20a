"""The virtual structured-light rig: a simulated camera, DLP projector and turntable.

``capture_sim_session(path, SimRigParams(...))`` writes a session folder (the on-disk
contract of ``docs/session-format.md``) and its ground truth beside it, in
``<session>.truth`` (``capture.sim.truth``). ``docs/virtual-rig.md`` describes the model.
"""

# The names below load on first use (pipeline.lazy): a rig config names SimRigParams, and
# reading one must not load the renderer (trimesh, Embree).

from __future__ import annotations

from typing import Any

from pipeline.lazy import lazy_attribute

#: Public name → the module that defines it.
_EXPORTS = {
    "capture_sim_session": "capture",
    "view_angles": "capture",
    "SimRigParams": "params",
    "load_truth": "truth",
    "truth_dir": "truth",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    return lazy_attribute(__name__, _EXPORTS, name)
