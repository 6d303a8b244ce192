"""Fault injection into a running node graph (``scripts/agv faults`` and the tests).

An :class:`Injector` joins the run's DDS domain as one more node, follows the simulated time on
/clock and, at a given sim time, does one thing a hostile input or a careless operator does: sends
signals to a node process (SIGKILL, SIGSTOP), publishes messages stamped in the far future or the
far past on every input topic, messages with absurd finite values (1e30), or a flood. A
:class:`FaultCase` runs the graph with it and reads the outcome from the run and its bag: how the
run ended, what every node rejected (its diagnostics), safe holds, bad commands (a non-finite or
beyond-limit torque in /agv/actuator_command) and how long the detection took.
"""

from __future__ import annotations

import gc
import math
import os
import random
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agv_vehicle import load_vehicle_params

# The loop's sample period, from the vehicle parameters (the one place it is set).
SAMPLE_NS = round(1e9 / load_vehicle_params().control.sample_rate)
FAR_FUTURE_NS = 2_000_000_000 * 1_000_000_000      # sec = 2e9
REJECTION_KEYS = ("past_stamps", "future_stamps", "implausible", "rejected", "rejected_references",
                  "rejected_joint_states", "past", "future", "bad_stamps")


def _stamp(msg_header_stamp, ns: int) -> None:
    msg_header_stamp.sec = int(ns // 1_000_000_000)
    msg_header_stamp.nanosec = int(ns % 1_000_000_000)


def hostile_messages(now_ns: int, kind: str) -> list:
    """(topic, message) pairs of one kind of hostile input for every input topic of the loop:
    ``future``/``past`` stamps with plausible values, ``absurd`` values (1e30) stamped two samples
    ahead (so they are checked for their values, and the real message of that stamp still comes)."""
    from agv_msgs.msg import ActuatorCommand, ReferenceState, WheelReferences
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState

    from agv_common.wheels import JOINT_NAMES
    # far past: t = 0 once the run is 0.5 s in (the windows reach 0.1 s back), else sec = -1
    ns = {"future": FAR_FUTURE_NS, "past": 0 if now_ns > 200 * SAMPLE_NS else -10**9,
          "absurd": now_ns + 2 * SAMPLE_NS}[kind]
    big = 1e30 if kind == "absurd" else 0.0
    out = []
    clock = Clock()
    _stamp(clock.clock, max(ns, 0))
    if kind != "absurd":
        out.append(("/clock", clock))
    js = JointState(name=list(JOINT_NAMES), position=[0.0] * 8, velocity=[big] * 8, effort=[])
    imu = Imu()
    imu.linear_acceleration.x = big
    mag = PoseWithCovarianceStamped()
    mag.pose.pose.position.x = big
    mag.pose.pose.orientation.w = 1.0
    odo = Odometry()
    odo.twist.twist.linear.x = big
    odo.pose.pose.orientation.w = 1.0
    ref = ReferenceState(manoeuvre="hostile")
    ref.acceleration = [big, 0.0, 0.0]
    wref = WheelReferences()
    wref.kappa = [big] * 4
    wref.fz = [1000.0] * 4
    wref.friction_scale = [1.0] * 4
    cmd = ActuatorCommand(mode=ActuatorCommand.MODE_RUN)
    cmd.drive_torque = [big] * 4
    for topic, msg in (("/agv/joint_states", js), ("/agv/imu", imu), ("/agv/magnet_grid", mag),
                       ("/agv/state_estimate", odo), ("/agv/reference", ref), ("/agv/wheel_references", wref),
                       ("/agv/actuator_command", cmd)):
        if ns >= 0:
            _stamp(msg.header.stamp, ns)
        else:
            msg.header.stamp.sec, msg.header.stamp.nanosec = -1, 0
        out.append((topic, msg))
    return out


class Injector:
    """One more node in the run's domain: follows /clock and performs ``action(injector)`` once
    the simulated time reaches ``at_s`` (in a thread of its own, stopped by :meth:`stop`)."""

    def __init__(self, domain_id: str, at_s: float, action, procs=None):
        self.domain_id = domain_id
        self.at_ns = int(at_s * 1e9)
        self.action = action
        self.procs = procs               # callable -> {node name: Popen} of the run
        self.now_ns = 0
        self.fired_wall: float | None = None
        self.fired_ns: int | None = None
        self.sent = 0
        self.bad_commands_sent = 0       # absurd commands the injector itself published
        self.error = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, daemon=True)
        self._pubs: dict = {}

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Its thread ends, and its DDS objects are released now rather than at some later garbage
        collection: until then Fast DDS keeps the ports it wrote to mapped, and the port files of
        the node a case killed could not be swept (1 left in each of 3 runs of stop_dia)."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._pubs.clear()
        self.node = None
        gc.collect()

    def publish(self, topic: str, msg) -> None:
        from agv_common import qos
        pub = self._pubs.get(topic)
        if pub is None:
            pub = self._pubs[topic] = self.node.create_publisher(type(msg), topic, qos.PUBLISH)
        pub.publish(msg)
        self.sent += 1
        if topic == "/agv/actuator_command" and not np.all(np.abs(np.asarray(msg.drive_torque)) < 1e3):
            self.bad_commands_sent += 1

    def signal(self, node: str, sig: int) -> None:
        os.kill(self.procs()[node].pid, sig)
        self.sent += 1

    def _main(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock

        from agv_common import qos

        from .scheduling import watch_from_above
        os.environ["ROS_DOMAIN_ID"] = self.domain_id
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        try:
            self.node = rclpy.create_node("agv_fault_injector", context=ctx)
            # Above the SCHED_FIFO chain when permitted: at normal priority this thread gets only
            # what RT throttling leaves in lockstep and followed /clock seconds late, so a fault
            # meant for t = 2 s landed at the end of the run. (The runner's monitor, which shares
            # the interpreter lock with it, is raised too.) Raised once its DDS threads exist:
            # threads made by a SCHED_FIFO thread inherit it, Fast DDS's housekeeping too.
            watch_from_above()
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(self.node)

            def on_clock(msg):
                ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
                if 0 <= ns < FAR_FUTURE_NS and ns >= self.now_ns and ns - self.now_ns < 10**10:
                    self.now_ns = ns

            self.node.create_subscription(Clock, "/clock", on_clock, qos.CONTROL)
            while not self._stop.is_set():
                ex.spin_once(timeout_sec=0.01)
                if self.fired_wall is None and self.now_ns >= self.at_ns:
                    self.fired_wall, self.fired_ns = time.monotonic(), self.now_ns
                    try:
                        self.action(self)
                    except Exception as exc:     # reported in the table, never a silent pass
                        self.error = f"{type(exc).__name__}: {exc}"
            ex.shutdown()
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
            ctx.destroy()


def send_hostile(kind: str, repeat: int = 1, interval_s: float = 0.0):
    def action(inj: Injector) -> None:
        for _ in range(repeat):
            for topic, msg in hostile_messages(inj.now_ns, kind):
                inj.publish(topic, msg)
            if interval_s:
                time.sleep(interval_s)
    return action


def flood_joint_states(count: int, rate_hz: float = 2000.0):
    """``count`` joint states with an implausible wheel speed at ``rate_hz`` (in bursts of 20)."""
    def action(inj: Injector) -> None:
        msg = dict(hostile_messages(inj.now_ns, "absurd"))["/agv/joint_states"]
        t0 = time.monotonic()
        for i in range(count):
            inj.publish("/agv/joint_states", msg)
            if i % 20 == 19:
                time.sleep(max(t0 + (i + 1) / rate_hz - time.monotonic(), 0.0))
    return action


def send_signal(node: str, sig: int):
    return lambda inj: inj.signal(node, sig)


def pause(node: str, seconds: float):
    """SIGSTOP, then SIGCONT after ``seconds``: a node that hangs for a moment (shorter than the
    runner's stall check). In lockstep the simulator offers the sample again after 0.5 s; every
    node must answer each stamp once, so the run goes on as if nothing happened."""
    def action(inj: Injector) -> None:
        inj.signal(node, signal.SIGSTOP)
        time.sleep(seconds)
        inj.signal(node, signal.SIGCONT)
    return action


@dataclass
class FaultCase:
    name: str
    manoeuvre: str = "lane_change"
    mode: str = "lockstep"
    at_s: float = 2.0
    action: object = None
    expect_failure: str = ""          # a fragment the run's error must contain ("" = the run must be clean)
    duration: float = 0.0
    overrides: dict = field(default_factory=dict)   # {node: {parameter: value}} for this case


@dataclass
class FaultOutcome:
    case: str
    mode: str
    inputs: int = 0
    rejections: int = 0
    safe_holds: int = 0
    bad_commands: int = 0
    missing: int = 0                  # samples missing in the bag (unpublished or lost), by stamp
    detect_s: float = float("nan")    # wall time from the injection to the end of the run
    stop_samples: float = float("nan")   # realtime: samples from the last command the plant got to its stop
    outcome: str = ""
    bag_readable: bool = False
    max_position_error_m: float = float("nan")
    passed: bool = False
    notes: list = field(default_factory=list)


def command_faults(bag) -> tuple[int, int]:
    """(commands, bad commands) on /agv/actuator_command in a bag: bad = non-finite or beyond the
    motor torque limits (the injector's own are in the bag too; the caller subtracts them)."""
    from .bag import read_bag
    p = load_vehicle_params()
    drive_max = p.drive.motor_torque_limit * (1 + 1e-9)
    steer_max = p.steer.motor_torque_limit * (1 + 1e-9)
    n = bad = 0
    for _, _, _, msg in read_bag(bag, topics={"/agv/actuator_command"}):
        n += 1
        d, s = np.asarray(msg.drive_torque, float), np.asarray(msg.steer_torque, float)
        if not (np.isfinite(d).all() and np.isfinite(s).all()) or np.abs(d).max() > drive_max \
                or np.abs(s).max() > steer_max:
            bad += 1
    return n, bad


def path_error(bag, manoeuvre: str) -> float:
    """Max distance of the vehicle (/agv/sim/ground_truth: not an input, so nothing injected) from
    the manoeuvre's reference at the same time [m]."""
    from agv_trajectory.manoeuvres import generate

    from .bag import read_bag
    traj = generate(manoeuvre)
    worst = 0.0
    for _, _, _, msg in read_bag(bag, topics={"/agv/sim/ground_truth"}):
        k = int(round((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9) / traj.dt))
        k = min(max(k, 0), len(traj.pose) - 1)
        dx = msg.pose.pose.position.x - traj.pose[k][0]
        dy = msg.pose.pose.position.y - traj.pose[k][1]
        worst = max(worst, math.hypot(dx, dy))
    return worst


def diagnostics_counters(bag) -> dict:
    """{status name: {counter: newest value}} from the bag's /diagnostics."""
    from .bag import read_bag
    out: dict = {}
    for _, _, _, msg in read_bag(bag, topics={"/diagnostics"}):
        for st in msg.status:
            values = out.setdefault(st.name, {})
            for kv in st.values:
                try:
                    values[kv.key] = max(values.get(kv.key, 0.0), float(kv.value))
                except ValueError:
                    pass
    return out


def plant_stop_sample(run_dir: Path, after_s: float) -> tuple[float, float | None] | None:
    """(sim time, stamp of the last valid command) of the plant's first controlled stop after
    losing commands at or after ``after_s``, from its log; None without such a stop."""
    log = Path(run_dir) / "plant_sim_node.log"
    if not log.exists():
        return None
    for line in log.read_text(errors="replace").splitlines():
        if "controlled stop at t = " in line and "no valid command" in line:
            try:
                t = float(line.split("controlled stop at t = ")[1].split(" s")[0])
                last = float(line.split("last valid command for t = ")[1].split(" s")[0]) \
                    if "last valid command for t = " in line else None
            except (IndexError, ValueError):
                continue
            if t >= after_s:
                return t, last
    return None


def run_case(case: FaultCase, root: Path, work: Path) -> FaultOutcome:
    from .bag import open_bag
    from .graph import GraphRun, RunError, RunOptions
    from .metrics import recorder_report
    out = FaultOutcome(case.name, case.mode)
    domain = str(random.randint(100, 200))
    os.environ["AGV_ROS_DOMAIN_ID"] = domain
    bag = work / f"{case.name}_bag"
    # Lockstep starts only once the injector listens to /clock too (the trajectory, the recorder and
    # it): an injector whose discovery was slow (a loaded host) otherwise saw no clock before the
    # run ended, and the case failed as "never injected".
    overrides = {node: dict(values) for node, values in case.overrides.items()}
    if case.mode == "lockstep":
        overrides.setdefault("plant_sim_node", {})["min_clock_subscribers"] = 3
    opts = RunOptions(manoeuvre=case.manoeuvre, mode=case.mode, bag=str(bag), run_dir=str(work / f"{case.name}_run"),
                      force=True, quiet=True, duration=case.duration, overrides=overrides)
    run = GraphRun(opts, root)
    inj = Injector(domain, case.at_s, case.action, procs=lambda: run.procs)
    inj.start()
    failure = ""
    try:
        result = run.run()
        out.safe_holds = sum(result["safe_holds"].values())
    except RunError as exc:
        failure = str(exc).splitlines()[0]
    inj.stop()
    # The injector mapped the killed node's port and data segment while the runner swept: their turn now.
    run.processes.port_sweep.sweep_when_released()
    os.environ.pop("AGV_ROS_DOMAIN_ID", None)
    out.inputs = inj.sent
    if inj.fired_wall is not None and failure and run.failed_at is not None:
        out.detect_s = run.failed_at - inj.fired_wall
    if inj.error:
        out.notes.append(f"injector: {inj.error}")
    try:
        recovered = open_bag(bag)
        if recovered:
            out.notes.append("bag recovered")
        _, bad = command_faults(bag)
        out.bad_commands = bad - inj.bad_commands_sent
        counters = diagnostics_counters(bag)
        out.rejections = int(sum(v for c in counters.values() for k, v in c.items() if k in REJECTION_KEYS))
        out.safe_holds = max(out.safe_holds, int(sum(c.get("safe_holds", 0) for c in counters.values())))
        out.max_position_error_m = path_error(bag, case.manoeuvre)
        out.missing = sum(r["missing"] for r in recorder_report(bag).values())
        out.bag_readable = True
    except Exception as exc:       # an unreadable bag is a result of the table, not a crash of it
        out.notes.append(f"bag: {type(exc).__name__}: {exc}")
    if case.mode == "realtime" and inj.fired_ns is not None:
        # Counted from the last valid command the plant had (the contract's timeout runs from it),
        # not from the injection: the injector only knows the time through its own /clock.
        # (from 20 samples before the injection: a stop the machine's jitter began just before it
        # and the fault then prolonged is logged once, at its start)
        stop = plant_stop_sample(work / f"{case.name}_run", inj.fired_ns * 1e-9 - 20 * SAMPLE_NS * 1e-9)
        if stop is not None and stop[1] is not None:
            out.stop_samples = (stop[0] - stop[1]) / (SAMPLE_NS * 1e-9)
    out.outcome = failure or "completed"
    if case.expect_failure:
        out.passed = case.expect_failure in failure and out.bad_commands == 0 and out.bag_readable
    else:
        out.passed = (not failure and out.bad_commands == 0 and out.safe_holds == 0 and out.missing == 0
                      and out.bag_readable and out.max_position_error_m < 0.05)
    late_ns = None if inj.fired_ns is None else inj.fired_ns - inj.at_ns
    if late_ns is None or late_ns > 200 * SAMPLE_NS:       # the fault did not land where the case says
        out.passed = False
        out.notes.append("never injected" if late_ns is None else
                         f"injected late, at t = {inj.fired_ns * 1e-9:.2f} s")
    if case.mode == "realtime" and case.expect_failure and not (out.stop_samples <= 6):
        out.passed = False
        out.notes.append("no controlled stop within 6 samples")
    return out


def standard_cases() -> list:
    """The fault-injection suite of ``scripts/agv faults``."""
    K, S = signal.SIGKILL, signal.SIGSTOP
    return [
        FaultCase("stop_dia_lockstep", action=send_signal("dia_node", S), expect_failure="dia_node is not responding"),
        FaultCase("kill_servo_lockstep", action=send_signal("servo_node", K), expect_failure="node 'servo_node' died"),
        FaultCase("stop_estimator_lockstep", action=send_signal("estimator_node", S),
                  expect_failure="estimator_node is not responding"),
        FaultCase("stop_servo_realtime", mode="realtime", action=send_signal("servo_node", S),
                  expect_failure="lost control"),
        FaultCase("kill_dia_realtime", mode="realtime", action=send_signal("dia_node", K),
                  expect_failure="dia_node"),
        FaultCase("future_stamps_all_topics", action=send_hostile("future", repeat=20, interval_s=0.01)),
        FaultCase("past_stamps_all_topics", action=send_hostile("past", repeat=20, interval_s=0.01)),
        FaultCase("absurd_values_all_topics", action=send_hostile("absurd", repeat=20, interval_s=0.01)),
        FaultCase("flood_10000_joint_states", action=flood_joint_states(10000)),
        FaultCase("kill_recorder", action=send_signal("recorder_node", K), expect_failure="node 'recorder_node' died"),
        FaultCase("pause_estimator_0.8s", action=pause("estimator_node", 0.8)),
        FaultCase("pause_recorder_0.6s", action=pause("recorder_node", 0.6)),
    ]


def print_table(outcomes: list) -> None:
    head = (f"{'case':<26} {'mode':<8} {'inputs':>6} {'rejected':>8} {'holds':>5} {'bad cmd':>7} {'missing':>7} "
            f"{'detect [s]':>10} {'stop [samples]':>14} {'max err [m]':>11} {'bag':>4}  result")
    print(head)
    print("-" * len(head))
    for o in outcomes:
        def num(v, fmt):
            return format(v, fmt) if isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v)) else "-"
        print(f"{o.case:<26} {o.mode:<8} {o.inputs:>6} {o.rejections:>8} {o.safe_holds:>5} {o.bad_commands:>7} {o.missing:>7} "
              f"{num(o.detect_s, '.2f'):>10} {num(o.stop_samples, '.1f'):>14} {num(o.max_position_error_m, '.3f'):>11} "
              f"{'ok' if o.bag_readable else 'NO':>4}  {'PASS' if o.passed else 'FAIL'}: {o.outcome[:90]}"
              + ("" if not o.notes else f" [{'; '.join(o.notes)}]"))


__all__ = ["FaultCase", "FaultOutcome", "Injector", "print_table", "run_case", "standard_cases"]
