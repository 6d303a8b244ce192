"""scripts/agv steer-zero: each steer's position actual read by SDO with the wheels straight, as the
zero_position_counts the bridge then counts the steer angle from; against emulated vehicles whose
encoders read other counts at straight ahead, a vehicle not on the bus, and a wheel that moves."""

import subprocess
import sys
from pathlib import Path

import pytest

from agv_hw_bridge import steer_zero
from agv_hw_bridge.can_config import load_can_config, write_changed_config
from agv_hw_bridge.steer_zero import SteerZeroError, read_steer_zeros
from agv_vehicle import load_vehicle_params

ROOT = Path(__file__).resolve().parents[4]
SCRIPT = ROOT / "scripts" / "agv_steer_zero.py"
VEHICLE = load_vehicle_params(None)
ZEROS = {"steer_1L": 1_000_000, "steer_1R": -2_000_000, "steer_2L": 123, "steer_2R": -7}


def steer_zero_run(*args, timeout=120):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout)


def vehicle_with_zeros(tmp_path) -> str:
    def zeroed(raw):
        for name, counts in ZEROS.items():
            raw["drives"][name]["zero_position_counts"] = counts
    return write_changed_config(tmp_path / "vehicle.yaml", zeroed)


def test_the_zeros_of_an_emulated_vehicle_are_read_and_written(tmp_path):
    out = steer_zero_run("--emulator-params", vehicle_with_zeros(tmp_path), "--write", str(tmp_path / "out.yaml"))
    assert out.returncode == 0, out.stdout + out.stderr
    assert ("[agv steer-zero] steer_1L (node 5 on bus steer): position actual 1000000 counts; with the "
            "configuration's zero (0) it reads +109.86 deg") in out.stdout
    assert "  steer_1R: {node_id: 6, bus: steer, direction: 1, zero_position_counts: -2000000}" in out.stdout
    cfg = load_can_config(tmp_path / "out.yaml", VEHICLE)
    assert {d.name: d.scaling.zero_counts for d in cfg.drives if d.kind == "steer"} == ZEROS
    assert cfg.eds_path.is_file() and cfg.dbc_path.is_file()            # still the package's files
    # read again with the zeros written: every steer now reads straight ahead
    out = steer_zero_run("--bridge-params", str(tmp_path / "out.yaml"), "--emulator-params",
                         vehicle_with_zeros(tmp_path))
    assert out.returncode == 0 and out.stdout.count("it reads +0.00 deg") == 4, out.stdout


def test_a_vehicle_not_on_the_bus_is_named(tmp_path):
    out = steer_zero_run("--no-emulator", "--can-interface", "virtual", "--can-channel", "steer=agv_nobody_s",
                         "--can-channel", "traction=agv_nobody_t")
    assert out.returncode == 1
    assert "FAILED: steer_1L (node 5 on bus steer) does not answer SDO (position actual 0x6064)" in out.stdout
    out = steer_zero_run("--no-emulator", "--can-interface", "socketcan", "--can-channel", "steer=agvnone1",
                         "--can-channel", "traction=agvnone0")
    from agv_hw_bridge.buses import socketcan_problem
    assert out.returncode == 1 and f"FAILED: bus traction: {socketcan_problem(['agvnone0'])}" in out.stdout, out.stdout


def test_bad_options_are_refused(tmp_path):
    out = steer_zero_run("--bridge-params", str(tmp_path / "none.yaml"))
    assert out.returncode == 2 and "no such file" in out.stderr
    out = steer_zero_run("--no-emulator", "--emulator-params", "")
    assert out.returncode == 2 and "--emulator-params needs the emulator" in out.stderr


def test_a_wheel_that_moves_while_it_is_read_is_named(monkeypatch):
    readings = iter([5000, 5000 + steer_zero.STEADY_COUNTS + 1])
    monkeypatch.setattr(steer_zero, "_position", lambda node, d: next(readings))
    monkeypatch.setattr(steer_zero, "REREAD_S", 0.0)

    class Net:
        nodes = {}

        def add_node(self, node):
            self.nodes[node.id] = node
    cfg = load_can_config(None, VEHICLE)
    with pytest.raises(SteerZeroError, match=r"steer_1L moved while it was read \(5000 then 5017 counts"):
        read_steer_zeros({bus: Net() for bus in cfg.buses}, cfg)
