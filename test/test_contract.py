"""The graph contract: byte layouts against rclpy's serialization, the topic table, layering."""

import math
import subprocess
import sys

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from flexarm_ros.contract.codec import (
    decode_clock, decode_float64, decode_uint8, encode_clock, encode_float64, encode_uint8,
    JointStateLayout, MessageError)
from flexarm_ros.contract.messages import joint_state
from flexarm_ros.contract.stamps import stamp_from_ns
from flexarm_ros.contract.topics import LAYOUTS, TOPICS, Topics

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

NS = 12_345_678_901


def _message(layout, values, names=None):
    arrays, start = [], 0
    for n in layout.lengths:
        arrays.append(values[start:start + n] if n else None)
        start += n
    return joint_state(stamp_from_ns(NS), layout.names if names is None else names, *arrays)


@pytest.mark.parametrize('topic', sorted(LAYOUTS))
def test_layout_bytes_are_the_cdr_of_the_message(topic):
    layout = LAYOUTS[topic]
    values = tuple(0.25 * (i + 1) - 1.0 for i in range(layout.count))
    data = layout.encode(NS, values)
    msg = _message(layout, values)
    assert deserialize_message(data, JointState) == msg
    assert layout.decode(data) == (NS, values)
    # rclpy's own bytes (padding not zeroed, maybe trailing bytes) take the full parser
    assert layout.decode(bytes(serialize_message(msg))) == (NS, values)


def test_decode_accepts_reordered_or_no_names_and_refuses_others():
    layout = LAYOUTS[Topics.TORQUE_COMMAND]
    swapped = joint_state(stamp_from_ns(NS), ('joint2', 'joint1'), effort=[2.0, 1.0])
    assert layout.decode(bytes(serialize_message(swapped))) == (NS, (1.0, 2.0))
    unnamed = joint_state(stamp_from_ns(NS), (), effort=[1.0, 2.0])
    assert layout.decode(bytes(serialize_message(unnamed))) == (NS, (1.0, 2.0))
    for names, effort, match in (
            (('a', 'b'), [1.0, 2.0], 'name'),
            (('joint1', 'joint1'), [1.0, 2.0], 'name'),
            (('joint1', 'joint2'), [1.0], 'effort: expected 2'),
            (('joint1', 'joint2'), [1.0, math.nan], 'finite'),
            (('joint1', 'joint2'), [math.inf, 0.0], 'finite')):
        msg = joint_state(stamp_from_ns(NS), names, effort=effort)
        with pytest.raises(MessageError, match=match):
            layout.decode(bytes(serialize_message(msg)))
    good = layout.encode(NS, (1.0, 2.0))
    for bad in (b'', b'\x00\x01', good[:-3], b'\x07' * len(good)):
        with pytest.raises(MessageError):
            layout.decode(bad)


def test_decode_one_field_ignores_the_others():
    layout = LAYOUTS[Topics.ESTIMATED_ENCODERS]
    positions_only = joint_state(stamp_from_ns(NS), ('joint1', 'joint2'), [0.5, -0.5])
    data = bytes(serialize_message(positions_only))
    with pytest.raises(MessageError):
        layout.decode(data)
    assert layout.decode(data, 'position') == (NS, (0.5, -0.5))
    assert layout.decode(layout.encode(NS, (1.0, 2.0, 3.0, 4.0)), 'velocity') == (NS, (3.0, 4.0))


def test_scalar_messages():
    assert decode_float64(encode_float64(-2.5)) == -2.5
    assert decode_uint8(encode_uint8(3)) == 3
    assert decode_clock(encode_clock(NS)) == NS
    big_endian = b'\x00\x00\x00\x00' + (2).to_bytes(4, 'big') + (7).to_bytes(4, 'big')
    assert decode_clock(big_endian) == 2 * 10 ** 9 + 7
    with pytest.raises(MessageError):
        decode_float64(b'\x00\x01\x00\x00\x00')


def test_topic_table_lists_every_topic_once_with_its_layout():
    names = {v for k, v in vars(Topics).items() if k.isupper()}
    assert set(TOPICS) == names
    for name, spec in TOPICS.items():
        assert (spec.layout is not None) == (name in LAYOUTS)
        assert spec.type.count('/msg/') == 1 and spec.publishers


def test_contract_imports_no_layer_above_it():
    code = ('import sys, flexarm_ros.contract.topics, flexarm_ros.contract.codec, '
            'flexarm_ros.contract.messages, flexarm_ros.contract.diagnostics, '
            'flexarm_ros.contract.dds, flexarm_ros.contract.stamps\n'
            'bad = [m for m in sys.modules if m.startswith(("flexarm_ros.nodes", '
            '"flexarm_ros.bag", "flexarm_ros.orchestrator", "flexarm_ros.replay", '
            '"flexarm_ros.cli"))]\n'
            'assert not bad, bad')
    subprocess.run([sys.executable, '-c', code], check=True)


def test_layout_of_a_new_shape():
    layout = JointStateLayout(('a',), position=1, effort=1)
    data = layout.encode(5, (1.5, -1.5))
    msg = deserialize_message(data, JointState)
    assert list(msg.position) == [1.5] and list(msg.effort) == [-1.5] and not msg.velocity


def test_connected_answer_round_trip():
    from flexarm_ros.contract.diagnostics import connected_counts, connected_message
    matched = {'/arm/estimated_encoders': 2, '/arm/viz/estimated_state': 0}
    message = connected_message(matched, [])
    assert message == 'connected: /arm/estimated_encoders=2, /arm/viz/estimated_state=0'
    assert connected_counts(message) == matched
    assert connected_counts(connected_message({}, [])) == {}
    assert connected_message(matched, ['/arm/encoders (subscription)']) == \
        'not matched yet: /arm/encoders (subscription)'
