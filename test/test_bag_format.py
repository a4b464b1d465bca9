"""
Tests of the recording format (flexarm_ros.bag): MCAP as rosbag2 writes it.

No ROS graph is needed, only the rclpy message classes and serialization.
Fixtures are generated at test time; foreign files (rosbags' writer, files
shaped like ``ros2 bag record -s mcap`` output) are built with their own
writers.
"""

import os
from pathlib import Path
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import threading

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer
import numpy as np
import pytest
from rcl_interfaces.srv import GetParameters
from rclpy.duration import Duration, Infinite
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy)
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import (
    Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import get_typestore, Stores
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String, UInt8
import yaml

from flexarm_ros.bag import (
    BagError, BagWriter, COMPRESSIONS, DEFAULT_CHUNK_SIZE, message_class, message_definition,
    open_bag, qos_from_yaml, qos_to_yaml, type_name_of)

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

SHARE = os.path.join(sys.prefix, 'share')
SEP = '=' * 80

RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
BEST_EFFORT_5 = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                           durability=DurabilityPolicy.VOLATILE)
LATCHED_1 = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)


# -- helpers -------------------------------------------------------------------------------

def _msg_file(package, name, kind='msg', ext=None):
    path = os.path.join(SHARE, package, kind, f'{name}.{ext or kind}')
    with open(path, 'rb') as stream:
        return stream.read().decode('utf-8')


def _sample_messages():
    """Return [(topic, msg, log_time_ns, publish_time_ns)] of every tested type."""
    rng = random.Random(7)
    items = []
    t = 1_700_000_000_000_000_000
    for k in range(40):
        t += 1_000_000 + rng.randrange(1000)
        js = JointState()
        js.header.stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
        js.header.frame_id = f'base_{k}'
        js.name = ['joint1', 'joint2', 'motor1', 'motor2']
        js.position = [rng.uniform(-3, 3) for _ in range(4)]
        # all arrays filled: rclpy's CDR of a JointState with an empty array carries trailing
        # bytes that rosbags rejects ("CDR message size mismatch"); see the test below
        js.velocity = [rng.uniform(-9, 9) for _ in range(4)]
        js.effort = [rng.uniform(-1, 1) for _ in range(4)]
        items.append(('/flexarm/joint_states', js, t, t - 500))
        items.append(('/flexarm/tip', Float64(data=rng.uniform(-1, 1) * 1e-3), t + 10, None))
        if k % 4 == 0:
            items.append(('/flexarm/mode', UInt8(data=k % 256), t + 20, None))
            items.append(('/flexarm/event', String(data=f'event {k}: ünïcode ✓'), t + 30, None))
        items.append(('/clock', Clock(clock=Time(sec=k, nanosec=1000 * k)), t + 40, None))
        if k % 10 == 0:
            diag = DiagnosticArray()
            diag.header.stamp = Time(sec=k, nanosec=5)
            diag.status = [
                DiagnosticStatus(level=DiagnosticStatus.WARN, name='plant', message='ok',
                                 hardware_id='hw1',
                                 values=[KeyValue(key='k', value=str(k)),
                                         KeyValue(key='x', value='1.5')]),
                DiagnosticStatus(level=DiagnosticStatus.OK, name='observer')]
            items.append(('/diagnostics', diag, t + 50, None))
    return items


QOS_OF = {
    '/flexarm/joint_states': [BEST_EFFORT_5],
    '/flexarm/tip': [RELIABLE_10],
    '/flexarm/mode': [RELIABLE_10],
    '/flexarm/event': [LATCHED_1],
    '/clock': [RELIABLE_10, BEST_EFFORT_5],
    '/diagnostics': [LATCHED_1],
}


def _write_samples(path, items, **kwargs):
    """Write the items; return the writer and the CDR bytes written of each item."""
    datas = []
    with BagWriter(path, **kwargs) as writer:
        for topic, msg, log_ns, pub_ns in items:
            writer.add_topic(topic, type_name_of(msg), QOS_OF[topic])
            # rclpy leaves CDR padding uninitialized: keep the very bytes written
            datas.append(serialize_message(msg))
            writer.write(topic, datas[-1], log_ns, pub_ns)
    return writer, datas


def _assert_same_fields(ros_msg, other, where='msg'):
    """Compare every field of an rclpy message with a rosbags-decoded one."""
    for field in ros_msg.get_fields_and_field_types():
        a = getattr(ros_msg, field)
        b = getattr(other, field)
        if hasattr(a, 'get_fields_and_field_types'):
            _assert_same_fields(a, b, f'{where}.{field}')
        elif isinstance(a, list) and a and hasattr(a[0], 'get_fields_and_field_types'):
            assert len(a) == len(b), f'{where}.{field}'
            for i, (x, y) in enumerate(zip(a, b)):
                _assert_same_fields(x, y, f'{where}.{field}[{i}]')
        elif isinstance(a, bytes):  # rclpy's `byte` is b'\x01', rosbags' is 1
            assert list(a) == ([b] if isinstance(b, int) else list(b)), f'{where}.{field}'
        elif isinstance(a, (str, bool, int, float)):
            assert a == b, f'{where}.{field}: {a!r} != {b!r}'
        else:
            assert np.asarray(a).tolist() == np.asarray(b).tolist(), f'{where}.{field}'


