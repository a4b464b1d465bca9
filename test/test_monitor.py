"""
The anomaly monitor (``flexarm_ros.core.monitor``) on synthetic epsilon sequences.

Samples come every ``dt = 1e-3`` s at ``t_k = k dt``. The switching rules of
eq. (23): 1->2 and 3->2 need eps below the threshold for ``dwell`` seconds
without interruption, 2->3 needs it above for ``dwell`` seconds, there is no
1->3. A run of ``n = dwell / dt`` further samples after its first one
completes the dwell. Equality with the threshold is neither below
(``eps < threshold``) nor above (``eps > threshold``).
"""

import math

import numpy as np
import pytest

from flexarm_ros.core.monitor import (ACTIVE, ANOMALY, FLAG_NAMES, Monitor, monitor_epsilon,
                                      monitor_update, NOT_ACTIVE)

DT = 1e-3
THR = 0.05
LOW = 0.01
HIGH = 0.2


def run(eps, flag0=NOT_ACTIVE, dwell=1.5, threshold=THR, k0=0):
    """Feed ``eps`` at times ``(k0 + k) dt``; return the flag after each sample and the state."""
    state = np.array([float(flag0), np.nan])
    flags = np.empty(len(eps), dtype=int)
    for k, e in enumerate(eps):
        flags[k] = monitor_update(state, float(e), (k0 + k) * DT, threshold, dwell)
        assert flags[k] == int(state[0])
    return flags, state


def first_index(flags, flag):
    idx = np.flatnonzero(flags == flag)
    return int(idx[0]) if idx.size else None


def steps(dwell):
    return int(round(dwell / DT))


DWELLS = [0.001, 0.01, 0.25, 1.5]


def test_flag_names():
    assert (NOT_ACTIVE, ACTIVE, ANOMALY) == (1, 2, 3)
    assert set(FLAG_NAMES) == {1, 2, 3}


@pytest.mark.parametrize('dwell', DWELLS)
@pytest.mark.parametrize('start', [0, 200, 1234])
def test_not_active_to_normal_after_exactly_dwell(dwell, start):
    n = steps(dwell)
    eps = np.r_[np.full(start, HIGH), np.full(n + 50, LOW)]
    flags, state = run(eps, dwell=dwell)
    assert first_index(flags, ACTIVE) == start + n
    assert np.all(flags[:start + n] == NOT_ACTIVE)
    assert np.all(flags[start + n:] == ACTIVE)
    assert math.isnan(state[1])


@pytest.mark.parametrize('dwell', DWELLS[1:])
@pytest.mark.parametrize('flag0', [NOT_ACTIVE, ANOMALY])
def test_dwell_reset_by_one_sample_above(dwell, flag0):
    n = steps(dwell)
    cut = n // 2
    eps = np.full(3 * n + 10, LOW)
    eps[cut] = HIGH          # one interruption in the middle of the first run
    flags, _ = run(eps, flag0=flag0, dwell=dwell)
    # the run restarts at the sample after the interruption
    assert first_index(flags, ACTIVE) == cut + 1 + n
    assert np.all(flags[:cut + 1 + n] == flag0)


@pytest.mark.parametrize('dwell', DWELLS)
def test_normal_to_anomaly_after_dwell_above(dwell):
    n = steps(dwell)
    start = 300
    eps = np.r_[np.full(start, LOW), np.full(n + 20, HIGH)]
    flags, _ = run(eps, flag0=ACTIVE, dwell=dwell)
    assert first_index(flags, ANOMALY) == start + n
    assert np.all(flags[:start + n] == ACTIVE)
    assert np.all(flags[start + n:] == ANOMALY)


@pytest.mark.parametrize('dwell', DWELLS[1:])
def test_anomaly_dwell_reset_by_one_sample_below(dwell):
    n = steps(dwell)
    cut = n // 3
    eps = np.full(3 * n, HIGH)
    eps[cut] = LOW
    flags, _ = run(eps, flag0=ACTIVE, dwell=dwell)
    assert first_index(flags, ANOMALY) == cut + 1 + n


@pytest.mark.parametrize('dwell', DWELLS)
def test_anomaly_back_to_normal(dwell):
    n = steps(dwell)
    start = 77
    eps = np.r_[np.full(start, HIGH), np.full(n + 5, LOW)]
    flags, _ = run(eps, flag0=ANOMALY, dwell=dwell)
    assert first_index(flags, ACTIVE) == start + n
    assert np.all(flags[:start + n] == ANOMALY)


def test_full_cycle_1_2_3_2():
    n = steps(1.5)
    eps = np.r_[np.full(100, HIGH), np.full(n + 100, LOW), np.full(n + 100, HIGH),
                np.full(n + 100, LOW)]
    flags, _ = run(eps, dwell=1.5)
    changes = [int(flags[0])] + [int(f) for f, g in zip(flags[1:], flags[:-1]) if f != g]
    assert changes == [1, 2, 3, 2]
    np.testing.assert_array_equal(np.flatnonzero(np.diff(flags)) + 1,
                                  [100 + n, 100 + n + 100 + n, 100 + 2 * (n + 100) + n])


@pytest.mark.parametrize('dwell', [0.0, 0.01, 1.5])
def test_never_not_active_to_anomaly(dwell):
    eps = np.full(100000, 10.0)       # 100 s far above the threshold
    flags, state = run(eps, dwell=dwell)
    assert np.all(flags == NOT_ACTIVE)
    assert math.isnan(state[1])


