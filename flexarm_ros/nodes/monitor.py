"""
``monitor``: the anomaly monitor node around :class:`flexarm_ros.core.monitor.Monitor`.

Pairs ``encoders`` (measured clamped angles) with ``estimated_encoders`` (the
observer's) by stamp, feeds each pair to the monitor (23) at its sample time
and publishes ``monitor/epsilon`` and ``monitor/flag`` (no stamp, as the topic
contract says) and ``monitor/stamped`` (``sensor_msgs/JointState``, names
``epsilon`` and ``flag``, position ``[epsilon, flag]``, stamped with the
sample it answers), all reliable. The flag goes on ``/diagnostics`` at 1 Hz of
sim time and whenever it changes: 1 is WARN (monitor not active), 2 OK, 3
ERROR (anomaly detected).

Both inputs are subscribed best effort (as the sensor streams are published)
with a deep history (:data:`INPUT_QOS`, keep last 1000), so that a monitor
that falls behind catches up instead of losing samples.

The monitor resets to flag 1 and re-arms (:meth:`MonitorNode.restart`) when
the estimate stream restarts: a new ``estimated_encoders`` publisher matches
after estimates have come in (a restarted observer; the subscription's
matched event), or a sample is older than the last paired one by more than
1 s (time restarted: a looping replay, a restarted plant). Each reset is
logged, counted (``resets`` on ``/diagnostics``), and the next sample
publishes flag 1.
"""

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, UInt8

from flexarm_ros.core.monitor import ACTIVE, ANOMALY, Monitor, NOT_ACTIVE
from flexarm_ros.nodes.common import (
    COMMAND_PUB_QOS, FlexarmNode, joint_state, joint_values, monitor_specs, ns_from_stamp, run,
    stamp_from_ns, time_from_ns, Topics)

__all__ = ['FLAG_STATUS', 'INPUT_QOS', 'MonitorNode', 'STAMPED_NAMES', 'main']

#: Diagnostic level and message of each flag value.
FLAG_STATUS = {
    NOT_ACTIVE: (DiagnosticStatus.WARN, 'monitor not active'),
    ACTIVE: (DiagnosticStatus.OK, 'normal operation'),
    ANOMALY: (DiagnosticStatus.ERROR, 'anomaly detected'),
}
#: ``encoders`` and ``estimated_encoders``: best effort like the sensor-data
#: publishers (so that the QoS stays compatible), keep last 1000.
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
#: Joint names of ``monitor/stamped`` (position = [epsilon, flag]).
STAMPED_NAMES = ('epsilon', 'flag')
#: A sample this much older than the last one means the clock restarted [ns].
_JUMP_BACK_NS = 1_000_000_000
#: Unpaired samples kept per topic.
_MAX_PENDING = 1000
_WARN_THROTTLE = 1.0


