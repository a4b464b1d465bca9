"""
Invariants and unit checks of the Flexarm model (``flexarm_ros.core.model``).

Every reference value is computed here, independently of the module: the
matrices B, K, D, G and the outputs are assembled from the numbers and the
formulas of ``docs/flexarm-model.md``, derivatives are checked against
central finite differences, and the energy is integrated with the plant's
RK4 from several initial states.
"""

import math

import numpy as np
import pytest

from flexarm_ros.core import model
from flexarm_ros.core._jit import njit
from flexarm_ros.core.integrators import INTEGRATORS
from flexarm_ros.core.params import FlexarmParams, model_params, params_scalar
from flexarm_ros.core.plant import plant_step

# Numbers of the model note (De Luca et al., CDC 1990), SI units.
NOTE = {
    'l1': 0.3, 'l2': 0.7, 'J1': 0.447, 'J2': 0.303,
    'h1': 0.336, 'h2': 0.126, 'h3': 0.195,
    'dphi10': 5.74, 'dphi20': 11.64, 'phi1e': -1.446, 'phi2e': 1.369,
    'f1': 4.716, 'f2': 14.395, 'zeta1': 0.07, 'zeta2': 0.03,
}
W1 = 2.0 * math.pi * NOTE['f1']
W2 = 2.0 * math.pi * NOTE['f2']

P = params_scalar(model_params())  # the kernels' one parameter type (compiled once)
#: The same parameters as the named tuple the public wrapper FlexarmModel takes.
PT = model_params()
P_UNDAMPED = params_scalar(model_params(zeta1=0.0, zeta2=0.0))
NO_FAULTS = np.zeros((0, 6))
NO_COLLISIONS = np.zeros((0, 7))
NO_LIMIT = np.zeros(2)


# ----------------------------------------------------------------------------
# The model written out from the note.

def note_B(q):
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    hd = NOTE['h1'] * q[2] + NOTE['h2'] * q[3]
    j1, j2, h1, h2, h3 = (NOTE[k] for k in ('J1', 'J2', 'h1', 'h2', 'h3'))
    b12 = j2 + h3 * c2 - hd * s2
    return np.array([
        [j1 + j2 + 2 * h3 * c2 - 2 * hd * s2, b12, h1 * c2, h2 * c2],
        [b12, j2, 0.0, 0.0],
        [h1 * c2, 0.0, 1.0, 0.0],
        [h2 * c2, 0.0, 0.0, 1.0],
    ])


def note_c(q, qd):
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    h1, h2, h3 = NOTE['h1'], NOTE['h2'], NOTE['h3']
    hd = h1 * q[2] + h2 * q[3]
    a = h3 * s2 + hd * c2
    t1, t2, d1, d2 = qd
    return np.array([
        -(2 * t1 * t2 + t2 ** 2) * a - 2 * (t1 + t2) * (h1 * d1 + h2 * d2) * s2,
        t1 ** 2 * a,
        t1 ** 2 * h1 * s2,
        t1 ** 2 * h2 * s2,
    ])


def note_K():
    return np.diag([0.0, 0.0, W1 ** 2, W2 ** 2])


def note_D(zeta1=NOTE['zeta1'], zeta2=NOTE['zeta2']):
    return np.diag([0.0, 0.0, 2 * zeta1 * W1, 2 * zeta2 * W2])


def note_G():
    return np.array([[1.0, 0.0], [0.0, 1.0], [0.0, NOTE['dphi10']], [0.0, NOTE['dphi20']]])


def note_outputs(x):
    th1, th2, d1, d2 = x[:4]
    return np.array([
        th1,
        th2 + NOTE['dphi10'] * d1 + NOTE['dphi20'] * d2,
        (NOTE['phi1e'] / NOTE['l2'] - NOTE['dphi10']) * d1
        + (NOTE['phi2e'] / NOTE['l2'] - NOTE['dphi20']) * d2,
    ])


