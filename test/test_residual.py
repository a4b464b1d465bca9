"""
The residual detector (:mod:`flexarm_ros.core.residual`) and the isolation (:mod:`~.isolation`).

The filter's Jacobian against finite differences of its field, the estimate
of a known disturbance in an offline run with ideal sensors, the series kernel
against the stateful detector, and the isolation's decisions on hand-built
sequences of the detector's outputs.
"""

import math

import numpy as np
import pytest

from flexarm_ros.core.isolation import (
    describe, isolation_series, Isolator, MIN_FIT, MIN_SLOPE, RATIO, RESULT_FIELDS)
from flexarm_ros.core.model import rigid_point_jacobian
from flexarm_ros.core.params import model_params, params_scalar
from flexarm_ros.core.residual import (
    _field, _jacobian, measurement_variances, N_AUG, residual_series, ResidualDetector, U_TAU)
from flexarm_ros.core.scenario import scenario_from_dict
from flexarm_ros.core.simulator import Simulation

P = params_scalar(model_params())
#: The detector's settings of config/flexarm.yaml.
THRESHOLDS = np.array([0.008, 0.012])
DWELL = 0.05
ACTIVATION = 2.0
#: The ideal profile's torque limits: none.
LIMIT = np.zeros(2)
RELATIVE = 0.1
ELASTIC = np.array([0.01, 0.0])
Q_VEL = 1e-3
Q_DIST = 1e-3
DT = 1e-3
#: A 4 s run from the paper's initial state, ideal sensors (the default profile).
BASE = {'name': 'residual', 'duration': 5.0, 'dt': DT,
        'initial_state': ['pi/8', '-pi/8', 0.01, 0, 'pi/20', 0, 0, 0]}
BIAS = {'type': 'actuator_fault', 'start': 3.0, 'end': None, 'motor': 1, 'mode': 'bias',
        'bias': 0.2}


def _augmented_field(z, u):
    out = np.zeros(N_AUG)
    _field(z, u, P, out[:8])  # the d rows: d_dot = 0
    return out


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_jacobian_equals_finite_differences_of_the_field(seed):
    rng = np.random.default_rng(seed)
    z = np.concatenate([rng.uniform(-1.0, 1.0, 2), rng.uniform(-0.05, 0.05, 2),
                        rng.uniform(-2.0, 2.0, 2), rng.uniform(-1.0, 1.0, 2),
                        rng.uniform(-0.5, 0.5, 2)])
    u = rng.uniform(-2.0, 2.0, 2)
    a = _jacobian(z, u, P)
    num = np.empty((N_AUG, N_AUG))
    for k in range(N_AUG):
        h = 1e-6 * max(1.0, abs(z[k]))
        zp, zm = z.copy(), z.copy()
        zp[k] += h
        zm[k] -= h
        num[:, k] = (_augmented_field(zp, u) - _augmented_field(zm, u)) / (2.0 * h)
    # central differences: O(h^2) truncation and O(eps |f| / h) rounding, both << 1e-5
    scale = np.maximum(1.0, np.abs(num))
    assert np.max(np.abs(a - num) / scale) < 1e-5
    assert np.all(a[8:] == 0.0) and np.array_equal(a[:4, 4:8], np.eye(4))


def _run(events, **monitor):
    scenario = scenario_from_dict(dict(BASE, events=events,
                                       monitor=dict(detector='residual', **monitor)))
    assert scenario.sensors.encoder_cpr == 0 and scenario.sensors.tip_noise_std == 0.0
    assert np.array_equal(measurement_variances(0, 0.0), np.full(3, 1e-10))
    return Simulation.from_scenario(scenario).run()


def _switches(series):
    flag = series['residual_flag']
    idx = np.flatnonzero(np.diff(flag)) + 1
    return [(int(flag[i - 1]), int(flag[i])) for i in idx], series['t'][idx]


