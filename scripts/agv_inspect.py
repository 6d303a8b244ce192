#!/usr/bin/env python3
"""scripts/agv inspect BAG [--plot] [--out DIR]: topics, types, counts, rates, duration; plots as PNG."""

import argparse
import sys
from pathlib import Path


def main(argv=None):
    from agv_bringup.bag import BagError
    from agv_bringup.inspect_bag import describe, plot, print_description
    ap = argparse.ArgumentParser(prog="scripts/agv inspect")
    ap.add_argument("bag")
    ap.add_argument("--plot", action="store_true", help="write PNG plots (default into BAG/plots)")
    ap.add_argument("--out", default="", help="directory for the plots")
    args = ap.parse_args(argv)
    try:
        print_description(describe(args.bag))
        from agv_bringup.bag import validate_independently
        for mcap in sorted(Path(args.bag).glob("*.mcap")):
            try:
                ok, line = validate_independently(mcap, Path(__file__).resolve().parent.parent)
                print(f"MCAP validation (independent TypeScript reader): {line}")
                if not ok:
                    return 1
            except BagError as exc:
                print(f"MCAP validation skipped: {exc}")
        if args.plot:
            files = plot(args.bag, args.out or Path(args.bag) / "plots")
            print("plots:")
            for f in files:
                print(f"  {f}")
    except (BagError, OSError, ValueError) as exc:
        print(f"[agv inspect] ERROR: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
