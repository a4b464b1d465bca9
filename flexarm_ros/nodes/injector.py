"""
``injector``: faults and collisions fired into the running plant.

The ``event.*`` parameters describe one event with the fields of a scenario
file's ``events`` entry; ``~/fire`` (``std_srvs/srv/Trigger``) checks it and
adds it to the plant's perturbation state, ``~/clear`` ends every event the
injector fired at the current sim time. The plant's state is its validated
``events`` parameter: the injector reads it (``plant/get_parameters``) and
sets the full new list (``plant/set_parameters``), so that the plant checks
the list and refuses it with a reason; a rejected request leaves the plant
unchanged. With ``scenario`` set the injector sends that scenario's events
once the plant's parameter services are up, and publishes those it added
(the plant publishes the events it started with itself).

Times are sim times: "now" is the plant's latest ``/clock``, a negative or
past ``event.start`` means now, ``event.duration`` 0 means until cleared.
Every accepted event is published on ``sim/events``, reliable and
transient-local so that a recorder joining late still gets them: a
``std_msgs/String`` holding a JSON object, the event in the scenario schema
with its resolved ``start`` and ``end`` (``null``: open-ended), ``source``
(``injector`` or ``scenario``), ``action`` (``fire``, ``clear`` or
``schedule``), ``time`` (the sim time of the action), ``preset`` for a
collision fired with one, and ``cancelled: true`` for a cleared event that
had not begun (its ``end`` is then its ``start``).
"""

import json
import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import Trigger
import yaml

from flexarm_ros.core.scenario import (
    ActuatorFault, COLLISION_PRESETS, load_scenario, MAX_DURATION, scenario_from_dict,
    ScenarioError)
from flexarm_ros.core.yamlsafe import safe_load
from flexarm_ros.nodes.common import (
    CLOCK_QOS, EVENTS_QOS, FlexarmNode, ns_from_stamp, ParamSpec, parse_events, run,
    steady_clock, time_from_ns, Topics)

__all__ = [
    'EVENTS_QOS',
    'EVENTS_TOPIC',
    'EVENT_TYPES',
    'InjectorNode',
    'PRESETS',
    'event_from_parameters',
    'injector_specs',
    'main',
    'normalize_events',
]

#: Topic of the accepted events (relative to the namespace).
EVENTS_TOPIC = Topics.EVENTS
#: Name of the plant node, relative to the injector's namespace.
PLANT_NODE = 'plant'

EVENT_TYPES = ('actuator_fault', 'collision')
FAULT_MODES = ('efficiency', 'stuck', 'zero', 'bias')
#: Values of ``event.preset``: none, or a point of :data:`COLLISION_PRESETS`.
PRESETS = ('',) + tuple(COLLISION_PRESETS)
MAPPINGS = ('paper', 'full')
#: Bound of ``event.bias`` [N m] and of each ``event.force`` component [N].
MAX_BIAS = 1e3
MAX_FORCE = 1e3

_NS_PER_S = 1_000_000_000
_SCHEDULE_POLL = 0.1
_WARN_THROTTLE = 5.0


class _PresetSpec(ParamSpec):
    """``event.preset``: a string whose choices include the empty string."""

    @property
    def constraints(self):
        """Human-readable constraints, the descriptor's ``additional_constraints``."""
        return "one of: '' (none: event.link and event.position), " + \
            ', '.join(self.choices[1:])

    def check(self, value):
        """Validate a preset name (``''`` for none)."""
        if not isinstance(value, str) or value not in self.choices:
            raise ValueError(f"{self.name}: expected '' or one of "
                             f"{', '.join(self.choices[1:])}, got {value!r}")
        return value


