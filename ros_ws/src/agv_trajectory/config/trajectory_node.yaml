/**:
  ros__parameters:
    source: "library"                   # where the reference comes from
    manoeuvre: "j_turn"                 # library manoeuvre name
    csv_path: ""                        # CSV file with columns t,x,y,psi (source = csv)
    initial_pose: [0.0, 0.0, 0.0]       # world pose the manoeuvre starts from [m, m, rad]
    sample_rate: 400.0                  # control rate [Hz]
    accel_limit: 15.0                   # acceleration limit for CSV and streamed input [m/s^2]
    strict: false                       # refuse CSV accelerations beyond accel_limit instead of warning
    speed: 0.0                          # manoeuvre speed override (0 = manoeuvre default) [m/s]
    radius: 0.0                         # manoeuvre radius override (0 = manoeuvre default) [m]
    non_smooth_yaw: true                # lane change with the report's non-smooth yaw profile
    lookahead_samples: 1                # on the tick of t publish the reference of t + this many samples (the controller then has it before the state estimate of its sample)
    clock_ticks: true                   # publish on each /clock message (sim time); false: a wall-clock timer
