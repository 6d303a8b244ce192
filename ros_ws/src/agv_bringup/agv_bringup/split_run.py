"""The runner of a --split run, in a process of its own (``python -m agv_bringup.split_run IN OUT``).

A DDS participant caches the network it was made in (interfaces, transports) process-wide: a
process whose runner node joined the desk namespace could not take part in a graph on one host
afterwards, nor the other way round. So :class:`agv_bringup.graph.GraphRun` runs a split run here:
this process makes the namespaces, starts the nodes and watches them, and hands the result (or the
error) back in the file OUT. It dies with the process that started it (parent-death SIGTERM, which
it handles like any runner: nodes stopped, namespaces deleted) and takes SIGINT/SIGTERM forwarded
from it the same way.
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

from agv_common.supervision import follow_supervisor


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    request, answer = Path(argv[0]), Path(argv[1])
    follow_supervisor()
    from .graph import GraphRun, RunError, RunInterrupted
    opts, root = pickle.loads(request.read_bytes())
    try:
        run = GraphRun(opts, root, in_split_process=True)
        result = run.run()
        answer.write_bytes(pickle.dumps(("ok", result, run.realtime)))
        return 0
    except RunInterrupted as exc:
        answer.write_bytes(pickle.dumps(("interrupted", exc.signum, str(exc))))
        return 128 + exc.signum
    except RunError as exc:
        answer.write_bytes(pickle.dumps(("error", str(exc), None)))
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