def injector_specs():
    """Return the injector's parameters: ``event.*``, ``scenario`` and ``plant_timeout``."""
    return [
        ParamSpec('event.type', 'actuator_fault', 'Kind of the event ~/fire sends',
                  choices=EVENT_TYPES),
        ParamSpec('event.motor', 1, 'actuator_fault: the faulty motor', lo=1, hi=2),
        ParamSpec('event.mode', 'efficiency',
                  'actuator_fault: efficiency (delivers event.efficiency x the command), '
                  'stuck (keeps the torque of its first step), zero (no torque) or bias '
                  '(the command + event.bias)', choices=FAULT_MODES),
        ParamSpec('event.efficiency', 0.1,
                  'actuator_fault, mode efficiency: fraction of the commanded torque the '
                  'motor delivers (the paper: 0.1)', lo=0.0, hi=1.0),
        ParamSpec('event.bias', 0.0,
                  'actuator_fault, mode bias: torque added to the command [N m]',
                  lo=-MAX_BIAS, hi=MAX_BIAS),
        _PresetSpec('event.preset', '',
                    "collision: the paper's contact point, O1 (elbow: link 1 at 1.0) or O2e "
                    "(deformed forearm tip: link 2 at 1.0); '' = event.link and "
                    'event.position. Not allowed for an actuator_fault', choices=PRESETS),
        ParamSpec('event.link', 1, 'collision without preset: the link pushed, 1 or 2',
                  lo=1, hi=2),
        ParamSpec('event.position', 1.0,
                  'collision without preset: contact point as a fraction of the link length',
                  lo=0.0, hi=1.0),
        ParamSpec('event.force', [-1.0, -1.0],
                  'collision: planar force (Fx, Fy) in the world frame [N]',
                  lo=-MAX_FORCE, hi=MAX_FORCE, length=2),
        ParamSpec('event.mapping', 'paper',
                  'collision: paper (extra joint torques J_P(theta_c)^T F) or full '
                  '(generalized force J_P(q)^T F of the deformed point)', choices=MAPPINGS),
        ParamSpec('event.start', -1.0,
                  'Sim time the event begins [s]; negative or already past = now (the '
                  "plant's latest /clock)", lo=-MAX_DURATION, hi=MAX_DURATION),
        ParamSpec('event.duration', 0.0,
                  'How long the event lasts [s]; 0 = until ~/clear', lo=0.0, hi=MAX_DURATION),
        ParamSpec('scenario', '',
                  'Scenario file or bundled name (nominal, actuator_fault, collisions) whose '
                  "events are sent to the plant once it is up; '' = none", read_only=True),
        ParamSpec('plant_timeout', 5.0,
                  "Wall time a request waits for the plant's parameter services [s]",
                  lo=0.0, hi=MAX_DURATION, strict=True),
    ]


def _ns(seconds):
    return int(round(seconds * _NS_PER_S))


def normalize_events(data, what='events'):
    """
    Validate a list of events and return it in the scenario schema.

    Parameters
    ----------
    data : str or list
        YAML/JSON text (the plant's ``events`` parameter) or a list of dicts.
    what : str
        Name of the list in error messages.

    Returns
    -------
    list of dict
        The events as ``to_dict()`` gives them: presets resolved to ``link``
        and ``position``, open ends ``None``.

    Raises
    ------
    ValueError
        If the text is not YAML or an event is invalid (the message names it).

    """
    if isinstance(data, str):
        try:
            data = safe_load(data, source=what) if data.strip() else []
        except yaml.YAMLError as exc:
            detail = ' '.join(str(exc).split())
            raise ValueError(f'{what}: not valid YAML: {detail}') from None
    if data is None:
        data = []
    try:
        scenario = scenario_from_dict(
            {'name': 'injector', 'duration': MAX_DURATION, 'initial_state': [0.0] * 8,
             'events': data}, source=what)
    except ScenarioError as exc:
        raise ValueError(str(exc)) from None
    return [ev.to_dict() for ev in scenario.events]


