"""Message <-> numpy conversion at the edge of the nodes (cores never see messages).

Each ``*_to_arrays`` function validates what it reads (length, finiteness, joint names) and raises
:class:`MessageError` with a reason a node can log and count.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from builtin_interfaces.msg import Time

from .wheels import JOINT_NAMES, STEER_JOINTS, WHEEL_JOINTS


class MessageError(ValueError):
    """An incoming message is malformed (wrong length, non-finite, unknown names)."""


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def ns_to_s(ns: int) -> float:
    return ns * 1e-9


def s_to_ns(t: float) -> int:
    return int(round(t * 1e9))


def finite_array(name: str, values, length: int | None = None) -> np.ndarray:
    """``values`` as a new (writable, contiguous) float array, checked for length and finiteness.

    A copy, not a view of the message buffer: decoded wire arrays are read-only views, and a
    read-only array would make a compiled kernel compile a second variant on its first call."""
    arr = np.array(values, dtype=float)
    if length is not None and arr.shape != (length,):
        raise MessageError(f"'{name}' has {arr.size} elements, expected {length}")
    if not np.isfinite(arr).all():
        raise MessageError(f"'{name}' is not finite: {arr.tolist()}")
    return arr


def joint_state_to_arrays(msg) -> dict:
    """Split an 8-joint JointState (a :class:`agv_common.cdr_layout.Decoded`) into wheel
    angle/speed and steer angle/rate arrays (wheel order).

    Joint order in the message may differ; names must be exactly the eight known ones.
    """
    names = tuple(msg["name"])
    index = _joint_index(names)
    pos = finite_array("joint_states.position", msg["position"], len(names))
    vel = finite_array("joint_states.velocity", msg["velocity"], len(names))
    w, s = index
    return {"wheel_angle": pos[w], "omega": vel[w], "delta": pos[s], "delta_rate": vel[s]}


@functools.lru_cache(maxsize=8)
def _joint_index(names: tuple):
    """(wheel, steer) index arrays of the joints in a message's name order (cached per order)."""
    if sorted(names) != sorted(JOINT_NAMES):
        unknown = sorted(set(names) - set(JOINT_NAMES))
        missing = sorted(set(JOINT_NAMES) - set(names))
        raise MessageError(f"joint names do not match the AGV's: unknown {unknown}, missing {missing}")
    index = {n: i for i, n in enumerate(names)}
    return np.array([index[n] for n in WHEEL_JOINTS]), np.array([index[n] for n in STEER_JOINTS])


def yaw_to_quaternion(psi: float):
    """(x, y, z, w) of a rotation by ``psi`` about z."""
    return 0.0, 0.0, math.sin(0.5 * psi), math.cos(0.5 * psi)


def quaternion_to_yaw(q) -> float:
    """Yaw of a geometry_msgs/Quaternion (planar: roll and pitch ignored)."""
    return yaw_of_quaternion(q.x, q.y, q.z, q.w)


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def odometry_to_arrays(msg) -> dict:
    """Planar pose (x, y, psi) [world] and body twist (vx, vy, r) of a nav_msgs/Odometry (a
    :class:`agv_common.cdr_layout.Decoded`), checked finite."""
    twist = finite_array("odometry twist (vx, vy, r)", [msg["twist.twist.linear.x"], msg["twist.twist.linear.y"],
                                                        msg["twist.twist.angular.z"]])
    return {"pose": planar_pose_of(msg), "twist": twist}


def planar_pose_of(msg, prefix: str = "pose.pose.") -> np.ndarray:
    """(x, y, psi) of the geometry_msgs/Pose at ``prefix`` of a Decoded message, checked finite."""
    values = finite_array(f"{prefix}(position x, y, orientation x, y, z, w)",
                          [msg[prefix + p] for p in ("position.x", "position.y", "orientation.x",
                                                     "orientation.y", "orientation.z", "orientation.w")])
    return np.array([values[0], values[1], yaw_of_quaternion(*values[2:6])])
