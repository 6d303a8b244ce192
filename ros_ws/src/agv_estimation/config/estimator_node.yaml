/**:
  ros__parameters:
    vehicle_params_file: ""             # vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)
    initial_pose: [0.0, 0.0, 0.0]       # initial world pose [m, m, rad]
    initial_velocity: [0.0, 0.0, 0.0]   # initial body velocity [m/s, m/s, rad/s]
    slip_aware: true                    # interpret the encoders through the tyre's slip curves
    accel_noise: 0.05                   # accelerometer noise per sample [m/s^2]
    accel_model_noise: 0.015            # planar-model error density on the velocity [m/s^2/sqrt(Hz)]
    gyro_noise: 0.005                   # gyro noise [rad/s]
    gyro_bias_walk: 0.0001              # gyro bias random walk [rad/s/sqrt(s)]
    wheel_speed_noise: 0.05             # wheel encoder noise [rad/s]
    magnet_noise: 0.005                 # magnet-grid position noise [m]
    magnet_yaw_noise: 0.002             # magnet-grid heading noise [rad]
    gate: 16.27                         # Mahalanobis gate of the magnet fixes (chi^2, 3 dof)
    friction_estimate: true             # estimate the floor's friction scale -> /agv/friction_estimate
    friction_prior: 1.0                 # friction scale before any evidence
    friction_prior_std: 0.3             # its standard deviation
    friction_drift: 0.1                 # random walk of the friction scale [1/sqrt(s)]
    friction_accel_noise: 0.5           # IMU noise and model error of the predicted acceleration [m/s^2]
    friction_yaw_accel_noise: 1.0       # gyro-derivative noise and model error of the yaw acceleration [rad/s^2]
    friction_axle_correlation: 0.8      # correlation of the two axles' friction scales
    friction_timing: 0.03               # timing error of the tyre model: the noise grows by it times the measurement's rate of change [s]
    friction_excitation: 0.6            # update above this share of the nominal tyre's peak force
    outage_warning: 0.5                 # diagnose when no fix was used for this long [s]
    reader_depth: 0                     # samples each loop subscription keeps (0: five seconds of samples, what lockstep needs; realtime runs keep a few: a node that fell behind answers the newest samples and drops the stale ones instead of working through a backlog)
