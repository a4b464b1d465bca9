"""
The orchestrator's own ROS side: a context, an executor on it and the thread that spins it.

A :class:`Spinner` initializes a context of its own (no signal handlers:
SIGINT and SIGTERM are the orchestrator's,
:func:`~flexarm_ros.orchestrator.run.interrupt_on_signals`),
builds the executor of :attr:`RunOptions.executor
<flexarm_ros.orchestrator.options.RunOptions.executor>` and spins it in a
thread that also hands the collector its batches every
:data:`~flexarm_ros.orchestrator.collection.DRAIN_PERIOD`. The collector, the
in-process nodes and an in-process recorder are nodes of that executor.
"""

import os
import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions

from flexarm_ros.nodes.common import DEFAULT_NODE_EXECUTOR, NODE_EXECUTORS
from flexarm_ros.orchestrator.collection import DRAIN_PERIOD
from flexarm_ros.orchestrator.graph import node_class, OrchestratorError

__all__ = ['DEFAULT_EXECUTOR', 'EXECUTORS', 'Spinner', 'make_executor']

#: Executors by name (those of the node executables): ``single``
#: (SingleThreadedExecutor), ``multi`` (MultiThreadedExecutor) and, when rclpy
#: has it, ``events`` (the experimental EventsExecutor).
EXECUTORS = NODE_EXECUTORS
#: Executor of the in-process graph and of the collector: the fastest of
#: :data:`EXECUTORS` measured by ``bench/bench_graph.py``.
DEFAULT_EXECUTOR = DEFAULT_NODE_EXECUTOR


def make_executor(name, context):
    """Build the executor ``name`` of :data:`EXECUTORS` on ``context``."""
    try:
        factory = EXECUTORS[name]
    except KeyError:
        raise ValueError(f'executor: expected one of {", ".join(EXECUTORS)}, '
                         f'got {name!r}') from None
    return factory(context=context)


class Spinner:
    """
    The orchestrator's context and executor, spun in a thread.

    Parameters
    ----------
    options : flexarm_ros.orchestrator.options.RunOptions
        ``executor``, ``domain_id``; in process without ``output`` the nodes
        log errors only.
    env : dict
        The nodes' environment (:func:`~flexarm_ros.orchestrator.graph.ros_environment`):
        its discovery range is this process's too, unless already set.

    Attributes
    ----------
    context : rclpy.context.Context
    executor : rclpy.executors.Executor
    nodes : list of rclpy.node.Node
        The nodes added, destroyed by :meth:`close`.
    errors : list of Exception
        What the spin thread raised (reported by the run's check).

    """

    def __init__(self, options, env):
        self.context = Context()
        kwargs = {'context': self.context,
                  'signal_handler_options': SignalHandlerOptions.NO}
        if options.mode == 'in-process' and options.output is None:
            # quiet: the in-process nodes log errors only
            kwargs['args'] = ['flexarm-run', '--ros-args', '--log-level', 'error']
        if options.domain_id is not None:
            kwargs['domain_id'] = int(options.domain_id)
        elif os.environ.get('ROS_DOMAIN_ID'):
            kwargs['domain_id'] = int(os.environ['ROS_DOMAIN_ID'])
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE',
                              env['ROS_AUTOMATIC_DISCOVERY_RANGE'])
        rclpy.init(**kwargs)
        self.executor = make_executor(options.executor, self.context)
        self.nodes = []
        self.errors = []
        self._stop = threading.Event()
        self._thread = None

    def add(self, node):
        """Add ``node`` to the executor; returns it."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def add_node(self, name, params_file, namespace):
        """
        Build the node ``name`` of the graph on this context and add it.

        Raises
        ------
        OrchestratorError
            When its constructor fails (bad parameters...).

        """
        args = ['--ros-args', '--params-file', os.fspath(params_file), '-r',
                f'__ns:={namespace}']
        try:
            node = node_class(name)(context=self.context, cli_args=args)
        except Exception as exc:  # noqa: B902 - any failure of a node constructor
            raise OrchestratorError(f'node {name} failed to start: '
                                    f'{type(exc).__name__}: {exc}') from exc
        return self.add(node)

    def start(self, collector):
        """Spin in a thread, draining ``collector`` every :data:`DRAIN_PERIOD`."""
        self._thread = threading.Thread(target=self._spin, args=(collector,),
                                        name='flexarm-run-spin', daemon=True)
        self._thread.start()

    @property
    def spinning(self):
        """Whether the spin thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def _spin(self, collector):
        # spin_once in a loop, not spin(): EventsExecutor.spin() busy-waits (100 % of a
        # core when idle, rclpy 7.1) and does not return on shutdown from another thread.
        executor, context, stop = self.executor, self.context, self._stop
        next_drain = 0.0
        try:
            while not stop.is_set() and context.ok():
                executor.spin_once(timeout_sec=DRAIN_PERIOD)
                now = time.monotonic()
                if now >= next_drain:
                    next_drain = now + DRAIN_PERIOD
                    with collector.lock:
                        collector.drain()
        except ExternalShutdownException:
            pass
        except Exception as exc:  # noqa: B902 - reported by the run's check
            self.errors.append(exc)

    def close(self):
        """Stop the thread, shut the executor and the context down, destroy the nodes."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for node in self.nodes:
            try:
                self.executor.remove_node(node)
            except Exception:  # noqa: B902 - best effort at shutdown
                pass
        try:
            self.executor.shutdown(timeout_sec=5.0)
        except Exception:  # noqa: B902
            pass
        rclpy.try_shutdown(context=self.context)
        for node in self.nodes:
            try:
                node.destroy_node()
            except Exception:  # noqa: B902
                pass
