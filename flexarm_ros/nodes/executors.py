"""
Executors and the main loop of the node executables: :func:`run`.

The executor is chosen by name (``single``, ``multi``, ``events``) from
``--executor NAME`` or :data:`EXECUTOR_ENV`; :func:`spin_until_shutdown`
spins it until the context is shut down.
"""

import inspect
import os
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import (
    ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor)
from rclpy.logging import get_logger
from rclpy.utilities import remove_ros_args

from flexarm_ros.nodes import signals

__all__ = [
    'DEFAULT_NODE_EXECUTOR',
    'EXECUTOR_ENV',
    'NODE_EXECUTORS',
    'SPIN_PERIOD',
    'make_node_executor',
    'node_executor_name',
    'run',
    'spin_until_shutdown',
]

#: Environment variable that picks the executor of :func:`run`: ``single``,
#: ``multi`` or ``events``. The ``--executor NAME`` argument of a node
#: executable (before ``--ros-args``) overrides it.
EXECUTOR_ENV = 'FLEXARM_EXECUTOR'
#: Longest wait of one ``spin_once`` in :func:`spin_until_shutdown` [s]: how
#: late a shutdown from another thread is noticed (signals wake it at once).
SPIN_PERIOD = 0.1


def _node_executors():
    table = {'single': SingleThreadedExecutor, 'multi': MultiThreadedExecutor}
    try:
        from rclpy.experimental.events_executor import EventsExecutor
    except ImportError:  # rclpy before Jazzy
        return table
    table['events'] = EventsExecutor
    return table


#: Executors of :func:`run` by name: ``single`` (rclpy's default
#: SingleThreadedExecutor), ``multi`` (MultiThreadedExecutor) and, when rclpy
#: ships it, ``events`` (the experimental EventsExecutor). Each is called with
#: ``context=``.
NODE_EXECUTORS = _node_executors()
#: The executor of :func:`run` when none is chosen: the events executor, by
#: far the fastest in ``bench/bench_graph.py`` (its per-message overhead is a
#: third of the SingleThreadedExecutor's).
DEFAULT_NODE_EXECUTOR = 'events' if 'events' in NODE_EXECUTORS else 'single'


def node_executor_name(argv=(), environ=None):
    """
    Name of the executor a node executable runs on.

    Parameters
    ----------
    argv : sequence of str
        Command-line arguments without the ROS ones: ``--executor NAME`` or
        ``--executor=NAME`` chooses (the last one given wins); the others are
        ignored.
    environ : mapping, optional
        Environment to read :data:`EXECUTOR_ENV` from when ``argv`` does not
        choose; default ``os.environ``.

    Returns
    -------
    str
        A key of :data:`NODE_EXECUTORS`; :data:`DEFAULT_NODE_EXECUTOR` when
        nothing chooses (or the variable is empty).

    Raises
    ------
    ValueError
        For a name that is not in :data:`NODE_EXECUTORS`, or ``--executor``
        without a value.

    """
    environ = os.environ if environ is None else environ
    name, where = None, None
    argv = list(argv)
    for i, arg in enumerate(argv):
        if arg == '--executor':
            if i + 1 >= len(argv):
                raise ValueError(f'--executor: expected one of {", ".join(NODE_EXECUTORS)}')
            name, where = argv[i + 1], '--executor'
        elif arg.startswith('--executor='):
            name, where = arg.split('=', 1)[1], '--executor'
    if name is None:
        name, where = environ.get(EXECUTOR_ENV, '').strip(), EXECUTOR_ENV
        if not name:
            return DEFAULT_NODE_EXECUTOR
    if name not in NODE_EXECUTORS:
        raise ValueError(f'{where}: expected one of {", ".join(NODE_EXECUTORS)}, '
                         f'got {name!r}')
    return name


def _coroutine_callbacks(node):
    """Names of the node's timer, service and subscription callbacks that are coroutines."""
    out = []
    for entity in list(node.timers) + list(node.services) + list(node.subscriptions):
        callback = getattr(entity, 'callback', None)
        if inspect.iscoroutinefunction(callback):
            out.append(getattr(callback, '__name__', repr(callback)))
    return out


