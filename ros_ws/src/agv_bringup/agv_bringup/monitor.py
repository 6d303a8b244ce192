"""What the graph runner waits for, on its monitor node: every node up and every link the first
sample needs matched before the start, and the recorder caught up before the end."""

from __future__ import annotations

import time

from .liveness import links_missing
from .run_params import RunError
from .spec import REQUIRED_MATCHES, in_process_subscribers


def required_matches(opts, params: dict) -> list:
    """[(topic, publishers, subscribers)] to see matched before the start of a run of ``opts`` with
    the nodes' ``params``: when recording, every recorded topic also needs the recorder's
    subscription, so the bag starts with the first sample; a subscription served in its
    publisher's process (the layout's direct calls) does not show in the DDS graph."""
    need = {t: (p, s) for t, p, s in REQUIRED_MATCHES}
    if opts.record:
        from .recorder import KNOWN_TOPICS
        simulated = opts.plant == "sim" or opts.emulator
        friction = params.get("estimator_node", {}).get("friction_estimate", True)
        for topic in KNOWN_TOPICS:
            if topic == "/diagnostics" or (topic.startswith("/agv/sim/") and not simulated):
                continue                     # a real vehicle has no ground truth
            if topic == "/agv/friction_estimate" and not friction:
                continue                     # the estimator was told not to estimate it
            p, s = need.get(topic, (1, 0))
            need[topic] = (p, s + 1)
    local = in_process_subscribers(opts.layout, need)
    return [(t, p, s - local.get(t, 0)) for t, (p, s) in need.items()]


def wait_for_graph(run, ex, mon, start_client, links: dict) -> None:
    """Every node of ``run`` up, every required topic in the graph, and every node's own endpoints
    matched (from its heartbeat: a topic seen in the graph is not yet a matched link, and a sample
    published before its reader matched is lost)."""
    deadline = time.monotonic() + run.opts.startup_timeout
    wanted = {n.name for n in run.nodes()}
    required = run.required_matches()
    while True:
        run.check_alive()
        ex.spin_once(timeout_sec=0.05)
        up = set(mon.get_node_names())
        in_graph = all(mon.count_publishers(t) >= p and mon.count_subscribers(t) >= s for t, p, s in required)
        unmatched = links_missing(links, required)
        if wanted <= up and in_graph and set(links) >= wanted and not unmatched and start_client.service_is_ready():
            return
        if time.monotonic() > deadline:
            silent = sorted(wanted - set(links))
            hint = (f"; no heartbeat yet from {silent} (still starting: a node compiles the numba kernels "
                    "that are not in their cache, which `scripts/agv setup` does ahead)") if silent else ""
            raise RunError(f"graph not ready after {run.opts.startup_timeout:.0f} s: nodes up "
                           f"{sorted(up & wanted)}, missing {sorted(wanted - up)}, links not matched "
                           f"{unmatched[:4]}{hint}; see the logs in {run.run_dir}")


def take_diagnostics(ex, state: dict, wait_s: float = 0.05) -> None:
    """Wait up to ``wait_s`` for the next diagnostic, then take every one that waits, before the
    runner judges liveness: until a spin takes none (``state["diagnostics"]`` counts those taken).
    A spin that finds nothing still costs 0.14 ms here, and the monitor runs above the chain in
    lockstep: a fixed 64 of them every 50 ms took 9 ms of a CPU, and a realtime simulator's ticks
    came 8 ms late (12 % of a J-turn's samples lost)."""
    ex.spin_once(timeout_sec=wait_s)
    for _ in range(64):
        before = state["diagnostics"]
        ex.spin_once(timeout_sec=0.0)
        if state["diagnostics"] == before:
            break


def wait_for_recorder(run, ex, reports: list, timeout_s: float = 10.0) -> str | None:
    """Until the recorder has every message published before the end: its newest stamp at the
    end of the run and its count of stamped messages the same in two reports in a row (``reports``
    the recorder's diagnostics values, appended as they come). Below the real-time chain in
    lockstep it can be seconds behind when the chain stops; a fixed pause lost the last samples of
    a run now and then. None when it caught up, else what it had."""
    end_s = run.sim_time - 0.5 * run.trajectory.dt
    deadline = time.monotonic() + timeout_s
    seen = len(reports)
    while time.monotonic() < deadline:
        run.check_alive()
        ex.spin_once(timeout_sec=0.05)
        fresh = reports[seen:]
        if len(fresh) >= 2 and fresh[-1]["stamped"] == fresh[-2]["stamped"] and \
                float(fresh[-1].get("progress_s", "0")) >= end_s:
            return None
    last = reports[-1] if reports else {}
    behind = (f"newest stamp {last.get('progress_s', '?')} s of {run.sim_time:.3f} s, "
              f"{last.get('stamped', '?')} stamped messages")
    run.say(f"warning: the recorder did not catch up within {timeout_s:.0f} s of the end ({behind}): "
            "the bag may miss the last samples")
    return behind
