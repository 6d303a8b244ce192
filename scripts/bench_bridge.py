#!/usr/bin/env python3
"""Benchmark: the CANopen hardware bridge against the vehicle emulator, two processes on a
udp_multicast bus pair (no ROS: the bridge's core as hw_bridge_node runs it, the emulator's core as
vehicle_emulator runs it). Lockstep as fast as the bus allows: per-sample CPU of each side, the
SYNC-to-answers latency, and the bus load of the configuration. Run: scripts/agv bench bridge
"""

import os
import subprocess
import sys
import time

import numpy as np

from agv_bringup.procstat import process_cpu_seconds
from agv_hw_bridge.bridge import HardwareBridge
from agv_hw_bridge.bus_budget import bus_cycles, check_budget
from agv_hw_bridge.buses import free_bus_ports, open_buses
from agv_hw_bridge.can_config import load_can_config
from agv_vehicle import load_vehicle_params

SAMPLES = int(os.environ.get("AGV_BENCH_SAMPLES", "4000"))
EMULATOR = """
import sys, time
from agv_vehicle import load_vehicle_params
from agv_hw_bridge.buses import open_buses
from agv_hw_bridge.can_config import load_can_config
from agv_hw_bridge.emulator import EmulatorSettings, VehicleEmulator
veh = load_vehicle_params(None)
cfg = load_can_config(None, veh).with_channels(dict(a.split("=") for a in sys.argv[1:]))
emu = VehicleEmulator(veh, cfg, open_buses(cfg, "udp_multicast"), EmulatorSettings(initial_velocity=(5.0, 0.0, 0.0)))
emu.start()
print("ready", flush=True)
sys.stdin.read()          # until the bench closes our stdin
emu.stop()
"""


def main() -> int:
    vehicle = load_vehicle_params(None)
    port = free_bus_ports(2)
    channels = {"traction": f"239.74.163.2:{port}", "steer": f"239.74.163.2:{port + 1}"}
    cfg = load_can_config(None, vehicle).with_channels(channels)
    for load in check_budget(cfg, vehicle.control.sample_rate, 100.0):
        print(load.line())
    for cycle in bus_cycles(cfg):
        print(cycle.line(vehicle.control.sample_time))
    emulator = subprocess.Popen([sys.executable, "-c", EMULATOR] + [f"{k}={v}" for k, v in channels.items()],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    bridge = None
    try:
        if emulator.stdout.readline().strip() != "ready":
            print("the emulator did not start")
            return 1
        bridge = HardwareBridge(cfg, open_buses(cfg, "udp_multicast"), vehicle.control.sample_time)
        bridge.connect()
        t0 = time.perf_counter()
        bridge.bring_up()
        print(f"bring-up of 8 drives: {1e3 * (time.perf_counter() - t0):.0f} ms")
        for _ in range(200):                                   # warm-up
            bridge.begin_sample()
            bridge.wait_for_answers(0.2)
            bridge.collect()
            bridge.command(bridge.stamp_ns, np.full(4, 1.0), np.zeros(4), 0)
        cpu0 = (process_cpu_seconds(os.getpid()), process_cpu_seconds(emulator.pid))
        latency = np.zeros(SAMPLES)
        t0 = time.perf_counter()
        for k in range(SAMPLES):
            s = time.perf_counter()
            bridge.begin_sample()
            bridge.wait_for_answers(0.2)
            latency[k] = time.perf_counter() - s
            bridge.collect()
            bridge.command(bridge.stamp_ns, np.full(4, 1.0), np.zeros(4), 0)
        wall = time.perf_counter() - t0
        cpu = (process_cpu_seconds(os.getpid()) - cpu0[0], process_cpu_seconds(emulator.pid) - cpu0[1])
        print(f"{SAMPLES} lockstep samples in {wall:.2f} s: {1e3 * wall / SAMPLES:.2f} ms per sample "
              f"({vehicle.control.sample_time * SAMPLES / wall:.2f}x real time)")
        print(f"CPU per sample: bridge {1e6 * cpu[0] / SAMPLES:.0f} us, emulator {1e6 * cpu[1] / SAMPLES:.0f} us "
              f"(the sample period is {1e6 * vehicle.control.sample_time:.0f} us)")
        print(f"SYNC to all TPDOs due (TPDO1 of all 8 and one TPDO2 per bus on every SYNC): p50 {1e6 * np.percentile(latency, 50):.0f} us, "
              f"p99 {1e6 * np.percentile(latency, 99):.0f} us; missing answers {bridge.counts['missing_answers']}")
        return 0
    finally:
        if bridge is not None:
            bridge.disconnect()
        emulator.stdin.close()
        try:
            emulator.wait(timeout=5)
        except subprocess.TimeoutExpired:
            emulator.kill()
            emulator.wait()


if __name__ == "__main__":
    raise SystemExit(main())
