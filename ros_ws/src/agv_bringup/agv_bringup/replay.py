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

import numpy as np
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


# (node, the output compared, its type) of :func:`compare_with_bag`.
REPLAYED_OUTPUTS = (("plant_sim_node", "/agv/sim/ground_truth", "nav_msgs/msg/Odometry"),
                    ("estimator_node", "/agv/state_estimate", "nav_msgs/msg/Odometry"),
                    ("trajectory_node", "/agv/reference", "agv_msgs/msg/ReferenceState"),
                    ("dia_node", "/agv/wheel_references", "agv_msgs/msg/WheelReferences"),
                    ("servo_node", "/agv/actuator_command", "agv_msgs/msg/ActuatorCommand"))


def compare_with_bag(bag: str | Path, run_dir: str | Path, outputs=REPLAYED_OUTPUTS) -> dict:
    """Replay ``bag`` into each node of ``outputs`` (built with the parameters of ``run_dir``, the
    run that recorded it) and compare what it publishes with what the bag holds, stamp by stamp and
    bit for bit. Returns {node: (recorded, compared, differing, first differing stamp [ns] or None)}.
    rclpy must be initialised. Shows that a refactor left a node's arithmetic alone: record a bag
    before, replay it after."""
    from agv_common import wire
    from agv_common.testing import message_class
    messages = read_messages(bag)
    out = {}
    for name, topic, type_name in outputs:
        node = build_node(name, run_parameters(run_dir, name))
        published = capture(node, topic)
        replay(node, messages)
        node.destroy_node()
        decoder = wire.LayoutDecoder(message_class(type_name))
        recorded = {m.stamp_ns: m.floats for m in (decoder.decode(raw) for t, raw in messages if t == topic)}
        mine = {m.stamp_ns: m.floats for m in map(decoder.decode, published)}
        common = sorted(set(recorded) & set(mine))
        differ = [s for s in common if not np.array_equal(recorded[s], mine[s])]
        out[name] = (len(recorded), len(common), len(differ), differ[0] if differ else None)
    return out
