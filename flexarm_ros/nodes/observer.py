"""
``observer``: the drift-observability observer node around :class:`DriftObserver`.

Subscribes to ``encoders`` and ``tip_deflection/stamped`` (the sample ``y_k``),
``torque_command`` (``u_k``, needed by the ``open_loop`` field) and
``reference`` (``ref_k``, needed by the ``closed_loop`` field), all paired by
stamp. When both sensors of sample ``k`` are in, it publishes
``estimated_encoders`` (the clamped angles of ``xhat_k`` and their rates) and
``estimated_state`` (``xhat_k``), stamped ``t_k``; when the inputs of sample
``k`` are in, it takes the step ``xhat_k -> xhat_{k+1}``. Each stamp is
stepped exactly once and in order. A sample whose sensors never arrive (a
later one is complete) is integrated over with the held inputs; inputs still
missing ``input_timeout`` wall seconds after a later sample is complete are
replaced by the held ones. Both are counted and reported on ``/diagnostics``
with the observer health (``lambda_min``, ``dls_used``, ``steps``) at 1 Hz of
sim time.
"""

import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
from sensor_msgs.msg import JointState

from flexarm_ros.core.observer import DriftObserver
from flexarm_ros.core.scenario import MAX_DURATION
from flexarm_ros.nodes.common import (
    check_model, COMMAND_QOS, controller_gain_specs, dt_spec, FlexarmNode, index_from_ns,
    joint_values, JOINTS, JointStateMessage, model_specs, ns_from_stamp, observer_specs,
    ParamSpec, run, SENSOR_QOS, stamp_from_ns, stamp_ns, STATE_NAMES, steady_clock, TIP_NAME,
    Topics)

__all__ = ['ObserverNode', 'STRUCTURAL', 'main']

#: Parameters that define the run: changes are refused once estimation has started.
STRUCTURAL = ('initial_estimate', 'dt')
#: A sample this much older than the current one means the clock restarted [ns].
_JUMP_BACK_NS = 1_000_000_000
_WATCHDOG_PERIOD = 0.02
#: Buffered messages kept per input (the oldest are dropped beyond).
_MAX_PENDING = 1000
_WARN_THROTTLE = 1.0


