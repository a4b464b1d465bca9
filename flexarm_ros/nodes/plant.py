"""
``plant``: the Flexarm hardware emulator node around :class:`flexarm_ros.core.plant.Plant`.

Publishes ``/clock``, the true state ``sim/state`` (and its viewer copy
``viz/state``, :class:`~flexarm_ros.nodes.base.ViewerCopy`), the sensors ``encoders``,
``tip_deflection`` (and ``tip_deflection/stamped``, the same sample with its
stamp) and, after each step, ``sim/applied_torque``; subscribes to
``torque_command``. Every per-sample message is published as CDR bytes from
the layouts of :mod:`flexarm_ros.contract` and the commands are taken raw;
which command acts over a step is decided by the core's
:class:`~flexarm_ros.core.stepping.CommandGate` (commands filed by stamp; a
stale one or one stamped more than ``max_command_ahead`` samples ahead is
counted and never applied).

``clock_mode: lockstep`` (default) steps event-wise: sample ``k`` is published
at sim time ``t_k = k dt``, the command stamped ``t_k`` triggers the step to
``k + 1`` and the next sample. When no valid answer arrives within
``step_timeout`` wall seconds the step is taken with the held command and the
timeout is counted and reported. ``clock_mode: realtime`` steps by the wall
clock at ``1 / dt`` whatever the other nodes do: each timer tick takes every
step that is due (a late tick catches up, counted as ``overruns``), each with
the command stamped for its sample when it came in time, else the held one
(counted missed), and zero torque once the held command is older than
``sensors.command_timeout``.

With ``autostart: true`` (default) stepping starts when the loop is connected
(:meth:`PlantNode.connection_problem`: a ``torque_command`` publisher, an
``encoders`` subscriber and every endpoint the graph knows on the plant's
topics matched, so that no subscriber misses sample 0), or after
``start_delay`` wall seconds. With ``autostart: false`` the plant publishes
``/clock`` 0 (again whenever a new ``/clock`` subscriber matches) and takes no
step, in either clock mode, until its ``~/start`` service
(``std_srvs/srv/Trigger``) is called; the response says what happened:
``started``, ``already running``, or ``refused`` with the reason (the loop is
not connected yet and ``start_delay`` has not elapsed since the node came up,
the run is complete, the plant diverged). ``flexarm-run`` starts its runs
this way once every node is connected. With ``duration > 0`` the run stops
after ``duration / dt`` steps with a ``run complete`` diagnostic; the node
stays up, and a larger ``duration`` set live resumes the same run.

``events`` (faults and collisions) may be set while running (the injector
node does): the new list acts from the next step, a still-active ``stuck``
fault that is in the new list (same motor, mode and start) keeps the torque
it recorded, and each change is reported on ``/diagnostics`` (``perturbations
changed``). The initial ``events`` (parameter file, scenario) are published
once at startup on ``sim/events`` (reliable, transient local) in the
injector's format (:mod:`flexarm_ros.nodes.injector`: the event in the
scenario schema, ``source`` ``scenario``, ``action`` ``schedule``, ``time``
0), the ground truth of a recording; later changes come from the injector,
which publishes them itself.
"""

import json
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from flexarm_ros.contract.codec import encode_clock, encode_float64, MessageError
from flexarm_ros.contract.diagnostics import plant_status, START_COMPLETE
from flexarm_ros.contract.stamps import stamp_ns
from flexarm_ros.contract.topics import (
    CLOCK_QOS, COMMAND_PUB_QOS, COMMAND_QOS, EVENTS_QOS, LAYOUTS, SENSOR_QOS, Topics)
from flexarm_ros.core.plant import Plant
from flexarm_ros.core.sensors import SensorModel
from flexarm_ros.core.stepping import carry_stuck_torques, CommandGate, LatencyMeter
from flexarm_ros.nodes.common import (
    check_model, FlexarmNode, node_specs, parse_events, run, steady_clock, ViewerCopy)
from flexarm_ros.nodes.injector import normalize_events
from flexarm_ros.schema import CLOCK_MODES

__all__ = ['CLOCK_MODES', 'PlantNode', 'STRUCTURAL', 'main']

