"""
Tests of ``flexarm-replay`` and :mod:`flexarm_ros.replay`.

Bags written with :class:`~flexarm_ros.bag.BagWriter` and with rosbags' own
rosbag2 writer are replayed by the command line (a separate process, as a
user runs it) into test subscribers of the ``ros`` harness: byte equality
and order on a reliable topic, the sim-time clock of a ``use_sim_time``
subscriber against the recorded log times, ``--rate 0``, ``--start``,
``--topics``, ``--namespace``, unknown types, corrupt files and Ctrl-C. The
re-diagnosis test replays the sensors, commands and reference of an offline
run into fresh observer and monitor nodes and checks that they reproduce the
recorded estimates and flags.
"""

import itertools
import os
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from ros_helpers import Recorder, wait_for
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String, UInt8
from std_srvs.srv import Trigger
import yaml

from flexarm_ros.bag import BagWriter, open_bag
from flexarm_ros.bag.offline import write_sim_bag
from flexarm_ros.contract.codec import encode_clock as clock_bytes
from flexarm_ros.contract.diagnostics import isolation_result
from flexarm_ros.contract.topics import ISOLATION_QOS
from flexarm_ros.core.isolation import RESULT_FIELDS
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation
from flexarm_ros.nodes.common import (
    COMMAND_QOS, EVENTS_QOS, joint_state, JOINTS, ns_from_stamp, scenario_parameters,
    SENSOR_QOS, stamp_from_ns)
from flexarm_ros.replay import (
    fallback_qos, format_result, lateness_summary, MIN_RELIABLE_DEPTH,
    parse_namespace, publisher_qos, recorded_namespace, remap_topic, REPLAY_CLOCK_QOS, Replayer,
    ReplayError, resolve_topics)

NS = '/flexarm'
T0 = 1_500_000_000  # first log time of the test bags [ns]: not 0, to see absolute clocks
CMD = f'{NS}/torque_command'
ENC = f'{NS}/encoders'
FLAG = f'{NS}/monitor/flag'
EVENTS = f'{NS}/sim/events'
#: Test subscriptions that hold a whole test bag.
DEEP_RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                           reliability=ReliabilityPolicy.RELIABLE)
DEEP_BEST_EFFORT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                              reliability=ReliabilityPolicy.BEST_EFFORT)
#: The re-diagnosis run: the shortened fault of test_graph_lockstep (flag 1 -> 2 -> 3),
#: with both detectors (the residual one and its isolation publish too).
FAULT = ['duration=2.0', 'events[0].start=1.0', 'monitor.dwell=0.2', 'monitor.detector=both',
         'monitor.residual_activation=0.2']
#: What the re-diagnosis replays (relative to the recorded namespace).
INPUTS = ['encoders', 'tip_deflection/stamped', 'torque_command', 'reference']


# ----------------------------------------------------------------------------
# Bags and processes.

class Arm:
    """
    Topic names of one test's arm, in a namespace of its own.

    A subscription of an earlier test that discovery still lists cannot then
    stand in for this test's.
    """

    def __init__(self, ns):
        self.ns = ns
        self.cmd = f'{ns}/torque_command'
        self.enc = f'{ns}/encoders'
        self.flag = f'{ns}/monitor/flag'
        self.events = f'{ns}/sim/events'


_arms = itertools.count()


@pytest.fixture
def arm():
    """Give each test a fresh namespace (``/replay_test_<pid>_<n>``) for its bag."""
    return Arm(f'/replay_test_{os.getpid()}_{next(_arms)}')