def _chunk_message_counts(path):
    """Return [(chunk end offset, messages in chunk)] read with mcap's own reader."""
    out = []
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        for index in summary.chunk_indexes:
            stream.seek(index.chunk_start_offset + 1 + 8)
            chunk = Chunk.read(ReadDataStream(stream))
            n = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            out.append((index.chunk_start_offset + index.chunk_length, n))
    return out


# -- names, classes, definitions ------------------------------------------------------------

def test_type_names_and_classes():
    assert type_name_of(JointState) == 'sensor_msgs/msg/JointState'
    assert type_name_of(Clock()) == 'rosgraph_msgs/msg/Clock'
    assert type_name_of(GetParameters.Event) == 'rcl_interfaces/srv/GetParameters_Event'
    assert message_class('diagnostic_msgs/msg/DiagnosticArray') is DiagnosticArray
    assert message_class('std_msgs/Float64') is Float64
    with pytest.raises(BagError, match='not installed'):
        message_class('no_such_msgs/msg/Thing')
    with pytest.raises(BagError, match='not installed'):
        message_class('std_msgs/msg/NoSuchType')
    with pytest.raises(BagError, match='invalid ROS type name'):
        message_class('JointState')
    with pytest.raises(BagError, match='not a generated ROS message'):
        type_name_of(dict)


def _expected_joint_state():
    return (_msg_file('sensor_msgs', 'JointState') + '\n' + SEP + '\nMSG: std_msgs/Header\n'
            + _msg_file('std_msgs', 'Header') + '\n' + SEP + '\nMSG: builtin_interfaces/Time\n'
            + _msg_file('builtin_interfaces', 'Time'))


def _expected_diagnostic_array():
    # rosbag2 visits the dependencies of a file in sorted order (a std::set), depth first
    return (_msg_file('diagnostic_msgs', 'DiagnosticArray')
            + '\n' + SEP + '\nMSG: diagnostic_msgs/DiagnosticStatus\n'
            + _msg_file('diagnostic_msgs', 'DiagnosticStatus')
            + '\n' + SEP + '\nMSG: diagnostic_msgs/KeyValue\n'
            + _msg_file('diagnostic_msgs', 'KeyValue')
            + '\n' + SEP + '\nMSG: std_msgs/Header\n' + _msg_file('std_msgs', 'Header')
            + '\n' + SEP + '\nMSG: builtin_interfaces/Time\n'
            + _msg_file('builtin_interfaces', 'Time'))


def _expected_clock():
    return (_msg_file('rosgraph_msgs', 'Clock') + '\n' + SEP
            + '\nMSG: builtin_interfaces/Time\n' + _msg_file('builtin_interfaces', 'Time'))


EXPECTED_SCHEMAS = {
    'sensor_msgs/msg/JointState': _expected_joint_state,
    'diagnostic_msgs/msg/DiagnosticArray': _expected_diagnostic_array,
    'rosgraph_msgs/msg/Clock': _expected_clock,
    'std_msgs/msg/Float64': lambda: _msg_file('std_msgs', 'Float64'),
}


@pytest.mark.parametrize('type_name', sorted(EXPECTED_SCHEMAS))
def test_schema_text_is_the_rosbag2_closure(type_name, tmp_path):
    expected = EXPECTED_SCHEMAS[type_name]()
    assert message_definition(type_name) == expected
    path = tmp_path / 'schema.mcap'
    with BagWriter(path) as writer:
        writer.add_topic('/t', type_name)
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    (schema,) = summary.schemas.values()
    assert schema.name == type_name
    assert schema.encoding == 'ros2msg'
    assert schema.data == expected.encode('utf-8')


def test_service_event_schema_starts_with_srv_section():
    text = message_definition('rcl_interfaces/srv/GetParameters_Event')
    srv = _msg_file('rcl_interfaces', 'GetParameters', kind='srv')
    assert text.startswith(SEP + '\nSRV: rcl_interfaces/srv/GetParameters\n' + srv + '\n' + SEP
                           + '\nMSG: rcl_interfaces/ParameterValue\n'
                           + _msg_file('rcl_interfaces', 'ParameterValue'))


# -- round trip ------------------------------------------------------------------------------