def note_energy(xs):
    """Energy 1/2 qd^T B qd + 1/2 q^T K q of a state (8,) or of states (n, 8)."""
    xs = np.atleast_2d(xs)
    c2, s2 = np.cos(xs[:, 1]), np.sin(xs[:, 1])
    hd = NOTE['h1'] * xs[:, 2] + NOTE['h2'] * xs[:, 3]
    n = len(xs)
    b = np.zeros((n, 4, 4))
    b[:, 0, 0] = NOTE['J1'] + NOTE['J2'] + 2 * NOTE['h3'] * c2 - 2 * hd * s2
    b[:, 0, 1] = b[:, 1, 0] = NOTE['J2'] + NOTE['h3'] * c2 - hd * s2
    b[:, 0, 2] = b[:, 2, 0] = NOTE['h1'] * c2
    b[:, 0, 3] = b[:, 3, 0] = NOTE['h2'] * c2
    b[:, 1, 1] = NOTE['J2']
    b[:, 2, 2] = b[:, 3, 3] = 1.0
    qd = xs[:, 4:]
    kin = 0.5 * np.einsum('ni,nij,nj->n', qd, b, qd)
    return kin + 0.5 * (W1 ** 2 * xs[:, 2] ** 2 + W2 ** 2 * xs[:, 3] ** 2)


def random_states(n, seed):
    """``n`` states: theta in [-pi, pi], |delta| <= 0.5, rates up to 3 rad/s."""
    rng = np.random.default_rng(seed)
    x = np.empty((n, 8))
    x[:, 0:2] = rng.uniform(-math.pi, math.pi, (n, 2))
    x[:, 2:4] = rng.uniform(-0.5, 0.5, (n, 2))
    x[:, 4:8] = rng.uniform(-3.0, 3.0, (n, 4))
    return x


