"""
``monitor``: the anomaly monitor node around :class:`flexarm_ros.core.monitor.Monitor`.

Pairs ``encoders`` (measured clamped angles) with ``estimated_encoders`` (the
observer's) by stamp, feeds each pair to the monitor (23) at its sample time
and publishes ``monitor/epsilon`` and ``monitor/flag`` (no stamp, as the topic
contract says) and ``monitor/stamped`` (``sensor_msgs/JointState``, names
``epsilon`` and ``flag``, position ``[epsilon, flag]``, stamped with the
sample it answers), all reliable; the flag's viewer copy ``viz/flag`` carries
the flags of the first samples of the periods of ``1 / viz_rate``. The flag
goes on ``/diagnostics`` at 1 Hz of sim time and whenever it changes: 1 is
WARN (monitor not active), 2 OK, 3 ERROR (anomaly detected).

Both inputs are taken raw, best effort (as the sensor streams are published)
with a deep history (:data:`INPUT_QOS`, keep last 1000), so that a monitor
that falls behind catches up instead of losing samples; the monitor is off
the loop's critical path (nothing waits for it).

The monitor resets to flag 1 and re-arms (:meth:`MonitorNode.restart`) when
the estimate stream restarts, as the data show it and not on one message:

* a restarted observer: a new ``estimated_encoders`` writer matched (the
  subscription's matched event) *and* the estimates then resume after a gap
  (the old observer died): more than :data:`RESTART_GAP` wall seconds between
  callbacks, or more than :data:`RESTART_SKIP` sample periods between stamps
  (a monitor behind the loop shortens the first by its backlog; the samples
  the dead observer did not answer show in the second all the same); or,
  as the event and the data are dispatched apart, the estimates resumed
  after such a gap and the event follows within :data:`RESUMED_WINDOW`. A
  publisher that appears and sends nothing, or sends while the running
  observer goes on, changes nothing (the next estimate within the gap clears
  the event);
* time restarted (a looping replay, a restarted plant): stamps more than 1 s
  back from the running stream's, confirmed by ``restart_confirm`` samples in
  a row (:class:`~flexarm_ros.core.pairing.StreamGuard`); a stray message
  is held and dropped (counted ``unconfirmed_jumps``).

With ``monitor.detector`` ``residual`` or ``both``, the node also runs the
residual detector and the isolation (:class:`~flexarm_ros.core.residual.ResidualDetector`,
:class:`~flexarm_ros.core.isolation.Isolator`, with the observer's model and
``dt``): it pairs ``encoders``, ``tip_deflection/stamped`` (``y_k``) and
``torque_command`` (``u_k``) by stamp, steps the detector once per sample, and
publishes ``monitor/disturbance`` (``d_hat`` as the effort, stamped),
``monitor/residual_flag`` and, once per decision, ``monitor/isolation``; its
figures join the monitor's status. The paper's detector runs as ever (and
alone, with no further subscription, for ``paper``); with ``residual`` its
outputs (``monitor/epsilon``, ``monitor/flag``, ``monitor/stamped``) are not
published and the status follows the residual flag. A non-finite sample
or command is logged and dropped, the detector's state unchanged. A time
restart resets it too (an observer restart does not concern it).

(rclpy's EventsExecutor passes no message info, so the writer of a sample
is not known; the matched event and the gap stand in for it.) Each reset is
logged, counted (``resets`` on ``/diagnostics``), and the next sample
publishes flag 1.
"""

import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
from rclpy.event_handler import SubscriptionEventCallbacks
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, UInt8

from flexarm_ros.contract.codec import decode_stamp, encode_float64, encode_uint8, MessageError
from flexarm_ros.contract.diagnostics import (
    FLAG_STATUS, isolation_status, monitor_status, residual_status)
from flexarm_ros.contract.stamps import stamp_ns
from flexarm_ros.contract.topics import (
    COMMAND_PUB_QOS, DEEP_SENSOR_QOS, ISOLATION_QOS, LAYOUTS, MONITOR_STAMPED_NAMES, Topics)
from flexarm_ros.core.isolation import describe, Isolator
from flexarm_ros.core.monitor import Monitor
from flexarm_ros.core.pairing import HOLD, RESTART, StampBuffer, StreamGuard
from flexarm_ros.core.params import params_scalar
from flexarm_ros.core.residual import (measurement_variances, prime, RESIDUAL_DETECTORS,
                                       ResidualDetector)
