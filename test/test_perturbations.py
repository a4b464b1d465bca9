"""
Actuator faults, collisions (``flexarm_ros.core.perturbations``) and sensors (``sensors``).

Collision mappings are checked against Jacobians written by hand: the paper's
``u_ext = J_P(th_c)^T F`` of the rigid arm posed at the clamped angles, and the
full generalized force ``J_P(q)^T F`` of the deformed point.
"""

import math

import numpy as np
import pytest

from flexarm_ros.core.model import plant_rhs, point_jacobian
from flexarm_ros.core.params import model_params, params_scalar
from flexarm_ros.core.perturbations import (active_collisions, apply_faults, Collision,
                                            collision_force, collision_table, Fault,
                                            FAULT_MODES, fault_table, MAPPINGS,
                                            PerturbationSet)
from flexarm_ros.core.plant import Plant, plant_step
from flexarm_ros.core.sensors import PROFILES, quantize, saturate, sense, SensorModel

P = params_scalar(model_params())  # the kernels' one parameter type (compiled once)
L1, L2 = 0.3, 0.7
A1, A2 = 5.74, 11.64
PHI1E, PHI2E = -1.446, 1.369
G = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, A1], [0.0, A2]])
INF = math.inf


# ----------------------------------------------------------------------------
# Faults

def faults(*items):
    return fault_table(list(items))


U = np.array([2.0, -3.0])


@pytest.mark.parametrize('motor', [1, 2])
@pytest.mark.parametrize('efficiency', [0.0, 0.1, 0.5, 1.0])
def test_fault_efficiency(motor, efficiency):
    table = faults(Fault(motor, 'efficiency', start=12.0, efficiency=efficiency))
    i = motor - 1
    np.testing.assert_array_equal(apply_faults(U, 11.999, table), U)
    out = apply_faults(U, 12.0, table)
    expected = U.copy()
    expected[i] = efficiency * U[i]
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(apply_faults(U, 1e6, table), expected)   # end = inf


@pytest.mark.parametrize('motor', [1, 2])
def test_fault_zero_and_bias(motor):
    i = motor - 1
    zero = faults(Fault(motor, 'zero', start=1.0, end=2.0))
    expected = U.copy()
    expected[i] = 0.0
    np.testing.assert_array_equal(apply_faults(U, 1.5, zero), expected)
    bias = faults(Fault(motor, 'bias', start=1.0, end=2.0, bias=-0.75))
    expected = U.copy()
    expected[i] = U[i] - 0.75
    np.testing.assert_array_equal(apply_faults(U, 1.5, bias), expected)


@pytest.mark.parametrize('motor', [1, 2])
def test_fault_stuck_records_first_delivered_torque(motor):
    i = motor - 1
    table = faults(Fault(motor, 'stuck', start=1.0, end=3.0))
    assert math.isnan(table[0, 5])
    np.testing.assert_array_equal(apply_faults(U, 0.5, table), U)
    assert math.isnan(table[0, 5])              # nothing recorded before the start
    first = np.array([0.7, -0.9])
    np.testing.assert_array_equal(apply_faults(first, 1.0, table), first)
    assert table[0, 5] == first[i]
    for t, u in ((1.5, np.array([5.0, 6.0])), (2.999, np.array([-4.0, 1.0]))):
        out = apply_faults(u, t, table)
        expected = u.copy()
        expected[i] = first[i]
        np.testing.assert_array_equal(out, expected)
    # after the window the motor follows the command again
    np.testing.assert_array_equal(apply_faults(U, 3.0, table), U)


def test_fault_stuck_after_earlier_rows():
    """The stuck torque is the one *delivered*: after the faults listed before it."""
    table = faults(Fault(1, 'efficiency', start=0.0, efficiency=0.5),
                   Fault(1, 'stuck', start=1.0))
    np.testing.assert_array_equal(apply_faults(U, 1.0, table), [1.0, -3.0])
    assert table[1, 5] == 1.0
    np.testing.assert_array_equal(apply_faults(np.array([8.0, 0.0]), 2.0, table), [1.0, 0.0])


def test_fault_stuck_through_the_plant_and_reset():
    pert = PerturbationSet(faults=[Fault(2, 'stuck', start=0.002)])
    plant = Plant(P, np.zeros(8), dt=1e-3, perturbations=pert)
    delivered = [plant.step((0.0, u)).u_motor[1] for u in (1.0, 2.0, 3.0, 4.0, 5.0)]
    # t = 0, 0.001 follow the command; at t = 0.002 the command 3.0 is recorded and held
    np.testing.assert_array_equal(delivered, [1.0, 2.0, 3.0, 3.0, 3.0])
    assert pert.fault_rows[0, 5] == 3.0
    pert.reset()
    assert math.isnan(pert.fault_rows[0, 5])


