/**:
  ros__parameters:
    source: "library"                   # where the reference comes from
    manoeuvre: "j_turn"                 # library manoeuvre name
    csv_path: ""                        # CSV file with columns t,x,y,psi (source = csv)
    initial_pose: [0.0, 0.0, 0.0]       # world pose the manoeuvre starts from [m, m, rad]
    accel_limit: 15.0                   # acceleration limit for CSV and streamed input [m/s^2]
    strict: false                       # refuse CSV accelerations beyond accel_limit instead of warning
    speed: 0.0                          # manoeuvre speed override (0 = manoeuvre default) [m/s]
    radius: 0.0                         # manoeuvre radius override (0 = manoeuvre default) [m]
    non_smooth_yaw: true                # lane change with the report's non-smooth yaw profile
    lookahead_samples: 1                # on the tick of t publish the reference of t + this many samples (the controller then has it before the state estimate of its sample)
    clock_ticks: true                   # publish on each /clock message (sim time); false: a wall-clock timer
    vehicle_params_file: ""             # vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)
    governor: true                      # play the manoeuvre slower where the friction estimate or the drives cannot give what its timing asks (the path is kept)
    governor_utilisation: 0.9           # share of the tyres' envelope the governed feedforward may take
    governor_slow_down_share: 0.25      # share of the tyres' acceleration the planned slow-down may ask
    governor_emergency_share: 0.5       # the same after a drop of the friction estimate
    feedforward_preview: 0.06           # each sample carries the acceleration this far ahead, the tracking law's feedforward (the steer servos' and the tyres' lag) [s]
    friction_delay_samples: 2           # use the friction estimate stamped this many samples before the reference (it has arrived then in lockstep: deterministic)
    reader_depth: 0                     # samples each loop subscription keeps (0: five seconds of samples, what lockstep needs; realtime runs keep a few: a node that fell behind answers the newest samples and drops the stale ones instead of working through a backlog)
