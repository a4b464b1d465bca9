"""
The ``recorder`` node: what it records, with which QoS, and how its files end.

In process (the ``ros`` harness): test publishers with the suite's QoS
(JointState best effort, String transient local published before the
recorder exists, Float64 reliable), the ``topics`` restriction and a publisher
that comes up late; the files are read back with ``open_bag`` and with
rosbags' ``AnyReader``. As a process (``python -m flexarm_ros.nodes.recorder``):
SIGINT and SIGTERM give a complete file, SIGKILL leaves the flushed chunks
readable with ``allow_truncated=True``, an unwritable path ends the node with a
clear message and exit status 1.
"""

import datetime
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
import types

from diagnostic_msgs.msg import DiagnosticArray
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from ros_helpers import wait_for
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from flexarm_ros.bag import BagError, open_bag
from flexarm_ros.nodes.common import (
    COMMAND_QOS, EVENTS_QOS, NODE_EXECUTORS, SENSOR_QOS, spin_until_shutdown)
from flexarm_ros.nodes.recorder import default_path, RecorderNode

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

#: A reliable publisher deep enough that a burst reaches a subscriber in another process.
DEEP_RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def _recorder(ros, namespace, path, **params):
    overrides = [Parameter('path', value=str(path))]
    overrides += [Parameter(key, value=value) for key, value in params.items()]
    return ros.add(RecorderNode(context=ros.context, namespace=namespace,
                                parameter_overrides=overrides))


def _joint(k):
    msg = JointState()
    msg.header.stamp.sec = k + 1
    msg.name = ['joint1']
    msg.position = [float(k)]
    return msg


def _subscribed(node, topic, name='recorder'):
    return any(info.node_name == name for info in node.get_subscriptions_info_by_topic(topic))


# ----------------------------------------------------------------------------
# In process.

def test_default_path_is_timestamped(tmp_path):
    when = datetime.datetime(2024, 5, 6, 7, 8, 9)
    assert default_path(str(tmp_path), when) == str(tmp_path / 'flexarm_20240506_070809.mcap')
    assert default_path(now=when) == os.path.abspath('flexarm_20240506_070809.mcap')


def test_records_every_message_with_the_publishers_qos(ros, cleanup, tmp_path):
    ns = '/rec_all'
    path = tmp_path / 'all.mcap'
    pub_node = ros.node('publishers', namespace=ns)
    events = pub_node.create_publisher(String, 'sim/events', EVENTS_QOS)
    for text in ('first', 'second'):  # before the recorder exists: transient local
        events.publish(String(data=text))
    joints = pub_node.create_publisher(JointState, 'joints', SENSOR_QOS)
    values = pub_node.create_publisher(Float64, 'value', COMMAND_QOS)
    rec = _recorder(ros, ns, path, discovery_period=0.1)
    assert rec.get_parameter('use_sim_time').value is False
    topics = {f'{ns}/sim/events', f'{ns}/joints', f'{ns}/value'}
    wait_for(lambda: topics <= set(rec.topics), 10.0, 'the recorder to subscribe')
    wait_for(lambda: joints.get_subscription_count() >= 1
             and values.get_subscription_count() >= 1, 10.0, 'the subscriptions to match')
    wait_for(lambda: rec.received_counts()[f'{ns}/sim/events'] == 2, 10.0, 'the old events')
    n = 40
    for k in range(n):
        joints.publish(_joint(k))
        values.publish(Float64(data=0.5 * k))
        wait_for(lambda: rec.received_counts()[f'{ns}/joints'] == k + 1
                 and rec.received_counts()[f'{ns}/value'] == k + 1, 5.0, f'message {k}')
    ros.remove(rec)
    assert rec.written == rec.received and rec.dropped == 0

    with open_bag(path) as bag:
        assert topics <= set(bag.topics)
        assert bag.topics[f'{ns}/joints'].type == 'sensor_msgs/msg/JointState'
        assert [bag.topics[t].message_count for t in sorted(topics)] == [n, 2, n]
        qos = {t: bag.topics[t].qos_profiles for t in topics}
        assert [(q.reliability, q.durability) for q in qos[f'{ns}/joints']] == [
            (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)]
        assert [(q.reliability, q.durability) for q in qos[f'{ns}/sim/events']] == [
            (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)]
        assert [(q.reliability, q.durability) for q in qos[f'{ns}/value']] == [
            (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)]
        assert bag.metadata('flexarm') == {'source': 'recorder', 'namespace': ns}
        msgs = list(bag.messages(topics=[f'{ns}/joints']))
        assert [bag.decode(m).position[0] for m in msgs] == [float(k) for k in range(n)]
        # publish_time: the header stamp; log_time: the (wall) clock of the recorder
        assert [m.publish_time_ns for m in msgs] == [(k + 1) * 10 ** 9 for k in range(n)]
        assert all(m.log_time_ns > 10 ** 18 for m in msgs)
        assert [bag.decode(m).data for m in bag.messages(topics=[f'{ns}/value'])] == [
            0.5 * k for k in range(n)]
        assert [bag.decode(m).data for m in bag.messages(topics=[f'{ns}/sim/events'])] == [
            'first', 'second']
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts[f'{ns}/joints'] == n and counts[f'{ns}/sim/events'] == 2
        conn = [c for c in reader.connections if c.topic == f'{ns}/value']
        got = [reader.deserialize(raw, c.msgtype).data
               for c, _, raw in reader.messages(connections=conn)]
        assert got == [0.5 * k for k in range(n)]


