# Wheel-level references produced by the DIA (agv_dia) for the servo loops (agv_servos).
# Every array is in wheel order [1L, 1R, 2L, 2R] = front-left, front-right, rear-left, rear-right.
# header.stamp equals the stamp of the (reference, state estimate) pair it answers.

std_msgs/Header header

# Wheel angular speed reference [rad/s], positive rolling forward: (v_wx + kappa * max(|v_wx|, v_min)) / Re.
float64[4] omega

# Steer angle reference [rad], positive counter-clockwise about body z, measured from body x.
float64[4] delta

# Longitudinal slip reference kappa = (omega*Re - v_wx)/|v_wx| [-]; positive = driving.
float64[4] kappa

# Lateral slip reference alpha = -v_wy/|v_wx| [-] (tangent of the slip angle); positive gives positive
# lateral tyre force (towards wheel-plane +y).
float64[4] alpha

# Ideal (zero lateral slip) steer angle from the reference corner velocities [rad].
float64[4] delta_ideal

# Time derivative of the wheel speed reference [rad/s^2], for the drive feedforward.
float64[4] omega_dot

# Estimated vertical wheel load used by the DIA [N], positive in compression.
float64[4] fz

# The friction scale of each wheel the DIA allocated with (its estimate of the floor under the
# wheel's axle, 1 = nominal tyre) [-]; the servos' tyre-force feedforward uses the same values.
float64[4] friction_scale

# False when slip compensation is off (delta = delta_ideal, kappa = 0).
bool slip_compensation

# True: the tracking controller has latched a controlled stop (the vehicle went beyond its
# path-deviation limit, agv_dia.deviation). The servos answer with MODE_HOLD and the vehicle side
# brakes to rest on its own; the latch holds until /agv/dia/reset releases it.
bool stop
