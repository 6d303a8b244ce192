/**:
  ros__parameters:
    vehicle_params_file: ""             # vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)
    mu_scale: [1.0, 1.0, 1.0, 1.0]      # plant friction per wheel relative to the tyre model (each in (0, 3]; live: a wet patch or a dusty floor mid-run)
    floor_patches: [""]                 # floor patches of their own friction, each X0,X1,Y0,Y1=MU or X0,X1,Y0,Y1=MU@T0,T1 (world frame [m], friction scale in (0, 3], sim time [s]) ([''] = none)
    integration_step: 0.00015625        # longest integration substep (whole substeps per control sample) [s]
    initial_pose: [0.0, 0.0, 0.0]       # initial world pose [m, m, rad]
    initial_velocity: [0.0, 0.0, 0.0]   # initial body velocity [m/s, m/s, rad/s]
    sensor_noise: true                  # noise and bias on the sensors (false: ideal sensors)
    seed: 1                             # sensor noise seed
    wheel_speed_noise: 0.05             # wheel encoder speed noise [rad/s]
    steer_angle_noise: 0.0005           # steer encoder angle noise [rad]
    steer_rate_noise: 0.01              # steer encoder rate noise [rad/s]
    gyro_noise: 0.005                   # gyro noise [rad/s]
    gyro_bias: 0.002                    # gyro bias [rad/s]
    accel_noise: 0.05                   # accelerometer noise [m/s^2]
    accel_bias: 0.0                     # accelerometer bias [m/s^2]
    magnet_rate: 100.0                  # magnet-grid fix rate [Hz]
    magnet_noise: 0.005                 # magnet-grid position noise [m]
    magnet_yaw_noise: 0.002             # magnet-grid heading noise [rad]
    can_interface: "udp_multicast"      # python-can interface
    can_channels: [""]                  # BUS=CHANNEL per bus ([''] = the CAN configuration's channels)
    bridge_params_file: ""              # the vehicle's CAN configuration ('' = agv_hw_bridge's ats_agv_can.yaml)
    quick_stop_deceleration: 5.0        # the drives' own quick-stop ramp [m/s^2]
    free_run_after: 0.0                 # realtime: no SYNC for this long and the vehicle moves on by the wall clock, braked by its drives once they stop (0: it steps on SYNC only, as lockstep needs) [s]
    inject: [""]                        # faults to inject: FAULT[:ARG]@T (see the module doc)
    publish_ground_truth: false         # tests only: publish /agv/sim/ground_truth and /agv/sim/plant_state
    wheels_off_ground: false            # the vehicle on stands (no wheel load: the wheels turn freely, the body stays put), as for a first power-up and its sign check
