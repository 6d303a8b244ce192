# One sample of the reference trajectory, published by agv_trajectory at the control rate.
# Frame: world (header.frame_id = "world"), x east, y north, psi counter-clockwise from x.
# header.stamp is the time t_k of this sample (sim time in lockstep).

std_msgs/Header header

# Name of the manoeuvre (library name, "csv:<file>" or "stream").
string manoeuvre

# Pose [x, y, psi] in the world frame [m, m, rad]. psi is unwrapped (continuous, not limited to +-pi).
float64[3] pose

# Time derivative of pose [x_dot, y_dot, psi_dot] in the world frame [m/s, m/s, rad/s].
float64[3] velocity

# Second time derivative of pose [x_ddot, y_ddot, psi_ddot] in the world frame [m/s^2, m/s^2, rad/s^2].
float64[3] acceleration

# The acceleration `feedforward_preview` seconds ahead (world frame, as acceleration): the tracking
# law's feedforward, so that the forces arrive in time through the steer servos' and the tyres'
# lag. Equal to acceleration when there is no preview (a relayed stream) [m/s^2, m/s^2, rad/s^2].
float64[3] acceleration_preview

# True on the final sample of the manoeuvre; afterwards the node holds the final pose at zero velocity.
bool last_sample

# Reference governor (agv_trajectory.governor): the rate the manoeuvre is played at, d tau / dt
# (1 = its own timing, < 1 where the floor or the drives cannot give what its timing asks) [-].
float64 progress_rate

# How far the reference trails the manoeuvre's own timing, t - tau [s].
float64 time_lag
