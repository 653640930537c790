# hapticlab rig file: the simulated apparatus (the default everywhere).
#
# The package ships this rig as hapticlab/data/simulated.yaml (the default of every command
# without --rig); devices/simulated.yaml is its copy, kept equal by a test: edit both.
#
# Every device entry names its backend; swapping a simulated device for a real
# one changes only its `backend` and `options`. Schema: docs/rig-files.md.
# All values in SI units (m, s, kg, N).

rig: simulated
clock: simulated          # simulated: runs as fast as it computes; realtime: wall clock
rate_hz: 4000             # control-loop rate, Hz (the paper's apparatus: 4 kHz)

apparatus:
  stages: [stage_x1, stage_x2]    # device names of the x1 and x2 axes
  force_sensor: force
  motion_capture: mocap
  M_adm: [5.0, 5.0]               # admittance inertia, kg (eq 26)
  D_adm: [20.0, 20.0]             # admittance damping, N s/m (eq 26)
  M_handle: [0.25, 0.25]          # handle inertia above the sensor, kg (eq 25)
  workspace: [[-0.2, 0.2], [-0.2, 0.2]]   # allowed handle box, m
  shoulder_fallback: [0.0, -0.45] # shoulder position if motion capture cannot see it, m

safety:
  speed_limit: 0.25               # m/s while the apparatus moves by itself
  admittance_speed_limit: 1.0     # m/s while the participant drives the handle
  force_limit: 100.0              # N, horizontal force on the sensor
  stale_after_s: 0.01             # watchdog on sensor and stage readings, s
  hold_s: 0.2                     # hold after a trip, then disable, s

simulation:                       # the world behind the simulated backends
  seed: 0
  physics_rate_hz: 4000
  participant: linear             # linear | neuromechanical | none

devices:
  stage_x1:
    kind: stage
    backend: simulated
    travel: [-0.2, 0.2]           # software travel limits, m
    options: {axis: 0, encoder_resolution: 1.0e-6}
  stage_x2:
    kind: stage
    backend: simulated
    travel: [-0.2, 0.2]
    options: {axis: 1, encoder_resolution: 1.0e-6}
  force:
    kind: force_sensor
    backend: simulated
    options: {rate_hz: 4000, noise_force: 0.05}
  mocap:
    kind: motion_capture
    backend: simulated
    options: {rate_hz: 100}
