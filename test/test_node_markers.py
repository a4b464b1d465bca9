"""Tests of the markers node alone: what it draws, when, and its parameters."""

import itertools
import json

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_helpers import Recorder, wait_for
from sensor_msgs.msg import JointState
from std_msgs.msg import String, UInt8
from visualization_msgs.msg import Marker, MarkerArray

from flexarm_ros.contract.markers import FRAME_ID
from flexarm_ros.contract.topics import (
    COMMAND_PUB_QOS, EVENTS_QOS, MARKERS_QOS, SENSOR_QOS, Topics)
from flexarm_ros.core.geometry import FLAG_COLORS
from flexarm_ros.core.model import FlexarmModel
from flexarm_ros.nodes.common import joint_state, JOINTS, ns_from_stamp, stamp_from_ns
from flexarm_ros.nodes.markers import MarkersNode

STATE = ('joint1', 'joint2', 'mode1', 'mode2')
MODEL = FlexarmModel()
_names = itertools.count()
HIT = {'type': 'collision', 'start': 0.4, 'end': 0.6, 'link': 2, 'position': 1.0,
       'force': [-1.0, -1.0], 'mapping': 'paper', 'source': 'scenario', 'action': 'schedule',
       'time': 0.0}


@pytest.fixture
def ns():
    return f'/markers_test_{next(_names)}'


def _setup(ros, ns, **params):
    rec = ros.add(Recorder(ros.context, {'markers': (MarkerArray, 'markers', MARKERS_QOS)},
                           name='feeder', namespace=ns))
    rec.pubs = {
        'x': rec.create_publisher(JointState, Topics.VIZ_STATE, SENSOR_QOS),
        'xhat': rec.create_publisher(JointState, Topics.VIZ_ESTIMATED_STATE, SENSOR_QOS),
        'ref': rec.create_publisher(JointState, Topics.VIZ_REFERENCE, COMMAND_PUB_QOS),
        'flag': rec.create_publisher(UInt8, Topics.VIZ_FLAG, COMMAND_PUB_QOS),
        'events': rec.create_publisher(String, 'sim/events', EVENTS_QOS),
    }
    overrides = [Parameter(name, value=value) for name, value in params.items()]
    node = ros.add(MarkersNode(context=ros.context, namespace=ns,
                               parameter_overrides=overrides))
    for pub in rec.pubs.values():
        wait_for(lambda: pub.get_subscription_count() > 0, 5.0, pub.topic_name)
    wait_for(lambda: rec.subscriptions_by_key['markers'].get_publisher_count() > 0, 5.0,
             'markers')
    return rec, node


def _sample(rec, ns_stamp, q, qhat=None):
    stamp = stamp_from_ns(ns_stamp)
    rec.pubs['xhat'].publish(joint_state(stamp, STATE, qhat if qhat is not None else q,
                                         [0.0] * 4))
    rec.pubs['ref'].publish(joint_state(stamp, JOINTS, [0.1, 0.2], [0.0, 0.0]))
    rec.pubs['x'].publish(joint_state(stamp, STATE, q, [0.0] * 4))


def _markers(msg):
    return {(m.ns, m.id): m for m in msg.markers}


def _stamp(msg):
    return ns_from_stamp(msg.markers[0].header.stamp)


