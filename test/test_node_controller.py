"""Tests of the controller node alone, fed by a test-side node."""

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

from flexarm_ros.core.controller import pd_law, Reference
from flexarm_ros.core.params import load_config
from flexarm_ros.nodes.common import (
    COMMAND_QOS, DIAGNOSTICS_QOS, joint_state, JOINTS, SENSOR_QOS, stamp_from_ns)
from flexarm_ros.nodes.controller import ControllerNode

_names = itertools.count()
CFG = load_config()['controller']
KP, KD = np.array(CFG['kp']), np.array(CFG['kd'])


@pytest.fixture
def ns():
    return f'/controller_test_{next(_names)}'


def _setup(ros, ns, **params):
    rec = ros.add(Recorder(ros.context, {
        'torque': (JointState, 'torque_command', COMMAND_QOS),
        'ref': (JointState, 'reference', COMMAND_QOS),
        'diag': (DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
    }, name='feeder', namespace=ns))
    rec.estimates = rec.create_publisher(JointState, 'estimated_encoders', SENSOR_QOS)
    overrides = [Parameter(name, value=value) for name, value in params.items()]
    ctrl = ros.add(ControllerNode(context=ros.context, namespace=ns,
                                  parameter_overrides=overrides))
    wait_for(lambda: rec.estimates.get_subscription_count() > 0, 5.0, 'the subscription')
    wait_for(lambda: rec.subscriptions_by_key['torque'].get_publisher_count() > 0
             and rec.subscriptions_by_key['ref'].get_publisher_count() > 0, 5.0,
             'the publishers')
    return rec, ctrl


def _answer(rec, i):
    wait_for(lambda: rec.count('torque') > i and rec.count('ref') > i, 5.0, f'answer {i}')
    return rec.get('torque')[i], rec.get('ref')[i]


def test_descriptors_and_qos(ros, ns, cleanup):
    rec, ctrl = _setup(ros, ns)
    client = ros.parameter_client(rec, ctrl)
    names = ['controller.kp', 'controller.kd', 'reference.type', 'reference.amplitude',
             'reference.omega', 'reference.phase', 'reference.offset', 'reference.value',
             'reference.times', 'reference.positions']
    desc = {d.name: d for d in ros.result(client.describe_parameters(names)).descriptors}
    assert set(desc) == set(names)
    assert desc['reference.type'].type == ParameterType.PARAMETER_STRING
    assert 'waypoints' in desc['reference.type'].additional_constraints
    assert all(desc[n].type == ParameterType.PARAMETER_DOUBLE_ARRAY for n in names[:2] + names[3:])
    assert 'pairs' in desc['reference.positions'].additional_constraints
    assert '>= 0' in desc['controller.kp'].additional_constraints
    assert all(d.description and not d.read_only for d in desc.values())
    assert ctrl.get_parameter('reference.omega').value == [0.05 * math.pi, 0.1 * math.pi]
    for topic in ('torque_command', 'reference'):
        found = wait_for(lambda: [i for i in rec.get_publishers_info_by_topic(f'{ns}/{topic}')
                                  if i.node_name == 'controller'], 5.0, topic)
        assert found[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    found = wait_for(lambda: [i for i in rec.get_subscriptions_info_by_topic(
        f'{ns}/estimated_encoders') if i.node_name == 'controller'], 5.0, 'subscription')
    assert found[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT


def test_pd_command_and_reference_stamped_like_the_estimate(ros, ns, cleanup):
    rec, ctrl = _setup(ros, ns)
    paper = Reference.sinusoid()
    samples = [(0, (0.1, -0.2, 0.3, 0.05)), (123_000_000, (0.5, 0.4, -0.1, 0.0)),
               (12_345_000_000, (-1.0, 2.0, 0.0, 1.0))]
    for i, (ns_, thc) in enumerate(samples):
        stamp = stamp_from_ns(ns_)
        names = JOINTS if i != 1 else ('joint2', 'joint1')
        pos, vel = (thc[:2], thc[2:]) if i != 1 else (thc[1::-1], thc[3:1:-1])
        rec.estimates.publish(joint_state(stamp, names, pos, vel))
        torque, ref_msg = _answer(rec, i)
        ref = paper(ns_ / 1e9)
        assert torque.header.stamp == stamp and ref_msg.header.stamp == stamp
        assert list(torque.name) == list(JOINTS) and list(ref_msg.name) == list(JOINTS)
        np.testing.assert_array_equal(torque.effort, pd_law(np.array(thc), ref, KP, KD))
        assert not torque.position and not torque.velocity
        np.testing.assert_array_equal(np.r_[ref_msg.position, ref_msg.velocity], ref)
    status = wait_for(lambda: [s for m in rec.get('diag') for s in m.status
                               if s.name == ctrl.status_name], 5.0, 'the controller status')
    assert status[0].level == DiagnosticStatus.OK
    assert {kv.key for kv in status[0].values} >= {'commands', 'reference_type'}


@pytest.mark.parametrize('names, pos, vel', [
    (JOINTS, [math.nan, 0.0], [0.0, 0.0]),
    (JOINTS, [0.0, 0.0], [math.inf, 0.0]),
    (JOINTS, [0.0, 0.0], []),
    ((), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
    (('a', 'b'), [0.0, 0.0], [0.0, 0.0]),
])
def test_invalid_estimates_rejected(ros, ns, cleanup, names, pos, vel):
    rec, ctrl = _setup(ros, ns)
    rec.estimates.publish(joint_state(stamp_from_ns(0), names, pos, vel))
    wait_for(lambda: ctrl.rejected == 1, 5.0, 'the rejection')
    rec.estimates.publish(joint_state(stamp_from_ns(1_000_000), JOINTS, [0.0, 0.0], [0.0, 0.0]))
    torque, _ = _answer(rec, 0)
    assert torque.header.stamp == stamp_from_ns(1_000_000)
    assert ctrl.commands == 1


def _set(ros, client, params, atomically=False):
    params = [Parameter(name, value=value) for name, value in params.items()]
    if atomically:
        return [ros.result(client.set_parameters_atomically(params)).result]
    return ros.result(client.set_parameters(params)).results


@pytest.mark.parametrize('params, reason', [
    ({'controller.kp': [-1.0, 1.0]}, 'controller.kp[0]: must be >= 0'),
    ({'controller.kd': [1.0, 1.0, 1.0]}, 'expected 2 values, got 3'),
    ({'reference.type': 'ramp'}, 'expected one of setpoint, sinusoid, waypoints'),
    ({'reference.omega': [math.nan, 0.0]}, 'reference.omega[0]: must be finite'),
    ({'reference.times': [0.0]}, 'expected at least 2 values'),
    ({'reference.positions': [0.0, 0.0, 1.0, 1.0, 2.0]}, 'pairs'),
    ({'reference.type': 'waypoints', 'reference.times': [0.0, 1.0, 2.0],
      'reference.positions': [0.0, 0.0, 1.0, 1.0]}, 'expected 3 pairs'),
    ({'reference.type': 'waypoints', 'reference.times': [0.0, 0.0],
      'reference.positions': [0.0, 0.0, 1.0, 1.0]}, 'strictly increasing'),
])
def test_invalid_parameter_updates_refused(ros, ns, cleanup, params, reason):
    rec, ctrl = _setup(ros, ns)
    client = ros.parameter_client(rec, ctrl)
    before = {name: ctrl.get_parameter(name).value for name in params}
    reference = ctrl.controller.reference
    result = _set(ros, client, params, atomically=True)[0]
    assert not result.successful
    assert reason in result.reason, result.reason
    assert {name: ctrl.get_parameter(name).value for name in params} == before
    assert ctrl.controller.reference is reference


def test_live_reference_change(ros, ns, cleanup):
    rec, ctrl = _setup(ros, ns)
    client = ros.parameter_client(rec, ctrl)
    result = _set(ros, client, {'reference.type': 'setpoint', 'reference.value': [0.5, -0.5],
                                'controller.kp': [2.0, 4.0]}, atomically=True)[0]
    assert result.successful, result.reason
    thc = np.array([0.1, 0.2, 0.3, -0.4])
    rec.estimates.publish(joint_state(stamp_from_ns(2_000_000_000), JOINTS, thc[:2], thc[2:]))
    torque, ref_msg = _answer(rec, 0)
    np.testing.assert_allclose(torque.effort, [2.0 * 0.4 - KD[0] * 0.3, 4.0 * -0.7 + KD[1] * 0.4],
                               rtol=0, atol=1e-15)
    assert list(ref_msg.position) == [0.5, -0.5] and list(ref_msg.velocity) == [0.0, 0.0]
    result = _set(ros, client, {'reference.type': 'waypoints', 'reference.times': [0.0, 4.0],
                                'reference.positions': [0.0, 0.0, 2.0, -4.0]},
                  atomically=True)[0]
    assert result.successful, result.reason
    rec.estimates.publish(joint_state(stamp_from_ns(3_000_000_000), JOINTS, thc[:2], thc[2:]))
    _, ref_msg = _answer(rec, 1)
    assert list(ref_msg.position) == [1.5, -3.0] and list(ref_msg.velocity) == [0.5, -1.0]
