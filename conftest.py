"""Test-session set-up shared by every package: keep DDS traffic of the tests on this machine and
in a domain of their own, so a graph running beside the tests does not cross-talk with them."""

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