def fd_jacobian(f, x, h=1e-6):
    """Central finite-difference Jacobian of ``f`` at ``x`` (any output shape)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def assert_jacobian(jac, jac_fd, rtol=1e-6):
    scale = max(1.0, float(np.max(np.abs(jac_fd))))
    np.testing.assert_allclose(jac, jac_fd, rtol=rtol, atol=rtol * scale)


STATES = random_states(200, seed=1)
FEW = STATES[:12]


# ----------------------------------------------------------------------------
# Parameters.

def test_params_match_note():
    for key in ('l1', 'l2', 'J1', 'J2', 'h1', 'h2', 'h3', 'dphi10', 'dphi20', 'phi1e',
                'phi2e'):
        assert getattr(P, key) == pytest.approx(NOTE[key], rel=1e-15), key
    np.testing.assert_allclose([P.k1, P.k2], [W1 ** 2, W2 ** 2], rtol=1e-14)
    np.testing.assert_allclose([P.d1, P.d2], np.diag(note_D())[2:], rtol=1e-14)
    np.testing.assert_array_equal([P_UNDAMPED.d1, P_UNDAMPED.d2], [0.0, 0.0])


# ----------------------------------------------------------------------------
# Inertia matrix and its derivatives.

def test_mass_matrix_symmetric_positive_definite():
    assert len(STATES) >= 200
    for x in STATES:
        b = model.mass_matrix(x[:4], P)
        np.testing.assert_array_equal(b, b.T)
        np.testing.assert_allclose(b, note_B(x[:4]), rtol=1e-14, atol=1e-15)
        eig = np.linalg.eigvalsh(b)
        assert eig[0] > 0.0, (x, eig)
        np.linalg.cholesky(b)


@pytest.mark.parametrize('x', FEW, ids=[f's{i}' for i in range(len(FEW))])
def test_mass_matrix_derivative_finite_differences(x):
    db = model.mass_matrix_derivative(x[:4], P)
    assert db.shape == (4, 4, 4)
    # fd_jacobian stacks d/dq_k on the last axis: (4, 4, k) -> (k, 4, 4)
    db_fd = np.moveaxis(fd_jacobian(note_B, x[:4]), -1, 0)
    np.testing.assert_allclose(db, db_fd, rtol=1e-7, atol=1e-9)
    for k in range(4):
        np.testing.assert_array_equal(db[k], db[k].T)


def christoffel_matrix(q, qd):
    """C(q, qd) with C_ij = sum_k Gamma_ijk qd_k, Gamma from dB = mass_matrix_derivative."""
    db = model.mass_matrix_derivative(q, P)     # db[k, i, j] = dB_ij / dq_k
    dbdq = np.transpose(db, (1, 2, 0))            # dbdq[i, j, k] = dB_ij / dq_k
    gamma = 0.5 * (dbdq + np.transpose(dbdq, (0, 2, 1)) - np.transpose(dbdq, (2, 0, 1)))
    return np.einsum('ijk,k->ij', gamma, qd)


@pytest.mark.parametrize('x', FEW, ids=[f's{i}' for i in range(len(FEW))])
def test_coriolis_is_christoffel(x):
    q, qd = x[:4], x[4:]
    cmat = christoffel_matrix(q, qd)
    c = model.coriolis(q, qd, P)
    np.testing.assert_allclose(c, cmat @ qd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(c, note_c(q, qd), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('x', FEW, ids=[f's{i}' for i in range(len(FEW))])
def test_bdot_minus_two_c_skew_symmetric(x):
    q, qd = x[:4], x[4:]
    db = model.mass_matrix_derivative(q, P)
    bdot = np.einsum('kij,k->ij', db, qd)
    n = bdot - 2.0 * christoffel_matrix(q, qd)
    np.testing.assert_allclose(n + n.T, np.zeros((4, 4)), atol=1e-12)
    # Bdot really is dB/dt along the motion.
    np.testing.assert_allclose(
        bdot, (note_B(q + 1e-6 * qd) - note_B(q - 1e-6 * qd)) / 2e-6, atol=1e-8)


@pytest.mark.parametrize('x', FEW, ids=[f's{i}' for i in range(len(FEW))])
def test_coriolis_jacobian_finite_differences(x):
    q, qd = x[:4], x[4:]
    dcq, dcv = model.coriolis_jacobian(q, qd, P)
    assert_jacobian(dcq, fd_jacobian(lambda z: note_c(z, qd), q))
    assert_jacobian(dcv, fd_jacobian(lambda z: note_c(q, z), qd))


# ----------------------------------------------------------------------------
# Forward dynamics.

@pytest.mark.parametrize('x', FEW, ids=[f's{i}' for i in range(len(FEW))])
@pytest.mark.parametrize('u', [(0.0, 0.0), (1.3, -0.7)], ids=['u0', 'u1'])
def test_accel_matches_linear_solve(x, u):
    q, qd = x[:4], x[4:]
    tau = note_G() @ np.asarray(u)
    tau_ext = np.array([0.2, -0.1, 0.05, 0.3])
    for t in (tau, tau + tau_ext):
        rhs = t - note_c(q, qd) - note_K() @ q - note_D() @ qd
        expected = np.linalg.solve(note_B(q), rhs)
        np.testing.assert_allclose(model.accel(q, qd, t, P), expected, rtol=1e-10, atol=1e-10)
        xdot = model.plant_rhs(x, t, P)
        np.testing.assert_array_equal(xdot[:4], qd)
        np.testing.assert_allclose(xdot[4:], expected, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize('x', FEW[:6], ids=[f's{i}' for i in range(6)])
def test_solve_mass_vector_and_matrix(x):
    q = x[:4]
    rng = np.random.default_rng(7)
    r = rng.normal(size=4)
    rm = rng.normal(size=(4, 8))
    b = note_B(q)
    np.testing.assert_allclose(model.solve_mass(q, r, P), np.linalg.solve(b, r),
                               rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(model.solve_mass(q, rm, P), np.linalg.solve(b, rm),
                               rtol=1e-11, atol=1e-12)


def test_input_matrix_and_generalized_input():
    np.testing.assert_array_equal(model.input_matrix(P), note_G())
    u = np.array([0.4, -1.7])
    np.testing.assert_allclose(model.generalized_input(u, P), note_G() @ u, rtol=1e-15)


DTAU = np.random.default_rng(3).normal(scale=2.0, size=(4, 8))


@pytest.mark.parametrize('x', FEW[:8], ids=[f's{i}' for i in range(8)])
@pytest.mark.parametrize('with_dtau', [False, True], ids=['dtau0', 'dtau'])
def test_accel_jacobian_finite_differences(x, with_dtau):
    tau0 = np.array([0.3, -0.2, 0.1, 0.4])
    dtau = DTAU if with_dtau else np.zeros((4, 8))

    def tau_of(z):
        return tau0 + dtau @ (z - x)

    def qdd_of(z):
        return model.accel(z[:4], z[4:], tau_of(z), P)

    qdd, jac = model.accel_jacobian(x[:4], x[4:], tau0, dtau, P)
    np.testing.assert_allclose(qdd, model.accel(x[:4], x[4:], tau0, P), rtol=1e-14)
    assert jac.shape == (4, 8)
    assert_jacobian(jac, fd_jacobian(qdd_of, x))


# ----------------------------------------------------------------------------
# Energy.

@njit
def _integrate(x0, u, dt, n, faults, collisions, limit, integrator, p):
    """States (n + 1, 8) of ``n`` plant steps under the constant command ``u``."""
    out = np.empty((n + 1, 8))
    out[0] = x0
    x = x0.copy()
    for k in range(n):
        x, _, _ = plant_step(x, u, k * dt, dt, faults, collisions, limit, integrator, p)
        out[k + 1] = x
    return out


def integrate(x0, u, dt, n, p):
    """States (n + 1, 8) of ``n`` plant RK4 steps, the integrator's code passed as the nodes do."""
    return _integrate(np.asarray(x0, dtype=float), np.asarray(u, dtype=float), dt, n,
                      NO_FAULTS, NO_COLLISIONS, NO_LIMIT, INTEGRATORS['rk4'], p)


