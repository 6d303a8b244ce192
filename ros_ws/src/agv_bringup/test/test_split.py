"""The graph on two hosts (--split: a vehicle and a desk network namespace joined by a veth pair,
DDS discovery on that subnet): the loop closes across the link in lockstep and drives the same path
as on one host; the run reports the per-hop latency, across the link and within a host; a runner
stopped by a signal leaves no process and no namespace behind (after SIGKILL the next split run
sweeps its namespaces). Skipped, with the reason, where namespaces cannot be made."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agv_bringup import metrics, netns
from agv_bringup.bag import read_bag
from agv_bringup.graph import GraphRun, RunOptions
from agv_bringup.processes import LEFT_BY_ITSELF

ROOT = Path(__file__).resolve().parents[4]
REASON = netns.unavailable_reason()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"--split cannot run here: {REASON}")


def truth(bag) -> dict:
    return {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: (m.pose.pose.position.x, m.pose.pose.position.y)
            for _, _, _, m in read_bag(bag, topics={"/agv/sim/ground_truth"})}


def our_namespaces(pid: int) -> list:
    return sorted(p.name for p in netns.NETNS_DIR.glob(f"{netns.PREFIX}-{pid}-*")) if netns.NETNS_DIR.is_dir() else []


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("split")
    out = {}
    for name, kw in (("one_host", dict(measure_hops=True)), ("split", dict(split=True))):
        opts = RunOptions(manoeuvre="lane_change", duration=3.0, bag=str(tmp / f"{name}_bag"),
                          run_dir=str(tmp / f"{name}_run"), quiet=True, **kw)
        out[name] = GraphRun(opts, ROOT).run()
    return out


def test_the_loop_closes_across_the_link_on_the_same_path(runs):
    one, split = truth(runs["one_host"]["bag"]), truth(runs["split"]["bag"])
    assert len(one) == len(split) >= 1200, (len(one), len(split))
    gap = max(math.hypot(one[t][0] - split[t][0], one[t][1] - split[t][1]) for t in one)
    assert gap <= 0.001, gap                  # lockstep: the hosts change the transport, not the samples
    figures = {n: metrics.summary(metrics.aligned(metrics.series_from_bag(r["bag"]))) for n, r in runs.items()}
    for key in ("max_position_error_m", "rms_position_error_m"):
        assert abs(figures["split"][key] - figures["one_host"][key]) <= 0.001, (key, figures)
    assert not runs["split"]["safe_holds"], runs["split"]
    assert all(c in LEFT_BY_ITSELF for c in runs["split"]["exit_codes"].values()), runs["split"]["exit_codes"]
    report = metrics.recorder_report(runs["split"]["bag"])
    assert sum(r["missing"] for r in report.values()) == 0, report
    assert our_namespaces(os.getpid()) == []   # deleted with the run


def test_the_run_reports_each_hop_across_the_link_and_within_a_host(runs):
    split = {(h.topic, h.subscriber): h for h in runs["split"]["hops"]}
    one = {(h.topic, h.subscriber): h for h in runs["one_host"]["hops"]}
    across = {k for k, h in split.items() if h.crosses_link}
    # vehicle: plant, estimator, servos; desk: trajectory, DIA (and the recorder, not in the loop)
    assert {("/agv/state_estimate", "dia_node"), ("/agv/wheel_references", "servo_node"),
            ("/clock", "trajectory_node")} <= across
    assert ("/agv/joint_states", "estimator_node") in split and ("/agv/joint_states", "estimator_node") not in across
    assert split[("/agv/state_estimate", "dia_node")].publisher == "estimator_node"
    assert not any(h.crosses_link for h in one.values()) and set(one) == set(split)
    for h in (*split.values(), *one.values()):
        assert 0.0 < h.p50_us <= h.p99_us <= h.max_us < 1e6, h
    assert runs["split"]["split"]["vehicle"][1] != runs["split"]["split"]["desk"][1]


def children_of(pid: int) -> list:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_split_runner_stopped_by_a_signal_leaves_nothing_behind(tmp_path, sig):
    """The split run's own process (agv_bringup.split_run) holds the nodes and the namespaces: it
    takes a forwarded SIGTERM, and the parent-death SIGTERM when the runner is killed."""
    from agv_common.testing import supervised_by
    from test_supervision import _descendants_alive, start_runner_until_ready
    runner = start_runner_until_ready(tmp_path, "eight_track", "--split", "--no-record")
    nodes, inner = [], []
    try:
        inner = children_of(runner.pid)
        nodes = [n for c in inner for n in supervised_by(c)]
        namespaces = [ns for c in inner for ns in our_namespaces(c)]
        assert len(inner) == 1 and len(nodes) == 5 and len(namespaces) == 2, (inner, nodes, namespaces)
        t0 = time.monotonic()
        runner.send_signal(sig)
        code = runner.wait(timeout=10)
        while (_descendants_alive(nodes + inner) or our_namespaces(inner[0])) and time.monotonic() - t0 < 5.0:
            time.sleep(0.05)
        assert not _descendants_alive(nodes + inner), _descendants_alive(nodes + inner)
        assert our_namespaces(inner[0]) == []
        if sig == signal.SIGTERM:
            assert code == 128 + signal.SIGTERM
            assert time.monotonic() - t0 < 3.0
    finally:
        for pid in _descendants_alive(nodes + inner):
            os.kill(pid, signal.SIGKILL)
        if runner.poll() is None:
            runner.kill()
            runner.wait()
        for ns in [ns for c in inner for ns in our_namespaces(c)]:
            subprocess.run(["ip", "netns", "del", ns], check=False)


def test_namespaces_of_a_runner_that_is_gone_are_swept_and_no_others():
    """What a SIGKILL of the split run's own process leaves (it cannot clean up), the next split
    run deletes: namespaces named after a PID that is no longer alive, and only those."""
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale, live = f"{netns.PREFIX}-{dead.pid}-desk", f"{netns.PREFIX}-{os.getpid()}-desk"
    try:
        for ns in (stale, live):
            subprocess.run(["ip", "netns", "add", ns], check=True)
        assert stale in netns.sweep_stale()
        assert our_namespaces(dead.pid) == [] and our_namespaces(os.getpid()) == [live]
    finally:
        for ns in (stale, live):
            subprocess.run(["ip", "netns", "del", ns], check=False, capture_output=True)