@pytest.mark.parametrize('noise', [Q_DIST, 0.1])
def test_exact_model_without_event_stays_normal(noise):
    series = _run([], residual_disturbance_noise=noise)
    switches, _ = _switches(series)
    assert switches == [(1, 2)] and series['residual_flag'][-1] == 2
    assert len(series['isolation']) == 0


def test_motor_bias_is_estimated_within_half_a_second():
    """
    A constant 0.2 N m on motor 1 from t = 3 s: ``d_hat -> (0.2, 0)`` by t = 3.5 s.

    With ideal sensors (the 1e-5 rad measurement floor) the filter may let
    ``d`` move fast: ``residual_disturbance_noise`` 0.1 N^2 m^2/s instead of
    the default 1e-3 (tuned for 14-bit encoders, where it takes seconds:
    0.063 N m left 0.5 s after the step). Measured max |d_hat - (0.2, 0)| over 3.5-5 s:
    (1.0e-5, 2.1e-5) N m; 1e-4 leaves a 5x margin, and d_hat is within
    5e-7 N m of zero before the bias (the margin 1e-5: 20x).

    The bounds are the constant and command parts only (``residual_elastic``
    0): the bias makes this loop whip its forearm by 4.8 s, and the elastic
    term (:func:`test_elastic_term_is_the_low_passed_modal_force_of_the_estimate`)
    would then widen the bound on joint 1 past 0.2 N m and clear the flag.
    """
    series = _run([BIAS], residual_disturbance_noise=0.1, residual_elastic=[0.0, 0.0])
    t, d = series['t'], series['disturbance']
    after = t >= 3.5
    assert np.max(np.abs(d[after] - [0.2, 0.0])) < 1e-4
    before = (t >= 1.0) & (t < 3.0)
    assert np.max(np.abs(d[before])) < 1e-5
    switches, times = _switches(series)
    assert switches == [(1, 2), (2, 3)] and times[0] >= ACTIVATION
    assert 3.0 < times[1] < 3.0 + 0.2
    true = series['u_motor'] + series['u_ext'] - series['u']
    assert np.allclose(true[after], [0.2, 0.0], atol=1e-12)


def _detector():
    return ResidualDetector(P, THRESHOLDS, DWELL, measurement_variances(0, 0.0), Q_VEL, Q_DIST,
                            RELATIVE, ACTIVATION, LIMIT, ELASTIC)


def test_series_equals_the_stateful_detector_step_by_step():
    series = _run([BIAS])
    t, y, u = series['t'], series['y'], series['u']
    n = t.shape[0]
    d = np.full((n, 2), np.nan)
    stat = np.full(n, np.nan)
    bound = np.full((n, 2), np.nan)
    flag = np.zeros(n, dtype=np.int8)
    done = residual_series(t, y, u, DT, measurement_variances(0, 0.0), Q_VEL, Q_DIST,
                           THRESHOLDS, RELATIVE, ELASTIC, DWELL, ACTIVATION, LIMIT, P, d, stat,
                           bound, flag)
    assert done == n
    # the simulator runs the same kernel with the config's settings
    assert np.array_equal(d, series['disturbance']) and np.array_equal(flag,
                                                                       series['residual_flag'])
    det = _detector()
    for k in range(n):
        assert det.update(y[k], u[k], t[k], DT) == flag[k]
        assert np.array_equal(det.out, np.r_[d[k], stat[k], bound[k]]), k
    assert det.flag == flag[-1]