ENERGY_X0 = [
    (math.pi / 2, math.pi / 2, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01),
    (0.3, -0.5, 0.05, -0.02, 0.5, -0.3, 0.2, 0.1),
    (-2.0, 1.0, 0.0, 0.0, 2.0, -1.0, 0.0, 0.0),
    (1.0, 2.5, -0.2, 0.05, -1.0, 3.0, 1.0, -0.5),
]


def test_energy_matches_note():
    np.testing.assert_allclose([model.energy(x, P) for x in STATES], note_energy(STATES),
                               rtol=1e-13)


@pytest.mark.slow
@pytest.mark.parametrize('x0', ENERGY_X0, ids=[f'x{i}' for i in range(len(ENERGY_X0))])
def test_energy_conserved_without_damping(x0):
    xs = integrate(x0, (0.0, 0.0), 1e-4, 100000, P_UNDAMPED)
    e = note_energy(xs)
    assert e[0] > 0.0
    drift = np.max(np.abs(e - e[0])) / e[0]
    assert drift < 1e-6, drift


@pytest.mark.slow
@pytest.mark.parametrize('x0', ENERGY_X0, ids=[f'x{i}' for i in range(len(ENERGY_X0))])
def test_energy_never_increases_with_damping(x0):
    xs = integrate(x0, (0.0, 0.0), 1e-4, 50000, P)
    e = note_energy(xs)
    rise = np.diff(e) / e[:-1]
    assert np.max(rise) <= 1e-12, (np.argmax(rise), np.max(rise))
    assert e[-1] < e[0]


@pytest.mark.parametrize('x0', ENERGY_X0[:3], ids=[f'x{i}' for i in range(3)])
@pytest.mark.parametrize('u', [(0.8, -0.4), (-0.5, 1.2)], ids=['u0', 'u1'])
def test_power_balance(x0, u):
    h = 1e-4
    xs = integrate(x0, u, h, 10000, P)
    e = note_energy(xs)
    # fourth-order central difference of E along the trajectory
    de = (-e[4:] + 8 * e[3:-1] - 8 * e[1:-3] + e[:-4]) / (12 * h)
    mid = xs[2:-2]
    gu = note_G() @ np.asarray(u)
    power = mid[:, 4:] @ gu - np.einsum('ni,ij,nj->n', mid[:, 4:], note_D(), mid[:, 4:])
    np.testing.assert_allclose(de, power, rtol=0, atol=1e-7 * np.max(np.abs(power)))


# ----------------------------------------------------------------------------
# Outputs.

