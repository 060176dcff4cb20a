# The virtual rig (p3d capture --rig sim): capture.rig_config.RigConfig, docs/capture.md.
# The sim: section takes capture.sim.params.SimRigParams keys; its defaults are the original
# 2010 device (camera 2048x1536, projector 800x600).
name: p3d virtual rig
camera: {backend: sim}
projector: {backend: sim}
turntable: {backend: sim}
capture:
  mode: auto
  views: 8
  step_deg: 45.0
  rate_hz: null        # render as fast as the CPU allows (a real rig: 5)
  settle_s: 0.0
  table_settle_s: 0.0
sim: {}
