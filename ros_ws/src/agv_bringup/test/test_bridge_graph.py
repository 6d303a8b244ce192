"""The node graph with the hardware bridge in the simulator's place, the vehicle emulator behind it
on a udp_multicast CAN bus pair: the same physics gives the same path as the simulator, and a drive
fault injected on the vehicle ends in a latched stop that the run reports, with the vehicle at rest
and no torque on the bus after it."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from agv_bringup.bag import read_bag
from agv_bringup.processes import LEFT_BY_ITSELF
from agv_bringup.graph import GraphRun, RunOptions

ROOT = Path(__file__).resolve().parents[4]


def truth(bag) -> dict:
    out = {}
    for _, _, _, msg in read_bag(bag, topics={"/agv/sim/ground_truth"}):
        t = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        out[t] = (msg.pose.pose.position.x, msg.pose.pose.position.y,
                  math.hypot(msg.twist.twist.linear.x, msg.twist.twist.linear.y))
    return out


def speed_at(speeds: dict, t_s: float) -> float:
    """The ground-truth speed of the first sample at or after ``t_s``: a sample whose drive answers
    did not come in time (the bridge papers them, the emulator publishes no truth for it) has none,
    as at t = 0.0025 s in one fresh-clone run of the whole suite."""
    return next(v[2] for t, v in sorted(speeds.items()) if t >= t_s * 1e9 - 1e3)


def last_torque_t(bag) -> float | None:
    """The sample time of the last RPDO with a non-zero target torque the emulator took (its
    diagnostics; not in its first heartbeats): what reached the drives, not what the bridge logged."""
    last = None
    for _, _, _, msg in read_bag(bag, topics={"/diagnostics"}):
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name == "agv_vehicle_emulator" and "last_torque_t" in values:
                last = float(values["last_torque_t"])
    return last


def run(tmp, name, **kw):
    opts = RunOptions(manoeuvre="lane_change", bag=str(tmp / f"{name}_bag"), run_dir=str(tmp / f"{name}_run"),
                      quiet=True, **kw)
    return GraphRun(opts, ROOT).run()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bridge")
    return {"sim": run(tmp, "sim", duration=3.0), "bridge": run(tmp, "bridge", duration=3.0, plant="bridge"),
            "fault": run(tmp, "fault", duration=3.5, plant="bridge", inject=("drive_fault:drive_2R@1.0",))}


def test_the_bridge_and_the_simulator_drive_the_same_path(runs):
    sim, bridge = truth(runs["sim"]["bag"]), truth(runs["bridge"]["bag"])
    common = sorted(set(sim) & set(bridge))
    assert len(common) >= 1200, (len(sim), len(bridge), sorted(set(range(0, 3_000_000_001, 2_500_000)) - set(common))[:20],
                                 runs["sim"]["recorder_behind"], runs["bridge"]["recorder_behind"])
    gap = max(math.hypot(sim[t][0] - bridge[t][0], sim[t][1] - bridge[t][1]) for t in common)
    assert gap < 0.005                     # the same physics and sensors; the bus only quantises
    assert runs["bridge"]["latched_stop"] is None and not runs["bridge"]["safe_holds"]
    assert set(runs["bridge"]["exit_codes"]) >= {"hw_bridge_node", "vehicle_emulator"}
    assert all(c in LEFT_BY_ITSELF for c in runs["bridge"]["exit_codes"].values()), runs["bridge"]["exit_codes"]


def test_a_drive_fault_latches_a_stop_the_run_reports_and_the_vehicle_comes_to_rest(runs):
    result = runs["fault"]
    assert result["latched_stop"] and "drive_2R" in result["latched_stop"], result
    assert "detected at t = 1.0000 s" in result["latched_stop"], result["latched_stop"]
    speeds = truth(result["bag"])
    at = lambda s: speed_at(speeds, s)                                 # noqa: E731
    assert at(0.99) > 5.0, at(0.99)                                  # 22 km/h when the drive fails
    assert at(3.0) < 0.05, at(3.0)                                   # at rest within 2 s of the fault
    # What reached the drives: the emulator's last RPDO with a non-zero target torque answered a
    # sample before the one the fault was detected in.
    last = last_torque_t(result["bag"])
    assert last is not None and 0.9 < last < 1.0, last


@pytest.mark.parametrize("fault, cause, within", [
    ("drive_disabled", "dropped out of OPERATION ENABLED without an EMCY", 4),   # its next statusword
    ("drive_reboot", "booted again (its boot-up frame), not OPERATIONAL", 0),   # its boot-up frame
])
def test_a_drive_that_stops_driving_without_an_emcy_latches_a_stop(tmp_path, fault, cause, within):
    """Safe torque off (its enable input opens: SWITCH ON DISABLED, no EMCY), or a reboot (boot-up
    frame, PRE-OPERATIONAL: no PDOs), of steer_1R at t = 1.0 s of a lockstep lane change: the bridge
    latches within ``within`` samples and the run names it first, and no torque target reaches the
    bus after it. With safe torque off the run completes and the vehicle is at rest 2 s on. The
    rebooted drive sends no joint angles, so the bridge withholds the joint states, the estimate
    goes stale and the DIA holds; the run ends at its end or, on a slow machine, by the runner (exit
    1) once the DIA has held for 1.5 s; the drives stay in their latched quick stop."""
    from agv_bringup.graph import RunError
    opts = RunOptions(manoeuvre="lane_change", bag=str(tmp_path / "bag"), run_dir=str(tmp_path / "run"), quiet=True,
                      duration=3.5, plant="bridge", inject=(f"{fault}:steer_1R@1.0",))
    try:
        result = GraphRun(opts, ROOT).run()
        latched, ended = result["latched_stop"], "completed"
    except RunError as exc:
        latched, ended = str(exc), "failed"
    assert latched and latched.startswith(f"latched stop: steer_1R: {cause}"), latched   # the vehicle's first
    at_s = float(latched.split("detected at t = ", 1)[1].split(" s")[0])
    assert 1.0 <= at_s <= 1.0 + within * 0.0025 + 1e-9, at_s
    last = last_torque_t(tmp_path / "bag")
    assert last is not None and 0.99 < last < at_s, (last, at_s)
    speeds = truth(tmp_path / "bag")
    assert speed_at(speeds, 0.99) > 5.0
    if fault == "drive_disabled":
        assert ended == "completed" and speed_at(speeds, 3.0) < 0.05
    else:
        # completed, or failed by the runner once the DIA has held for 1.5 s of wall time: which
        # comes first depends on how fast this machine runs lockstep
        assert ended == "completed" or "dia_node has been in its safe hold" in latched, latched


def test_a_deviation_stop_reaches_the_drives_as_a_quick_stop(tmp_path):
    """The DIA's path-deviation stop with the bridge in the simulator's place: the servos' MODE_HOLD
    becomes a CiA 402 quick stop on the bus. The lane change starts at 6.1 m/s, and a yaw limit of
    0.03 deg trips on its first samples (the estimate starts about 0.1 deg off). The last RPDO with
    a non-zero target torque answered the sample before the latch, and the vehicle is at rest
    within its stop (at the drives' quick-stop ramp of 3 m/s^2)."""
    result = run(tmp_path, "deviation", duration=4.0, plant="bridge",
                 overrides={"dia_node": {"deviation_stop_position": 0.0, "deviation_stop_yaw": math.radians(0.03),
                                         "deviation_stop_persistence": 0.0}})
    latched = result["latched_stop"]
    assert latched and latched.startswith("dia_node: latched stop: tracking deviation: yaw"), latched
    at_s = float(latched.rsplit("detected at t = ", 1)[1].split(" s")[0])
    speeds = truth(result["bag"])
    speed = speed_at(speeds, at_s)
    assert speed > 1.0, (at_s, speed)                                # at speed, not at the start
    last = last_torque_t(result["bag"])
    assert last is not None and at_s - 0.0025 - 1e-9 <= last < at_s, (last, at_s)
    rest = at_s + speed / 3.0 + 0.5                                   # the drives' quick-stop ramp, 3 m/s^2
    if rest < 4.0:
        assert max(v[2] for t, v in speeds.items() if t >= rest * 1e9) < 0.05


def _no_emulator_run(tmp_path, **kw):
    """``scripts/agv run --plant bridge --no-emulator`` (a real vehicle) as the runner does it; the
    RunError it ends with (None: it did not fail), and how long it took."""
    import time

    from agv_bringup.graph import RunError
    opts = RunOptions(manoeuvre="lane_change", plant="bridge", emulator=False, record=False, force=True,
                      run_dir=str(tmp_path / "run"), quiet=True,
                      overrides={"hw_bridge_node": {"bring_up_timeout": 1.0}}, **kw)
    run = GraphRun(opts, ROOT)
    t0 = time.monotonic()
    try:
        run.run()
    except RunError as exc:
        return str(exc), time.monotonic() - t0, run
    return None, time.monotonic() - t0, run


def test_a_real_vehicle_run_with_no_vehicle_on_the_bus_fails_naming_the_first_drive(tmp_path):
    """--no-emulator on a bus nobody answers on (a vehicle switched off, the wrong channel): the
    bridge asks for the bring-up timeout, then the run fails with the drive that did not answer and
    why, and every process of the run has left (none killed)."""
    from agv_hw_bridge.buses import free_bus_ports
    port = free_bus_ports(2)
    error, took, run = _no_emulator_run(tmp_path, can_channels=(f"traction=239.74.163.2:{port}",
                                                                f"steer=239.74.163.2:{port + 1}"))
    assert error is not None, "the run did not fail"
    assert "hw_bridge_node" in error and "drive_1L" in error and "does not answer SDO" in error, error
    assert took < 60.0, took
    assert all(c is not None for c in run.processes.exit_codes.values()), run.processes.exit_codes
    assert run.processes.exit_codes.get("hw_bridge_node") not in (None, 0), run.processes.exit_codes
    # canopen's own line for each SDO it gave up on (two a second) comes through the node's
    # logger at most once per 5 s (agv_hw_bridge.ros_logging)
    log = run.processes.logs["hw_bridge_node"].read_text()
    assert 1 <= log.count("Transfer aborted by client") <= 1, log
    assert "[hw_bridge_node]: canopen.sdo.client: Transfer aborted" in log, log


def test_a_real_vehicle_run_whose_can_bus_cannot_be_opened_is_refused_before_any_node_starts(tmp_path):
    """--no-emulator --can-interface socketcan with the configuration's channels (can0, can1): on
    a machine without them (no SocketCAN in its kernel, as here, or no such interface) the run is
    refused before a process starts, saying which and what to do, not with python-can's "[Errno 97]
    Address family not supported by protocol" from a node that died; so is an emulated run on
    socketcan, whose buses are the configuration's interfaces, never a multicast group."""
    if Path("/sys/class/net/can0").exists():
        pytest.skip("this machine has a can0: a real bus, which the test must not drive")
    from agv_bringup.graph import RunError
    from agv_hw_bridge.buses import socketcan_problem
    expected = socketcan_problem(["can0"])
    assert expected and ("kernel has no SocketCAN" in expected or "no network interface 'can0'" in expected)
    for emulator in (False, True):
        with pytest.raises(RunError) as refused:
            GraphRun(RunOptions(manoeuvre="lane_change", plant="bridge", emulator=emulator, record=False,
                                run_dir=str(tmp_path / f"run{emulator}"), quiet=True, can_interface="socketcan"), ROOT)
        assert str(refused.value) == f"--can-interface socketcan: {expected}", refused.value
    with pytest.raises(RunError, match="no network interface 'vcan7'|kernel has no SocketCAN"):
        GraphRun(RunOptions(manoeuvre="lane_change", plant="bridge", emulator=False, record=False, quiet=True,
                            run_dir=str(tmp_path / "run"), can_interface="socketcan",
                            can_channels=("traction=vcan7",)), ROOT)
    started = [log for name in ("runFalse", "runTrue", "run") for log in (tmp_path / name).glob("*.log")]
    assert not started, started


STOP_BRIDGE_AT_S = 1.0
REALTIME_ATTEMPTS = 2      # runs a realtime case may take to reach its stop with a clean bridge


def bridge_errors_before(log: str, t_s: float) -> list:
    """The bridge's ERROR lines about a sample before sim time ``t_s`` (a latched stop, a stale
    command's quick stop, a withheld joint state): the run was no longer clean when its bridge was
    stopped, so what follows is not only the stop's doing."""
    out = []
    for line in log.splitlines():
        if not line.startswith("[ERROR]"):
            continue
        found = re.search(r"\bt = (\d+\.\d+) s", line)
        if found and float(found.group(1)) < t_s:
            out.append(line)
    return out


def stop_the_bridge_in_a_run(tmp_path, mode: str):
    """(the run, its RunError, the injector) of a lane change whose hw_bridge_node gets SIGSTOP at
    STOP_BRIDGE_AT_S."""
    import os
    import random
    import signal as sig

    from agv_bringup.faults import Injector, send_signal
    from agv_bringup.graph import RunError
    from agv_hw_bridge.can_config import write_changed_config
    domain = str(random.randint(100, 200))
    os.environ["AGV_ROS_DOMAIN_ID"] = domain
    slower_drive_heartbeats = "" if mode == "lockstep" else write_changed_config(
        tmp_path / "drive_heartbeats_50ms.yaml", lambda cfg: cfg.update(heartbeat_period=0.05))
    opts = RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path / "run"), quiet=True, force=True,
                      duration=3.0, plant="bridge", mode=mode, bridge_params=slower_drive_heartbeats)
    run = GraphRun(opts, ROOT)
    inj = Injector(domain, STOP_BRIDGE_AT_S, send_signal("hw_bridge_node", sig.SIGSTOP), procs=lambda: run.procs)
    inj.start()
    try:
        with pytest.raises(RunError) as failed:
            run.run()
    finally:
        inj.stop()
        os.environ.pop("AGV_ROS_DOMAIN_ID", None)
    return run, failed.value, inj


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_stopped_bridge_process_leaves_the_drives_stopping_by_themselves(tmp_path, mode):
    """SIGSTOP to hw_bridge_node at t = 1.0 s of a lane change at speed: no SYNC, RPDO or
    heartbeat of the bridge's comes any more. Every emulated drive's consumer of the bridge's
    heartbeat times out and it quick-stops by itself (EMCY 0x8130) instead of holding its last
    torque; the runner then names the bridge as not responding. In realtime the vehicle does not
    wait for the bridge: it moves on by the wall clock, braked by those drives (the physics of it
    is test_bridge_on_the_bus's); in lockstep it waits where it is.

    In realtime the drives' own heartbeats come every 50 ms here (not every 10 ms): what is tested
    is the drives' watch of the bridge, and on a slow host an emulator held off its CPU for 13
    samples latched "heartbeat lost" at t = 0.235 s, before the bridge was stopped (2026-12-16).
    A realtime run is also taken again, up to REALTIME_ATTEMPTS runs, when its bridge had already
    quick-stopped or latched before the stop: in a fresh clone's suite a steer drive's answer that
    came late at t = 0.04 s withheld a joint state, a stale command quick-stopped the vehicle at
    speed, and the runner ended that run on the servos' safe hold before the bridge was stopped.
    A 60 ms SIGSTOP of the emulator at t = 0.03 s reproduces it, and on a host too slow for the
    bridge in realtime (2026-12-25: 5 ms a sample even in the lead-in) every run does. A run whose
    bridge was clean until the stop is judged whole; when none was, the drives' part is judged and
    the rest skipped, saying why."""
    attempts = 1 if mode == "lockstep" else REALTIME_ATTEMPTS
    spoiled = []
    for attempt in range(attempts):
        work = tmp_path / f"attempt{attempt}"
        work.mkdir()
        run, error, inj = stop_the_bridge_in_a_run(work, mode)
        before = bridge_errors_before(run.processes.logs["hw_bridge_node"].read_text(), STOP_BRIDGE_AT_S)
        if not before or mode == "lockstep":
            break
        spoiled.append(f"attempt {attempt + 1}: {before[0][:300]}")
        print(f"realtime run not clean before the bridge was stopped: {spoiled[-1]}")
    else:
        # The host cannot run the graph in realtime (a capability, as real-time scheduling is):
        # the drives' own watch is still judged when the bridge was stopped at all, and the rest
        # is skipped, saying why.
        if inj.fired_wall is not None:
            assert_the_drives_stopped_by_themselves(run, mode)
        pytest.skip(f"no realtime run of {attempts} kept its bridge clean until t = {STOP_BRIDGE_AT_S} s, so the "
                    f"runner's naming of the stopped bridge is not judged (the host too slow for realtime): {spoiled}")
    assert inj.fired_wall is not None and not inj.error, (inj.error, str(error))
    assert "hw_bridge_node is not responding" in str(error), str(error)
    assert_the_drives_stopped_by_themselves(run, mode)


