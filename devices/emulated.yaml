# hapticlab rig file: the REAL backends against in-process emulators.
#
# The stages are driven over CANopen CiA 402 (canopen + python-can), the force
# sensor over CAN with the JR3 firmware protocol, the motion capture over the
# Qualisys RT protocol (TCP, 127.0.0.1) — exactly as on the lab's apparatus
# (devices/lab.yaml) — but the other end of each link is an emulator started by
# this file (`emulators:`), and behind every emulator is the simulated world of
# devices/simulated.yaml. Schema: docs/rig-files.md; emulators: docs/emulators.md.
# All values in SI units (m, s, kg, N).

rig: emulated
clock: simulated          # the emulated buses also run on `realtime` (benchmarks/can_loop.py)
rate_hz: 1000             # two drives and SYNC at 1 kHz fit the 1 Mbit/s motion bus (devices check)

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
  stale_after_s: 0.01
  hold_s: 0.2

simulation:                       # the world behind the emulators
  seed: 0
  physics_rate_hz: 4000
  participant: linear

buses:                            # python-can virtual buses: in-process, lossless, in order
  motion: {interface: virtual, channel: hapticlab-motion, bitrate: 1000000}
  ft: {interface: virtual, channel: hapticlab-ft, bitrate: 1000000}

emulators:                        # started before the devices, closed with the rig
  drive_x1:
    kind: cia402_drive
    bus: motion
    options: {node_id: 1, axis: 0}
  drive_x2:
    kind: cia402_drive
    bus: motion
    options: {node_id: 2, axis: 1}
  jr3:
    kind: jr3
    bus: ft
    options:
      # the board streams point samples at 2 kHz (async).
      # The loop uses the newest, taken at the SYNC; the session records the
      # mean of the period's two, which removes the damping bias a single
      # sample per period aliases from the control-rate ripple. An averaged
      # sample in the loop made it unstable: it does not tolerate a delayed force
      sensor: {rate_hz: 2000, average: false}
  qtm:
    kind: qtm_rt
    options: {port: 0}            # an ephemeral port on 127.0.0.1, put into mocap's options by the rig

devices:
  stage_x1:
    kind: stage
    backend: canopen_cia402
    travel: [-0.2, 0.2]
    options:
      bus: motion
      node_id: 1
      counts_per_metre: 1.0e6     # 1 um encoder
      rpdo: [[target_position, velocity_offset]]   # controlword by SDO on state changes
      tpdo: [[statusword, position_actual]]        # velocity from the position difference
  stage_x2:
    kind: stage
    backend: canopen_cia402
    travel: [-0.2, 0.2]
    options:
      bus: motion
      node_id: 2
      counts_per_metre: 1.0e6
      rpdo: [[target_position, velocity_offset]]
      tpdo: [[statusword, position_actual]]
  force:
    kind: force_sensor
    backend: jr3_can
    options:
      bus: ft
      mode: async                 # the board streams on its own timer
      async_period_s: 0.0005
      period_mean: true           # record the mean of each period's 2 pairs (0.25 ms behind)
      group_delay_s: 0.0          # the emulated board's point samples
  mocap:
    kind: motion_capture
    backend: qtm_rt
    emulator: qtm                 # the rig connects it to the qtm emulator's host and port
    options:
      rate_hz: 100
      mode: poll                  # GetCurrentFrame per read: the frame of the simulated time
