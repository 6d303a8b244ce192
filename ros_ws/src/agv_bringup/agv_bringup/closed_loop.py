"""In-process closed loop (no ROS, no DDS): the same cores as the node graph, called in the same
order per sample as lockstep runs them.

Per sample k: sensors sample the plant at t_k; the estimator predicts with the IMU and updates with
gyro and encoders (the magnet fix of t_k arrives after the estimate is published, so it is applied
after) and the friction estimate; the reference for t_k (the governor replanned with the friction
estimate of t_(k-2), which the trajectory node has when it publishes t_k one sample ahead); tracking
+ DIA on (reference, estimate), with the friction estimate of t_(k-1); servos on (wheel references,
joint states); the plant steps with the commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agv_dia.allocation import AllocationSettings, DynamicInverse
from agv_dia.objective import ObjectiveWeights
from agv_dia.solver import SolverSettings
from agv_dia.tracking import PathFrame, TrackingController, TrackingSettings
from agv_estimation.ekf import EkfSettings, PlanarEkf
from agv_estimation.friction import FrictionEstimator, FrictionSettings
from agv_plant_sim.plant import Plant, PlantSettings
from agv_plant_sim.sensors import SensorSettings, Sensors
from agv_servos.design import design_drive, design_steer
from agv_servos.servo import ServoBank, ServoSettings
from agv_trajectory.manoeuvres import Trajectory
from agv_trajectory.governor import GovernedPlayer, GovernorSettings
from agv_vehicle import VehicleModel, VehicleParams, load_vehicle_params, wheel_friction
from agv_vehicle.envelope import ForceEnvelope


@dataclass
class LoopConfig:
    params: VehicleParams = field(default_factory=load_vehicle_params)
    plant: PlantSettings = field(default_factory=PlantSettings)
    sensors: SensorSettings = field(default_factory=SensorSettings)
    ekf: EkfSettings = field(default_factory=EkfSettings)
    weights: ObjectiveWeights = field(default_factory=ObjectiveWeights)
    solver: SolverSettings = field(default_factory=SolverSettings)
    allocation: AllocationSettings = field(default_factory=AllocationSettings)
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    servo: ServoSettings = field(default_factory=ServoSettings)
    drive_bandwidth: float = 15.0
    steer_bandwidth: float = 5.0
    use_estimate: bool = True        # False: feed the ground truth to the controller
    magnet_outage: tuple | None = None   # (t_start, t_end) [s]: no magnet fixes in between
    magnet_outlier_every: int = 0        # every n-th fix jumps by magnet_outlier (0 = none)
    magnet_outlier: float = 1.0          # [m]
    friction: FrictionSettings | None = field(default_factory=FrictionSettings)   # None: no estimate
    use_friction_estimate: bool = True   # the DIA and the governor use it (as the nodes' defaults)
    governor: GovernorSettings = field(default_factory=GovernorSettings)
    feedforward_preview: float = 0.06    # [s] (the trajectory node's feedforward_preview)


def estimator_initial_state(pose, body_velocity) -> np.ndarray:
    x0 = np.zeros(7)
    x0[:3], x0[3:6] = pose, body_velocity
    return x0


class ClosedLoop:
    def __init__(self, trajectory: Trajectory, config: LoopConfig | None = None, settle: float = 1.0):
        cfg = config or LoopConfig()
        self.cfg = cfg
        p = cfg.params
        ts = p.control.sample_time
        self.ts = ts
        if abs(trajectory.dt - ts) > 1e-9 * ts:
            raise ValueError(f"trajectory sampled at {1 / trajectory.dt:g} Hz, the loop runs at "
                             f"{p.control.sample_rate:g} Hz (generate it with dt = {ts:g} s)")
        self.trajectory = trajectory
        self.n = len(trajectory) + int(round(settle / ts))
        model = VehicleModel(p)
        self.model = model
        self.plant = Plant(p, cfg.plant)
        v0 = trajectory.initial_body_velocity()
        self.plant.reset(trajectory.pose[0], v0)
        self.sensors = Sensors(cfg.sensors, p.control.sample_rate)
        self.ekf = PlanarEkf(cfg.ekf, model, ts)
        self.ekf.reset(estimator_initial_state(trajectory.pose[0], v0))
        envelope = ForceEnvelope(model)
        self.tracking = TrackingController(cfg.tracking, envelope, ts)
        self.tracking.scale_limits(cfg.allocation.mu_scale)
        self.frame = PathFrame()
        self.dia = DynamicInverse(model, cfg.weights, cfg.solver, cfg.allocation, ts)
        self.servos = ServoBank(model, design_drive(p, ts, cfg.drive_bandwidth),
                                design_steer(p, ts, cfg.steer_bandwidth), cfg.servo, ts)
        self.player = GovernedPlayer(trajectory, envelope, cfg.governor, cfg.allocation.mu_scale,
                                     cfg.feedforward_preview)
        self.friction = FrictionEstimator(model, cfg.friction, ts) if cfg.friction is not None else None
        self.friction_history: list = []    # the estimate of each sample
        self.fixes = 0
        self.outliers = 0

    def run(self, progress=None) -> dict:
        n = self.n
        log = {k: np.zeros((n, 3)) for k in ("ref_pose", "ref_vel", "truth_pose", "truth_twist", "est_pose",
                                              "est_twist", "accel_command", "accel_reference", "tracking_error",
                                              "model_error")}
        for k in ("kappa_ref", "alpha_ref", "delta_ref", "kappa", "alpha", "delta", "omega", "omega_ref",
                  "drive_torque", "steer_torque"):
            log[k] = np.zeros((n, 4))
        log["t"] = np.arange(n) * self.ts
        log["nees"] = np.zeros(n)
        log["est_std"] = np.zeros((n, 6))
        log["solve_us"] = np.zeros(n)
        log["fallback"] = np.zeros(n, bool)
        log["saturated"] = np.zeros(n, bool)
        log["achieved"] = np.ones((n, 3))
        log["friction_estimate"] = np.full(n, np.nan)
        log["axle_friction_estimate"] = np.full((n, 2), np.nan)
        log["friction_utilisation"] = np.zeros(n)      # the friction estimate's reading (nominal tyres)
        log["tyre_utilisation"] = np.zeros(n)          # the plant's tyres' share of their adhesion
        log["reference_lag"] = np.zeros(n)
        log["plant_mu"] = np.zeros((n, 4))
        for k in range(n):
            t = k * self.ts
            st, out = self.plant.state, self.plant.outputs
            s = self.sensors.sample(st, out)
            # Estimator (same order as estimator_node): predict, gyro, encoders; publish; magnet.
            self.ekf.predict(t, s.gyro_z, s.accel)
            self.ekf.update_gyro(s.gyro_z)
            self.ekf.update_wheels(s.omega, s.delta)
            self.ekf.check_health()
            est = self.ekf.x.copy()
            p6 = self.ekf.P[:6, :6].copy()
            if self.friction is not None:
                fr = self.friction.update(est[3:6], s.omega, s.delta, s.accel, s.gyro_z)
                self.friction_history.append(fr)
                log["friction_estimate"][k] = fr.mu
                log["axle_friction_estimate"][k] = fr.axle_mu
                log["friction_utilisation"][k] = fr.utilisation
            fix = s.magnet
            if fix is not None and self.cfg.magnet_outage and self.cfg.magnet_outage[0] <= t < self.cfg.magnet_outage[1]:
                fix = None
            if fix is not None:
                self.fixes += 1
                if self.cfg.magnet_outlier_every and self.fixes % self.cfg.magnet_outlier_every == 0:
                    fix = fix + np.array([self.cfg.magnet_outlier, 0.0, 0.0])
                    self.outliers += 1
                self.ekf.update_magnet(t, fix)
            truth_pose, truth_twist = st.pose.copy(), st.body_velocity.copy()
            err = np.concatenate([truth_pose, truth_twist]) - est[:6]
            err[2] = math.remainder(err[2], 2 * math.pi)
            log["nees"][k] = float(err @ np.linalg.solve(p6, err))
            log["est_std"][k] = np.sqrt(np.diag(p6))
            use_friction = self.friction is not None and self.cfg.use_friction_estimate
            base_mu = self.cfg.allocation.mu_scale
            if use_friction and k >= 2:          # what the trajectory node has one sample ahead
                self.player.set_friction(base_mu * self.friction_history[k - 2].mu)
            ref = self.player.sample(t)
            if use_friction and k >= 1:          # the newest estimate stamped before the sample
                self.dia.use_friction(base_mu * wheel_friction(self.friction_history[k - 1].axle_mu))
                self.tracking.scale_limits(self.dia.friction)
            if self.cfg.use_estimate:
                pose_e, tw = est[:3], est[3:6]
            else:
                pose_e, tw = truth_pose, truth_twist
            world_vel = np.array([*self.model.world_velocity(pose_e[2], tw[0], tw[1]), tw[2]])
            theta = self.frame.update(ref.pose[2], ref.velocity, ref.acceleration)
            track = self.tracking.command(theta, ref.pose, ref.velocity, ref.acceleration, pose_e, world_vel,
                                          self.dia.loads, ref.acceleration_preview)
            w = self.dia.allocate(ref.pose, ref.velocity, ref.acceleration, track.command, theta,
                                  tw if self.cfg.tracking.closed_loop else None)
            cmd = self.servos.update(w.omega, w.omega_dot, w.kappa, w.alpha, w.fz, w.delta, s.omega, s.delta,
                                     s.delta_rate, self.dia.friction)
            self.plant.step(cmd.drive_torque, cmd.steer_torque)
            log["ref_pose"][k], log["ref_vel"][k] = ref.pose, ref.velocity
            log["truth_pose"][k], log["truth_twist"][k] = truth_pose, truth_twist
            log["est_pose"][k], log["est_twist"][k] = est[:3], est[3:6]
            log["accel_command"][k], log["tracking_error"][k] = track.command, track.error
            log["accel_reference"][k] = track.accel_reference
            log["model_error"][k] = w.model_error
            log["kappa_ref"][k], log["alpha_ref"][k], log["delta_ref"][k] = w.kappa, w.alpha, w.delta
            log["omega_ref"][k] = w.omega
            log["kappa"][k], log["alpha"][k], log["delta"][k] = st.kappa, st.alpha, st.delta
            log["omega"][k] = st.omega
            log["drive_torque"][k], log["steer_torque"][k] = cmd.drive_torque, cmd.steer_torque
            log["solve_us"][k], log["fallback"][k] = w.solve_time_us, w.result.fallback_used
            log["saturated"][k] = track.saturated
            log["achieved"][k] = track.achieved
            log["reference_lag"][k] = ref.lag
            log["plant_mu"][k] = self.plant.mu
            log["tyre_utilisation"][k] = self.model.tyre.utilisation(out.fx, out.fy, out.fz, self.plant.mu)
            if progress is not None and k % max(int(round(1.0 / ts)), 1) == 0:   # each second
                progress(k, n, log)
        return log

