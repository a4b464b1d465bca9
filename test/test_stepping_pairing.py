"""The core's stepping and pairing logic: CommandGate, stuck torques, StampBuffer, StreamGuard."""

import math

import numpy as np
import pytest

from flexarm_ros.core.pairing import ACCEPT, HOLD, RESTART, StampBuffer, StreamGuard
from flexarm_ros.core.perturbations import Fault, fault_table
from flexarm_ros.core.stepping import carry_stuck_torques, CommandGate, LatencyMeter

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

DT = 1e-3
MS = 1_000_000


def test_gate_applies_the_command_of_each_sample_and_holds_a_missing_one():
    gate = CommandGate(DT, max_ahead=5)
    gate.advance_to(0)
    assert not gate.ready()
    assert gate.offer(0, (1.0, 2.0)) == 'accepted'
    assert gate.offer(1 * MS, (3.0, 4.0)) == 'accepted'  # the next one, early: kept
    assert gate.ready()
    u, on_time = gate.take()
    assert on_time and list(u) == [1.0, 2.0]
    gate.advance_to(1)
    u, on_time = gate.take()
    assert on_time and list(u) == [3.0, 4.0]
    gate.advance_to(2)
    u, on_time = gate.take()  # none for sample 2: the held command
    assert not on_time and list(u) == [3.0, 4.0]
    assert gate.counts['commands_on_time'] == 2 and gate.counts['commands_missed'] == 1


def test_gate_refuses_stale_and_far_future_commands_and_changes_nothing():
    gate = CommandGate(DT, max_ahead=5)
    gate.advance_to(10)
    assert gate.offer(9 * MS, (9.0, 9.0)) == 'stale'
    assert gate.offer(16 * MS, (9.0, 9.0)) == 'future'
    assert gate.offer(100_000 * 10 ** 9, (9.0, 9.0)) == 'future'  # the probe's 100000 s
    assert gate.offer(15 * MS, (5.0, 5.0)) == 'accepted'  # max_ahead samples ahead
    u, on_time = gate.take()
    assert not on_time and list(u) == [0.0, 0.0]
    assert gate.counts['stale_commands'] == 1 and gate.counts['future_commands'] == 2


def test_gate_zeroes_the_torque_once_the_held_command_is_older_than_the_timeout():
    gate = CommandGate(DT, max_ahead=5, command_timeout=0.003)
    gate.advance_to(0)
    gate.offer(0, (1.0, 1.0))
    gate.take()
    for k in range(1, 4):
        gate.advance_to(k)
        u, _ = gate.take()
        assert list(u) == [1.0, 1.0] and not gate.timed_out
    gate.advance_to(4)
    u, _ = gate.take()
    assert list(u) == [0.0, 0.0] and gate.timed_out
    assert gate.counts['command_timeouts'] == 1
    gate.advance_to(5)
    gate.offer(5 * MS, (2.0, 2.0))
    u, on_time = gate.take()
    assert on_time and list(u) == [2.0, 2.0] and not gate.timed_out


@pytest.mark.parametrize('kwargs', [{'dt': 0.0}, {'dt': DT, 'max_ahead': 0}])
def test_gate_refuses_bad_settings(kwargs):
    with pytest.raises(ValueError):
        CommandGate(**kwargs)


def test_stuck_torque_carried_to_the_same_fault_only():
    old = fault_table([Fault(1, 'stuck', 1.0, math.inf), Fault(2, 'stuck', 2.0, math.inf)])
    old[0, 5] = 0.7  # the torque the first fault recorded
    new = fault_table([Fault(1, 'stuck', 1.0, 3.0), Fault(2, 'stuck', 2.5, math.inf)])
    carry_stuck_torques(old, new)
    assert new[0, 5] == 0.7  # same fault, new end
    assert np.isnan(new[1, 5])  # another start: a new fault


