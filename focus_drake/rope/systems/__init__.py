"""The rope scenes' Drake systems: rope state and contact sensors, the floating-gripper driver,
the robot's bimanual controller and its status words."""
