"""Tests of the monitor node alone, and of a node executable's process life cycle."""

import itertools
import math
import os
import signal
import subprocess
import sys
import time
import types

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import serialize_message
from ros_helpers import Recorder, wait_for
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, UInt8

from flexarm_ros.core.monitor import Monitor
from flexarm_ros.nodes import monitor as monitor_module
from flexarm_ros.nodes.common import (
    COMMAND_QOS, DIAGNOSTICS_QOS, joint_state, JOINTS, ns_from_stamp, SENSOR_QOS, stamp_from_ns,
    stamp_ns)
from flexarm_ros.nodes.monitor import MonitorNode, RESTART_GAP, RESTART_SKIP, RESUMED_WINDOW

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DT = 1e-3
_names = itertools.count()


@pytest.fixture
def ns():
    return f'/monitor_test_{next(_names)}'


def _setup(ros, ns, **params):
    rec = ros.add(Recorder(ros.context, {
        'eps': (Float64, 'monitor/epsilon', COMMAND_QOS),
        'flag': (UInt8, 'monitor/flag', COMMAND_QOS),
        'stamped': (JointState, 'monitor/stamped', COMMAND_QOS),
        'diag': (DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
    }, name='feeder', namespace=ns))
    rec.measured = rec.create_publisher(JointState, 'encoders', SENSOR_QOS)
    rec.estimated = rec.create_publisher(JointState, 'estimated_encoders', SENSOR_QOS)
    overrides = [Parameter(name, value=value) for name, value in params.items()]
    mon = ros.add(MonitorNode(context=ros.context, namespace=ns, parameter_overrides=overrides))
    for pub in (rec.measured, rec.estimated):
        wait_for(lambda: pub.get_subscription_count() > 0, 5.0, pub.topic_name)
    for key in ('eps', 'flag', 'stamped'):
        wait_for(lambda: rec.subscriptions_by_key[key].get_publisher_count() > 0, 5.0, key)
    return rec, mon


def _statuses(rec, mon):
    return [s for m in rec.get('diag') for s in m.status if s.name == mon.status_name]


def test_descriptors_and_qos(ros, ns, cleanup):
    rec, mon = _setup(ros, ns)
    client = ros.parameter_client(rec, mon)
    desc = {d.name: d for d in ros.result(client.describe_parameters(
        ['monitor.threshold', 'monitor.dwell'])).descriptors}
    assert desc['monitor.threshold'].type == ParameterType.PARAMETER_DOUBLE
    assert desc['monitor.threshold'].floating_point_range[0].from_value == 0.0
    assert '> 0' in desc['monitor.threshold'].additional_constraints
    assert desc['monitor.dwell'].floating_point_range[0].from_value == 0.0
    assert not desc['monitor.dwell'].read_only
    assert mon.get_parameter('monitor.dwell').value == 1.5
    for topic in ('monitor/epsilon', 'monitor/flag', 'monitor/stamped'):
        found = wait_for(lambda: [i for i in rec.get_publishers_info_by_topic(f'{ns}/{topic}')
                                  if i.node_name == 'monitor'], 5.0, topic)
        assert found[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    for topic in ('encoders', 'estimated_encoders'):
        found = wait_for(lambda: [i for i in rec.get_subscriptions_info_by_topic(
            f'{ns}/{topic}') if i.node_name == 'monitor'], 5.0, topic)
        assert found[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    # the depth is not part of the discovery data: read it on the node (a monitor in its
    # own process falls behind in bursts; keep last 5 lost 5-10 % of the samples)
    for sub in (mon.encoders_subscription, mon.estimated_subscription):
        assert sub.qos_profile.depth >= 100


def test_pairs_by_stamp_and_diagnostic_levels(ros, ns, cleanup):
    rec, mon = _setup(ros, ns, **{'monitor.threshold': 0.01, 'monitor.dwell': 0.003})
    rng = np.random.default_rng(1)
    measured = rng.normal(0.0, 0.5, size=(12, 2))
    offsets = [0.2, 0.01, 0.02, 0.0, 0.05, 0.03, 0.2, 0.3, 0.2, 0.25, 0.2, 0.2]
    estimated = measured + np.array(offsets)[:, None] * np.array([1.0, 0.5])
    core = Monitor(0.01, 0.003)
    expected = [core.update(m, e, k * DT) for k, (m, e) in enumerate(zip(measured, estimated))]

    def stamp(k):
        return stamp_from_ns(stamp_ns(k, DT))

    # in bursts of 3 (the sensor-data QoS keeps the last 5 samples): samples 0-5 with
    # the encoders first, 6-11 with the estimates first
    for first in range(0, 12, 3):
        burst = range(first, first + 3)
        for k in burst:
            if first < 6:
                rec.measured.publish(joint_state(stamp(k), JOINTS, measured[k]))
        for k in burst:
            if first < 6:
                rec.estimated.publish(joint_state(stamp(k), JOINTS, estimated[k], [0.0, 0.0]))
            else:
                rec.estimated.publish(
                    joint_state(stamp(k), ('joint2', 'joint1'), estimated[k][::-1]))
        for k in burst:
            if first >= 6:
                rec.measured.publish(joint_state(stamp(k), JOINTS, measured[k]))
        wait_for(lambda: rec.count('flag') == first + 3, 5.0, f'{first + 3} flags')
    assert [m.data for m in rec.get('eps')] == [e for e, _ in expected]
    assert [m.data for m in rec.get('flag')] == [f for _, f in expected]
    assert [f for _, f in expected] == [1, 1, 1, 1, 2, 2, 2, 2, 2, 3, 3, 3]
    # the same answers, stamped with the sample they answer
    wait_for(lambda: rec.count('stamped') == 12, 5.0, '12 stamped answers')
    stamped = rec.get('stamped')
    assert [ns_from_stamp(m.header.stamp) for m in stamped] == [
        stamp_ns(k, DT) for k in range(12)]
    assert all(list(m.name) == ['epsilon', 'flag'] and not m.velocity for m in stamped)
    assert [tuple(m.position) for m in stamped] == [(e, float(f)) for e, f in expected]
    # a repeated old pair is stale, not a new sample
    rec.measured.publish(joint_state(stamp(3), JOINTS, measured[3]))
    rec.estimated.publish(joint_state(stamp(3), JOINTS, estimated[3]))
    wait_for(lambda: mon.stale == 2, 5.0, 'the stale samples')
    assert mon.samples == 12

    statuses = wait_for(lambda: _statuses(rec, mon) if len(_statuses(rec, mon)) == 3 else None,
                        5.0, 'three monitor statuses')
    assert [(s.level, s.message) for s in statuses] == [
        (DiagnosticStatus.WARN, 'monitor not active'),
        (DiagnosticStatus.OK, 'normal operation'),
        (DiagnosticStatus.ERROR, 'anomaly detected'),
    ]
    values = {kv.key: kv.value for kv in statuses[2].values}
    assert float(values['threshold']) == 0.01 and float(values['dwell']) == 0.003
    assert float(values['epsilon']) == pytest.approx(expected[9][0], rel=1e-5)
    assert values['flag'] == '3'


def _feed(rec, publisher, ks, measured, estimated, first_ns=0):
    """Publish the pairs of samples ``ks`` (estimates through ``publisher``); wait for them."""
    start = rec.count('flag')
    for i, k in enumerate(ks):
        stamp = stamp_from_ns(first_ns + stamp_ns(k, DT))
        rec.measured.publish(joint_state(stamp, JOINTS, measured[k]))
        publisher.publish(joint_state(stamp, JOINTS, estimated[k]))
        wait_for(lambda: rec.count('flag') == start + i + 1, 5.0, f'the answer to sample {k}')
    return [m.data for m in rec.get('flag')[start:]]


def _expected_flags(core, ks, measured, estimated, first_ns=0):
    return [core.update(measured[k], estimated[k], (first_ns + stamp_ns(k, DT)) * 1e-9)[1]
            for k in ks]


def _publish_pairs(rec, publisher, ks, measured, estimated, first_ns=0):
    """Publish the pairs of samples ``ks`` without waiting for answers (held samples)."""
    for k in ks:
        stamp = stamp_from_ns(first_ns + stamp_ns(k, DT))
        rec.measured.publish(joint_state(stamp, JOINTS, measured[k]))
        publisher.publish(joint_state(stamp, JOINTS, estimated[k]))


def test_new_estimate_writer_resets_to_flag_1(ros, ns, cleanup, monkeypatch):
    """
    An observer restarts: its writer stops, a new one starts; the flag goes back to 1.

    A writer that appears and sends nothing changes nothing; a new writer whose
    estimates resume after a gap (the old observer died) resets the monitor.
    """
    # the idle writer's discovery comes between two estimates: on a busy machine it may
    # take longer than RESTART_GAP's 0.3 s, which would be a gap
    gap = 3.0
    monkeypatch.setattr(monitor_module, 'RESTART_GAP', gap)
    rec, mon = _setup(ros, ns, **{'monitor.threshold': 0.01, 'monitor.dwell': 0.003})
    rng = np.random.default_rng(2)
    measured = rng.normal(0.0, 0.5, size=(16, 2))
    estimated = measured + 0.01  # eps = 2e-4 < threshold: 1 -> 2 after the dwell
    estimated[8:10] += 0.5  # the restarted observer's first estimates are off
    first = ros.node('observer_a', namespace=ns)
    pub_a = first.create_publisher(JointState, 'estimated_encoders', SENSOR_QOS)
    wait_for(lambda: mon.estimated_subscription.get_publisher_count() == 2, 5.0,
             'the observer to match')
    core = Monitor(0.01, 0.003)
    flags = _feed(rec, pub_a, range(4), measured, estimated)
    idle = ros.node('observer_idle', namespace=ns)
    idle.create_publisher(JointState, 'estimated_encoders', SENSOR_QOS)
    wait_for(lambda: mon.estimate_publishers == 3, 5.0, 'the idle writer to match')
    flags += _feed(rec, pub_a, range(4, 8), measured, estimated)
    assert flags == _expected_flags(core, range(8), measured, estimated)
    assert flags[-1] == 2 and mon.resets == 0  # the idle writer changed nothing
    ros.remove(first)  # the observer dies
    second = ros.node('observer_b', namespace=ns)
    pub_b = second.create_publisher(JointState, 'estimated_encoders', SENSOR_QOS)
    wait_for(lambda: pub_b.get_subscription_count() > 0, 5.0, 'the new writer to match')
    time.sleep(gap + 0.1)  # a node process takes seconds to start
    core.reset()
    flags = _feed(rec, pub_b, range(8, 16), measured, estimated)
    assert mon.resets == 1
    assert flags == _expected_flags(core, range(8, 16), measured, estimated)
    assert flags[0] == 1 and flags[-1] == 2, flags
    statuses = wait_for(lambda: _statuses(rec, mon) if len(_statuses(rec, mon)) == 4 else None,
                        5.0, 'four monitor statuses')
    assert [s.message for s in statuses] == ['monitor not active', 'normal operation',
                                             'monitor not active', 'normal operation']
    values = {kv.key: kv.value for kv in statuses[2].values}
    assert values['flag'] == '1' and values['resets'] == '1'


def test_a_new_writer_whose_matched_event_comes_after_its_samples_resets(ros, ns, cleanup,
                                                                         monkeypatch):
    """
    The matched event and the data are dispatched apart: the event may follow the samples.

    Estimates that resume after a gap, then a new writer's event within
    RESUMED_WINDOW: a restart. The same event after the window waits for the
    next gap; one while the stream goes on without a gap changes nothing.
    """
    _, mon = _setup(ros, ns)
    wall = [100.0]
    monkeypatch.setattr(monitor_module.time, 'monotonic', lambda: wall[0])
    monkeypatch.setattr(mon, '_store', lambda *args: None)  # the order is the subject here

    def sample(after):
        wall[0] += after
        mon.estimated_encoders_callback(b'')

    def matched():
        mon.estimates_matched_callback(
            types.SimpleNamespace(total_count=mon.estimate_publishers + 1))
    for _ in range(3):
        sample(0.001)
    sample(RESTART_GAP + 0.5)  # the old observer died; the new one's samples come first
    sample(0.001)
    assert mon.resets == 0
    matched()
    assert mon.resets == 1
    sample(0.001)
    sample(RESTART_GAP + 0.5)
    for _ in range(int(RESUMED_WINDOW / 0.1) + 10):  # the stream goes on past the window:
        sample(0.1)
    matched()  # an event this late is not that writer's
    assert mon.resets == 1 and mon._new_writer  # the rule of the next gap decides
    sample(0.001)  # the stream goes on...
    matched()  # ...and a writer appears, no gap for RESUMED_WINDOW: not a restart
    sample(0.001)
    assert mon.resets == 1 and not mon._new_writer


def test_a_monitor_behind_the_loop_restarts_on_unanswered_samples(ros, ns, cleanup,
                                                                  monkeypatch):
    """
    A monitor that runs behind the loop sees the dead observer's gap shortened by its backlog.

    The stamps show it all the same: a new writer whose first estimate comes
    more than RESTART_SKIP sample periods after the last one (the samples the
    dead observer did not answer) is a restart even 1 ms of wall time later; a
    writer that appears beside a stream that lost one sample is not.
    """
    _, mon = _setup(ros, ns, dt=DT)
    wall = [100.0]
    monkeypatch.setattr(monitor_module.time, 'monotonic', lambda: wall[0])
    monkeypatch.setattr(mon, '_store', lambda *args: None)  # the order is the subject here

    def sample(k):
        wall[0] += 0.001  # the backlog: callbacks 1 ms apart, whatever the stamps
        msg = joint_state(stamp_from_ns(stamp_ns(k, DT)), JOINTS, [0.0, 0.0])
        mon.estimated_encoders_callback(serialize_message(msg))

    def matched():
        mon.estimates_matched_callback(
            types.SimpleNamespace(total_count=mon.estimate_publishers + 1))
    for k in range(4):
        sample(k)
    matched()
    sample(4 + RESTART_SKIP - 1)  # RESTART_SKIP periods on: some samples lost, not a pause
    assert mon.resets == 0 and not mon._new_writer
    matched()
    sample(4 + 2 * RESTART_SKIP)  # more than RESTART_SKIP periods on: the dead observer's
    assert mon.resets == 1
    sample(5 + 2 * RESTART_SKIP)
    sample(6 + 4 * RESTART_SKIP)  # the samples first, then the event: the same
    matched()
    assert mon.resets == 2


def test_stray_estimate_does_not_reset(ros, ns, cleanup):
    """One estimate stamped far back (any process can send it) is dropped: no reset."""
    rec, mon = _setup(ros, ns, **{'monitor.threshold': 0.01, 'monitor.dwell': 0.003})
    measured = np.tile([0.3, -0.2], (12, 1))
    estimated = measured + 0.01
    later = 5_000_000_000
    core = Monitor(0.01, 0.003)
    flags = _feed(rec, rec.estimated, range(6), measured, estimated, later)
    assert flags[-1] == 2
    rec.estimated.publish(joint_state(stamp_from_ns(0), JOINTS, [9.0, 9.0]))
    rec.measured.publish(joint_state(stamp_from_ns(0), JOINTS, [9.0, 9.0]))
    flags = _feed(rec, rec.estimated, range(6, 12), measured, estimated, later)
    assert flags == [2] * 6 and mon.resets == 0
    assert mon.unconfirmed_jumps == 2
    expected = _expected_flags(core, range(12), measured, estimated, later)
    assert [m.data for m in rec.get('flag')] == expected


def test_time_jump_back_resets_to_flag_1(ros, ns, cleanup):
    """A looping replay: the stamps go back in time; the monitor starts over from flag 1."""
    rec, mon = _setup(ros, ns, **{'monitor.threshold': 0.01, 'monitor.dwell': 0.003,
                                  'restart_confirm': 3})
    measured = np.tile([0.3, -0.2], (8, 1))
    estimated = measured + 0.01
    later = 5_000_000_000  # the first pass at t = 5 s
    core = Monitor(0.01, 0.003)
    flags = _feed(rec, rec.estimated, range(8), measured, estimated, later)
    assert flags == _expected_flags(core, range(8), measured, estimated, later)
    assert flags[-1] == 2 and mon.resets == 0
    # the replay starts over at t = 0: more than 1 s back, confirmed by the third sample
    _publish_pairs(rec, rec.estimated, range(2), measured, estimated)
    core.reset()
    flags = _feed(rec, rec.estimated, range(2, 8), measured, estimated)
    assert flags == _expected_flags(core, range(2, 8), measured, estimated)
    assert flags[0] == 1 and flags[-1] == 2 and mon.resets == 1
    assert mon.samples == 14 and mon.stale == 0


@pytest.mark.parametrize('name, value, reason', [
    ('monitor.threshold', 0.0, 'monitor.threshold: must be > 0'),
    ('monitor.threshold', -1.0, 'monitor.threshold'),
    ('monitor.threshold', math.nan, 'monitor.threshold'),
    ('monitor.dwell', -0.5, 'monitor.dwell'),
])
def test_invalid_parameter_updates_refused(ros, ns, cleanup, name, value, reason):
    rec, mon = _setup(ros, ns)
    client = ros.parameter_client(rec, mon)
    before = mon.get_parameter(name).value
    result = ros.result(client.set_parameters([Parameter(name, value=value)])).results[0]
    assert not result.successful
    assert reason in result.reason, result.reason
    assert mon.get_parameter(name).value == before
    assert (mon.monitor.threshold, mon.monitor.dwell) == (0.05, 1.5)


def test_live_threshold_change(ros, ns, cleanup):
    rec, mon = _setup(ros, ns)
    client = ros.parameter_client(rec, mon)
    result = ros.result(client.set_parameters([
        Parameter('monitor.threshold', value=0.2), Parameter('monitor.dwell', value=0.0)]))
    assert all(r.successful for r in result.results)
    assert (mon.monitor.threshold, mon.monitor.dwell) == (0.2, 0.0)
    rec.measured.publish(joint_state(stamp_from_ns(0), JOINTS, [0.1, 0.1]))
    rec.estimated.publish(joint_state(stamp_from_ns(0), JOINTS, [0.2, 0.1]))
    wait_for(lambda: rec.count('flag') == 1, 5.0, 'the flag')
    assert rec.get('flag')[0].data == 2  # eps = 0.01 < 0.2 with no dwell


def _executable(*ros_args):
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get('PYTHONPATH', ''))
    return subprocess.Popen(
        [sys.executable, '-m', 'flexarm_ros.nodes.monitor', '--ros-args', *ros_args],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_executable_stops_cleanly_on_sigint(ros, cleanup):
    proc = _executable('-r', '__ns:=/sigint_test')
    try:
        probe = ros.node('probe')
        wait_for(lambda: ('monitor', '/sigint_test') in probe.get_node_names_and_namespaces()
                 or proc.poll() is not None, 60.0, 'the monitor process')
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert 'Traceback' not in err, err


@pytest.mark.slow
def test_executable_refuses_invalid_parameters(ros):
    proc = _executable('-r', '__ns:=/invalid_test', '-p', 'monitor.threshold:=-1.0')
    try:
        _, err = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1
    assert 'invalid parameters' in err and 'monitor.threshold' in err


def test_residual_mode_publishes_the_residual_detector_only(ros, ns, cleanup):
    """Detector residual: d_hat and its flag, no paper outputs; a NaN command changes nothing."""
    rec = ros.add(Recorder(ros.context, {
        'eps': (Float64, 'monitor/epsilon', COMMAND_QOS),
        'flag': (UInt8, 'monitor/flag', COMMAND_QOS),
        'd': (JointState, 'monitor/disturbance', COMMAND_QOS),
        'rflag': (UInt8, 'monitor/residual_flag', COMMAND_QOS),
        'diag': (DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
    }, name='feeder', namespace=ns))
    pubs = {topic: rec.create_publisher(JointState, topic, qos) for topic, qos in (
        ('encoders', SENSOR_QOS), ('estimated_encoders', SENSOR_QOS),
        ('tip_deflection/stamped', SENSOR_QOS), ('torque_command', COMMAND_QOS))}
    mon = ros.add(MonitorNode(context=ros.context, namespace=ns, parameter_overrides=[
        Parameter('monitor.detector', value='residual')]))
    for pub in pubs.values():
        wait_for(lambda: pub.get_subscription_count() > 0, 5.0, pub.topic_name)
    for key in ('d', 'rflag'):
        wait_for(lambda: rec.subscriptions_by_key[key].get_publisher_count() > 0, 5.0, key)

    def send(k, command=(0.1, -0.05)):
        stamp = stamp_from_ns(k * 1_000_000)
        pubs['encoders'].publish(joint_state(stamp, JOINTS, position=[0.3, -0.2]))
        pubs['estimated_encoders'].publish(joint_state(stamp, JOINTS, position=[0.3, -0.2]))
        pubs['tip_deflection/stamped'].publish(joint_state(stamp, ['tip'], position=[0.0]))
        pubs['torque_command'].publish(joint_state(stamp, JOINTS, effort=list(command)))

    for k in range(50):
        send(k)
    wait_for(lambda: mon.residual_samples >= 50, 10.0, 'the residual detector to step')
    state = mon.residual.state.copy()
    send(50, command=(math.nan, 0.0))  # a bad command: logged, dropped, state kept
    wait_for(lambda: mon.rejected >= 1, 10.0, 'the bad command to be rejected')
    assert np.array_equal(mon.residual.state, state, equal_nan=True)
    for k in range(51, 60):
        send(k)
    # both topics: the flag of the last sample can reach the recorder after its d_hat
    wait_for(lambda: (mon.residual_samples >= 59 and rec.count('d') >= 59
                      and rec.count('rflag') >= 59), 10.0,
             'the detector to go on after the bad command')
    assert rec.count('rflag') == rec.count('d') and mon.samples >= 59
    assert rec.count('eps') == 0 and rec.count('flag') == 0  # the paper's outputs: none
    status = wait_for(lambda: [s for m in rec.get('diag') for s in m.status
                               if s.name == mon.status_name], 5.0, 'a status')
    assert status[-1].message.startswith('residual detector: ')
    assert {kv.key for kv in status[-1].values} >= {'residual_flag', 'residual_d1'}
