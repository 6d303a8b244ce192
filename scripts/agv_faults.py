#!/usr/bin/env python3
"""scripts/agv faults [CASE ...]: the fault-injection suite. Each case runs the node graph on the
lane change and injects one fault at t = 2 s (a stopped or killed node in lockstep and realtime,
far-future and far-past stamps and absurd values on every input topic, a flood, a killed recorder);
prints a table of inputs tried, rejections, safe holds, bad commands, detection time and the
outcome. Exit status 0 when every case behaves as the contract says (docs/interfaces.md)."""

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


class _kept:
    """A directory the caller keeps (``--keep``): the context manager of TemporaryDirectory's shape."""

    def __init__(self, path: str):
        self.path = path

    def __enter__(self) -> str:
        return self.path

    def __exit__(self, *exc) -> None:
        print(f"[agv faults] bags and logs kept in {self.path}")


def main(argv=None):
    from agv_bringup.faults import print_table, run_case, standard_cases
    cases = standard_cases()
    ap = argparse.ArgumentParser(prog="scripts/agv faults", description=__doc__)
    ap.add_argument("cases", nargs="*", help=f"cases to run (default all): {', '.join(c.name for c in cases)}")
    ap.add_argument("--keep", default="", metavar="DIR",
                    help="keep every case's bag and node logs under DIR (default: a temporary directory)")
    args = ap.parse_args(argv)
    unknown = [c for c in args.cases if c not in {k.name for k in cases}]
    if unknown:
        print(f"[agv faults] unknown case(s) {unknown}; known: {', '.join(c.name for c in cases)}", file=sys.stderr)
        return 2
    chosen = [c for c in cases if not args.cases or c.name in args.cases]
    outcomes = []
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
    with (tempfile.TemporaryDirectory(prefix="agv_faults_") if not args.keep else _kept(args.keep)) as tmp:
        for i, case in enumerate(chosen, 1):
            t0 = time.monotonic()
            print(f"[agv faults] {i}/{len(chosen)} {case.name} ({case.mode}) ...", flush=True)
            out = run_case(case, ROOT, Path(tmp))
            print(f"[agv faults]   {'PASS' if out.passed else 'FAIL'} in {time.monotonic() - t0:.0f} s: "
                  f"{out.outcome[:120]}", flush=True)
            outcomes.append(out)
    print()
    print_table(outcomes)
    failed = [o.case for o in outcomes if not o.passed]
    print(f"\n{len(outcomes) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