@pytest.mark.parametrize('x', FEW, ids=[f's{i}' for i in range(len(FEW))])
def test_outputs_eqs_4_5(x):
    np.testing.assert_allclose(model.outputs(x, P), note_outputs(x), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(model.output_matrix(P) @ x[:4], note_outputs(x),
                               rtol=1e-14, atol=1e-15)
    thc = model.clamped_angles(x, P)
    np.testing.assert_allclose(thc[:2], note_outputs(x)[:2], rtol=1e-14, atol=1e-15)
    # the clamped rates are the rates of the clamped angles
    xd = np.concatenate([x[4:], np.zeros(4)])
    np.testing.assert_allclose(thc[2:], (note_outputs(x + 1e-6 * xd)[:2]
                                         - note_outputs(x - 1e-6 * xd)[:2]) / 2e-6,
                               rtol=1e-8, atol=1e-8)


# ----------------------------------------------------------------------------
# Points of the arm.

def note_point(q, link, s):
    th1, th2, d1, d2 = q
    l1, l2 = NOTE['l1'], NOTE['l2']
    if link == 1:
        return s * l1 * np.array([math.cos(th1), math.sin(th1)])
    # quadratic mode shapes exact at the base slope and at the tip (model docstring)
    ph1 = NOTE['dphi10'] * l2 * s + (NOTE['phi1e'] - NOTE['dphi10'] * l2) * s ** 2
    ph2 = NOTE['dphi20'] * l2 * s + (NOTE['phi2e'] - NOTE['dphi20'] * l2) * s ** 2
    a = th1 + th2
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return (l1 * np.array([math.cos(th1), math.sin(th1)])
            + rot @ np.array([s * l2, ph1 * d1 + ph2 * d2]))


FRACTIONS = [0.0, 0.25, 0.5, 0.8, 1.0]


@pytest.mark.parametrize('x', FEW[:6], ids=[f's{i}' for i in range(6)])
@pytest.mark.parametrize('link', [1, 2])
@pytest.mark.parametrize('s', FRACTIONS)
def test_point_and_jacobian(x, link, s):
    q = x[:4]
    np.testing.assert_allclose(model.point(q, link, s, P), note_point(q, link, s),
                               rtol=1e-13, atol=1e-14)
    jac = model.point_jacobian(q, link, s, P)
    assert jac.shape == (2, 4)
    assert_jacobian(jac, fd_jacobian(lambda z: model.point(z, link, s, P), q), rtol=1e-8)
    assert_jacobian(jac, fd_jacobian(lambda z: note_point(z, link, s), q), rtol=1e-8)


@pytest.mark.parametrize('x', FEW[:6], ids=[f's{i}' for i in range(6)])
def test_elbow_and_tip(x):
    th1, th2 = x[0], x[1]
    l1, l2 = NOTE['l1'], NOTE['l2']
    o1 = l1 * np.array([math.cos(th1), math.sin(th1)])
    np.testing.assert_allclose(model.point(x[:4], 1, 1.0, P), o1, rtol=1e-14, atol=1e-15)
    q0 = np.array([th1, th2, 0.0, 0.0])
    tip0 = o1 + l2 * np.array([math.cos(th1 + th2), math.sin(th1 + th2)])
    np.testing.assert_allclose(model.point(q0, 2, 1.0, P), tip0, rtol=1e-14, atol=1e-15)
    # the deformed tip O2e = O1 + R(th1 + th2) (l2, phi1e d1 + phi2e d2)
    w = NOTE['phi1e'] * x[2] + NOTE['phi2e'] * x[3]
    a = th1 + th2
    o2e = o1 + np.array([l2 * math.cos(a) - w * math.sin(a), l2 * math.sin(a) + w * math.cos(a)])
    np.testing.assert_allclose(model.point(x[:4], 2, 1.0, P), o2e, rtol=1e-13, atol=1e-14)
    fm = model.FlexarmModel(PT)
    np.testing.assert_allclose(fm.elbow(x[:4]), o1, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(fm.tip(x[:4]), o2e, rtol=1e-13, atol=1e-14)


def note_rigid_point(thc, link, s):
    l1, l2 = NOTE['l1'], NOTE['l2']
    o = s * l1 if link == 1 else l1
    p = o * np.array([math.cos(thc[0]), math.sin(thc[0])])
    if link == 2:
        p = p + s * l2 * np.array([math.cos(thc[0] + thc[1]), math.sin(thc[0] + thc[1])])
    return p


@pytest.mark.parametrize('x', FEW[:6], ids=[f's{i}' for i in range(6)])
@pytest.mark.parametrize('link', [1, 2])
@pytest.mark.parametrize('s', FRACTIONS)
def test_rigid_point_jacobian(x, link, s):
    thc = x[:2].copy()
    np.testing.assert_allclose(model.rigid_point(thc, link, s, P), note_rigid_point(thc, link, s),
                               rtol=1e-14, atol=1e-15)
    jac = model.rigid_point_jacobian(thc, link, s, P)
    assert jac.shape == (2, 2)
    assert_jacobian(jac, fd_jacobian(lambda z: note_rigid_point(z, link, s), thc), rtol=1e-8)


# ----------------------------------------------------------------------------
# The FlexarmModel wrapper.

def test_wrapper_values():
    fm = model.FlexarmModel()
    x = STATES[5]
    np.testing.assert_allclose(fm.B(x[:4]), note_B(x[:4]), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(fm.c(x[:4], x[4:]), note_c(x[:4], x[4:]), rtol=1e-12)
    np.testing.assert_allclose(fm.h(x), note_outputs(x), rtol=1e-14)
    np.testing.assert_allclose(fm.K, note_K(), rtol=1e-14)
    np.testing.assert_allclose(fm.D, note_D(), rtol=1e-14)
    np.testing.assert_array_equal(fm.G, note_G())
    assert fm.energy(x) == pytest.approx(note_energy(x)[0], rel=1e-13)
    u = np.array([0.5, -0.2])
    tau_ext = np.array([0.1, 0.0, -0.3, 0.2])
    qdd = np.linalg.solve(note_B(x[:4]), note_G() @ u + tau_ext - note_c(x[:4], x[4:])
                          - note_K() @ x[:4] - note_D() @ x[4:])
    np.testing.assert_allclose(fm.forward_dynamics(x, u, tau_ext)[4:], qdd, rtol=1e-10)
    np.testing.assert_allclose(fm.point(x[:4], 2, 0.5), note_point(x[:4], 2, 0.5), rtol=1e-13)
    np.testing.assert_allclose(fm.point_jacobian(x[:4], 1, 0.5),
                               model.point_jacobian(x[:4], 1, 0.5, P), rtol=1e-15)


def test_wrapper_from_dict():
    fm = model.FlexarmModel(dict(NOTE, zeta1=0.0, zeta2=0.0))
    assert fm.p == model_params(zeta1=0.0, zeta2=0.0)


@pytest.mark.parametrize('call, match', [
    (lambda m: m.B(np.zeros(3)), r'^q: expected shape \(4,\), got \(3,\)'),
    (lambda m: m.B(np.zeros((4, 1))), r'^q: expected shape \(4,\)'),
    (lambda m: m.dB(np.zeros(8)), r'^q: expected shape \(4,\)'),
    (lambda m: m.c(np.zeros(4), np.zeros(5)), r'^qd: expected shape \(4,\)'),
    (lambda m: m.c(np.zeros(2), np.zeros(4)), r'^q: expected shape \(4,\)'),
    (lambda m: m.h(np.zeros(4)), r'^x: expected shape \(8,\)'),
    (lambda m: m.energy(np.zeros(9)), r'^x: expected shape \(8,\)'),
    (lambda m: m.forward_dynamics(np.zeros(7), np.zeros(2)), r'^x: expected shape \(8,\)'),
    (lambda m: m.forward_dynamics(np.zeros(8), np.zeros(3)), r'^u: expected shape \(2,\)'),
    (lambda m: m.forward_dynamics(np.zeros(8), np.zeros(2), np.zeros(2)),
     r'^tau_ext: expected shape \(4,\)'),
    (lambda m: m.elbow(np.zeros(8)), r'^q: expected shape \(4,\)'),
    (lambda m: m.tip(1.0), r'^q: expected shape \(4,\), got \(\)'),
    (lambda m: m.point(np.zeros(4), 3, 0.5), r'^link: expected 1 or 2, got 3'),
    (lambda m: m.point(np.zeros(4), 1, 1.5), r'^position: expected a fraction'),
    (lambda m: m.point_jacobian(np.zeros(4), 2, -0.1), r'^position: expected a fraction'),
    (lambda m: m.point_jacobian(np.zeros(5), 2, 0.5), r'^q: expected shape \(4,\)'),
])
def test_wrapper_rejects_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call(model.FlexarmModel(PT))


def test_wrapper_rejects_bad_params():
    with pytest.raises(TypeError, match='^params: expected FlexarmParams or dict'):
        model.FlexarmModel(tuple(PT))
    assert isinstance(model.FlexarmModel(PT).p, FlexarmParams)
