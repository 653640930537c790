# hapticlab rig file: the simulated apparatus on the real-time clock, the control
# cycle in a process of its own (`loop: {process: true}`, docs/control-loop.md,
# "The loop process").
#
# The loop process builds the simulated world, the stages and the force sensor and
# runs the cycle under SCHED_FIFO with its memory locked; the main process runs the
# state machine, the HDF5 writer and the prompts on its samples. The simulated
# participant lives in the loop process's world and gets its cues through the command
# ring. No motion capture: the simulated one reads the world, which is in the other
# process (the arm lengths are typed, or taken as the defaults with --yes).
# All values in SI units (m, s, kg, N). Schema: docs/rig-files.md.

rig: simulated-rt
clock: realtime
rate_hz: 1000

loop:
  process: true           # the control cycle in its own process
  priority: 80            # SCHED_FIFO priority (granted with rtprio limits or as root)
  lock_memory: true       # mlockall in the loop process

apparatus:
  stages: [stage_x1, stage_x2]
  force_sensor: force
  motion_capture: null
  M_adm: [5.0, 5.0]
  D_adm: [20.0, 20.0]
  M_handle: [0.25, 0.25]
  workspace: [[-0.2, 0.2], [-0.2, 0.2]]
  shoulder_fallback: [0.0, -0.45]

safety:
  speed_limit: 0.25
  admittance_speed_limit: 1.0
  force_limit: 100.0
  stale_after_s: 0.01
  hold_s: 0.2

simulation:
  seed: 0
  physics_rate_hz: 4000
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