@pytest.mark.parametrize('start, end', [(0.0, 1.0), (2.5, 2.501), (10.0, INF)])
def test_fault_window_half_open(start, end):
    table = faults(Fault(1, 'zero', start=start, end=end))
    active = [t for t in (start - 1e-9, start, start + 1e-6, end - 1e-9, end, end + 1.0)
              if math.isfinite(t) and apply_faults(U, t, table)[0] == 0.0]
    expected = [t for t in (start - 1e-9, start, start + 1e-6, end - 1e-9, end, end + 1.0)
                if math.isfinite(t) and start <= t < end]
    assert active == expected


def test_fault_rows_and_tables():
    f = Fault(2, 'bias', start=1.0, end=2.0, bias=0.3)
    row = f.row()
    assert row[:5] == [1.0, 2.0, 1, FAULT_MODES['bias'], 0.3] and math.isnan(row[5])
    assert fault_table([]).shape == (0, 6)
    assert collision_table([]).shape == (0, 7)
    np.testing.assert_array_equal(apply_faults(U, 0.0, fault_table([])), U)
    assert FAULT_MODES == {'efficiency': 0, 'stuck': 1, 'zero': 2, 'bias': 3}
    assert MAPPINGS == {'paper': 0, 'full': 1}


def test_apply_faults_does_not_modify_command():
    u = U.copy()
    apply_faults(u, 5.0, faults(Fault(1, 'zero')))
    np.testing.assert_array_equal(u, U)


@pytest.mark.parametrize('kwargs, match', [
    ({'motor': 0}, r'^motor: expected 1 or 2'),
    ({'motor': 3}, r'^motor: expected 1 or 2'),
    ({'motor': 1, 'mode': 'broken'}, r'^mode: expected one of'),
    ({'motor': 1, 'mode': 'efficiency'}, r'^efficiency: expected a fraction in \[0, 1\]'),
    ({'motor': 1, 'efficiency': 1.5}, r'^efficiency: expected a fraction'),
    ({'motor': 1, 'efficiency': -0.1}, r'^efficiency: expected a fraction'),
    ({'motor': 1, 'efficiency': np.nan}, r'^efficiency: expected a fraction'),
    ({'motor': 1, 'mode': 'bias'}, r'^bias: expected a finite torque'),
    ({'motor': 1, 'mode': 'bias', 'bias': np.inf}, r'^bias: expected a finite torque'),
    ({'motor': 1, 'mode': 'bias', 'bias': np.nan}, r'^bias: expected a finite torque'),
    ({'motor': 1, 'mode': 'zero', 'start': -1.0}, r'^start: expected a finite time >= 0'),
    ({'motor': 1, 'mode': 'zero', 'start': np.inf}, r'^start: expected a finite time'),
    ({'motor': 1, 'mode': 'zero', 'start': 2.0, 'end': 2.0}, r'^end: must be after start'),
    ({'motor': 1, 'mode': 'zero', 'start': 2.0, 'end': 1.0}, r'^end: must be after start'),
    ({'motor': 1, 'mode': 'zero', 'end': np.nan}, r'^end: must be after start'),
])
def test_fault_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Fault(**kwargs)


# ----------------------------------------------------------------------------
# Collisions

def clamped(q):
    return np.array([q[0], q[1] + A1 * q[2] + A2 * q[3]])


def paper_u_ext(q, link, force):
    """u_ext = J_P(th_c)^T F for O1 (link 1 end) or O2e (link 2 end), rigid arm at th_c."""
    t1, t2 = clamped(q)
    fx, fy = force
    s1, c1 = math.sin(t1), math.cos(t1)
    s12, c12 = math.sin(t1 + t2), math.cos(t1 + t2)
    if link == 1:
        return np.array([L1 * (-s1 * fx + c1 * fy), 0.0])
    return np.array([(-L1 * s1 - L2 * s12) * fx + (L1 * c1 + L2 * c12) * fy,
                     -L2 * s12 * fx + L2 * c12 * fy])


def deformed_point(q, link):
    o1 = L1 * np.array([math.cos(q[0]), math.sin(q[0])])
    if link == 1:
        return o1
    a = q[0] + q[1]
    w = PHI1E * q[2] + PHI2E * q[3]
    return o1 + np.array([L2 * math.cos(a) - w * math.sin(a), L2 * math.sin(a) + w * math.cos(a)])


