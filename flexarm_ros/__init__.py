"""
Flexarm: a ROS 2 emulator of a flexible two-link robot arm.

The numeric core in :mod:`flexarm_ros.core` does not depend on ROS; the ROS 2
nodes and command-line tools are thin layers around it.
"""

__version__ = '0.1.0'


def _running_a_node():
    """Whether this process is ``python -m flexarm_ros.nodes.<name>``."""
    import sys
    argv = getattr(sys, 'orig_argv', ())
    return any(arg == '-m' and nxt.startswith('flexarm_ros.nodes.')
               for arg, nxt in zip(argv, argv[1:]))


if _running_a_node():  # the handler before the node's heavy imports (nodes.signals)
    from flexarm_ros.nodes import signals as _signals
    _signals.install()
