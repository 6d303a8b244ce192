#!/usr/bin/env python3
"""Benchmark: simulated seconds per wall second of the plant core alone, and of plant_sim_node in
lockstep (separate process, real DDS) with a trivial responder. Run: scripts/agv bench plant
"""

import subprocess
import time

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from agv_common import qos, topics
from agv_common.paths import node_executable
from agv_msgs.msg import ActuatorCommand
from agv_plant_sim.plant import Plant, PlantSettings
from agv_vehicle import load_vehicle_params


def core(seconds=20.0):
    plant = Plant(load_vehicle_params(), PlantSettings())
    plant.reset(body_velocity=(5.0, 0.0, 0.3))
    n = int(seconds * 400)
    t0 = time.perf_counter()
    for k in range(n):
        plant.step(np.full(4, 3.0), np.full(4, 0.05 * np.sin(k / 100)))
    wall = time.perf_counter() - t0
    print(f"plant core ({plant.substeps} substeps): {seconds / wall:.1f} simulated s per wall s "
          f"({wall / n * 1e6:.1f} us per 2.5 ms step)")


def node(seconds=10.0):
    proc = subprocess.Popen([node_executable("agv_plant_sim", "plant_sim_node"), "--ros-args", "-p",
                             "initial_velocity:=[3.0, 0.0, 0.0]"], stderr=subprocess.DEVNULL)
    rclpy.init()
    n = int(seconds * 400)
    try:
        nd = rclpy.create_node("bench_responder")
        pub = nd.create_publisher(ActuatorCommand, topics.ACTUATOR_COMMAND, qos.CONTROL)
        nd.create_subscription(Clock, topics.CLOCK, lambda m: None, qos.CLOCK)
        count = [0, None]

        def answer(js):
            if count[0] == 0:
                count[1] = time.perf_counter()
            count[0] += 1
            cmd = ActuatorCommand()
            cmd.header.stamp = js.header.stamp
            pub.publish(cmd)

        nd.create_subscription(JointState, topics.JOINT_STATES, answer, qos.CONTROL)
        ex = SingleThreadedExecutor()
        ex.add_node(nd)
        end = time.monotonic() + 120
        while count[0] < n and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.1)
        wall = time.perf_counter() - count[1]
        print(f"plant_sim_node lockstep + responder (2 processes): {count[0] / 400 / wall:.2f} simulated "
              f"s per wall s over {count[0]} samples")
    finally:
        rclpy.try_shutdown()
        proc.terminate()
        proc.wait(timeout=10)


if __name__ == "__main__":
    core()
    node()