def test_latency_meter_files_the_first_answer_of_each_sample():
    dt = 1e-3
    meter = LatencyMeter(dt)
    rng = np.random.default_rng(3)
    lat = rng.exponential(4e-4, 5000)
    for k, value in enumerate(lat):
        meter.sent(k, 10.0 + k * dt)
        ns = round((k + 1) * dt * 1e9)
        assert meter.answered(ns, 10.0 + k * dt + value) == pytest.approx(value, abs=1e-12)
        assert meter.answered(ns, 11.0 + k * dt) is None  # a second copy is not counted
    assert meter.samples == 5000
    assert meter.late == int(np.sum(lat > dt))
    for q in (50, 99):
        # the upper edge of the 10 us bin that holds the exact percentile
        exact = np.percentile(lat, q, method='inverted_cdf')
        assert exact <= meter.percentile(q) <= exact + 1e-5 + 1e-12
    summary = meter.summary()
    assert summary['latency_samples'] == 5000
    assert summary['latency_max_ms'] == pytest.approx(1e3 * lat.max())
    assert summary['latency_p99_ms'] == pytest.approx(1e3 * meter.percentile(99))


def test_latency_meter_overflow_unknown_samples_and_bad_input():
    meter = LatencyMeter(1e-3, max_s=0.01)
    assert math.isnan(meter.percentile(50))
    assert meter.answered(5_000_000, 1.0) is None  # sample 4 was never sent
    meter.sent(0, 0.0)
    meter.answered(1_000_000, 0.3)  # beyond max_s: the overflow bin, the exact max kept
    assert meter.percentile(99) == pytest.approx(0.3)
    for k in range(1, 5000):
        meter.sent(k, float(k))
    assert meter.answered(2_000_000, 2.0) is None  # sample 1 fell out of the window
    with pytest.raises(ValueError):
        meter.percentile(101)
    with pytest.raises(ValueError):
        LatencyMeter(0.0)
    with pytest.raises(ValueError):
        LatencyMeter(1e-3, bin_s=0.2, max_s=0.1)


def test_stamp_buffer_pairs_by_stamp_and_bounds_its_size():
    buf = StampBuffer(('a', 'b'), max_pending=3)
    buf.put('a', 2, 'a2')
    buf.put('a', 1, 'a1')
    buf.put('b', 1, 'b1')
    assert buf.complete(('a', 'b')) == [1] and buf.newest_complete(('a',)) == 2
    for ns in (3, 4, 5):
        buf.put('a', ns, ns)
    assert not buf.has('a', 1) and buf.has('a', 5)  # the oldest went
    buf.drop_before(5)
    assert len(buf) == 1 and buf.get('a', 5) == 5 and buf.pop('a', 5) == 5


def test_guard_accepts_the_running_stream_and_drops_a_stray_sample():
    guard = StreamGuard(jump=1000, confirm=3)
    assert [guard.check(ns) for ns in (0, 10, 20)] == [ACCEPT] * 3
    assert guard.check(5000) == HOLD  # far ahead
    assert guard.check(30) == ACCEPT  # the running stream goes on
    assert guard.check(-5000) == HOLD  # far back
    assert guard.check(40) == ACCEPT
    assert guard.unconfirmed == 2 and guard.restarts == 0 and guard.newest == 40


def test_guard_confirms_a_restart_that_persists():
    guard = StreamGuard(jump=1000, confirm=3)
    for ns in range(10_000, 10_100, 10):
        guard.check(ns)
    assert [guard.check(ns) for ns in (0, 10, 20, 30)] == [HOLD, HOLD, RESTART, ACCEPT]
    assert guard.restarts == 1 and guard.newest == 30


def test_guard_interleaved_candidates_never_confirm():
    guard = StreamGuard(jump=1000, confirm=2)
    guard.check(50_000)
    verdicts = [guard.check(ns) for ns in (0, 100_000, 10, 100_010)]
    assert verdicts == [HOLD] * 4 and guard.restarts == 0
