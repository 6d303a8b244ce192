#!/usr/bin/env python3
"""scripts/agv exec -- python scripts/agv_replay_check.py BAG RUN_DIR: replay a recorded bag into
each loop node (built in this process with the parameters of RUN_DIR, the run that recorded the
bag) and report, per node, whether it publishes bit for bit what the bag holds. Record a bag before
a refactor that must not change any arithmetic, check it after. Exit status 1 when a node differs."""

import argparse
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="agv_replay_check.py", description=__doc__)
    ap.add_argument("bag")
    ap.add_argument("run_dir", help="the run folder of the bag (its params/ holds each node's parameters)")
    args = ap.parse_args(argv)
    import rclpy

    from agv_bringup.replay import compare_with_bag
    rclpy.init()
    try:
        outcome = compare_with_bag(args.bag, args.run_dir)
    finally:
        rclpy.try_shutdown()
    bad = 0
    for name, (recorded, common, differ, first) in outcome.items():
        ok = not differ and common >= recorded - 1
        bad += not ok
        print(f"{name:<16} {common} of {recorded} recorded samples compared, {differ} differ"
              + (f" (first at t = {first * 1e-9:.4f} s)" if first is not None else "")
              + (": bit-identical" if ok else ": DIFFERENT"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
