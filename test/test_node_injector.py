"""
Tests of the injector node against an in-process plant.

A gated responder answers the plant's samples only up to a step the test
chooses, so the plant is held at a known sample when an event is fired and
every applied torque can be compared with the core ``Plant`` stepped with the
same event.
"""

import itertools
import json
import math
import struct
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import serialize_message
from ros_helpers import Recorder, wait_for
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from flexarm_ros.contract.codec import decode_clock
from flexarm_ros.core.params import model_params
from flexarm_ros.core.perturbations import Collision, Fault, PerturbationSet
from flexarm_ros.core.plant import Plant
from flexarm_ros.core.sensors import SensorModel
from flexarm_ros.nodes.common import (
    COMMAND_QOS, DIAGNOSTICS_QOS, index_from_ns, joint_state, JOINTS, make_node_executor,
    NODE_EXECUTORS, SENSOR_QOS, stamp_from_ns, stamp_ns)
from flexarm_ros.nodes.injector import (
    event_from_parameters, EVENTS_QOS, InjectorNode, MAX_QUEUED)
from flexarm_ros.nodes.plant import PlantNode

X0 = [0.3, -0.2, 0.01, -0.005, 0.1, 0.0, 0.0, 0.0]
DT = 1e-3
_names = itertools.count()


@pytest.fixture
def ns():
    return f'/injector_test_{next(_names)}'


class Stepper:
    """Answer the plant's samples with ``effort(k)``, but only those with ``k < limit``."""

    def __init__(self, ros, ns, effort):
        self.effort = effort
        self.limit = 0
        self.pending = None
        self.lock = threading.Lock()
        self.node = ros.node('stepper', namespace=ns)
        self.publisher = self.node.create_publisher(JointState, 'torque_command', COMMAND_QOS)
        self.node.create_subscription(JointState, 'encoders', self.callback, SENSOR_QOS)

    def callback(self, msg):
        with self.lock:
            self.pending = msg.header.stamp
            self._answer()

    def _answer(self):
        if self.pending is None:
            return
        k = index_from_ns(self.pending.sec * 10 ** 9 + self.pending.nanosec, DT)
        if k < self.limit:
            stamp, self.pending = self.pending, None
            self.publisher.publish(joint_state(stamp, JOINTS, effort=self.effort(k)))

    def advance(self, limit, plant, injector=None):
        """Let the plant step to sample ``limit`` and wait there (and for the injector's clock)."""
        with self.lock:
            self.limit = limit
            self._answer()
        wait_for(lambda: plant.plant.k == limit, 10.0, f'the plant to reach sample {limit}')
        if injector is not None:
            wait_for(lambda: injector.clock_ns == stamp_ns(limit, DT), 5.0,
                     f'the injector to see /clock at sample {limit}')


