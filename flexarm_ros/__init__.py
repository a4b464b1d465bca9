"""
Flexarm: a ROS 2 emulator of a flexible two-link robot arm.

The numeric core in :mod:`flexarm_ros.core` does not depend on ROS; the ROS 2
nodes and command-line tools are thin layers around it.
"""

__version__ = '0.1.0'
