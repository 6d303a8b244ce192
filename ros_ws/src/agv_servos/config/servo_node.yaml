/**:
  ros__parameters:
    vehicle_params_file: ""             # vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)
    drive_bandwidth: 15.0               # drive servo closed-loop bandwidth target [Hz]
    steer_bandwidth: 5.0                # steer servo closed-loop bandwidth target [Hz]
    drive_integral_ratio: 0.15          # PI zero as a fraction of the drive bandwidth
    steer_q_rate: 0.001                 # LQR weight on the steer rate (relative to the angle)
    steer_q_integral: 0.1               # LQR weight on the integral state (relative to the angle)
    feedforward: true                   # drive feedforward (inertia, friction, tyre force)
    feedforward_tyre: "magic_formula"   # tyre force estimate in the feedforward
    integrator_limit: 0.3               # drive integrator clamp as a fraction of nominal torque
    steer_rate_feedforward: true        # steer servo feeds the reference's rate forward (no lag behind a turning reference)
    reference_timeout: 0.1              # wait for references before a safe hold [s]
    rejected_reference_grace: 0.02      # after a rejected reference, wait this long for a valid one of the same stamp before the safe hold [s]
    max_omega_reference: 150.0          # wheel-speed references beyond this are rejected [rad/s]
    reader_depth: 0                     # samples each loop subscription keeps (0: five seconds of samples, what lockstep needs; realtime runs keep a few: a node that fell behind answers the newest samples and drops the stale ones instead of working through a backlog)
