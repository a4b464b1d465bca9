"""Tests of the node runtime helpers of ``flexarm_ros.nodes.common``: executors, messages, DDS."""

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from ros_helpers import wait_for
from sensor_msgs.msg import JointState

from flexarm_ros.nodes.common import (
    DDS_PROFILE_ENV, DDS_PROFILE_XML, DEFAULT_NODE_EXECUTOR, EXECUTOR_ENV, FlexarmNode,
    joint_state,
    joint_values, JOINTS, JointStateMessage, make_node_executor, node_executor_name,
    NODE_EXECUTORS, ns_from_stamp, run, stamp_from_ns, use_dds_profile)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ----------------------------------------------------------------------------
# Choosing the executor.

def test_default_executor_is_events_when_rclpy_has_it():
    assert set(NODE_EXECUTORS) >= {'single', 'multi'}
    assert DEFAULT_NODE_EXECUTOR == ('events' if 'events' in NODE_EXECUTORS else 'single')
    assert node_executor_name([], {}) == DEFAULT_NODE_EXECUTOR
    assert node_executor_name(['prog'], {EXECUTOR_ENV: '  '}) == DEFAULT_NODE_EXECUTOR


@pytest.mark.parametrize('argv, environ, expected', [
    (['prog'], {EXECUTOR_ENV: 'multi'}, 'multi'),
    (['prog', '--executor', 'single'], {EXECUTOR_ENV: 'multi'}, 'single'),
    (['prog', '--executor=multi'], {}, 'multi'),
    (['prog', '--executor', 'multi', '--executor', 'single'], {}, 'single'),
    (['prog', '--other', 'x'], {EXECUTOR_ENV: 'single'}, 'single'),
])
def test_executor_from_arguments_then_environment(argv, environ, expected):
    assert node_executor_name(argv, environ) == expected


@pytest.mark.parametrize('argv, environ, match', [
    (['prog', '--executor', 'fast'], {}, r"--executor: expected one of .*single.*got 'fast'"),
    (['prog', '--executor'], {}, '--executor: expected one of'),
    (['prog'], {EXECUTOR_ENV: 'Events'}, f"{EXECUTOR_ENV}: expected one of .*got 'Events'"),
])
def test_unknown_executor_is_refused(argv, environ, match):
    with pytest.raises(ValueError, match=match):
        node_executor_name(argv, environ)


def test_run_refuses_an_unknown_executor_before_starting_anything():
    class Never:
        built = False

        def __init__(self):
            Never.built = True

    assert run(Never, ['prog', '--executor', 'nope']) == 2
    assert not Never.built


def test_make_node_executor_falls_back_for_coroutine_callbacks(ros):
    from rclpy.node import Node

    async def tick():
        return None
    with pytest.raises(ValueError, match="executor: expected one of .*got 'x'"):
        make_node_executor('x', None, ros.context)
    for label, callback, events_name in (('plain', lambda: None, 'events'),
                                         ('coroutine', tick, 'single')):
        node = Node(f'{label}_exec_node', context=ros.context)  # not in the harness
        node.create_timer(10.0, callback)
        try:
            for name in NODE_EXECUTORS:
                executor, used = make_node_executor(name, node)
                try:
                    assert used == (events_name if name == 'events' else name)
                    assert node in executor.get_nodes()
                finally:
                    executor.remove_node(node)
                    executor.shutdown(timeout_sec=1.0)
        finally:
            node.destroy_node()


def test_log_throttled_one_site_many_severities(ros):
    # the observer logs a step failure as an error and a lost sample as a warning through
    # the same helper: rclpy refuses a call site whose severity changes (it killed the
    # observer in an overloaded realtime run)
    node = FlexarmNode('throttle_node', 'test', context=ros.context)
    try:
        logged = [node.log_throttled(level, f'{level} message', period=0.0)
                  for level in ('warning', 'error', 'info', 'warning', 'error', 'debug')]
        assert logged == [True] * 6
        throttled = [node.log_throttled('error', f'message {i}', period=60.0) for i in range(3)]
        assert throttled == [True, False, False]  # one call site: once per period
    finally:
        node.destroy_node()


