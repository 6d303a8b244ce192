# sign_check: each joint of a vehicle on stands pushed in turn (agv_hw_bridge.sign_check).
/**:
  ros__parameters:
    ground: false                       # the ground check: all four drives pushed forward together, the vehicle on the ground rolls a few centimetres; each wheel's reading and the IMU's judged against the others
    ground_push_s: 0.6                  # ground check: longest push [s]
    ground_stop_speed: 0.3              # ground check: the push ends at this vehicle speed [m/s]
    ground_min_speed: 0.05              # ground check: a reading that gained less moved not [m/s]
    joints: [""]                        # the joints to push, in this order ([''] = all: drive_1L, drive_1R, drive_2L, drive_2R, steer_1L, steer_1R, steer_2L, steer_2R)
    torque_share: 0.1                   # the push, a share of the motor's torque limit
    push_s: 0.2                         # longest push of a joint [s]
    rest_wheel_speed: 0.2               # a wheel slower than this is at rest [rad/s]
    rest_steer_rate: 0.03               # a steer slower than this is at rest [rad/s]
    rest_settle_s: 0.05                 # every joint at rest this long before a push [s]
    rest_timeout: 3.0                   # a joint not at rest by then (in quick stop) ends the check [s]
    stop_wheel_speed: 5.0               # a push ends once its wheel turns this fast [rad/s]
    stop_steer_travel: 0.3              # a push ends once its steer has turned this far [rad]
    min_wheel_response: 0.5             # a wheel speed change below this is no response [rad/s]
    min_steer_response: 0.02            # a steer angle change below this is no response [rad]
    abort_wheel_speed: 15.0             # any wheel this fast ends the check [rad/s]
    abort_steer_travel: 0.6             # any steer this far from where the check began ends it [rad]
    scale_tolerance: 3.0                # a push's response within 1/this .. this times what the vehicle parameters give is right
    push_attempts: 3                    # pushes of a joint cut short (the drive stopped under it) before it is judged interrupted
    joint_state_timeout: 1.0            # once started, no joint state for this long ends the check [s]
    start_timeout: 30.0                 # no joint state at all for this long: the check fails [s]
    vehicle_params_file: ""             # vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)
    trace_file: ""                      # write each push's response and the parameters' curve to this .npz at the end, for the plot ('' = none)
    reader_depth: 0                     # samples each loop subscription keeps (0: five seconds of samples, what lockstep needs; realtime runs keep a few: a node that fell behind answers the newest samples and drops the stale ones instead of working through a backlog)
