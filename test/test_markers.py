"""
The arm's geometry and its markers: in the core, in a bag of ``flexarm-sim --record``.

The forearm polyline is the model's :func:`~flexarm_ros.core.model.point` at
evenly spaced fractions (base at the elbow, end at the tip); contact arrows
are drawn exactly while their collision acts; the markers of a recorded bag
decode with rosbags and show the recorded states.
"""

import math
import os
from pathlib import Path
import re

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker, MarkerArray
import yaml

from flexarm_ros.bag.definitions import message_definition
from flexarm_ros.cli.sim import main as sim_main
from flexarm_ros.contract.markers import encode_marker_array, FRAME_ID, marker_array
from flexarm_ros.contract.stamps import stamp_from_ns
from flexarm_ros.contract.topics import TOPICS, Topics
from flexarm_ros.core.geometry import (
    active_forces, arm_points, arm_scene, flag_color, FLAG_COLORS, FORCE_SCALE,
    forearm_polyline, link1_segment, reference_points)
from flexarm_ros.core.model import FlexarmModel, point, rigid_point
from flexarm_ros.core.params import model_params
from flexarm_ros.core.sampling import PeriodSampler, sample_due
from flexarm_ros.core.scenario import ActuatorFault, Collision, SCENARIO_DIR

P = model_params()
MODEL = FlexarmModel(P)
RNG = np.random.default_rng(7)
QS = np.column_stack([RNG.uniform(-3, 3, 20), RNG.uniform(-3, 3, 20),
                      RNG.uniform(-0.2, 0.2, 20), RNG.uniform(-0.1, 0.1, 20)])
HIT = Collision(start=0.4, end=0.6, link=2, position=0.5, force=(-2.0, 1.0))
FAULT = ActuatorFault(start=0.1, end=0.9, motor=1, mode='efficiency', efficiency=0.1)


