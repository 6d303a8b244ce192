"""The per-hop latency table of a run (agv_common.hops): each subscription's DDS source-to-reception
latency, with the node that publishes the topic and whether the hop crosses the link between the
two hosts of a --split run."""

from __future__ import annotations

from dataclasses import dataclass

from agv_common.hops import parse_summary


@dataclass(frozen=True)
class Hop:
    topic: str
    publisher: str
    subscriber: str
    crosses_link: bool
    p50_us: float
    p99_us: float
    max_us: float


def hop_rows(hops_by_node: dict, links_by_node: dict, host_of: dict) -> list:
    """``hops_by_node`` {node: HopMeter summary}, ``links_by_node`` {node: {(topic, '>'|'<'): n}}
    (the nodes' own endpoints, from their heartbeats), ``host_of`` {node: host}: one Hop per
    subscription measured, in topic order. A topic with several publishers names them all."""
    publishers: dict[str, list] = {}
    for node, links in links_by_node.items():
        for (topic, sep) in links:
            if sep == ">":
                publishers.setdefault(topic, []).append(node)
    rows = []
    for node, summary in hops_by_node.items():
        for topic, (p50, p99, mx) in parse_summary(summary).items():
            pubs = sorted(publishers.get(topic, ["?"]))
            crosses = any(host_of.get(p) not in (None, host_of.get(node)) for p in pubs)
            rows.append(Hop(topic, "+".join(pubs), node, crosses, p50, p99, mx))
    return sorted(rows, key=lambda h: (h.topic, h.subscriber))


def format_rows(rows: list, host_of: dict) -> list:
    """Text lines of the table (for the run's report)."""
    lines = [f"{'topic':24s} {'publisher -> subscriber':36s} {'hosts':16s} {'p50':>8s} {'p99':>8s} {'max':>8s} us"]
    for h in rows:
        hosts = f"{host_of.get(h.publisher.split('+')[0], '?')} -> {host_of.get(h.subscriber, '?')}"
        lines.append(f"{h.topic:24s} {h.publisher + ' -> ' + h.subscriber:36s} {hosts:16s} "
                     f"{h.p50_us:8.0f} {h.p99_us:8.0f} {h.max_us:8.0f}" + ("  (across the link)" if h.crosses_link else ""))
    return lines
