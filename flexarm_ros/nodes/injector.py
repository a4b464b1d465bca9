"""
``injector``: faults and collisions fired into the running plant.

The ``event.*`` parameters describe one event with the fields of a scenario
file's ``events`` entry; ``~/fire`` (``std_srvs/srv/Trigger``) checks it and
adds it to the plant's perturbation state, ``~/clear`` ends every event the
injector fired at the current sim time. The plant's state is its validated
``events`` parameter: the injector reads it (``plant/get_parameters``) and
sets the full new list (``plant/set_parameters``) with rclpy's
``AsyncParameterClient``, so that the plant checks the list and refuses it
with a reason; a rejected request leaves the plant unchanged. With
``scenario`` set the injector sends that scenario's events once the plant's
parameter services are up, and publishes those it added (the plant publishes
the events it started with itself).

Requests. Each fire, clear and the schedule is one read-modify-write of the
plant's list; they run one at a time, in the order they arrived, so that no
update is lost. Every request gets one answer: done, refused with the reason
(an invalid or overlapping event, the plant's refusal, ``plant not
reachable`` when the plant did not answer the get or the set within
``plant_timeout`` each), or ``busy: ...`` when it waited ``plant_timeout``
behind earlier requests without reaching the plant, or :data:`MAX_QUEUED`
requests already wait; so within three times ``plant_timeout`` (busy
answers leave one per 20 ms tick: a client with the default depth of 10
loses responses that arrive in a burst). The services keep 1000 requests
(:data:`REQUEST_QOS`, not the default 10) until the executor takes them.

How a service answers later. The answer depends on the plant, but rclpy
sends what a service callback returns as soon as it returns: its executors
(``Executor._take_service`` and the C++ EventsExecutor alike) call the
service's ``send_response(response, header)`` with it. A coroutine callback
could wait for the plant, but the EventsExecutor of rclpy 7 drops
coroutines, and a callback that blocks would stall the executor the plant
may share. So the callbacks only check and queue the request, and the
injector's two services get their own ``send_response``: for a queued
request it keeps the header with the job instead of sending, and the job
sends the response with that header once the plant has answered. Everything
else is plain callbacks chained by the futures' done-callbacks plus a 20 ms
wall timer that runs only while requests wait (deadlines, waiting for the
plant's services); so the node runs on every executor, the default
EventsExecutor included, and a lock keeps the queue consistent under the
MultiThreadedExecutor.

Times are sim times: "now" is the plant's latest ``/clock`` (a raw
subscription taken when needed, decoded with the contract's
:func:`~flexarm_ros.contract.codec.decode_clock`), a negative or past ``event.start`` means now,
``event.duration`` 0 means until cleared.
Every accepted event is published on ``sim/events``, reliable and
transient-local so that a recorder joining late still gets them: a
``std_msgs/String`` holding a JSON object, the event in the scenario schema
with its resolved ``start`` and ``end`` (``null``: open-ended), ``source``
(``injector`` or ``scenario``), ``action`` (``fire``, ``clear`` or
``schedule``), ``time`` (the sim time of the action), ``preset`` for a
collision fired with one, and ``cancelled: true`` for a cleared event that
had not begun (its ``end`` is then its ``start``).
"""

import collections
import functools
import json
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import Trigger

from flexarm_ros.contract.codec import decode_clock, MessageError
from flexarm_ros.core.scenario import (
    ActuatorFault, load_scenario, MAX_DURATION, scenario_from_dict, ScenarioError)
from flexarm_ros.nodes.common import (
    CLOCK_QOS, EVENTS_QOS, FlexarmNode, node_specs, ParamSpec, run, steady_clock,
    time_from_ns, Topics)
from flexarm_ros.nodes.drain import Drained, DrainedSubscriptions, take_latest
from flexarm_ros.nodes.events import read_events
from flexarm_ros.schema import EVENT_TYPES, setting

__all__ = [
    'EVENTS_QOS',
    'EVENTS_TOPIC',
    'EVENT_TYPES',
    'InjectorNode',
    'MAX_QUEUED',
    'PRESETS',
    'REQUEST_QOS',
    'event_from_parameters',
    'injector_specs',
    'main',
    'normalize_events',
]