def test_elastic_term_is_the_low_passed_modal_force_of_the_estimate():
    """
    The bounds grow by ``elastic_i m_bar``; the filter and ``d_hat`` do not change.

    ``m_bar`` is checked against the same low-pass of ``|k_1 delta_1| +
    |k_2 delta_2|`` computed from the plant's true modal coordinates: with
    exact sensors the estimate follows them (within 2 % of the level, or
    1e-3 N m, measured 0.15 % of levels up to 3 after 3 s of the nominal
    run), once the filter's start is over.
    """
    series = _run([], residual_elastic=[0.0, 0.0])
    t, y, u = series['t'], series['y'], series['u']
    n = t.shape[0]
    outs = {}
    for elastic in ((0.0, 0.0), (0.03, 0.02)):
        arrays = (np.full((n, 2), np.nan), np.full(n, np.nan), np.full((n, 2), np.nan),
                  np.zeros(n, dtype=np.int8))
        assert residual_series(t, y, u, DT, measurement_variances(0, 0.0), Q_VEL, Q_DIST,
                               THRESHOLDS, RELATIVE, np.array(elastic), DWELL, ACTIVATION,
                               LIMIT, P, *arrays) == n
        outs[elastic] = arrays
    d0, s0, b0, _ = outs[0.0, 0.0]
    d1, s1, b1, _ = outs[0.03, 0.02]
    assert np.array_equal(d0, d1) and np.array_equal(b0, series['residual_bound'])
    growth = b1 - b0
    assert np.all(growth >= 0.0) and np.all(s1 <= s0)
    m_bar = growth[:, 0] / 0.03
    assert np.allclose(growth[:, 1] / 0.02, m_bar, rtol=1e-9, atol=1e-12)
    x = series['x']
    level = np.abs(P.k1 * x[:, 2]) + np.abs(P.k2 * x[:, 3])
    ref = np.empty(n)
    a = DT / U_TAU
    ref[0] = level[0]
    for k in range(1, n):
        ref[k] = ref[k - 1] + a * (level[k] - ref[k - 1])
    late = t > 3.0
    assert np.max(ref[late]) > 0.05  # the modes are excited: the check is not on zeros
    assert np.all(np.abs(m_bar[late] - ref[late]) < 0.02 * ref[late] + 1e-3)


@pytest.mark.parametrize('bad', ['y', 'u'])
def test_non_finite_input_raises_and_keeps_the_state(bad):
    det = _detector()
    y, u = np.array([0.3, -0.2, 0.01]), np.array([0.5, -0.1])
    for k in range(20):
        det.update(y, u, k * DT, DT)
    state, out = det.state.copy(), det.out.copy()
    ybad, ubad = y.copy(), u.copy()
    (ybad if bad == 'y' else ubad)[1] = math.nan
    with pytest.raises(ValueError, match='non-finite'):
        det.update(ybad, ubad, 20 * DT, DT)
    (ybad if bad == 'y' else ubad)[1] = math.inf
    with pytest.raises(ValueError, match='non-finite'):
        det.update(ybad, ubad, 20 * DT, DT)
    assert np.array_equal(det.state, state, equal_nan=True) and np.array_equal(det.out, out)
    # the series kernel stops at the sample
    yy, uu = np.tile(y, (5, 1)), np.tile(u, (5, 1))
    (yy if bad == 'y' else uu)[3, 0] = math.nan
    flag = np.zeros(5, dtype=np.int8)
    args = (np.full((5, 2), np.nan), np.full(5, np.nan), np.full((5, 2), np.nan), flag)
    assert residual_series(np.arange(5) * DT, yy, uu, DT, det.r_var, Q_VEL, Q_DIST,
                           THRESHOLDS, RELATIVE, ELASTIC, DWELL, ACTIVATION, LIMIT, P,
                           *args) == 3
    assert flag.tolist()[3:] == [0, 0]


# ----------------------------------------------------------------------------
# Isolation on hand-built sequences

WINDOW = 0.3
#: Samples: 0.2 s normal (stat 0.5), the exceedance at 0.2 s (flag 2 for the
#: dwell, then 3 from 0.25 s) to 1.0 s, then normal again.
N = 1200
T = np.arange(N) * DT
START, SWITCH, BACK = 200, 250, 1000


