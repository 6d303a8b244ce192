"""agv_hw_bridge: the ATS/AGV over CANopen (bridge) and the vehicle on the bus (emulator)."""