def full_tau(q, link, force, h=1e-6):
    """J_P(q)^T F with J_P the finite-difference Jacobian of the deformed O1 / O2e."""
    jac = np.empty((2, 4))
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        jac[:, k] = (deformed_point(q + e, link) - deformed_point(q - e, link)) / (2 * h)
    return jac.T @ np.asarray(force)


STATES = np.array([
    [math.pi / 8, -math.pi / 8, 0.01, 0.0, math.pi / 20, 0.0, 0.0, 0.0],
    [0.7, 1.2, -0.05, 0.03, 0.1, -0.2, 0.5, 0.3],
    [-2.0, 2.9, 0.2, -0.1, 0.0, 0.0, 0.0, 0.0],
])
FORCES = [(-1.0, -1.0), (2.5, -0.5)]


def collisions(*items):
    return collision_table(list(items))


@pytest.mark.parametrize('x', STATES, ids=['xC', 'x1', 'x2'])
@pytest.mark.parametrize('preset, link', [('O1', 1), ('O2e', 2)])
@pytest.mark.parametrize('force', FORCES)
def test_collision_paper_mapping(x, preset, link, force):
    table = collisions(Collision.preset(preset, force=force, start=0.0, end=1.0))
    mask = active_collisions(0.5, table)
    u_motor = np.array([0.3, -0.2])
    tau, u_ext = collision_force(x, u_motor, table, mask, P)
    expected = paper_u_ext(x[:4], link, force)
    np.testing.assert_allclose(u_ext, expected, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(tau, G @ (u_motor + expected), rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize('x', STATES, ids=['xC', 'x1', 'x2'])
@pytest.mark.parametrize('preset, link', [('O1', 1), ('O2e', 2)])
@pytest.mark.parametrize('force', FORCES)
def test_collision_full_mapping(x, preset, link, force):
    table = collisions(Collision.preset(preset, force=force, mapping='full'))
    mask = active_collisions(0.0, table)
    u_motor = np.array([0.3, -0.2])
    tau, u_ext = collision_force(x, u_motor, table, mask, P)
    np.testing.assert_array_equal(u_ext, [0.0, 0.0])
    np.testing.assert_allclose(tau, G @ u_motor + full_tau(x[:4], link, force),
                               rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize('link, s', [(1, 0.3), (2, 0.0), (2, 0.5), (2, 0.9)])
def test_collision_full_mapping_at_fractions(link, s):
    x = STATES[1]
    force = np.array([1.5, -2.0])
    table = collisions(Collision(link, s, force, mapping='full'))
    tau, _ = collision_force(x, np.zeros(2), table, active_collisions(0.0, table), P)
    np.testing.assert_allclose(tau, point_jacobian(x[:4], link, s, P).T @ force, rtol=1e-14,
                               atol=1e-15)


def test_collision_sum_of_active_ones():
    x = STATES[1]
    u_motor = np.array([0.4, 0.1])
    table = collisions(
        Collision.preset('O1', force=(-1.0, -1.0), start=10.0, end=12.0),
        Collision.preset('O2e', force=(0.5, 2.0), start=11.0, end=13.0, mapping='full'),
        Collision.preset('O2e', force=(3.0, 3.0), start=25.0, end=27.0),
    )
    np.testing.assert_array_equal(active_collisions(9.0, table), [False, False, False])
    np.testing.assert_array_equal(active_collisions(10.0, table), [True, False, False])
    np.testing.assert_array_equal(active_collisions(11.5, table), [True, True, False])
    np.testing.assert_array_equal(active_collisions(12.0, table), [False, True, False])
    np.testing.assert_array_equal(active_collisions(27.0, table), [False, False, False])
    tau, u_ext = collision_force(x, u_motor, table, active_collisions(11.5, table), P)
    u1 = paper_u_ext(x[:4], 1, (-1.0, -1.0))
    np.testing.assert_allclose(u_ext, u1, rtol=1e-13)
    np.testing.assert_allclose(tau, G @ (u_motor + u1) + full_tau(x[:4], 2, (0.5, 2.0)),
                               rtol=1e-8, atol=1e-9)
    tau0, u_ext0 = collision_force(x, u_motor, table, active_collisions(0.0, table), P)
    np.testing.assert_array_equal(u_ext0, [0.0, 0.0])
    np.testing.assert_allclose(tau0, G @ u_motor, rtol=1e-15)


@pytest.mark.parametrize('mapping', ['paper', 'full'])
def test_plant_step_applies_collisions(mapping):
    """plant_step integrates the field with the collision force re-evaluated at each stage."""
    x = STATES[1]
    u = np.array([0.2, -0.1])
    table = collisions(Collision.preset('O2e', force=(-1.0, 2.0), start=0.0, end=1.0,
                                        mapping=mapping))
    dt = 1e-3

    def f(z):
        if mapping == 'paper':
            tau = G @ (u + paper_u_ext(z[:4], 2, (-1.0, 2.0)))
        else:
            tau = G @ u + point_jacobian(z[:4], 2, 1.0, P).T @ np.array([-1.0, 2.0])
        return plant_rhs(z, tau, P)

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    expected = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    xn, u_motor, u_ext = plant_step(x, u, 0.5, dt, fault_table([]), table, np.zeros(2), 0, P)
    np.testing.assert_allclose(xn, expected, rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(u_motor, u)
    np.testing.assert_allclose(u_ext, paper_u_ext(x[:4], 2, (-1.0, 2.0)) if mapping == 'paper'
                               else np.zeros(2), rtol=1e-13, atol=1e-15)


def test_collision_row_and_presets():
    c = Collision.preset('O2e', force=(-1.0, -1.0), start=25.0, end=27.0)
    assert c.row() == [25.0, 27.0, 2.0, 1.0, -1.0, -1.0, 0.0]
    assert Collision.preset('O1').row()[2:4] == [1.0, 1.0]
    assert Collision(2, 0.5, (1.0, 0.0), mapping='full').row()[6] == 1.0


@pytest.mark.parametrize('args, kwargs, match', [
    ((0,), {}, r'^link: expected 1 or 2'),
    ((3,), {}, r'^link: expected 1 or 2'),
    ((1, -0.1), {}, r'^position: expected a fraction in \[0, 1\]'),
    ((2, 1.1), {}, r'^position: expected a fraction'),
    ((2,), {'mapping': 'rigid'}, r'^mapping: expected one of'),
    ((2,), {'force': (1.0, 2.0, 3.0)}, r'^force: expected 2 finite numbers'),
    ((2,), {'force': (np.nan, 0.0)}, r'^force: expected 2 finite numbers'),
    ((2,), {'start': -1.0}, r'^start: expected a finite time >= 0'),
    ((2,), {'start': 5.0, 'end': 4.0}, r'^end: must be after start'),
])
def test_collision_validation(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        Collision(*args, **kwargs)


def test_collision_preset_validation():
    with pytest.raises(ValueError, match=r'^preset: expected one of'):
        Collision.preset('O3')


# ----------------------------------------------------------------------------
# Sensors

STEP = 2.0 * math.pi / 16384


@pytest.mark.parametrize('angle, expected', [
    (0.0, 0.0), (0.49 * STEP, 0.0), (0.51 * STEP, STEP), (-0.51 * STEP, -STEP),
    (-0.49 * STEP, 0.0), (3.0 * STEP, 3.0 * STEP), (1000.4 * STEP, 1000.0 * STEP),
    (-1000.6 * STEP, -1001.0 * STEP),
])
def test_quantize(angle, expected):
    assert quantize(angle, 16384) == pytest.approx(expected, rel=1e-12, abs=1e-18)


def test_quantize_properties():
    angles = np.random.default_rng(0).uniform(-10.0, 10.0, 500)
    for cpr in (1024, 16384):
        step = 2.0 * math.pi / cpr
        for a in angles:
            qa = quantize(a, cpr)
            assert abs(qa - a) <= 0.5 * step * (1 + 1e-9)
            counts = qa / step
            assert abs(counts - round(counts)) < 1e-6
            assert quantize(qa, cpr) == pytest.approx(qa, rel=1e-12, abs=1e-15)
    for a in angles[:20]:
        assert quantize(a, 0) == a
        assert quantize(a, -5) == a


@pytest.mark.parametrize('u, limit, expected', [
    ((12.0, -7.0), (10.0, 5.0), (10.0, -5.0)),
    ((-12.0, 7.0), (10.0, 5.0), (-10.0, 5.0)),
    ((3.0, -2.0), (10.0, 5.0), (3.0, -2.0)),
    ((12.0, -7.0), (0.0, 0.0), (12.0, -7.0)),     # zero limit: none
    ((12.0, -7.0), (0.0, 5.0), (12.0, -5.0)),
])
def test_saturate(u, limit, expected):
    u = np.asarray(u, dtype=float)
    u0 = u.copy()
    np.testing.assert_array_equal(saturate(u, np.asarray(limit, float)), expected)
    np.testing.assert_array_equal(u, u0)


@pytest.mark.parametrize('cpr', [0, 4096, 16384])
@pytest.mark.parametrize('noise', [0.0, 1e-4, -3e-3])
def test_sense(cpr, noise):
    x = STATES[1]
    thc1 = x[0]
    thc2 = x[1] + A1 * x[2] + A2 * x[3]
    ytip = (PHI1E / L2 - A1) * x[2] + (PHI2E / L2 - A2) * x[3]
    if cpr:
        step = 2.0 * math.pi / cpr
        thc1 = math.floor(thc1 / step + 0.5) * step
        thc2 = math.floor(thc2 / step + 0.5) * step
    np.testing.assert_allclose(sense(x, noise, cpr, P), [thc1, thc2, ytip + noise],
                               rtol=1e-13, atol=1e-15)


def test_sensor_model_ideal_has_no_noise():
    sm = SensorModel('ideal')
    np.testing.assert_array_equal(sm.noise(5), np.zeros(5))
    assert sm.encoder_cpr == 0
    np.testing.assert_array_equal(sm.torque_limit, [0.0, 0.0])


@pytest.mark.parametrize('seed', [0, 7, 12345])
def test_sensor_noise_reproducible_by_seed(seed):
    a = SensorModel('realistic', seed=seed)
    b = SensorModel('realistic', seed=seed)
    np.testing.assert_array_equal(a.noise(100), b.noise(100))
    a.reset()
    c = SensorModel('realistic', seed=seed)
    np.testing.assert_array_equal(a.noise(10), c.noise(10))
    d = SensorModel('realistic', seed=seed + 1)
    assert not np.array_equal(SensorModel('realistic', seed=seed).noise(10), d.noise(10))


@pytest.mark.parametrize('n', [1, 2, 7, 1000])
@pytest.mark.parametrize('std', [1e-4, 0.5])
def test_sensor_noise_block_equals_single_draws(n, std):
    """Drawing n samples at once equals n draws of 1 (the simulator and the nodes rely on it)."""
    block = SensorModel('realistic', tip_noise_std=std, seed=3).noise(n)
    single = SensorModel('realistic', tip_noise_std=std, seed=3)
    ones = np.array([single.noise(1)[0] for _ in range(n)])
    np.testing.assert_array_equal(block, ones)
    # and any split of the block into chunks
    chunked = SensorModel('realistic', tip_noise_std=std, seed=3)
    cut = n // 3
    np.testing.assert_array_equal(np.r_[chunked.noise(cut), chunked.noise(n - cut)], block)


def test_sensor_noise_statistics():
    s = SensorModel('realistic', seed=1).noise(40000)
    assert abs(np.mean(s)) < 4 * 1e-4 / math.sqrt(40000)
    assert np.std(s) == pytest.approx(1e-4, rel=0.03)


def test_plant_measure_uses_the_sequence():
    sm = SensorModel('realistic', encoder_cpr=0, seed=9)
    plant = Plant(P, STATES[1], sensors=sm)
    ys = [plant.measure()[2] for _ in range(4)]
    noise = SensorModel('realistic', seed=9).noise(4)
    ytip = (PHI1E / L2 - A1) * STATES[1][2] + (PHI2E / L2 - A2) * STATES[1][3]
    np.testing.assert_allclose(ys, ytip + noise, rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize('args, kwargs, match', [
    (('noisy',), {}, r'^sensors\.profile: expected one of'),
    (('ideal',), {'gain': 1.0}, r'^sensors\.gain: unknown key'),
    (('ideal',), {'encoder_cpr': -1}, r'^sensors: encoder_cpr, tip_noise_std'),
    (('ideal',), {'tip_noise_std': -1e-4}, r'^sensors: encoder_cpr'),
    (('ideal',), {'torque_limit': (1.0, -1.0)}, r'^sensors: encoder_cpr'),
    (('ideal',), {'command_timeout': -0.1}, r'^sensors: encoder_cpr'),
])
def test_sensor_model_validation(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        SensorModel(*args, **kwargs)


def test_profiles():
    assert set(PROFILES) == {'ideal', 'realistic'}
    sm = SensorModel('realistic')
    assert sm.encoder_cpr == 16384 and sm.tip_noise_std == 1e-4
    np.testing.assert_array_equal(sm.torque_limit, [10.0, 5.0])
