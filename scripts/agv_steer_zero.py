#!/usr/bin/env python3
"""scripts/agv steer-zero: read each steer's position actual with its wheel straight ahead, the
``zero_position_counts`` of the CAN configuration (agv_hw_bridge.steer_zero); against the vehicle
emulator unless --no-emulator. Exit status 0 when every steer was read, 1 otherwise."""

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def parser(prog="scripts/agv steer-zero"):
    ap = argparse.ArgumentParser(prog=prog, description="Read each steer drive's position actual (0x6064) with the "
                                 "steered wheels aligned straight ahead: the zero_position_counts of the CAN "
                                 "configuration. Only reads (SDO): no drive is enabled. The bridge must not run.")
    ap.add_argument("--no-emulator", action="store_true", help="a real vehicle on the buses (its wheels straight)")
    ap.add_argument("--can-interface", choices=("socketcan", "virtual"), default=None,
                    help="python-can interface (default socketcan without the emulator, virtual with it)")
    ap.add_argument("--can-channel", action="append", default=[], metavar="BUS=CHANNEL",
                    help="a bus's channel, e.g. steer=can1 (repeat per bus)")
    ap.add_argument("--bridge-params", default="", metavar="FILE.yaml",
                    help="the vehicle's CAN configuration (default the package's): its drives are read, its zeros shown")
    ap.add_argument("--emulator-params", default=None, metavar="FILE.yaml",
                    help="the emulated vehicle's CAN configuration, e.g. one with zeros of its own (default the "
                         "bridge's)")
    ap.add_argument("--write", default="", metavar="OUT.yaml",
                    help="write the configuration with the zeros read to OUT.yaml (its comments are not kept)")
    return ap


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    from agv_hw_bridge.can_config import (CanConfigError, config_files_problem, default_config_path,
                                          load_can_config, write_changed_config)
    problem = config_files_problem(args.bridge_params, args.emulator_params, emulator=not args.no_emulator)
    if problem:
        parser().error(problem)
    import canopen
    import yaml

    from agv_hw_bridge.buses import channels_from, open_buses
    from agv_hw_bridge.steer_zero import SteerZeroError, read_steer_zeros, with_zeros, yaml_lines
    from agv_vehicle import load_vehicle_params

    say = lambda text: print(f"[agv steer-zero] {text}", flush=True)      # noqa: E731
    vehicle = load_vehicle_params(None)
    source = Path(args.bridge_params) if args.bridge_params else default_config_path()
    emulator = None
    networks = {}
    try:
        cfg = load_can_config(source, vehicle)
        interface = args.can_interface or ("socketcan" if args.no_emulator else "virtual")
        if args.no_emulator:
            cfg = cfg.with_channels(channels_from(args.can_channel, cfg))
            say("the vehicle on its buses: each steered wheel must point straight ahead now")
        else:
            from agv_hw_bridge.emulator import VehicleEmulator
            run = f"agv_steer_zero_{os.getpid()}"
            cfg = cfg.with_channels({bus: f"{run}_{bus}" for bus in cfg.buses} | channels_from(args.can_channel, cfg))
            emu_cfg = load_can_config(args.emulator_params or source, vehicle).with_channels(
                {bus: cfg.buses[bus].channel for bus in cfg.buses})
            emulator = VehicleEmulator(vehicle, emu_cfg, open_buses(emu_cfg, interface))
            emulator.start()
            say("the vehicle emulator, its wheels straight ahead")
        for bus, opened in open_buses(cfg, interface).items():
            networks[bus] = canopen.Network(opened)
            networks[bus].connect()                # python-can's receive thread hands canopen the answers
        readings = read_steer_zeros(networks, cfg)
    except (CanConfigError, SteerZeroError) as exc:
        say(f"FAILED: {exc}")
        return 1
    finally:
        for net in networks.values():
            net.disconnect()
        if emulator is not None:
            emulator.stop()
    for r in readings:
        say(r.said())
    raw = yaml.safe_load(source.read_text())
    say("the steers' entries of the drives: section with their zeros:")
    for line in yaml_lines(raw["drives"], readings):
        print(f"  {line}", flush=True)
    if args.write:
        say(f"written: {write_changed_config(args.write, with_zeros(readings), source)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
