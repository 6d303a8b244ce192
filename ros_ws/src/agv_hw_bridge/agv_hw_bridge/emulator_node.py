"""vehicle_emulator: the ATS/AGV on its CAN buses for tests and for users without a vehicle (rclpy
shell over agv_hw_bridge.emulator: the parameters, the fault schedule, and, for tests only, the
simulator's ground-truth topics so the same bag checks work with and without the bridge).

Faults are scheduled with ``inject``: "FAULT[:ARG]@T" at the vehicle's sample time T, e.g.
"drive_fault:drive_2R@3.0", "heartbeat_loss:steer_1L@2.0", "frame_loss:0.01@0.0",
"bus_off:0.2@4.0" (optionally ":BUS" after the seconds), "bit_errors:0.05@1.0" (optionally ":BUS"),
"sensor_freeze:imu@1.0".
"""

from __future__ import annotations

from dataclasses import replace

from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: F401  (message types load with rclpy)
from nav_msgs.msg import Odometry

from agv_common import qos, topics, wire
from agv_common.node import Diagnostics, ParamSpec, declare_params, run_node
from agv_common.quick_log import QuickLoggingNode
from agv_msgs.msg import PlantState as PlantStateMsg
from agv_plant_sim.node import PARAMS as SIM_PARAMS
from agv_plant_sim.plant import floor_patches_from
from agv_plant_sim.sensors import sensor_settings_from
from agv_vehicle import load_vehicle_params

from .buses import INTERFACES, channels_from, open_buses
from .can_config import load_can_config
from .emulator import EmulatorSettings, VehicleEmulator
from .fault_schedule import parse_faults
from .ros_logging import route_to_ros, unroute

_SHARED = ("vehicle_params_file", "mu_scale", "floor_patches", "integration_step", "initial_pose", "initial_velocity", "sensor_noise", "seed",
           "wheel_speed_noise", "steer_angle_noise", "steer_rate_noise", "gyro_noise", "gyro_bias", "accel_noise",
           "accel_bias", "magnet_rate", "magnet_noise", "magnet_yaw_noise")
# The simulator's own parameter specs, read-only here: the emulator has no live parameters.
PARAMS = tuple(replace(s, live=False) for s in SIM_PARAMS if s.name in _SHARED) + (
    ParamSpec("can_interface", "udp_multicast", "python-can interface", choices=INTERFACES),
    ParamSpec("can_channels", [""], "BUS=CHANNEL per bus ([''] = the CAN configuration's channels)"),
    ParamSpec("bridge_params_file", "", "the vehicle's CAN configuration ('' = agv_hw_bridge's ats_agv_can.yaml)"),
    ParamSpec("quick_stop_deceleration", 5.0, "the drives' own quick-stop ramp", "m/s^2", 0.1, 10.0),
    ParamSpec("free_run_after", 0.0, "realtime: no SYNC for this long and the vehicle moves on by the wall clock, "
              "braked by its drives once they stop (0: it steps on SYNC only, as lockstep needs)", "s", 0.0, 1.0),
    ParamSpec("inject", [""], "faults to inject: FAULT[:ARG]@T (see the module doc)"),
    ParamSpec("publish_ground_truth", False, "tests only: publish /agv/sim/ground_truth and /agv/sim/plant_state"),
    ParamSpec("wheels_off_ground", False, "the vehicle on stands (no wheel load: the wheels turn freely, the body "
              "stays put), as for a first power-up and its sign check"),
)


