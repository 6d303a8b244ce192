/**:
  ros__parameters:
    time_mode: "lockstep"               # lockstep: SYNC once the command is written; realtime: SYNC on a timer
    can_interface: "socketcan"          # python-can interface
    can_channels: [""]                  # BUS=CHANNEL per bus ([''] = the CAN configuration's channels)
    bridge_params_file: ""              # the vehicle's CAN configuration ('' = agv_hw_bridge's ats_agv_can.yaml)
    vehicle_params_file: ""             # vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)
    answer_timeout: 0.2                 # lockstep: wall time to wait for the drives' answers to a SYNC (realtime: 0.4 of the sample period, or the worst case of the answers on the wire if longer) [s]
    answer_burst_timeout: 0.025         # lockstep: wall time the rest of a SYNC's answers may take after the first (a frame missing after that is lost) [s]
    command_timeout: 0.5                # lockstep: wall time to wait for a command before the sample is offered again [s]
    realtime_lead_in_samples: 8         # realtime: the first samples, each SYNCed once the command of the one before is written (or after command_timeout), before the SYNC goes on the wall clock: the control chain's first passes are not paced (the vehicle stands, its drives at zero torque)
    stale_samples: 4                    # realtime: no command for more than this many samples stops the drives
    master_stall_timeout: 0.1           # realtime, once on the wall clock: the cycle sends no SYNC for this long and the bridge's heartbeat is withheld, so the drives stop by themselves [s]
    magnet_rate: 100.0                  # magnet-grid fix rate (for the bus budget) [Hz]
    gyro_variance: 2.5e-05              # yaw-rate variance published with the IMU [rad^2/s^2]
    accel_variance: 0.0025              # acceleration variance published with the IMU [m^2/s^4]
    magnet_position_variance: 2.5e-05   # magnet-grid position variance [m^2]
    magnet_yaw_variance: 4.0e-06        # magnet-grid heading variance [rad^2]
    bring_up_timeout: 30.0              # how long to ask drives that do not answer yet (they may still boot) [s]
    autostart: true                     # start cycling by itself (false: wait for /agv/bridge/start)
    end_time: 0.0                       # stop cycling at this sample time (0 = never) [s]
    timing_log: ""                      # realtime: write each sample's timing (SYNC out, command written, late) to this .npz when the run finishes or the node stops ('' = none)
    reader_depth: 0                     # samples each loop subscription keeps (0: five seconds of samples, what lockstep needs; realtime runs keep a few: a node that fell behind answers the newest samples and drops the stale ones instead of working through a backlog)