@pytest.mark.parametrize('compression', COMPRESSIONS)
def test_round_trip_open_bag_and_rosbags(compression, tmp_path):
    items = _sample_messages()
    path = tmp_path / f'run_{compression}.mcap'
    writer, datas = _write_samples(path, items, compression=compression, chunk_size=8192)
    assert writer.closed and writer.message_count == len(items)
    assert writer.chunk_count > 2
    order = sorted(range(len(items)), key=lambda i: items[i][2])

    with open_bag(path) as reader:
        assert reader.message_count == len(items)
        assert reader.start_ns == min(i[2] for i in items)
        assert reader.end_ns == max(i[2] for i in items)
        assert reader.warnings == []
        assert reader.unknown_types() == {}
        counts = {}
        for topic, msg, _, _ in items:
            counts[topic] = counts.get(topic, 0) + 1
        assert {t: info.message_count for t, info in reader.topics.items()} == counts
        assert {t: info.type for t, info in reader.topics.items()} == {
            topic: type_name_of(msg) for topic, msg, _, _ in items}
        got = list(reader.messages())
        assert len(got) == len(items)
        for message, i in zip(got, order):
            topic, msg, log_ns, pub_ns = items[i]
            assert (message.topic, message.log_time_ns) == (topic, log_ns)
            assert message.publish_time_ns == (log_ns if pub_ns is None else pub_ns)
            assert message.data == datas[i]
            assert reader.decode(message) == msg

    with AnyReader([Path(path)]) as anyreader:
        got = list(anyreader.messages())
        assert len(got) == len(items)
        for (connection, timestamp, raw), i in zip(got, order):
            topic, msg, log_ns, _ = items[i]
            assert (connection.topic, timestamp) == (topic, log_ns)
            assert bytes(raw) == datas[i]
            assert connection.msgtype == type_name_of(msg)
            _assert_same_fields(msg, anyreader.deserialize(raw, connection.msgtype), topic)


def test_round_trip_of_empty_arrays_through_open_bag(tmp_path):
    messages = [JointState(), JointState(name=['a'], position=[1.0]),
                JointState(name=['a', 'b'], velocity=[1.0, 2.0]), DiagnosticArray(),
                String(), Float64(data=float('inf'))]
    path = tmp_path / 'empty_arrays.mcap'
    with BagWriter(path) as writer:
        for i, msg in enumerate(messages):
            writer.write_message(f'/t{i}', msg, 100 + i)
    with open_bag(path) as reader:
        assert [reader.decode(m) for m in reader.messages()] == messages


def test_messages_filters_by_topic_and_inclusive_time_range(tmp_path):
    items = _sample_messages()
    path = tmp_path / 'filter.mcap'
    _write_samples(path, items)
    with open_bag(path) as reader:
        times = sorted(i[2] for i in items)
        lo, hi = times[10], times[30]
        got = [(m.topic, m.log_time_ns) for m in reader.messages(start_ns=lo, end_ns=hi)]
        assert got == sorted(((i[0], i[2]) for i in items if lo <= i[2] <= hi),
                             key=lambda x: x[1])
        tips = list(reader.messages(topics='/flexarm/tip'))
        assert [m.log_time_ns for m in tips] == [i[2] for i in items if i[0] == '/flexarm/tip']
        both = {m.topic for m in reader.messages(topics=['/clock', '/diagnostics'])}
        assert both == {'/clock', '/diagnostics'}


# -- QoS -------------------------------------------------------------------------------------

def test_channel_metadata_is_the_jazzy_qos_string(tmp_path):
    path = tmp_path / 'qos.mcap'
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE,
                         liveliness=LivelinessPolicy.AUTOMATIC)
    with BagWriter(path) as writer:
        writer.add_topic('/a', 'std_msgs/msg/Float64', [profile], type_hash='RIHS01_abc')
        writer.add_topic('/b', 'std_msgs/msg/Float64')
    with open(path, 'rb') as stream:
        channels = {c.topic: c for c in make_reader(stream).get_summary().channels.values()}
    assert channels['/a'].message_encoding == 'cdr'
    assert channels['/a'].metadata == {
        'offered_qos_profiles': (
            '- history: keep_last\n  depth: 10\n  reliability: reliable\n'
            '  durability: volatile\n  deadline:\n    sec: 0\n    nsec: 0\n'
            '  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: automatic\n'
            '  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n'
            '  avoid_ros_namespace_conventions: false'),
        'topic_type_hash': 'RIHS01_abc'}
    assert channels['/b'].metadata == {'offered_qos_profiles': '', 'topic_type_hash': ''}


def test_qos_parsed_by_rosbags(tmp_path):
    path = tmp_path / 'qos.mcap'
    _write_samples(path, _sample_messages())
    with AnyReader([Path(path)]) as anyreader:
        seen = {c.topic: c.ext.offered_qos_profiles for c in anyreader.connections}
    assert set(seen) == set(QOS_OF)
    for topic, profiles in QOS_OF.items():
        got = seen[topic]
        assert [(q.depth, q.reliability.value, q.durability.value) for q in got] == [
            (p.depth, p.reliability.value, p.durability.value) for p in profiles], topic
        assert all(q.history == QosHistory.KEEP_LAST for q in got)


def test_qos_yaml_round_trip_with_infinite_durations():
    profile = QoSProfile(depth=3, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         deadline=Infinite, lifespan=Duration(seconds=2, nanoseconds=5),
                         liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
                         liveliness_lease_duration=Infinite,
                         avoid_ros_namespace_conventions=True)
    text = qos_to_yaml([profile, BEST_EFFORT_5])
    assert '  deadline:\n    sec: 9223372036\n    nsec: 854775807\n' in text
    assert '  lifespan:\n    sec: 2\n    nsec: 5\n' in text
    assert '  liveliness: manual_by_topic\n' in text
    assert text.count('- history: keep_last\n') == 2
    assert not text.endswith('\n')
    back = qos_from_yaml(text)
    assert back == [profile, BEST_EFFORT_5]
    assert qos_to_yaml([]) == '' and qos_from_yaml('') == [] and qos_from_yaml('  ') == []


