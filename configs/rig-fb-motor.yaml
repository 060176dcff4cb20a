# An example headless rig: the projector is the Linux framebuffer (no desktop), the table
# is motorised (R/P?/OK protocol, docs/capture.md), so the capture runs by itself.
#   make scan RIG=configs/rig-fb-motor.yaml
name: "UVC camera 2048x1536, 800x600 DLP on /dev/fb0, stepper turntable"
calibration: ../calibration/calibration.json
camera:
  backend: opencv
  device: /dev/video0
  width: 2048
  height: 1536
  exposure: 300
  flush_frames: 4
projector:
  backend: fb
  device: /dev/fb0
  x: 0
  y: 0
turntable:
  backend: serial
  url: /dev/ttyUSB0
  baudrate: 115200
  motorised: true
  move_timeout_s: 30.0
  require_checksum: true
capture:
  mode: auto
  views: 8
  step_deg: 45.0
  rate_hz: 5
  settle_s: 0.1
  table_settle_s: 0.5
  exposure_check: warn