def test_topics_parameter_restricts_the_recording(ros, cleanup, tmp_path):
    ns = '/rec_some'
    path = tmp_path / 'some.mcap'
    pub_node = ros.node('publishers', namespace=ns)
    kept = pub_node.create_publisher(Float64, 'kept', COMMAND_QOS)
    other = pub_node.create_publisher(Float64, 'other', COMMAND_QOS)
    rec = _recorder(ros, ns, path, topics=['kept'], discovery_period=0.1)
    wait_for(lambda: f'{ns}/kept' in rec.topics and kept.get_subscription_count() >= 1,
             10.0, 'the recorder to subscribe')
    for k in range(5):
        kept.publish(Float64(data=float(k)))
        other.publish(Float64(data=-1.0))
    wait_for(lambda: rec.received_counts()[f'{ns}/kept'] == 5, 5.0, 'the messages')
    time.sleep(0.3)  # two more discovery rounds: still only the listed topic
    assert set(rec.topics) == {f'{ns}/kept'}
    ros.remove(rec)
    with open_bag(path) as bag:
        assert set(bag.topics) == {f'{ns}/kept'}  # not even /diagnostics
        assert [bag.decode(m).data for m in bag.messages()] == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_a_late_publisher_is_discovered(ros, cleanup, tmp_path):
    ns = '/rec_late'
    path = tmp_path / 'late.mcap'
    rec = _recorder(ros, ns, path, discovery_period=0.1)
    time.sleep(0.3)
    assert f'{ns}/late' not in rec.topics
    pub_node = ros.node('late_publisher', namespace=ns)
    late = pub_node.create_publisher(Float64, 'late', COMMAND_QOS)
    wait_for(lambda: late.get_subscription_count() >= 1, 10.0, 'the recorder to find it')
    for k in range(3):
        late.publish(Float64(data=float(k)))
    wait_for(lambda: rec.received_counts()[f'{ns}/late'] == 3, 5.0, 'the messages')
    # the status counts the topics not matched yet with every publisher (flexarm-run waits
    # for 0), and goes out at once when that count changes
    wait_for(lambda: rec.unmatched_topics() == [], 5.0, 'every subscription matched')
    assert rec.status_values()['unmatched'] == 0
    sent = []
    rec.publish_status = lambda level, message, values: sent.append(values)
    real = rec._records[f'{ns}/late'].subscription
    rec._records[f'{ns}/late'].subscription = types.SimpleNamespace(
        get_publisher_count=lambda: 0)  # its publisher not matched (as early in a start)
    assert rec.unmatched_topics() == [f'{ns}/late']
    rec.discovery_callback()
    assert sent and sent[-1]['unmatched'] == 1
    rec._records[f'{ns}/late'].subscription = real
    rec.discovery_callback()
    assert len(sent) == 2 and sent[-1]['unmatched'] == 0
    rec.discovery_callback()
    assert len(sent) == 2  # no change, no extra status
    del rec.publish_status
    ros.remove(rec)
    with open_bag(path) as bag:
        assert [bag.decode(m).data for m in bag.messages(topics=[f'{ns}/late'])] == [
            0.0, 1.0, 2.0]
        assert '/diagnostics' in bag.topics  # its own status, at least


