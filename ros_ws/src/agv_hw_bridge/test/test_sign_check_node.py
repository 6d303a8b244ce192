"""sign_check against hw_bridge_node and a vehicle_emulator on stands (wheels off the ground), over
DDS and a virtual CAN bus in lockstep: a vehicle configured right passes; a bridge whose CAN
configuration has the steer motors' encoder counts wrong fails naming those joints and the factor,
and leaves every drive in quick stop with no torque target on the bus."""

from __future__ import annotations

import itertools
import tempfile
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter

from agv_common import qos, topics
from agv_common.testing import NodeHarness, check_config
from agv_hw_bridge import cia402
from agv_hw_bridge.can_config import write_changed_config
from agv_hw_bridge.emulator_node import VehicleEmulatorNode
from agv_hw_bridge.node import HwBridgeNode
from agv_hw_bridge.sign_check import DRIVES, IMU, JOINTS, OK, REVERSED, SCALE
from agv_hw_bridge.sign_check_node import PARAMS, SignCheckNode

CONFIG = Path(__file__).resolve().parent.parent / "config"
_runs = itertools.count()


def test_config_keys_match_declared_parameters():
    check_config(CONFIG / "sign_check.yaml", PARAMS)


# The drives' watch of the bridge's heartbeat, 0.5 s here instead of the configuration's 0.1 s:
# every node of the check is in this one test process, and in a fresh clone's suite on a slow host
# (2026-12-25) the bridge's heartbeat thread went unheard for more than 0.1 s at t = 1.25 s, every
# drive quick-stopped by itself and the check failed a vehicle configured right. What the drives
# do when the bridge is gone is test_bridge_on_the_bus's and test_bridge_graph's.
CONSUMER_TIME_S = 0.5


def watched_loosely(bridge_params_file: str, folder: str) -> str:
    """``bridge_params_file`` (or the package's) with the drives' consumer time CONSUMER_TIME_S,
    written into ``folder``."""
    return write_changed_config(Path(folder) / "can.yaml",
                                lambda cfg: cfg["master_heartbeat"].update(consumer_time=CONSUMER_TIME_S),
                                bridge_params_file or None)


def run_check(bridge_params_file: str = "", joints=("",), timeout: float = 120.0, ground: bool = False):
    """The check on the stands (or ``ground``: the ground check, the vehicle on the ground); returns
    its node, each drive's (name, controlword, torque target) and CiA 402 state after it finished."""
    n = next(_runs)
    folder = tempfile.TemporaryDirectory(prefix="agv_sign_check_")
    bridge_params_file = watched_loosely(bridge_params_file, folder.name)
    channels = [f"traction=agv_sign_{n}_t", f"steer=agv_sign_{n}_s"]
    held = {}

    def make(ctx):
        held["emulator"] = VehicleEmulatorNode(context=ctx, parameter_overrides=[
            Parameter("can_interface", value="virtual"), Parameter("can_channels", value=channels),
            Parameter("wheels_off_ground", value=not ground)])
        return HwBridgeNode(context=ctx, parameter_overrides=[
            Parameter("can_interface", value="virtual"), Parameter("can_channels", value=channels),
            Parameter("bridge_params_file", value=bridge_params_file)])
    h = NodeHarness(make, outputs={"diag": (DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)}, inputs={})
    check = SignCheckNode(context=h.ctx, parameter_overrides=[Parameter("joints", value=list(joints)),
                                                              Parameter("ground", value=ground)])
    h.ex.add_node(check)
    try:
        end = time.monotonic() + timeout
        while check.done_exit_code is None and time.monotonic() < end:
            h.ex.spin_once(timeout_sec=0.01)
        for _ in range(50):                 # a few more samples: the hold reaches the drives
            h.ex.spin_once(timeout_sec=0.01)
        rpdos = [(d.cfg.name, d.controlword, d.target_permille) for d in held["emulator"].emulator.drives]
        states = [d.state for d in held["emulator"].emulator.drives]
        return check, rpdos, states
    finally:
        check.destroy_node()
        h.close()
        held["emulator"].destroy_node()
        folder.cleanup()


def wrong_config(tmp_path, change) -> str:
    return write_changed_config(tmp_path / "wrong.yaml", change)


def test_a_vehicle_on_stands_configured_right_passes():
    check, rpdos, states = run_check()
    assert check.done_exit_code == 0
    assert {v.joint: v.verdict for v in check.check.verdicts} == dict.fromkeys(JOINTS, OK)
    # the emulator is the vehicle parameters' physics: every push as the parameters say
    assert all(0.6 < v.scale < 1.4 for v in check.check.verdicts), [v.scale for v in check.check.verdicts]
    assert all(s == cia402.State.QUICK_STOP_ACTIVE for s in states)     # left in quick stop
    assert all(torque == 0 for _, _, torque in rpdos)


def test_encoder_counts_wrong_in_the_bridges_configuration_are_named_with_the_factor(tmp_path):
    def four_times_the_counts(cfg):           # the drives count 65536 a revolution; the file says 4x that
        cfg["drive_classes"]["steer"]["encoder_counts_per_rev"] *= 4
        cfg["drive_classes"]["steer"]["velocity_counts_per_rev"] *= 4
    wrong = wrong_config(tmp_path, four_times_the_counts)
    check, rpdos, states = run_check(wrong, joints=("drive_1L", "steer_1L", "steer_2R"))
    assert check.done_exit_code == 1
    got = {v.joint: v for v in check.check.verdicts}
    assert got["drive_1L"].verdict == OK and got["steer_1L"].verdict == got["steer_2R"].verdict == SCALE
    assert 0.15 < got["steer_1L"].scale < 0.35 and "encoder counts" in got["steer_1L"].detail
    assert check.check.report()[-1] == "sign check FAILED: steer_1L, steer_2R"
    # what reaches the drives after it: quick stop, no torque
    assert all(s == cia402.State.QUICK_STOP_ACTIVE for s in states)
    assert all(torque == 0 and controlword == cia402.QUICK_STOP for _, controlword, torque in rpdos), rpdos


def test_on_the_ground_a_direction_wrong_in_the_bridges_configuration_is_named(tmp_path):
    """The one fault the check on stands cannot see: the mirrored motor of drive_1R not mirrored in
    the bridge's YAML (the emulated vehicle has it right). On the ground its rolling wheel reads
    backward while the other three and the IMU say forward."""
    check, _, states = run_check(ground=True)
    assert check.done_exit_code == 0 and {v.joint: v.verdict for v in check.check.verdicts} == \
        dict.fromkeys(DRIVES + (IMU,), OK)

    def flip(cfg):
        cfg["drives"]["drive_1R"]["direction"] *= -1
    check, rpdos, states = run_check(wrong_config(tmp_path, flip), ground=True)
    assert check.done_exit_code == 1
    got = {v.joint: v for v in check.check.verdicts}
    assert got["drive_1R"].verdict == REVERSED and got["drive_1R"].response < -0.05
    assert all(got[j].verdict == OK for j in ("drive_1L", "drive_2L", "drive_2R", IMU))
    assert check.check.report()[-1] == "ground check FAILED: drive_1R"
    assert all(s == cia402.State.QUICK_STOP_ACTIVE for s in states) and all(t == 0 for _, _, t in rpdos)
