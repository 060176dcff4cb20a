# The virtual rig (p3d capture --rig sim). Keys: capture.sim.params.SimRigParams.
# Defaults there are the original 2010 device: camera 2048x1536, projector 800x600.
views: 8
step_deg: 45.0
