"""A --split run (agv_bringup.netns: a vehicle and a desk network namespace joined by a veth pair).

A DDS participant caches the network it was made in (interfaces, transports) process-wide: a
process whose runner node joined the desk namespace could not take part in a graph on one host
afterwards, nor the other way round. So :class:`agv_bringup.graph.GraphRun` runs a split run in a
process of its own (``python -m agv_bringup.split_run REQUEST ANSWER``,
:func:`run_in_own_process`): that process makes the namespaces, starts the nodes, watches them from
the desk host (:func:`run_on_two_hosts`) and hands the result, or the error, back in the file
ANSWER. It dies with the process that started it (parent-death SIGTERM, which it handles like any
runner: nodes stopped, namespaces deleted), and it takes SIGINT/SIGTERM forwarded from it the same
way.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

from agv_common.supervision import SUPERVISOR_ENV, follow_supervisor

from . import netns
from .run_params import RunError
from .spec import RunInterrupted

# Discovery on the link's subnet (not localhost), over UDP only: shared memory reaches across
# network namespaces on one machine and would bypass the link.
SPLIT_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
DROPPED_ENV = ("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY")
FORWARD_GRACE_S = 10.0     # a forwarded signal's shutdown is bounded well below this


def prepare_environment(env: dict) -> None:
    """The nodes' environment of a split run (RunError when namespaces cannot be made here)."""
    reason = netns.unavailable_reason()
    if reason is not None:
        raise RunError(f"--split needs two network namespaces joined by a veth pair: {reason}")
    env.update(SPLIT_ENV)
    for key in DROPPED_ENV:
        env.pop(key, None)


@contextlib.contextmanager
def _environ(values: dict, drop=()):
    """``os.environ`` with ``values`` set and ``drop`` removed, restored afterwards."""
    saved = {k: os.environ.get(k) for k in (*values, *drop)}
    os.environ.update(values)
    for k in drop:
        os.environ.pop(k, None)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_on_two_hosts(run) -> dict:
    """In the split run's own process: the namespaces, this process's discovery environment,
    the runner's node on the desk host, then the graph run."""
    with netns.SplitHosts() as run.hosts, _environ(SPLIT_ENV, drop=DROPPED_ENV):
        link = run.hosts.link()
        run.say("two hosts: " + ", ".join(f"{h} {dev} {addr}" for h, (dev, addr) in link.items())
                + f" (network namespaces {', '.join(run.hosts.names.values())}); discovery SUBNET, "
                f"ROS_DOMAIN_ID {run.env['ROS_DOMAIN_ID']}")
        leave_desk = run.hosts.enter("desk")
        try:
            return run._run_graph()
        finally:
            leave_desk()


def run_in_own_process(run) -> dict:
    """The caller's side: start the split run's process, forward SIGINT/SIGTERM to it, return its
    result or raise its error."""
    opts = dataclasses.replace(run.opts, run_dir=str(run.run_dir), bag=str(run.bag_path) if run.bag_path else "")
    run.run_dir.mkdir(parents=True, exist_ok=True)
    request, answer = run.run_dir / "split_request.pickle", run.run_dir / "split_answer.pickle"
    request.write_bytes(pickle.dumps((opts, run.root)))
    answer.unlink(missing_ok=True)
    env = dict(os.environ)
    env[SUPERVISOR_ENV] = str(os.getpid())          # it dies with this process
    proc = subprocess.Popen([sys.executable, "-m", "agv_bringup.split_run", str(request), str(answer)], env=env)
    forwarded_at = None
    try:
        while proc.poll() is None:
            if run.interrupted is not None and forwarded_at is None:
                proc.send_signal(run.interrupted)
                forwarded_at = time.monotonic()
            if forwarded_at is not None and time.monotonic() - forwarded_at > FORWARD_GRACE_S:
                proc.kill()
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=FORWARD_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    if not answer.exists():
        if run.interrupted is not None:
            raise RunInterrupted(run.interrupted)
        raise RunError(f"the split run's process ended (exit code {proc.returncode}) without a result; "
                       f"logs in {run.run_dir}")
    kind, value, extra = pickle.loads(answer.read_bytes())
    if kind == "ok":
        run.realtime = extra
        return value
    if kind == "interrupted":
        raise RunInterrupted(value)
    raise RunError(value)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    request, answer = Path(argv[0]), Path(argv[1])
    follow_supervisor()
    from .graph import GraphRun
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