from flexarm_ros.nodes.common import FlexarmNode, node_specs, run, ViewerCopy
from flexarm_ros.nodes.params import check_model

__all__ = ['COMMAND_INPUT_QOS', 'FLAG_STATUS', 'INPUT_QOS', 'MonitorNode', 'RESIDUAL_DETECTORS',
           'RESTART_GAP', 'RESTART_SKIP', 'STAMPED_NAMES', 'main']

#: ``encoders`` and ``estimated_encoders``: best effort like the sensor-data
#: publishers (so that the QoS stays compatible), keep last 1000.
INPUT_QOS = DEEP_SENSOR_QOS
#: Joint names of ``monitor/stamped`` (position = [epsilon, flag]).
STAMPED_NAMES = MONITOR_STAMPED_NAMES
#: Unpaired samples kept per topic.
_MAX_PENDING = 1000
_WARN_THROTTLE = 1.0
_MEAS, _EST = 'measured', 'estimated'
_TIP, _CMD = 'tip', 'command'
#: ``torque_command``: reliable like its publisher, keep last 1000.
COMMAND_INPUT_QOS = COMMAND_PUB_QOS
#: Wall time without estimates after which a new writer's estimates are a restarted
#: observer [s] (a node process takes seconds to start).
RESTART_GAP = 0.3
#: Wall time after estimates resumed from a gap within which a new writer's matched
#: event still makes them a restart (the event may be dispatched after the samples) [s].
RESUMED_WINDOW = 5.0
#: Sample periods between two estimates' stamps beyond which the estimates paused:
#: at least two samples unanswered (a dead observer answers none; the lockstep plant
#: steps on after ``step_timeout``, 1 s by default) [samples].
RESTART_SKIP = 2