class MonitorNode(FlexarmNode):
    """
    The anomaly monitor (23) as a node.

    Parameters
    ----------
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    """

    def __init__(self, **kwargs):
        super().__init__('monitor', 'anomaly monitor', **kwargs)
        self.declare_specs(monitor_specs())
        values = self.param_values
        self.monitor = Monitor(values['monitor.threshold'], values['monitor.dwell'])
        Monitor(values['monitor.threshold'], values['monitor.dwell']).update(
            (0.0, 0.0), (0.0, 0.0), 0.0)  # compile the kernels before the first sample
        self.epsilon_publisher = self.create_publisher(Float64, Topics.EPSILON, COMMAND_PUB_QOS)
        self.flag_publisher = self.create_publisher(UInt8, Topics.FLAG, COMMAND_PUB_QOS)
        self.stamped_publisher = self.create_publisher(
            JointState, Topics.MONITOR_STAMPED, COMMAND_PUB_QOS)
        self.encoders_subscription = self.create_subscription(
            JointState, Topics.ENCODERS, self.encoders_callback, INPUT_QOS)
        self.estimated_subscription = self.create_subscription(
            JointState, Topics.ESTIMATED_ENCODERS, self.estimated_encoders_callback, INPUT_QOS,
            event_callbacks=SubscriptionEventCallbacks(matched=self.estimates_matched_callback))
        self.samples = 0
        self.rejected = 0
        self.stale = 0
        self.resets = 0
        #: ``estimated_encoders`` publishers matched so far (the matched event's total).
        self.estimate_publishers = 0
        #: Estimates stored since the monitor was (re)armed.
        self.estimates_since_reset = 0
        self._measured = {}
        self._estimated = {}
        self._last_ns = None
        self._last_second = -1
        self._last_flag = None
        self.enable_parameter_validation()

    def validate_parameters(self, values, changed):
        """Refuse what the core monitor refuses (threshold <= 0, dwell < 0)."""
        Monitor(values['monitor.threshold'], values['monitor.dwell'])

    def apply_parameters(self, changed):
        """Use the new threshold and dwell from the next sample on (the flag is kept)."""
        self.monitor.threshold = self.param_values['monitor.threshold']
        self.monitor.dwell = self.param_values['monitor.dwell']

    def encoders_callback(self, msg):
        """Store the measured clamped angles of a sample."""
        self._store(msg, self._measured, Topics.ENCODERS)

    def estimated_encoders_callback(self, msg):
        """Store the estimated clamped angles of a sample."""
        if self._store(msg, self._estimated, Topics.ESTIMATED_ENCODERS):
            self.estimates_since_reset += 1

    def estimates_matched_callback(self, info):
        """
        Reset when another ``estimated_encoders`` publisher matches after estimates came in.

        Parameters
        ----------
        info : rclpy.event_handler.QoSSubscriptionMatchedInfo
            The matched status; ``total_count`` counts every publisher matched so
            far (the change fields are not reliable with every executor).

        """
        total = int(info.total_count)
        previous = self.estimate_publishers
        if total <= previous:
            return  # a publisher left
        self.estimate_publishers = total
        new = total - previous
        # the first publisher ever arms the monitor (its event may come after its first samples)
        if previous > 0 and self.estimates_since_reset > 0:
            self.restart(f'{new} new {self.estimated_subscription.topic_name} publisher(s) '
                         f'(an observer restarted)')

    def restart(self, reason, time_restarted=False):
        """
        Reset the monitor to flag 1 (not active) and re-arm it.

        Parameters
        ----------
        reason : str
            Why, for the log.
        time_restarted : bool
            Time went back: forget the pending samples of both streams and the
            last paired stamp. Otherwise only the pending estimates are dropped
            (the measured samples stay valid, and older estimates stay stale).

        """
        self.resets += 1
        self.monitor.reset()
        self._estimated.clear()
        if time_restarted:
            self._measured.clear()
            self._last_ns = None
        self.estimates_since_reset = 0
        self.get_logger().warning(f'{reason}: monitor reset to flag 1 (not active), '
                                  f'{self.resets} resets')

    def _store(self, msg, buf, topic):
        """File a sample; pair and update when both of its stamp are in. True if kept."""
        try:
            values = joint_values(msg, 'position')
        except ValueError as exc:
            self.rejected += 1
            self.get_logger().warning(f'{topic} message rejected: {exc}',
                                      throttle_duration_sec=_WARN_THROTTLE)
            return False
        ns = ns_from_stamp(msg.header.stamp)
        if self._last_ns is not None and ns <= self._last_ns:
            if ns < self._last_ns - _JUMP_BACK_NS:
                self.restart(f'{topic} sample at {ns / 1e9:.3f} s, older than the last one '
                             f'({self._last_ns / 1e9:.3f} s) by more than 1 s: time restarted',
                             time_restarted=True)
            else:
                self.stale += 1
                return False
        buf[ns] = values
        if len(buf) > _MAX_PENDING:
            del buf[min(buf)]
        if ns in self._measured and ns in self._estimated:
            self._update(ns)
        return True

    def _update(self, ns):
        """Step 4: ``eps_k`` and the flag at ``t_k``; publish them."""
        measured = self._measured.pop(ns)
        estimated = self._estimated.pop(ns)
        for buf in (self._measured, self._estimated):
            for key in [s for s in buf if s < ns]:
                del buf[key]
        self._last_ns = ns
        try:
            eps, flag = self.monitor.update(measured, estimated, time_from_ns(ns))
        except ValueError as exc:
            self.rejected += 1
            self.get_logger().warning(f'monitor sample rejected: {exc}',
                                      throttle_duration_sec=_WARN_THROTTLE)
            return
        self.samples += 1
        stamp = stamp_from_ns(ns)
        self.epsilon_publisher.publish(Float64(data=float(eps)))
        self.flag_publisher.publish(UInt8(data=int(flag)))
        self.stamped_publisher.publish(joint_state(stamp, STAMPED_NAMES, (eps, float(flag))))
        second = ns // 1_000_000_000
        if flag != self._last_flag or second != self._last_second:
            if self._last_flag is not None and flag != self._last_flag:
                self.get_logger().info(f'flag {self._last_flag} -> {flag} at t = '
                                       f'{ns / 1e9:.3f} s (epsilon = {eps:.4g})')
            self._last_flag = flag
            self._last_second = second
            level, message = FLAG_STATUS[flag]
            self.publish_status(level, message, {
                'flag': flag,
                'epsilon': eps,
                'threshold': self.monitor.threshold,
                'dwell': self.monitor.dwell,
                'samples': self.samples,
                'resets': self.resets,
            }, stamp)


def main(args=None):
    """Run the monitor node (``ros2 run flexarm_ros monitor``)."""
    return run(MonitorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
