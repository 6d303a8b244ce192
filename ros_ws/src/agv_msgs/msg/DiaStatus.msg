# Status of one DIA / tracking-controller sample, published by agv_dia with the same stamp as
# /agv/wheel_references. Operational-space axes: p1 tangent to the reference path, p2 normal to it
# (left positive), p3 = yaw.

std_msgs/Header header

# Reference accelerations [a_p1, a_p2, psi_ddot] from the trajectory [m/s^2, m/s^2, rad/s^2].
float64[3] accel_reference

# Commanded accelerations U = a_ref + K*e after saturation [m/s^2, m/s^2, rad/s^2].
float64[3] accel_command

# Tracking error [e_p1, e_p2, e_psi] = reference minus estimate [m, m, rad].
float64[3] tracking_error

# DIA model error: achieved minus commanded acceleration [m/s^2, m/s^2, rad/s^2].
float64[3] model_error

# DIA objective h(z) at the accepted solution [-].
float64 objective

# Newton / fallback iterations used in this sample.
uint16 iterations

# True when the step-size tolerance was met within the iteration cap.
bool converged

# True when at least one OSQP fallback step was taken in this sample.
bool fallback_used

# True when the request U was outside the tyres' and drives' combined envelope and was limited
# (priorities: yaw, then cross-track, then along-track).
bool saturated

# Share of the request kept per axis [a_p1, a_p2, psi_ddot] (1 = all of it; 0 in a safe hold) [-].
float64[3] achieved_fraction

# True when the published references are a safe-hold output (failed solve or invalid input).
bool safe_hold

# Wall-clock time of the allocation (objective + solver) [microseconds].
float64 solve_time_us

# True while the path-deviation stop is latched (the published references carry stop = true).
bool stop_latched
