# Motor torque commands from agv_servos to the simulator or the hardware bridge.
# Arrays in wheel order [1L, 1R, 2L, 2R]. header.stamp = stamp of the joint-state sample it answers
# (the lockstep simulator steps only on the command that carries the stamp of the sample it published).

uint8 MODE_RUN = 0
# Safe hold: the vehicle brings itself to a controlled stop (zero drive torque, steer angles held).
uint8 MODE_HOLD = 1

std_msgs/Header header

# Drive motor torque command [N m] at the motor shaft (wheel torque = gear ratio * motor torque),
# positive drives the wheel forward.
float64[4] drive_torque

# Steer motor torque command [N m] at the motor shaft, positive turns counter-clockwise.
float64[4] steer_torque

# MODE_RUN or MODE_HOLD.
uint8 mode