def _clock(k):
    msg = Clock()
    msg.clock.sec = k + 1
    return msg


def _sim_graph(ros, ns, path, **params):
    """Return a sim-time recorder and publishers of /clock, a stamped JointState, a Float64."""
    pub_node = ros.node('sim_publishers', namespace=ns)
    pubs = {'/clock': pub_node.create_publisher(Clock, '/clock', DEEP_RELIABLE),
            f'{ns}/joints': pub_node.create_publisher(JointState, 'joints', SENSOR_QOS),
            f'{ns}/value': pub_node.create_publisher(Float64, 'value', DEEP_RELIABLE)}
    rec = _recorder(ros, ns, path, use_sim_time=True, discovery_period=0.1,
                    topics=list(pubs), **params)
    wait_for(lambda: set(pubs) <= set(rec.topics)
             and all(p.get_subscription_count() >= 1 for p in pubs.values()), 10.0,
             'the recorder to subscribe')
    return rec, pubs


def _publish_steps(pubs, ns, n, first=0):
    for k in range(first, first + n):
        pubs['/clock'].publish(_clock(k))
        joint = _joint(k)
        joint.header.stamp.nanosec = 500_000_000  # its own stamp: k + 1.5 s
        pubs[f'{ns}/joints'].publish(joint)
        pubs[f'{ns}/value'].publish(Float64(data=float(k)))


