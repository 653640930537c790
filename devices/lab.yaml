# hapticlab rig file: TEMPLATE for the real apparatus (paper section 2.4.1).
#
# Two Copley-driven linear stages (CANopen CiA 402, cyclic synchronous position
# mode) form the 2-DoF manipulandum; a JR3 force/torque sensor under the handle
# is read over CAN through the jr3-mbed-firmware board; Qualisys cameras stream
# markers over the QTM real-time protocol (TCP: the cameras have no CAN).
# Copy this file, fill in what your lab has, then check it with
#     hapticlab devices check --rig rigs/my_lab.yaml
# before any session. Everything is in SI units (m, s, kg, N); the backends
# convert to counts at the device edge. Schema: docs/rig-files.md; the options
# of each backend: docs/devices-canopen.md, docs/devices-jr3.md,
# docs/devices-qualisys.md.

rig: lab
clock: realtime
rate_hz: 1000             # 1 kHz over CAN: SYNC + 2 drives fit one 1 Mbit/s bus (devices check);
                          # the paper's 4 kHz needs one bus per drive and a 4 kHz sensor path

apparatus:
  stages: [stage_x1, stage_x2]
  force_sensor: force
  motion_capture: mocap
  M_adm: [5.0, 5.0]               # admittance inertia, kg (eq 26)
  D_adm: [20.0, 20.0]             # admittance damping, N s/m (eq 26)
  M_handle: [0.25, 0.25]          # MEASURE: handle mass above the sensor, kg (eq 25)
  workspace: [[-0.2, 0.2], [-0.2, 0.2]]   # allowed handle box, apparatus frame, m
  shoulder_fallback: [0.0, -0.45] # shoulder when the cameras cannot see it, m

safety:
  speed_limit: 0.25               # m/s while the apparatus moves by itself
  admittance_speed_limit: 1.0     # m/s while the participant drives the handle
  force_limit: 100.0              # N
  stale_after_s: 0.01             # readings unchanged this long trip, s
  hold_s: 0.2                     # hold after a trip, then disable, s
  markers_lost_after_s: 0.5       # markers lost this long during a trial trip, s

buses:
  motion: {interface: socketcan, channel: can0, bitrate: 1000000}   # both drives
  ft: {interface: socketcan, channel: can1, bitrate: 1000000}       # the sensor alone: 32.5 %
  # other adapters: {interface: pcan, channel: PCAN_USBBUS1}, {interface: kvaser, channel: 0}

devices:
  stage_x1:
    kind: stage
    backend: canopen_cia402
    travel: [-0.2, 0.2]           # software limits inside the hardware end switches, m
    options:
      bus: motion
      node_id: 1                  # the drive's CANopen node ID (CME: Amplifier > CAN)
      eds: null                   # null: the generic CiA 402 EDS shipped with hapticlab;
                                  # better: your drive model's EDS from Copley, e.g.
                                  # eds: /opt/lab/eds/copley_xenus_plus.eds
      counts_per_metre: 1.0e6     # 1 um linear encoder
      direction: 1                # -1 if the stage counts against apparatus x1
      offset_m: 0.0               # apparatus position of count 0 after homing, m
      velocity_units_per_count_s: 10   # Copley: velocities in 0.1 counts/s
      rpdo: [[target_position, velocity_offset]]   # 8 bytes; the controlword by SDO (state changes)
      tpdo: [[statusword, position_actual]]
      heartbeat_ms: 100
      homing_method: 35           # 35: current position; your stage may need an index search
      following_error_window_m: 0.005
  stage_x2:
    kind: stage
    backend: canopen_cia402
    travel: [-0.2, 0.2]
    options:
      bus: motion
      node_id: 2
      eds: null
      counts_per_metre: 1.0e6
      direction: 1
      offset_m: 0.0
      velocity_units_per_count_s: 10
      rpdo: [[target_position, velocity_offset]]   # 8 bytes; the controlword by SDO (state changes)
      tpdo: [[statusword, position_actual]]
      heartbeat_ms: 100
      homing_method: 35
      following_error_window_m: 0.005
  force:
    kind: force_sensor
    backend: jr3_can
    options:
      bus: ft
      node_id: 1                  # the board's can-id (mbed_app.json5)
      mode: sync                  # one sample per control cycle, on the bus's SYNC. The emulated
                                  # rig streams async at 2 kHz and records each period's mean
                                  # (period_mean); on the bench the board's timer is not locked
                                  # to the SYNC, so the newest pair is up to 0.5 ms old: measure the
                                  # loop's margin before you switch
      filter_cutoff_hz: 0         # the board's low-pass, Hz (0: off). Its delay 1/(2 pi fc) (0.8 ms
                                  # at 200 Hz) adds to the loop's: the emulated 1 kHz loop did not
                                  # tolerate a delayed force (docs/devices-jr3.md); check first
      group_delay_s: 0.0          # the board's delay besides that filter, s: measure it (docs/devices-jr3.md)
      full_scale: null            # null: read from the sensor at configure
      max_counter_gap: 0
      mounting_angle_deg: 0.0     # sensor x axis vs apparatus x1, about z, deg
  mocap:
    kind: motion_capture
    backend: qtm_rt
    options:
      host: 192.168.1.10          # the QTM computer
      port: 22223                 # QTM's RT server (default)
      rate_hz: 100
      markers: {shoulder: R_SHO, elbow: R_ELB, hand: HANDLE}   # apparatus name: QTM label
      # transform: {rotation: [[1,0,0],[0,1,0],[0,0,1]], translation: [0.0, 0.0, 0.0]}