class Rig:
    """A plant held by a :class:`Stepper`, an injector and a recorder in one namespace."""

    def __init__(self, ros, ns, effort=lambda k: (0.0, 0.0), plant=None, injector=None,
                 with_plant=True, injector_executor=None):
        self.ros = ros
        self.rec = ros.add(Recorder(ros.context, {
            'applied': (JointState, 'sim/applied_torque', COMMAND_QOS),
            'events': (String, 'sim/events', EVENTS_QOS),
            'diag': (DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
        }, name='recorder', namespace=ns))
        self.stepper = Stepper(ros, ns, effort)
        self.plant = None
        if with_plant:
            params = {'initial_state': X0, 'step_timeout': 30.0, **(plant or {})}
            self.plant = ros.add(PlantNode(context=ros.context, namespace=ns,
                                           parameter_overrides=_overrides(params)))
        self.injector = InjectorNode(context=ros.context, namespace=ns,
                                     parameter_overrides=_overrides(injector or {}))
        self.spinner = None
        if injector_executor is None:
            ros.add(self.injector)
        else:
            self.spinner = Spinner(injector_executor, self.injector, ros.context)
        self.client = ros.parameter_client(self.rec, self.injector)
        self.fire_client = self.rec.create_client(Trigger, f'{ns}/injector/fire')
        self.clear_client = self.rec.create_client(Trigger, f'{ns}/injector/clear')
        wait_for(lambda: self.fire_client.service_is_ready()
                 and self.clear_client.service_is_ready(), 10.0, 'the injector services')
        if self.plant is not None:
            wait_for(lambda: self.plant.started, 10.0, 'the plant to start')

    def set_event(self, **params):
        """Set ``event.*`` parameters of the injector (``event_mode`` for ``event.mode``)."""
        items = [Parameter(name.replace('_', '.', 1), value=value)
                 for name, value in params.items()]
        results = self.ros.result(self.client.set_parameters(items)).results
        for item, result in zip(items, results):
            assert result.successful, (item.name, result.reason)

    def call(self, client):
        return self.ros.result(client.call_async(Trigger.Request()), timeout=20.0)

    def fire(self, **params):
        self.set_event(**params)
        return self.call(self.fire_client)

    def clear(self):
        return self.call(self.clear_client)

    def plant_events(self):
        return json.loads(self.plant.get_parameter('events').value)

    def messages(self, count, timeout=5.0):
        wait_for(lambda: self.rec.count('events') >= count, timeout,
                 f'{count} messages on sim/events')
        return [json.loads(m.data) for m in self.rec.get('events')]

    def applied(self, n):
        """Return the applied torques of steps 0..n-1, by stamp."""
        wait_for(lambda: self.rec.count('applied') >= n, 10.0, f'{n} applied torques')
        by_k = {index_from_ns(m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec, DT):
                list(m.effort) for m in self.rec.get('applied')}
        return np.array([by_k[k] for k in range(n)])

    def plant_statuses(self, message):
        return [s for m in self.rec.get('diag') for s in m.status
                if s.name == self.plant.status_name and s.message == message]


class Spinner:
    """Spin one node on an executor of ``make_node_executor`` in a thread of its own."""

    def __init__(self, name, node, context):
        self.node = node
        self.executor, self.name = make_node_executor(name, node, context)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while context_ok(self.node) and not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5.0)
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def context_ok(node):
    return node.context.ok()


def _overrides(params):
    return [Parameter(name, value=value) for name, value in params.items()]


def reference_torques(effort, n, faults=(), collisions=()):
    """Return the applied torques of the core plant under the same commands and events."""
    plant = Plant(model_params(), X0, DT, SensorModel(), PerturbationSet(faults, collisions))
    out = []
    for k in range(n):
        result = plant.step(np.array(effort(k), dtype=float))
        out.append(result.u_motor + result.u_ext)
    return np.array(out)


# ---------------------------------------------------------------------------- interface

EVENT_PARAMS = ['event.type', 'event.motor', 'event.mode', 'event.efficiency', 'event.bias',
                'event.preset', 'event.link', 'event.position', 'event.force',
                'event.mapping', 'event.start', 'event.duration', 'scenario', 'plant_timeout']


