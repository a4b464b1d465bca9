"""
The base node of the suite, :class:`FlexarmNode`: namespace, declared parameters, diagnostics.

Every process that imports it (the nodes, the orchestrator, the tests) gets
the suite's Fast DDS profile before it creates its first participant
(:func:`flexarm_ros.contract.dds.use_dds_profile`).
"""

import inspect
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from flexarm_ros.contract.dds import use_dds_profile
from flexarm_ros.contract.diagnostics import connected_message, diagnostic_array
from flexarm_ros.contract.topics import DIAGNOSTICS_QOS, NAMESPACE, Topics, VIZ_TOPICS
from flexarm_ros.core.sampling import PeriodSampler
from flexarm_ros.nodes.drain import Drained

__all__ = ['FlexarmNode', 'ViewerCopy', 'steady_clock']

use_dds_profile()


def steady_clock():
    """Return a wall (steady) clock for timers that must not follow simulated time."""
    return Clock(clock_type=ClockType.STEADY_TIME)


class ViewerCopy:
    """
    The viewer copy of one of the node's topics (:data:`~flexarm_ros.contract.topics.VIZ_TOPICS`).

    Publishes the first sample of each period of ``1 / viz_rate`` of sim time
    (the node's ``viz_rate``, read at each sample; 0: none), with the type and
    QoS of the full topic.

    Parameters
    ----------
    node : FlexarmNode
        A node with the ``viz_rate`` setting.
    msg_type : type
        The full topic's message type.
    topic : str
        The full topic (a key of ``VIZ_TOPICS``).
    qos : rclpy.qos.QoSProfile
        The full topic's QoS.

    """

    def __init__(self, node, msg_type, topic, qos):
        self.publisher = node.create_publisher(msg_type, VIZ_TOPICS[topic], qos)
        self.sampler = PeriodSampler()
        self.values = node.param_values

    def publish(self, ns, message):
        """Publish ``message`` (bytes or message) of the sample stamped ``ns`` if it is due."""
        if self.sampler.due(ns, self.values['viz_rate']):
            self.publisher.publish(message)


