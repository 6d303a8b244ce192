"""composed_graph: every node of the stack in one process on one EventsExecutor (the ROS 2
composition pattern). Same node classes and parameter files as the separate processes; the DDS
hops stay, but the process wake-ups and the per-process executors go, which is the lever for speed on
two cores. Parameters: pass every node's params file with ``--ros-args --params-file``; the node
list is given by the ``--nodes`` argument before ``--ros-args``.
"""

from __future__ import annotations

import sys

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
    names = []
    if "--nodes" in argv:
        i = argv.index("--nodes")
        names = argv[i + 1].split(",")
        del argv[i:i + 2]
    classes = node_classes()
    return run_nodes([classes[name] for name in names or list(classes)], argv)


if __name__ == "__main__":
    raise SystemExit(main())