class MonitorNode(FlexarmNode):
    """
    The anomaly monitor (23) as a node.

    Parameters
    ----------
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    """

    def __init__(self, **kwargs):
        super().__init__('monitor', 'anomaly monitor', sim_time=False, **kwargs)
        self.declare_specs(node_specs('monitor'))
        values = self.param_values
        self.monitor = Monitor(values['monitor.threshold'], values['monitor.dwell'])
        Monitor(values['monitor.threshold'], values['monitor.dwell']).update(
            (0.0, 0.0), (0.0, 0.0), 0.0)  # compile the kernels before the first sample
        self.epsilon_publisher = self.create_publisher(Float64, Topics.EPSILON, COMMAND_PUB_QOS)
        self.flag_publisher = self.create_publisher(UInt8, Topics.FLAG, COMMAND_PUB_QOS)
        self.flag_viz = ViewerCopy(self, UInt8, Topics.FLAG, COMMAND_PUB_QOS)
        self.stamped_publisher = self.create_publisher(
            JointState, Topics.MONITOR_STAMPED, COMMAND_PUB_QOS)
        self._measured_layout = LAYOUTS[Topics.ENCODERS]
        self._estimated_layout = LAYOUTS[Topics.ESTIMATED_ENCODERS]
        self._stamped_layout = LAYOUTS[Topics.MONITOR_STAMPED]
        self.encoders_subscription = self.create_subscription(
            JointState, Topics.ENCODERS, self.encoders_callback, INPUT_QOS, raw=True)
        self.estimated_subscription = self.create_subscription(
            JointState, Topics.ESTIMATED_ENCODERS, self.estimated_encoders_callback, INPUT_QOS,
            raw=True,
            event_callbacks=SubscriptionEventCallbacks(matched=self.estimates_matched_callback))
        confirm = values['restart_confirm']
        self.stream_guards = {_MEAS: StreamGuard(confirm=confirm),
                              _EST: StreamGuard(confirm=confirm)}
        self.buffer = StampBuffer((_MEAS, _EST), _MAX_PENDING)
        self.samples = 0
        self.rejected = 0
        self.stale = 0
        self.resets = 0
        #: ``estimated_encoders`` writers matched so far (the matched event's total).
        self.estimate_publishers = 0
        self._new_writer = False
        #: ``(wall time, the gap as text)`` of estimates that resumed after a gap with no
        #: new writer noted yet.
        self._resumed_after_gap = None
        self._last_estimate_wall = None
        self._last_estimate_ns = None
        self._last_ns = None
        self._last_second = -1
        self._last_flag = None
        self.detector = values['monitor.detector']
        self.residual = self.isolator = None
        if self.detector in RESIDUAL_DETECTORS:
            self._start_residual()
        self.enable_parameter_validation()
        self.serve_connected()  # flexarm-run starts the plant once its links match

    def _build_residual(self, values):
        """Return the residual detector and the isolator of the parameter ``values``."""
        p = params_scalar(check_model(values))
        thresholds = values['monitor.residual_threshold']
        detector = ResidualDetector(
            p, thresholds, values['monitor.residual_dwell'],
            measurement_variances(values['sensors.encoder_cpr'], values['sensors.tip_noise_std']),
            values['monitor.residual_velocity_noise'],
            values['monitor.residual_disturbance_noise'], values['monitor.residual_relative'],
            values['monitor.residual_activation'], values['sensors.torque_limit'],
            values['monitor.residual_elastic'])
        return detector, Isolator(p, thresholds, values['monitor.residual_window'])

    def _start_residual(self):
        """Make the residual detector, its inputs and outputs; compile its kernels."""
        values = self.param_values
        self.dt = float(values['dt'])
        self.residual, self.isolator = self._build_residual(values)
        prime(self.residual, self.isolator, self.dt)  # compile the kernels, start afresh
        self.residual_samples = 0
        self.decisions = 0
        self._res_last_ns = None
        self._res_last_flag = None
        self._res_stat = float('nan')
        self.residual_buffer = StampBuffer((_MEAS, _TIP, _CMD), _MAX_PENDING)
        self._tip_layout = LAYOUTS[Topics.TIP_DEFLECTION_STAMPED]
        self._command_layout = LAYOUTS[Topics.TORQUE_COMMAND]
        self._disturbance_layout = LAYOUTS[Topics.DISTURBANCE]
        self.disturbance_publisher = self.create_publisher(
            JointState, Topics.DISTURBANCE, COMMAND_PUB_QOS)
        self.residual_flag_publisher = self.create_publisher(
            UInt8, Topics.RESIDUAL_FLAG, COMMAND_PUB_QOS)
        self.isolation_publisher = self.create_publisher(
            DiagnosticStatus, Topics.ISOLATION, ISOLATION_QOS)
        self.tip_subscription = self.create_subscription(
            JointState, Topics.TIP_DEFLECTION_STAMPED, self.tip_callback, INPUT_QOS, raw=True)
        self.command_subscription = self.create_subscription(
            JointState, Topics.TORQUE_COMMAND, self.command_callback, COMMAND_INPUT_QOS,
            raw=True)

    @property
    def unconfirmed_jumps(self):
        """Samples held as a possible restart and dropped (stray messages, idle writers)."""
        return sum(guard.unconfirmed for guard in self.stream_guards.values())

    def validate_parameters(self, values, changed):
        """Refuse what the core monitor and the residual detector refuse; keep the detector."""
        Monitor(values['monitor.threshold'], values['monitor.dwell'])
        if values['monitor.detector'] != self.detector:
            raise ValueError(f'monitor.detector: fixed at start ({self.detector!r}); restart '
                             f'the node to change it')
        if self.residual is not None:
            self._build_residual(values)

    def apply_parameters(self, changed):
        """Use the new settings from the next sample on (the flags and the filter are kept)."""
        self.monitor.threshold = self.param_values['monitor.threshold']
        self.monitor.dwell = self.param_values['monitor.dwell']
        if self.residual is not None:
            fresh, iso = self._build_residual(self.param_values)
            self.residual.configure(fresh)
            self.isolator.params = iso.params
            self.isolator.thresholds = iso.thresholds
            self.isolator.window = iso.window
        for guard in self.stream_guards.values():
            guard.confirm = self.param_values['restart_confirm']

    def encoders_callback(self, data):
        """Store the measured clamped angles of a sample."""
        self._store(data, _MEAS, self._measured_layout, Topics.ENCODERS)

    def estimated_encoders_callback(self, data):
        """Store the estimated clamped angles of a sample; a new writer after a gap restarts."""
        now = time.monotonic()
        gap = self._estimate_gap(data, now)
        if self._new_writer:
            self._new_writer = False
            if gap:
                self._restart_observer(gap)
        elif gap:
            # the matched event and the data are dispatched apart: the new writer's
            # event may come after its first samples (seen under load)
            self._resumed_after_gap = (now, gap)
        self._store(data, _EST, self._estimated_layout, Topics.ESTIMATED_ENCODERS)

    def _estimate_gap(self, data, now):
        """
        Return how the estimates paused before this one (a text), or ``''`` if they did not.

        A pause is more than :data:`RESTART_GAP` wall seconds between callbacks or
        more than :data:`RESTART_SKIP` sample periods between stamps. A monitor
        that is behind the loop shortens the wall gap by its backlog; the stamps
        show the samples the dead observer did not answer all the same (the plant
        steps on after ``step_timeout`` in lockstep, on its timer in real time).
        """
        last, self._last_estimate_wall = self._last_estimate_wall, now
        try:
            ns = decode_stamp(data)
        except MessageError:
            ns = None  # _store rejects it
        last_ns = self._last_estimate_ns
        if ns is not None:
            self._last_estimate_ns = ns
        if last is None:
            return ''
        if now - last > RESTART_GAP:
            return f'{now - last:.2f} s'
        if None not in (ns, last_ns) and \
                ns - last_ns > stamp_ns(RESTART_SKIP, self.param_values['dt']):
            return f'{(ns - last_ns) / 1e9:.3f} s of sim time'
        return ''

    def _restart_observer(self, gap):
        self.restart(f'estimates from a new {self.estimated_subscription.topic_name} '
                     f'writer after {gap} without any (an observer restarted)')

    def estimates_matched_callback(self, info):
        """
        Note a new ``estimated_encoders`` writer (its estimates decide whether it is a restart).

        Parameters
        ----------
        info : rclpy.event_handler.QoSSubscriptionMatchedInfo
            The matched status; ``total_count`` counts every writer matched so
            far (the change fields are not reliable with every executor).

        """
        total = int(info.total_count)
        if total > self.estimate_publishers and self._last_estimate_wall is not None:
            resumed = self._resumed_after_gap
            self._resumed_after_gap = None
            if resumed is not None and time.monotonic() - resumed[0] < RESUMED_WINDOW:
                self._restart_observer(resumed[1])  # its samples came first
            else:
                self._new_writer = True
        self.estimate_publishers = max(total, self.estimate_publishers)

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
        self.buffer.clear((_EST,))
        if time_restarted:
            self.buffer.clear()
            self._last_ns = None
            if self.residual is not None:
                self.residual.reset()
                self.isolator.reset()
                self.residual_buffer.clear()
                self._res_last_ns = None
            for guard in self.stream_guards.values():
                guard.reset()
        self.get_logger().warning(f'{reason}: monitor reset to flag 1 (not active), '
                                  f'{self.resets} resets')

    def _store(self, data, key, layout, topic):
        """File a sample; pair and update when both of its stamp are in."""
        try:
            ns, values = layout.decode(data, 'position')
        except MessageError as exc:
            self.rejected += 1
            self.log_throttled('warning', f'{topic} message rejected: {exc}', _WARN_THROTTLE)
            return
        guard = self.stream_guards[key]
        before = guard.newest
        verdict = guard.check(ns)
        if verdict == HOLD:
            return
        if verdict == RESTART and ns < before:  # ahead: time went on, the samples pair as ever
            self.restart(f'{topic} stamps restarted at {ns / 1e9:.3f} s (after '
                         f'{before / 1e9:.3f} s): time restarted', time_restarted=True)
            guard.check(ns)
        if key == _MEAS and self.residual is not None:
            self._file_residual(_MEAS, ns, values)
        if self._last_ns is not None and ns <= self._last_ns:
            self.stale += 1
            return
        self.buffer.put(key, ns, values)
        if self.buffer.has(_MEAS, ns) and self.buffer.has(_EST, ns):
            self._update(ns)

    def _update(self, ns):
        """Step 4: ``eps_k`` and the flag at ``t_k``; publish them."""
        measured = self.buffer.pop(_MEAS, ns)
        estimated = self.buffer.pop(_EST, ns)
        self.buffer.drop_before(ns)
        self._last_ns = ns
        try:
            eps, flag = self.monitor.update(measured, estimated, ns / 1e9)
        except ValueError as exc:
            self.rejected += 1
            self.log_throttled('warning', f'monitor sample rejected: {exc}', _WARN_THROTTLE)
            return
        self.samples += 1
        if self.detector == 'residual':
            return  # the paper's detector keeps the stream checks; its outputs are not wanted
        eps = float(eps)
        flag = int(flag)
        self.epsilon_publisher.publish(encode_float64(eps))
        flag_data = encode_uint8(flag)
        self.flag_publisher.publish(flag_data)
        self.flag_viz.publish(ns, flag_data)
        self.stamped_publisher.publish(self._stamped_layout.encode(ns, (eps, float(flag))))
        second = ns // 1_000_000_000
        if flag != self._last_flag or second != self._last_second:
            if self._last_flag is not None and flag != self._last_flag:
                self.get_logger().info(f'flag {self._last_flag} -> {flag} at t = '
                                       f'{ns / 1e9:.3f} s (epsilon = {eps:.4g})')
            self._last_flag = flag
            self._last_second = second
            self._publish_status(flag, eps, ns)

    def _publish_status(self, flag, eps, ns):
        """Publish the monitor's status (with the residual detector's latest figures)."""
        level, message = FLAG_STATUS[flag]
        counters = None
        if self.residual is not None:
            counters = residual_status(self.residual.flag, self.residual.disturbance,
                                       self._res_stat, self.residual.thresholds,
                                       self.residual.dwell, self.decisions)
        self.publish_status(level, message, monitor_status(
            flag, eps, self.monitor.threshold, self.monitor.dwell, self.samples,
            self.resets, counters), ns)

    # ------------------------------------------------------------ residual detector

    def tip_callback(self, data):
        """File the tip deflection of a sample (residual detector)."""
        self._file_raw(data, _TIP, self._tip_layout, 'position', Topics.TIP_DEFLECTION_STAMPED)

    def command_callback(self, data):
        """File the command ``u_k`` of a sample (residual detector)."""
        self._file_raw(data, _CMD, self._command_layout, 'effort', Topics.TORQUE_COMMAND)

    def _file_raw(self, data, key, layout, field, topic):
        try:
            ns, values = layout.decode(data, field)
        except MessageError as exc:
            self.rejected += 1
            self.log_throttled('warning', f'{topic} message rejected: {exc}', _WARN_THROTTLE)
            return
        self._file_residual(key, ns, values)

    def _file_residual(self, key, ns, values):
        """File one input of the residual detector; step it when the sample is complete."""
        if self._res_last_ns is not None and ns <= self._res_last_ns:
            return
        buf = self.residual_buffer
        buf.put(key, ns, values)
        if all(buf.has(k, ns) for k in (_MEAS, _TIP, _CMD)):
            self._residual_update(ns)

    def _residual_update(self, ns):
        """Step the residual detector and the isolation with ``y_k``, ``u_k``; publish."""
        buf = self.residual_buffer
        y = np.r_[buf.pop(_MEAS, ns), buf.pop(_TIP, ns)].astype(float)
        u = np.asarray(buf.pop(_CMD, ns), dtype=float)
        buf.drop_before(ns)
        self._res_last_ns = ns
        t = ns / 1e9
        try:
            flag = self.residual.update(y, u, t, self.dt)
        except ValueError as exc:
            self.rejected += 1
            self.log_throttled('error', f'residual sample at t = {t:.3f} s rejected: {exc}',
                               _WARN_THROTTLE)
            return
        self.residual_samples += 1
        d = self.residual.disturbance
        self._res_stat = float(self.residual.out[2])
        self.disturbance_publisher.publish(self._disturbance_layout.encode(ns, d))
        self.residual_flag_publisher.publish(encode_uint8(flag))
        if self._res_last_flag is not None and flag != self._res_last_flag:
            self.get_logger().info(f'residual flag {self._res_last_flag} -> {flag} at t = '
                                   f'{t:.3f} s (d_hat = {d[0]:+.4g}, {d[1]:+.4g} N m)')
        second = ns // 1_000_000_000
        if self.detector == 'residual' and (flag != self._res_last_flag
                                            or second != self._last_second):
            self._last_second = second
            level, message = FLAG_STATUS[flag]
            self.publish_status(level, 'residual detector: ' + message, dict(
                residual_status(flag, d, self._res_stat, self.residual.thresholds,
                                self.residual.dwell, self.decisions),
                samples=self.residual_samples, resets=self.resets), ns)
        self._res_last_flag = flag
        if self.isolator.update(flag, self._res_stat, d, u, y, t):
            self.decisions += 1
            result = self.isolator.result
            self.isolation_publisher.publish(isolation_status(self.get_namespace(), result))
            self.get_logger().warning(f'isolation at t = {t:.3f} s: {describe(result)}')


def main(args=None):
    """Run the monitor node (``ros2 run flexarm_ros monitor``)."""
    return run(MonitorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
