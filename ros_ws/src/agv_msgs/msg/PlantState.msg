# Simulator ground truth (agv_plant_sim only; a hardware bridge does not publish this).
# Arrays in wheel order [1L, 1R, 2L, 2R]. Wheel-plane frame: x along the wheel heading, y to its left.

std_msgs/Header header

# Transient longitudinal slip [-] (positive driving).
float64[4] kappa

# Transient lateral slip [-] (tan of slip angle; positive gives positive lateral force).
float64[4] alpha

# Longitudinal tyre force in the wheel-plane frame [N].
float64[4] fx

# Lateral tyre force in the wheel-plane frame [N].
float64[4] fy

# Vertical load [N].
float64[4] fz

# Wheel angular speed [rad/s].
float64[4] omega

# Steer angle [rad] (from body x, counter-clockwise).
float64[4] delta

# Drive torque at the wheel [N m] after the motor lag and limits.
float64[4] drive_torque

# Steer torque at the steer axis [N m] after the motor lag and limits.
float64[4] steer_torque

# Body velocity [vx, vy, r] in the body frame [m/s, m/s, rad/s].
float64[3] body_velocity

# CoG inertial acceleration in body axes as an ideal accelerometer without gravity reads it,
# and the yaw acceleration [ax, ay, r_dot] [m/s^2, m/s^2, rad/s^2].
float64[3] body_acceleration

# Friction coefficient scale of the plant per wheel [-] (1.0 = nominal tyre).
float64[4] mu_scale