def write_bag(path, arm, n=200, period_ns=5_000_000, clock=True, flags=True, events=False):
    """
    Write a small bag of the arm's topics, each message stamped with its log time.

    ``torque_command`` (reliable) and ``encoders`` (best effort) at every
    step, ``monitor/flag`` every 10th step, ``/clock`` at every step when
    ``clock``; returns ``{topic: [(log_time_ns, bytes), ...]}``.
    """
    written = {}
    with BagWriter(os.fspath(path), overwrite=True) as writer:
        writer.add_metadata('flexarm', {'namespace': arm.ns, 'source': 'test'})
        writer.add_topic(arm.cmd, 'sensor_msgs/msg/JointState', [COMMAND_QOS])
        writer.add_topic(arm.enc, 'sensor_msgs/msg/JointState', [SENSOR_QOS])
        if clock:  # without its QoS: the replay falls back to the contract's
            writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        if flags:
            writer.add_topic(arm.flag, 'std_msgs/msg/UInt8', [COMMAND_QOS])
        if events:
            writer.add_topic(arm.events, 'std_msgs/msg/String', [EVENTS_QOS])

        def put(topic, msg, t):
            data = serialize_message(msg)
            writer.write(topic, data, t)
            written.setdefault(topic, []).append((t, data))
        if events:
            put(arm.events, String(data='{"type": "collision"}'), T0)
        for k in range(n):
            t = T0 + k * period_ns
            stamp = stamp_from_ns(t)
            if clock:
                put('/clock', Clock(clock=stamp), t)
            put(arm.enc, joint_state(stamp, JOINTS, [1e-3 * k, -2e-3 * k]), t)
            put(arm.cmd, joint_state(stamp, JOINTS, effort=[0.1 * k, -0.05 * k]), t)
            if flags and k % 10 == 0:
                put(arm.flag, UInt8(data=1 + (k // 10) % 3), t)
    return written


def write_rosbags_dir(path, arm, n=100, period_ns=10_000_000, unknown=False):
    """Write a rosbag2 directory with rosbags' Writer (MCAP plugin); return the messages."""
    from rosbags.interfaces import (
        Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime)
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    zero = QosTime(0, 0)
    reliable = Qos(QosHistory.KEEP_LAST, 1000, QosReliability.RELIABLE, QosDurability.VOLATILE,
                   zero, zero, QosLiveliness.AUTOMATIC, zero, False)
    written = {}
    with Writer(os.fspath(path), version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        cmd = writer.add_connection(arm.cmd, 'sensor_msgs/msg/JointState', typestore=store,
                                    offered_qos_profiles=[reliable])
        fake = fake2 = None
        if unknown:
            # a type that is not installed: its definition comes with the bag
            fake = writer.add_connection(f'{arm.ns}/mystery', 'acme_msgs/msg/Mystery',
                                         msgdef='int32 value\n', rihs01='RIHS01_' + '0' * 64,
                                         offered_qos_profiles=[reliable])
            fake2 = writer.add_connection(f'{arm.ns}/mystery2', 'acme_msgs/msg/Mystery',
                                          msgdef='int32 value\n', rihs01='RIHS01_' + '0' * 64,
                                          offered_qos_profiles=[reliable])
        for k in range(n):
            t = T0 + k * period_ns
            data = serialize_message(joint_state(stamp_from_ns(t), JOINTS, effort=[k, 2.0 * k]))
            writer.write(cmd, t, data)
            written.setdefault(arm.cmd, []).append((t, data))
            if fake is not None:
                writer.write(fake, t, b'\x00\x01\x00\x00' + k.to_bytes(4, 'little'))
                writer.write(fake2, t, b'\x00\x01\x00\x00' + k.to_bytes(4, 'little'))
    return written


def replay_args(bag, *args):
    """Return the command line of ``flexarm-replay`` (run as ``python -m``)."""
    return [sys.executable, '-m', 'flexarm_ros.cli.replay', os.fspath(bag), *args]


def replay(bag, *args, timeout=120):
    """Run ``flexarm-replay`` to its end; returns the completed process."""
    return subprocess.run(replay_args(bag, *args), capture_output=True, text=True,
                          timeout=timeout)


class PausedReplay:
    """
    ``flexarm-replay --start-paused``, resumable once ``node`` has discovered its publishers.

    The replayer's ``--wait-for-subscribers`` sees its publishers' side of the
    matching only; a subscriber that has not yet discovered a publisher drops
    what it sends. Resumed once this process has discovered the replayer's
    publishers of ``topics`` (published names, ``/clock`` included), the test
    receives everything.
    """

    def __init__(self, ros, node, bag, *args, topics):
        self.ros = ros
        self.node = node
        self.name = f'replay_{os.getpid()}_{next(_arms)}'
        self.proc = subprocess.Popen(
            replay_args(bag, '--start-paused', '--node-name', self.name, '--delay', '0', *args),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            wait_for(lambda: self.proc.poll() is not None
                     or all(self.publishers(t) for t in topics), 60.0,
                     f'the publishers of {self.name}')
        except BaseException:
            self.kill()
            raise

    def publishers(self, topic):
        """Return the endpoint infos of this replay's publishers of ``topic``."""
        return [i for i in self.node.get_publishers_info_by_topic(topic)
                if i.node_name == self.name]

    def resume(self, timeout=30.0):
        """
        Call the replayer's ``~/resume`` service (unless it has exited already).

        A request sent before the server has discovered the client is dropped
        (the client's readiness is its own side of the matching): the call is
        repeated every second until answered, or the replayer has exited or
        removed the service (it resumed).
        """
        if self.proc.poll() is not None:
            return
        client = self.node.create_client(Trigger, f'/{self.name}/resume')
        try:
            wait_for(client.service_is_ready, timeout, f'/{self.name}/resume')
            deadline = time.monotonic() + timeout
            while True:
                future = client.call_async(Trigger.Request())
                try:
                    wait_for(lambda: future.done() or self.proc.poll() is not None, 1.0)
                except AssertionError:
                    client.remove_pending_request(future)
                    if not client.service_is_ready():
                        return  # resumed (the service is gone), the answer was lost
                    assert time.monotonic() < deadline, f'/{self.name}/resume: no answer'
                    continue
                self.ros.check()
                assert not future.done() or future.result().success
                return
        finally:
            self.node.destroy_client(client)

    def finish(self, timeout=120):
        """Wait for the end; returns the completed process."""
        out, err = self.proc.communicate(timeout=timeout)
        return subprocess.CompletedProcess(self.proc.args, self.proc.returncode, out, err)

    def kill(self):
        """Kill the replay if it still runs."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def paused_replay(ros, node, bag, *args, topics, timeout=120):
    """Run a :class:`PausedReplay` to its end; returns the completed process."""
    replay = PausedReplay(ros, node, bag, *args, topics=topics)
    try:
        replay.resume()
        return replay.finish(timeout)
    finally:
        replay.kill()


class RawRecorder(Node):
    """Records the raw (CDR) messages of some topics and the node's clock at each."""

    def __init__(self, context, topics, sim_time=False, name='raw_recorder'):
        overrides = [Parameter('use_sim_time', value=True)] if sim_time else []
        super().__init__(name, context=context, parameter_overrides=overrides)
        self.received = {topic: [] for topic in topics}
        self.subs = {}
        for topic, (msg_type, qos) in topics.items():
            self.subs[topic] = self.create_subscription(msg_type, topic, self._callback(topic),
                                                        qos, raw=True)

    def _callback(self, topic):
        def callback(data):
            self.received[topic].append((self.get_clock().now().nanoseconds, bytes(data)))
        return callback

    def data(self, topic):
        """Return the bytes received on ``topic``, in order."""
        return [d for _, d in list(self.received[topic])]


def clock_values(rec):
    """Return the ``/clock`` values [ns] a RawRecorder received."""
    return [ns_from_stamp(deserialize(d, Clock).clock) for d in rec.data('/clock')]


def deserialize(data, cls):
    from rclpy.serialization import deserialize_message
    return deserialize_message(data, cls)


# ----------------------------------------------------------------------------
# Pure helpers.

@pytest.mark.parametrize('ns', [0, 1, 999_999_999, 1_000_000_000, 1_500_000_001,
                                2 ** 31 * 1_000_000_000 - 1])
def test_clock_bytes_are_rclpy_cdr(ns):
    msg = Clock(clock=stamp_from_ns(ns))
    assert clock_bytes(ns) == serialize_message(msg)


def test_namespaces_and_remapping():
    assert parse_namespace('arm2') == (None, '/arm2')
    assert parse_namespace('/flexarm:=/a/b/') == ('/flexarm', '/a/b')
    for bad in ('', '/', '2arm', 'a-b', 'x:=', 'a//b'):
        with pytest.raises(ReplayError, match='namespace'):
            parse_namespace(bad)
    assert remap_topic('/flexarm/encoders', '/flexarm', '/arm2') == '/arm2/encoders'
    assert remap_topic('/flexarm/tip_deflection/stamped', '/flexarm', '/a/b') == \
        '/a/b/tip_deflection/stamped'
    assert remap_topic('/flexarmx/encoders', '/flexarm', '/arm2') == '/flexarmx/encoders'
    assert remap_topic('/clock', '/flexarm', '/arm2') == '/clock'
    assert remap_topic('/diagnostics', '/flexarm', '/arm2') == '/diagnostics'
    topics = [CMD, ENC, '/clock', '/diagnostics']
    assert recorded_namespace(topics) == NS
    assert recorded_namespace(topics, {'namespace': 'arm7'}) == '/arm7'
    assert recorded_namespace(['/a/x', '/b/y']) is None
    assert recorded_namespace(['/top', '/a/x']) is None


def test_topic_selection():
    available = [CMD, ENC, f'{NS}/tip_deflection', f'{NS}/tip_deflection/stamped',
                 f'{NS}/monitor/stamped', '/clock']
    assert resolve_topics(['encoders', '/clock', 'tip_deflection/stamped', ENC],
                          available, NS) == [ENC, '/clock', f'{NS}/tip_deflection/stamped']
    assert resolve_topics(['clock', 'tip_deflection'], available, NS) == \
        ['/clock', f'{NS}/tip_deflection']
    # without a known namespace, a relative name matches the one topic ending with it
    assert resolve_topics(['torque_command'], available, None) == [CMD]
    with pytest.raises(ReplayError, match='ambiguous'):
        resolve_topics(['stamped'], available, None)
    with pytest.raises(ReplayError, match="no topic 'nothing'"):
        resolve_topics(['nothing'], available, NS)
    with pytest.raises(ReplayError, match='no topic'):
        resolve_topics(['/flexarm/nothing'], available, NS)


def test_publisher_qos_follows_the_recorded_offers():
    reliable = QoSProfile(depth=7, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    best = QoSProfile(depth=3, reliability=ReliabilityPolicy.BEST_EFFORT)
    qos = publisher_qos([reliable], CMD, NS)
    assert (qos.reliability, qos.durability, qos.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 7)
    # one best-effort publisher: best effort; one volatile: volatile; deepest history
    qos = publisher_qos([reliable, best], CMD, NS)
    assert (qos.reliability, qos.durability, qos.depth) == (
        ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE, 7)
    keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=0)
    assert publisher_qos([best, keep_all], CMD, NS).history == HistoryPolicy.KEEP_ALL
    # reliable and volatile: a deep writer history, the offered policies unchanged
    qos = publisher_qos([COMMAND_QOS], CMD, NS)
    assert qos.depth == MIN_RELIABLE_DEPTH > COMMAND_QOS.depth
    assert (qos.reliability, qos.durability, qos.history) == (
        COMMAND_QOS.reliability, COMMAND_QOS.durability, COMMAND_QOS.history)
    qos = publisher_qos([EVENTS_QOS], EVENTS, NS)  # transient local: the recorded depth
    assert (qos.reliability, qos.durability, qos.depth) == (
        EVENTS_QOS.reliability, EVENTS_QOS.durability, EVENTS_QOS.depth)
    # nothing recorded: the node graph's contract QoS
    assert publisher_qos([], ENC, NS) == SENSOR_QOS
    assert publisher_qos([], f'{NS}/tip_deflection/stamped', NS) == SENSOR_QOS
    assert publisher_qos([], CMD, NS).reliability == ReliabilityPolicy.RELIABLE
    assert fallback_qos(CMD, NS) == COMMAND_QOS
    assert fallback_qos(EVENTS, NS) == EVENTS_QOS
    assert fallback_qos('/arm9/sim/state') == SENSOR_QOS
    # the residual detector's: per sample as the monitor's, the decisions transient local
    assert fallback_qos(f'{NS}/monitor/disturbance', NS) == COMMAND_QOS
    assert fallback_qos(f'{NS}/monitor/residual_flag', NS) == COMMAND_QOS
    assert fallback_qos(f'{NS}/monitor/isolation', NS) == ISOLATION_QOS
    assert fallback_qos('/arm9/monitor/isolation') == ISOLATION_QOS
    qos = publisher_qos([], f'{NS}/monitor/isolation', NS)
    assert (qos.durability, qos.depth) == (DurabilityPolicy.TRANSIENT_LOCAL, 10)


def test_lateness_summary():
    assert lateness_summary([]) is None
    late = lateness_summary(np.arange(101) * 1e-4)
    assert late['p50'] == pytest.approx(5e-3) and late['max'] == pytest.approx(1e-2)
    assert late['p99'] == pytest.approx(9.9e-3)


# ----------------------------------------------------------------------------
# The Replayer in this process.

def test_replayer_checks_its_arguments(ros, tmp_path, arm):
    bag = tmp_path / 'b.mcap'
    write_bag(bag, arm, n=20)
    for kwargs, match in (({'rate': -1}, 'rate'), ({'start': float('nan')}, 'start'),
                          ({'start': 5.0}, 'past the end'), ({'topics': ['nope']}, 'nope'),
                          ({'namespace': '9x'}, 'namespace'),
                          ({'clock_period': 'x'}, 'clock_period')):
        with pytest.raises(ReplayError, match=match):
            Replayer(os.fspath(bag), context=ros.context, **kwargs)


def test_loop_replays_the_bag_again_from_the_start(ros, tmp_path, arm):
    bag = tmp_path / 'loop.mcap'
    written = write_bag(bag, arm, n=30, flags=False)
    per_pass = len(written[arm.cmd]) + len(written[arm.enc])
    published = []

    def on_message(topic, msg):
        published.append((topic, msg.log_time_ns))
    with Replayer(os.fspath(bag), context=ros.context, rate=0, loop=True) as rp:
        result = rp.run(stop=lambda: len(published) >= 3 * per_pass, on_message=on_message)
    assert result.interrupted and result.loops == 3
    assert result.counts == {arm.cmd: 90, arm.enc: 90}
    times = [t for topic, t in published if topic == arm.cmd]
    assert times == [t for t, _ in written[arm.cmd]] * 3  # the time jumps back at each pass
    # per pass: one clock per log time (the recorded /clock is not replayed twice) and
    # the 1 ms ticks in between (4 in each 5 ms gap), also at rate 0
    assert result.clock_messages == 3 * (30 + 29 * 4)
    assert result.bag_time == pytest.approx(3 * 29 * 5e-3)
    assert result.lateness.size == 0 and 'n/a' in format_result(result)


# ----------------------------------------------------------------------------
# The command line into test subscribers.

def test_replay_is_byte_equal_in_order_with_its_clock(ros, cleanup, tmp_path, arm):
    bag = tmp_path / 'bag.mcap'
    written = write_bag(bag, arm, n=400, period_ns=2_000_000)  # 0.8 s at 500 Hz
    rec = ros.add(RawRecorder(ros.context, {
        arm.cmd: (JointState, DEEP_RELIABLE), arm.enc: (JointState, DEEP_BEST_EFFORT),
        arm.flag: (UInt8, DEEP_RELIABLE), '/clock': (Clock, DEEP_RELIABLE)}))
    proc = paused_replay(ros, rec, bag, topics=[arm.cmd, arm.enc, arm.flag, '/clock'])
    assert proc.returncode == 0, proc.stderr
    expected = [d for _, d in written[arm.cmd]]
    wait_for(lambda: len(rec.data(arm.cmd)) >= len(expected), 10.0, 'the torque commands')
    assert rec.data(arm.cmd) == expected
    assert rec.data(arm.flag) == [d for _, d in written[arm.flag]]
    # best effort over loopback at 500 Hz: what arrives is intact and in order
    enc = rec.data(arm.enc)
    recorded = [d for _, d in written[arm.enc]]
    assert len(enc) >= 0.9 * len(recorded)
    positions = [recorded.index(d) for d in enc]
    assert positions == sorted(positions)
    # the synthesized clock, absolute: every log time once (the recorded /clock is not
    # replayed besides) and a tick in each 2 ms gap
    wait_for(lambda: len(rec.data('/clock')) >= 799, 10.0, 'the clock')
    assert clock_values(rec) == [T0 + i * 1_000_000 for i in range(799)]
    assert {t for t, _ in written['/clock']} <= set(clock_values(rec))
    # the summary
    out = proc.stdout
    counts = {line.split()[0]: line.split()[-1] for line in out.splitlines()
              if line.startswith('  /')}
    assert counts == {arm.cmd: '400', arm.enc: '400', arm.flag: '40', '/clock': '799'}
    assert 'lateness vs schedule [ms]: p50' in out
    assert 'requested 1x' in out
    assert 'replaced by the clock synthesized' in proc.stderr


@pytest.mark.slow
def test_sim_time_subscriber_sees_the_recorded_log_times(ros, cleanup, tmp_path, arm):
    """At rate 1, a use_sim_time subscriber's clock equals each message's log time within 1 ms."""
    bag = tmp_path / 'sparse.mcap'
    # 10 Hz without a recorded clock: the subscriber's clock comes from the replay alone.
    # --clock-period 0 publishes the clock only at the log times. The subscriber's
    # executor runs the clock callback (created first) before the message's; a message
    # still waiting when the next clock arrives, 100 ms later, would see that one, so
    # the check does not depend on the subscriber's latency below 100 ms (machine load).
    written = write_bag(bag, arm, n=30, period_ns=100_000_000, clock=False, flags=False)
    rec = ros.add(RawRecorder(ros.context, {arm.cmd: (JointState, DEEP_RELIABLE),
                                            arm.enc: (JointState, DEEP_BEST_EFFORT)},
                              sim_time=True, name='sim_time_recorder'))
    proc = paused_replay(ros, rec, bag, '--clock-period', '0', topics=[arm.cmd, '/clock'])
    assert proc.returncode == 0, proc.stderr
    wait_for(lambda: len(rec.received[arm.cmd]) >= 30, 10.0, 'the torque commands')
    got = list(rec.received[arm.cmd])
    assert [d for _, d in got] == [d for _, d in written[arm.cmd]]
    errors = np.array([clock - t for (clock, _), (t, _) in zip(got, written[arm.cmd])])
    assert np.max(np.abs(errors)) <= 1_000_000, errors


@pytest.mark.slow
def test_clock_ticks_while_waiting(ros, cleanup, tmp_path, arm):
    bag = tmp_path / 'gaps.mcap'
    with BagWriter(os.fspath(bag)) as writer:
        writer.add_topic(arm.cmd, 'sensor_msgs/msg/JointState', [COMMAND_QOS])
        for t in (T0, T0 + 20_000_000, T0 + 50_000_000):
            writer.write_message(arm.cmd, joint_state(stamp_from_ns(t), JOINTS, effort=[0, 0]), t)
    rec = ros.add(RawRecorder(ros.context, {arm.cmd: (JointState, DEEP_RELIABLE),
                                            '/clock': (Clock, DEEP_RELIABLE)}))
    proc = paused_replay(ros, rec, bag, topics=[arm.cmd, '/clock'])
    assert proc.returncode == 0, proc.stderr
    wait_for(lambda: len(rec.data('/clock')) >= 51 and len(rec.data(arm.cmd)) >= 3, 10.0,
             'the clock ticks')
    # every 1 ms of bag time from the first to the last log time
    assert clock_values(rec) == [T0 + i * 1_000_000 for i in range(51)]


@pytest.mark.slow
def test_rate_0_replays_everything_of_a_rosbags_directory(ros, cleanup, tmp_path, arm):
    bag = tmp_path / 'rosbags_dir'
    written = write_rosbags_dir(bag, arm, n=300)
    assert (bag / 'metadata.yaml').exists()
    rec = ros.add(RawRecorder(ros.context, {arm.cmd: (JointState, DEEP_RELIABLE)}))
    proc = paused_replay(ros, rec, bag, '--rate', '0', topics=[arm.cmd, '/clock'])
    assert proc.returncode == 0, proc.stderr
    expected = [d for _, d in written[arm.cmd]]
    wait_for(lambda: len(rec.data(arm.cmd)) >= len(expected), 10.0, 'the torque commands')
    assert rec.data(arm.cmd) == expected
    assert 'as fast as possible' in proc.stdout and 'n/a (rate 0)' in proc.stdout
    line = next(s for s in proc.stdout.splitlines() if s.strip().startswith(arm.cmd))
    assert line.split()[-1] == '300'


@pytest.mark.slow
def test_recorded_qos_is_offered(ros, cleanup, tmp_path, arm):
    bag = tmp_path / 'qos.mcap'
    write_bag(bag, arm, n=100, period_ns=10_000_000, events=True)
    latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    rec = ros.add(RawRecorder(ros.context, {
        arm.cmd: (JointState, DEEP_RELIABLE), arm.enc: (JointState, DEEP_BEST_EFFORT),
        arm.flag: (UInt8, DEEP_RELIABLE), arm.events: (String, latched)}))
    topics = [arm.cmd, arm.enc, arm.events, '/clock']
    replay = PausedReplay(ros, rec, bag, '--rate', '0', topics=topics)
    try:
        offered = {t: replay.publishers(t)[0].qos_profile for t in topics}
        assert offered[arm.cmd].reliability == ReliabilityPolicy.RELIABLE
        assert offered[arm.enc].reliability == ReliabilityPolicy.BEST_EFFORT
        assert offered[arm.events].durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert offered['/clock'].reliability == REPLAY_CLOCK_QOS.reliability
        replay.resume()
        proc = replay.finish()
    finally:
        replay.kill()
    assert proc.returncode == 0, proc.stderr
    wait_for(lambda: len(rec.data(arm.events)) == 1, 10.0, 'the event')


@pytest.mark.slow
def test_wait_for_subscribers_holds_the_start(ros, cleanup, tmp_path, arm):
    bag = tmp_path / 'wait.mcap'
    written = write_bag(bag, arm, n=20, period_ns=5_000_000, clock=False, flags=False)
    proc = subprocess.Popen(
        replay_args(bag, '--wait-for-subscribers', '--delay', '1.0', '--topics', arm.cmd),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)  # the 0.1 s bag would long be over
        assert proc.poll() is None, proc.communicate()
        rec = ros.add(RawRecorder(ros.context, {arm.cmd: (JointState, DEEP_RELIABLE)}))
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert 'waiting for a subscriber on every replayed topic' in err
    line = next(s for s in out.splitlines() if s.strip().startswith(arm.cmd))
    assert line.split()[-1] == '20'
    # published 1 s after the match: the last message at least has reached the subscriber
    wait_for(lambda: rec.data(arm.cmd)[-1:] == [written[arm.cmd][-1][1]], 10.0,
             'the last torque command')


@pytest.mark.slow
def test_start_skips_the_beginning(ros, cleanup, tmp_path, arm):
    bag = tmp_path / 'start.mcap'
    written = write_bag(bag, arm, n=200)  # 1 s at 200 Hz
    rec = ros.add(RawRecorder(ros.context, {arm.cmd: (JointState, DEEP_RELIABLE),
                                            '/clock': (Clock, DEEP_RELIABLE)}))
    proc = paused_replay(ros, rec, bag, '--start', '0.6', '--rate', '2', '--topics',
                         'torque_command', topics=[arm.cmd, '/clock'])
    assert proc.returncode == 0, proc.stderr
    expected = [d for t, d in written[arm.cmd] if t >= T0 + 600_000_000]
    assert len(expected) == 80
    wait_for(lambda: len(rec.data(arm.cmd)) >= 80, 10.0, 'the torque commands')
    assert rec.data(arm.cmd) == expected
    assert clock_values(rec)[0] == T0 + 600_000_000
    assert 'requested 2x' in proc.stdout


@pytest.mark.slow
def test_topics_filter_and_namespace_remap(ros, cleanup, tmp_path, arm):
    bag = tmp_path / 'remap.mcap'
    written = write_bag(bag, arm, n=100, period_ns=5_000_000)
    other = Arm(arm.ns + '_b')
    rec = ros.add(RawRecorder(ros.context, {
        other.cmd: (JointState, DEEP_RELIABLE), other.flag: (UInt8, DEEP_RELIABLE),
        other.enc: (JointState, DEEP_BEST_EFFORT), arm.cmd: (JointState, DEEP_RELIABLE),
        '/clock': (Clock, DEEP_RELIABLE)}))
    proc = paused_replay(ros, rec, bag, '--topics', 'torque_command', arm.flag,
                         '--namespace', other.ns[1:], '--rate', '0',
                         topics=[other.cmd, other.flag, '/clock'])
    assert proc.returncode == 0, proc.stderr
    wait_for(lambda: len(rec.data(other.cmd)) >= 100 and len(rec.data(other.flag)) >= 10,
             10.0, 'the remapped topics')
    assert rec.data(other.cmd) == [d for _, d in written[arm.cmd]]
    assert rec.data(other.flag) == [d for _, d in written[arm.flag]]
    # /clock stays global: every 1 ms from the first to the last log time
    wait_for(lambda: len(rec.data('/clock')) >= 496, 10.0, 'the clock')
    assert clock_values(rec) == [T0 + i * 1_000_000 for i in range(496)]
    time.sleep(0.2)
    assert rec.data(other.enc) == [] and rec.data(arm.cmd) == []  # filtered, remapped
    assert other.cmd in proc.stdout and arm.enc not in proc.stdout
    # the OLD:=NEW form names the recorded namespace
    proc = paused_replay(ros, rec, bag, '--topics', 'torque_command', '--namespace',
                         f'{arm.ns}:={other.ns}', '--rate', '0', '--quiet',
                         topics=[other.cmd, '/clock'])
    assert proc.returncode == 0, proc.stderr
    wait_for(lambda: len(rec.data(other.cmd)) >= 200, 10.0,
             f'the second replay ({len(rec.data(other.cmd))} received; {proc.stdout})')
    assert rec.data(other.cmd)[100:] == [d for _, d in written[arm.cmd]]
    assert proc.stderr == ''


def test_unknown_types_are_skipped_with_one_warning_each(ros, cleanup, tmp_path, arm):
    bag = tmp_path / 'unknown_dir'
    written = write_rosbags_dir(bag, arm, n=50, unknown=True)
    rec = ros.add(RawRecorder(ros.context, {arm.cmd: (JointState, DEEP_RELIABLE)}))
    proc = paused_replay(ros, rec, bag, '--rate', '0', topics=[arm.cmd, '/clock'])
    assert proc.returncode == 0, proc.stderr
    warnings = [s for s in proc.stderr.splitlines() if 'acme_msgs/msg/Mystery' in s]
    assert len(warnings) == 2, proc.stderr
    assert any(f'{arm.ns}/mystery:' in s for s in warnings)
    assert any(f'{arm.ns}/mystery2:' in s for s in warnings)
    wait_for(lambda: len(rec.data(arm.cmd)) >= 50, 10.0, 'the torque commands')
    assert rec.data(arm.cmd) == [d for _, d in written[arm.cmd]]
    assert 'mystery' not in proc.stdout


@pytest.mark.parametrize('damage', ['truncated', 'flipped', 'garbage'])
def test_corrupt_bag_exits_2_suggesting_mcap_recover(tmp_path, damage, arm):
    good = tmp_path / 'good.mcap'
    write_bag(good, arm, n=3000)
    data = bytearray(good.read_bytes())
    if damage == 'truncated':
        data = data[:len(data) // 2]
    elif damage == 'flipped':
        for i in range(200, len(data) // 2, 3):
            data[i] ^= 0x5A
    bad = tmp_path / f'{damage}.mcap'
    bad.write_bytes(b'not an mcap file\n' if damage == 'garbage' else bytes(data))
    proc = replay(bad, '--rate', '0', '--delay', '0')
    assert proc.returncode == 2
    errors = [s for s in proc.stderr.splitlines() if s.startswith('flexarm-replay: error:')]
    assert len(errors) == 1, proc.stderr
    assert 'Traceback' not in proc.stderr
    assert str(bad) in errors[0]
    if damage != 'garbage':
        assert 'mcap recover' in errors[0]


@pytest.mark.slow
def test_bad_arguments_exit_2(tmp_path, arm):
    bag = tmp_path / 'args.mcap'
    write_bag(bag, arm, n=20)
    for args, text in ((['--rate', '-1'], '--rate'), (['--topics', 'nope'], "'nope'"),
                       (['--start', '10'], 'past the end'), (['--namespace', '1x'], '1x'),
                       (['--domain-id', '300'], '--domain-id')):
        proc = replay(bag, *args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert text in proc.stderr and 'Traceback' not in proc.stderr
    proc = replay(tmp_path / 'missing.mcap')
    assert proc.returncode == 2 and 'missing.mcap' in proc.stderr


def test_ctrl_c_stops_a_loop_cleanly(ros, cleanup, tmp_path, arm):
    bag = tmp_path / 'ctrlc.mcap'
    write_bag(bag, arm, n=50, period_ns=2_000_000, flags=False)  # 0.1 s
    rec = ros.add(RawRecorder(ros.context, {'/clock': (Clock, DEEP_RELIABLE)}))
    proc = subprocess.Popen(replay_args(bag, '--loop', '--delay', '0.3'),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def jumped_back():
            values = clock_values(rec)
            return any(b < a for a, b in zip(values, values[1:]))
        wait_for(jumped_back, 30.0, 'the clock to jump back at the second pass')
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert '(interrupted)' in out and 'Traceback' not in err
    assert 'flexarm-replay: error: interrupted by SIGINT' in err


# ----------------------------------------------------------------------------
# Re-diagnosis: replay the inputs into fresh observer and monitor nodes.

@pytest.fixture
def deep_node_qos(monkeypatch):
    """
    Give the in-process observer's and monitor's input subscriptions deep histories.

    One executor runs both nodes and the collector here, one message per
    subscription and wait: milliseconds per sample, up to ~10 ms on a loaded
    machine, more than a 0.5x replay leaves (2 ms). The nodes then fall
    behind, and a subscription behind by more than its history depth (5 for
    the observer's sensor-data profile, 10 for its commands, 1000 for the
    monitor's inputs) has its oldest samples overwritten by DDS (KEEP_LAST),
    best effort and reliable alike: the observer integrates over them with
    held inputs, the monitor skips them. Measured with three busy loops on
    the 2 cores: the monitor (keep last 1000) paired 1392-1822 of 2000
    samples while the observer's keep-last-10000 encoders reader in the same
    process got all 2000. With histories that hold the whole run the nodes
    lag and catch up without losing a sample.
    """
    from flexarm_ros.nodes import monitor, observer
    monkeypatch.setattr(observer, 'SENSOR_QOS', DEEP_BEST_EFFORT)
    monkeypatch.setattr(observer, 'COMMAND_QOS', DEEP_RELIABLE)
    name = 'INPUT_QOS' if hasattr(monitor, 'INPUT_QOS') else 'SENSOR_QOS'
    monkeypatch.setattr(monitor, name, DEEP_BEST_EFFORT)
    monkeypatch.setattr(monitor, 'COMMAND_INPUT_QOS', DEEP_RELIABLE)  # the residual detector's


@pytest.mark.slow
def test_rediagnosis_reproduces_the_recorded_estimates_and_flags(
        ros, cleanup, tmp_path, arm, deep_node_qos):
    from flexarm_ros.nodes.monitor import MonitorNode
    from flexarm_ros.nodes.observer import ObserverNode
    scenario = apply_overrides(load_scenario('actuator_fault'), FAULT)
    series = Simulation.from_scenario(scenario).run()
    n = scenario.n_steps
    assert sorted(set(series['flag'].tolist())) == [1, 2, 3]
    assert sorted(set(series['residual_flag'].tolist())) == [1, 2, 3] and len(series['isolation'])
    bag = write_sim_bag(tmp_path / 'run.mcap', scenario, series, namespace=arm.ns)

    # the parameter file of the recorded run, from the bag
    params = tmp_path / 'params.yaml'
    proc = replay(bag, '--write-params', os.fspath(params))
    assert proc.returncode == 0, proc.stderr
    doc = yaml.safe_load(params.read_text())
    expected = scenario_parameters(scenario)
    assert doc[f'{arm.ns}/observer']['ros__parameters']['observer']['eta'] == \
        expected['observer']['observer.eta']
    assert doc[f'{arm.ns}/monitor']['ros__parameters']['monitor']['dwell'] == 0.2
    assert doc[f'{arm.ns}/monitor']['ros__parameters']['monitor']['detector'] == 'both'

    args = ['--ros-args', '-r', f'__ns:={arm.ns}', '--params-file', os.fspath(params),
            '-p', 'use_sim_time:=true']
    col = ros.add(Recorder(ros.context, {
        'xhat': (JointState, 'estimated_state', DEEP_BEST_EFFORT),
        'eps': (Float64, 'monitor/epsilon', DEEP_RELIABLE),
        'flag': (UInt8, 'monitor/flag', DEEP_RELIABLE),
        'stamped': (JointState, 'monitor/stamped', DEEP_RELIABLE),
        'd': (JointState, 'monitor/disturbance', DEEP_RELIABLE),
        'rflag': (UInt8, 'monitor/residual_flag', DEEP_RELIABLE),
        'iso': (DiagnosticStatus, 'monitor/isolation', ISOLATION_QOS),
    }, name='rediagnosis', namespace=arm.ns))
    observer = ros.add(ObserverNode(context=ros.context, cli_args=args))
    monitor = ros.add(MonitorNode(context=ros.context, cli_args=args))
    assert observer.get_parameter('use_sim_time').value is True
    wait_for(lambda: observer.estimated_encoders_publisher.get_subscription_count() >= 1
             and col.subscriptions_by_key['xhat'].get_publisher_count() >= 1
             and col.subscriptions_by_key['flag'].get_publisher_count() >= 1, 20.0,
             'the observer-monitor-collector links')

    proc = paused_replay(ros, col, bag, '--rate', '0.5', '--topics', *INPUTS,
                         topics=[f'{arm.ns}/{t}' for t in INPUTS] + ['/clock'], timeout=300)
    assert proc.returncode == 0, proc.stderr
    for topic in INPUTS:
        line = next(s for s in proc.stdout.splitlines()
                    if s.strip().startswith(f'{arm.ns}/{topic} '))
        assert line.split()[-1] == str(n)

    def caught_up():
        ros.check()
        return (col.count('xhat') >= n and col.count('flag') >= n and observer.steps >= n
                and col.count('d') >= n and col.count('rflag') >= n)
    try:
        wait_for(caught_up, 120.0, 'the re-diagnosis to catch up')
    except AssertionError as exc:
        raise AssertionError(
            f"{exc}: {col.count('xhat')} estimates, {col.count('flag')} flags, "
            f"{col.count('d')} disturbances, "
            f'{observer.steps} observer steps of {n} ({observer.samples_lost} samples lost, '
            f'{observer.held_input_steps} held inputs), {monitor.samples} monitor samples '
            f'({monitor.stale} stale); replay: {proc.stdout}') from None

    assert observer.samples_lost == 0 and observer.held_input_steps == 0
    assert observer.steps == n and monitor.samples == n
    with open_bag(bag) as reader:
        recorded = {ns_from_stamp(m.header.stamp): np.r_[m.position, m.velocity]
                    for m in map(reader.decode, reader.messages(f'{arm.ns}/estimated_state'))}
        recorded_flags = [reader.decode(m).data
                          for m in reader.messages(f'{arm.ns}/monitor/flag')]
        recorded_eps = [reader.decode(m).data
                        for m in reader.messages(f'{arm.ns}/monitor/epsilon')]
    got = {ns_from_stamp(m.header.stamp): np.r_[m.position, m.velocity] for m in col.get('xhat')}
    # the observer publishes xhat_n right after its last step (one sample past the bag)
    last = max(recorded)
    assert set(got) - set(recorded) <= {last + (last - sorted(recorded)[-2])}
    got = {t: value for t, value in got.items() if t in recorded}
    assert sorted(got) == sorted(recorded) and len(got) == n
    diff = max(np.max(np.abs(got[t] - recorded[t])) for t in recorded)
    assert diff <= 1e-9, f'max |xhat - recorded| = {diff:.3g}'
    flags = [m.data for m in col.get('flag')]
    assert flags == recorded_flags
    assert [k for k in range(1, n) if flags[k] != flags[k - 1]], 'the flag never changed'
    eps = np.array([m.data for m in col.get('eps')])
    assert np.max(np.abs(eps - np.array(recorded_eps))) <= 1e-9
    stamped = col.get('stamped')
    if stamped:  # once the monitor publishes monitor/stamped
        assert [int(round(m.position[1])) for m in stamped] == recorded_flags
    # the residual detector's topics, as recorded
    with open_bag(bag) as reader:
        recorded_d = {ns_from_stamp(m.header.stamp): np.array(m.effort) for m in
                      map(reader.decode, reader.messages(f'{arm.ns}/monitor/disturbance'))}
        recorded_rflags = [reader.decode(m).data
                           for m in reader.messages(f'{arm.ns}/monitor/residual_flag')]
        recorded_iso = [isolation_result(reader.decode(m))
                        for m in reader.messages(f'{arm.ns}/monitor/isolation')]
    got_d = {ns_from_stamp(m.header.stamp): np.array(m.effort) for m in col.get('d')}
    assert sorted(got_d) == sorted(recorded_d) and len(got_d) == n
    diff = max(np.max(np.abs(got_d[t] - recorded_d[t])) for t in recorded_d)
    assert diff <= 1e-9, f'max |d_hat - recorded| = {diff:.3g}'
    assert [m.data for m in col.get('rflag')] == recorded_rflags
    assert 3 in recorded_rflags and len(recorded_iso) == len(series['isolation'])
    got_iso = [isolation_result(m) for m in col.get('iso')]
    assert len(got_iso) == len(recorded_iso)
    for got_row, rec_row in zip(got_iso, recorded_iso):
        a = np.array([got_row[k] for k in RESULT_FIELDS])
        b = np.array([rec_row[k] for k in RESULT_FIELDS])
        assert np.array_equal(np.isnan(a), np.isnan(b)) and np.nanmax(np.abs(a - b)) <= 1e-9