#: Parameters that define the run: changes are refused once stepping has started.
STRUCTURAL = ('dt', 'initial_state', 'integrator', 'clock_mode', 'sensors.profile',
              'sensors.seed')
_START_POLL = 0.02
_WARN_THROTTLE = 1.0


class PlantNode(FlexarmNode):
    """
    The emulated Flexarm: physics, sensors, actuators and the simulated clock.

    Parameters
    ----------
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    """

    def __init__(self, **kwargs):
        super().__init__('plant', 'plant', sim_time=False, **kwargs)
        specs = node_specs('plant')
        # sensors.profile first: its value gives the defaults of the other sensors.*
        profile = self.declare_specs(
            [s for s in specs if s.name == 'sensors.profile'])['sensors.profile']
        self.declare_specs([s for s in node_specs('plant', profile)
                            if s.name != 'sensors.profile'])
        self.started = False
        self.validate_parameters(self.param_values, set())  # raises on a bad override
        self.plant = self._build_plant(self.param_values)
        self._warm_up()

        # the observer's inputs first: they are on the critical path of the loop
        self.encoders_publisher = self.create_publisher(
            JointState, Topics.ENCODERS, SENSOR_QOS)
        self.tip_stamped_publisher = self.create_publisher(
            JointState, Topics.TIP_DEFLECTION_STAMPED, SENSOR_QOS)
        self.state_publisher = self.create_publisher(JointState, Topics.SIM_STATE, SENSOR_QOS)
        self.state_viz = ViewerCopy(self, JointState, Topics.SIM_STATE, SENSOR_QOS)
        self.tip_publisher = self.create_publisher(Float64, Topics.TIP_DEFLECTION, SENSOR_QOS)
        self.clock_publisher = self.create_publisher(Clock, Topics.CLOCK, CLOCK_QOS)
        self.applied_publisher = self.create_publisher(
            JointState, Topics.APPLIED_TORQUE, COMMAND_PUB_QOS)
        self.command_subscription = self.create_subscription(
            JointState, Topics.TORQUE_COMMAND, self.torque_command_callback, COMMAND_QOS,
            raw=True)
        self._encoders_layout = LAYOUTS[Topics.ENCODERS]
        self._tip_layout = LAYOUTS[Topics.TIP_DEFLECTION_STAMPED]
        self._state_layout = LAYOUTS[Topics.SIM_STATE]
        self._applied_layout = LAYOUTS[Topics.APPLIED_TORQUE]
        self._command_layout = LAYOUTS[Topics.TORQUE_COMMAND]

        self._reset_stepping()
        self.complete = False
        self.halted = False
        self.timeouts = 0
        self.rejected = 0
        self.overruns = 0
        self._sent_wall = 0.0
        self._missed_reported = 0
        self._last_second = -1
        self._created_wall = time.monotonic()
        self._start_wall = None
        self._start_k = 0
        self._step_timer = None
        self._clock_subscribers = -1
        self._awaiting = False
        self.events_publisher = self.create_publisher(String, Topics.EVENTS, EVENTS_QOS)
        self.start_service = self.create_service(Trigger, '~/start',
                                                 self.start_service_callback)
        self._start_timer = self.create_timer(_START_POLL, self.start_callback,
                                              clock=steady_clock())
        self.enable_parameter_validation()
        self._publish_initial_events()
        if self.param_values['autostart']:
            waiting = (f'waiting for a torque_command publisher and an encoders subscriber '
                       f"(at most start_delay={self.param_values['start_delay']} s)")
        else:
            waiting = f'autostart false: waiting for {self.start_service.service_name}'
            self._announce_clock()
        self.get_logger().info(
            f"{self.param_values['clock_mode']} plant ready: dt={self.plant.dt} s, "
            f"duration={self.param_values['duration']} s; {waiting}")

    def _reset_stepping(self):
        """Make the command gate and the latency meter for the current ``dt`` and step."""
        values = self.param_values
        gate = CommandGate(values['dt'], values['max_command_ahead'],
                           values['sensors.command_timeout'])
        gate.advance_to(self.plant.k)
        self.gate = gate
        self.latency = LatencyMeter(values['dt'])

    @property
    def held(self):
        """The command acting now (zero-order hold)."""
        return self.gate.held

    @property
    def stale(self):
        """Commands that came after their sample was stepped."""
        return self.gate.counts['stale_commands']

    @property
    def future(self):
        """Commands refused for a stamp too far ahead of the current sample."""
        return self.gate.counts['future_commands']

    @property
    def on_time(self):
        """Steps taken with the command stamped for their sample."""
        return self.gate.counts['commands_on_time']

    @property
    def missed(self):
        """Realtime steps taken without the command of their sample."""
        return self.gate.counts['commands_missed'] - self.timeouts

    @property
    def command_timed_out(self):
        """Whether the motors are at zero torque for lack of commands (realtime)."""
        return self.gate.timed_out

    # ------------------------------------------------------------------ parameters

    def validate_parameters(self, values, changed):
        """Refuse invalid runs, and changes of the run once stepping has started."""
        if self.started and changed & set(STRUCTURAL):
            names = ', '.join(sorted(changed & set(STRUCTURAL)))
            raise ValueError(f'{names}: cannot change once the run has started '
                             f'(k = {self.plant.k}); restart the node')
        check_model(values)
        dt = values['dt']
        ratio = values['duration'] / dt
        if abs(ratio - round(ratio)) > 1e-9 * max(ratio, 1.0):
            raise ValueError(f"duration: {values['duration']!r} s is not an integer multiple "
                             f'of dt = {dt!r} s')
        if changed & set(STRUCTURAL) or not changed:
            self._build_plant(values)
        elif 'events' in changed:
            parse_events(values['events'])

    def apply_parameters(self, changed):
        """Rebuild the physics before the start; retune live values while running."""
        values = self.param_values
        if changed & set(STRUCTURAL):
            self.plant = self._build_plant(values)
            self._reset_stepping()
            return
        sensors = self.plant.sensors
        sensors.encoder_cpr = values['sensors.encoder_cpr']
        sensors.tip_noise_std = values['sensors.tip_noise_std']
        sensors.torque_limit = np.asarray(values['sensors.torque_limit'], dtype=float)
        sensors.command_timeout = values['sensors.command_timeout']
        self.gate.command_timeout = values['sensors.command_timeout']
        self.gate.max_ahead = values['max_command_ahead']
        if 'events' in changed:
            self._set_perturbations(parse_events(values['events']))
        if 'duration' in changed and self.complete and not self.halted \
                and (self.n_steps == 0 or self.plant.k < self.n_steps):
            self.get_logger().info(f"duration extended to {values['duration']} s: resuming")
            self.complete = False
            self._begin_stepping()
        if 'step_timeout' in changed and self._step_timer is not None \
                and values['clock_mode'] == 'lockstep':
            self._step_timer.cancel()
            self.destroy_timer(self._step_timer)
            self._step_timer = self.create_timer(self._watchdog_period(),
                                                 self.watchdog_callback, clock=steady_clock())

    def _set_perturbations(self, perturbations):
        """Swap in a new event list from the next step, keeping recorded stuck torques."""
        rows = carry_stuck_torques(self.plant.perturbations.fault_rows,
                                   perturbations.fault_rows)
        self.plant.perturbations = perturbations
        k = self.plant.k
        t = self.plant.t
        values = self._status_values()
        values.update({
            'events': ' '.join(self.param_values['events'].split()),
            'faults': len(perturbations.faults),
            'collisions': len(perturbations.collisions),
            'active_faults': int(np.count_nonzero((rows[:, 0] <= t) & (t < rows[:, 1]))),
            'active_collisions': int(np.count_nonzero(
                (perturbations.collision_rows[:, 0] <= t)
                & (t < perturbations.collision_rows[:, 1]))),
        })
        self.publish_status(DiagnosticStatus.OK, 'perturbations changed', values,
                            self._stamp_ns(k))
        self.get_logger().info(
            f'events changed at k = {k}: {len(perturbations.faults)} faults, '
            f'{len(perturbations.collisions)} collisions')

    @staticmethod
    def _build_plant(values):
        sensors = SensorModel(
            values['sensors.profile'], encoder_cpr=values['sensors.encoder_cpr'],
            tip_noise_std=values['sensors.tip_noise_std'],
            torque_limit=tuple(values['sensors.torque_limit']),
            command_timeout=values['sensors.command_timeout'], seed=values['sensors.seed'])
        return Plant(check_model(values), values['initial_state'], values['dt'], sensors,
                     parse_events(values['events']), values['integrator'])

    def _warm_up(self):
        """Compile the kernels on a throwaway copy, so that step 0 is not late."""
        scratch = self._build_plant(self.param_values)
        scratch.measure()
        scratch.step(np.zeros(2))

    @property
    def n_steps(self):
        """Number of steps of the run, 0 when it runs forever."""
        return int(round(self.param_values['duration'] / self.plant.dt))

    # ------------------------------------------------------------------ stepping

    def connection_problem(self):
        """
        Why the loop is not connected yet, or None when stepping may start.

        Connected: ``torque_command`` has a publisher, ``encoders`` a subscriber,
        and every endpoint the graph knows on the plant's topics is matched, so
        that no subscriber misses sample 0.

        Returns
        -------
        str or None
            What is missing, e.g. ``'/flexarm/torque_command has no publisher'``.

        """
        command = self.command_subscription
        publishers = command.get_publisher_count()
        if publishers < 1:
            return f'{command.topic_name} has no publisher'
        if self.encoders_publisher.get_subscription_count() < 1:
            return f'{self.encoders_publisher.topic_name} has no subscriber'
        known = self.count_publishers(command.topic_name)
        if publishers < known:
            return f'{command.topic_name}: {publishers} of {known} known publishers matched'
        for pub in (self.encoders_publisher, self.tip_publisher, self.tip_stamped_publisher,
                    self.state_publisher, self.state_viz.publisher, self.applied_publisher):
            matched = pub.get_subscription_count()
            known = self.count_subscribers(pub.topic_name)
            if matched < known:
                return f'{pub.topic_name}: {matched} of {known} known subscribers matched'
        return None

    def connected(self):
        """Whether the loop is closed (:meth:`connection_problem` is None): stepping may start."""
        return self.connection_problem() is None

    def start_callback(self):
        """
        Before the start: with ``autostart``, start once the loop is connected.

        Or once ``start_delay`` has elapsed. With ``autostart`` false, announce
        ``/clock`` 0 to new subscribers instead, and wait for ``~/start``.
        """
        if not self.param_values['autostart']:
            self._announce_clock()
            return
        problem = self.connection_problem()
        waited = time.monotonic() - self._created_wall
        if problem is not None and waited < self.param_values['start_delay']:
            return
        if problem is not None:
            self.get_logger().warning(
                f'start_delay elapsed ({waited:.1f} s) before the loop was connected '
                f'({problem}): starting anyway')
        self._start()

    def start_service_callback(self, request, response):
        """
        ``~/start`` (``std_srvs/srv/Trigger``): start stepping now, and say what happened.

        ``success`` is True when the plant is stepping after the call (``started``
        or ``already running``); False, with the reason, when it refuses: the
        loop is not connected and ``start_delay`` has not elapsed since the
        node came up, the run is complete, or the plant diverged.
        """
        k = self.plant.k
        mode = self.param_values['clock_mode']
        response.success = False
        if self.halted:
            response.message = f'refused: the plant diverged at step {k}; restart the node'
        elif self.complete:
            response.message = (f'{START_COMPLETE} (k = {k}, duration = '
                                f"{self.param_values['duration']} s); set a larger duration "
                                f'to resume it')
        elif self.started:
            response.success = True
            response.message = f'already running ({mode}, k = {k})'
        else:
            problem = self.connection_problem()
            waited = time.monotonic() - self._created_wall
            delay = self.param_values['start_delay']
            if problem is not None and waited < delay:
                response.message = (f'refused: the loop is not connected yet ({problem}); '
                                    f'call again once it is (or after start_delay = {delay} s)')
            else:
                self._start()
                response.success = True
                response.message = f'started ({mode}, k = {k})' + (
                    f'; the loop is not connected: {problem}' if problem is not None else '')
        if response.success:
            self.get_logger().info(f'~/start: {response.message}')
        else:
            self.get_logger().warning(f'~/start: {response.message}')
        return response

    def _start(self):
        """Stop waiting and begin stepping (sample 0 is published now)."""
        if self._start_timer is not None:
            self._start_timer.cancel()
            self.destroy_timer(self._start_timer)
            self._start_timer = None
        self.started = True
        self.get_logger().info(f"stepping started ({self.param_values['clock_mode']})")
        self._begin_stepping()

    def _announce_clock(self):
        """Publish ``/clock`` 0 (waiting for ``~/start``) when new subscribers have matched."""
        count = self.clock_publisher.get_subscription_count()
        if count > self._clock_subscribers and self.param_values['publish_clock']:
            self.clock_publisher.publish(encode_clock(self._stamp_ns(self.plant.k)))
        self._clock_subscribers = count

    def _publish_initial_events(self):
        """Publish the initial ``events`` once on ``sim/events``, as the injector's schedule."""
        events = normalize_events(self.param_values['events'])
        for event in events:
            message = dict(event, source='scenario', action='schedule', time=0.0)
            self.events_publisher.publish(String(data=json.dumps(message)))
        if events:
            self.get_logger().info(f'{len(events)} initial events published on '
                                   f'{self.events_publisher.topic_name}')

    def _begin_stepping(self):
        self._start_wall = time.monotonic()
        self._start_k = self.plant.k
        self.gate.advance_to(self.plant.k)
        if self.param_values['clock_mode'] == 'lockstep':
            self._step_timer = self.create_timer(self._watchdog_period(),
                                                 self.watchdog_callback, clock=steady_clock())
        else:
            self._step_timer = self.create_timer(self.plant.dt, self.realtime_callback,
                                                 clock=steady_clock())
        self._publish_sample()

    def _watchdog_period(self):
        return min(max(self.param_values['step_timeout'] / 10.0, 0.001), 0.05)

    def _stamp_ns(self, k):
        return stamp_ns(k, self.plant.dt)

    def _publish_sample(self, applied=None):
        """
        Step 1 of the loop: the sensors of sample k, ``sim/state``, then ``/clock``.

        The observer's inputs go out first, as they are on the critical path of
        the loop; ``sim/state``, the unstamped tip, ``/clock`` (which no node of
        the loop reads) and the applied torque of the step just taken
        (``applied``: its stamp [ns] and values) follow. Every message is CDR
        bytes from the contract's layouts.
        """
        k = self.plant.k
        ns = self._stamp_ns(k)
        y = self.plant.measure()
        self.encoders_publisher.publish(self._encoders_layout.encode(ns, y[:2]))
        self.tip_stamped_publisher.publish(self._tip_layout.encode(ns, y[2:3]))
        self._awaiting = True
        self._sent_wall = time.monotonic()
        self.latency.sent(k, self._sent_wall)
        self.gate.advance_to(k)
        x = self.plant.x
        state = self._state_layout.encode(ns, x)
        self.state_publisher.publish(state)
        self.state_viz.publish(ns, state)
        self.tip_publisher.publish(encode_float64(float(y[2])))
        if self.param_values['publish_clock']:
            self.clock_publisher.publish(encode_clock(ns))
        if applied is not None:
            self.applied_publisher.publish(self._applied_layout.encode(*applied))
        second = ns // 1_000_000_000
        if second != self._last_second:
            self._last_second = second
            self._report(ns)

    def _advance(self, u):
        """Step 5: integrate under ``u``, publish the torques, then sample k+1."""
        k = self.plant.k
        ns = self._stamp_ns(k)
        self._awaiting = False
        try:
            result = self.plant.step(u)
        except FloatingPointError as exc:
            self.halted = True
            self._stop(ns, DiagnosticStatus.ERROR, f'plant diverged at step {k}: {exc}')
            return
        applied = (ns, result.u_motor + result.u_ext)
        if self.n_steps and self.plant.k >= self.n_steps:
            self.applied_publisher.publish(self._applied_layout.encode(*applied))
            self._stop(ns, DiagnosticStatus.OK, 'run complete')
            return
        self._publish_sample(applied)

    def _stop(self, stamp, level, message):
        self.complete = True
        self._awaiting = False
        if self._step_timer is not None:
            self._step_timer.cancel()
            self.destroy_timer(self._step_timer)
            self._step_timer = None
        self.publish_status(level, message, self._status_values(), stamp)
        log = self.get_logger().info if level == DiagnosticStatus.OK else \
            self.get_logger().error
        log(f'{message}: {self.plant.k} steps, {self.timeouts} step timeouts, '
            f'{self.rejected} rejected commands, {self.throughput:.3g} sim s per wall s')

    @property
    def throughput(self):
        """Simulated seconds per wall second since stepping (re)started."""
        if self._start_wall is None:
            return 0.0
        wall = time.monotonic() - self._start_wall
        return (self.plant.k - self._start_k) * self.plant.dt / wall if wall > 0 else 0.0

    def torque_command_callback(self, data):
        """Step 5 trigger: file a valid command by stamp; in lockstep, the awaited one steps."""
        try:
            ns, u = self._command_layout.decode(data)
        except MessageError as exc:
            self.rejected += 1
            self.log_throttled('warning', f'torque command rejected ({exc}); holding the last '
                               f'valid command', _WARN_THROTTLE)
            return
        self.latency.answered(ns, time.monotonic())
        verdict = self.gate.offer(ns, u)
        if verdict == 'future':
            self.log_throttled('warning', f'torque command stamped {ns * 1e-9:.6g} s refused: '
                               f"more than {self.param_values['max_command_ahead']} samples "
                               f'after the current one ({self.gate.current * 1e-9:.6g} s)',
                               _WARN_THROTTLE)
            return
        if self.param_values['clock_mode'] == 'lockstep' and self._awaiting \
                and self.gate.ready():
            self._advance(self.gate.take()[0])

    def watchdog_callback(self):
        """Lockstep: step with the held command when the answer is ``step_timeout`` late."""
        if not self._awaiting:
            return
        waited = time.monotonic() - self._sent_wall
        if waited < self.param_values['step_timeout']:
            return
        self.timeouts += 1
        k = self.plant.k
        self.log_throttled('warning', f'no valid torque command for sample {k} within '
                           f'{waited:.3f} s: stepping with the held command ({self.timeouts} '
                           f'timeouts)', _WARN_THROTTLE)
        self.publish_status(DiagnosticStatus.WARN, 'step timeout', self._status_values(),
                            self._stamp_ns(k))
        self._advance(self.gate.take()[0])

    def realtime_callback(self):
        """Realtime: take every step that is due by the wall clock, each with its command."""
        if not self._awaiting:
            return
        due = self._start_k + int((time.monotonic() - self._start_wall) / self.plant.dt)
        if due - self.plant.k > 1:
            self.overruns += 1
        while self._awaiting and self.plant.k < due:
            was_timed_out = self.gate.timed_out
            u, _ = self.gate.take()
            k = self.plant.k
            if self.gate.timed_out and not was_timed_out:
                limit = self.plant.sensors.command_timeout
                self.get_logger().error(f'no torque command for {limit} s: motors at zero '
                                        f'torque')
                self.publish_status(DiagnosticStatus.ERROR,
                                    'command timeout: motors at zero torque',
                                    self._status_values(), self._stamp_ns(k))
            elif was_timed_out and not self.gate.timed_out:
                self.get_logger().info('torque commands resumed')
                self.publish_status(DiagnosticStatus.OK, 'commands resumed',
                                    self._status_values(), self._stamp_ns(k))
            self._advance(u)

    # ------------------------------------------------------------------ diagnostics

    def _status_values(self):
        counts = dict(self.gate.counts, step_timeouts=self.timeouts,
                      rejected_commands=self.rejected, overruns=self.overruns,
                      command_timeout_active=self.gate.timed_out)
        counts['commands_missed'] = self.missed
        counts.update(self.latency.summary())
        return plant_status(self.param_values['clock_mode'], self.plant.k, self.plant.dt,
                            counts, self.throughput)

    def _report(self, stamp):
        """Diagnostics at 1 Hz of sim time."""
        if self.command_timed_out:
            level, message = DiagnosticStatus.ERROR, 'command timeout: motors at zero torque'
        elif self.missed > self._missed_reported:
            level, message = DiagnosticStatus.WARN, 'late or missing torque commands'
        else:
            level, message = DiagnosticStatus.OK, 'running'
        self._missed_reported = self.missed
        self.publish_status(level, message, self._status_values(), stamp)


def main(args=None):
    """Run the plant node (``ros2 run flexarm_ros plant``)."""
    return run(PlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