def test_batches_keep_receive_order_and_stamp_with_the_latest_clock(ros, cleanup, tmp_path):
    ns = '/rec_sim'
    path = tmp_path / 'sim.mcap'
    rec, pubs = _sim_graph(ros, ns, path, drain_period=0.005)
    assert rec.get_clock().ros_time_is_active
    # rclpy's TimeSource /clock subscription is the node's, but no executor dispatches it
    assert sum(s.topic_name == '/clock' for s in Node.subscriptions.fget(rec)) == 2
    assert not any(s.topic_name == '/clock' for s in rec.subscriptions)
    n = 400
    # two bursts, the second once the drain thread has batched the first (received_counts
    # counts what it took): at least one batch each, however late it runs (within a burst
    # it usually takes several)
    _publish_steps(pubs, ns, n // 2)
    wait_for(lambda: set(rec.received_counts().values()) == {n // 2}, 10.0, 'the first half')
    _publish_steps(pubs, ns, n // 2, first=n // 2)
    wait_for(lambda: set(rec.received_counts().values()) == {n}, 10.0, 'the messages')
    assert rec.batches > 1
    assert rec.dispatched == 0  # the harness' executor dispatched none of them
    assert not any(isinstance(s.callback, type(rec._records['/clock'].subscription.callback))
                   for s in rec.subscriptions)
    # the node clock follows the drained /clock
    wait_for(lambda: rec.get_clock().now().nanoseconds == n * 10 ** 9, 5.0, 'the node clock')
    ros.remove(rec)
    assert rec.written == 3 * n and rec.dropped == 0
    with open_bag(path) as bag:
        msgs = list(bag.messages(topics=list(pubs)))
    # log time: /clock its own; the others the /clock received before them
    assert [(m.topic, m.log_time_ns) for m in msgs] == [
        (topic, (k + 1) * 10 ** 9) for k in range(n) for topic in pubs]
    assert [m.publish_time_ns for m in msgs if m.topic == f'{ns}/joints'] == [
        (k + 1) * 10 ** 9 + 500_000_000 for k in range(n)]
    values = [m for m in msgs if m.topic == f'{ns}/value']
    assert [bag.decode(m).data for m in values] == [float(k) for k in range(n)]
    assert [m.publish_time_ns for m in values] == [m.log_time_ns for m in values]


def test_before_the_first_clock_the_stamp_is_the_log_time(ros, cleanup, tmp_path):
    ns = '/rec_noclock'
    path = tmp_path / 'noclock.mcap'
    pub_node = ros.node('noclock_publishers', namespace=ns)
    joints = pub_node.create_publisher(JointState, 'joints', SENSOR_QOS)
    values = pub_node.create_publisher(Float64, 'value', DEEP_RELIABLE)
    rec = _recorder(ros, ns, path, use_sim_time=True, discovery_period=0.1,
                    topics=['joints', 'value'])
    wait_for(lambda: joints.get_subscription_count() >= 1
             and values.get_subscription_count() >= 1, 10.0, 'the recorder to subscribe')
    assert rec._clock_tracker is not None  # /clock not recorded: drained for the time only
    for k in range(3):
        joints.publish(_joint(k))
        values.publish(Float64(data=float(k)))
    wait_for(lambda: set(rec.received_counts().values()) == {3}, 10.0, 'the messages')
    ros.remove(rec)
    with open_bag(path) as bag:
        assert set(bag.topics) == {f'{ns}/joints', f'{ns}/value'}
        assert [m.log_time_ns for m in bag.messages(topics=[f'{ns}/joints'])] == [
            (k + 1) * 10 ** 9 for k in range(3)]
        assert [m.log_time_ns for m in bag.messages(topics=[f'{ns}/value'])] == [0, 0, 0]


@pytest.mark.skipif('events' not in NODE_EXECUTORS, reason='rclpy without the EventsExecutor')
def test_the_events_executor_does_not_dispatch_the_data_subscriptions(ros, cleanup, tmp_path):
    ns = '/rec_events'
    path = tmp_path / 'events.mcap'
    pub_node = ros.node('events_publisher', namespace=ns)
    values = pub_node.create_publisher(Float64, 'value', DEEP_RELIABLE)
    rec = RecorderNode(context=ros.context, namespace=ns, parameter_overrides=[
        Parameter('path', value=str(path)), Parameter('discovery_period', value=0.1),
        Parameter('use_sim_time', value=True)])
    executor = NODE_EXECUTORS['events'](context=ros.context)
    executor.add_node(rec)
    stop = threading.Event()
    spin = threading.Thread(target=spin_until_shutdown, args=(executor, ros.context, stop),
                            kwargs={'period': 0.05}, daemon=True)
    spin.start()
    try:
        wait_for(lambda: f'{ns}/value' in rec.topics and values.get_subscription_count() >= 1,
                 10.0, 'the recorder to subscribe')
        assert _subscribed(pub_node, f'{ns}/value')  # the graph shows the recorder's
        n = 500
        for k in range(n):
            values.publish(Float64(data=float(k)))
        wait_for(lambda: rec.received_counts()[f'{ns}/value'] == n, 10.0, 'the messages')
        wait_for(lambda: rec.received_counts().get('/diagnostics', 0) >= 1, 5.0,
                 'its own status (a timer of the executor)')
        assert rec.dispatched == 0
    finally:
        stop.set()
        spin.join(5.0)
        executor.shutdown(timeout_sec=5.0)
        rec.destroy_node()
    with open_bag(path) as bag:
        assert [bag.decode(m).data for m in bag.messages(topics=[f'{ns}/value'])] == [
            float(k) for k in range(n)]


def test_a_dispatched_message_is_recorded_all_the_same(ros, cleanup, tmp_path):
    ns = '/rec_stray'
    path = tmp_path / 'stray.mcap'
    pub_node = ros.node('stray_publisher', namespace=ns)
    values = pub_node.create_publisher(Float64, 'value', DEEP_RELIABLE)
    rec = _recorder(ros, ns, path, discovery_period=0.1, topics=['value'])
    wait_for(lambda: values.get_subscription_count() >= 1, 10.0, 'the recorder to subscribe')
    values.publish(Float64(data=1.0))
    wait_for(lambda: rec.received == 1, 5.0, 'the message')
    # as if an executor dispatched the subscription: the message joins the next batch
    rec._records[f'{ns}/value'].subscription.callback(serialize_message(Float64(data=2.0)))
    wait_for(lambda: rec.received == 2, 5.0, 'the dispatched message')
    assert rec.dispatched == 1
    values.publish(Float64(data=3.0))
    wait_for(lambda: rec.received == 3, 5.0, 'the next message')
    ros.remove(rec)
    with open_bag(path) as bag:
        assert [bag.decode(m).data for m in bag.messages()] == [1.0, 2.0, 3.0]


@pytest.mark.parametrize('params, match', [
    ({'compression': 'bz2'}, 'compression'),
    ({'chunk_size': 10}, 'chunk_size'),
    ({'scenario': 'a: [b'}, 'scenario: not valid YAML'),
    ({'topics': ['bad name!']}, 'not a valid topic name'),
])
def test_bad_parameters_are_refused(ros, tmp_path, params, match):
    with pytest.raises((ValueError, ParameterException), match=match):
        RecorderNode(context=ros.context, namespace='rec_bad', parameter_overrides=[
            Parameter('path', value=str(tmp_path / 'x.mcap'))] + [
            Parameter(k, value=v) for k, v in params.items()])
    assert not (tmp_path / 'x.mcap').exists()


def test_an_existing_file_needs_overwrite(ros, tmp_path):
    path = tmp_path / 'old.mcap'
    path.write_bytes(b'precious')
    with pytest.raises(ValueError, match='cannot record: .*exists'):
        RecorderNode(context=ros.context, namespace='rec_old',
                     parameter_overrides=[Parameter('path', value=str(path))])
    assert path.read_bytes() == b'precious'


# ----------------------------------------------------------------------------
# As a process.

class _Process:
    """A recorder process in namespace ``ns`` and a harness node watching its status."""

    def __init__(self, ros, ns, path, *params):
        cmd = [sys.executable, '-m', 'flexarm_ros.nodes.recorder', '--ros-args',
               '-r', f'__ns:={ns}', '-p', f'path:={path}']
        for param in params:
            cmd += ['-p', param]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.status_name = f'{ns}/recorder: recorder'
        self.status = {}
        self.node = ros.node(f'watch_{ns.strip("/")}', namespace=ns)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._diagnostics,
                                      COMMAND_QOS)

    def _diagnostics(self, msg):
        for status in msg.status:
            if status.name == self.status_name:
                self.status = {kv.key: kv.value for kv in status.values}

    def written(self):
        return int(self.status.get('written', -1))

    def finish(self, sig, timeout=30.0):
        self.proc.send_signal(sig)
        out, _ = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, out

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def _publish_values(ros, process, ns, n, qos=DEEP_RELIABLE, msg=None):
    pub_node = ros.node(f'pub_{ns.strip("/")}', namespace=ns)
    topic, msg_type = ('value', Float64) if msg is None else ('joints', JointState)
    pub = pub_node.create_publisher(msg_type, topic, qos)
    wait_for(lambda: process.proc.poll() is None and pub.get_subscription_count() >= 1,
             60.0, 'the recorder process to subscribe')
    for k in range(n):
        pub.publish(Float64(data=float(k)) if msg is None else msg(k))
    return f'{ns}/{topic}'


@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_closes_the_file_completely(ros, cleanup, tmp_path, sig):
    ns = f'/rec_{sig.name.lower()}'
    path = tmp_path / 'signal.mcap'
    process = _Process(ros, ns, path, 'discovery_period:=0.1', 'topics:=[value]')
    try:
        n = 200
        topic = _publish_values(ros, process, ns, n)
        wait_for(lambda: process.written() >= n, 30.0, 'the recorder status')
        code, out = process.finish(sig)
    finally:
        process.close()
    assert code == 0, out
    assert 'Traceback' not in out
    assert f'recorded {n} messages on 1 topics to {path}' in out
    with open_bag(path) as bag:  # complete: summary and footer
        assert bag.warnings == []
        assert bag.topics[topic].message_count == n
        assert [bag.decode(m).data for m in bag.messages(topics=[topic])] == [
            float(k) for k in range(n)]
        assert bag.metadata('flexarm')['namespace'] == ns


@pytest.mark.slow
def test_sigkill_leaves_the_flushed_messages_readable(ros, cleanup, tmp_path):
    ns = '/rec_kill'
    path = tmp_path / 'killed.mcap'
    process = _Process(ros, ns, path, 'discovery_period:=0.1', 'chunk_size:=1024',
                       'compression:=none', 'topics:=[joints]')
    try:
        n = 300
        topic = _publish_values(ros, process, ns, n, msg=_joint)
        wait_for(lambda: process.written() >= n, 30.0, 'the recorder status')
        code, _ = process.finish(signal.SIGKILL)
    finally:
        process.close()
    assert code == -signal.SIGKILL
    with pytest.raises(BagError):
        open_bag(path)
    with open_bag(path, allow_truncated=True) as bag:
        assert bag.warnings
        got = [bag.decode(m).position[0] for m in bag.messages(topics=[topic])]
    # every chunk but the last one in progress: a prefix of the stream, in order
    assert n - 50 <= len(got) <= n
    assert got == [float(k) for k in range(len(got))]


@pytest.mark.slow
def test_a_recorder_process_records_every_message_of_every_topic_in_order(ros, cleanup,
                                                                          tmp_path):
    ns = '/rec_proc_all'
    path = tmp_path / 'all.mcap'
    process = _Process(ros, ns, path, 'discovery_period:=0.1', 'use_sim_time:=true',
                       'topics:=[/clock, joints, value]')
    try:
        pub_node = ros.node('proc_publishers', namespace=ns)
        pubs = {'/clock': pub_node.create_publisher(Clock, '/clock', DEEP_RELIABLE),
                f'{ns}/joints': pub_node.create_publisher(JointState, 'joints', DEEP_RELIABLE),
                f'{ns}/value': pub_node.create_publisher(Float64, 'value', DEEP_RELIABLE)}
        wait_for(lambda: process.proc.poll() is None
                 and all(p.get_subscription_count() >= 1 for p in pubs.values())
                 and all(_subscribed(pub_node, t) for t in pubs), 60.0,
                 'the recorder process to subscribe')
        n = 1000
        for k in range(n):
            _publish_steps(pubs, ns, 1, first=k)
            if k % 100 == 99:
                time.sleep(0.02)
        wait_for(lambda: process.written() >= 3 * n, 30.0, 'the recorder status')
        code, out = process.finish(signal.SIGINT)
    finally:
        process.close()
    assert code == 0, out
    with open_bag(path) as bag:
        assert bag.warnings == []
        assert [bag.topics[t].message_count for t in pubs] == [n, n, n]
        msgs = list(bag.messages())
        assert [(m.topic, m.log_time_ns) for m in msgs] == [
            (topic, (k + 1) * 10 ** 9) for k in range(n) for topic in pubs]
        assert [bag.decode(m).data for m in msgs if m.topic == f'{ns}/value'] == [
            float(k) for k in range(n)]


def test_drain_period_is_a_checked_parameter(ros, cleanup, tmp_path):
    rec = _recorder(ros, '/rec_period', tmp_path / 'period.mcap', drain_period=0.02)
    assert rec.param_values['drain_period'] == 0.02
    descriptor = rec.describe_parameter('drain_period')
    assert descriptor.floating_point_range[0].from_value == 0.0005
    assert not rec.set_parameters([Parameter('drain_period', value=0.0)])[0].successful
    assert rec.set_parameters([Parameter('drain_period', value=0.05)])[0].successful
    assert rec.param_values['drain_period'] == 0.05
    batches = rec.batches
    wait_for(lambda: rec.batches > batches, 5.0, 'a batch at the new period')
    # declared from the schema like the other nodes' parameters: topics is a string
    # array, unset by default (record everything), read-only
    topics = rec.describe_parameter('topics')
    assert topics.type == ParameterType.PARAMETER_STRING_ARRAY and topics.read_only
    with pytest.raises(ParameterUninitializedException):  # declared, not set
        rec.get_parameter('topics')
    assert rec.param_values['topics'] == () and rec.requested == []
    assert rec.describe_parameter('chunk_size').description.endswith('[bytes]')


def test_an_unwritable_path_ends_the_node_with_a_clear_message(tmp_path):
    path = tmp_path / 'no_such_dir' / 'x.mcap'
    proc = subprocess.run([sys.executable, '-m', 'flexarm_ros.nodes.recorder', '--ros-args',
                           '-p', f'path:={path}'], capture_output=True, text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1
    assert 'cannot record' in out and 'does not exist' in out and str(path.parent) in out
    assert 'Traceback' not in out
    assert not path.parent.exists()