def test_dwell_zero_switches_immediately():
    eps = [HIGH, HIGH, LOW, HIGH, LOW, LOW, HIGH]
    flags, _ = run(eps, dwell=0.0)
    np.testing.assert_array_equal(flags, [1, 1, 2, 3, 2, 2, 3])


@pytest.mark.parametrize('flag0', [NOT_ACTIVE, ACTIVE, ANOMALY])
def test_eps_equal_threshold_is_neither_below_nor_above(flag0):
    # equal samples never switch, not even with dwell 0
    for dwell in (0.0, 0.01):
        flags, state = run(np.full(1000, THR), flag0=flag0, dwell=dwell)
        assert np.all(flags == flag0)
        assert math.isnan(state[1])


@pytest.mark.parametrize('flag0, run_eps', [(NOT_ACTIVE, LOW), (ANOMALY, LOW), (ACTIVE, HIGH)])
def test_eps_equal_threshold_interrupts_the_run(flag0, run_eps):
    n = steps(0.01)
    eps = np.full(3 * n, run_eps)
    eps[4] = THR
    flags, _ = run(eps, flag0=flag0, dwell=0.01)
    target = ANOMALY if flag0 == ACTIVE else ACTIVE
    assert first_index(flags, target) == 5 + n


def test_just_off_threshold_counts():
    below = np.nextafter(THR, 0.0)
    above = np.nextafter(THR, 1.0)
    assert run([below], dwell=0.0)[0][0] == ACTIVE
    assert run([above], flag0=ACTIVE, dwell=0.0)[0][0] == ANOMALY
    assert run([above], flag0=ANOMALY, dwell=0.0)[0][0] == ANOMALY


def test_run_start_recorded():
    state = np.array([1.0, np.nan])
    monitor_update(state, LOW, 0.2, THR, 1.5)
    assert state[0] == 1.0 and state[1] == pytest.approx(0.2)
    monitor_update(state, LOW, 0.3, THR, 1.5)
    assert state[1] == pytest.approx(0.2)
    monitor_update(state, HIGH, 0.4, THR, 1.5)
    assert math.isnan(state[1])


# ----------------------------------------------------------------------------
# monitor_epsilon and the Monitor class

@pytest.mark.parametrize('meas, hat', [
    ((0.1, -0.2), (0.0, 0.0)),
    ((1.0, 2.0), (1.5, 1.0, 9.0, 9.0)),      # the estimate may carry the rates
    ((-0.3, 0.4), (-0.3, 0.4)),
])
def test_monitor_epsilon(meas, hat):
    expected = (meas[0] - hat[0]) ** 2 + (meas[1] - hat[1]) ** 2
    got = monitor_epsilon(np.asarray(meas, float), np.asarray(hat, float))
    assert got == pytest.approx(expected, rel=1e-15, abs=1e-300)


def test_monitor_class_sequence():
    mon = Monitor(threshold=THR, dwell=1.5)
    assert mon.flag == NOT_ACTIVE and math.isnan(mon.epsilon)
    n = steps(1.5)
    flags = []
    for k in range(n + 10):
        d = 0.3 if k < 5 else 0.01                # eps 0.09 then 1e-4
        eps, flag = mon.update((d, 0.0), (0.0, 0.0, 0.0, 0.0), k * DT)
        assert eps == pytest.approx(d * d)
        assert mon.epsilon == eps
        flags.append(flag)
    assert flags.index(ACTIVE) == 5 + n
    mon.reset()
    assert mon.flag == NOT_ACTIVE and math.isnan(mon.epsilon) and math.isnan(mon.state[1])


@pytest.mark.parametrize('kwargs, match', [
    ({'threshold': 0.0}, r'^threshold: must be a finite number > 0'),
    ({'threshold': -0.05}, r'^threshold: must be a finite number > 0'),
    ({'threshold': np.nan}, r'^threshold: must be a finite number > 0'),
    ({'threshold': np.inf}, r'^threshold: must be a finite number > 0'),
    ({'dwell': -1e-3}, r'^dwell: must be a finite number >= 0'),
    ({'dwell': np.nan}, r'^dwell: must be a finite number >= 0'),
    ({'dwell': np.inf}, r'^dwell: must be a finite number >= 0'),
])
def test_monitor_rejects_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Monitor(**kwargs)


def test_monitor_accepts_zero_dwell():
    assert Monitor(dwell=0.0).dwell == 0.0


@pytest.mark.parametrize('meas, hat', [
    ((np.nan, 0.0), (0.0, 0.0)),
    ((0.0, 0.0), (0.0, np.inf)),
    ((1e200, 0.0), (-1e200, 0.0)),           # overflows to inf
])
def test_monitor_rejects_non_finite_eps(meas, hat):
    mon = Monitor(dwell=0.01)
    mon.update((0.0, 0.0), (0.0, 0.0), 0.0)    # starts a below-threshold run
    state, eps = mon.state.copy(), mon.epsilon
    with pytest.raises(ValueError, match=r'^epsilon: non-finite sample'):
        mon.update(meas, hat, 0.001)
    np.testing.assert_array_equal(mon.state, state)
    assert mon.epsilon == eps
