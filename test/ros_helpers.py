"""
Utilities for the launch-free node tests.

:func:`isolate_dds` gives the test process a DDS domain of its own (1..101, as
``.ci/run`` does, unless one is already set) that stays on this machine.
:class:`RosHarness` owns a fresh ``rclpy`` context and an executor spinning in
a background thread; :func:`wait_for` is the bounded wait used instead of
sleeping; :class:`Recorder` is a test-side node that records messages.
"""

import os
import threading
import time
import traceback

import rclpy
from rclpy.context import Context
from rclpy.executors import (
    ExternalShutdownException, ShutdownException, SingleThreadedExecutor)
from rclpy.node import Node
from rclpy.parameter_client import AsyncParameterClient

__all__ = ['Recorder', 'RosHarness', 'isolate_dds', 'wait_for']


def isolate_dds():
    """
    Put the process on a DDS domain of its own, reachable from this machine only.

    Keeps a ``ROS_DOMAIN_ID`` set by the caller (``.ci/run`` exports one);
    otherwise picks ``1 + pid % 101`` (1..101, the ids that are safe on Linux).
    Returns the domain id.
    """
    if not os.environ.get('ROS_DOMAIN_ID'):
        os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 101)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    return int(os.environ['ROS_DOMAIN_ID'])


def wait_for(condition, timeout, message=None, interval=0.002):
    """
    Poll ``condition()`` until it is truthy, at most ``timeout`` seconds.

    Returns the truthy value; raises ``AssertionError`` naming ``message`` (or
    the condition) on timeout.
    """
    deadline = time.monotonic() + timeout
    while True:
        result = condition()
        if result:
            return result
        if time.monotonic() >= deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for '
                                 f'{message or getattr(condition, "__name__", condition)}')
        time.sleep(interval)


class RosHarness:
    """
    A fresh rclpy context with an executor spinning in a background thread.

    Parameters
    ----------
    executor_class : type
        ``SingleThreadedExecutor`` (default) or ``MultiThreadedExecutor``.

    """

    def __init__(self, executor_class=SingleThreadedExecutor):
        isolate_dds()
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = executor_class(context=self.context)
        self.nodes = []
        self.errors = []
        self._stopping = False
        self._thread = threading.Thread(target=self._spin, name='ros-spin', daemon=True)
        self._thread.start()

    def _spin(self):
        # spin_once in a loop, so that an exception raised by one callback is
        # recorded (see check()) without stopping the executor for later tests
        while self.context.ok() and not self._stopping:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except (ExternalShutdownException, ShutdownException):
                break
            except Exception as exc:  # noqa: B902 - reported by check()
                exc.formatted = traceback.format_exc()
                self.errors.append(exc)

    def add(self, node):
        """Spin ``node`` in the harness' executor; returns it."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name, **kwargs):
        """Create, add and return a plain test-side node."""
        return self.add(Node(name, context=self.context, **kwargs))

    def remove(self, node):
        """
        Stop spinning ``node`` and destroy it once the spin thread waits without it.

        Destroying a node while the executor builds a wait set with it raises
        ``InvalidHandle`` in the spin thread; two tasks run one after the other
        show that the executor has started a wait on its new node list.
        """
        self.executor.remove_node(node)
        for _ in range(2):
            task = self.executor.create_task(lambda: None)
            wait_for(task.done, 5.0, 'the executor to drop the node')
        if node in self.nodes:
            self.nodes.remove(node)
        node.destroy_node()

    def check(self):
        """Raise the first exception a callback raised in the executor thread."""
        if self.errors:
            exc = self.errors[0]
            self.errors.clear()
            raise AssertionError(f'a callback raised:\n{getattr(exc, "formatted", exc)}')
        return True

    def result(self, future, timeout=10.0):
        """Wait for a future completed by the executor and return its result."""
        wait_for(lambda: future.done() or self.errors, timeout, 'a service response')
        self.check()
        return future.result()

    def parameter_client(self, client_node, target):
        """Return an ``AsyncParameterClient`` of ``target`` (a node or its fqn), services up."""
        name = target if isinstance(target, str) else target.get_fully_qualified_name()
        client = AsyncParameterClient(client_node, name)
        wait_for(client.services_are_ready, 10.0, f'the parameter services of {name}')
        return client

    def shutdown(self):
        """
        Stop the spin thread and the executor, destroy the nodes, shut the context down.

        In the order a node process ends (:func:`flexarm_ros.nodes.executors.run`).
        """
        self._stopping = True
        self._thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=5.0)
        for node in list(self.nodes):
            node.destroy_node()
        self.nodes.clear()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=5.0)


class Recorder(Node):
    """
    A test-side node recording the messages of some topics, thread-safely.

    Parameters
    ----------
    context : rclpy.context.Context
    topics : dict
        ``{key: (msg_type, topic, qos)}``; the messages go to ``self.messages[key]``.
    name : str
    **kwargs
        Passed to ``Node`` (e.g. ``namespace``).

    """

    def __init__(self, context, topics, name='recorder', **kwargs):
        super().__init__(name, context=context, **kwargs)
        self.lock = threading.Lock()
        self.messages = {key: [] for key in topics}
        self.subscriptions_by_key = {}
        for key, (msg_type, topic, qos) in topics.items():
            self.subscriptions_by_key[key] = self.create_subscription(
                msg_type, topic, self._recorder(key), qos)

    def _recorder(self, key):
        def callback(msg):
            with self.lock:
                self.messages[key].append(msg)
        return callback

    def get(self, key):
        """Return a copy of the messages recorded for ``key``."""
        with self.lock:
            return list(self.messages[key])

    def count(self, key):
        """Return the number of messages recorded for ``key``."""
        with self.lock:
            return len(self.messages[key])

    def clear(self):
        """Forget everything recorded."""
        with self.lock:
            for msgs in self.messages.values():
                msgs.clear()