HUMBLE_QOS = textwrap.dedent("""\
    - history: 3
      depth: 0
      reliability: 2
      durability: 1
      deadline:
        sec: 2147483647
        nsec: 4294967295
      lifespan:
        sec: 2147483647
        nsec: 4294967295
      liveliness: 1
      liveliness_lease_duration:
        sec: 2147483647
        nsec: 4294967295
      avoid_ros_namespace_conventions: false
    - history: 1
      depth: 7
      reliability: 1
      durability: 2
      deadline:
        sec: 0
        nsec: 0
      lifespan:
        sec: 1
        nsec: 500
      liveliness: 3
      liveliness_lease_duration:
        sec: 0
        nsec: 0
      avoid_ros_namespace_conventions: false""")


def test_qos_from_yaml_integer_form():
    first, second = qos_from_yaml(HUMBLE_QOS)
    assert first.history == HistoryPolicy.UNKNOWN
    assert first.reliability == ReliabilityPolicy.BEST_EFFORT
    assert first.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert first.liveliness == LivelinessPolicy.AUTOMATIC
    assert first.deadline == Infinite and first.lifespan == Infinite
    assert first.liveliness_lease_duration == Infinite
    assert second.history == HistoryPolicy.KEEP_LAST and second.depth == 7
    assert second.reliability == ReliabilityPolicy.RELIABLE
    assert second.durability == DurabilityPolicy.VOLATILE
    assert second.liveliness == LivelinessPolicy.MANUAL_BY_TOPIC
    assert second.lifespan == Duration(nanoseconds=1_000_000_500)


@pytest.mark.parametrize('text, match', [
    ('- history: [', 'not valid YAML'),
    ('history: 1', 'expected a YAML sequence'),
    ('- depth: 3', 'missing key'),
    (HUMBLE_QOS.replace('sec: 0', 'sec: zero', 1), 'integers'),
])
def test_qos_from_yaml_rejects_bad_text(text, match):
    with pytest.raises(BagError, match=match):
        qos_from_yaml(text)


# -- rosbag2 metadata ------------------------------------------------------------------------

def test_rosbag2_metadata_record_is_complete_version_9(tmp_path):
    items = _sample_messages()
    path = tmp_path / 'meta.mcap'
    _write_samples(path, items)
    with open(path, 'rb') as stream:
        records = [m for m in make_reader(stream).iter_metadata() if m.name == 'rosbag2']
    assert len(records) == 1 and list(records[0].metadata) == ['serialized_metadata']
    info = yaml.safe_load(records[0].metadata['serialized_metadata'])
    assert list(info) == [
        'version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
        'topics_with_message_count', 'compression_format', 'compression_mode',
        'relative_file_paths', 'files', 'custom_data', 'ros_distro']
    start = min(i[2] for i in items)
    duration = max(i[2] for i in items) - start
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['message_count'] == len(items)
    assert info['starting_time'] == {'nanoseconds_since_epoch': start}
    assert info['duration'] == {'nanoseconds': duration}
    assert info['relative_file_paths'] == ['meta.mcap']
    assert info['files'] == [{'path': 'meta.mcap',
                              'starting_time': {'nanoseconds_since_epoch': start},
                              'duration': {'nanoseconds': duration},
                              'message_count': len(items)}]
    per_topic = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    for topic in QOS_OF:
        entry = per_topic[topic]
        assert entry['message_count'] == sum(1 for i in items if i[0] == topic)
        meta = entry['topic_metadata']
        assert list(meta) == ['name', 'type', 'serialization_format', 'offered_qos_profiles',
                              'type_description_hash']
        assert meta['serialization_format'] == 'cdr'
        assert meta['offered_qos_profiles'] == yaml.safe_load(qos_to_yaml(QOS_OF[topic]))

    # rosbags' rosbag2 directory reader accepts it as metadata.yaml
    bag_dir = tmp_path / 'meta_bag'
    bag_dir.mkdir()
    shutil.copy(path, bag_dir / 'meta.mcap')
    (bag_dir / 'metadata.yaml').write_text(
        yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))
    with AnyReader([bag_dir]) as anyreader:
        assert anyreader.message_count == len(items)
        assert anyreader.start_time == start
        assert {c.topic: c.msgcount for c in anyreader.connections} == {
            t: per_topic[t]['message_count'] for t in QOS_OF}
        assert sum(1 for _ in anyreader.messages()) == len(items)
    with open_bag(bag_dir) as reader:
        assert reader.message_count == len(items)


def test_metadata_records_merge(tmp_path):
    path = tmp_path / 'md.mcap'
    with BagWriter(path) as writer:
        writer.add_metadata('flexarm', {'source': 'flexarm-sim', 'namespace': '/flexarm'})
        writer.write_message('/x', Float64(data=1.0), 5)
        writer.add_metadata('flexarm', {'scenario': 'a: 1\n'})
        writer.add_metadata('other', {'k': 'v'})
        with pytest.raises(BagError, match='reserved'):
            writer.add_metadata('rosbag2', {'a': 'b'})
        with pytest.raises(BagError, match='dict of str to str'):
            writer.add_metadata('bad', {'a': 1})
    with open_bag(path) as reader:
        assert reader.metadata('flexarm') == {
            'source': 'flexarm-sim', 'namespace': '/flexarm', 'scenario': 'a: 1\n'}
        assert reader.metadata('other') == {'k': 'v'}
        assert reader.metadata('missing') == {}
        assert yaml.safe_load(reader.metadata('rosbag2')['serialized_metadata'])[
            'message_count'] == 1


