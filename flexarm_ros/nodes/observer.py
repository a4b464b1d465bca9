"""
``observer``: the drift-observability observer node around :class:`DriftObserver`.

Subscribes to ``encoders`` and ``tip_deflection/stamped`` (the sample
``y_k``), ``torque_command`` (``u_k``, needed by the ``open_loop`` field) and
``reference`` (``ref_k``, needed by the ``closed_loop`` field), all taken raw
and paired by stamp (:class:`~flexarm_ros.core.pairing.StampBuffer`). Once
``y_k`` and the inputs of sample ``k`` are in, it takes the step ``xhat_k ->
xhat_{k+1}`` and at once publishes ``estimated_encoders`` (the clamped angles
of ``xhat_{k+1}`` and their rates) and ``estimated_state`` (and its viewer
copy ``viz/estimated_state``), stamped ``t_{k+1}``: the controller can answer
sample ``k+1`` while the plant is still integrating to it, so the critical
path of a step is controller -> observer -> controller, with the plant in
parallel. The first estimate (``initial_estimate``) goes out with the stamp of
the first sample.

Each stamp is stepped exactly once and in order. A sample whose sensors
never arrive (a later one is complete) is integrated over with the held
inputs; inputs still missing ``input_timeout`` wall seconds after a later
sample is complete are replaced by the held ones. An estimate whose inputs
have not come ``republish_after`` wall seconds after it was published is
published once more (``republished_estimates``): the estimates are best
effort, and a lost one would leave the controller without a sample to answer
and the lockstep plant waiting ``step_timeout``; the controller ignores a
copy of an estimate it answered. When the newest complete
sample is more than ``max_lag`` samples ahead of the estimate (a realtime
plant that went on while this node was starved of CPU), the observer
integrates up to it with the held inputs and publishes only the newest
estimate, instead of answering every stale sample and building a backlog.

A sensor sample more than 1 s from the running stream's stamps (time went
back, or far ahead) is held until 20 samples in a row confirm it
(:class:`~flexarm_ros.core.pairing.StreamGuard`): a confirmed jump back is a
restarted plant or replay (back to ``initial_estimate``), a confirmed jump
ahead is caught up as above; a stray message is so counted
(``unconfirmed_jumps``) and dropped instead of resetting the estimate.
Everything is counted and reported on ``/diagnostics`` with the observer
health (``lambda_min``, ``dls_used``, ``steps``) at 1 Hz of sim time.
"""

import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
from sensor_msgs.msg import JointState

from flexarm_ros.contract.codec import MessageError
from flexarm_ros.contract.diagnostics import observer_status
from flexarm_ros.contract.stamps import index_from_ns, stamp_ns
from flexarm_ros.contract.topics import COMMAND_QOS, LAYOUTS, SENSOR_QOS, Topics
from flexarm_ros.core.observer import DriftObserver
from flexarm_ros.core.pairing import HOLD, RESTART, StampBuffer, StreamGuard
from flexarm_ros.nodes.common import (
    check_model, FlexarmNode, node_specs, run, steady_clock, ViewerCopy)
from flexarm_ros.schema import REPUBLISH_AFTER

__all__ = ['ObserverNode', 'REPUBLISH_AFTER', 'STRUCTURAL', 'main']

#: Parameters that define the run: changes are refused once estimation has started.
STRUCTURAL = ('initial_estimate', 'dt')
_WATCHDOG_PERIOD = 0.02
#: Buffered messages kept per input (the oldest are dropped beyond).
_MAX_PENDING = 1000
_WARN_THROTTLE = 1.0
_SENSORS = ('enc', 'tip')
_ENC, _TIP, _CMD, _REF = 'enc', 'tip', 'cmd', 'ref'