class FlexarmNode(Node):
    """
    A node of the suite: namespace, declared parameters and diagnostics.

    Parameters
    ----------
    node_name : str
    component : str
        Suffix of the node's diagnostic status name.
    sim_time : bool
        Default of ``use_sim_time``. The loop nodes (plant, observer,
        controller, monitor) take their time from the stamps of their inputs
        and default to False, so that they do not subscribe to ``/clock``
        (a 1 kHz stream); the injector and the recorder default to True.
    **kwargs
        Passed to ``rclpy.node.Node`` (``context``, ``cli_args``,
        ``parameter_overrides``, ``namespace``...); the namespace defaults to
        :data:`NAMESPACE`.

    Notes
    -----
    ``use_sim_time`` given as an override (on the command line, in a
    parameter file or in ``parameter_overrides``) wins over ``sim_time``.
    Subclasses declare their parameters with :meth:`declare_specs`, build
    their state, then call :meth:`enable_parameter_validation`; live changes
    are checked by each :class:`ParamSpec`, then by :meth:`validate_parameters`
    on the merged values, and applied by :meth:`apply_parameters` once rclpy
    has stored them.

    """

    def __init__(self, node_name, component, sim_time=True, **kwargs):
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__(node_name, **kwargs)
        overrides = getattr(self, '_parameter_overrides', {})
        if 'use_sim_time' not in overrides and sim_time:
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        self.param_specs = {}
        self.param_values = {}
        self._throttle = {}
        self.status_name = f'{self.get_fully_qualified_name()}: {component}'
        self.hardware_id = self.get_namespace().strip('/') or NAMESPACE
        self.diagnostics_publisher = self.create_publisher(
            DiagnosticArray, Topics.DIAGNOSTICS, DIAGNOSTICS_QOS)

    def unmatched_endpoints(self):
        """
        Return the node's topics in its namespace whose links are not all matched yet.

        A subscription (an input of the node) without a matched publisher, or
        with fewer than the graph knows of; a publisher with fewer matched
        subscribers than the graph knows of. A sample published before both
        sides of a link have matched is not delivered: the lockstep loop must
        not start before every loop node's list is empty (``~/connected``,
        :meth:`serve_connected`). The graph of a node's own participant may
        not know a peer the others already see: an input counts as matched
        only once a publisher is.
        """
        prefix = self.get_namespace().rstrip('/') + '/'
        out = []
        for sub in self.subscriptions:
            name = sub.topic_name
            if name.startswith(prefix) and \
                    sub.get_publisher_count() < max(1, self.count_publishers(name)):
                out.append(f'{name} (subscription)')
        out += [f'{name} (publisher)' for name, matched in self.matched_subscribers().items()
                if matched < self.count_subscribers(name)]
        return sorted(out)

    def matched_subscribers(self):
        """Return ``{topic: matched subscriptions}`` of the node's publishers in its namespace."""
        prefix = self.get_namespace().rstrip('/') + '/'
        return {pub.topic_name: pub.get_subscription_count() for pub in self.publishers
                if pub.topic_name.startswith(prefix)}

    def serve_connected(self):
        """
        Offer ``~/connected`` (``std_srvs/srv/Trigger``): whether every link is matched.

        Success when :meth:`unmatched_endpoints` is empty, the message then
        giving the matched subscriptions of each of the node's publishers
        (:meth:`matched_subscribers`: a publisher's node may not know a
        subscriber others see); otherwise the message names the topics still
        waiting (:func:`~flexarm_ros.contract.diagnostics.connected_message`).
        ``flexarm-run`` calls it on the loop nodes before it starts the plant,
        until each publisher has matched every subscription its own graph
        knows of.
        """
        def answer(_request, response):
            missing = self.unmatched_endpoints()
            response.success = not missing
            response.message = connected_message(self.matched_subscribers(), missing)
            return response
        self.connected_service = self.create_service(Trigger, '~/connected', answer)

    def _shutdown_safe(self, callback):
        """
        Wrap a callback so that a stop racing with it ends it quietly.

        A SIGINT shuts the context down from the signal handler while a
        callback may still be running; its next publish then raises
        (``publisher's context is invalid``) and the executor would log that as
        a failed callback. Once the context is down, such an exception is the
        stop, not a failure; while it is up, every exception goes on.
        """
        if isinstance(callback, Drained) or inspect.iscoroutinefunction(callback):
            return callback  # never dispatched / awaited by the executor: kept as they are
        context = self.context

        def wrapper(*args):
            try:
                return callback(*args)
            except Exception:  # noqa: B902 - re-raised unless the node is stopping
                if context.ok():
                    raise
                return None
        wrapper.__wrapped__ = callback
        return wrapper

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        """Create a subscription whose callback ends quietly on a stop (see ``_shutdown_safe``)."""
        return super().create_subscription(msg_type, topic, self._shutdown_safe(callback),
                                           qos_profile, **kwargs)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        """Create a timer whose callback ends quietly on a stop (see ``_shutdown_safe``)."""
        return super().create_timer(timer_period_sec, self._shutdown_safe(callback), *args,
                                    **kwargs)

    def log_throttled(self, level, message, period=1.0):
        """
        Log ``message`` at ``level`` at most once per ``period`` wall seconds per call site.

        rclpy's own ``throttle_duration_sec`` finds the caller's frame and
        source file on every call, logged or not (hundreds of microseconds):
        on a per-sample path that cost more than the sample's work.
        """
        frame = sys._getframe(1)
        key = (frame.f_code, frame.f_lineno)
        now = time.monotonic()
        last = self._throttle.get(key)
        if last is not None and now - last < period:
            return False
        self._throttle[key] = now
        # one call site per severity: rclpy files a logging call site with its
        # severity and raises when the same site logs at another one later
        logger = self.get_logger()
        if level == 'error':
            logger.error(message)
        elif level in ('warning', 'warn'):
            logger.warning(message)
        elif level == 'info':
            logger.info(message)
        elif level == 'fatal':
            logger.fatal(message)
        else:
            logger.debug(message)
        return True

    def declare_specs(self, specs):
        """
        Declare parameters and return their (validated) values.

        Raises
        ------
        ValueError
            If an override (parameter file, command line) fails its check.

        """
        out = {}
        for spec in specs:
            param = self.declare_parameter(spec.name, spec.value, spec.descriptor())
            out[spec.name] = spec.check(param.value)
            self.param_specs[spec.name] = spec
        self.param_values.update(out)
        return out

    def enable_parameter_validation(self):
        """Register the live-change validation and the post-set application."""
        self.add_on_set_parameters_callback(self.parameters_callback)
        self.add_post_set_parameters_callback(self.parameters_set_callback)

    def parameters_callback(self, parameters):
        """Validate a set-parameters request; the node state is not touched."""
        changes = {}
        for param in parameters:
            spec = self.param_specs.get(param.name)
            if spec is None:
                continue
            try:
                changes[param.name] = spec.check(param.value)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if changes:
            merged = dict(self.param_values)
            merged.update(changes)
            try:
                self.validate_parameters(merged, set(changes))
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def parameters_set_callback(self, parameters):
        """Apply parameters rclpy has accepted and stored."""
        changes = {p.name: self.param_specs[p.name].check(p.value)
                   for p in parameters if p.name in self.param_specs}
        if changes:
            self.param_values.update(changes)
            self.apply_parameters(set(changes))

    def validate_parameters(self, values, changed):
        """
        Check the merged parameter values of a request (override in subclasses).

        Parameters
        ----------
        values : dict
            Every parameter of :attr:`param_specs`, with the request applied.
        changed : set of str
            The names the request sets.

        Raises
        ------
        ValueError
            To refuse the request; the message is the reason given back.

        """

    def apply_parameters(self, changed):
        """Take accepted values of :attr:`param_values` into use (override in subclasses)."""

    def publish_status(self, level, message, values, stamp=None):
        """
        Publish one status on ``/diagnostics``.

        Parameters
        ----------
        level : bytes
            ``DiagnosticStatus.OK``, ``WARN`` or ``ERROR``.
        message : str
            The status message.
        values : dict
            Key-values of the status (formatted with ``str``, floats with 6
            significant digits).
        stamp : int or builtin_interfaces.msg.Time, optional
            Sim time of the sample the status describes ([ns] or a Time);
            default the node clock.

        """
        if stamp is None:
            stamp = self.get_clock().now().to_msg()
        self.diagnostics_publisher.publish(diagnostic_array(
            self.status_name, self.hardware_id, level, message, values, stamp))