def test_parameters_services_and_topic(ros, ns, cleanup):
    rig = Rig(ros, ns, with_plant=False)
    desc = {d.name: d for d in ros.result(rig.client.describe_parameters(EVENT_PARAMS))
            .descriptors}
    assert set(desc) == set(EVENT_PARAMS)
    assert all(d.description for d in desc.values())
    types = {'event.type': 'STRING', 'event.motor': 'INTEGER', 'event.mode': 'STRING',
             'event.efficiency': 'DOUBLE', 'event.bias': 'DOUBLE', 'event.preset': 'STRING',
             'event.link': 'INTEGER', 'event.position': 'DOUBLE',
             'event.force': 'DOUBLE_ARRAY', 'event.mapping': 'STRING',
             'event.start': 'DOUBLE', 'event.duration': 'DOUBLE', 'scenario': 'STRING',
             'plant_timeout': 'DOUBLE'}
    for name, kind in types.items():
        assert desc[name].type == getattr(ParameterType, f'PARAMETER_{kind}'), name
    ranges = {'event.efficiency': (0.0, 1.0), 'event.position': (0.0, 1.0),
              'event.duration': (0.0, 3600.0)}
    for name, (lo, hi) in ranges.items():
        rng = desc[name].floating_point_range[0]
        assert (rng.from_value, rng.to_value) == (lo, hi), name
    for name in ('event.motor', 'event.link'):
        rng = desc[name].integer_range[0]
        assert (rng.from_value, rng.to_value) == (1, 2), name
    assert desc['event.bias'].floating_point_range
    assert desc['event.start'].floating_point_range[0].from_value < 0.0
    assert 'exactly 2' in desc['event.force'].additional_constraints
    assert 'collision' in desc['event.type'].additional_constraints
    for word in ('efficiency', 'stuck', 'zero', 'bias'):
        assert word in desc['event.mode'].additional_constraints
    assert 'O1' in desc['event.preset'].additional_constraints
    assert 'O2e' in desc['event.preset'].additional_constraints
    assert 'full' in desc['event.mapping'].additional_constraints
    assert desc['scenario'].read_only and not desc['event.type'].read_only
    services = dict(rig.rec.get_service_names_and_types())
    assert services[f'{ns}/injector/fire'] == ['std_srvs/srv/Trigger']
    assert services[f'{ns}/injector/clear'] == ['std_srvs/srv/Trigger']
    pubs = wait_for(lambda: [i for i in rig.rec.get_publishers_info_by_topic(f'{ns}/sim/events')
                             if i.node_name == 'injector'], 5.0, 'the sim/events publisher')
    assert pubs[0].topic_type == 'std_msgs/msg/String'
    assert pubs[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert pubs[0].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert rig.injector.get_namespace() == ns
    assert ros.add(InjectorNode(context=ros.context)).get_namespace() == '/flexarm'


@pytest.mark.parametrize('name, value, reason', [
    ('event.efficiency', 1.5, 'event.efficiency'),
    ('event.efficiency', -0.1, 'event.efficiency'),
    ('event.link', 3, 'event.link'),
    ('event.motor', 0, 'event.motor'),
    ('event.force', [math.nan, 0.0], 'event.force[0]: must be finite'),
    ('event.force', [1.0], 'event.force: expected 2 values'),
    ('event.mode', 'broken', 'event.mode: expected one of efficiency, stuck, zero, bias'),
    ('event.type', 'earthquake', 'event.type'),
    ('event.preset', 'O3', "event.preset: expected '' or one of O1, O2e"),
    ('event.mapping', 'rigid', 'event.mapping'),
    ('event.position', 1.5, 'event.position'),
    ('event.duration', -1.0, 'event.duration'),
    ('event.bias', math.inf, 'event.bias'),
    ('plant_timeout', 0.0, 'plant_timeout: must be > 0'),
    ('scenario', 'collisions', 'read-only'),
])
def test_out_of_range_parameters_refused(ros, ns, cleanup, name, value, reason):
    rig = Rig(ros, ns, with_plant=False)
    before = rig.injector.get_parameter(name).value
    result = ros.result(rig.client.set_parameters([Parameter(name, value=value)])).results[0]
    assert not result.successful
    assert reason in result.reason, result.reason
    assert rig.injector.get_parameter(name).value == before


def test_invalid_scenario_refused_at_construction(ros, cleanup, tmp_path):
    with pytest.raises(ValueError, match='scenario: .*not found'):
        InjectorNode(context=ros.context, namespace='/bad_scenario',
                     parameter_overrides=_overrides({'scenario': 'no_such_scenario'}))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('name: bad\nduration: 1.0\ninitial_state: [0, 0, 0, 0, 0, 0, 0, 0]\n'
                   'events: [{type: collision, start: 0.5}]\n', encoding='utf-8')
    with pytest.raises(ValueError, match=r'events\[0\]'):
        InjectorNode(context=ros.context, namespace='/bad_scenario',
                     parameter_overrides=_overrides({'scenario': str(bad)}))


# ---------------------------------------------------------------------------- rejections

@pytest.mark.parametrize('params, reason', [
    ({'event_type': 'actuator_fault', 'event_mode': 'efficiency', 'event_preset': 'O1'},
     "invalid event: event.preset: 'O1' is a collision point, not allowed for an "
     'actuator_fault'),
    ({'event_type': 'collision', 'event_start': 3600.0},
     'invalid event: event.start: the plant takes events that start before 3600 s'),
])
def test_invalid_fire_refused_plant_unchanged(ros, ns, cleanup, params, reason):
    rig = Rig(ros, ns)
    before = rig.plant.get_parameter('events').value
    response = rig.fire(**params)
    assert not response.success
    assert response.message.startswith(reason), response.message
    assert rig.plant.get_parameter('events').value == before
    assert rig.rec.count('events') == 0 and rig.injector.fired == []


def test_overlapping_fault_refused(ros, ns, cleanup):
    rig = Rig(ros, ns)
    assert rig.fire(event_type='actuator_fault', event_motor=1, event_mode='zero').success
    before = rig.plant.get_parameter('events').value
    response = rig.fire(event_mode='bias', event_bias=0.5, event_start=2.0)
    assert not response.success
    assert 'overlaps a fault of the same motor' in response.message, response.message
    assert rig.plant.get_parameter('events').value == before
    # motor 2 is free
    assert rig.fire(event_motor=2).success
    assert len(rig.plant_events()) == 2


def test_plant_not_reachable(ros, ns, cleanup):
    rig = Rig(ros, ns, with_plant=False, injector={'plant_timeout': 0.3})
    start = time.monotonic()
    response = rig.fire(event_type='collision', event_preset='O1')
    elapsed = time.monotonic() - start
    assert not response.success
    assert response.message.startswith('plant not reachable'), response.message
    assert f'{ns}/plant/get_parameters' in response.message
    assert 0.25 <= elapsed < 30.0  # the timeout, then a busy machine's stalls
    assert not rig.clear().success
    assert rig.rec.count('events') == 0


def test_plant_refusal_is_reported(ros, ns, cleanup):
    """A plant that refuses the new list: the reason comes back, its events stay as they were."""
    rig = Rig(ros, ns, with_plant=False)
    fake = ros.node('plant', namespace=ns)
    fake.declare_parameter('events', '[]')
    fake.add_on_set_parameters_callback(
        lambda params: SetParametersResult(successful=False, reason='events: locked by test'))
    response = rig.fire(event_type='actuator_fault', event_mode='zero')
    assert not response.success
    assert response.message == 'plant refused the event list: events: locked by test'
    assert fake.get_parameter('events').value == '[]'
    assert rig.injector.fired == [] and rig.rec.count('events') == 0


# ---------------------------------------------------------------------------- fire and clear

def test_fault_fired_now_acts_from_the_next_step(ros, ns, cleanup):
    def effort(k):
        return (0.4, -0.2)
    rig = Rig(ros, ns, effort=effort)
    rig.stepper.advance(5, rig.plant, rig.injector)
    response = rig.fire(event_type='actuator_fault', event_motor=1, event_mode='efficiency',
                        event_efficiency=0.25)
    assert response.success, response.message
    expected = {'type': 'actuator_fault', 'start': 0.005, 'end': None, 'motor': 1,
                'mode': 'efficiency', 'efficiency': 0.25}
    assert rig.plant_events() == [expected]
    msg = rig.messages(1)[0]
    assert msg == dict(expected, source='injector', action='fire', time=0.005)
    assert json.loads(response.message.split(' ', 1)[1]) == expected
    rig.stepper.advance(12, rig.plant)
    applied = rig.applied(12)
    np.testing.assert_array_equal(applied[:5], [[0.4, -0.2]] * 5)
    np.testing.assert_array_equal(applied[5:], [[0.1, -0.2]] * 7)
    ref = reference_torques(effort, 12, faults=[Fault(1, 'efficiency', 0.005,
                                                      efficiency=0.25)])
    np.testing.assert_array_equal(applied, ref)
    status = wait_for(lambda: rig.plant_statuses('perturbations changed'), 5.0,
                      'the plant diagnostic')
    values = {kv.key: kv.value for kv in status[-1].values}
    assert values['faults'] == '1' and values['collisions'] == '0'
    assert values['k'] == '5' and 'efficiency' in values['events']


def test_collision_with_duration_ends_on_time(ros, ns, cleanup):
    def effort(k):
        return (0.0, 0.0)
    rig = Rig(ros, ns, effort=effort)
    rig.stepper.advance(10, rig.plant, rig.injector)
    response = rig.fire(event_type='collision', event_preset='O2e', event_force=[-1.0, -1.0],
                        event_duration=0.005)
    assert response.success, response.message
    expected = {'type': 'collision', 'start': 0.01, 'end': 0.015, 'link': 2,
                'position': 1.0, 'force': [-1.0, -1.0], 'mapping': 'paper'}
    assert rig.plant_events() == [expected]
    assert rig.messages(1)[0] == dict(expected, preset='O2e', source='injector',
                                      action='fire', time=0.01)
    rig.stepper.advance(20, rig.plant)
    applied = rig.applied(20)
    active = np.any(applied != 0.0, axis=1)
    assert active.tolist() == [False] * 10 + [True] * 5 + [False] * 5
    ref = reference_torques(effort, 20, collisions=[
        Collision.preset('O2e', force=(-1.0, -1.0), start=0.01, end=0.015)])
    np.testing.assert_array_equal(applied, ref)


def test_clear_ends_open_ended_events(ros, ns, cleanup):
    def effort(k):
        return (0.4, -0.2)
    rig = Rig(ros, ns, effort=effort)
    rig.stepper.advance(5, rig.plant, rig.injector)
    assert rig.fire(event_type='actuator_fault', event_motor=2, event_mode='zero').success
    # a collision scheduled for later, which clear cancels
    assert rig.fire(event_type='collision', event_preset='O1', event_start=1.0).success
    assert len(rig.plant_events()) == 2
    rig.stepper.advance(8, rig.plant, rig.injector)
    response = rig.clear()
    assert response.success and 'cleared 2 events' in response.message, response.message
    assert rig.plant_events() == [{'type': 'actuator_fault', 'start': 0.005, 'end': 0.008,
                                   'motor': 2, 'mode': 'zero'}]
    cleared = [m for m in rig.messages(4) if m['action'] == 'clear']
    assert len(cleared) == 2
    assert cleared[0]['end'] == 0.008 and cleared[0]['time'] == 0.008
    assert cleared[1]['cancelled'] is True and cleared[1]['end'] == cleared[1]['start'] == 1.0
    rig.stepper.advance(12, rig.plant)
    applied = rig.applied(12)
    np.testing.assert_array_equal(applied[5:8], [[0.4, 0.0]] * 3)
    np.testing.assert_array_equal(applied[8:], [[0.4, -0.2]] * 4)
    np.testing.assert_array_equal(
        applied, reference_torques(effort, 12, faults=[Fault(2, 'zero', 0.005, 0.008)]))
    response = rig.clear()
    assert response.success and response.message.startswith('nothing to clear')
    assert rig.rec.count('events') == 4


def test_stuck_fault_keeps_its_torque_across_updates(ros, ns, cleanup):
    """Later updates of the plant's list keep the torque a running stuck fault recorded."""
    def effort(k):
        return (0.1 * k, -0.05 * k)
    rig = Rig(ros, ns, effort=effort)
    rig.stepper.advance(5, rig.plant, rig.injector)
    assert rig.fire(event_type='actuator_fault', event_motor=1, event_mode='stuck').success
    rig.stepper.advance(8, rig.plant, rig.injector)
    assert rig.fire(event_motor=2, event_mode='bias', event_bias=0.5).success
    rig.stepper.advance(10, rig.plant, rig.injector)
    assert rig.clear().success
    rig.stepper.advance(13, rig.plant)
    applied = rig.applied(13)
    ref = reference_torques(effort, 13, faults=[Fault(1, 'stuck', 0.005, 0.01),
                                                Fault(2, 'bias', 0.008, 0.01, bias=0.5)])
    np.testing.assert_allclose(applied[5:10, 0], 0.5, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(applied, ref)


# ---------------------------------------------------------------------------- concurrency

REQUESTS = 40


def _call_all(ros, ns, service, clients, count=REQUESTS, timeout=30.0):
    """Send ``count`` requests to ``service`` at once, from ``clients`` nodes; their responses."""
    callers = [ros.node(f'caller_{i}', namespace=ns).create_client(Trigger, service)
               for i in range(clients)]
    wait_for(lambda: all(c.service_is_ready() for c in callers), 10.0, f'{service}')
    futures = [callers[i % clients].call_async(Trigger.Request()) for i in range(count)]
    return _call_all_done(ros, futures, timeout)


@pytest.mark.slow
@pytest.mark.parametrize('clients', [1, 4, REQUESTS])
def test_concurrent_fires_are_all_answered(ros, ns, cleanup, clients):
    """
    40 ``~/fire`` requests in flight at once each get an answer (issue 9: 29 of 40 never did).

    Every accepted collision is in the plant's list, which holds nothing else (the
    read-modify-write of ``events`` loses no update); a request not taken is
    answered ``busy`` with the reason.
    """
    rig = Rig(ros, ns)
    rig.stepper.advance(3, rig.plant, rig.injector)
    rig.set_event(event_type='collision', event_preset='O1', event_duration=0.5)
    responses = _call_all(ros, ns, 'injector/fire', clients)
    accepted = [json.loads(r.message.split(' ', 1)[1]) for r in responses if r.success]
    refused = [r.message for r in responses if not r.success]
    assert all(m.startswith('busy: ') for m in refused), refused
    assert accepted
    expected = {'type': 'collision', 'start': 0.003, 'end': 0.503, 'link': 1,
                'position': 1.0, 'force': [-1.0, -1.0], 'mapping': 'paper'}
    assert accepted == [expected] * len(accepted)
    assert rig.plant_events() == accepted
    assert rig.injector.fires == len(accepted) == len(rig.injector.fired)
    assert rig.injector.rejections == len(refused)
    messages = rig.messages(len(accepted))
    assert [m['action'] for m in messages] == ['fire'] * len(accepted)


def test_concurrent_fires_of_one_fault_accept_one(ros, ns, cleanup):
    """Concurrent fires of the same open-ended fault: one is accepted, the others overlap it."""
    rig = Rig(ros, ns, injector={'plant_timeout': 60.0})  # a busy machine's stalls
    rig.stepper.advance(2, rig.plant, rig.injector)
    rig.set_event(event_type='actuator_fault', event_motor=2, event_mode='zero')
    responses = _call_all(ros, ns, 'injector/fire', 4, count=12)
    assert [r.success for r in responses].count(True) == 1
    assert all('overlaps a fault of the same motor' in r.message
               for r in responses if not r.success)
    assert rig.plant_events() == [{'type': 'actuator_fault', 'start': 0.002, 'end': None,
                                   'motor': 2, 'mode': 'zero'}]
    # concurrent clears: the first ends the fault, the others find nothing to clear
    rig.stepper.advance(4, rig.plant, rig.injector)
    responses = _call_all(ros, ns, 'injector/clear', 4, count=12)
    assert all(r.success for r in responses)
    assert sum(r.message.startswith('cleared 1 events') for r in responses) == 1
    assert rig.plant_events() == [{'type': 'actuator_fault', 'start': 0.002, 'end': 0.004,
                                   'motor': 2, 'mode': 'zero'}]


def test_busy_when_the_plant_does_not_answer(ros, ns, cleanup):
    """No plant: the first request times out, those queued behind it are answered busy."""
    rig = Rig(ros, ns, with_plant=False, injector={'plant_timeout': 0.3})
    responses = _call_all(ros, ns, 'injector/fire', 4, count=20)
    messages = [r.message for r in responses]
    assert not any(r.success for r in responses)
    unreachable = sum(m.startswith('plant not reachable') for m in messages)
    assert unreachable >= 1
    busy = [m for m in messages if m.startswith('busy: waited plant_timeout = 0.3 s')]
    assert len(busy) == len(messages) - unreachable >= 1, messages
    assert rig.injector.rejections == len(messages) and rig.rec.count('events') == 0
    # the queue is empty again: the next request gets the plant's answer
    assert rig.clear().message.startswith('plant not reachable')


@pytest.mark.slow
def test_busy_beyond_the_queue_bound(ros, ns, cleanup):
    """Requests beyond MAX_QUEUED waiting ones are answered busy at once; the others later."""
    Rig(ros, ns, with_plant=False, injector={'plant_timeout': 60.0})
    count = MAX_QUEUED + 50
    callers = [ros.node(f'caller_{i}', namespace=ns).create_client(Trigger, 'injector/fire')
               for i in range(10)]
    wait_for(lambda: all(c.service_is_ready() for c in callers), 10.0, 'the fire service')
    futures = [callers[i % 10].call_async(Trigger.Request()) for i in range(count)]
    over = count - MAX_QUEUED - 1  # one runs (waiting for the plant), MAX_QUEUED wait
    wait_for(lambda: sum(f.done() for f in futures) >= over, 20.0, 'the busy answers')
    done = [f.result().message for f in futures if f.done()]
    assert len(done) == over
    assert all(m.startswith(f'busy: {MAX_QUEUED} requests already wait for the plant')
               for m in done), done
    # the plant appears: the waiting requests are served (one fault, the others overlap it)
    fake = ros.node('plant', namespace=ns)
    fake.declare_parameter('events', '[]')
    responses = _call_all_done(ros, futures, 120.0)
    assert sum(r.success for r in responses) == 1
    assert sum('overlaps a fault of the same motor' in r.message
               for r in responses) == MAX_QUEUED
    assert len(json.loads(fake.get_parameter('events').value)) == 1


def _call_all_done(ros, futures, timeout):
    try:
        wait_for(lambda: all(f.done() for f in futures) or ros.errors, timeout)
    except AssertionError:
        raise AssertionError(f'{sum(f.done() for f in futures)} of {len(futures)} requests '
                             f'answered within {timeout} s') from None
    ros.check()
    return [f.result() for f in futures]


@pytest.mark.skipif('events' not in NODE_EXECUTORS, reason='rclpy has no EventsExecutor')
def test_runs_on_the_events_executor(ros, ns, cleanup):
    """No coroutine callback: the injector runs on the EventsExecutor, /clock and answers too."""
    rig = Rig(ros, ns, injector_executor='events', injector={'plant_timeout': 60.0})
    try:
        assert rig.spinner.name == 'events'
        rig.stepper.advance(4, rig.plant, rig.injector)
        rig.set_event(event_type='collision', event_preset='O2e', event_duration=0.002)
        responses = _call_all(ros, ns, 'injector/fire', 3, count=6)
        assert all(r.success for r in responses), [r.message for r in responses]
        expected = {'type': 'collision', 'start': 0.004, 'end': 0.006, 'link': 2,
                    'position': 1.0, 'force': [-1.0, -1.0], 'mapping': 'paper'}
        assert rig.plant_events() == [expected] * 6
        rig.stepper.advance(5, rig.plant, rig.injector)
        response = rig.clear()
        assert response.message.startswith('cleared 6 events at t = 0.005 s'), response.message
        assert rig.plant_events() == [dict(expected, end=0.005)] * 6
    finally:
        rig.spinner.close()


@pytest.mark.parametrize('ns_value', [0, 1, 999_999_999, 1_000_000_000, 12 * 10 ** 9 + 345,
                                      2 ** 31 * 10 ** 9 - 1])
def test_clock_decoded_from_the_raw_message(ns_value):
    data = serialize_message(Clock(clock=stamp_from_ns(ns_value)))
    assert decode_clock(data) == ns_value
    seconds, nanoseconds = divmod(ns_value, 10 ** 9)
    big_endian = bytes([0, 0, 0, 0]) + struct.pack('>iI', seconds, nanoseconds)
    assert decode_clock(big_endian) == ns_value


# ---------------------------------------------------------------------------- scenario

def test_scenario_schedule_sent_at_start(ros, ns, cleanup):
    rig = Rig(ros, ns, injector={'scenario': 'collisions'})
    wait_for(lambda: len(rig.plant_events()) == 2, 10.0, 'the schedule in the plant')
    o1 = {'type': 'collision', 'start': 10.0, 'end': 12.0, 'link': 1, 'position': 1.0,
          'force': [-1.0, -1.0], 'mapping': 'paper'}
    o2e = dict(o1, start=25.0, end=27.0, link=2)
    assert rig.plant_events() == [o1, o2e]
    messages = rig.messages(2)
    assert [m['action'] for m in messages] == ['schedule'] * 2
    assert all(m['source'] == 'scenario' for m in messages)
    assert [m['start'] for m in messages] == [10.0, 25.0]
    assert rig.injector.schedule_sent
    # a recorder that joins late still gets them (transient local)
    late = ros.add(Recorder(ros.context, {'events': (String, 'sim/events', EVENTS_QOS)},
                            name='late', namespace=ns))
    wait_for(lambda: late.count('events') == 2, 5.0, 'the history of sim/events')
    # an injector event fired next to the schedule; clear leaves the schedule alone
    rig.stepper.advance(3, rig.plant, rig.injector)
    assert rig.fire(event_type='actuator_fault', event_mode='zero').success
    assert len(rig.plant_events()) == 3
    assert rig.clear().success
    assert rig.plant_events()[:2] == [o1, o2e]


def test_schedule_adds_only_missing_events(ros, ns, cleanup, tmp_path):
    path = tmp_path / 'two_faults.yaml'
    path.write_text(
        'name: two_faults\nduration: 10.0\ninitial_state: [0, 0, 0, 0, 0, 0, 0, 0]\n'
        'events:\n'
        '  - {type: actuator_fault, start: 1.0, end: 2.0, motor: 1, mode: stuck}\n'
        '  - {type: actuator_fault, start: "pi", motor: 2, mode: bias, bias: -0.25}\n',
        encoding='utf-8')
    held = '[{type: actuator_fault, start: 1, end: 2, motor: 1, mode: stuck}]'
    rig = Rig(ros, ns, plant={'events': held}, injector={'scenario': str(path)})
    wait_for(lambda: rig.injector.schedule_sent, 10.0, 'the schedule')
    events = rig.plant_events()
    assert len(events) == 2
    assert events[1] == {'type': 'actuator_fault', 'start': math.pi, 'end': None, 'motor': 2,
                         'mode': 'bias', 'bias': -0.25}
    assert len(rig.messages(2)) == 2
    # a fired fault that overlaps a scheduled one is refused
    response = rig.fire(event_type='actuator_fault', event_motor=2, event_mode='zero',
                        event_start=5.0)
    assert not response.success and 'overlaps' in response.message


# ---------------------------------------------------------------------------- README lines

@pytest.mark.parametrize('args, expected', [
    ('-p event.type:=actuator_fault -p event.motor:=1 -p event.mode:=efficiency '
     '-p event.efficiency:=0.1',
     {'type': 'actuator_fault', 'start': 0.5, 'end': None, 'motor': 1, 'mode': 'efficiency',
      'efficiency': 0.1}),
    ('-p event.motor:=2 -p event.mode:=stuck -p event.duration:=3.0',
     {'type': 'actuator_fault', 'start': 0.5, 'end': 3.5, 'motor': 2, 'mode': 'stuck'}),
    ('-p event.mode:=zero -p event.start:=12.0',
     {'type': 'actuator_fault', 'start': 12.0, 'end': None, 'motor': 1, 'mode': 'zero'}),
    ('-p event.mode:=bias -p event.bias:=-0.5 -p event.duration:=1.0',
     {'type': 'actuator_fault', 'start': 0.5, 'end': 1.5, 'motor': 1, 'mode': 'bias',
      'bias': -0.5}),
    ('-p event.type:=collision -p event.preset:=O1 -p event.force:=[-1.0,-1.0] '
     '-p event.duration:=2.0',
     {'type': 'collision', 'start': 0.5, 'end': 2.5, 'link': 1, 'position': 1.0,
      'force': [-1.0, -1.0], 'mapping': 'paper'}),
    ('-p event.type:=collision -p event.preset:=O2e -p event.force:=[-1.0,-1.0] '
     '-p event.duration:=2.0',
     {'type': 'collision', 'start': 0.5, 'end': 2.5, 'link': 2, 'position': 1.0,
      'force': [-1.0, -1.0], 'mapping': 'paper'}),
    ('-p event.type:=collision -p event.link:=2 -p event.position:=0.5 '
     '-p event.force:=[0.0,-2.0] -p event.mapping:=full -p event.duration:=1.0',
     {'type': 'collision', 'start': 0.5, 'end': 1.5, 'link': 2, 'position': 0.5,
      'force': [0.0, -2.0], 'mapping': 'full'}),
])
def test_command_lines_of_the_readme(ros, cleanup, args, expected):
    """The ``ros2 run flexarm_ros injector --ros-args ...`` lines give the events they claim."""
    node = ros.add(InjectorNode(context=ros.context, namespace='/readme',
                                cli_args=['--ros-args', *args.split()]))
    assert event_from_parameters(node.param_values, now=0.5) == expected
