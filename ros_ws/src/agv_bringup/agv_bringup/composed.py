"""composed_graph: nodes of the stack in one process on one EventsExecutor (the ROS 2 composition
pattern). Same node classes and parameter files as the separate processes. Parameters: pass every
node's params file with ``--ros-args --params-file``; the node list is given by ``--nodes``
before ``--ros-args`` (default: every node).

Between the nodes of the process the DDS hops stay, except on the topics given by
``--local-links T1,T2,...``: those the publisher hands to the process's own subscriptions by a
direct call (agv_common.wire.LocalLinks). ``scripts/agv run --layout chain`` starts the control
chain so: estimator, DIA and servos in one process, the estimate and the wheel references
linked, so a sample wakes the chain once instead of three times.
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
    return {"recorder_node": RecorderNode, "plant_sim_node": PlantSimNode, "estimator_node": EstimatorNode,
            "trajectory_node": TrajectoryNode, "dia_node": DiaNode, "servo_node": ServoNode}


def main(argv=None):
    argv = list(sys.argv if argv is None else argv)
    names = _take_list(argv, "--nodes")
    wire.link_locally(_take_list(argv, "--local-links"))
    classes = node_classes()
    return run_nodes([classes[name] for name in names or list(classes)], argv)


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
