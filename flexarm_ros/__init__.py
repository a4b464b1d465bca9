"""
Flexarm: a ROS 2 emulator of a flexible two-link robot arm.

The numeric core in :mod:`flexarm_ros.core` does not depend on ROS; the ROS 2
nodes and command-line tools are thin layers around it.
"""

__version__ = '0.1.0'


#: The node executables (console scripts), whose signal handler is installed here.
_NODE_SCRIPTS = ('plant', 'observer', 'controller', 'monitor', 'injector', 'recorder')


def _running_a_node():
    """Whether this process is a node executable (``plant``, ``python -m flexarm_ros.nodes.X``)."""
    import os
    import sys
    argv = getattr(sys, 'orig_argv', ())
    if any(arg == '-m' and nxt.startswith('flexarm_ros.nodes.')
           for arg, nxt in zip(argv, argv[1:])):
        return True
    return bool(sys.argv) and os.path.basename(sys.argv[0]) in _NODE_SCRIPTS


if _running_a_node():  # the handler before the node's heavy imports (nodes.signals)
    from flexarm_ros.nodes import signals as _signals
    _signals.install()
