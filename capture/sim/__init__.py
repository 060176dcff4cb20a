"""The virtual structured-light rig: a simulated camera, DLP projector and turntable.

``capture_sim_session(path, SimRigParams(...))`` writes a session folder (the on-disk
contract of ``docs/session-format.md``) and its ground truth beside it, in
``<session>.truth`` (``capture.sim.truth``). ``docs/virtual-rig.md`` describes the model.
"""

from capture.sim.capture import capture_sim_session, view_angles
from capture.sim.params import SimRigParams
from capture.sim.truth import load_truth, truth_dir

__all__ = ["SimRigParams", "capture_sim_session", "load_truth", "truth_dir", "view_angles"]
