# The ATS/AGV's CAN side: everything vehicle-specific the hardware bridge and the vehicle emulator
# need. A vehicle with other CiA 402 drives edits this file, not the code. Gear ratios and torque
# limits are not repeated here: they come from the vehicle parameters (agv_vehicle's ats_agv.yaml),
# the one source of truth of the stack. SI units and radians unless a key says otherwise.

buses:                           # one entry per CAN bus; `channel` is overridden by the run's options
  traction:
    channel: can0
    bitrate: 1000000             # [bit/s]
  steer:
    channel: can1
    bitrate: 1000000

max_bus_load: 0.70               # the bridge refuses a configuration above this share of a bus
sync_cob_id: 0x080               # the bridge is the SYNC producer (with a 1..240 counter)
heartbeat_period: 0.010          # [s] written to each drive's 0x1017; 3 missed periods latch a stop
master_heartbeat:                # the bridge's own heartbeat, which every drive watches
  node_id: 0x7F                  # sent on 0x700 + node_id
  period: 0.010                  # [s]
  consumer_time: 0.100           # [s] written to each drive's 0x1016: a drive that hears no heartbeat of
                                 # the bridge's for this long quick-stops by itself (0x6007 = 3) and sends
                                 # EMCY 0x8130 (the bridge died or hangs); 0 = not written
sdo_timeout: 0.5                 # [s] per SDO transfer at start-up
state_timeout: 1.0               # [s] per CiA 402 state transition at start-up
pre_mapped: false                # true: the drives already carry the PDO mapping below (no SDO writes)

drive_classes:                   # scaling of each kind of motor
  traction:
    encoder_counts_per_rev: 65536     # position actual (0x6064) counts per motor revolution
    velocity_counts_per_rev: 65536    # velocity actual (0x606C) is in these counts per second
    rated_torque: 30.0                # [N m] motor rated torque (0x6076); 0x6071 is in 1/1000 of it
  steer:
    encoder_counts_per_rev: 65536
    velocity_counts_per_rev: 65536
    rated_torque: 3.0

drives:                          # the eight CiA 402 drives, named <class>_<wheel>, wheel order 1L 1R 2L 2R
  # direction: +1 when motor-positive turns the joint positive (wheel forward, steer to the left);
  # the right traction motors are mounted mirrored.
  # zero_position_counts (steers, optional, default 0): the position actual (0x6064) with the wheel
  # pointing straight ahead, the steer angle's zero; measure it with `scripts/agv steer-zero`.
  drive_1L: {node_id: 1, bus: traction, direction: 1}
  drive_1R: {node_id: 2, bus: traction, direction: -1}
  drive_2L: {node_id: 3, bus: traction, direction: 1}
  drive_2R: {node_id: 4, bus: traction, direction: -1}
  steer_1L: {node_id: 5, bus: steer, direction: 1}
  steer_1R: {node_id: 6, bus: steer, direction: 1}
  steer_2L: {node_id: 7, bus: steer, direction: 1}
  steer_2R: {node_id: 8, bus: steer, direction: 1}

pdo:                             # COB-id bases (+ node id); synchronous PDOs
  tpdo1_cob_base: 0x180          # position actual (0x6064) + velocity actual (0x606C): every SYNC
  tpdo2_cob_base: 0x280          # statusword (0x6041) + torque actual (0x6077)
  tpdo2_every_samples: 4         # TPDO2 on every 4th SYNC (transmission type 4, a divisor of 240; the drives
                                 # of a bus in turn: SYNC start values 1-4); a fault also comes at once by EMCY
  rpdo1_cob_base: 0x200          # controlword (0x6040) + target torque (0x6071): every SYNC

eds: agv_drive.eds               # the drives' object dictionary (relative to this file)
dbc: agv_sensors.dbc             # the sensor frames (relative to this file)
sensors:                         # which bus carries each sensor's frames
  imu: traction
  magnet_grid: steer
