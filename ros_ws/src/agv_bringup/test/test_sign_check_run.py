"""scripts/agv sign-check end to end: the emulator on stands, the bridge and the check as processes
on udp_multicast; the exit status is the check's, a wrong CAN configuration fails it by name, and
SIGTERM stops every node it started."""

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from agv_common.testing import supervised_by
from agv_hw_bridge.can_config import write_changed_config

ROOT = Path(__file__).resolve().parents[4]
SCRIPT = ROOT / "scripts" / "agv_sign_check.py"


@contextlib.contextmanager
def running(tmp_path, *args):
    """The sign-check runner as a process of the test's, its output a text pipe; it and the nodes it
    supervises are killed at the end if they are still there."""
    runner = subprocess.Popen([sys.executable, str(SCRIPT), "--run-dir", str(tmp_path / "run"), *args],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield runner
    finally:
        for pid in supervised_by(runner.pid):
            os.kill(pid, signal.SIGKILL)
        if runner.poll() is None:
            runner.kill()
            runner.wait()


def sign_check(tmp_path, *args, timeout=240):
    return subprocess.run([sys.executable, str(SCRIPT), "--run-dir", str(tmp_path / "run"), *args],
                          capture_output=True, text=True, timeout=timeout)


def test_the_emulator_on_stands_passes_and_its_nodes_are_configured_so(tmp_path):
    out = sign_check(tmp_path, "--joints", "drive_2R,steer_1L")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "[sign check] sign check passed: 2 of 2 joints move the way they are pushed" in out.stdout
    assert "pushing drive_2R with +4.50 N m at the motor: the rear-right wheel must turn forward" in out.stdout
    params = yaml.safe_load((tmp_path / "run" / "params" / "vehicle_emulator.yaml").read_text())
    assert params["vehicle_emulator"]["ros__parameters"]["wheels_off_ground"] is True
    bridge = yaml.safe_load((tmp_path / "run" / "params" / "hw_bridge_node.yaml").read_text())
    assert bridge["hw_bridge_node"]["ros__parameters"]["time_mode"] == "lockstep"
    assert "SCHED_FIFO" not in out.stdout                      # lockstep: no deadline, normal priority
    assert out.stdout.rstrip().endswith("[agv sign-check] PASSED (exit status 0)")
    png = tmp_path / "run" / "plots" / "sign_check.png"          # each push against the parameters' curve
    assert png.stat().st_size > 20_000 and f"plot {png}" in out.stdout


def test_the_ground_check_against_the_emulator_on_the_ground(tmp_path):
    out = sign_check(tmp_path, "--ground")
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "[sign check] ground check passed: 5 of 5 agree that the vehicle rolled forward" in out.stdout
    params = yaml.safe_load((tmp_path / "run" / "params" / "vehicle_emulator.yaml").read_text())
    assert params["vehicle_emulator"]["ros__parameters"]["wheels_off_ground"] is False
    assert (tmp_path / "run" / "plots" / "sign_check.png").stat().st_size > 20_000


def test_a_wrong_can_configuration_fails_by_name(tmp_path):
    def four_times_the_steer_counts(cfg):
        cfg["drive_classes"]["steer"]["encoder_counts_per_rev"] *= 4
        cfg["drive_classes"]["steer"]["velocity_counts_per_rev"] *= 4
    wrong = write_changed_config(tmp_path / "wrong.yaml", four_times_the_steer_counts)
    out = sign_check(tmp_path, "--joints", "steer_2R", "--bridge-params", wrong, "--emulator-params", "")
    assert out.returncode == 1, out.stdout[-3000:]
    assert "steer_2R: scale off" in out.stdout and "[sign check] sign check FAILED: steer_2R" in out.stdout


def test_a_configuration_with_buses_of_other_names_gets_a_bus_of_its_own_each(tmp_path):
    """A vehicle whose CAN configuration names its buses by axle (front, rear) rather than traction
    and steer: the emulator and the bridge meet on a multicast bus of the check's own for each of
    those buses, and the check passes."""
    def by_axle(cfg):
        cfg["buses"] = {"front": cfg["buses"]["traction"], "rear": cfg["buses"]["steer"]}
        for name, drive in cfg["drives"].items():
            drive["bus"] = "front" if name.endswith(("1L", "1R")) else "rear"
        cfg["sensors"] = {"imu": "front", "magnet_grid": "rear"}
    axles = write_changed_config(tmp_path / "axles.yaml", by_axle)
    out = sign_check(tmp_path, "--joints", "drive_2R,steer_1L", "--bridge-params", axles)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "[sign check] sign check passed: 2 of 2 joints move the way they are pushed" in out.stdout
    bridge = yaml.safe_load((tmp_path / "run" / "params" / "hw_bridge_node.yaml").read_text())
    channels = bridge["hw_bridge_node"]["ros__parameters"]["can_channels"]
    assert sorted(c.split("=")[0] for c in channels) == ["front", "rear"], channels


def test_bad_options_are_refused_before_anything_starts(tmp_path):
    out = sign_check(tmp_path, "--joints", "wheel_9X")
    assert out.returncode == 2 and "unknown joints wheel_9X" in out.stderr
    out = sign_check(tmp_path, "--torque-share", "0.9")
    assert out.returncode == 2 and "--torque-share 0.9 must be within 0.01-0.5" in out.stderr
    out = sign_check(tmp_path, "--ground", "--joints", "drive_1L")
    assert out.returncode == 2 and "--ground pushes all four drives together" in out.stderr
    out = sign_check(tmp_path, "--no-emulator", "--emulator-params", "")
    assert out.returncode == 2 and "--emulator-params needs the emulator" in out.stderr
    assert not (tmp_path / "run").exists()


def test_no_vehicle_on_the_buses_fails_naming_the_bus(tmp_path):
    """A real vehicle's check with buses that cannot be opened (no SocketCAN in the kernel, or no
    interface of that name): said before any node starts, not a hang until the timeout, nor a
    bridge that died on python-can's "[Errno 97]"."""
    from agv_hw_bridge.buses import socketcan_problem
    out = sign_check(tmp_path, "--no-emulator", "--can-interface", "socketcan", "--can-channel", "traction=agvnone0",
                     "--can-channel", "steer=agvnone1", timeout=120)
    assert out.returncode == 1, out.stdout[-3000:]
    expected = socketcan_problem(["agvnone0", "agvnone1"])
    assert f"FAILED before any node started: --can-interface socketcan: {expected}" in out.stdout, out.stdout
    assert "exit status:" not in out.stdout               # no node's exit status to report
    assert not list((tmp_path / "run").glob("*.log")), "a node was started"


def test_sigterm_stops_every_node_it_started(tmp_path):
    with running(tmp_path) as runner:
        deadline = time.monotonic() + 120
        for line in runner.stdout:
            if "pushing" in line or time.monotonic() > deadline:
                break
        nodes = supervised_by(runner.pid)
        assert len(nodes) == 3, nodes                  # emulator, bridge, check
        t0 = time.monotonic()
        runner.send_signal(signal.SIGTERM)
        assert runner.wait(timeout=15) == 128 + signal.SIGTERM
        while supervised_by(runner.pid) and time.monotonic() - t0 < 5.0:
            time.sleep(0.05)
        assert not supervised_by(runner.pid)


def _node_policies(runner_pid: int) -> dict:
    """{node executable: scheduling policy of its main thread} of the runner's live nodes."""
    out = {}
    for pid in supervised_by(runner_pid):
        try:
            name = Path(Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[1].decode()).name
            out[name] = os.sched_getscheduler(pid)
        except (OSError, IndexError):
            continue
    return out


def test_a_realtime_check_runs_its_nodes_under_sched_fifo_once_they_are_up(tmp_path):
    """Realtime (a real vehicle's mode): each node under SCHED_FIFO once the bridge cycles and the
    check has started, seen on the processes themselves; where that is not permitted, the run says
    so and goes on at normal priority."""
    lines, seen = [], {}
    with running(tmp_path, "--mode", "realtime", "--joints", "drive_1L") as runner:
        deadline = time.monotonic() + 120
        for line in runner.stdout:
            lines.append(line)
            if "pushing drive_1L" in line:
                break
            assert time.monotonic() < deadline, "".join(lines)
        while runner.poll() is None and time.monotonic() < deadline:
            for name, policy in _node_policies(runner.pid).items():
                seen.setdefault(name, set()).add(policy)
            time.sleep(0.01)
        lines += runner.stdout.readlines()
        assert runner.wait(timeout=30) == 0, "".join(lines)
    text = "".join(lines)
    nodes = {"vehicle_emulator", "hw_bridge_node", "sign_check"}
    if "real-time scheduling not permitted" in text:
        assert all(seen.get(n, {os.SCHED_OTHER}) == {os.SCHED_OTHER} for n in nodes), seen
        pytest.skip("SCHED_FIFO is not permitted here (needs root or CAP_SYS_NICE): the run said so and went on")
    assert "SCHED_FIFO priorities: vehicle_emulator 40, hw_bridge_node 40, sign_check 40" in text, text
    assert nodes <= set(seen) and all(os.SCHED_FIFO in seen[n] for n in nodes), seen
    assert text.index("[sign check] sign check of") < text.index("SCHED_FIFO priorities")


def test_sched_fifo_is_asked_for_in_realtime_only_unless_the_option_says(tmp_path):
    from agv_bringup.sign_check_run import SignCheckOptions, SignCheckRun
    run = SignCheckRun(SignCheckOptions(run_dir=str(tmp_path / "run")), ROOT, say=lambda text: None)
    assert run.mode == "lockstep" and run.scheduling() == "default"
    realtime = SignCheckRun(SignCheckOptions(run_dir=str(tmp_path / "rt"), mode="realtime"), ROOT, say=lambda t: None)
    assert realtime.scheduling() == "auto"
    forced = SignCheckRun(SignCheckOptions(run_dir=str(tmp_path / "f"), scheduling="realtime"), ROOT, say=lambda t: None)
    assert forced.scheduling() == "realtime"
