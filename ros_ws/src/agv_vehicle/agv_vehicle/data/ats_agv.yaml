# ATS/AGV vehicle and tyre parameters: the single source of truth of the stack.
# SI units and radians throughout. Loaded and validated by agv_vehicle.params.load_vehicle_params();
# every package (DIA, servos, simulator, estimator) reads this file. Values marked *default* are
# our calibrated choices, the others come from the report; the equations are in docs/model.md.
# Floats are written with a decimal point so that YAML loads them as floats.

chassis:
  mass: 487.0                    # m [kg] (report)
  yaw_inertia: 305.0             # Iz [kg m^2] (report)
  cog_to_front_axle: 0.7         # LF [m] (report)
  cog_to_rear_axle: 0.7          # LR [m] (report)
  half_track_front: 0.7          # SF [m] (report)
  half_track_rear: 0.7           # SR [m] (report)
  cog_height: 0.35               # h [m] (report)
  gravity: 9.81                  # g [m/s^2]
  rolling_resistance: 0.015      # f_r, rolling-resistance coefficient [-] (*default*)
  top_speed: 13.889              # 50 km/h [m/s] (report)

wheel:
  effective_radius: 0.26         # Re [m] (*default*, Formula SAE 20.5x7-13)
  inertia: 1.2                   # Jw about the spin axis, at the wheel [kg m^2] (*default*)
  viscous_friction: 0.5          # Bw at the wheel [N m s/rad] (*default*)

drive:
  gear_ratio: 10.0               # i_d, wheel torque = i_d * motor torque [-] (*default*)
  motor_time_constant: 0.0053    # tau_d [s] (*default*, about 30 Hz)
  wheel_torque_limit: 450.0      # |T| at the wheel [N m] (*default*)
  power_limit: 7500.0            # per wheel [W] (*default*; 30 kW battery for four drives)

steer:
  gear_ratio: 50.0               # i_st, steer-axis torque = i_st * motor torque [-] (*default*)
  motor_time_constant: 0.005     # tau_s [s] (*default*)
  inertia: 0.6                   # Js about the steer axis [kg m^2] (*default*)
  viscous_friction: 1.0          # steer-axis viscous friction [N m s/rad] (*default*)
  torque_limit: 250.0            # |Ts| at the steer axis [N m] (*default*)
  travel_limit: 6.10865238       # +-350 deg [rad] (report)
  rate_limit: 10.0               # |d delta/dt| used by the DIA bounds [rad/s] (*default*)
  pneumatic_trail: 0.0           # self-aligning moment arm, plant only; 0 disables it [m]

tyre:
  longitudinal:                  # Magic Formula, pure longitudinal slip
    mu_peak: 1.325               # D [-]
    slip_peak: 0.06              # kappa at the peak [-]
    shape: 1.70                  # C [-]
  lateral:                       # Magic Formula, pure lateral slip (alpha = tan of slip angle)
    mu_peak: 1.325               # D [-]
    slip_peak: 0.12278456        # tan(7 deg) [-]
    shape: 1.60                  # C [-]
  combined:                      # Pacejka combined-slip weighting functions (assumed, as in the report)
    rx1: 16.0
    rx2: 12.0
    ry1: 20.0
    ry2: 8.0
  nominal_load: 1194.4           # Fz0 = m g / 4 [N]
  load_sensitivity: 0.0          # d(mu)/d(dFz/Fz0) [-]; 0 = forces proportional to Fz
  relaxation_length: 0.2         # sigma, transient slip, plant only [m] (*default*)

load_transfer:
  pitch_frequency: 3.0           # second-order filter on ax [Hz]
  pitch_damping: 1.0             # zeta [-]
  roll_frequency: 2.0            # second-order filter on ay [Hz]
  roll_damping: 1.0              # zeta [-]

kinematics:
  slip_speed_floor: 0.5          # v_min in slip denominators max(|v_wx|, v_min) [m/s]

control:
  sample_rate: 400.0             # control rate of DIA, servos and simulator [Hz] (report)