def test_callbacks_end_quietly_once_the_context_is_down():
    # a SIGINT shuts the context down while a callback runs: its publish then raises
    # ("publisher's context is invalid"), which is the stop, not a failure
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    node = FlexarmNode('quiet_node', 'test', context=context)
    calls = []

    def failing(msg):
        calls.append(msg)
        raise RuntimeError('Failed to publish')
    sub = node.create_subscription(JointState, 'quiet_in', failing, 10)
    timer = node.create_timer(100.0, lambda: failing('tick'))
    with pytest.raises(RuntimeError):
        sub.callback('while running')  # a real failure still propagates
    rclpy.shutdown(context=context)
    assert sub.callback('while stopping') is None
    assert timer.callback() is None
    assert calls == ['while running', 'while stopping', 'tick']


@pytest.mark.slow
@pytest.mark.parametrize('executor', [e for e in ('events', 'single') if e in NODE_EXECUTORS])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_node_process_spins_and_exits_cleanly_on_signals(ros, cleanup, executor, sig):
    ns = f'/exec_{executor}_{sig.name.lower()}'
    env = dict(os.environ, **{EXECUTOR_ENV: executor, 'PYTHONUNBUFFERED': '1'})
    proc = subprocess.Popen(
        [sys.executable, '-m', 'flexarm_ros.nodes.controller', '--ros-args', '-r',
         f'__ns:={ns}'], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    try:
        probe = ros.node(f'probe_{executor}_{sig.name.lower()}', namespace=ns)
        got = []
        probe.create_subscription(JointState, 'torque_command', got.append, 10)
        pub = probe.create_publisher(JointState, 'estimated_encoders', 10)
        wait_for(lambda: pub.get_subscription_count() >= 1, 30.0, 'the controller to subscribe')
        wait_for(lambda: probe.count_publishers(f'{ns}/torque_command') >= 1, 10.0,
                 'the torque publisher')
        # the node answers (its executor spins), then stops on the signal. Each sample is a
        # new one: the controller answers a stamp once, and its first answers may go out
        # before its writer has matched the probe's reader (a lost answer under load)
        deadline = time.monotonic() + 10.0
        sent = []
        while not got and time.monotonic() < deadline:
            sent.append((len(sent) + 1) * 1_000_000)
            pub.publish(joint_state(stamp_from_ns(sent[-1]), JOINTS, (0.1, 0.2), (0.0, 0.0)))
            time.sleep(0.05)
        assert got and ns_from_stamp(got[0].header.stamp) in sent
        assert len(got[0].effort) == 2 and all(math.isfinite(v) for v in got[0].effort)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=15.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out
    assert 'Traceback' not in out, out


# ----------------------------------------------------------------------------
# Messages.

def test_kept_joint_state_equals_a_built_one_and_refills():
    kept = JointStateMessage(JOINTS, position=2, velocity=2)
    msg = kept.fill(1_234_567_890_123, np.array([0.5, -1.25]), (2.0, 3.0))
    built = joint_state(stamp_from_ns(1_234_567_890_123), JOINTS, (0.5, -1.25), (2.0, 3.0))
    first = serialize_message(msg)
    assert first == serialize_message(built)
    again = kept.fill(7, (1.0, 2.0))  # omitted arrays keep their values
    assert again is msg
    assert ns_from_stamp(again.header.stamp) == 7
    assert list(again.position) == [1.0, 2.0] and list(again.velocity) == [2.0, 3.0]
    back = deserialize_message(first, JointState)  # what was published is unchanged
    assert ns_from_stamp(back.header.stamp) == 1_234_567_890_123
    assert list(back.position) == [0.5, -1.25] and not back.effort
    with pytest.raises(IndexError):
        kept.fill(0, (1.0, 2.0, 3.0))


def test_kept_effort_only_message():
    kept = JointStateMessage(JOINTS, effort=2)
    msg = kept.fill(5, effort=(0.25, -0.5))
    assert list(msg.name) == list(JOINTS) and not msg.position and not msg.velocity
    assert list(msg.effort) == [0.25, -0.5]


@pytest.mark.parametrize('names, values, expected', [
    (['joint1', 'joint2'], [1.0, 2.0], [1.0, 2.0]),
    (['joint2', 'joint1'], [1.0, 2.0], [2.0, 1.0]),
    ([], [1.0, 2.0], [1.0, 2.0]),
])
def test_joint_values_orders_by_name(names, values, expected):
    msg = JointState(name=names, effort=values)
    out = joint_values(msg, 'effort')
    assert isinstance(out, np.ndarray) and out.dtype == float
    assert out.tolist() == expected


@pytest.mark.parametrize('names, values, match', [
    (['joint1', 'joint2'], [1.0], 'effort: expected 2 values, got 1'),
    (['joint1', 'joint3'], [1.0, 2.0], r"name: expected \['joint1', 'joint2'\]"),
    (['joint1', 'joint1'], [1.0, 2.0], 'name: expected'),
    (['joint1'], [1.0, 2.0], 'name: expected'),
    (['joint1', 'joint2'], [1.0, float('nan')],
     r'effort: values must be finite, got \[1.0, nan\]'),
    (['joint2', 'joint1'], [float('inf'), 2.0], r'values must be finite, got \[2.0, inf\]'),
])
def test_joint_values_refuses_bad_messages(names, values, match):
    with pytest.raises(ValueError, match=match):
        joint_values(JointState(name=names, effort=values), 'effort')


# ----------------------------------------------------------------------------
# Fast DDS profile.

def test_dds_profile_is_written_and_set(tmp_path, monkeypatch):
    monkeypatch.setattr('tempfile.tempdir', str(tmp_path))
    env = {}
    path = use_dds_profile(env)
    assert env == {'FASTRTPS_DEFAULT_PROFILES_FILE': path}
    assert os.path.dirname(path) == str(tmp_path)
    with open(path, encoding='utf-8') as stream:
        assert stream.read() == DDS_PROFILE_XML
    assert '<port_queue_capacity>8192</port_queue_capacity>' in DDS_PROFILE_XML
    assert use_dds_profile(env) == path  # idempotent


@pytest.mark.parametrize('env, expected', [
    ({'FASTDDS_DEFAULT_PROFILES_FILE': '/mine.xml'}, '/mine.xml'),
    ({'FASTRTPS_DEFAULT_PROFILES_FILE': '/old.xml'}, '/old.xml'),
    ({DDS_PROFILE_ENV: '0'}, None),
    ({'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}, None),
    ({DDS_PROFILE_ENV: '/given.xml'}, '/given.xml'),
])
def test_dds_profile_respects_the_environment(env, expected):
    before = dict(env)
    assert use_dds_profile(env) == expected
    if expected in (None, '/mine.xml', '/old.xml'):
        assert env == before  # nothing set
    else:
        assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == expected


def test_this_process_uses_the_profile():
    # common was imported above: the variable is set unless the environment chose otherwise
    chosen = os.environ.get(DDS_PROFILE_ENV, '').strip()
    value = os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') or os.environ.get(
        'FASTDDS_DEFAULT_PROFILES_FILE')
    assert (value is None) == (chosen == '0' or os.environ.get(
        'RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') not in ('', 'rmw_fastrtps_cpp',
                                                          'rmw_fastrtps_dynamic_cpp'))


_ACK_PROBE = r"""
import os, sys, time
os.environ.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
if sys.argv[1] == 'suite':
    from flexarm_ros.contract.dds import use_dds_profile
    use_dds_profile()
import rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
rclpy.init()
node = rclpy.create_node('ack_probe_' + sys.argv[2])
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(Float64, 'ack_probe_' + sys.argv[2], qos)
deadline = time.monotonic() + 30.0
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    time.sleep(0.01)
time.sleep(0.5)  # past the initial heartbeat that follows the match
waits = []
for _ in range(3):
    for i in range(50):
        pub.publish(Float64(data=float(i)))
    start = time.monotonic()
    assert pub.wait_for_all_acked(Duration(seconds=10))
    waits.append(time.monotonic() - start)
print(sorted(waits)[1])
"""


@pytest.mark.slow
def test_reliable_writers_are_acknowledged_within_a_heartbeat_of_the_profile(ros, cleanup):
    """
    Fast DDS accepts the profile's writer settings: a writer's last samples are acknowledged fast.

    A reader acknowledges on the writer's periodic heartbeat: 3 s by default
    (median wait measured 2.6 s), 100 ms with the profile. ``flexarm-replay``
    waits for these acknowledgements before it exits.
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64
    node = ros.node('ack_reader')
    received = []
    node.create_subscription(Float64, 'ack_probe_0', received.append,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    proc = subprocess.run([sys.executable, '-c', _ACK_PROBE, 'suite', '0'], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert 'XMLPARSER' not in proc.stderr and 'Error' not in proc.stderr, proc.stderr
    # acknowledged by the reader's DDS layer; the executor may take the last ones later
    wait_for(lambda: len(received) == 150, 10.0, 'the 150 samples')
    # median of 3 (3 s heartbeats: 2.6 s; 100 ms ones: ~0.1 s, room for a stalled process)
    assert float(proc.stdout) < 1.5, proc.stdout
