"""Tests of the plant node alone, driven by a test-side node."""

import itertools
import json
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from ros_helpers import Recorder, wait_for
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from flexarm_ros.core.params import model_params
from flexarm_ros.core.perturbations import Fault, PerturbationSet
from flexarm_ros.core.plant import Plant
from flexarm_ros.core.sensors import SensorModel
from flexarm_ros.nodes.common import (
    CLOCK_QOS, COMMAND_QOS, DIAGNOSTICS_QOS, EVENTS_QOS, index_from_ns, joint_state, JOINTS,
    ns_from_stamp, SENSOR_QOS, stamp_from_ns, stamp_ns, STATE_NAMES, time_from_stamp)
from flexarm_ros.nodes.plant import PlantNode
from flexarm_ros.orchestrator.run import _start_refusal

X0 = [0.3, -0.2, 0.01, -0.005, 0.1, 0.0, 0.0, 0.0]
EVENTS = '[{type: actuator_fault, start: 0.002, motor: 1, mode: efficiency, efficiency: 0.5}]'
#: Start polls of an autostarting plant (every 20 ms) that a waiting plant must sit out.
START_POLLS_WAIT = 0.3
_names = itertools.count()


@pytest.fixture
def ns():
    return f'/plant_test_{next(_names)}'


def _recorder(ros, ns, command=True):
    rec = ros.add(Recorder(ros.context, {
        'enc': (JointState, 'encoders', SENSOR_QOS),
        'tip': (Float64, 'tip_deflection', SENSOR_QOS),
        'tip_stamped': (JointState, 'tip_deflection/stamped', SENSOR_QOS),
        'state': (JointState, 'sim/state', SENSOR_QOS),
        'applied': (JointState, 'sim/applied_torque', COMMAND_QOS),
        'clock': (Clock, '/clock', CLOCK_QOS),
        'diag': (DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
    }, name='driver', namespace=ns))
    if command:
        rec.command_publisher = rec.create_publisher(JointState, 'torque_command', COMMAND_QOS)
    return rec


def _plant(ros, ns, **params):
    overrides = [Parameter(name, value=value) for name, value in params.items()]
    return ros.add(PlantNode(context=ros.context, namespace=ns, parameter_overrides=overrides))


def _statuses(rec, plant):
    return [s for msg in rec.get('diag') for s in msg.status
            if s.name == plant.status_name]


def test_parameters_have_descriptors(ros, ns, cleanup):
    plant = _plant(ros, ns)
    client = ros.parameter_client(ros.node('client', namespace=ns), plant)
    names = ['model.l1', 'model.phi1e', 'dt', 'duration', 'initial_state', 'clock_mode',
             'step_timeout', 'start_delay', 'integrator', 'events', 'sensors.profile',
             'sensors.encoder_cpr', 'sensors.tip_noise_std', 'sensors.torque_limit',
             'sensors.command_timeout', 'sensors.seed', 'publish_clock', 'autostart']
    desc = {d.name: d for d in ros.result(client.describe_parameters(names)).descriptors}
    assert set(desc) == set(names)
    assert desc['model.l1'].type == ParameterType.PARAMETER_DOUBLE
    assert desc['model.l1'].read_only
    assert desc['model.l1'].floating_point_range[0].from_value == 0.0
    assert 'm' in desc['model.l1'].description
    assert desc['model.phi1e'].read_only and not desc['model.phi1e'].floating_point_range
    assert not desc['dt'].read_only
    rng = desc['dt'].floating_point_range[0]
    assert (rng.from_value, rng.to_value) == (1e-5, 1e-2)
    assert desc['initial_state'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert '8' in desc['initial_state'].additional_constraints
    assert desc['clock_mode'].type == ParameterType.PARAMETER_STRING
    assert 'lockstep' in desc['clock_mode'].additional_constraints
    assert desc['sensors.encoder_cpr'].type == ParameterType.PARAMETER_INTEGER
    assert desc['sensors.encoder_cpr'].integer_range[0].from_value == 0
    assert desc['sensors.torque_limit'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert desc['publish_clock'].type == ParameterType.PARAMETER_BOOL
    assert desc['autostart'].type == ParameterType.PARAMETER_BOOL
    assert '~/start' in desc['autostart'].description
    assert plant.get_parameter('autostart').value is True
    assert all(d.description for d in desc.values())
    values = ros.result(client.get_parameters(['use_sim_time', 'dt', 'model.l1'])).values
    assert values[0].bool_value is False  # the plant publishes /clock, it does not follow it
    assert values[1].double_value == 1e-3
    assert values[2].double_value == 0.3


def test_namespace_and_sim_time_overrides(ros, cleanup):
    plant = ros.add(PlantNode(context=ros.context, cli_args=[
        '--ros-args', '-r', '__ns:=/arm_override', '-p', 'use_sim_time:=false',
        '-p', 'sensors.profile:=realistic']))
    assert plant.get_namespace() == '/arm_override'
    assert plant.get_parameter('use_sim_time').value is False
    # the profile sets the defaults of the other sensor parameters
    assert plant.get_parameter('sensors.encoder_cpr').value == 16384
    assert plant.get_parameter('sensors.torque_limit').value == [10.0, 5.0]
    default = ros.add(PlantNode(context=ros.context))
    assert default.get_namespace() == '/flexarm'
    assert default.get_parameter('use_sim_time').value is False  # it publishes /clock


def test_publisher_qos(ros, ns, cleanup):
    rec = _recorder(ros, ns)
    plant = _plant(ros, ns)

    def info(topic, subscriptions=False):
        get = rec.get_subscriptions_info_by_topic if subscriptions \
            else rec.get_publishers_info_by_topic
        return [i for i in get(topic) if i.node_name == 'plant' and i.node_namespace == ns]

    expected = {
        f'{ns}/encoders': ReliabilityPolicy.BEST_EFFORT,
        f'{ns}/tip_deflection': ReliabilityPolicy.BEST_EFFORT,
        f'{ns}/tip_deflection/stamped': ReliabilityPolicy.BEST_EFFORT,
        f'{ns}/sim/state': ReliabilityPolicy.BEST_EFFORT,
        f'{ns}/sim/applied_torque': ReliabilityPolicy.RELIABLE,
        '/clock': ReliabilityPolicy.RELIABLE,
        '/diagnostics': ReliabilityPolicy.RELIABLE,
    }
    for topic, reliability in expected.items():
        found = wait_for(lambda: info(topic), 5.0, topic)
        assert found[0].qos_profile.reliability == reliability, topic
    sub = wait_for(lambda: info(f'{ns}/torque_command', True), 5.0, 'torque_command')
    assert sub[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    # the depth is not part of the discovery data: read it on the node
    assert plant.command_subscription.qos_profile.depth == 10


def test_lockstep_steps_once_per_command(ros, ns, cleanup):
    rec = _recorder(ros, ns)
    plant = _plant(ros, ns, initial_state=X0, events=EVENTS, step_timeout=30.0)
    wait_for(lambda: plant.started, 5.0, 'the plant to start')
    ref = Plant(model_params(), X0, 1e-3, SensorModel(),
                PerturbationSet([Fault(1, 'efficiency', 0.002, efficiency=0.5)]))
    commands = [(0.2, -0.1), (0.5, 0.3), (-1.0, 0.25), (0.0, 0.0), (2.0, -2.0)]
    for k, u in enumerate(commands):
        # the encoders and sim/state are two topics: either may arrive first
        wait_for(lambda: rec.count('enc') > k and rec.count('state') > k, 5.0, f'sample {k}')
        enc = rec.get('enc')[k]
        assert ns_from_stamp(enc.header.stamp) == stamp_ns(k, 1e-3)
        assert abs(time_from_stamp(enc.header.stamp) - k * 1e-3) < 1e-9
        assert list(enc.name) == list(JOINTS)
        assert len(enc.position) == 2 and not enc.velocity
        state = rec.get('state')[k]
        assert list(state.name) == list(STATE_NAMES)
        assert state.header.stamp == enc.header.stamp
        np.testing.assert_array_equal(np.r_[state.position, state.velocity], ref.x)
        np.testing.assert_array_equal(enc.position, ref.measure()[:2])
        assert plant.plant.k == k
        rec.command_publisher.publish(joint_state(enc.header.stamp, JOINTS, effort=u))
        wait_for(lambda: rec.count('applied') > k, 5.0, f'applied torque {k}')
        result = ref.step(np.array(u))
        applied = rec.get('applied')[k]
        assert applied.header.stamp == enc.header.stamp
        np.testing.assert_array_equal(applied.effort, result.u_motor + result.u_ext)
    # motor 1 at 50 % efficiency from t = 2 ms
    assert list(rec.get('applied')[2].effort) == [-0.5, 0.25]
    wait_for(lambda: rec.count('tip_stamped') > len(commands) and rec.count('tip') > 1, 5.0,
             'the last tip sample')
    tips = rec.get('tip_stamped')
    assert list(tips[0].name) == ['tip'] and len(tips[0].position) == 1
    assert rec.get('tip')[1].data == tips[1].position[0]
    clocks = [c.clock for c in rec.get('clock') if index_from_ns(ns_from_stamp(c.clock), 1e-3)
              <= len(commands)]
    assert stamp_from_ns(0) in clocks and stamp_from_ns(stamp_ns(3, 1e-3)) in clocks
    assert plant.timeouts == 0


def test_plant_measures_the_latency_of_each_answer(ros, ns, cleanup):
    # a driver answering y_k with the command stamped t_{k+1}, as the controller does
    rec = _recorder(ros, ns)
    plant = _plant(ros, ns, initial_state=X0, step_timeout=30.0, duration=0.05)
    wait_for(lambda: plant.started, 5.0, 'the plant to start')
    rec.command_publisher.publish(joint_state(stamp_from_ns(0), JOINTS, effort=(0.0, 0.0)))
    answered = []
    for k in range(10):
        wait_for(lambda: rec.count('enc') > k, 5.0, f'sample {k}')
        if k % 2:
            time.sleep(0.003)  # the odd answers come more than 3 ms late
        before = plant.latency.samples
        rec.command_publisher.publish(
            joint_state(stamp_from_ns(stamp_ns(k + 1, 1e-3)), JOINTS, effort=(0.1, 0.0)))
        wait_for(lambda: plant.latency.samples > before, 5.0, f'the answer to {k}')
        answered.append(plant.latency.samples)
    assert answered == list(range(1, 11))
    meter = plant.latency
    assert meter.late >= 5  # the five slow answers at least (dt = 1 ms)
    assert meter.max_latency >= 0.003
    assert 0.0 < meter.percentile(50) <= meter.percentile(99) <= meter.max_latency
    values = plant._status_values()
    assert values['latency_samples'] == 10 and values['latency_late'] == meter.late
    assert values['latency_p99_ms'] == pytest.approx(1e3 * meter.percentile(99))


BAD_COMMANDS = {
    'nan': (JOINTS, [math.nan, 0.0]),
    'inf': (JOINTS, [0.0, math.inf]),
    'three values': ((), [1.0, 2.0, 3.0]),
    'three names': (('joint1', 'joint2', 'joint3'), [1.0, 2.0, 3.0]),
    'wrong names': (('a', 'b'), [1.0, 2.0]),
    'repeated name': (('joint1', 'joint1'), [1.0, 2.0]),
    'one value': (JOINTS, [1.0]),
}


def test_bad_commands_rejected_and_last_valid_held(ros, ns, cleanup):
    rec = _recorder(ros, ns)
    plant = _plant(ros, ns, initial_state=X0, step_timeout=30.0)
    wait_for(lambda: rec.count('enc') > 0, 5.0, 'sample 0')
    stamp = rec.get('enc')[0].header.stamp
    x_before = plant.plant.x.copy()
    for i, (names, effort) in enumerate(BAD_COMMANDS.values()):
        rec.command_publisher.publish(joint_state(stamp, names, effort=effort))
        wait_for(lambda: plant.rejected == i + 1, 5.0, f'rejection {i}')
        assert plant.plant.k == 0
        np.testing.assert_array_equal(plant.plant.x, x_before)
        np.testing.assert_array_equal(plant.held, [0.0, 0.0])
    assert rec.count('applied') == 0
    # names in the other order are fine
    rec.command_publisher.publish(joint_state(stamp, ('joint2', 'joint1'), effort=[0.25, -0.5]))
    wait_for(lambda: rec.count('applied') == 1, 5.0, 'the valid command to be applied')
    assert list(rec.get('applied')[0].effort) == [-0.5, 0.25]
    np.testing.assert_array_equal(plant.held, [-0.5, 0.25])
    assert plant.plant.k == 1
    # a late command for sample 0 is stale; the plant keeps running on sample 1
    rec.command_publisher.publish(joint_state(stamp, JOINTS, effort=[1.0, 1.0]))
    wait_for(lambda: plant.stale == 1, 5.0, 'the stale command')
    wait_for(lambda: rec.count('enc') > 1, 5.0, 'sample 1')
    stamp1 = rec.get('enc')[1].header.stamp
    rec.command_publisher.publish(joint_state(stamp1, (), effort=[0.1, 0.2]))
    wait_for(lambda: plant.plant.k == 2, 5.0, 'step 1')
    assert plant.rejected == len(BAD_COMMANDS)


def test_step_timeout_holds_the_command(ros, ns, cleanup):
    rec = _recorder(ros, ns)
    # sample 0's answer is not late however busy the machine; then the timeout is short
    plant = _plant(ros, ns, initial_state=X0, step_timeout=30.0)
    wait_for(lambda: rec.count('enc') > 0, 5.0, 'sample 0')
    rec.command_publisher.publish(
        joint_state(rec.get('enc')[0].header.stamp, JOINTS, effort=[0.3, 0.1]))
    wait_for(lambda: rec.count('applied') >= 1, 10.0, 'step 0')
    assert plant.timeouts == 0
    client = ros.parameter_client(rec, plant)
    assert _set(ros, client, 'step_timeout', 0.1).successful
    wait_for(lambda: plant.timeouts >= 1, 5.0, 'a step timeout')
    warn = wait_for(lambda: [s for s in _statuses(rec, plant) if s.message == 'step timeout'],
                    5.0, 'the step timeout diagnostic')
    assert warn[0].level == DiagnosticStatus.WARN
    values = {kv.key: kv.value for kv in warn[0].values}
    assert int(values['step_timeouts']) >= 1
    wait_for(lambda: rec.count('applied') >= 2, 5.0, 'a step with the held command')
    assert list(rec.get('applied')[1].effort) == [0.3, 0.1]


class Responder:
    """Answer every encoders sample with a fixed torque command stamped like it."""

    def __init__(self, ros, ns, effort=(0.0, 0.0)):
        self.effort = effort
        self.node = ros.node('responder', namespace=ns)
        self.publisher = self.node.create_publisher(JointState, 'torque_command', COMMAND_QOS)
        self.node.create_subscription(JointState, 'encoders', self.callback, SENSOR_QOS)

    def callback(self, msg):
        self.publisher.publish(joint_state(msg.header.stamp, JOINTS, effort=self.effort))


def test_run_completes_and_resumes_when_extended(ros, ns, cleanup):
    rec = _recorder(ros, ns)
    Responder(ros, ns)
    plant = _plant(ros, ns, initial_state=X0, duration=0.005)
    done = wait_for(lambda: [s for s in _statuses(rec, plant) if s.message == 'run complete'],
                    10.0, 'run complete')
    assert done[0].level == DiagnosticStatus.OK
    assert plant.complete and plant.plant.k == 5
    client = ros.parameter_client(ros.node('client', namespace=ns), plant)
    ros.result(client.get_parameters(['duration']))  # a round trip through the executor
    assert rec.count('enc') == 5 and rec.count('applied') == 5
    assert plant.plant.k == 5
    result = ros.result(client.set_parameters([Parameter('duration', value=0.008)]))
    assert result.results[0].successful, result.results[0].reason
    wait_for(lambda: rec.count('applied') == 8, 10.0, 'the extended run')
    wait_for(lambda: len([s for s in _statuses(rec, plant) if s.message == 'run complete'])
             == 2, 10.0, 'the second run complete')
    assert plant.complete and plant.plant.k == 8 and rec.count('enc') == 8


def _start_client(ros, ns):
    client = ros.node('starter', namespace=ns).create_client(Trigger, 'plant/start')
    wait_for(client.service_is_ready, 10.0, 'the plant/start service')
    return client


def _start(ros, client):
    return ros.result(client.call_async(Trigger.Request()))


def test_autostart_false_waits_for_start(ros, ns, cleanup):
    rec = _recorder(ros, ns)
    Responder(ros, ns)
    plant = _plant(ros, ns, initial_state=X0, autostart=False, duration=0.005)
    client = _start_client(ros, ns)
    wait_for(plant.connected, 10.0, 'the loop to connect')
    clock = wait_for(lambda: rec.get('clock'), 5.0, '/clock 0')
    assert [c.clock for c in clock] == [stamp_from_ns(0)]
    time.sleep(START_POLLS_WAIT)  # an autostarting plant would have stepped by now
    assert not plant.started and plant.plant.k == 0
    assert rec.count('enc') == 0 and rec.count('state') == 0 and rec.count('applied') == 0
    response = _start(ros, client)
    assert response.success, response.message
    assert response.message == 'started (lockstep, k = 0)'
    done = wait_for(lambda: [s for s in _statuses(rec, plant) if s.message == 'run complete'],
                    10.0, 'run complete')
    assert done[0].level == DiagnosticStatus.OK
    assert plant.plant.k == 5 and rec.count('applied') == 5
    wait_for(lambda: rec.count('enc') == 5, 5.0, 'the five samples')
    assert [index_from_ns(ns_from_stamp(m.header.stamp), 1e-3) for m in rec.get('enc')] == \
        list(range(5))
    response = _start(ros, client)
    assert not response.success and response.message.startswith('refused: the run is complete')
    assert plant.plant.k == 5
    # the orchestrator reads it (START_COMPLETE) as a run started by an earlier request
    # whose answer was lost; other refusals stay refusals
    assert _start_refusal(response) is None
    assert _start_refusal(Trigger.Response(success=False, message='refused: no')) == 'refused: no'


def test_start_refused_until_connected_then_already_running(ros, ns, cleanup):
    plant = _plant(ros, ns, initial_state=X0, autostart=False, step_timeout=30.0)
    client = _start_client(ros, ns)
    response = _start(ros, client)
    assert not response.success
    assert response.message.startswith('refused: the loop is not connected yet')
    assert f'{ns}/torque_command has no publisher' in response.message
    assert not plant.started and plant.plant.k == 0
    rec = _recorder(ros, ns)  # a torque_command publisher and an encoders subscriber
    wait_for(plant.connected, 10.0, 'the loop to connect')
    response = _start(ros, client)
    assert response.success and response.message == 'started (lockstep, k = 0)'
    wait_for(lambda: rec.count('enc') == 1, 5.0, 'sample 0')
    response = _start(ros, client)
    assert response.success and response.message == 'already running (lockstep, k = 0)'
    rec.command_publisher.publish(
        joint_state(rec.get('enc')[0].header.stamp, JOINTS, effort=[0.1, 0.2]))
    wait_for(lambda: plant.plant.k == 1, 5.0, 'step 0')
    assert plant.param_values['autostart'] is False


def test_realtime_waits_for_start_then_start_delay_forces_it(ros, ns, cleanup):
    rec = _recorder(ros, ns, command=False)  # no controller: the loop is not connected
    plant = _plant(ros, ns, initial_state=X0, clock_mode='realtime', dt=0.01, autostart=False,
                   start_delay=0.0)
    client = _start_client(ros, ns)
    wait_for(lambda: rec.get('clock'), 5.0, '/clock 0')
    time.sleep(START_POLLS_WAIT)  # realtime does not step on its timer either
    assert not plant.started and plant.plant.k == 0 and plant.missed == 0
    response = _start(ros, client)
    assert response.success
    assert response.message.startswith('started (realtime, k = 0); the loop is not connected: '
                                       f'{ns}/torque_command has no publisher')
    wait_for(lambda: plant.plant.k >= 3, 5.0, 'realtime steps')
    assert plant.missed >= 3


def test_initial_events_published_once(ros, ns, cleanup):
    plant = _plant(ros, ns, initial_state=X0, events=EVENTS, autostart=False)
    # a subscriber that comes later gets them (transient local)
    rec = ros.add(Recorder(ros.context, {
        'events': (String, 'sim/events', EVENTS_QOS),
        'diag': (DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
    }, name='events_recorder', namespace=ns))
    wait_for(lambda: rec.count('events') == 1, 5.0, 'the initial event')
    assert json.loads(rec.get('events')[0].data) == {
        'type': 'actuator_fault', 'start': 0.002, 'end': None, 'motor': 1, 'mode': 'efficiency',
        'efficiency': 0.5, 'source': 'scenario', 'action': 'schedule', 'time': 0.0}
    # a change through set_parameters is the injector's to publish, not the plant's
    client = ros.parameter_client(rec, plant)
    events = '[{type: collision, start: 1.0, end: 2.0, preset: O1, force: [-1.0, -1.0]}]'
    assert _set(ros, client, 'events', events).successful
    wait_for(lambda: [s for s in _statuses(rec, plant) if s.message == 'perturbations changed'],
             5.0, 'the perturbations changed status')
    time.sleep(START_POLLS_WAIT)
    assert rec.count('events') == 1
    assert len(plant.plant.perturbations.collisions) == 1


def _set(ros, client, name, value):
    return ros.result(client.set_parameters([Parameter(name, value=value)])).results[0]


@pytest.mark.parametrize('name, value, reason', [
    ('dt', 0.0, 'dt'),
    ('dt', -1e-3, 'dt'),
    ('dt', math.nan, 'dt'),
    ('initial_state', [0.0] * 7, 'expected 8 values, got 7'),
    ('initial_state', [0.0] * 7 + [math.nan], 'initial_state[7]: must be finite'),
    ('duration', -1.0, 'duration'),
    ('duration', 0.0015, 'not an integer multiple'),
    ('step_timeout', 0.0, 'step_timeout: must be > 0'),
    ('clock_mode', 'fast', 'expected one of lockstep, realtime'),
    ('integrator', 'rk45', 'expected one of euler, rk4'),
    ('sensors.torque_limit', [1.0, -1.0], 'sensors.torque_limit[1]: must be >= 0'),
    ('sensors.torque_limit', [1.0], 'expected 2 values'),
    ('sensors.encoder_cpr', -1, 'sensors.encoder_cpr'),
    ('events', '[{type: collision, start: 1}]', 'events[0]'),
    ('events', '[{unclosed', 'not valid YAML'),
    ('model.l1', 0.5, 'read-only'),
])
def test_invalid_parameter_updates_refused(ros, ns, cleanup, name, value, reason):
    rec = _recorder(ros, ns)
    plant = _plant(ros, ns, initial_state=X0, step_timeout=30.0)
    client = ros.parameter_client(rec, plant)
    before = plant.get_parameter(name).value
    x_before = plant.plant.x.copy()
    result = _set(ros, client, name, value)
    assert not result.successful
    assert reason in result.reason, result.reason
    assert plant.get_parameter(name).value == before
    np.testing.assert_array_equal(plant.plant.x, x_before)


def test_structural_change_refused_while_running_live_one_accepted(ros, ns, cleanup):
    rec = _recorder(ros, ns)
    plant = _plant(ros, ns, initial_state=X0, step_timeout=30.0)
    client = ros.parameter_client(rec, plant)
    wait_for(lambda: plant.started, 5.0, 'the start')
    result = _set(ros, client, 'dt', 2e-3)
    assert not result.successful and 'cannot change once the run has started' in result.reason
    assert plant.plant.dt == 1e-3 and plant.get_parameter('dt').value == 1e-3
    result = _set(ros, client, 'initial_state', [0.0] * 8)
    assert not result.successful
    np.testing.assert_array_equal(plant.plant.x, X0)
    result = _set(ros, client, 'sensors.torque_limit', [0.1, 0.1])
    assert result.successful, result.reason
    rec.command_publisher.publish(joint_state(stamp_from_ns(0), JOINTS, effort=[1.0, -1.0]))
    wait_for(lambda: rec.count('applied') == 1, 5.0, 'the saturated command')
    assert list(rec.get('applied')[0].effort) == [0.1, -0.1]


def test_valid_change_before_start_rebuilds(ros, ns, cleanup):
    plant = _plant(ros, ns, initial_state=X0, start_delay=600.0)
    client = ros.parameter_client(ros.node('client', namespace=ns), plant)
    assert not plant.started
    result = _set(ros, client, 'initial_state', [0.1] * 8)
    assert result.successful, result.reason
    np.testing.assert_array_equal(plant.plant.x, [0.1] * 8)


def test_realtime_counts_missed_and_zeroes_on_command_timeout(ros, ns, cleanup):
    rec = _recorder(ros, ns)
    plant = _plant(ros, ns, initial_state=X0, clock_mode='realtime', dt=0.01,
                   start_delay=0.0, **{'sensors.command_timeout': 0.05})
    wait_for(lambda: plant.command_timed_out, 5.0, 'the command timeout')
    error = wait_for(lambda: [s for s in _statuses(rec, plant)
                              if s.level == DiagnosticStatus.ERROR], 5.0, 'the ERROR status')
    assert 'command timeout' in error[0].message
    assert plant.missed >= 5 and plant.on_time == 0
    assert all(list(m.effort) == [0.0, 0.0] for m in rec.get('applied'))
    Responder(ros, ns, effort=(0.2, 0.1))
    wait_for(lambda: plant.on_time >= 5 and not plant.command_timed_out, 10.0,
             'commands on time')
    wait_for(lambda: [s for s in _statuses(rec, plant) if s.message == 'commands resumed'],
             5.0, 'the resumed status')
    wait_for(lambda: list(rec.get('applied')[-1].effort) == [0.2, 0.1], 5.0,
             'the commanded torque')
