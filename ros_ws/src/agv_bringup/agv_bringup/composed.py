"""composed_graph: nodes of the stack in one process on one EventsExecutor (the ROS 2 composition
pattern). Same node classes and parameter files as the separate processes. Parameters: pass every
node's params file with ``--ros-args --params-file``; the node list is given by ``--nodes``
before ``--ros-args`` (default: every node).

Between the nodes of the process the DDS hops stay, except on the topics given by
``--local-links T1,T2,...``: those the publisher hands to the process's own subscriptions by a
direct call (agv_common.wire.LocalLinks); and each topic of ``--shared-inputs T1,...`` (published
by another process) is taken once and handed to all its subscriptions here. ``scripts/agv run
--layout chain`` starts the control chain so: estimator, DIA and servos in one process, the
estimate and the wheel references linked, the joint states shared, so a sample wakes the chain
once instead of three times.

The nodes are made downstream first (CREATION_ORDER): a message reaches its subscriptions in the
order they were made, so the servos keep the joint states before the estimator's callback runs the
chain down to them, and the recorder stores a message before the chain answers it.
"""

from __future__ import annotations

import sys

from agv_common import wire
from agv_common.node import run_nodes


def node_classes():
    from agv_bringup.recorder import RecorderNode
    from agv_dia.node import DiaNode
    from agv_estimation.node import EstimatorNode
    from agv_plant_sim.node import PlantSimNode
    from agv_servos.node import ServoNode
    from agv_trajectory.node import TrajectoryNode
    from agv_hw_bridge.node import HwBridgeNode
    return {"recorder_node": RecorderNode, "plant_sim_node": PlantSimNode, "estimator_node": EstimatorNode,
            "trajectory_node": TrajectoryNode, "dia_node": DiaNode, "servo_node": ServoNode,
            "hw_bridge_node": HwBridgeNode}


# Downstream first (see the module's text).
CREATION_ORDER = ("recorder_node", "servo_node", "dia_node", "estimator_node", "trajectory_node", "plant_sim_node",
                  "hw_bridge_node")


def main(argv=None):
    argv = list(sys.argv if argv is None else argv)
    names = _take_list(argv, "--nodes")
    wire.link_locally(_take_list(argv, "--local-links"), _take_list(argv, "--shared-inputs"))
    classes = node_classes()
    unknown = set(names) - set(classes)
    if unknown:
        raise SystemExit(f"composed_graph: unknown nodes {sorted(unknown)}; known: {', '.join(CREATION_ORDER)}")
    ordered = [name for name in CREATION_ORDER if name in (names or classes)]
    return run_nodes([classes[name] for name in ordered], argv)


def _take_list(argv: list, flag: str) -> list:
    """The comma-separated values after ``flag`` (removed from ``argv``; [] when absent)."""
    if flag not in argv:
        return []
    i = argv.index(flag)
    if i + 1 >= len(argv):
        raise SystemExit(f"composed_graph: {flag} needs a comma-separated list")
    values = argv[i + 1].split(",")
    del argv[i:i + 2]
    return values


if __name__ == "__main__":
    raise SystemExit(main())
