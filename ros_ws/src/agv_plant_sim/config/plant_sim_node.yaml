/**:
  ros__parameters:
    time_mode: "lockstep"               # how simulated time advances
    vehicle_params_file: ""             # vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)
    plant_params_file: ""               # a different vehicle/tyre YAML for the plant ('' = the same)
    mu_scale: [1.0, 1.0, 1.0, 1.0]      # plant friction per wheel relative to the tyre model (each in (0, 3]; live: a wet patch or a dusty floor mid-run)
    floor_patches: [""]                 # floor patches of their own friction, each X0,X1,Y0,Y1=MU or X0,X1,Y0,Y1=MU@T0,T1 (world frame [m], friction scale in (0, 3], sim time [s]) ([''] = none)
    integration_step: 0.00015625        # longest integration substep (whole substeps per control sample) [s]
    self_aligning: false                # add the self-aligning moment (pneumatic trail)
    initial_pose: [0.0, 0.0, 0.0]       # initial world pose [m, m, rad]
    initial_velocity: [0.0, 0.0, 0.0]   # initial body velocity [m/s, m/s, rad/s]
    command_timeout: 1.0                # lockstep: wall time to wait for a command before the sample is offered again; realtime: the longest wait for the answer to the first sample before the wall clock starts anyway (wheels braked) [s]
    realtime_lead_in_samples: 8         # realtime: samples stepped as their commands come, before the wall clock starts (the vehicle at rest; the chain's first passes take longer than a sample: first publications, first solves on live data)
    command_timeout_samples: 4          # realtime: a command answering a sample older than this many samples is stale: controlled stop
    stop_deceleration: 3.0              # deceleration of the controlled stop (within the tyres' envelope down to mu 0.3) [m/s^2]
    command_window_samples: 40          # realtime: commands stamped further back than this are refused
    recorder_window: 0.05               # lockstep: hold a sample while it is this far ahead of what the recorder reports received on every loop topic (further behind, its shared-memory port overflows and the repair comes late or never); 0 = never wait [s]
    min_clock_subscribers: 1            # lockstep starts when this many nodes listen to /clock
    autostart: true                     # start lockstep by itself (false: wait for the start service)
    end_time: 0.0                       # stop stepping at this simulated time (0 = never) [s]
    timing_log: ""                      # realtime: write each sample's timing (sensors out, command back, late) to this .npz when the run finishes or the node stops ('' = none)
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
    reader_depth: 0                     # samples each loop subscription keeps (0: five seconds of samples, what lockstep needs; realtime runs keep a few: a node that fell behind answers the newest samples and drops the stale ones instead of working through a backlog)