#: Topic of the accepted events (relative to the namespace).
EVENTS_TOPIC = Topics.EVENTS
#: Name of the plant node, relative to the injector's namespace.
PLANT_NODE = 'plant'

#: Values of ``event.preset``: none, or a point of :data:`~flexarm_ros.schema.COLLISION_PRESETS`.
PRESETS = setting('event.preset').choices

#: QoS of ``~/fire`` and ``~/clear``: the services default (reliable,
#: volatile) keeping 1000 requests instead of 10, so that a burst of requests
#: that arrives before the executor takes them is not overwritten.
REQUEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: Requests waiting for the plant behind the running one; more are answered busy.
MAX_QUEUED = 100

_NS_PER_S = 1_000_000_000
_SCHEDULE_POLL = 0.1
#: Period of the wall timer that runs while requests wait: deadlines, services [s].
_TICK = 0.02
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
    return node_specs('injector', classes={'event.preset': _PresetSpec})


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
        data = read_events(data, what)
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
    """
    A request the plant did not take; the message is the response's.

    ``unreachable`` tells a plant that did not answer (or a request that never
    reached it) from a refusal: the schedule retries the former.
    """

    def __init__(self, reason, unreachable=False):
        super().__init__(reason)
        self.unreachable = unreachable


class _Job:
    """
    One read-modify-write of the plant's ``events``: a fire, a clear or the schedule.

    Parameters
    ----------
    action : str
        ``fire``, ``clear`` or ``schedule``.
    plan : callable
        ``plan(job, current)`` gets the plant's list and returns ``(new, commit)``:
        the list to set (None: no change) and what to do once the plant took it;
        raises :class:`_PlantError` to refuse.
    fail : callable
        ``fail(job, error)`` reports a :class:`_PlantError`.
    response : std_srvs.srv.Trigger.Response or None
        The response held back until the job is done (None for the schedule).
    queued_until : float
        Monotonic time after which the job, still queued, is answered busy.

    """

    __slots__ = ('action', 'plan', 'fail', 'response', 'queued_until', 'header', 'done',
                 'stage', 'deadline', 'future', 'commit')

    def __init__(self, action, plan, fail, response, queued_until):
        self.action = action
        self.plan = plan
        self.fail = fail
        self.response = response
        self.queued_until = queued_until
        #: The request header, once rclpy hands it to ``send_response``.
        self.header = None
        self.done = False
        #: None (queued or done), 'wait' (for the services), 'get' or 'set'.
        self.stage = None
        self.deadline = None
        self.future = None
        self.commit = None