@pytest.mark.parametrize('n', [2, 5, 21])
def test_forearm_polyline_is_the_model_point(n):
    lines = forearm_polyline(QS, P, n)
    assert lines.shape == (len(QS), n, 2)
    for q, line in zip(QS, lines):
        expected = [point(q, 2, s, P) for s in np.linspace(0.0, 1.0, n)]
        np.testing.assert_allclose(line, expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(forearm_polyline(q, P, n), line, rtol=0, atol=0)
        np.testing.assert_allclose(line[0], MODEL.elbow(q), rtol=0, atol=1e-9)
        np.testing.assert_allclose(line[-1], MODEL.tip(q), rtol=0, atol=1e-9)


def test_link1_reference_and_arm_points():
    q = QS[3]
    np.testing.assert_allclose(link1_segment(q, P), [[0.0, 0.0], MODEL.elbow(q)], atol=1e-12)
    arm = arm_points(q, P, 11)
    assert arm.shape == (12, 2)
    np.testing.assert_array_equal(arm[0], [0.0, 0.0])
    np.testing.assert_allclose(arm[1:], forearm_polyline(q, P, 11), atol=0)
    thc = np.array([0.7, -1.2])
    expected = [[0.0, 0.0], rigid_point(thc, 1, 1.0, P), rigid_point(thc, 2, 1.0, P)]
    np.testing.assert_allclose(reference_points(thc, P), expected, atol=1e-12)
    with pytest.raises(ValueError, match='n: expected an integer >= 2'):
        forearm_polyline(q, P, 1)
    with pytest.raises(ValueError, match='q: expected shape'):
        forearm_polyline(q[:3], P)


@pytest.mark.parametrize('t, active', [(0.0, False), (0.399, False), (0.4, True), (0.5, True),
                                       (0.5999, True), (0.6, False), (5.0, False)])
def test_the_force_acts_exactly_in_its_window(t, active):
    q = QS[5]
    forces = active_forces(t, [FAULT, HIT], q, P)
    assert len(forces) == int(active)
    if active:
        (index, at, force), = forces
        assert index == 1  # the fault is skipped, the index is the event's
        np.testing.assert_allclose(at, point(q, 2, 0.5, P), atol=1e-12)
        np.testing.assert_array_equal(force, [-2.0, 1.0])


def test_sample_due_gives_rate_samples_per_second():
    drawn, last = [], None
    for k in range(2000):
        due, bucket = sample_due(k * 1_000_000, last, 30.0)
        if due:
            drawn.append(k)
            last = bucket
    assert len(drawn) == 60
    assert drawn[:4] == [0, 34, 67, 100]
    assert all(math.floor(k * 30 / 1000) == i for i, k in enumerate(drawn))


def test_period_sampler_keeps_the_first_sample_of_each_period_and_restarts():
    sampler = PeriodSampler()
    stamps = [k * 1_000_000 for k in range(2000)]
    kept = [ns for ns in stamps if sampler.due(ns, 30.0)]
    assert kept == [stamps[k] for k in (0, 34, 67, 100)] + kept[4:] and len(kept) == 60
    assert not sampler.due(stamps[-1], 30.0)  # the same stamp again (a republish)
    assert sampler.due(stamps[5], 30.0)  # time went back: the periods start again
    assert not sampler.due(stamps[6], 30.0) and sampler.due(stamps[34], 30.0)
    assert not any(PeriodSampler().due(ns, 0.0) for ns in stamps)  # rate 0: none


def _by_ns(array):
    return {(m.ns, m.id): m for m in array.markers}


def test_marker_array_of_a_scene():
    x = np.concatenate([QS[2], np.zeros(4)])
    xhat = x + 0.01
    scene = arm_scene(0.5, x, P, xhat, [0.1, 0.2, 0.0, 0.0], 3, [FAULT, HIT])
    assert scene.color == FLAG_COLORS[3] == flag_color(3)
    msg = marker_array(scene, stamp_from_ns(500_000_000), 0.5, force_ids=[1])
    markers = _by_ns(msg)
    assert {m.header.frame_id for m in msg.markers} == {FRAME_ID}
    fore = markers[('true', 1)]
    assert fore.type == Marker.LINE_STRIP and fore.action == Marker.ADD
    np.testing.assert_allclose([(p.x, p.y) for p in fore.points], forearm_polyline(x[:4], P),
                               atol=1e-12)
    assert (fore.color.r, fore.color.g, fore.color.b) == pytest.approx(FLAG_COLORS[3][:3])
    est = markers[('estimate', 0)]
    np.testing.assert_allclose([(p.x, p.y) for p in est.points[-1:]], [MODEL.tip(xhat[:4])],
                               atol=1e-9)
    arrow = markers[('force', 1)]
    assert arrow.type == Marker.ARROW and arrow.action == Marker.ADD
    tail, head = [(p.x, p.y) for p in arrow.points]
    np.testing.assert_allclose(head, point(x[:4], 2, 0.5, P), atol=1e-12)
    np.testing.assert_allclose(np.subtract(head, tail), FORCE_SCALE * np.array([-2.0, 1.0]),
                               atol=1e-12)
    # after the window: the arrow is deleted; an unknown estimate deletes its markers
    later = _by_ns(marker_array(arm_scene(0.7, x, P, None, None, 2, [FAULT, HIT]),
                                stamp_from_ns(700_000_000), 0.7, force_ids=[1]))
    assert later[('force', 1)].action == Marker.DELETE
    assert later[('estimate', 0)].action == Marker.DELETE
    assert later[('reference', 0)].action == Marker.DELETE


@pytest.mark.parametrize('t, estimate, reference, flag, frame', [
    (0.5, 0.01, [0.1, 0.2, 0.0, 0.0], 3, FRAME_ID),  # the arrow acts
    (0.7, None, None, None, 'world'),  # deletes: estimate, reference, the arrow
    (1.25, 0.0, [0.0, -0.3, 0.0, 0.0], 7, FRAME_ID),  # a flag without a name, no events
])
def test_encoded_marker_array_is_the_message(t, estimate, reference, flag, frame):
    x = np.concatenate([QS[5], np.zeros(4)])
    xhat = None if estimate is None else x + estimate
    events = [FAULT, HIT] if t < 1.0 else []
    ids = [1] if events else []
    scene = arm_scene(t, x, P, xhat, reference, flag, events)
    ns = int(round(t * 1e9))
    expected = marker_array(scene, stamp_from_ns(ns), t, ids, frame)
    data = encode_marker_array(scene, ns, t, ids, frame)
    serialized = serialize_message(expected)
    # what a subscriber gets is the same message (the colours as float32); the
    # bytes may differ only in the padding that rclpy leaves unset
    assert deserialize_message(data, MarkerArray) == deserialize_message(serialized, MarkerArray)
    assert len(data) == len(serialized)
    assert data[:4] == b'\x00\x01\x00\x00'


def _msg_types(cls, seen):
    """Every message type a class refers to, found through rclpy's introspection."""
    for field_type in cls.get_fields_and_field_types().values():
        name = re.sub(r'^sequence<(.*?)(, \d+)?>$', r'\1', field_type)
        name = re.sub(r'\[\d*\]$', '', name)
        if '/' not in name or name in seen:
            continue
        seen.add(name)
        pkg, typ = name.split('/')
        module = __import__(f'{pkg}.msg', fromlist=[typ])
        _msg_types(getattr(module, typ), seen)
    return seen


def test_marker_array_definition_closes_over_every_nested_type():
    text = message_definition('visualization_msgs/msg/MarkerArray')
    sections = set(re.findall(r'^MSG: (\S+)$', text, flags=re.M))
    assert sections == _msg_types(MarkerArray, set())
    assert {'visualization_msgs/Marker', 'geometry_msgs/Point', 'std_msgs/ColorRGBA',
            'builtin_interfaces/Duration'} <= sections


# ----------------------------------------------------------------------------
# A recorded bag

DURATION = 1.0


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    base = tmp_path_factory.mktemp('markers')
    with open(os.path.join(SCENARIO_DIR, 'collisions.yaml'), encoding='utf-8') as stream:
        doc = yaml.safe_load(stream)
    doc.update({'name': 'marked', 'duration': DURATION, 'monitor': {'dwell': 0.3},
                'events': [{'type': 'collision', 'start': 0.4, 'end': 0.6, 'preset': 'O2e',
                            'force': [-2.0, -1.0]}]})
    path = base / 'marked.yaml'
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    bag = base / 'run.mcap'
    assert sim_main([str(path), '--record', str(bag), '--save', str(base / 'run.npz'),
                     '--quiet']) == 0
    data = np.load(base / 'run.npz')
    return bag, {key: data[key] for key in data.files}


def test_markers_decode_from_the_bag_with_rosbags(recorded):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    bag, sim = recorded
    topic = f'/flexarm/{Topics.MARKERS}'
    arrays = []
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        assert [c.msgtype for c in conns] == [TOPICS[Topics.MARKERS].type]
        for conn, log_ns, raw in reader.messages(connections=conns):
            arrays.append((log_ns, reader.deserialize(raw, conn.msgtype)))
    assert len(arrays) == 30  # 30 per second of sim time
    with_arrow = 0
    for log_ns, array in arrays:
        markers = {(m.ns, m.id): m for m in array.markers}
        fore = markers[('true', 1)]
        stamp = fore.header.stamp.sec * 1_000_000_000 + fore.header.stamp.nanosec
        assert stamp == log_ns and fore.header.frame_id == FRAME_ID
        k = round(stamp / 1e6)
        q = sim['x'][k, :4]
        pts = np.array([(p.x, p.y) for p in fore.points])
        np.testing.assert_allclose(pts[0], MODEL.elbow(q), rtol=0, atol=1e-9)
        np.testing.assert_allclose(pts[-1], MODEL.tip(q), rtol=0, atol=1e-9)
        est = np.array([(p.x, p.y) for p in markers[('estimate', 0)].points])
        np.testing.assert_allclose(est[-1], MODEL.tip(sim['xhat'][k, :4]), rtol=0, atol=1e-9)
        colour = markers[('true', 1)].color
        expected = FLAG_COLORS[int(sim['flag'][k])]
        assert (colour.r, colour.g, colour.b) == pytest.approx(expected[:3])
        arrow = markers[('force', 0)]
        active = 0.4 <= sim['t'][k] < 0.6
        assert arrow.action == (Marker.ADD if active else Marker.DELETE), sim['t'][k]
        if active:
            with_arrow += 1
            np.testing.assert_allclose((arrow.points[1].x, arrow.points[1].y), MODEL.tip(q),
                                       atol=1e-9)
    assert with_arrow == 6
