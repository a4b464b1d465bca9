"""Structure and sanity of the floor chains of ``bench/floor.py`` (no timing targets)."""

import math
import os
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, 'bench'))

import floor  # noqa: E402, I100 - bench/ is not a package

ROLES = ('plant', 'observer', 'controller')


def _children():
    """Pids of the live (not zombie) child processes of this process."""
    out = []
    for name in os.listdir('/proc'):
        if not name.isdigit():
            continue
        try:
            with open(f'/proc/{name}/stat', encoding='ascii') as stream:
                fields = stream.read().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == os.getpid() and fields[0] != 'Z':
            out.append(int(name))
    return out


def _check_common(result, steps, mode, before):
    assert result['chain'] == 'minimal'
    assert result['mode'] == mode
    assert result['steps'] == steps
    # a lockstep sample whose answer is 1 s late (a stalled process) is published again
    assert result['published'] == {'encoders': steps + result['timeouts']}
    assert result['stale'] == 0
    assert 0 < result['latency_p50_ms'] <= result['latency_p99_ms'] <= result['latency_max_ms']
    assert result['real_time_factor'] > 0
    assert set(result['cpu_ms_per_step']) == set(ROLES)
    assert all(v >= 0 for v in result['cpu_s_per_step'].values())
    # each hop answered what it received
    reports = result['reports']
    assert set(reports) == {'observer', 'controller'}
    for role in reports.values():
        (got,), (sent,) = role['received'].values(), role['published'].values()
        assert got == sent <= steps + result['timeouts']
    # none of the bench's processes is left (``before``: what earlier tests of this
    # process left, e.g. multiprocessing's resource tracker, under pytest-xdist)
    assert set(_children()) - before == set()


@pytest.mark.slow
def test_minimal_lockstep():
    before = set(_children())
    result = floor.run_floor('minimal', 'lockstep', steps=300, seconds=0.3)
    _check_common(result, 300, 'lockstep', before)
    assert result['steps_measured'] == 300 - result['warmup_steps'] == 270
    assert result['work_iters'] == floor.WORK_ITERS and result['work_us_fastest'] > 0
    # lockstep: every command came (a retry after a timeout counts once)
    assert result['missing_pct'] == 0.0
    assert result['reports']['controller']['published']['torque_command'] >= 300


@pytest.mark.slow
def test_minimal_realtime():
    # with a busy core, so that the test also sees that process cleaned up
    before = set(_children())
    result = floor.run_floor('minimal', 'realtime', seconds=1.0, warmup_s=0.2, busy=True)
    _check_common(result, 1000, 'realtime', before)
    assert result['busy'] is True
    assert result['steps_measured'] == 800
    for key in ('late_pct', 'missing_pct', 'late_or_missing_pct'):
        assert 0.0 <= result[key] <= 100.0, key
    assert math.isclose(result['late_or_missing_pct'],
                        result['late_pct'] + result['missing_pct'])


def test_stamp_patched_in_the_bytes():
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    for topic, cls in (('encoders', JointState), ('/clock', Clock)):
        buf = floor._message_bytes(topic)
        floor._STAMP.pack_into(buf, 4, 12, 345_000_000)
        msg = deserialize_message(bytes(buf), cls)
        stamp = msg.header.stamp if cls is JointState else msg.clock
        assert (stamp.sec, stamp.nanosec) == (12, 345_000_000)
    msg = deserialize_message(bytes(floor._message_bytes('sim/state')), JointState)
    assert list(msg.name) == ['joint1', 'joint2', 'mode1', 'mode2']
    assert (len(msg.position), len(msg.velocity), len(msg.effort)) == (4, 4, 0)


def test_stamp_decodes_to_the_sample():
    role = floor._Role.__new__(floor._Role)
    role.rate = 1000
    buf = floor._message_bytes('torque_command')
    for k in (1, 999, 1000, 12345):
        sec, rest = divmod(k, 1000)
        floor._STAMP.pack_into(buf, 4, sec, rest * 1_000_000)
        assert role.stamp(bytes(buf)) == k


def test_run_floor_rejects_bad_arguments():
    with pytest.raises(ValueError, match='chain'):
        floor.run_floor('tiny')
    with pytest.raises(ValueError, match='mode'):
        floor.run_floor('minimal', 'fast')
    with pytest.raises(ValueError, match='steps'):
        floor.run_floor('minimal', 'lockstep', steps=1)


def test_calibrated_work_scales():
    n = floor.calibrate_work(25.0)
    assert n >= 1
    assert floor.calibrate_work(0) == 0


class _FakeProcess:
    """What :func:`floor._wait_for` uses of a :class:`floor._Process`."""

    def __init__(self):
        self.finished = False
        self.tail = []
        self.proc = self

    def wait(self):
        return 0

    def stderr_tail(self):
        return ''


def test_exit_after_the_result_is_no_failure():
    # regression: the plant exits after its result while the caller waits for the
    # recorder's report; that exit was taken for an early one
    procs = {'plant': _FakeProcess(), 'recorder': _FakeProcess()}
    lines = floor.queue.Queue()
    lines.put(('plant', '{"event": "result", "steps": 3}\n'))
    events = floor._wait_for(lines, procs, lambda ev: any(e['event'] == 'result' for e in ev),
                             5.0)
    assert events[0]['role'] == 'plant'
    lines.put(('plant', None))
    lines.put(('recorder', '{"event": "report", "role": "recorder"}\n'))
    events = floor._wait_for(lines, procs, lambda ev: len(ev) == 1, 5.0)
    assert events[0]['event'] == 'report'
    # a process that exits before its result still fails the run
    lines.put(('recorder', None))
    procs['recorder'].finished = False
    with pytest.raises(floor.FloorError, match='recorder exited with 0 early'):
        floor._wait_for(lines, procs, lambda ev: False, 5.0)