class ObserverNode(FlexarmNode):
    """
    The state observer (15) of Gaz et al. with Algorithm 1, as a node.

    Parameters
    ----------
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    """

    def __init__(self, **kwargs):
        super().__init__('observer', 'observer', sim_time=False, **kwargs)
        self.declare_specs(node_specs('observer'))
        self.observer = self._build_observer(self.param_values)
        self._warm_up()

        self.estimated_encoders_publisher = self.create_publisher(
            JointState, Topics.ESTIMATED_ENCODERS, SENSOR_QOS)
        self.estimated_state_publisher = self.create_publisher(
            JointState, Topics.ESTIMATED_STATE, SENSOR_QOS)
        self.estimated_state_viz = ViewerCopy(self, JointState, Topics.ESTIMATED_STATE,
                                              SENSOR_QOS)
        self._thc_layout = LAYOUTS[Topics.ESTIMATED_ENCODERS]
        self._xhat_layout = LAYOUTS[Topics.ESTIMATED_STATE]
        self._layouts = {_ENC: LAYOUTS[Topics.ENCODERS],
                         _TIP: LAYOUTS[Topics.TIP_DEFLECTION_STAMPED],
                         _CMD: LAYOUTS[Topics.TORQUE_COMMAND],
                         _REF: LAYOUTS[Topics.REFERENCE]}
        self._topics = {_ENC: Topics.ENCODERS, _TIP: Topics.TIP_DEFLECTION_STAMPED,
                        _CMD: Topics.TORQUE_COMMAND, _REF: Topics.REFERENCE}
        for key, qos in ((_ENC, SENSOR_QOS), (_TIP, SENSOR_QOS), (_CMD, COMMAND_QOS),
                         (_REF, COMMAND_QOS)):
            self.create_subscription(JointState, self._topics[key], self._callback(key), qos,
                                     raw=True)
        self.create_timer(_WATCHDOG_PERIOD, self.watchdog_callback, clock=steady_clock())

        self.steps = 0
        self.samples_lost = 0
        self.held_input_steps = 0
        self.skipped = 0
        self.rejected = 0
        self.stale = 0
        self.failures = 0
        self.off_grid = 0
        self.resets = 0
        self.republished = 0
        self._published_wall = None
        self._republish_done = True
        self.guard = StreamGuard()
        self.buffer = StampBuffer((_ENC, _TIP, _CMD, _REF), _MAX_PENDING)
        self._reset_stream()
        self.enable_parameter_validation()
        self.serve_connected()  # flexarm-run starts the plant once its links match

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

    # ------------------------------------------------------------------ inputs

    @property
    def started(self):
        """Whether a first sample has been taken (the estimate is in use)."""
        return self._cur is not None or self.steps > 0

    @property
    def unconfirmed_jumps(self):
        """Sensor samples held as a possible restart and dropped (stray messages)."""
        return self.guard.unconfirmed

    def _reset_stream(self):
        self._cur = None
        self._later_since = None
        self._last_y = None
        self._held_u = np.zeros(2)
        self._held_ref = np.zeros(4)
        self.buffer.clear()
        self._last_second = -1
        self._reported = (0, 0)

    def _callback(self, key):
        layout = self._layouts[key]
        topic = self._topics[key]
        sensor = key in _SENSORS

        def callback(data):
            try:
                ns, values = layout.decode(data)
            except MessageError as exc:
                self.rejected += 1
                self.log_throttled('warning', f'{topic} message rejected: {exc}', _WARN_THROTTLE)
                return
            if sensor:
                before = self.guard.newest
                verdict = self.guard.check(ns)
                if verdict == HOLD:
                    return
                if verdict == RESTART and ns < before:  # ahead: caught up by _process
                    self._restart(ns)
            cur = self._cur
            if cur is not None and ns < cur:
                self.stale += 1
                return
            if not sensor and (cur is None or ns - cur > self.guard.jump):
                self.stale += 1  # an input for no sample of the running stream
                return
            self.buffer.put(key, ns, values)
            self._process()

        callback.__name__ = f'{key}_callback'
        return callback

    def _restart(self, ns):
        self.resets += 1
        self.get_logger().warning(
            f'sensor stream restarted at {ns * 1e-9:.3f} s (confirmed by '
            f'{self.guard.confirm} samples): resetting to initial_estimate')
        self.observer.reset(self.param_values['initial_estimate'])
        self._reset_stream()

    # ------------------------------------------------------------------ stepping

    def _inputs(self, ns):
        """``(u, ref)`` for the step from ``ns``, or None while a needed one is missing."""
        u = self.buffer.get(_CMD, ns)
        ref = self.buffer.get(_REF, ns)
        field = self.observer.field
        if (field == 'open_loop' and u is None) or (field == 'closed_loop' and ref is None):
            return None
        return (self._held_u if u is None else u), (self._held_ref if ref is None else ref)

    def _process(self):
        """Step and publish as far as the buffered data allow (steps 2 and 6)."""
        buffer = self.buffer
        while True:
            complete = buffer.complete(_SENSORS)
            if self._cur is None:
                if not complete:
                    return
                self._cur = complete[0]
                self._publish_estimate(self._cur)
                continue
            cur = self._cur
            newest = complete[-1] if complete else None
            lag = self.param_values['max_lag']
            if lag and newest is not None and newest - cur > lag * stamp_ns(1, self.dt):
                self._skip_to(newest)
                continue
            if not (buffer.has(_ENC, cur) and buffer.has(_TIP, cur)):
                later = [s for s in complete if s > cur]
                if not later:
                    return
                self.samples_lost += self._integrate_to(later[0])
                self.log_throttled('warning', f'sample(s) lost before {later[0] * 1e-9:.4f} s: '
                                   f'integrated with the held inputs', _WARN_THROTTLE)
                self._publish_estimate(self._cur)
                continue
            inputs = self._inputs(cur)
            if inputs is None:
                if self._later_since is None and newest is not None and newest > cur:
                    self._later_since = time.monotonic()
                return
            self._step(cur, self._sample(cur), *inputs)
            self._publish_estimate(self._cur)

    def _integrate_to(self, target):
        """Step up to ``target`` with the buffered inputs where present, else the held ones."""
        count = 0
        while self._cur < target:
            cur = self._cur
            u = self.buffer.get(_CMD, cur, self._held_u)
            ref = self.buffer.get(_REF, cur, self._held_ref)
            self._step(cur, self._sample(cur), u, ref)
            count += 1
        return count

    def _skip_to(self, target):
        """Overload: integrate to the newest complete sample, publish only its estimate."""
        count = self._integrate_to(target)
        self.skipped += count
        self.log_throttled('warning', f'{count} samples behind the plant: integrated up to '
                           f'{target * 1e-9:.4f} s with the held inputs ({self.skipped} '
                           f'skipped estimates)', _WARN_THROTTLE)
        self._publish_estimate(self._cur)

    def watchdog_callback(self):
        """Step with the held inputs when those of the current sample are overdue."""
        after = self.param_values['republish_after']
        if after > 0.0 and self._cur is not None and not self._republish_done \
                and time.monotonic() - self._published_wall > after \
                and self._inputs(self._cur) is None:
            # the controller has not answered: the best-effort estimate may have been lost
            self._republish_done = True
            self.republished += 1
            self._send_estimate(self._cur)
        if self._cur is None or self._later_since is None:
            return
        if time.monotonic() - self._later_since < self.param_values['input_timeout']:
            return
        cur = self._cur
        u = self.buffer.get(_CMD, cur, self._held_u)
        ref = self.buffer.get(_REF, cur, self._held_ref)
        self.held_input_steps += 1
        self.log_throttled('warning', f'no command/reference for sample {cur * 1e-9:.4f} s within '
                           f"{self.param_values['input_timeout']} s: stepping with the held "
                           f'inputs', _WARN_THROTTLE)
        self._step(cur, self._sample(cur), u, ref)
        self._publish_estimate(self._cur)
        self._process()

    def _sample(self, ns):
        """``y_k`` (3,) of a stamp; missing parts from the last sample used."""
        last = self._last_y
        enc = self.buffer.get(_ENC, ns)
        tip = self.buffer.get(_TIP, ns)
        if enc is None:
            enc = last[:2] if last is not None else (0.0, 0.0)
        if tip is None:
            tip = (last[2],) if last is not None else (0.0,)
        return np.array((enc[0], enc[1], tip[0]))

    def _next_stamp(self, ns):
        k = index_from_ns(ns, self.dt)
        if stamp_ns(k, self.dt) != ns:
            self.off_grid += 1
            self.log_throttled('warning', f'stamp {ns} ns is not on the grid of dt = {self.dt} s: '
                               f'is the plant running with another dt?', _WARN_THROTTLE)
            return ns + stamp_ns(1, self.dt)
        return stamp_ns(k + 1, self.dt)

    def _step(self, ns, y, u, ref):
        """Step 6: ``xhat_k -> xhat_{k+1}``; each stamp once, in order."""
        try:
            self.observer.step(y, u, ref, self.dt)
        except (ValueError, FloatingPointError) as exc:
            self.failures += 1
            self.log_throttled('error', f'observer step at {ns * 1e-9:.4f} s failed, estimate '
                               f'kept: {exc}', _WARN_THROTTLE)
        self.steps += 1
        self._last_y = y
        self._held_u = u
        self._held_ref = ref
        nxt = self._next_stamp(ns)
        self._cur = nxt
        self._later_since = None
        self.buffer.drop_before(nxt)

    def _send_estimate(self, ns):
        self.estimated_encoders_publisher.publish(
            self._thc_layout.encode(ns, self.observer.clamped))
        xhat = self._xhat_layout.encode(ns, self.observer.xhat)
        self.estimated_state_publisher.publish(xhat)
        self.estimated_state_viz.publish(ns, xhat)

    def _publish_estimate(self, ns):
        """Step 2: ``estimated_encoders`` then ``estimated_state``, stamped ``ns``."""
        self._send_estimate(ns)
        self._published_wall = time.monotonic()
        self._republish_done = False
        second = ns // 1_000_000_000
        if second != self._last_second:
            self._last_second = second
            self._report(ns)

    def _report(self, stamp):
        """Observer health on ``/diagnostics`` at 1 Hz of sim time."""
        last = self.observer.last
        trouble = (self.samples_lost + self.held_input_steps + self.skipped, self.failures)
        if self.failures > self._reported[1]:
            level, message = DiagnosticStatus.ERROR, 'observer steps failed (non-finite)'
        elif trouble[0] > self._reported[0]:
            level, message = DiagnosticStatus.WARN, 'samples lost or inputs held'
        else:
            level, message = DiagnosticStatus.OK, 'estimating'
        self._reported = trouble
        self.publish_status(level, message, observer_status(
            last.lambda_min if last is not None else float('nan'),
            last.dls_used if last is not None else False, self.steps, self.observer.field, {
                'samples_lost': self.samples_lost,
                'held_input_steps': self.held_input_steps,
                'rejected_messages': self.rejected,
                'stale_messages': self.stale,
                'failed_steps': self.failures,
                'off_grid_stamps': self.off_grid,
                'time_resets': self.resets,
                'unconfirmed_jumps': self.unconfirmed_jumps,
                'skipped_estimates': self.skipped,
                'republished_estimates': self.republished,
            }), stamp)


def main(args=None):
    """Run the observer node (``ros2 run flexarm_ros observer``)."""
    return run(ObserverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
