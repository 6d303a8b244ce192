/**:
  ros__parameters:
    vehicle_params_file: ""             # vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)
    q1: 1.0                             # weight of the p1 model error
    q2: 1.0                             # weight of the p2 model error
    q3: 2.0                             # weight of the yaw model error
    q4: 1000.0                          # weight of the longitudinal weight-transfer criteria
    q5: 100.0                           # weight of the lateral weight-transfer criteria
    q6: 0.1                             # weight of the longitudinal slip effort
    q7: 0.1                             # weight of the lateral slip effort
    q8: 0.01                            # weight of the longitudinal slip rate
    q9: 0.005                           # weight of the steer (or lateral slip) rate
    rate_on_alpha: true                 # penalise the rate of alpha instead of delta
    max_iterations: 3                   # iterations per sample
    tolerance: 0.001                    # scaled step tolerance
    kappa_max: 0.08                     # bound on |kappa|
    alpha_max: 0.16                     # bound on |alpha|
    fallback: true                      # OSQP fallback and line search (false: pure Newton)
    slip_compensation: true             # output slip-compensated references
    lateral_compensation: true          # compensate lateral slip (delta_ref = z_delta)
    load_estimate: "reference"          # vertical load estimate
    mu_scale: 1.0                       # controller's friction scale
    use_friction_estimate: true         # scale mu by /agv/friction_estimate
    closed_loop: true                   # tracking feedback on the state estimate (false: DIA feedforward)
    bandwidth_translation: 2.0          # tracking bandwidth p1, p2 [Hz]
    bandwidth_yaw: 4.0                  # tracking bandwidth yaw [Hz]
    damping: 1.0                        # tracking damping ratio
    velocity_feedback: true             # tracking velocity (derivative) term
    integral_bandwidth: 0.0             # tracking integral term (0 = off) [Hz]
    envelope_utilisation: 0.9           # share of the tyres' combined force and moment envelope the command may use (yaw first, then cross-track, then along-track)
    hold_decay: 0.98                    # per-sample decay of the wheel-speed references in safe hold
    sync_max_age: 0.1                   # drop unmatched inputs older than this [s]
    input_timeout: 0.25                 # a reference whose estimate has not come within this (wall time) is answered with the safe hold [s]
    shed_late_samples: 0.0              # realtime: skip a sample whose inputs came more than this many sample periods later than the fastest delivery seen, so the next one is answered on time (never two in a row; 0: compute every sample, as lockstep must; scripts/agv run --mode realtime sets 1) [samples]
    shed_after_samples: 8               # realtime: the first samples, never shed nor used to learn the delivery delay: at least the vehicle side's lead-in (samples it steps as their answers come) [samples]
    deviation_stop_position: 0.5        # latch a controlled stop when the estimate is this far from the reference point (0 = not watched) [m]
    deviation_stop_yaw: 0.1745          # latch a controlled stop when the heading is this far off the reference (10 deg; 0 = not watched) [rad]
    deviation_stop_persistence: 0.02    # a deviation beyond a limit this long latches the stop [s]
    reader_depth: 0                     # samples each loop subscription keeps (0: five seconds of samples, what lockstep needs; realtime runs keep a few: a node that fell behind answers the newest samples and drops the stale ones instead of working through a backlog)