def make_node_executor(name, node=None, context=None):
    """
    Build the executor ``name`` of :data:`NODE_EXECUTORS`, with ``node`` added.

    Parameters
    ----------
    name : str
        A key of :data:`NODE_EXECUTORS`.
    node : rclpy.node.Node, optional
        Added to the executor. The events executor of rclpy 7 does not run
        coroutine callbacks (it drops the coroutine): a node with such a
        callback gets ``single`` instead, and a log line says so.
    context : rclpy.context.Context, optional
        Default the node's, else rclpy's default context.

    Returns
    -------
    tuple
        ``(executor, name)``: the executor and the name of its kind.

    Raises
    ------
    ValueError
        For a name not in :data:`NODE_EXECUTORS`.

    """
    if name not in NODE_EXECUTORS:
        raise ValueError(f'executor: expected one of {", ".join(NODE_EXECUTORS)}, '
                         f'got {name!r}')
    if node is not None:
        context = context or node.context
        if name == 'events':
            coroutines = _coroutine_callbacks(node)
            if coroutines:
                node.get_logger().info(
                    f'events executor: {", ".join(coroutines)} are coroutines, which it does '
                    f'not run; using the single-threaded executor')
                name = 'single'
    executor = NODE_EXECUTORS[name](context=context or rclpy.get_default_context())
    if node is not None:
        executor.add_node(node)
    return executor, name


def spin_until_shutdown(executor, context, stop=None, period=SPIN_PERIOD):
    """
    Spin ``executor`` until ``context`` is shut down (or ``stop`` is set).

    ``spin_once`` in a loop rather than ``spin()``: the events executor's
    ``spin()`` keeps a core busy while idle and does not return when the
    context is shut down from elsewhere; ``spin_once`` sleeps until an event
    or ``period``. SIGINT and SIGTERM shut the context down (rclpy's signal
    handlers, or the events executor's own), which ends the loop.

    Parameters
    ----------
    executor : rclpy.executors.Executor
        Any executor of :data:`NODE_EXECUTORS`.
    context : rclpy.context.Context
        The context whose shutdown ends the loop.
    stop : threading.Event, optional
        Also ends the loop when set (from another thread).
    period : float
        Longest wait of one ``spin_once`` [s].

    Raises
    ------
    rclpy.executors.ExternalShutdownException
        When the executor notices the shutdown first (as ``rclpy.spin`` does).

    """
    spin_once = executor.spin_once
    ok = context.ok
    if stop is None:
        while ok():
            spin_once(timeout_sec=period)
        return
    is_set = stop.is_set
    while ok() and not is_set():
        spin_once(timeout_sec=period)


def run(node_class, args=None):
    """
    Run one node until shutdown: the ``main()`` of every executable.

    The node spins on the executor of :func:`node_executor_name` (default
    :data:`DEFAULT_NODE_EXECUTOR`) until SIGINT, SIGTERM or another shutdown
    of the context; then it is destroyed and rclpy shut down. A signal at any
    moment, startup included, ends it cleanly with status 0
    (:mod:`flexarm_ros.nodes.signals`).

    Parameters
    ----------
    node_class : type
        A :class:`FlexarmNode` subclass, built without arguments.
    args : list of str, optional
        Command-line arguments (default ``sys.argv``): ``--executor NAME`` and
        the ROS arguments (``--ros-args ...``) for ``rclpy.init``.

    Returns
    -------
    int
        0 (also after SIGINT or SIGTERM); 1 when the parameters were invalid
        (the reason is logged); 2 for an unknown executor (nothing is started).

    """
    signals.install()
    argv = list(sys.argv if args is None else args)
    logger = get_logger(node_class.__name__)
    node = None
    executor = None
    context = None
    status = 0
    try:
        signals.begin()
        try:
            name = node_executor_name(remove_ros_args(argv))
        except ValueError as exc:
            logger.fatal(str(exc))
            return 2
        rclpy.init(args=argv, context=rclpy.get_default_context())
        context = rclpy.get_default_context()
        node = node_class()
        executor, _ = make_node_executor(name, node)
        signals.set_phase('spinning')
        if signals.received() is None:
            spin_until_shutdown(executor, node.context)
    except (signals.Interrupted, KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:
        if not _interrupted(context):
            logger.fatal(f'invalid parameters: {exc}')
            status = 1
    except Exception:  # noqa: B902 -- a signal shut the context down under the constructor
        if not _interrupted(context):
            raise
    finally:
        signals.set_phase('stopping')
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def _interrupted(context):
    """Whether a signal ended the startup (its handler ran, or rclpy's shut the context)."""
    return signals.received() is not None or (context is not None and not context.ok())