class ObserverNode(FlexarmNode):
    """
    The state observer (15) of Gaz et al. with Algorithm 1, as a node.

    Parameters
    ----------
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    """

    def __init__(self, **kwargs):
        super().__init__('observer', 'observer', **kwargs)
        self.declare_specs(model_specs() + controller_gain_specs() + observer_specs() + [
            ParamSpec('initial_estimate', [0.0] * 8,
                      'Initial estimate xhat_0, same layout as the plant state', length=8),
            dt_spec(),
            ParamSpec('input_timeout', 0.5,
                      'Wall time to wait for the command/reference of a sample once a later '
                      'sample is complete, before stepping with the held inputs [s]',
                      lo=0.0, hi=MAX_DURATION, strict=True),
        ])
        self.observer = self._build_observer(self.param_values)
        self._warm_up()

        self.estimated_encoders_publisher = self.create_publisher(
            JointState, Topics.ESTIMATED_ENCODERS, SENSOR_QOS)
        self.estimated_state_publisher = self.create_publisher(
            JointState, Topics.ESTIMATED_STATE, SENSOR_QOS)
        # messages kept and refilled for every sample (no constructors per step)
        self._estimated_encoders_msg = JointStateMessage(JOINTS, position=2, velocity=2)
        self._estimated_state_msg = JointStateMessage(STATE_NAMES, position=4, velocity=4)
        self.create_subscription(JointState, Topics.ENCODERS, self.encoders_callback,
                                 SENSOR_QOS)
        self.create_subscription(JointState, Topics.TIP_DEFLECTION_STAMPED, self.tip_callback,
                                 SENSOR_QOS)
        self.create_subscription(JointState, Topics.TORQUE_COMMAND,
                                 self.torque_command_callback, COMMAND_QOS)
        self.create_subscription(JointState, Topics.REFERENCE, self.reference_callback,
                                 COMMAND_QOS)
        self.create_timer(_WATCHDOG_PERIOD, self.watchdog_callback, clock=steady_clock())

        self.steps = 0
        self.samples_lost = 0
        self.held_input_steps = 0
        self.rejected = 0
        self.stale = 0
        self.failures = 0
        self.off_grid = 0
        self.resets = 0
        self._reset_stream()
        self.enable_parameter_validation()

    # ------------------------------------------------------------------ parameters

    def _build_observer(self, values):
        return DriftObserver(
            check_model(values), values['observer.field'], values['observer.gamma'],
            values['observer.eta'], values['observer.sigma'], values['controller.kp'],
            values['controller.kd'], values['initial_estimate'])

    def _warm_up(self):
        """Compile the kernels on a throwaway copy, so that the first step is not late."""
        scratch = self._build_observer(self.param_values)
        scratch.step(np.zeros(3), np.zeros(2), np.zeros(4), self.dt)
        return scratch.clamped

    @property
    def dt(self):
        """The observer step [s] (parameter ``dt``)."""
        return self.param_values['dt']

    def validate_parameters(self, values, changed):
        """Refuse invalid settings, and changes of the run once estimation has started."""
        if self.started and changed & set(STRUCTURAL):
            names = ', '.join(sorted(changed & set(STRUCTURAL)))
            raise ValueError(f'{names}: cannot change once estimation has started; '
                             f'restart the node')
        self._build_observer(values)

    def apply_parameters(self, changed):
        """Retune the running observer, or rebuild it before the first sample."""
        if changed & set(STRUCTURAL):
            self.observer = self._build_observer(self.param_values)
            return
        new = self._build_observer(self.param_values)
        obs = self.observer
        obs.field, obs.gamma, obs.eta, obs.sigma = new.field, new.gamma, new.eta, new.sigma
        obs.kp, obs.kd = new.kp, new.kd

    # ------------------------------------------------------------------ buffering

    @property
    def started(self):
        """Whether a first sample has been taken (the estimate is in use)."""
        return self._cur is not None or self.steps > 0

    def _reset_stream(self):
        self._cur = None
        self._published = False
        self._later_since = None
        self._last_y = None
        self._held_u = np.zeros(2)
        self._held_ref = np.zeros(4)
        self._enc = {}
        self._tip = {}
        self._cmd = {}
        self._ref = {}
        self._last_second = -1
        self._reported = (0, 0)

    def _accept(self, ns):
        """Whether data stamped ``ns`` can still be used (not older than the estimate)."""
        if self._cur is None or ns >= self._cur:
            return True
        if ns < self._cur - _JUMP_BACK_NS:
            self.resets += 1
            self.get_logger().warning(
                f'sample stamped {ns * 1e-9:.3f} s is older than the estimate at '
                f'{self._cur * 1e-9:.3f} s: time restarted, resetting to initial_estimate')
            self.observer.reset(self.param_values['initial_estimate'])
            self._reset_stream()
            return True
        self.stale += 1
        return False

    @staticmethod
    def _buffer(buf, ns, value):
        buf[ns] = value
        if len(buf) > _MAX_PENDING:
            del buf[min(buf)]

    def _reject(self, topic, exc):
        self.rejected += 1
        self.get_logger().warning(f'{topic} message rejected: {exc}',
                                  throttle_duration_sec=_WARN_THROTTLE)

    def encoders_callback(self, msg):
        """Store the encoder sample of its stamp."""
        try:
            values = joint_values(msg, 'position')
        except ValueError as exc:
            self._reject(Topics.ENCODERS, exc)
            return
        ns = ns_from_stamp(msg.header.stamp)
        if self._accept(ns):
            self._buffer(self._enc, ns, values)
            self._process()

    def tip_callback(self, msg):
        """Store the tip sample of its stamp."""
        try:
            values = joint_values(msg, 'position', (TIP_NAME,))
        except ValueError as exc:
            self._reject(Topics.TIP_DEFLECTION_STAMPED, exc)
            return
        ns = ns_from_stamp(msg.header.stamp)
        if self._accept(ns):
            self._buffer(self._tip, ns, float(values[0]))
            self._process()

    def torque_command_callback(self, msg):
        """Store the command ``u_k`` of its stamp."""
        try:
            values = joint_values(msg, 'effort')
        except ValueError as exc:
            self._reject(Topics.TORQUE_COMMAND, exc)
            return
        ns = ns_from_stamp(msg.header.stamp)
        if self._cur is not None and ns >= self._cur:
            self._buffer(self._cmd, ns, values)
            self._process()
        else:
            self.stale += 1

    def reference_callback(self, msg):
        """Store the reference ``ref_k`` of its stamp."""
        try:
            values = np.concatenate([joint_values(msg, 'position'),
                                     joint_values(msg, 'velocity')])
        except ValueError as exc:
            self._reject(Topics.REFERENCE, exc)
            return
        ns = ns_from_stamp(msg.header.stamp)
        if self._cur is not None and ns >= self._cur:
            self._buffer(self._ref, ns, values)
            self._process()
        else:
            self.stale += 1

    def _ready(self):
        """Stamps whose two sensor messages are in, in order."""
        return sorted(set(self._enc) & set(self._tip))

    def _inputs(self, ns):
        """``(u, ref)`` for the step from ``ns``, or None while a needed one is missing."""
        u = self._cmd.get(ns)
        ref = self._ref.get(ns)
        field = self.observer.field
        if (field == 'open_loop' and u is None) or (field == 'closed_loop' and ref is None):
            return None
        return (self._held_u if u is None else u), (self._held_ref if ref is None else ref)

    def _process(self):
        """Publish and step as far as the buffered data allow (steps 2 and 6)."""
        while True:
            ready = self._ready()
            if self._cur is None:
                if not ready:
                    return
                self._cur = ready[0]
                self._published = False
            cur = self._cur
            if not self._published:
                if cur in self._enc and cur in self._tip:
                    self._publish_estimate(cur)
                else:
                    later = [s for s in ready if s > cur]
                    if not later:
                        return
                    self._catch_up(later[0])
                    continue
            inputs = self._inputs(cur)
            if inputs is None:
                if self._later_since is None and ready and ready[-1] > cur:
                    self._later_since = time.monotonic()
                return
            self._step(cur, self._sample(cur), *inputs)

    def watchdog_callback(self):
        """Step with the held inputs when those of the current sample are overdue."""
        if self._cur is None or not self._published or self._later_since is None:
            return
        if time.monotonic() - self._later_since < self.param_values['input_timeout']:
            return
        cur = self._cur
        u = self._cmd.get(cur, self._held_u)
        ref = self._ref.get(cur, self._held_ref)
        self.held_input_steps += 1
        self.get_logger().warning(
            f'no command/reference for sample {cur * 1e-9:.4f} s within '
            f"{self.param_values['input_timeout']} s: stepping with the held inputs",
            throttle_duration_sec=_WARN_THROTTLE)
        self._step(cur, self._sample(cur), u, ref)
        self._process()

    def _sample(self, ns):
        """``y_k`` (3,) of a stamp; missing parts from the last sample used."""
        last = self._last_y
        enc = self._enc.get(ns)
        tip = self._tip.get(ns)
        if enc is None:
            enc = last[:2] if last is not None else np.zeros(2)
        if tip is None:
            tip = last[2] if last is not None else 0.0
        return np.array([enc[0], enc[1], tip])

    def _next_stamp(self, ns):
        k = index_from_ns(ns, self.dt)
        if stamp_ns(k, self.dt) != ns:
            self.off_grid += 1
            self.get_logger().warning(
                f'stamp {ns} ns is not on the grid of dt = {self.dt} s: is the plant '
                f'running with another dt?', throttle_duration_sec=_WARN_THROTTLE)
            return ns + stamp_ns(1, self.dt)
        return stamp_ns(k + 1, self.dt)

    def _catch_up(self, target):
        """Integrate over samples whose sensors never arrived, with the held inputs."""
        lost = 0
        while self._cur < target:
            cur = self._cur
            self._step(cur, self._sample(cur), self._held_u, self._held_ref)
            lost += 1
        self.samples_lost += lost
        self.get_logger().warning(
            f'{lost} sample(s) lost before {target * 1e-9:.4f} s: integrated with the held '
            f'inputs', throttle_duration_sec=_WARN_THROTTLE)

    def _step(self, ns, y, u, ref):
        """Step 6: ``xhat_k -> xhat_{k+1}``; each stamp once, in order."""
        try:
            self.observer.step(y, u, ref, self.dt)
        except (ValueError, FloatingPointError) as exc:
            self.failures += 1
            self.get_logger().error(f'observer step at {ns * 1e-9:.4f} s failed, estimate '
                                    f'kept: {exc}', throttle_duration_sec=_WARN_THROTTLE)
        self.steps += 1
        self._last_y = y
        self._held_u = np.asarray(u, dtype=float)
        self._held_ref = np.asarray(ref, dtype=float)
        nxt = self._next_stamp(ns)
        self._cur = nxt
        self._published = False
        self._later_since = None
        for buf in (self._enc, self._tip, self._cmd, self._ref):
            for key in [s for s in buf if s < nxt]:
                del buf[key]

    def _publish_estimate(self, ns):
        """Step 2: ``estimated_encoders`` then ``estimated_state``, stamped t_k."""
        thc = self.observer.clamped
        self.estimated_encoders_publisher.publish(
            self._estimated_encoders_msg.fill(ns, thc[:2], thc[2:]))
        xhat = self.observer.xhat
        self.estimated_state_publisher.publish(
            self._estimated_state_msg.fill(ns, xhat[:4], xhat[4:]))
        self._published = True
        second = ns // 1_000_000_000
        if second != self._last_second:
            self._last_second = second
            self._report(stamp_from_ns(ns))

    def _report(self, stamp):
        """Observer health on ``/diagnostics`` at 1 Hz of sim time."""
        last = self.observer.last
        trouble = (self.samples_lost + self.held_input_steps, self.failures)
        if self.failures > self._reported[1]:
            level, message = DiagnosticStatus.ERROR, 'observer steps failed (non-finite)'
        elif trouble[0] > self._reported[0]:
            level, message = DiagnosticStatus.WARN, 'samples lost or inputs held'
        else:
            level, message = DiagnosticStatus.OK, 'estimating'
        self._reported = trouble
        self.publish_status(level, message, {
            'lambda_min': last.lambda_min if last is not None else float('nan'),
            'dls_used': last.dls_used if last is not None else False,
            'steps': self.steps,
            'field': self.observer.field,
            'samples_lost': self.samples_lost,
            'held_input_steps': self.held_input_steps,
            'rejected_messages': self.rejected,
            'stale_messages': self.stale,
            'failed_steps': self.failures,
            'off_grid_stamps': self.off_grid,
            'time_resets': self.resets,
        }, stamp)


def main(args=None):
    """Run the observer node (``ros2 run flexarm_ros observer``)."""
    return run(ObserverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
