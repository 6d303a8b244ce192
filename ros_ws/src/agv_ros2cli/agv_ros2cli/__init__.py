"""agv_ros2cli: a ros2 command for environments without ros2cli."""
