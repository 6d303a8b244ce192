#!/usr/bin/env python3
"""scripts/agv evaluate: the report's manoeuvre set, closed and open loop, with and without slip
compensation, nominal and +-30 % plant friction; writes docs/results.md with tables and figures,
lists the targets not met and exits 1 when a target met in the previous docs/results.json is missed."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main():
    from agv_bringup.evaluate import write_results
    out, unmet, regressed = write_results(ROOT, progress=lambda s: print(f"[agv evaluate] {s}", flush=True))
    print(f"[agv evaluate] wrote {out}")
    for figure in unmet:
        print(f"[agv evaluate] target not met: {figure}")
    for figure in regressed:
        print(f"[agv evaluate] REGRESSION: met in the previous results, missed now: {figure}", file=sys.stderr)
    if not unmet:
        print("[agv evaluate] every target met")
    return 1 if regressed else 0


if __name__ == "__main__":
    sys.exit(main())