# -- foreign bags ----------------------------------------------------------------------------

def test_reads_rosbags_writer_directory(tmp_path):
    typestore = get_typestore(Stores.ROS2_JAZZY)
    qos = Qos(QosHistory.KEEP_LAST, 7, QosReliability.BEST_EFFORT,
              QosDurability.TRANSIENT_LOCAL, QosTime(0, 0), QosTime(0, 0),
              QosLiveliness.AUTOMATIC, QosTime(0, 0), False)
    bag_dir = tmp_path / 'rosbags_bag'
    written = []
    with RosbagsWriter(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn_f = writer.add_connection('/f', 'std_msgs/msg/Float64', typestore=typestore,
                                       offered_qos_profiles=[qos])
        conn_s = writer.add_connection('/s', 'std_msgs/msg/String', typestore=typestore)
        for i in range(25):
            for conn, msg, t in ((conn_f, Float64(data=0.25 * i), 1000 + 10 * i),
                                 (conn_s, String(data=f'text {i}'), 1005 + 10 * i)):
                data = serialize_message(msg)
                writer.write(conn, t, data)
                written.append((conn.topic, t, data, msg))
    with open_bag(bag_dir) as reader:
        assert reader.files == [str(bag_dir / 'rosbags_bag.mcap')]
        assert reader.warnings == []
        assert {t: (i.type, i.message_count) for t, i in reader.topics.items()} == {
            '/f': ('std_msgs/msg/Float64', 25), '/s': ('std_msgs/msg/String', 25)}
        (profile,) = reader.topics['/f'].qos_profiles
        assert (profile.depth, profile.reliability, profile.durability) == (
            7, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL)
        got = list(reader.messages())
        assert [(m.topic, m.log_time_ns, m.data) for m in got] == [w[:3] for w in written]
        assert [reader.decode(m) for m in got] == [w[3] for w in written]


def _write_rosbag2_style_file(path):
    """Write a file shaped like `ros2 bag record -s mcap` output (Humble QoS, no CRCs)."""
    writer = Writer(str(path), compression=CompressionType.NONE, enable_crcs=False,
                    chunk_size=2048)
    writer.start(profile='ros2', library='libmcap 1.1.0')
    msg_schema = writer.register_schema(
        'std_msgs/msg/String', 'ros2msg', _msg_file('std_msgs', 'String').encode())
    idl_schema = writer.register_schema(
        'std_msgs/msg/Float64', 'ros2idl',
        ('=' * 80 + '\nIDL: std_msgs/msg/Float64\n'
         + _msg_file('std_msgs', 'Float64', ext='idl')).encode())
    empty_schema = writer.register_schema('std_msgs/msg/UInt8', '', b'')
    srv_schema = writer.register_schema(
        'rcl_interfaces/srv/GetParameters_Event', 'ros2msg',
        message_definition('rcl_interfaces/srv/GetParameters_Event').encode())
    unknown_schema = writer.register_schema('foo_msgs/msg/Bar', 'unknown', b'')
    channels = {}
    for topic, schema in (('/chatter', msg_schema), ('/value', idl_schema),
                          ('/mode', empty_schema),
                          ('/node/get_parameters/_service_event', srv_schema),
                          ('/foo', unknown_schema)):
        channels[topic] = writer.register_channel(
            topic, 'cdr', schema,
            {'offered_qos_profiles': HUMBLE_QOS, 'topic_type_hash': ''})
    event = GetParameters.Event()
    event.info.event_type = 1
    event.request = [GetParameters.Request(names=['a', 'b'])]
    written = []
    for i in range(30):
        for topic, msg in (('/chatter', String(data=f'hello {i}')),
                           ('/value', Float64(data=i / 3)), ('/mode', UInt8(data=i))):
            t = 5000 + 100 * i + len(written) % 3
            writer.add_message(channels[topic], t, serialize_message(msg), t, i)
            written.append((topic, t, msg))
        if i % 10 == 0:
            t = 5000 + 100 * i + 50
            writer.add_message(channels['/node/get_parameters/_service_event'], t,
                               serialize_message(event), t, 0)
            written.append(('/node/get_parameters/_service_event', t, event))
            writer.add_message(channels['/foo'], t + 1, b'\x00\x01\x00\x00', t + 1, 0)
            written.append(('/foo', t + 1, None))
    writer.finish()
    return written


def test_reads_rosbag2_record_style_file(tmp_path):
    path = tmp_path / 'recorded_0.mcap'
    written = _write_rosbag2_style_file(path)
    with open_bag(path) as reader:
        assert {t: i.type for t, i in reader.topics.items()} == {
            '/chatter': 'std_msgs/msg/String', '/value': 'std_msgs/msg/Float64',
            '/mode': 'std_msgs/msg/UInt8', '/foo': 'foo_msgs/msg/Bar',
            '/node/get_parameters/_service_event': 'rcl_interfaces/srv/GetParameters_Event'}
        assert reader.unknown_types() == {'/foo': 'foo_msgs/msg/Bar'}
        first, second = reader.topics['/value'].qos_profiles
        assert (first.reliability, first.durability, first.deadline) == (
            ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL, Infinite)
        assert (second.depth, second.reliability) == (7, ReliabilityPolicy.RELIABLE)
        got = list(reader.messages())
        assert [(m.topic, m.log_time_ns) for m in got] == [
            (w[0], w[1]) for w in sorted(written, key=lambda w: w[1])]
        for message in got:
            if message.topic == '/foo':
                with pytest.raises(BagError, match='not installed'):
                    reader.decode(message)
                continue
            expected = next(w[2] for w in written
                            if w[0] == message.topic and w[1] == message.log_time_ns)
            assert reader.decode(message) == expected


def test_multi_file_directory_merges_in_log_time_order(tmp_path):
    bag_dir = tmp_path / 'split'
    bag_dir.mkdir()
    expected = []
    infos = []
    for index in range(2):
        name = f'split_{index}.mcap'
        with BagWriter(bag_dir / name, chunk_size=1024) as writer:
            for i in range(60):
                t = 10_000 + 20 * i + 7 * index  # the two files interleave in time
                msg = Float64(data=float(100 * index + i))
                writer.write_message(f'/topic{index}', msg, t)
                expected.append((f'/topic{index}', t, msg))
        infos.append(writer.rosbag2_metadata())
    metadata = dict(infos[0])
    metadata['relative_file_paths'] = ['split_0.mcap', 'split_1.mcap']
    metadata['files'] = infos[0]['files'] + infos[1]['files']
    metadata['topics_with_message_count'] = (infos[0]['topics_with_message_count']
                                             + infos[1]['topics_with_message_count'])
    metadata['message_count'] = 120
    (bag_dir / 'metadata.yaml').write_text(
        yaml.safe_dump({'rosbag2_bagfile_information': metadata}, sort_keys=False))
    expected.sort(key=lambda e: e[1])

    def check(reader, files):
        assert reader.files == [str(bag_dir / f) for f in files]
        assert reader.message_count == 120
        assert (reader.start_ns, reader.end_ns) == (10_000, 10_000 + 20 * 59 + 7)
        got = list(reader.messages())
        assert [(m.topic, m.log_time_ns) for m in got] == [(e[0], e[1]) for e in expected]
        assert [reader.decode(m) for m in got] == [e[2] for e in expected]
        window = [m.log_time_ns for m in reader.messages(start_ns=10_100, end_ns=10_207)]
        assert window == [e[1] for e in expected if 10_100 <= e[1] <= 10_207]

    with open_bag(bag_dir) as reader:
        check(reader, ['split_0.mcap', 'split_1.mcap'])
    # without metadata.yaml: the *.mcap files, in natural order (_2 before _10)
    (bag_dir / 'metadata.yaml').unlink()
    os.rename(bag_dir / 'split_0.mcap', bag_dir / 'split_2.mcap')
    os.rename(bag_dir / 'split_1.mcap', bag_dir / 'split_10.mcap')
    with open_bag(bag_dir) as reader:
        check(reader, ['split_2.mcap', 'split_10.mcap'])


# -- truncated and bad files -----------------------------------------------------------------

KILL_CHILD = textwrap.dedent("""\
    import sys, time
    from std_msgs.msg import String
    from flexarm_ros.bag import BagWriter
    writer = BagWriter(sys.argv[1], chunk_size=4096)
    chunks = i = 0
    while True:
        writer.write_message('/text', String(data='message %06d ' % i + 'x' * (i % 90)),
                             1000 + 10 * i)
        i += 1
        if writer.chunk_count != chunks:
            chunks = writer.chunk_count
            print('flushed', chunks, i, flush=True)
            if chunks == int(sys.argv[2]):
                for j in range(i, i + 3):  # in the open chunk: lost on SIGKILL
                    writer.write_message('/text', String(data='lost'), 1000 + 10 * j)
                print('waiting', flush=True)
                time.sleep(60)
    """)


def test_kill9_survival(tmp_path):
    path = tmp_path / 'killed.mcap'
    proc = subprocess.Popen([sys.executable, '-c', KILL_CHILD, str(path), '6'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    timer = threading.Timer(120, proc.kill)
    timer.start()
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line.split())
            if line.startswith('waiting'):
                break
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        timer.cancel()
        proc.stdout.close()
    assert lines and lines[-1] == ['waiting'], proc.stderr.read()
    proc.stderr.close()
    flushed = [(int(c), int(n)) for _, c, n in lines[:-1]]
    assert [c for c, _ in flushed] == [1, 2, 3, 4, 5, 6]
    n_flushed = flushed[-1][1]

    with pytest.raises(BagError, match='mcap recover') as excinfo:
        open_bag(path)
    assert str(path) in str(excinfo.value)
    with open_bag(path, allow_truncated=True) as reader:
        assert len(reader.warnings) == 1 and str(path) in reader.warnings[0]
        assert reader.message_count == n_flushed
        assert reader.topics['/text'].message_count == n_flushed
        got = list(reader.messages())
        assert [m.log_time_ns for m in got] == [1000 + 10 * i for i in range(n_flushed)]
        assert [reader.decode(m).data for m in got] == [
            'message %06d ' % i + 'x' * (i % 90) for i in range(n_flushed)]


def test_cut_files_read_up_to_the_last_complete_chunk(tmp_path):
    items = _sample_messages()
    path = tmp_path / 'full.mcap'
    _write_samples(path, items, chunk_size=2048)
    chunks = _chunk_message_counts(path)
    assert len(chunks) >= 4
    data = path.read_bytes()
    order = sorted(range(len(items)), key=lambda i: items[i][2])
    for k in (1, 3):
        chunk_end = chunks[k][0]
        for cut in (chunk_end - 100, chunk_end + 5):
            cut_path = tmp_path / f'cut_{cut}.mcap'
            cut_path.write_bytes(data[:cut])
            with pytest.raises(BagError, match='mcap recover'):
                open_bag(cut_path)
            complete = sum(n for end, n in chunks if end <= cut)
            with open_bag(cut_path, allow_truncated=True) as reader:
                got = list(reader.messages())
                assert len(got) == complete == reader.message_count
                expected = [items[i] for i in order[:complete]]
                assert [(m.topic, m.log_time_ns) for m in got] == [
                    (e[0], e[2]) for e in expected]
                assert [reader.decode(m) for m in got] == [e[1] for e in expected]


def test_cut_file_with_unordered_log_times_is_read_in_order(tmp_path):
    path = tmp_path / 'unordered.mcap'
    times = [10_000 - 7 * i if i % 2 else 5_000 + 3 * i for i in range(300)]
    with BagWriter(path, chunk_size=1024, compression='none') as writer:
        writer.add_topic('/u', 'std_msgs/msg/Float64')
        for i, t in enumerate(times):
            writer.write('/u', serialize_message(Float64(data=float(i))), t)
    chunks = _chunk_message_counts(path)
    cut = chunks[2][0] + 3
    cut_path = tmp_path / 'unordered_cut.mcap'
    cut_path.write_bytes(path.read_bytes()[:cut])
    complete = sum(n for end, n in chunks if end <= cut)
    with open_bag(cut_path, allow_truncated=True) as reader:
        got = [(m.log_time_ns, reader.decode(m).data) for m in reader.messages()]
    assert got == sorted((t, float(i)) for i, t in enumerate(times[:complete]))
    with open_bag(path) as reader:
        assert [m.log_time_ns for m in reader.messages()] == sorted(times)


def test_corrupt_chunk_in_a_complete_file_raises_on_reading(tmp_path):
    path = tmp_path / 'corrupt.mcap'
    _write_samples(path, _sample_messages(), chunk_size=2048, compression='none')
    end, _ = _chunk_message_counts(path)[1]
    data = bytearray(path.read_bytes())
    data[end - 40:end - 20] = bytes(20)  # inside the records of chunk 1: CRC mismatch
    path.write_bytes(bytes(data))
    with open_bag(path) as reader:
        with pytest.raises(BagError, match='mcap recover') as excinfo:
            list(reader.messages())
    assert 'corrupt' in str(excinfo.value)


def test_bad_files_raise_clear_errors(tmp_path):
    good = tmp_path / 'good.mcap'
    _write_samples(good, _sample_messages()[:5])
    random_file = tmp_path / 'random.mcap'
    random_file.write_bytes(random.Random(3).randbytes(5000))
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    header_cut = tmp_path / 'header_cut.mcap'
    header_cut.write_bytes(good.read_bytes()[:14])
    magic_cut = tmp_path / 'magic_cut.mcap'
    magic_cut.write_bytes(good.read_bytes()[:5])
    no_mcap_dir = tmp_path / 'no_mcap'
    no_mcap_dir.mkdir()
    (no_mcap_dir / 'notes.txt').write_text('hello')
    empty_dir = tmp_path / 'empty_dir'
    empty_dir.mkdir()
    sqlite_dir = tmp_path / 'sqlite'
    sqlite_dir.mkdir()
    (sqlite_dir / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n'
        '  relative_file_paths: [a.db3]\n')
    missing_dir = tmp_path / 'missing_file'
    missing_dir.mkdir()
    (missing_dir / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information:\n  storage_identifier: mcap\n'
        '  relative_file_paths: [gone_0.mcap]\n')
    cases = [
        (random_file, 'not an MCAP file'),
        (empty, 'empty file'),
        (header_cut, 'header'),
        (magic_cut, 'magic'),
        (no_mcap_dir, 'no .mcap files'),
        (empty_dir, 'is empty'),
        (sqlite_dir, 'only MCAP is supported'),
        (missing_dir, 'gone_0.mcap'),
        (tmp_path / 'nothing_here.mcap', 'does not exist'),
    ]
    for path, match in cases:
        for allow in (False, True):
            with pytest.raises(BagError, match=match) as excinfo:
                open_bag(path, allow_truncated=allow)
            assert str(path) in str(excinfo.value)


# -- writer construction and use -------------------------------------------------------------

def test_writer_rejects_bad_paths_and_options(tmp_path, monkeypatch):
    missing = tmp_path / 'no_such_dir' / 'x.mcap'
    with pytest.raises(BagError, match='does not exist'):
        BagWriter(missing)
    assert not missing.parent.exists()
    a_file = tmp_path / 'plain_file'
    a_file.write_text('keep me')
    with pytest.raises(BagError, match='not a directory'):
        BagWriter(a_file / 'x.mcap')
    with pytest.raises(BagError, match='is a directory'):
        BagWriter(tmp_path)
    with pytest.raises(BagError, match='the file exists'):
        BagWriter(a_file)
    assert a_file.read_text() == 'keep me'
    target = tmp_path / 'new.mcap'
    with pytest.raises(BagError, match='unknown compression'):
        BagWriter(target, compression='gzip')
    with pytest.raises(BagError, match='chunk_size'):
        BagWriter(target, chunk_size=0)
    monkeypatch.setattr(shutil, 'disk_usage', lambda _: shutil._ntuple_diskusage(
        10 * DEFAULT_CHUNK_SIZE, 10 * DEFAULT_CHUNK_SIZE - 1000, 1000))
    with pytest.raises(BagError, match='free'):
        BagWriter(target)
    monkeypatch.undo()
    assert not target.exists()
    with BagWriter(a_file, overwrite=True) as writer:
        writer.write_message('/x', Float64(data=2.0), 1)
    with open_bag(a_file) as reader:
        assert reader.message_count == 1


@pytest.mark.skipif(os.geteuid() == 0, reason='root may write into read-only directories')
def test_writer_rejects_read_only_directory(tmp_path):
    locked = tmp_path / 'locked'
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(BagError, match='not writable'):
            BagWriter(locked / 'x.mcap')
        assert os.listdir(locked) == []
    finally:
        locked.chmod(0o700)


def test_writer_topics_errors_and_close(tmp_path):
    path = tmp_path / 'api.mcap'
    writer = BagWriter(path)
    cid = writer.add_topic('/a', 'std_msgs/msg/Float64', [RELIABLE_10])
    assert writer.add_topic('/a', 'std_msgs/Float64') == cid
    with pytest.raises(BagError, match='already in'):
        writer.add_topic('/a', 'std_msgs/msg/String')
    with pytest.raises(BagError, match='already in'):
        writer.write_message('/a', String(data='x'), 1)
    with pytest.raises(BagError, match='no installed'):
        writer.add_topic('/b', 'no_such_msgs/msg/Thing')
    with pytest.raises(BagError, match='was not added'):
        writer.write('/unknown', b'', 1)
    with pytest.raises(BagError, match='integers'):
        writer.write('/a', serialize_message(Float64()), 1.5)
    with pytest.raises(BagError, match=r'\[0, 2\*\*64\)'):
        writer.write('/a', serialize_message(Float64()), -1)
    with pytest.raises(BagError, match='bytes'):
        writer.write('/a', 'text', 1)
    writer.write('/a', serialize_message(Float64(data=3.0)), np.int64(7), 6)
    info = writer.topics['/a']
    assert (info.type, info.message_count, info.serialization_format) == (
        'std_msgs/msg/Float64', 1, 'cdr')
    assert info.qos_profiles == [RELIABLE_10]
    writer.close()
    writer.close()
    assert writer.closed
    with pytest.raises(BagError, match='closed'):
        writer.write('/a', b'', 1)
    with open_bag(path) as reader:
        (message,) = reader.messages()
        assert (message.log_time_ns, message.publish_time_ns) == (7, 6)
        assert reader.decode(message) == Float64(data=3.0)


def test_context_manager_finishes_the_file_on_error(tmp_path):
    path = tmp_path / 'error.mcap'
    with pytest.raises(RuntimeError):
        with BagWriter(path) as writer:
            writer.write_message('/x', Float64(data=1.0), 1)
            raise RuntimeError('boom')
    with open_bag(path) as reader:
        assert reader.message_count == 1 and reader.warnings == []


def test_writer_from_background_threads(tmp_path):
    path = tmp_path / 'threads.mcap'
    writer = BagWriter(path, chunk_size=4096)
    per_thread = 500

    def work(index):
        for i in range(per_thread):
            writer.write_message(f'/t{index}', Float64(data=float(i)), 1 + 4 * i + index)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    writer.close()
    with open_bag(path) as reader:
        assert {t: i.message_count for t, i in reader.topics.items()} == {
            f'/t{k}': per_thread for k in range(4)}
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
        assert [g[1] for g in got] == list(range(1, 4 * per_thread + 1))
        odd = list(reader.messages(topics=['/t1', '/t3'], start_ns=101, end_ns=1500))
    with open(path, 'rb') as stream:  # the mcap library's own log-time ordered reading
        expected = [(c.topic, m.log_time, m.data)
                    for _, c, m in make_reader(stream).iter_messages(log_time_order=True)]
    assert got == expected
    assert [(m.topic, m.log_time_ns, m.data) for m in odd] == [
        e for e in expected if e[0] in ('/t1', '/t3') and 101 <= e[1] <= 1500]
