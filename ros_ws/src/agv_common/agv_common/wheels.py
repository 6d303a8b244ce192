"""Wheel order and joint names used in every array and JointState of the stack."""

WHEEL_ORDER = ("1L", "1R", "2L", "2R")  # front-left, front-right, rear-left, rear-right
WHEEL_JOINTS = tuple(f"wheel_{w}" for w in WHEEL_ORDER)
STEER_JOINTS = tuple(f"steer_{w}" for w in WHEEL_ORDER)
JOINT_NAMES = WHEEL_JOINTS + STEER_JOINTS