class VehicleEmulatorNode(QuickLoggingNode):
    def __init__(self, **kwargs):
        super().__init__("vehicle_emulator", **kwargs)
        p = declare_params(self, PARAMS)
        self.log_routes = route_to_ros(self.get_logger())
        vehicle = load_vehicle_params(p["vehicle_params_file"] or None)
        cfg = load_can_config(p["bridge_params_file"] or None, vehicle)
        cfg = cfg.with_channels(channels_from(p["can_channels"], cfg))
        self.faults = parse_faults(p["inject"], (d.name for d in cfg.drives), cfg.buses)
        sensors = sensor_settings_from(p)
        settings = EmulatorSettings(integration_step=p["integration_step"], mu_scale=tuple(p["mu_scale"]),
                                    floor_patches=floor_patches_from(p["floor_patches"]),
                                    initial_pose=tuple(p["initial_pose"]), initial_velocity=tuple(p["initial_velocity"]),
                                    quick_stop_deceleration=p["quick_stop_deceleration"], seed=p["seed"],
                                    free_run_after=p["free_run_after"], wheels_off_ground=p["wheels_off_ground"])
        self.emulator = VehicleEmulator(vehicle, cfg, open_buses(cfg, p["can_interface"]), settings, sensors)
        self.dt_ns = int(round(vehicle.control.sample_time * 1e9))
        self.loop_qos = qos.for_rate(vehicle.control.sample_rate)
        self.diag = Diagnostics(self, "agv_vehicle_emulator")
        self.truth = None
        if p["publish_ground_truth"]:
            self.truth = (wire.WirePublisher(self, Odometry, topics.GROUND_TRUTH, self.loop_qos.publish),
                          wire.WirePublisher(self, PlantStateMsg, topics.PLANT_STATE, self.loop_qos.publish),
                          wire.OdometryEncoder(topics.WORLD_FRAME, topics.BODY_FRAME))
        self.emulator.on_sample = self.on_sample
        self.emulator.on_answered = self.on_answered
        self.receive_errors_said = 0
        self.emulator.start()
        self.create_timer(0.25, self.on_timer)
        self.get_logger().info(f"vehicle emulator on {p['can_interface']} "
                               + ", ".join(f"{b.name}={b.channel}" for b in cfg.buses.values())
                               + (f"; faults {p['inject']}" if self.faults else ""))

    def on_sample(self, emulator: VehicleEmulator) -> None:
        """After each step, before its answers (the emulator's receive thread): the fault schedule."""
        t_ns = (emulator.samples - 1) * self.dt_ns
        while self.faults and self.faults[0].at * 1e9 <= t_ns + 1:
            due = self.faults.pop(0)
            self.get_logger().warn(f"t = {t_ns * 1e-9:.4f} s: injecting {emulator.inject(due.fault, due.arg)}")

    def on_answered(self, emulator: VehicleEmulator) -> None:
        """After each step's answers are on the bus: the ground truth (tests), off the bridge's
        critical path (two messages cost some 100 us, which the drives' answers need not wait for)."""
        t_ns = (emulator.samples - 1) * self.dt_ns
        if self.truth is not None:
            truth, state_pub, enc = self.truth
            st, out = emulator.plant.state, emulator.plant.outputs
            truth.publish_bytes(enc.encode(t_ns, st.pose, st.body_velocity))
            state_pub.send(t_ns, kappa=st.kappa, alpha=st.alpha, fx=out.fx, fy=out.fy, fz=out.fz, omega=st.omega,
                           delta=st.delta, drive_torque=st.drive_torque, steer_torque=st.steer_torque,
                           body_velocity=st.body_velocity, body_acceleration=out.body_acceleration,
                           mu_scale=emulator.plant.mu)

    def on_timer(self) -> None:
        e = self.emulator
        states = {d.cfg.name: d.state.value for d in e.drives}
        last = [d.last_torque_sample for d in e.drives if d.last_torque_sample is not None]
        values = dict(sim_time=max(e.samples - 1, 0) * self.dt_ns * 1e-9, samples=e.samples,
                      frames_lost=e.frames_lost, faults_pending=len(self.faults),
                      last_torque_t=max(last) * self.dt_ns * 1e-9 if last else -1.0,
                      receive_errors=e.receive_errors, bad_rpdos=sum(d.bad_rpdos for d in e.drives),
                      steps_ahead_kept=e.steps_ahead_kept, steps_ahead_dropped=e.steps_ahead_dropped,
                      slots_without_sync=e.free_run_slots)
        faulted = [n for n, s in states.items() if s == "FAULT"]
        if e.receive_errors > self.receive_errors_said:
            self.receive_errors_said = e.receive_errors
            self.diag.error(f"{e.receive_errors} frames could not be read from the buses", **values)
        elif faulted:
            self.diag.warn(f"drives in FAULT: {', '.join(faulted)}", **values)
        else:
            self.diag.ok("running", **values)
        self.diag.publish()

    def destroy_node(self):
        try:
            self.emulator.stop()
        finally:
            unroute(self.log_routes)
        return super().destroy_node()


def main(args=None):
    return run_node(VehicleEmulatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
