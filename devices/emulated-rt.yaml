# hapticlab rig file: the REAL backends against emulators in their OWN process, in real time.
#
# As devices/emulated.yaml (CiA 402 stages over canopen, the JR3 over CAN, Qualisys
# over QTM RT), but the emulators and the simulated world run in a separate process
# that this rig starts (`emulators: hardware: kind: process`) and stops with it. The
# master reaches the CAN buses through python-can's socketcand interface on
# 127.0.0.1 (the process serves socketcand) and QTM on TCP 127.0.0.1, as it would a
# lab's socketcand host and QTM PC. Schema: docs/rig-files.md; docs/emulators.md,
# "Out of process (socketcand)". All values in SI units (m, s, kg, N).
#
# Serve by hand instead (then set launch: external):
#   hapticlab emulators serve --rig devices/emulated-rt.yaml

rig: emulated-rt
clock: realtime
rate_hz: 1000

loop:                             # the control cycle in its own process (docs/control-loop.md)
  process: true                   # it starts the emulator process below and owns the buses
  priority: 80                    # SCHED_FIFO (the emulator process: 70)
  lock_memory: true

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

buses:                            # the emulator process's socketcand server (TCP_NODELAY both ways)
  motion: {interface: socketcand, channel: motion, options: {host: 127.0.0.1, port: 29536}}
  ft: {interface: socketcand, channel: ft, options: {host: 127.0.0.1, port: 29536}}

emulators:
  hardware:
    kind: process                 # the emulators and the world in their own process
    options:
      launch: child               # started and stopped by this rig; `external`: started by hand
      socketcand_port: 29536      # the buses' port above
      realtime: true              # SCHED_FIFO 70 when granted (the loop: 80)
      simulation:                 # the world behind the emulators, on the process's own clock
        seed: 0
        physics_rate_hz: 4000
        participant: linear
      emulators:
        drive_x1:
          kind: cia402_drive
          bus: motion
          # a master silent for 0.5 s (500 periods): quick stop, the stage holds (50 quick-stopped
          # the drives in the first trial: the loop process sends no SYNC during some calls)
          options: {node_id: 1, axis: 0, sync_timeout_periods: 500}
        drive_x2:
          kind: cia402_drive
          bus: motion
          options: {node_id: 2, axis: 1, sync_timeout_periods: 500}
        jr3:
          kind: jr3
          bus: ft
          options:
            sensor: {rate_hz: 2000, average: false}   # as devices/emulated.yaml (D49)
        qtm:
          kind: qtm_rt
          options: {port: 22223}  # QTM's RT port on 127.0.0.1; the mocap device's port

devices:
  stage_x1:
    kind: stage
    backend: canopen_cia402
    travel: [-0.2, 0.2]
    options:
      bus: motion
      node_id: 1
      counts_per_metre: 1.0e6
      rpdo: [[target_position, velocity_offset]]
      tpdo: [[statusword, position_actual]]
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
      mode: async
      async_period_s: 0.0005
      period_mean: true
      group_delay_s: 0.0
  mocap:
    kind: motion_capture
    backend: qtm_rt
    options: {host: 127.0.0.1, port: 22223, rate_hz: 100}