class InjectorNode(DrainedSubscriptions, FlexarmNode):
    """
    Fires faults and collisions into the plant through its ``events`` parameter.

    Parameters
    ----------
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    """

    def __init__(self, **kwargs):
        super().__init__('injector', 'injector', sim_time=False, **kwargs)
        self.declare_specs(injector_specs())
        self.schedule = self._load_schedule(self.param_values['scenario'])
        #: Events this node fired that are still in the plant's list (normalized dicts).
        self.fired = []
        self.fires = 0
        self.clears = 0
        self.rejections = 0
        self.schedule_sent = False
        self._clock_ns = None
        # the request queue: the callbacks of the services, the tick timer and the
        # plant's answers may run in several threads (MultiThreadedExecutor)
        self._lock = threading.RLock()
        self._queue = collections.deque()
        self._active = None
        self._held = {}
        self._senders = {}
        self._schedule_job = None
        self.plant = AsyncParameterClient(self, PLANT_NODE)
        self.plant_services = {
            name: self.resolve_service_name(f'{PLANT_NODE}/{name}')
            for name in ('get_parameters', 'set_parameters')}
        self.events_publisher = self.create_publisher(String, EVENTS_TOPIC, EVENTS_QOS)
        # not dispatched per message (1 kHz): the latest is taken when "now" is needed
        self.clock_subscription = self.create_subscription(
            Clock, Topics.CLOCK, Drained(self.clock_callback), CLOCK_QOS, raw=True)
        self.fire_service = self._create_trigger('fire', self.fire_callback)
        self.clear_service = self._create_trigger('clear', self.clear_callback)
        self._tick_timer = self.create_timer(_TICK, self._tick, clock=steady_clock(),
                                             autostart=False)
        self._schedule_timer = None
        if self.schedule:
            self._schedule_timer = self.create_timer(
                _SCHEDULE_POLL, self.schedule_callback, clock=steady_clock())
        self.enable_parameter_validation()
        what = f"{len(self.schedule)} events of scenario {self.param_values['scenario']!r}" \
            if self.schedule else 'no scenario'
        self.get_logger().info(
            f"injector ready ({what}); plant: {self.plant_services['set_parameters']}")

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

    def clock_callback(self, data):
        """Track the plant's sim time from a serialized ``rosgraph_msgs/Clock``."""
        try:
            self._clock_ns = decode_clock(data)
        except MessageError:  # not a plain CDR Clock: the last good time stays
            pass

    @property
    def clock_ns(self):
        """The plant's latest ``/clock`` [ns] (taken now from the subscription), None before."""
        data = take_latest(self.clock_subscription)
        if data is not None:
            self.clock_callback(data)
        return self._clock_ns

    @property
    def now(self):
        """The plant's current sim time [s]: its latest ``/clock`` (0 before the first)."""
        return time_from_ns(self.clock_ns or 0)

    # ------------------------------------------------------------------ services

    def _create_trigger(self, action, callback):
        """
        Create the Trigger service ``~/<action>`` whose queued requests answer later.

        rclpy sends what a service callback returns with ``send_response(response,
        header)`` as soon as it returns; this service's ``send_response`` holds a
        queued request's response back, keeps the header with its job, and sends
        it when the job is done (:meth:`_answer`).
        """
        service = self.create_service(Trigger, f'~/{action}', callback,
                                      qos_profile=REQUEST_QOS)
        send = service.send_response
        self._senders[action] = send

        def send_response(response, header):
            with self._lock:
                job = self._held.get(id(response))
                if job is not None and job.response is response:
                    if not job.done:
                        job.header = header
                        return
                    del self._held[id(response)]
            send(response, header)

        service.send_response = send_response
        return service

    def fire_callback(self, request, response):
        """``~/fire``: add the event of the ``event.*`` parameters to the plant's list."""
        try:
            event_from_parameters(self.param_values, self.now)
        except ValueError as exc:
            return self._reject(response, 'fire', f'invalid event: {exc}')
        return self._submit('fire', self._plan_fire, response)

    def clear_callback(self, request, response):
        """``~/clear``: end every event this node fired at the current sim time."""
        return self._submit('clear', self._plan_clear, response)

    def schedule_callback(self):
        """Queue the scenario's events once the plant's parameter services are up."""
        with self._lock:
            if self.schedule_sent or self._schedule_job is not None \
                    or not self.plant.services_are_ready():
                return
            timeout = self.param_values['plant_timeout']
            self._schedule_job = _Job('schedule', self._plan_schedule, self._schedule_failed,
                                      None, time.monotonic() + timeout)
            self._queue.append(self._schedule_job)
            self._pump()

    def _submit(self, action, plan, response):
        """Queue a request; return its response, sent when the plant has answered."""
        with self._lock:
            if len(self._queue) >= MAX_QUEUED:
                return self._reject(
                    response, action, f'busy: {len(self._queue)} requests already wait for '
                    f'the plant (at most {MAX_QUEUED}); not sent, try again')
            # what the caller gets should an executor send the response right away
            response.success = False
            response.message = 'no answer: the response was sent before the plant answered'
            timeout = self.param_values['plant_timeout']
            job = _Job(action, plan, self._request_failed, response,
                       time.monotonic() + timeout)
            self._held[id(response)] = job
            self._queue.append(job)
            self._pump()
            return response

    def _plan_fire(self, job, current):
        # resolve the times with the clock as it is now that the plant answered
        now = self.now
        try:
            event = event_from_parameters(self.param_values, now)
        except ValueError as exc:
            raise _PlantError(f'invalid event: {exc}') from None
        other = _overlapping_fault(event, current)
        if other is not None:
            raise _PlantError(
                f'invalid event: the fault of motor {event["motor"]} from '
                f'{event["start"]!r} s overlaps a fault of the same motor already in the '
                f'plant: {json.dumps(other)}')
        preset = self.param_values['event.preset']

        def commit():
            self.fired.append(event)
            self.fires += 1
            self._publish_event(event, 'injector', 'fire', now,
                                **({'preset': preset} if preset else {}))
            response = job.response
            response.success = True
            response.message = f'fired {json.dumps(event)}'
            self.get_logger().info(response.message)
            self._status(DiagnosticStatus.OK, 'event fired', now)

        return current + [event], commit

    def _plan_clear(self, job, current):
        now = self.now
        new, ended = [], []
        for event in current:
            if event not in self.fired or (event['end'] is not None and event['end'] <= now):
                new.append(event)
                continue
            if event['start'] >= now:  # not begun yet: it never happens
                ended.append(dict(event, end=event['start'], cancelled=True))
                continue
            cut = dict(event, end=now)
            new.append(cut)
            ended.append(cut)

        def commit():
            # every injector event is now over, cancelled or no longer in the plant
            self.fired = []
            for event in ended:
                self._publish_event(event, 'injector', 'clear', now)
            self.clears += 1
            response = job.response
            response.success = True
            response.message = f'cleared {len(ended)} events at t = {now!r} s' if ended \
                else 'nothing to clear: no injector event is active or pending'
            self.get_logger().info(response.message)
            self._status(DiagnosticStatus.OK, 'events cleared', now)

        return (new if ended else None), commit

    def _plan_schedule(self, job, current):
        now = self.now
        name = self.param_values['scenario']
        missing = [ev for ev in self.schedule if ev not in current]

        def commit():
            self._schedule_job = None
            self.schedule_sent = True
            self._cancel_schedule()
            for event in missing:  # the plant published those it started with
                self._publish_event(event, 'scenario', 'schedule', now)
            self.get_logger().info(f'scenario {name!r}: {len(self.schedule)} events in the '
                                   f'plant ({len(missing)} added)')
            self._status(DiagnosticStatus.OK, 'scenario sent', now)

        return (current + missing if missing else None), commit

    def _request_failed(self, job, error):
        self._reject(job.response, job.action, str(error))

    def _schedule_failed(self, job, error):
        self._schedule_job = None
        name = self.param_values['scenario']
        if error.unreachable:
            self.log_throttled('warning', f'scenario {name!r}: {error}; retrying', _WARN_THROTTLE)
            return
        self.schedule_sent = True
        self._cancel_schedule()
        self.get_logger().error(f'scenario {name!r} not sent: {error}')
        self._status(DiagnosticStatus.ERROR, f'scenario not sent: {error}', self.now)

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

    # ------------------------------------------------------------------ the queue

    def _pump(self):
        """Start the next queued job if none runs; keep the tick on while any waits."""
        while self._active is None and self._queue \
                and self._queue[0].queued_until > time.monotonic():
            job = self._queue.popleft()
            self._active = job
            job.deadline = time.monotonic() + self.param_values['plant_timeout']
            self._request_events(job)
        if (self._active is not None or self._queue) and self._tick_timer.is_canceled():
            self._tick_timer.reset()

    def _tick(self):
        """Time out or retry the running job; answer the first queued one that waited too long."""
        with self._lock:
            now = time.monotonic()
            timeout = self.param_values['plant_timeout']
            # one per tick: a client with the default depth of 10 loses responses
            # that arrive in a burst before its executor takes them
            if self._queue and self._queue[0].queued_until <= now:
                job = self._queue.popleft()
                job.done = True
                job.fail(job, _PlantError(
                    f'busy: waited plant_timeout = {timeout:g} s behind earlier requests '
                    f'without reaching the plant ({len(self._queue)} more wait); not sent, '
                    f'try again', unreachable=True))
                self._answer(job)
                self._pump()
            job = self._active
            if job is not None:
                if job.stage == 'wait':
                    self._request_events(job)
                elif now >= job.deadline:
                    future, stage = job.future, job.stage
                    job.stage = job.future = None
                    if future is not None:
                        future.cancel()
                    name = self.plant_services[f'{stage}_parameters']
                    late = '; the plant may still take the change' if stage == 'set' else ''
                    self._fail(job, _PlantError(
                        f'plant not reachable: {name} did not answer within {timeout:g} s'
                        f'{late}', unreachable=True))
            if self._active is None and not self._queue:
                self._tick_timer.cancel()

    def _request_events(self, job):
        """Ask the plant for its list, or wait (ticks) until its services are up."""
        if not self.plant.services_are_ready():
            job.stage = 'wait'
            if time.monotonic() >= job.deadline:
                timeout = self.param_values['plant_timeout']
                self._fail(job, _PlantError(
                    f"plant not reachable: {self.plant_services['get_parameters']} (the "
                    f'parameter services of {self.plant.remote_node_name!r}) not available '
                    f'within {timeout:g} s', unreachable=True))
            return
        job.stage = 'get'
        future = self.plant.get_parameters(['events'],
                                           callback=functools.partial(self._got_events, job))
        if job.stage == 'get':  # the callback may have run already
            job.future = future

    def _got_events(self, job, future):
        with self._lock:
            if job is not self._active or job.stage != 'get':
                return  # timed out meanwhile
            job.stage = job.future = None
            try:
                current = self._plant_events(future)
                new, commit = job.plan(job, current)
            except _PlantError as exc:
                self._fail(job, exc)
                return
            if new is None:
                commit()
                self._finish(job)
                return
            job.commit = commit
            job.stage = 'set'
            # the set has a plant_timeout of its own: a late answer would still change the plant
            job.deadline = time.monotonic() + self.param_values['plant_timeout']
            future = self.plant.set_parameters(
                [Parameter('events', Parameter.Type.STRING, json.dumps(new))],
                callback=functools.partial(self._set_done, job))
            if job.stage == 'set':
                job.future = future

    def _set_done(self, job, future):
        with self._lock:
            if job is not self._active or job.stage != 'set':
                return
            job.stage = job.future = None
            try:
                if future.exception() is not None:
                    raise _PlantError(f'plant not reachable: {future.exception()}',
                                      unreachable=True)
                results = future.result().results
                if len(results) != 1:
                    raise _PlantError('plant refused: unexpected set_parameters response')
                if not results[0].successful:
                    raise _PlantError(f'plant refused the event list: {results[0].reason}')
            except _PlantError as exc:
                self._fail(job, exc)
                return
            job.commit()
            self._finish(job)

    def _plant_events(self, future):
        """Return the plant's events of a ``get_parameters`` answer; raise :class:`_PlantError`."""
        if future.exception() is not None:
            raise _PlantError(f'plant not reachable: {future.exception()}', unreachable=True)
        values = list(future.result().values)
        if len(values) != 1 or values[0].type != ParameterType.PARAMETER_STRING:
            raise _PlantError(f"plant refused: {self.plant_services['get_parameters']} has "
                              f"no string parameter 'events'")
        try:
            return normalize_events(values[0].string_value, "the plant's events")
        except ValueError as exc:
            raise _PlantError(f'plant refused: its current events are invalid: {exc}') from None

    def _fail(self, job, error):
        job.fail(job, error)
        self._finish(job)

    def _finish(self, job):
        """Mark the running job done, answer it and start the next one."""
        job.done = True
        if self._active is job:
            self._active = None
        self._answer(job)
        self._pump()

    def _answer(self, job):
        """Send a done job's response once rclpy has handed over its request header."""
        if job.response is None or job.header is None:
            return  # the schedule, or send_response sends it when the header comes
        self._held.pop(id(job.response), None)
        self._senders[job.action](job.response, job.header)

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
            'queued': len(self._queue),
            'scenario': self.param_values['scenario'] or '-',
            'scenario_sent': self.schedule_sent,
        }, self.clock_ns or 0)


def main(args=None):
    """Run the injector node (``ros2 run flexarm_ros injector``)."""
    return run(InjectorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
