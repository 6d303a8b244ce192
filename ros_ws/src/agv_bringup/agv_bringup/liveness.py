"""Liveness of a running graph, judged from the nodes' diagnostics heartbeats (no ROS).

Every node publishes its diagnostics at least every 0.25 s (agv_common.node.Diagnostics), with the
newest sample stamp it produced output for (``progress_s``), its counters (``safe_holds``,
rejections) and the matched count of each of its topic endpoints (``links``). From these the
runner tells apart:

- a node that is **not responding** (no heartbeat for ``beat_timeout_s``: hung, SIGSTOPped, dead);
- a node that is alive but **makes no progress** (its ``progress_s`` is behind the sample the
  simulator waits for: it rejects or misses its inputs), named with its own diagnostic message;
- a node **stuck in a safe hold** (its ``safe_holds`` counter keeps rising for ``stall_s``);
- in realtime, **lost control**: the simulator (or vehicle) reports a controlled stop because
  commands stopped coming (it stops within a few samples, the plant's
  ``command_timeout_samples``) and it lasts ``lost_control_s`` (a command late by a few samples
  gives a stop that ends with the next command: safe, and not a lost run).

In lockstep a run stalls when simulated time advances by less than ``min_advance_samples`` over
``stall_s`` of wall time; a run crawling one sample per input timeout is a stall too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

OK, WARN, ERROR, STALE = 0, 1, 2, 3
HOLDS_ENDED_S = 0.6     # a safe-hold counter that has not risen this long (over two 4 Hz heartbeats): ended


@dataclass
class NodeHealth:
    name: str
    last_beat: float | None = None     # wall time of the newest diagnostics
    level: int = OK
    message: str = ""
    values: dict = field(default_factory=dict)
    holds: int = 0
    holds_since: float | None = None   # wall time the current run of safe holds began
    holds_rose: float | None = None    # wall time the safe-hold counter last rose

    def progress(self) -> float | None:
        try:
            return float(self.values["progress_s"])
        except (KeyError, ValueError):
            return None


def parse_links(text: str) -> dict:
    """'/agv/imu>2,/agv/clock<1' -> {('/agv/imu', '>'): 2, ...} (> publisher: matched readers;
    < subscription: matched writers)."""
    out = {}
    for item in filter(None, (text or "").split(",")):
        for sep in (">", "<"):
            if sep in item:
                topic, _, n = item.partition(sep)
                try:
                    out[(topic, sep)] = int(n)
                except ValueError:
                    pass
                break
    return out


def links_missing(links_by_node: dict, required) -> list:
    """The (node, topic, what) whose endpoints are not all matched yet: ``required`` is
    [(topic, publishers, subscribers)]; a node that publishes ``topic`` must have matched
    ``subscribers`` readers, a node that subscribes it ``publishers`` writers."""
    missing = []
    need = {t: (p, s) for t, p, s in required}
    for node, links in links_by_node.items():
        for (topic, sep), n in links.items():
            if topic not in need:
                continue
            pubs, subs = need[topic]
            want = subs if sep == ">" else pubs
            if n < want:
                missing.append((node, topic, f"{'readers' if sep == '>' else 'writers'} {n}/{want}"))
    return missing


class LivenessMonitor:
    """Fed with every node's diagnostics, ``check()`` says why the run cannot go on (None: it can).

    ``chain`` lists the nodes in the order a sample passes them (the simulator first);
    ``names`` maps each diagnostic status name to its node name."""

    def __init__(self, chain: list, names: dict, lockstep: bool, sample_time: float,
                 stall_s: float = 1.5, beat_timeout_s: float = 1.0, min_advance_samples: int = 10,
                 clock=time.monotonic):
        self.chain = list(chain)
        self.names = dict(names)
        self.lockstep = lockstep
        self.dt = sample_time
        self.stall_s = stall_s
        self.beat_timeout_s = beat_timeout_s
        self.min_advance = min_advance_samples * sample_time
        self.clock = clock
        self.nodes = {n: NodeHealth(n) for n in self.chain}
        self.simulator = self.chain[0]
        self.sim_time = 0.0
        self._ref = None                   # (wall, sim_time) of the last real advance
        self.lost_control_at: float | None = None
        self.lost_control_s = 0.25         # realtime: a stop that lasts this long is lost control
        self.finished = False

    def start(self) -> None:
        now = self.clock()
        self._ref = (now, self.sim_time)
        for h in self.nodes.values():
            h.last_beat = now if h.last_beat is None else max(h.last_beat, now - self.beat_timeout_s / 2)

    def on_status(self, status_name: str, level: int, message: str, values: dict) -> None:
        node = self.names.get(status_name)
        if node is None or node not in self.nodes:
            return
        now = self.clock()
        h = self.nodes[node]
        h.last_beat, h.level, h.message = now, level, message
        h.values.update(values)
        holds = int(float(values.get("safe_holds", h.holds) or 0))
        if holds > h.holds:
            h.holds_since = h.holds_since or now
            h.holds_rose = now
        elif level == OK or (h.holds_rose is not None and now - h.holds_rose > HOLDS_ENDED_S):
            # recovered, or no safe hold for a while although the node still reports a fault (a
            # latched stop keeps its ERROR): that run of safe holds is over
            h.holds_since = None
        h.holds = holds
        if node == self.simulator:
            # sim_time comes with the simulator's status (1 Hz); progress_s with every heartbeat
            # (4 Hz): the newer of the two, so a busy first second is not taken for a stall.
            times = [float(values[k]) for k in ("sim_time", "progress_s") if k in values]
            if times:
                self.sim_time = max(self.sim_time, *times) if "progress_s" in values else times[0]
            self.finished |= message == "finished"
            if not self.lockstep and level == ERROR and message.startswith("controlled stop"):
                self.lost_control_at = self.lost_control_at or now
            elif level == OK:
                self.lost_control_at = None          # commands came back: a stop of a few samples
            if self._ref is not None and self.sim_time - self._ref[1] >= self.min_advance:
                # dated by the step itself (its age when the status was sent), not by its news
                age = min(max(float(values.get("progress_age_s", 0.0) or 0.0), 0.0), self.stall_s)
                self._ref = (max(now - age, self._ref[0]), self.sim_time)

    def silent(self, now: float) -> list:
        return [(n, now - h.last_beat) for n, h in self.nodes.items()
                if h.last_beat is not None and now - h.last_beat > self.beat_timeout_s]

    def culprit(self, now: float) -> str:
        """The node that holds the run up, and why (the first along the chain)."""
        for name, age in self.silent(now):
            return f"{name} is not responding (no heartbeat for {age:.1f} s: hung, stopped or dead)"
        waiting = self.sim_time
        for name in self.chain[1:]:
            h = self.nodes[name]
            progress = h.progress()
            if progress is None or progress + 0.5 * self.dt < waiting:
                at = "no sample yet" if progress is None else f"last output for t = {progress:.4f} s"
                return f"{name} makes no progress ({at}; its status: {h.message or 'none'})"
        for name in self.chain[1:]:
            h = self.nodes[name]
            if h.level >= WARN:
                return f"{name}: {h.message}"
        sim = self.nodes[self.simulator].values
        seen = ", ".join(f"{k} {sim[k]}" for k in ("republished", "past", "future", "rejected") if k in sim)
        return ("no node reports a fault (the simulator waits for a command"
                + (f"; simulator counts: {seen})" if seen else ")"))

    def check(self) -> str | None:
        """Why the run has to stop now (None while it may go on)."""
        if self._ref is None or self.finished:
            return None
        now = self.clock()
        sim = self.nodes[self.simulator]
        if not self.lockstep and now - sim.last_beat > self.beat_timeout_s:
            return self.culprit(now)
        for name in self.chain[1:]:
            h = self.nodes[name]
            if h.holds_since is not None and now - h.holds_since > self.stall_s:
                return (f"{name} has been in its safe hold for {now - h.holds_since:.1f} s "
                        f"({h.holds} safe holds): {h.message}")
        if self.lockstep:
            if now - self._ref[0] > self.stall_s:
                return (f"no progress in lockstep for {now - self._ref[0]:.1f} s at t = {self.sim_time:.4f} s: "
                        + self.culprit(now))
            return None
        if self.lost_control_at is not None and now - self.lost_control_at > self.lost_control_s:
            silent = self.silent(now)
            if silent or now - self.lost_control_at > self.beat_timeout_s + self.lost_control_s:
                return f"lost control at t = {self.sim_time:.4f} s ({sim.message}): " + self.culprit(now)
        return None

    def latched_stop(self) -> str | None:
        """The latched stops reported, with the sample time each was detected at (None: none):
        the vehicle's node (the hardware bridge's e-stop latch) first, then the chain's (the DIA's
        path-deviation stop), each named by its node."""
        found = []
        for name in self.chain:
            values = self.nodes[name].values
            cause = values.get("latched", "")
            if cause:
                at = float(values.get("latched_at", -1.0))
                who = "" if name == self.simulator else f"{name}: "
                found.append(f"{who}latched stop: {cause} (detected at t = {at:.4f} s)")
        return "; ".join(found) or None

    def latched_stop_at(self) -> float | None:
        """The sample time [s] of the first latched stop reported (None: none): from there on the
        vehicle stops while its reference goes on, and the gap is no tracking error."""
        times = [float(self.nodes[name].values.get("latched_at", -1.0)) for name in self.chain
                 if self.nodes[name].values.get("latched", "")]
        times = [t for t in times if t >= 0.0]
        return min(times) if times else None

    def holds(self) -> dict:
        """{node: safe holds} of the nodes that made any."""
        return {n: h.holds for n, h in self.nodes.items() if h.holds}
