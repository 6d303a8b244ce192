"""Supervision of the real graph: SIGTERM and SIGKILL to the runner leave no process behind, and a
node that stops answering in lockstep fails the run within 2 s with its name (no crawl)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agv_common.testing import supervised_by

ROOT = Path(__file__).resolve().parents[4]


def _descendants_alive(pids):
    alive = []
    for pid in pids:
        try:
            os.kill(pid, 0)
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().split(") ")[1].split()[0] != "Z":
                    alive.append(pid)
        except (ProcessLookupError, FileNotFoundError):
            pass
    return alive


def start_runner_until_ready(cwd, *args, timeout: float = 90.0) -> subprocess.Popen:
    """``scripts/agv run`` ARGS in ``cwd`` (its run folder there too), returned once it says the
    graph is ready."""
    runner = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "agv_run.py"), *args,
                               "--run-dir", str(Path(cwd) / "run")],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd)
    deadline = time.monotonic() + timeout
    for line in runner.stdout:
        if "graph ready" in line:
            return runner
        if time.monotonic() > deadline:
            break
    runner.kill()
    runner.wait()
    raise AssertionError("graph did not come up")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_the_runner_stopped_by_a_signal_leaves_no_process_behind(tmp_path, sig):
    runner = start_runner_until_ready(tmp_path, "eight_track", "--no-record", "--force")
    nodes = []
    try:
        time.sleep(1.0)
        nodes = supervised_by(runner.pid)
        assert len(nodes) == 3, nodes          # simulator, trajectory, control chain (the default layout)
        t0 = time.monotonic()
        runner.send_signal(sig)
        code = runner.wait(timeout=10)
        while _descendants_alive(nodes) and time.monotonic() - t0 < 5.0:
            time.sleep(0.05)
        left = _descendants_alive(nodes)
        assert not left, f"left behind after 5 s: {left}"
        gone_after = time.monotonic() - t0
        if sig == signal.SIGTERM:
            assert code == 128 + signal.SIGTERM
            assert gone_after < 2.5, gone_after
    finally:
        for pid in _descendants_alive(nodes):
            os.kill(pid, signal.SIGKILL)
        if runner.poll() is None:
            runner.kill()
            runner.wait()


def test_a_node_that_rejects_every_input_fails_a_lockstep_run_within_two_seconds(tmp_path):
    """The servos get a wheel-speed limit of 1 rad/s, so once the wheels pass it they reject every
    wheel reference and answer each sample with the safe hold; the run fails with their name and
    their reason within the stall time instead of braking to the end of the manoeuvre."""
    from agv_bringup.graph import GraphRun, RunError, RunOptions
    opts = RunOptions(manoeuvre="lane_change", record=False, run_dir=str(tmp_path / "run"), quiet=True,
                      overrides={"servo_node": {"max_omega_reference": 1.0}})
    run = GraphRun(opts, ROOT)
    with pytest.raises(RunError, match=r"servo_node has been in its safe hold for 1\.[5-9] s .*wheel references "
                                        r"rejected: omega reference"):
        run.run()
    # it stopped at the first refused sample (not one sample per 5 s timeout later)
    assert run.liveness.sim_time < 6.0 and run.failed_at is not None


def test_a_stopped_dia_is_named_within_two_seconds(tmp_path):
    """... and the runner, which has to kill the stopped node, removes the Fast DDS port files the
    killed process could not (agv_bringup.shm)."""
    from agv_bringup.faults import FaultCase, run_case, send_signal
    from agv_bringup.shm import PortFileSweep
    sweep = PortFileSweep()
    out = run_case(FaultCase("stop_dia", action=send_signal("dia_node", signal.SIGSTOP),
                             expect_failure="dia_node is not responding"), ROOT, tmp_path)
    assert out.passed, out
    assert out.detect_s <= 2.0, out.detect_s
    time.sleep(sweep.min_age_s)
    assert sweep.orphans() == [], "port files left behind"


def test_a_node_that_dies_at_start_up_leaves_no_shared_memory_behind(tmp_path):
    """The emulator refuses its channel while the others are still starting: the runner names it,
    stops the rest (some mid-way through creating their publishers, killed) and leaves no Fast DDS
    file: neither its monitor's port (its node used to outlive a failed run's context), nor a
    killed node's data segment or its port created a moment before the kill. Three such runs left
    31 files before."""
    from agv_bringup.graph import GraphRun, RunError, RunOptions
    from agv_bringup.shm import PortFileSweep, dds_files, mapped_shm_files
    sweep = PortFileSweep()
    before = dds_files()
    params = tmp_path / "bad_emulator.yaml"
    params.write_text('vehicle_emulator:\n  ros__parameters:\n    can_channels: ["traction=foo"]\n')
    run = GraphRun(RunOptions(manoeuvre="j_turn", plant="bridge", record=False, run_dir=str(tmp_path / "run"),
                              quiet=True, params_file=str(params)), ROOT)
    died = r"(?s)node 'vehicle_emulator' died \(exit code 1\).*udp_multicast channel 'foo'"
    with pytest.raises(RunError, match=died):
        run.run()
    assert all(code is not None for code in run.processes.exit_codes.values()), run.processes.exit_codes
    assert sweep.orphans() == [], "files left behind"
    left = sorted(dds_files() - before)
    held = set(mapped_shm_files())
    assert all(name in held or name.removesuffix("_el") in held for name in left), (left, "not held by a live process")


def plant_recorder_waits(bag) -> int:
    from agv_bringup.bag import read_bag
    waits = 0
    for topic, _, _, msg in read_bag(bag):
        if topic == "/diagnostics":
            for st in msg.status:
                values = {kv.key: kv.value for kv in st.values}
                if st.name == "agv_plant_sim" and "recorder_waits" in values:
                    waits = max(waits, int(values["recorder_waits"]))
    return waits


def test_a_recorder_that_stalls_holds_lockstep_and_the_bag_loses_nothing(tmp_path):
    """The recorder stopped for 0.6 s (SIGSTOP, then SIGCONT) in a lockstep lane change: the
    simulator holds its next sample while the recorder is more than 0.05 s behind, so nothing
    overflows the recorder's shared-memory port, and the run completes with every sample in the
    bag. (With the window off, such a stall cost samples: measured in the commit that added it.)"""
    from agv_bringup.faults import FaultCase, pause, run_case
    out = run_case(FaultCase("pause_recorder", action=pause("recorder_node", 0.6)), ROOT, tmp_path)
    assert out.passed and out.missing == 0, out
    assert plant_recorder_waits(tmp_path / "pause_recorder_bag") >= 1
