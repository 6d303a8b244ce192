# Status of the eight servo loops (agv_servos), same stamp as the /agv/actuator_command it belongs to.
# Arrays in wheel order [1L, 1R, 2L, 2R].

std_msgs/Header header

# Wheel speed error omega_ref - omega [rad/s].
float64[4] omega_error

# Steer angle error delta_ref - delta (wrapped to the shortest way within the travel limit) [rad].
float64[4] delta_error

# Drive feedforward motor torque [N m].
float64[4] drive_feedforward

# Drive PI motor torque [N m].
float64[4] drive_feedback

# True where the drive command hit its torque or power limit.
bool[4] drive_saturated

# True where the steer command hit its torque limit.
bool[4] steer_saturated

# True when the node is commanding a safe hold (stale or invalid references).
bool safe_hold

# Age of the wheel references used, relative to the joint-state stamp [s].
float64 reference_age