def event_from_parameters(values, now):
    """
    Build the event the ``event.*`` parameters describe, its times resolved.

    Parameters
    ----------
    values : dict
        The injector's parameter values (``event.type`` ... ``event.duration``).
    now : float
        Current sim time [s]; a negative or earlier ``event.start`` becomes it.

    Returns
    -------
    dict
        The event in the scenario schema, normalized as by :func:`normalize_events`.

    Raises
    ------
    ValueError
        On a combination the schema does not allow (e.g. a preset on an
        actuator fault) or a time the plant cannot take; the message names the
        ``event.*`` parameter.

    """
    now_ns = _ns(now)
    start_ns = max(_ns(values['event.start']), now_ns)
    duration = values['event.duration']
    start = time_from_ns(start_ns)
    end = time_from_ns(start_ns + _ns(duration)) if duration > 0.0 else None
    if not start < MAX_DURATION:
        raise ValueError(f'event.start: the plant takes events that start before '
                         f'{MAX_DURATION:g} s of sim time, got {start!r}')
    kind = values['event.type']
    event = {'type': kind, 'start': start, 'end': end}
    if kind == 'actuator_fault':
        if values['event.preset']:
            raise ValueError(f"event.preset: {values['event.preset']!r} is a collision point, "
                             f"not allowed for an actuator_fault (set event.preset to '')")
        mode = values['event.mode']
        event.update({'motor': values['event.motor'], 'mode': mode})
        if mode == 'efficiency':
            event['efficiency'] = values['event.efficiency']
        elif mode == 'bias':
            event['bias'] = values['event.bias']
    else:
        if values['event.preset']:
            event['preset'] = values['event.preset']
        else:
            event.update({'link': values['event.link'],
                          'position': values['event.position']})
        event.update({'force': list(values['event.force']),
                      'mapping': values['event.mapping']})
    try:
        return normalize_events([event], 'event')[0]
    except ValueError as exc:
        raise ValueError(str(exc).replace('events[0].', 'event.', 1)) from None


def _overlapping_fault(event, events):
    """Return the first fault of ``events`` on ``event``'s motor overlapping it, or None."""
    if event['type'] != ActuatorFault.type:
        return None
    end = math.inf if event['end'] is None else event['end']
    for other in events:
        if other['type'] != ActuatorFault.type or other['motor'] != event['motor']:
            continue
        other_end = math.inf if other['end'] is None else other['end']
        if event['start'] < other_end and other['start'] < end:
            return other
    return None


class _PlantError(Exception):
    """A request the plant did not take: ``reason`` is the response message."""