def _sequence(d):
    """Flag and statistic around a disturbance ``d`` (N, 2) present from START to BACK."""
    flag = np.full(N, 2, dtype=np.int8)
    flag[:50] = 1
    flag[SWITCH:BACK] = 3
    stat = np.full(N, 0.5)
    stat[START:BACK] = 5.0
    d = np.array(d, dtype=float)
    d[:START] = 0.0
    d[BACK:] = 0.0
    return flag, stat, d


def _isolate(d, u, y):
    """Return the series kernel's rows, the samples the Isolator decided at, the Isolator."""
    flag, stat, d = _sequence(d)
    rows = isolation_series(T, flag, stat, d, u, y, WINDOW, THRESHOLDS, RATIO, MIN_SLOPE,
                            MIN_FIT, P)
    iso = Isolator(P, THRESHOLDS, WINDOW)
    decided = [iso.update(flag[k], stat[k], d[k], u[k], y[k], T[k]) for k in range(N)]
    steps = np.flatnonzero(decided)
    return rows, steps, iso


def _single(d, u, y=None):
    y = np.tile([0.4, -0.3, 0.0], (N, 1)) if y is None else y
    rows, steps, iso = _isolate(d, u, y)
    assert len(rows) == 1 and steps.tolist() == [START + int(round(WINDOW / DT))]
    row = dict(zip(RESULT_FIELDS, rows[0]))
    # the decision comes when the window (from the exceedance at 0.2 s) is full
    assert row['window_start'] == T[START] and row['time'] == pytest.approx(0.2 + WINDOW)
    # ... and is cleared when the flag returns to 2
    assert iso.result['decided'] == 0.0
    return row


def _command():
    return np.c_[1.0 + 0.5 * np.sin(2 * np.pi * 3 * T), 0.4 * np.cos(2 * np.pi * 2 * T)]


def test_joint_1_constant_torque_is_joint_1_not_following_the_command():
    d = np.tile([0.3, 0.0], (N, 1))
    row = _single(d, _command())
    assert row['class'] == 3 and row['motor'] == 1 and row['link'] == 1
    assert row['follows'] == 0.0 and math.isnan(row['efficiency'])
    assert row['torque_1'] == pytest.approx(0.3, abs=1e-12)
    assert row['force_x'] == pytest.approx(0.3 / P.l1, abs=1e-12)


def test_joint_1_torque_following_the_command_hints_a_loss_of_motor_1():
    u = _command()
    d = np.c_[-0.9 * u[:, 0], np.zeros(N)]
    row = _single(d, u)
    # one direction with a link-1 contact: the class is joint 1, the time course the hint
    assert row['class'] == 3 and row['motor'] == 1 and row['follows'] == 1.0
    assert row['efficiency'] == pytest.approx(0.1, abs=1e-9)
    assert 'efficiency 0.10' in describe(row) and 'follows' in describe(row)


def test_stuck_motor_1_follows_the_command_without_efficiency():
    u = _command()
    d = np.c_[u[START, 0] - u[:, 0], np.zeros(N)]
    row = _single(d, u)
    assert row['class'] == 3 and row['follows'] == 1.0 and math.isnan(row['efficiency'])
    assert 'stuck' in describe(row)


def test_joint_2_torque_following_the_command_is_a_loss_of_motor_2():
    u = _command()
    d = np.c_[np.zeros(N), -0.5 * u[:, 1]]
    row = _single(d, u)
    assert row['class'] == 1 and row['motor'] == 2 and row['follows'] == 1.0
    assert row['efficiency'] == pytest.approx(0.5, abs=1e-9)


def test_joint_2_constant_torque_is_motor_2():
    d = np.tile([0.0, -0.2], (N, 1))
    row = _single(d, _command())
    assert row['class'] == 1 and row['motor'] == 2 and row['follows'] == 0.0
    assert row['torque_2'] == pytest.approx(-0.2, abs=1e-12)


