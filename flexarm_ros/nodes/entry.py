"""
Entry points of the node executables, light enough to install the signal handler first.

The console scripts (``plant``, ``observer``, ``controller``, ``monitor``,
``injector``, ``recorder``, ``markers``) point here: :func:`run_node` installs
:mod:`flexarm_ros.nodes.signals` before the node module (rclpy, numpy, numba)
is imported, so that a SIGINT or SIGTERM at any moment of the startup ends
the process cleanly with status 0.
"""

import importlib

from flexarm_ros.nodes import signals

__all__ = ['controller', 'injector', 'markers', 'monitor', 'observer', 'plant', 'recorder',
           'run_node']


def run_node(name, args=None):
    """Import ``flexarm_ros.nodes.<name>`` with the signal handler installed; run its main."""
    signals.install()
    try:
        # imported while the handler only records (a signal raised into an extension
        # module's import turns into its ImportError), then acted upon
        module = importlib.import_module(f'flexarm_ros.nodes.{name}')
        signals.begin()
    except signals.Interrupted:
        return 0
    return module.main(args)


def plant(args=None):
    """``ros2 run flexarm_ros plant``."""
    return run_node('plant', args)


def observer(args=None):
    """``ros2 run flexarm_ros observer``."""
    return run_node('observer', args)


def controller(args=None):
    """``ros2 run flexarm_ros controller``."""
    return run_node('controller', args)


def monitor(args=None):
    """``ros2 run flexarm_ros monitor``."""
    return run_node('monitor', args)


def injector(args=None):
    """``ros2 run flexarm_ros injector``."""
    return run_node('injector', args)


def recorder(args=None):
    """``ros2 run flexarm_ros recorder``."""
    return run_node('recorder', args)


def markers(args=None):
    """``ros2 run flexarm_ros markers``."""
    return run_node('markers', args)
