# hapticlab rig file: the simulated apparatus with the participant's screen (issue 19).
#
# The simulated rig of devices/simulated.yaml on a real-time clock at 1 kHz, plus a
# `display` device: the paper's scene in a window of its own process (pygame-ce), the
# beep through the sound backend. Headless: SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=disk.
# Schema: docs/rig-files.md; the display: docs/devices-display.md.

rig: simulated-screen
clock: realtime           # the screen runs at wall time: so does the loop here
rate_hz: 1000

apparatus:
  stages: [stage_x1, stage_x2]
  force_sensor: force
  motion_capture: mocap
  M_adm: [5.0, 5.0]
  D_adm: [20.0, 20.0]
  M_handle: [0.25, 0.25]
  workspace: [[-0.2, 0.2], [-0.2, 0.2]]
  shoulder_fallback: [0.0, -0.45]

safety:
  speed_limit: 0.25
  admittance_speed_limit: 1.0
  force_limit: 100.0
  stale_after_s: 0.05             # a shared machine: tolerate a late cycle or two
  hold_s: 0.2

simulation:
  seed: 0
  physics_rate_hz: 1000
  participant: linear

devices:
  stage_x1:
    kind: stage
    backend: simulated
    travel: [-0.2, 0.2]
    options: {axis: 0, encoder_resolution: 1.0e-6}
  stage_x2:
    kind: stage
    backend: simulated
    travel: [-0.2, 0.2]
    options: {axis: 1, encoder_resolution: 1.0e-6}
  force:
    kind: force_sensor
    backend: simulated
    options: {rate_hz: 1000, noise_force: 0.05}
  mocap:
    kind: motion_capture
    backend: simulated
    options: {rate_hz: 100}
  screen:
    kind: display
    backend: window               # none: shows nothing (the default without this entry)
    options:
      size_px: [1280, 720]
      scale_px_per_m: 1500.0      # the 0.4 m workspace box is 600 px high
      offset_px: null             # the apparatus origin at the window's centre
      mirror_x1: false
      mirror_x2: false
      monitor: 0
      fullscreen: false
      refresh_hz: 60.0
      vsync: true
      operator_window: true       # the same scene for the experimenter
      sound: true
      beep_hz: 1000.0
      beep_s: 0.1
