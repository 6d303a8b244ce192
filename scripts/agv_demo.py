#!/usr/bin/env python3
"""scripts/agv demo: the report's closed-loop J-turn (R = 3.6 m, 21.6 km/h, 10 m/s^2) through the real
node graph in lockstep, recorded to an MCAP bag, with a summary table and plots."""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None):
    import dataclasses

    import agv_run
    from agv_bringup.graph import RunError, RunInterrupted
    from agv_bringup.inspect_bag import plot
    ap = argparse.ArgumentParser(prog="scripts/agv demo", description=__doc__)
    ap.add_argument("--composed", action="store_true", help="all nodes in one process (faster)")
    args = ap.parse_args(argv)
    opts = agv_run.options_from_args(agv_run.parser().parse_args(["j_turn"]))
    opts = dataclasses.replace(opts, layout="composed" if args.composed else opts.layout)
    try:
        result, figures, problems = agv_run.run_and_report(
            opts, title="J-turn demo (report: J-turn at 10 m/s^2, beta about 3 deg; targets: position error "
                        "< 0.20 m, yaw < 3 deg)")
    except RunInterrupted as exc:
        print(f"[agv demo] INTERRUPTED: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except RunError as exc:
        print(f"[agv demo] ERROR: {exc}", file=sys.stderr)
        return 1
    files = plot(result["bag"], Path(result["run_dir"]) / "plots")
    print("plots:")
    for f in files:
        print(f"  {f}")
    ok = figures["max_position_error_m"] < 0.20 and figures["max_yaw_error_deg"] < 3.0
    print(f"\nJ-turn targets {'met' if ok else 'NOT met'}: max position error {figures['max_position_error_m']:.3f} m "
          f"(< 0.20), max yaw error {figures['max_yaw_error_deg']:.2f} deg (< 3)")
    if problems:
        print(f"[agv demo] COMPLETED WITH FAULTS: {'; '.join(problems)}", file=sys.stderr)
    return 0 if ok and not problems else 1


if __name__ == "__main__":
    sys.exit(main())
