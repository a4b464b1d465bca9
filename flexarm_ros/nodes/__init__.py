"""
The rclpy node suite: plant, observer, controller and monitor.

Each module holds one executable (``ros2 run flexarm_ros <name>``), a thin
wrapper around the step functions of :mod:`flexarm_ros.core`; the pieces they
share (topic names, QoS, stamps, parameter declarations) are in :mod:`.common`.
"""
