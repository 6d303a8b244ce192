#!/usr/bin/env python3
"""scripts/agv sign-check: push each joint of a vehicle on stands and say whether it moves the way it
is pushed (the bridge, the sign check and, unless --no-emulator, the vehicle emulator on stands)."""

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def parser(prog="scripts/agv sign-check"):
    from agv_hw_bridge.buses import INTERFACES
    from agv_hw_bridge.sign_check import JOINTS
    ap = argparse.ArgumentParser(prog=prog, description="The sign check of a vehicle whose wheels are off the ground: "
                                 "each joint pushed in turn with a small torque, its response judged.")
    ap.add_argument("--no-emulator", action="store_true",
                    help="a real vehicle on the buses (wheels off the ground, emergency stop in reach)")
    ap.add_argument("--can-interface", choices=INTERFACES, default=None,
                    help="python-can interface (default udp_multicast with the emulator, socketcan without)")
    ap.add_argument("--can-channel", action="append", default=[], metavar="BUS=CHANNEL",
                    help="a bus's channel, e.g. traction=can0 (repeat per bus)")
    ap.add_argument("--bridge-params", default="", metavar="FILE.yaml", help="the vehicle's CAN configuration")
    ap.add_argument("--emulator-params", default=None, metavar="FILE.yaml",
                    help="the emulated vehicle's CAN configuration, when it is not the bridge's (a bridge "
                         "configured for another vehicle: what the check finds); '' = the package's")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                    help="default lockstep with the emulator, realtime with a real vehicle")
    ap.add_argument("--joints", default="", metavar="J,J,...",
                    help=f"the joints to push, in order (default all: {','.join(JOINTS)})")
    ap.add_argument("--ground", action="store_true",
                    help="the ground check (after the one on stands): all four drives pushed forward together, the "
                         "vehicle on the ground rolls a few centimetres; a wheel reading against the others and "
                         "the IMU has the wrong direction in the CAN configuration")
    ap.add_argument("--torque-share", type=float, default=0.1,
                    help="the push, a share of each motor's torque limit (0.01-0.5)")
    ap.add_argument("--scheduling", choices=("auto", "realtime", "default"), default="auto",
                    help="the nodes under SCHED_FIFO once up: auto (in realtime, when allowed), realtime (required: "
                         "it needs root or CAP_SYS_NICE), default (normal priority)")
    ap.add_argument("--run-dir", default="", metavar="DIR", help="logs and parameters (default runs/<time>_sign_check)")
    ap.add_argument("--timeout", type=float, default=180.0, help="the whole check [s]")
    return ap


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    from agv_bringup.sign_check_run import SignCheckOptions, SignCheckRun
    from agv_hw_bridge.can_config import config_files_problem
    from agv_hw_bridge.sign_check import JOINTS
    joints = tuple(j.strip() for j in args.joints.split(",") if j.strip())
    unknown = [j for j in joints if j not in JOINTS]
    if unknown:
        parser().error(f"unknown joints {', '.join(unknown)}; the joints are {', '.join(JOINTS)}")
    if not 0.01 <= args.torque_share <= 0.5:
        parser().error(f"--torque-share {args.torque_share} must be within 0.01-0.5")
    problem = config_files_problem(args.bridge_params, args.emulator_params, emulator=not args.no_emulator)
    if problem:
        parser().error(problem)
    if args.ground and joints:
        parser().error("--ground pushes all four drives together: no --joints")
    interface = args.can_interface or ("socketcan" if args.no_emulator else "udp_multicast")
    opts = SignCheckOptions(emulator=not args.no_emulator, can_interface=interface,
                            can_channels=tuple(args.can_channel),
                            bridge_params=str(Path(args.bridge_params).resolve()) if args.bridge_params else "",
                            emulator_params=(str(Path(args.emulator_params).resolve()) if args.emulator_params
                                             else args.emulator_params),
                            mode=args.mode or "", joints=joints, torque_share=args.torque_share, ground=args.ground,
                            run_dir=args.run_dir, timeout=args.timeout, scheduling=args.scheduling)
    code = SignCheckRun(opts, ROOT, say=lambda text: print(text, flush=True)).run()
    print(f"[agv sign-check] {'PASSED' if code == 0 else 'FAILED'} (exit status {code})", flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
