"""Tests of the observer node alone, fed by a test-side node."""

import itertools
import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from ros_helpers import Recorder, wait_for
from sensor_msgs.msg import JointState

from flexarm_ros.core.observer import DriftObserver
from flexarm_ros.core.params import load_config, model_params
from flexarm_ros.nodes.common import (
    COMMAND_QOS, DIAGNOSTICS_QOS, joint_state, JOINTS, ns_from_stamp, SENSOR_QOS,
    stamp_from_ns, stamp_ns, STATE_NAMES)
from flexarm_ros.nodes.observer import ObserverNode

DT = 1e-3
XHAT0 = [0.1, -0.1, 0.005, 0.0, 0.0, 0.05, 0.0, 0.0]
_names = itertools.count()


@pytest.fixture
def ns():
    return f'/observer_test_{next(_names)}'


class Feeder:
    """Test-side publishers of the observer's inputs and recorder of its outputs."""

    def __init__(self, ros, ns):
        self.ros = ros
        self.rec = ros.add(Recorder(ros.context, {
            'enc': (JointState, 'estimated_encoders', SENSOR_QOS),
            'state': (JointState, 'estimated_state', SENSOR_QOS),
            'diag': (DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
        }, name='feeder', namespace=ns))
        node = self.rec
        self.encoders = node.create_publisher(JointState, 'encoders', SENSOR_QOS)
        self.tip = node.create_publisher(JointState, 'tip_deflection/stamped', SENSOR_QOS)
        self.command = node.create_publisher(JointState, 'torque_command', COMMAND_QOS)
        self.reference = node.create_publisher(JointState, 'reference', COMMAND_QOS)

    def connect(self, observer=None):
        """Wait until the links are matched on both sides (a sample sent before is lost)."""
        for pub in (self.encoders, self.tip, self.command, self.reference):
            wait_for(lambda: pub.get_subscription_count() > 0, 5.0, pub.topic_name)
        for sub in self.rec.subscriptions:
            wait_for(lambda: sub.get_publisher_count() > 0, 5.0, sub.topic_name)
        if observer is not None:  # the observer's side: its inputs and outputs
            wait_for(lambda: observer.unmatched_endpoints() == [], 5.0, 'the observer links')

    def sensors(self, k, y, encoders=True, tip=True):
        stamp = stamp_from_ns(stamp_ns(k, DT))
        if encoders:
            self.encoders.publish(joint_state(stamp, JOINTS, y[:2]))
        if tip:
            self.tip.publish(joint_state(stamp, ('tip',), y[2:3]))

    def inputs(self, k, u=None, ref=None):
        stamp = stamp_from_ns(stamp_ns(k, DT))
        if u is not None:
            self.command.publish(joint_state(stamp, JOINTS, effort=u))
        if ref is not None:
            self.reference.publish(joint_state(stamp, JOINTS, ref[:2], ref[2:]))

    def estimate(self, i):
        wait_for(lambda: self.rec.count('state') > i and self.rec.count('enc') > i, 5.0,
                 f'estimate {i}')
        state = self.rec.get('state')[i]
        return ns_from_stamp(state.header.stamp), np.r_[state.position, state.velocity]

    def sync(self, observer):
        """Let the executor handle everything sent so far (a service round trip)."""
        client = getattr(self, 'client', None)
        if client is None:
            client = self.client = self.ros.parameter_client(self.rec, observer)
        self.ros.result(client.get_parameters(['dt']))


def _observer(ros, ns, **params):
    overrides = [Parameter(name, value=value) for name, value in params.items()]
    return ros.add(ObserverNode(context=ros.context, namespace=ns,
                                parameter_overrides=overrides))


def _reference_observer(field='closed_loop'):
    cfg = load_config()
    obs = cfg['observer']
    return DriftObserver(model_params(), field, obs['gamma'], obs['eta'], obs['sigma'],
                         cfg['controller']['kp'], cfg['controller']['kd'], XHAT0)


Y = [np.array([0.1 + 0.01 * k, -0.05 + 0.002 * k, 0.02 - 0.001 * k]) for k in range(6)]
U = [np.array([0.3 - 0.1 * k, 0.2 + 0.05 * k]) for k in range(6)]
REF = [np.array([0.01 * k, -0.02 * k, 0.5, -0.25]) for k in range(6)]


def test_descriptors_and_qos(ros, ns, cleanup):
    feeder = Feeder(ros, ns)
    observer = _observer(ros, ns)
    client = ros.parameter_client(feeder.rec, observer)
    names = ['model.f1', 'controller.kp', 'controller.kd', 'observer.field', 'observer.gamma',
             'observer.eta', 'observer.sigma', 'initial_estimate', 'dt', 'input_timeout']
    desc = {d.name: d for d in ros.result(client.describe_parameters(names)).descriptors}
    assert desc['model.f1'].read_only and desc['model.f1'].type == ParameterType.PARAMETER_DOUBLE
    assert desc['observer.field'].type == ParameterType.PARAMETER_STRING
    assert 'closed_loop' in desc['observer.field'].additional_constraints
    assert desc['observer.gamma'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert '5' in desc['observer.gamma'].additional_constraints
    assert desc['observer.eta'].floating_point_range[0].from_value == 0.0
    assert '> 0' in desc['observer.eta'].additional_constraints
    assert desc['initial_estimate'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert desc['controller.kp'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert all(d.description for d in desc.values())
    assert not any(d.read_only for n, d in desc.items() if not n.startswith('model.'))
    cfg = load_config()
    assert observer.get_parameter('observer.eta').value == cfg['observer']['eta']
    assert observer.get_parameter('observer.field').value == cfg['observer']['field']
    # the loop nodes take time from their inputs' stamps: no /clock subscription
    assert observer.get_parameter('use_sim_time').value is False

    def reliability(topic, subscriptions=False):
        get = feeder.rec.get_subscriptions_info_by_topic if subscriptions \
            else feeder.rec.get_publishers_info_by_topic
        found = wait_for(lambda: [i for i in get(f'{ns}/{topic}') if i.node_name == 'observer'],
                         5.0, topic)
        return found[0].qos_profile.reliability

    assert reliability('estimated_encoders') == ReliabilityPolicy.BEST_EFFORT
    assert reliability('estimated_state') == ReliabilityPolicy.BEST_EFFORT
    assert reliability('encoders', True) == ReliabilityPolicy.BEST_EFFORT
    assert reliability('tip_deflection/stamped', True) == ReliabilityPolicy.BEST_EFFORT
    assert reliability('torque_command', True) == ReliabilityPolicy.RELIABLE
    assert reliability('reference', True) == ReliabilityPolicy.RELIABLE


def test_buffers_by_stamp_steps_once_and_recovers(ros, ns, cleanup):
    feeder = Feeder(ros, ns)
    # inputs that come are never overdue (a busy machine may stall the test for a while);
    # input_timeout is shortened below, where inputs never come
    observer = _observer(ros, ns, initial_estimate=XHAT0, input_timeout=30.0, max_lag=2)
    feeder.connect(observer)
    ref_obs = _reference_observer()

    # sample 0: the estimate xhat_0 is published once both sensors are in
    feeder.sensors(0, Y[0], tip=False)
    feeder.sync(observer)
    assert feeder.rec.count('state') == 0
    feeder.sensors(0, Y[0], encoders=False)
    stamp, xhat = feeder.estimate(0)
    assert stamp == 0
    np.testing.assert_array_equal(xhat, XHAT0)
    enc = feeder.rec.get('enc')[0]
    assert list(enc.name) == list(JOINTS)
    np.testing.assert_array_equal(np.r_[enc.position, enc.velocity], ref_obs.clamped)
    assert list(feeder.rec.get('state')[0].name) == list(STATE_NAMES)

    # the sensors of sample 1 come before the inputs of sample 0: buffered
    feeder.sensors(1, Y[1])
    feeder.inputs(0, u=U[0])
    feeder.sync(observer)
    assert observer.steps == 0 and feeder.rec.count('state') == 1
    feeder.inputs(0, ref=REF[0])
    ref_obs.step(Y[0], U[0], REF[0], DT)
    stamp, xhat = feeder.estimate(1)
    assert stamp == stamp_ns(1, DT)
    np.testing.assert_array_equal(xhat, ref_obs.xhat)

    # duplicates of sample 0 are stale: never two steps for one stamp
    feeder.inputs(0, u=U[0], ref=REF[0])
    feeder.sync(observer)
    assert observer.steps == 1 and observer.stale >= 2

    # x_hat_2 goes out as soon as the step from 1 is taken (before the sensors of 2)
    feeder.inputs(1, u=U[1], ref=REF[1])
    ref_obs.step(Y[1], U[1], REF[1], DT)
    stamp, xhat = feeder.estimate(2)
    assert stamp == stamp_ns(2, DT)
    np.testing.assert_array_equal(xhat, ref_obs.xhat)

    # sample 2 loses its tip; sample 3 is complete: integrate over 2 with the held inputs
    assert _set(ros, feeder.client, 'input_timeout', 0.1).successful
    feeder.sensors(2, Y[2], tip=False)
    feeder.sync(observer)
    assert observer.steps == 2 and feeder.rec.count('state') == 3
    feeder.sensors(3, Y[3])
    stamp, xhat = feeder.estimate(3)
    assert stamp == stamp_ns(3, DT)
    ref_obs.step([Y[2][0], Y[2][1], Y[1][2]], U[1], REF[1], DT)
    np.testing.assert_array_equal(xhat, ref_obs.xhat)
    assert observer.samples_lost == 1

    # the inputs of sample 3 never come: after input_timeout, the held ones
    feeder.sensors(4, Y[4])
    stamp, xhat = feeder.estimate(4)
    assert stamp == stamp_ns(4, DT)
    ref_obs.step(Y[3], U[1], REF[1], DT)
    np.testing.assert_array_equal(xhat, ref_obs.xhat)
    assert observer.held_input_steps == 1

    # health at 1 Hz of sim time: OK at t = 0, WARN at t = 1 s after the losses; the
    # newest sample far ahead of the estimate (the plant went on): integrated up to it,
    # only its estimate published
    feeder.inputs(4, u=U[4], ref=REF[4])
    feeder.estimate(5)
    feeder.sensors(1000, Y[5])
    stamp, _ = feeder.estimate(6)
    assert stamp == stamp_ns(1000, DT) and observer.skipped == 995
    wait_for(lambda: len([s for m in feeder.rec.get('diag') for s in m.status
                          if s.name == observer.status_name]) >= 2, 5.0, 'the second status')
    statuses = [s for m in feeder.rec.get('diag') for s in m.status
                if s.name == observer.status_name]
    keys = {kv.key: kv.value for kv in statuses[0].values}
    assert {'lambda_min', 'dls_used', 'steps'} <= set(keys)
    assert statuses[0].level == DiagnosticStatus.OK and keys['steps'] == '0'
    assert statuses[1].level == DiagnosticStatus.WARN
    keys = {kv.key: kv.value for kv in statuses[1].values}
    assert keys['steps'] == '1000' and keys['dls_used'] in ('true', 'false')
    assert keys['skipped_estimates'] == '995'
    assert math.isfinite(float(keys['lambda_min']))

    # one stray sample stamped 0 (any process on the domain can send it): held, then
    # dropped when the running stream goes on; the estimate is not reset
    feeder.inputs(1000, u=U[0], ref=REF[0])
    feeder.sensors(1001, Y[1])
    stamp, _ = feeder.estimate(7)
    assert stamp == stamp_ns(1001, DT)
    feeder.sensors(0, Y[0])
    feeder.sync(observer)
    assert observer.resets == 0 and feeder.rec.count('state') == 8
    feeder.inputs(1001, u=U[0], ref=REF[0])
    feeder.sensors(1002, Y[2])
    stamp, _ = feeder.estimate(8)
    assert stamp == stamp_ns(1002, DT)
    assert observer.resets == 0 and observer.unconfirmed_jumps == 1

    # a stream more than 1 s ahead that persists (the plant went on while this node was
    # stopped): caught up, not reset
    confirm = observer.guard.confirm
    for k in range(2500, 2500 + confirm):
        feeder.sensors(k, Y[k % len(Y)])
        feeder.sync(observer)
    assert observer.resets == 0 and observer.guard.restarts == 1
    stamp, _ = feeder.estimate(feeder.rec.count('state') - 1)
    assert stamp >= stamp_ns(2510, DT)

    # a stream far older that persists: the clock restarted, back to initial_estimate
    count = feeder.rec.count('state')
    for k in range(confirm):
        feeder.sensors(k, Y[k % len(Y)])
        feeder.sync(observer)
    assert observer.resets == 1
    stamp, xhat = feeder.estimate(count)
    assert stamp < stamp_ns(confirm, DT)
    np.testing.assert_array_equal(xhat, XHAT0)


def test_open_loop_field_needs_the_command(ros, ns, cleanup):
    feeder = Feeder(ros, ns)
    observer = _observer(ros, ns, initial_estimate=XHAT0,
                         **{'observer.field': 'open_loop'})
    feeder.connect(observer)
    ref_obs = _reference_observer('open_loop')
    feeder.sensors(0, Y[0])
    feeder.estimate(0)
    feeder.inputs(0, ref=REF[0])
    feeder.sync(observer)
    assert observer.steps == 0
    feeder.inputs(0, u=U[0])
    feeder.sensors(1, Y[1])
    _, xhat = feeder.estimate(1)
    ref_obs.step(Y[0], U[0], REF[0], DT)
    np.testing.assert_array_equal(xhat, ref_obs.xhat)


def _set(ros, client, name, value):
    return ros.result(client.set_parameters([Parameter(name, value=value)])).results[0]


@pytest.mark.parametrize('name, value, reason', [
    ('observer.eta', 0.0, 'observer.eta: must be > 0'),
    ('observer.eta', -1.0, 'observer.eta'),
    ('observer.eta', math.nan, 'observer.eta'),
    ('observer.sigma', 0.0, 'observer.sigma: must be > 0'),
    ('observer.gamma', [1.0, 2.0, 3.0, 4.0], 'expected 5 values, got 4'),
    ('observer.gamma', [1.0, 2.0, 0.0, 4.0, 5.0], 'observer.gamma[2]: must be > 0'),
    ('observer.field', 'sliding', 'expected one of closed_loop, open_loop'),
    ('controller.kp', [math.nan, 1.0], 'controller.kp[0]: must be finite'),
    ('controller.kd', [1.0, -1.0], 'controller.kd[1]: must be >= 0'),
    ('initial_estimate', [0.0] * 7, 'expected 8 values, got 7'),
    ('dt', 0.0, 'dt'),
    ('input_timeout', 0.0, 'input_timeout: must be > 0'),
    ('model.f1', 5.0, 'read-only'),
])
def test_invalid_parameter_updates_refused(ros, ns, cleanup, name, value, reason):
    observer = _observer(ros, ns)
    client = ros.parameter_client(ros.node('client', namespace=ns), observer)
    before = observer.get_parameter(name).value
    eta, gamma = observer.observer.eta, observer.observer.gamma.copy()
    result = _set(ros, client, name, value)
    assert not result.successful
    assert reason in result.reason, result.reason
    assert observer.get_parameter(name).value == before
    assert observer.observer.eta == eta
    np.testing.assert_array_equal(observer.observer.gamma, gamma)


def test_live_retuning_and_structural_refusal(ros, ns, cleanup):
    feeder = Feeder(ros, ns)
    observer = _observer(ros, ns)
    feeder.connect(observer)
    client = ros.parameter_client(feeder.rec, observer)
    assert _set(ros, client, 'initial_estimate', XHAT0).successful  # before the first sample
    np.testing.assert_array_equal(observer.observer.xhat, XHAT0)
    feeder.sensors(0, Y[0])
    feeder.estimate(0)
    result = _set(ros, client, 'initial_estimate', [0.0] * 8)
    assert not result.successful and 'cannot change once estimation has started' in result.reason
    assert _set(ros, client, 'observer.eta', 0.125).successful
    assert _set(ros, client, 'observer.gamma', [1.0, 2.0, 3.0, 4.0, 5.0]).successful
    assert _set(ros, client, 'observer.field', 'open_loop').successful
    assert observer.observer.eta == 0.125 and observer.observer.field == 'open_loop'
    np.testing.assert_array_equal(observer.observer.gamma, [1.0, 2.0, 3.0, 4.0, 5.0])


def test_connected_names_the_links_not_matched_yet(ros, ns, cleanup):
    """``~/connected``: a known publisher whose QoS cannot match keeps it unsuccessful."""
    from rclpy.qos import QoSProfile
    from std_srvs.srv import Trigger
    obs = ros.add(ObserverNode(context=ros.context, namespace=ns,
                               parameter_overrides=[Parameter('input_timeout', value=5.0)]))
    client = ros.node('asker', namespace=ns).create_client(Trigger, f'{ns}/observer/connected')
    wait_for(client.service_is_ready, 10.0, 'the observer service')
    # no publisher of its inputs yet: each input is named
    answer = ros.result(client.call_async(Trigger.Request()))
    inputs = [f'{ns}/{topic} (subscription)' for topic in (
        'encoders', 'reference', 'tip_deflection/stamped', 'torque_command')]
    assert not answer.success and answer.message == 'not matched yet: ' + ', '.join(inputs)
    feeder = Feeder(ros, ns)
    feeder.connect()  # the observer's inputs matched from the publishers' side
    # the observer's own side too, and its outputs to the feeder's subscriptions
    wait_for(lambda: obs.unmatched_endpoints() == [], 10.0, 'every link matched')
    answer = ros.result(client.call_async(Trigger.Request()))
    # the matched subscriptions of its publishers: the feeder's, and none of the viz topic
    assert answer.success and answer.message == (
        f'connected: {ns}/estimated_encoders=1, {ns}/estimated_state=1, '
        f'{ns}/viz/estimated_state=0'), answer.message
    # a best-effort command publisher never matches the observer's reliable subscription
    feeder.rec.create_publisher(JointState, 'torque_command', QoSProfile(
        depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    wait_for(lambda: obs.unmatched_endpoints() != [], 10.0, 'the unmatched publisher known')
    assert obs.unmatched_endpoints() == [f'{ns}/torque_command (subscription)']
    answer = ros.result(client.call_async(Trigger.Request()))
    assert not answer.success
    assert answer.message == f'not matched yet: {ns}/torque_command (subscription)'