def assert_the_drives_stopped_by_themselves(run, mode: str) -> None:
    log = run.processes.logs["vehicle_emulator"].read_text()
    stopped = [line for line in log.splitlines() if "quick stop by themselves" in line]
    assert stopped, log[-2000:]
    named = {name for line in stopped for name in
             ("drive_1L", "drive_1R", "drive_2L", "drive_2R", "steer_1L", "steer_1R", "steer_2L", "steer_2R")
             if name in line}
    assert len(named) == 8, stopped
    moved_on = [line for line in log.splitlines() if "moves on by the wall clock" in line]
    assert bool(moved_on) == (mode == "realtime"), log[-2000:]


def test_the_bridge_in_the_chains_process_drives_a_realtime_run(tmp_path):
    """--layout bridge_chain (the default of a realtime bridge run): the hardware bridge, the
    estimator, the DIA and the servos in one process, the joint states handed to the chain and its
    command back to the bridge by a direct call. The command comes back inside the publication of
    the joint states, so the bridge says a sample is waiting before it publishes (the timeline
    never has a command before its sample went out). No process of the bridge's own."""
    from agv_common.latency import load_timeline
    result = run(tmp_path, "bridge_chain", duration=2.0, plant="bridge", mode="realtime", layout="bridge_chain")
    assert "control_chain" in result["exit_codes"] and "hw_bridge_node" not in result["exit_codes"]
    log = (Path(result["run_dir"]) / "control_chain.log").read_text()
    assert "cycling started (realtime)" in log and "realtime SYNC on the wall clock from now: the lead-in of 8" in log
    params = (Path(result["run_dir"]) / "params" / "dia_node.yaml").read_text()
    assert "shed_late_samples: 0.0" in params                  # one call from SYNC to RPDO: no queue to shed
    # How many samples are answered in time is the host's (a slow one: 315 of 803 in the suite);
    # that a command never comes before its sample went out is the bridge's.
    timing = load_timeline(Path(result["run_dir"]) / "realtime_timing.npz")
    answered = ~np.isnan(timing["answered_s"]) & ~np.isnan(timing["published_s"])
    lead_in = 8
    assert answered.sum() > lead_in, answered.sum()            # commands on the wall clock too
    assert np.all(timing["answered_s"][answered] >= timing["published_s"][answered])
    assert np.all(timing["published_s"][answered] >= timing["sent_s"][answered])
