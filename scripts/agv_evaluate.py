#!/usr/bin/env python3
"""scripts/agv evaluate: the report's manoeuvre set, closed and open loop, with and without slip
compensation, nominal and +-30 % plant friction; writes docs/results.md with tables and figures."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main():
    from agv_bringup.evaluate import write_results
    out = write_results(ROOT, progress=lambda s: print(f"[agv evaluate] {s}", flush=True))
    print(f"[agv evaluate] wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
