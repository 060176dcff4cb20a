# An example real rig, as the original: a UVC camera, a DLP projector on the second HDMI
# output (SDL full screen), and the microcontroller that counts the table's contacts and
# sends the absolute angle at 1 degree resolution ("A 123" lines, docs/capture.md).
# The operator turns the table by hand and presses Enter for each view.
#   make scan RIG=configs/rig-uvc-serial.yaml
name: "UVC camera 2048x1536, 800x600 DLP on HDMI, contact-counting angle sensor"
calibration: ../calibration/calibration.json   # relative to this file; or pass --calibration
camera:
  backend: opencv
  device: 0                 # /dev/video0
  api: v4l2
  width: 2048
  height: 1536
  fourcc: MJPG
  exposure: 300             # V4L2 units of 100 us: 30 ms; find it with the exposure advice
  gain: 0
  buffer_frames: 1
  flush_frames: 4
  timeout_s: 2.0
  channels: gray
projector:
  backend: sdl
  display: 1
turntable:
  backend: serial
  url: /dev/ttyACM0
  baudrate: 9600
  motorised: false
  timeout_s: 3.0
capture:
  mode: interactive
  views: 8
  step_deg: 45.0
  rate_hz: 5                # the original: 5 patterns per second
  settle_s: 0.1
  table_settle_s: 0.5
  max_angle_change_deg: 0.5
  exposure_check: warn
