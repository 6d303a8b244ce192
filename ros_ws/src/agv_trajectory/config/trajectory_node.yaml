/**:
  ros__parameters:
    source: "library"          # library | csv | stream
    manoeuvre: "j_turn"        # a name of the manoeuvre library (agv_trajectory.manoeuvres.MANOEUVRES)
    csv_path: ""               # CSV file with t,x,y,psi when source = csv
    initial_pose: [0.0, 0.0, 0.0]   # world pose the manoeuvre starts from [m, m, rad]
    sample_rate: 400.0         # control rate [Hz]
    accel_limit: 15.0          # CSV / stream acceleration limit [m/s^2]
    strict: false              # refuse (instead of warn about) CSV accelerations beyond the limit
    speed: 0.0                 # manoeuvre speed override [m/s]; 0 keeps the manoeuvre's default
    radius: 0.0                # manoeuvre radius override [m]; 0 keeps the manoeuvre's default
    non_smooth_yaw: true       # lane change: the report's non-smooth yaw profile
