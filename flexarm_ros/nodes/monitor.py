"""
``monitor``: the anomaly monitor node around :class:`flexarm_ros.core.monitor.Monitor`.

Pairs ``encoders`` (measured clamped angles) with ``estimated_encoders`` (the
observer's) by stamp, feeds each pair to the monitor (23) at its sample time
and publishes ``monitor/epsilon`` and ``monitor/flag``. The flag goes on
``/diagnostics`` at 1 Hz of sim time and whenever it changes: 1 is WARN
(monitor not active), 2 OK, 3 ERROR (anomaly detected).
"""

from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, UInt8

from flexarm_ros.core.monitor import ACTIVE, ANOMALY, Monitor, NOT_ACTIVE
from flexarm_ros.nodes.common import (
    COMMAND_QOS, FlexarmNode, joint_values, monitor_specs, ns_from_stamp, run, SENSOR_QOS,
    stamp_from_ns, time_from_ns, Topics)

__all__ = ['FLAG_STATUS', 'MonitorNode', 'main']

#: Diagnostic level and message of each flag value.
FLAG_STATUS = {
    NOT_ACTIVE: (DiagnosticStatus.WARN, 'monitor not active'),
    ACTIVE: (DiagnosticStatus.OK, 'normal operation'),
    ANOMALY: (DiagnosticStatus.ERROR, 'anomaly detected'),
}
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
        self.epsilon_publisher = self.create_publisher(Float64, Topics.EPSILON, COMMAND_QOS)
        self.flag_publisher = self.create_publisher(UInt8, Topics.FLAG, COMMAND_QOS)
        self.create_subscription(JointState, Topics.ENCODERS, self.encoders_callback,
                                 SENSOR_QOS)
        self.create_subscription(JointState, Topics.ESTIMATED_ENCODERS,
                                 self.estimated_encoders_callback, SENSOR_QOS)
        self.samples = 0
        self.rejected = 0
        self.stale = 0
        self.resets = 0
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
        self._store(msg, self._estimated, Topics.ESTIMATED_ENCODERS)

    def _store(self, msg, buf, topic):
        try:
            values = joint_values(msg, 'position')
        except ValueError as exc:
            self.rejected += 1
            self.get_logger().warning(f'{topic} message rejected: {exc}',
                                      throttle_duration_sec=_WARN_THROTTLE)
            return
        ns = ns_from_stamp(msg.header.stamp)
        if self._last_ns is not None and ns <= self._last_ns:
            if ns < self._last_ns - _JUMP_BACK_NS:
                self.resets += 1
                self.get_logger().warning('sample older than the last one by more than 1 s: '
                                          'time restarted, monitor reset to flag 1')
                self.monitor.reset()
                self._measured.clear()
                self._estimated.clear()
                self._last_ns = None
            else:
                self.stale += 1
                return
        buf[ns] = values
        if len(buf) > _MAX_PENDING:
            del buf[min(buf)]
        if ns in self._measured and ns in self._estimated:
            self._update(ns)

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
        self.epsilon_publisher.publish(Float64(data=float(eps)))
        self.flag_publisher.publish(UInt8(data=int(flag)))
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
            }, stamp_from_ns(ns))


def main(args=None):
    """Run the monitor node (``ros2 run flexarm_ros monitor``)."""
    return run(MonitorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