def test_both_joints_is_a_collision_on_link_2_with_the_tip_force():
    thc = np.array([0.4, -0.3])
    force = np.array([1.5, -2.0])
    jac = rigid_point_jacobian(thc, 2, 1.0, P)
    d = np.tile(jac.T @ force, (N, 1))
    y = np.tile([thc[0], thc[1], 0.0], (N, 1))
    row = _single(d, _command(), y)
    assert row['class'] == 2 and row['link'] == 2
    assert abs(row['force_x'] - force[0]) < 1e-9 and abs(row['force_y'] - force[1]) < 1e-9


def test_no_decision_before_the_window_is_full():
    d = np.tile([0.3, 0.0], (N, 1))
    flag, stat, d = _sequence(d)
    y = np.tile([0.4, -0.3, 0.0], (N, 1))
    u = _command()
    cut = START + int(round(WINDOW / DT))  # the sample that fills the window
    iso = Isolator(P, THRESHOLDS, WINDOW)
    for k in range(cut):
        assert not iso.update(flag[k], stat[k], d[k], u[k], y[k], T[k])
        assert iso.result['decided'] == 0.0
    assert iso.update(flag[cut], stat[cut], d[cut], u[cut], y[cut], T[cut])
    assert len(isolation_series(T[:cut], flag[:cut], stat[:cut], d[:cut], u[:cut], y[:cut],
                                WINDOW, THRESHOLDS, RATIO, MIN_SLOPE, MIN_FIT, P)) == 0
    # held while the flag stays 3, cleared at the first sample of flag 2
    for k in range(cut + 1, BACK):
        assert not iso.update(flag[k], stat[k], d[k], u[k], y[k], T[k])
        assert iso.result['decided'] == 1.0
    iso.update(flag[BACK], stat[BACK], d[BACK], u[BACK], y[BACK], T[BACK])
    assert iso.result['decided'] == 0.0


def test_a_saturated_motor_is_not_a_disturbance():
    """The plant clips the commands at the torque limits; the detector clips them too."""
    data = dict(BASE, events=[], monitor={'detector': 'residual'},
                sensors={'profile': 'ideal', 'torque_limit': [0.05, 0.05]})
    sc = scenario_from_dict(data)
    series = Simulation.from_scenario(sc).run()
    t, u = series['t'], series['u']
    saturated = np.abs(u) > 0.05
    assert saturated[t > 2.5].any()  # the limit binds after the activation
    d, flag = series['disturbance'], series['residual_flag']
    # the filter's start transient decays (1.5e-4 N m left at 3.5 s, measured)
    assert np.max(np.abs(d[t > 3.5])) < 1e-3 and set(flag[t > 3.5].tolist()) == {2}
    assert 3 not in flag
    # without the limit the detector sees the clipped torque as a disturbance
    det = ResidualDetector(P, THRESHOLDS, DWELL, measurement_variances(0, 0.0), Q_VEL, Q_DIST,
                           RELATIVE, ACTIVATION, elastic=ELASTIC)
    est = np.array([det.update(series['y'][k], u[k], t[k], DT) and det.disturbance
                    for k in range(t.shape[0])])
    k = np.flatnonzero(saturated[:, 0] & (t > 3.5))[-1]
    assert abs(est[k, 0]) > 0.01  # a hundred times the clipped detector's


def test_configure_takes_every_setting_and_keeps_the_filter():
    det = _detector()
    y, u = np.array([0.3, -0.2, 0.01]), np.array([0.5, -0.1])
    for k in range(20):
        det.update(y, u, k * DT, DT)
    state = det.state.copy()
    other = ResidualDetector(P, 2 * THRESHOLDS, 0.3, 2 * measurement_variances(0, 0.0),
                             2 * Q_VEL, 2 * Q_DIST, 0.2, 1.0, (1.0, 0.5), (0.02, 0.01))
    det.configure(other)
    for name in ResidualDetector.SETTINGS:
        assert np.array_equal(getattr(det, name), getattr(other, name)), name
    assert np.array_equal(det.state, state, equal_nan=True)