class InjectorNode(FlexarmNode):
    """
    Fires faults and collisions into the plant through its ``events`` parameter.

    Parameters
    ----------
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    """

    def __init__(self, **kwargs):
        super().__init__('injector', 'injector', **kwargs)
        self.declare_specs(injector_specs())
        self.schedule = self._load_schedule(self.param_values['scenario'])
        #: Events this node fired that are still in the plant's list (normalized dicts).
        self.fired = []
        self.fires = 0
        self.clears = 0
        self.rejections = 0
        self.schedule_sent = False
        self.clock_ns = None
        # fire, clear and the schedule run one at a time; the clients and the
        # wait timers they await live in a reentrant group so they run meanwhile
        self._request_group = MutuallyExclusiveCallbackGroup()
        self._wait_group = ReentrantCallbackGroup()
        plant = PLANT_NODE
        self.get_client = self.create_client(GetParameters, f'{plant}/get_parameters',
                                             callback_group=self._wait_group)
        self.set_client = self.create_client(SetParameters, f'{plant}/set_parameters',
                                             callback_group=self._wait_group)
        self.plant_services = {
            client: self.resolve_service_name(client.srv_name)
            for client in (self.get_client, self.set_client)}
        self.events_publisher = self.create_publisher(String, EVENTS_TOPIC, EVENTS_QOS)
        self.clock_subscription = self.create_subscription(
            Clock, Topics.CLOCK, self.clock_callback, CLOCK_QOS)
        self.fire_service = self.create_service(
            Trigger, '~/fire', self.fire_callback, callback_group=self._request_group)
        self.clear_service = self.create_service(
            Trigger, '~/clear', self.clear_callback, callback_group=self._request_group)
        self._schedule_timer = None
        if self.schedule:
            self._schedule_timer = self.create_timer(
                _SCHEDULE_POLL, self.schedule_callback, callback_group=self._request_group,
                clock=steady_clock())
        self.enable_parameter_validation()
        what = f"{len(self.schedule)} events of scenario {self.param_values['scenario']!r}" \
            if self.schedule else 'no scenario'
        self.get_logger().info(
            f'injector ready ({what}); plant: {self.plant_services[self.set_client]}')

    # ------------------------------------------------------------------ parameters

    @staticmethod
    def _load_schedule(name):
        """Return the events of scenario ``name`` (``''``: none); ``ValueError`` if invalid."""
        if not name:
            return []
        try:
            scenario = load_scenario(name)
        except ScenarioError as exc:
            raise ValueError(f'scenario: {exc}') from None
        return [ev.to_dict() for ev in scenario.events]

    # ------------------------------------------------------------------ time

    def clock_callback(self, msg):
        """Track the plant's sim time."""
        self.clock_ns = ns_from_stamp(msg.clock)

    @property
    def now(self):
        """The plant's current sim time [s]: its latest ``/clock`` (0 before the first)."""
        return time_from_ns(self.clock_ns or 0)

    # ------------------------------------------------------------------ services

    async def fire_callback(self, request, response):
        """``~/fire``: add the event of the ``event.*`` parameters to the plant's list."""
        now = self.now
        try:
            event = event_from_parameters(self.param_values, now)
        except ValueError as exc:
            return self._reject(response, 'fire', f'invalid event: {exc}')
        deadline = time.monotonic() + self.param_values['plant_timeout']
        try:
            current = await self._plant_events(deadline)
            # resolve the times again with the clock as it is now that the plant answered
            now = self.now
            try:
                event = event_from_parameters(self.param_values, now)
            except ValueError as exc:
                return self._reject(response, 'fire', f'invalid event: {exc}')
            other = _overlapping_fault(event, current)
            if other is not None:
                return self._reject(
                    response, 'fire',
                    f'invalid event: the fault of motor {event["motor"]} from '
                    f'{event["start"]!r} s overlaps a fault of the same motor already in the '
                    f'plant: {json.dumps(other)}')
            await self._set_plant_events(current + [event], deadline)
        except _PlantError as exc:
            return self._reject(response, 'fire', str(exc))
        self.fired.append(event)
        self.fires += 1
        preset = self.param_values['event.preset']
        self._publish_event(event, 'injector', 'fire', now, **({'preset': preset} if preset
                                                               else {}))
        response.success = True
        response.message = f'fired {json.dumps(event)}'
        self.get_logger().info(response.message)
        self._status(DiagnosticStatus.OK, 'event fired', now)
        return response

    async def clear_callback(self, request, response):
        """``~/clear``: end every event this node fired at the current sim time."""
        deadline = time.monotonic() + self.param_values['plant_timeout']
        try:
            current = await self._plant_events(deadline)
            now = self.now
            new, ended = [], []
            for event in current:
                if event not in self.fired or (event['end'] is not None
                                               and event['end'] <= now):
                    new.append(event)
                    continue
                if event['start'] >= now:  # not begun yet: it never happens
                    ended.append(dict(event, end=event['start'], cancelled=True))
                    continue
                cut = dict(event, end=now)
                new.append(cut)
                ended.append(cut)
            if ended:
                await self._set_plant_events(new, deadline)
        except _PlantError as exc:
            return self._reject(response, 'clear', str(exc))
        # every injector event is now over, cancelled or no longer in the plant
        self.fired = []
        for event in ended:
            self._publish_event(event, 'injector', 'clear', now)
        self.clears += 1
        response.success = True
        response.message = f'cleared {len(ended)} events at t = {now!r} s' if ended else \
            'nothing to clear: no injector event is active or pending'
        self.get_logger().info(response.message)
        self._status(DiagnosticStatus.OK, 'events cleared', now)
        return response

    async def schedule_callback(self):
        """Send the scenario's events once the plant's parameter services are up."""
        if self.schedule_sent or not (self.get_client.service_is_ready()
                                      and self.set_client.service_is_ready()):
            return
        now = self.now
        deadline = time.monotonic() + self.param_values['plant_timeout']
        name = self.param_values['scenario']
        try:
            current = await self._plant_events(deadline)
            missing = [ev for ev in self.schedule if ev not in current]
            if missing:
                await self._set_plant_events(current + missing, deadline)
        except _PlantError as exc:
            if 'not reachable' in str(exc):
                self.get_logger().warning(f'scenario {name!r}: {exc}; retrying',
                                          throttle_duration_sec=_WARN_THROTTLE)
                return
            self.schedule_sent = True
            self._cancel_schedule()
            self.get_logger().error(f'scenario {name!r} not sent: {exc}')
            self._status(DiagnosticStatus.ERROR, f'scenario not sent: {exc}', now)
            return
        self.schedule_sent = True
        self._cancel_schedule()
        for event in missing:  # the plant published those it started with
            self._publish_event(event, 'scenario', 'schedule', now)
        self.get_logger().info(f'scenario {name!r}: {len(self.schedule)} events in the plant '
                               f'({len(missing)} added)')
        self._status(DiagnosticStatus.OK, 'scenario sent', now)

    def _cancel_schedule(self):
        if self._schedule_timer is not None:
            self._schedule_timer.cancel()
            self.destroy_timer(self._schedule_timer)
            self._schedule_timer = None

    def _reject(self, response, action, reason):
        self.rejections += 1
        response.success = False
        response.message = reason
        self.get_logger().warning(f'{action} rejected: {reason}')
        self._status(DiagnosticStatus.WARN, f'{action} rejected: {reason}', self.now)
        return response

    # ------------------------------------------------------------------ the plant

    async def _plant_events(self, deadline):
        """Return the plant's current event list, normalized; raise :class:`_PlantError`."""
        request = GetParameters.Request(names=['events'])
        result = await self._call(self.get_client, request, deadline)
        values = list(result.values)
        if len(values) != 1 or values[0].type != ParameterType.PARAMETER_STRING:
            name = self.plant_services[self.get_client]
            raise _PlantError(f"plant refused: {name} has no string parameter 'events'")
        try:
            return normalize_events(values[0].string_value, "the plant's events")
        except ValueError as exc:
            raise _PlantError(f'plant refused: its current events are invalid: {exc}') from None

    async def _set_plant_events(self, events, deadline):
        """Set the plant's ``events`` to ``events``; raise :class:`_PlantError` if refused."""
        text = json.dumps(events)
        try:
            parse_events(text)  # what the plant checks, for a reason before any change
        except ValueError as exc:
            raise _PlantError(f'invalid event list: {exc}') from None
        param = ParameterMsg(name='events', value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=text))
        result = await self._call(self.set_client, SetParameters.Request(parameters=[param]),
                                  deadline)
        if len(result.results) != 1:
            raise _PlantError('plant refused: unexpected set_parameters response')
        if not result.results[0].successful:
            raise _PlantError(f'plant refused the event list: {result.results[0].reason}')

    async def _call(self, client, request, deadline):
        """Call ``client`` and wait for the answer until ``deadline`` (monotonic seconds)."""
        timeout = self.param_values['plant_timeout']
        name = self.plant_services[client]
        while not client.service_is_ready():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                raise _PlantError(f'plant not reachable: {name} not available '
                                  f'within {timeout:g} s')
            await self._sleep(min(remaining, 0.02))
        future = client.call_async(request)
        while not future.done():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                client.remove_pending_request(future)
                raise _PlantError(f'plant not reachable: {name} did not answer '
                                  f'within {timeout:g} s')
            await self._sleep(remaining, future)
        if future.exception() is not None:
            raise _PlantError(f'plant not reachable: {future.exception()}')
        return future.result()

    async def _sleep(self, seconds, wake_on=None):
        """Yield to the executor for ``seconds`` (wall), or until ``wake_on`` is done."""
        waiter = Future()

        def wake(_=None):
            if not waiter.done():
                waiter.set_result(None)

        timer = self.create_timer(max(seconds, 1e-4), wake, callback_group=self._wait_group,
                                  clock=steady_clock())
        if wake_on is not None:
            wake_on.add_done_callback(wake)
        try:
            await waiter
        finally:
            timer.cancel()
            self.destroy_timer(timer)

    # ------------------------------------------------------------------ outputs

    def _publish_event(self, event, source, action, now, **extra):
        message = dict(event, **extra, source=source, action=action, time=now)
        self.events_publisher.publish(String(data=json.dumps(message)))

    def _status(self, level, message, now):
        self.publish_status(level, message, {
            't': now,
            'fired': self.fires,
            'cleared': self.clears,
            'rejected': self.rejections,
            'active_injector_events': len(self.fired),
            'scenario': self.param_values['scenario'] or '-',
            'scenario_sent': self.schedule_sent,
        })


def main(args=None):
    """Run the injector node (``ros2 run flexarm_ros injector``)."""
    return run(InjectorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