def test_draws_the_newest_sample_once_per_period(ros, ns, cleanup):
    rec, node = _setup(ros, ns)
    q0 = np.array([0.3, -0.5, 0.05, -0.02])
    _sample(rec, 0, q0, q0 + 0.01)
    wait_for(lambda: rec.count('markers') == 1, 10.0, 'the first markers')
    first = _markers(rec.get('markers')[0])
    fore = first[('true', 1)]
    assert fore.header.frame_id == FRAME_ID and _stamp(rec.get('markers')[0]) == 0
    pts = [(p.x, p.y) for p in fore.points]
    np.testing.assert_allclose(pts[0], MODEL.elbow(q0), atol=1e-9)
    np.testing.assert_allclose(pts[-1], MODEL.tip(q0), atol=1e-9)
    est = [(p.x, p.y) for p in first[('estimate', 0)].points]
    np.testing.assert_allclose(est[-1], MODEL.tip(q0 + 0.01), atol=1e-9)
    assert first[('reference', 0)].action == Marker.ADD
    # 10 ms is in the period of 0 (30 per second): not drawn; 40 ms starts the next one
    _sample(rec, 10_000_000, q0)
    wait_for(lambda: node.stamps['x'] == 10_000_000, 10.0, 'the node to take the 10 ms sample')
    _sample(rec, 40_000_000, q0)
    wait_for(lambda: rec.count('markers') == 2, 10.0, 'the second markers')
    assert [_stamp(m) for m in rec.get('markers')] == [0, 40_000_000]
    assert node.published == 2


def test_flag_colour_and_force_arrow(ros, ns, cleanup):
    rec, node = _setup(ros, ns)
    rec.pubs['events'].publish(String(data=json.dumps(HIT)))
    wait_for(lambda: node.events, 10.0, 'the events')
    rec.pubs['flag'].publish(UInt8(data=3))
    wait_for(lambda: node.latest['flag'] == 3, 10.0, 'the flag')
    q = np.array([0.2, 0.4, 0.0, 0.0])
    for i, t in enumerate((0.3, 0.45, 0.7)):
        _sample(rec, int(t * 1e9), q)
        wait_for(lambda: rec.count('markers') == i + 1, 10.0, f'markers at {t} s')
    arrays = [_markers(m) for m in rec.get('markers')]
    actions = [a[('force', 0)].action for a in arrays]
    assert actions == [Marker.DELETE, Marker.ADD, Marker.DELETE]
    head = arrays[1][('force', 0)].points[1]
    np.testing.assert_allclose((head.x, head.y), MODEL.tip(q), atol=1e-9)
    color = arrays[0][('true', 1)].color
    assert (color.r, color.g, color.b) == pytest.approx(FLAG_COLORS[3][:3])


def test_parameters(ros, ns, cleanup):
    rec, node = _setup(ros, ns, rate=10.0, frame_id='world')
    assert node.param_values['rate'] == 10.0
    descriptor = node.describe_parameter('rate')
    assert 'sim time' in descriptor.description
    refused = node.set_parameters([Parameter('rate', value=0.0)])[0]
    assert not refused.successful and node.param_values['rate'] == 10.0
    assert node.set_parameters([Parameter('rate', value=5.0)])[0].successful
    assert node.param_values['rate'] == 5.0
    q = np.zeros(4)
    _sample(rec, 0, q)
    wait_for(lambda: rec.count('markers') == 1, 10.0, 'the first markers')
    _sample(rec, 150_000_000, q)  # 0.15 s: the same period of 1 / 5 s
    wait_for(lambda: node.stamps['x'] == 150_000_000, 10.0, 'the 0.15 s sample')
    _sample(rec, 200_000_000, q)
    wait_for(lambda: rec.count('markers') == 2, 10.0, 'two markers')
    assert [_stamp(m) for m in rec.get('markers')] == [0, 200_000_000]
    assert {m.header.frame_id for m in rec.get('markers')[0].markers} == {'world'}


def test_a_true_state_waits_one_tick_for_its_estimate_and_reference(ros, ns, cleanup):
    _, node = _setup(ros, ns)
    node.destroy_timer(node.timer)  # _ready is called by hand below
    node.stamps.update(x=100, xhat=90, ref=100)
    assert node._ready() is None  # the estimate of 100 is not in: wait a tick
    assert node._ready() == 100  # the next tick: drawn with the newest one
    assert node._ready() is None  # drawn once
    node.stamps.update(x=200, xhat=200, ref=200)
    assert node._ready() == 200  # complete: drawn at once
    node.stamps.update(x=300)
    assert node._ready() is None
    node.stamps.update(xhat=300, ref=400)
    assert node._ready() == 300
