"""In-process replay of a recorded bag into one node: the node is built in this process with the
parameters of the run that recorded the bag, and every recorded message of a topic it subscribes
to goes, raw CDR in bag order, straight into its subscription callback (decoding, the node's work
and its publications through real rclpy publishers run; the DDS hops between processes do not).

Used to measure a node's cost per sample without a graph run (``scripts/bench_nodes.py``) and to
check that a node's outputs depend on its inputs alone: replayed, it publishes what the graph
recorded (``test_graph``).
"""

from __future__ import annotations

import time
from pathlib import Path

import yaml


def run_parameters(run_dir: str | Path, name: str) -> dict:
    """The parameters node ``name`` got in a graph run (its ``params/<name>.yaml``)."""
    data = yaml.safe_load((Path(run_dir) / "params" / f"{name}.yaml").read_text())
    return dict(data[name]["ros__parameters"])


def build_node(name: str, parameters: dict):
    """Node ``name`` of the stack with ``parameters``; a plant simulator starts its lockstep at k = 0
    (each recorded command then answers the sample it was recorded for). rclpy must be initialised."""
    from rclpy.parameter import Parameter

    from .composed import node_classes
    node = node_classes()[name](parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
    if name == "plant_sim_node":
        node.started = True
    return node


def read_messages(bag: str | Path) -> list:
    """(topic, raw CDR bytes) of every message of ``bag`` in log order."""
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag)]) as reader:
        return [(c.topic, bytes(raw)) for c, _, raw in reader.messages()]


def capture(node, topic: str) -> list:
    """The CDR bytes the node publishes on ``topic`` from now on (still published as well)."""
    out: list = []
    for pub in node.publishers:
        if pub.topic_name == topic:
            publish = pub.publish
            pub.publish = lambda data, publish=publish: (out.append(bytes(data)), publish(data))
    return out


def replay(node, messages: list, profiler=None) -> dict:
    """Feed ``messages`` to the node's subscriptions; returns {topic: [main-thread CPU us per
    callback]} (with ``profiler`` a cProfile.Profile enabled around each callback)."""
    callbacks = {s.topic_name: s.callback for s in node.subscriptions}
    cpu: dict[str, list] = {}
    clock = time.thread_time_ns
    for topic, raw in messages:
        callback = callbacks.get(topic)
        if callback is None:
            continue
        if profiler is not None:
            profiler.enable()
        t0 = clock()
        callback(raw)
        dt = clock() - t0
        if profiler is not None:
            profiler.disable()
        cpu.setdefault(topic, []).append(dt / 1e3)
    return cpu
