"""
The rclpy node suite: plant, observer, controller and monitor.

Each module holds one executable (``ros2 run flexarm_ros <name>``), a thin
wrapper around the step functions of :mod:`flexarm_ros.core`; the pieces they
share are in :mod:`.base` (the base node), :mod:`.params` (parameters from
:mod:`flexarm_ros.schema`), :mod:`.executors` (the main loop), :mod:`.events` and
:mod:`.paramfile`, re-exported by :mod:`.common`.
"""
