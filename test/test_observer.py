"""
The drift observer (``flexarm_ros.core.observer``) against maps written in the test.

Phi(x) of eq. (18) is written out here from the model note, with qddot solved by
``np.linalg.solve`` on B, c, K, D, G assembled in the test; ``phi_jacobian`` is
checked against its central finite differences for both fields. Algorithm 1
and the observer field (15) are re-implemented with numpy; the observer step
is compared with the plant's RK4 step when the innovation vanishes.
"""

import functools
import math

import numpy as np
import pytest

from flexarm_ros.core import observer
from flexarm_ros.core.analysis import AnalysisSettings, observer_health
from flexarm_ros.core.observer import DriftObserver, observer_rhs, observer_step, phi_jacobian
from flexarm_ros.core.params import model_params, params_scalar
from flexarm_ros.core.plant import plant_step
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation

EPS = np.finfo(float).eps
NOTE = {
    'l1': 0.3, 'l2': 0.7, 'J1': 0.447, 'J2': 0.303,
    'h1': 0.336, 'h2': 0.126, 'h3': 0.195,
    'dphi10': 5.74, 'dphi20': 11.64, 'phi1e': -1.446, 'phi2e': 1.369,
    'f1': 4.716, 'f2': 14.395, 'zeta1': 0.07, 'zeta2': 0.03,
}
W1 = 2.0 * math.pi * NOTE['f1']
W2 = 2.0 * math.pi * NOTE['f2']
A1, A2 = NOTE['dphi10'], NOTE['dphi20']
CY1 = NOTE['phi1e'] / NOTE['l2'] - A1
CY2 = NOTE['phi2e'] / NOTE['l2'] - A2

P = params_scalar(model_params())  # the kernels' one parameter type (compiled once)
GAMMA = np.array([6.0, 11.0, 6.0, 3.0, 2.0])
KP = np.array([3.0, 1.0])
KD = np.array([1.5, 1.0])
REF = np.array([0.5, -0.3, 0.2, 0.1])
SIGMA = 1e-2
FIELD_IDS = ['open_loop', 'closed_loop']


# ----------------------------------------------------------------------------
# The model and the observability map written out from the note.

def note_accel(x, u):
    q, qd = x[:4], x[4:]
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    h1, h2, h3 = NOTE['h1'], NOTE['h2'], NOTE['h3']
    hd = h1 * q[2] + h2 * q[3]
    b12 = NOTE['J2'] + h3 * c2 - hd * s2
    b = np.array([
        [NOTE['J1'] + NOTE['J2'] + 2 * h3 * c2 - 2 * hd * s2, b12, h1 * c2, h2 * c2],
        [b12, NOTE['J2'], 0.0, 0.0],
        [h1 * c2, 0.0, 1.0, 0.0],
        [h2 * c2, 0.0, 0.0, 1.0],
    ])
    a = h3 * s2 + hd * c2
    t1, t2, d1, d2 = qd
    c = np.array([
        -(2 * t1 * t2 + t2 ** 2) * a - 2 * (t1 + t2) * (h1 * d1 + h2 * d2) * s2,
        t1 ** 2 * a, t1 ** 2 * h1 * s2, t1 ** 2 * h2 * s2])
    k = np.diag([0.0, 0.0, W1 ** 2, W2 ** 2])
    d = np.diag([0.0, 0.0, 2 * NOTE['zeta1'] * W1, 2 * NOTE['zeta2'] * W2])
    g = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, A1], [0.0, A2]])
    return np.linalg.solve(b, g @ u - c - k @ q - d @ qd)


def note_outputs(x):
    return np.array([x[0], x[1] + A1 * x[2] + A2 * x[3], CY1 * x[2] + CY2 * x[3]])


def note_clamped(x):
    """Eq. (16): clamped angles and rates."""
    return np.array([x[0], x[1] + A1 * x[2] + A2 * x[3], x[4], x[5] + A1 * x[6] + A2 * x[7]])


def note_pd(x, ref):
    thc = note_clamped(x)
    return KP * (ref[:2] - thc[:2]) + KD * (ref[2:] - thc[2:])


def field_input(x, field, u, ref):
    return np.asarray(u, dtype=float) if field == 0 else note_pd(x, ref)


def note_field(x, field, u, ref):
    return np.concatenate([x[4:], note_accel(x, field_input(x, field, u, ref))])


def note_phi(x, field, u, ref):
    """Phi (18) along the field: (th_c1, L, L^2, th_c2, L, L^2, y_tip, L y_tip)."""
    qdd = note_accel(x, field_input(x, field, u, ref))
    return np.array([
        x[0], x[4], qdd[0],
        x[1] + A1 * x[2] + A2 * x[3], x[5] + A1 * x[6] + A2 * x[7],
        qdd[1] + A1 * qdd[2] + A2 * qdd[3],
        CY1 * x[2] + CY2 * x[3], CY1 * x[6] + CY2 * x[7],
    ])


def gamma_matrix(g):
    """Gamma (8, 3) of eq. (19)."""
    gm = np.zeros((8, 3))
    gm[0:3, 0] = g[0:3]
    gm[3:6, 1] = g[0:3]
    gm[6:8, 2] = g[3:5]
    return gm


def fd_jacobian(f, x, h=1e-6):
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def random_states(n, seed):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(-math.pi, math.pi, (n, 2)), rng.uniform(-0.5, 0.5, (n, 2)),
                           rng.uniform(-3.0, 3.0, (n, 4))], axis=1)


def lambda_np(x, field, u=np.zeros(2), ref=REF):
    jac, _ = phi_jacobian(x, np.asarray(u, float), ref, field, KP, KD, P)
    return np.linalg.eigvalsh(jac.T @ jac)


# A state where J_Phi is badly conditioned (lambda_min(J^T J) ~ 1e-7, max ~ 1e10).
X_ILL = np.array([0.07427745862364432, 2.8303468781729233, -0.35584038728036627,
                  0.44864944713724386, -1.1290112879370873, -0.4600413061645461,
                  1.9662155629226508, -0.5448051817850326])
U_ILL = np.array([0.36457239618607573, 0.294132496655526])
X_A = np.array([math.pi / 2, math.pi / 2, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01])
STATES = np.vstack([X_A, X_ILL, random_states(6, seed=2)])
STATE_IDS = ['xA', 'xill'] + [f's{i}' for i in range(6)]
U_HELD = np.array([0.7, -0.4])


@functools.cache
def well_states():
    """States where lambda_min(J^T J) (open loop, U_HELD) is well above the rounding level."""
    # found when a test asks (not at import: every xdist worker collects this module, and
    # phi_jacobian would compile in each before the session's warm-up is done)
    return [x for x in random_states(60, seed=4) if lambda_np(x, 0, U_HELD)[0] > 5e-5][:3]


# ----------------------------------------------------------------------------
# phi_jacobian

@pytest.mark.parametrize('x', STATES, ids=STATE_IDS)
@pytest.mark.parametrize('field', [0, 1], ids=FIELD_IDS)
def test_phi_jacobian_finite_differences(x, field):
    jac, qdd = phi_jacobian(x, U_HELD, REF, field, KP, KD, P)
    assert jac.shape == (8, 8)
    jac_fd = fd_jacobian(lambda z: note_phi(z, field, U_HELD, REF), x)
    scale = np.max(np.abs(jac_fd))
    np.testing.assert_allclose(jac, jac_fd, rtol=1e-6, atol=1e-7 * scale)
    np.testing.assert_allclose(qdd, note_accel(x, field_input(x, field, U_HELD, REF)),
                               rtol=1e-10, atol=1e-10)


def test_phi_jacobian_fields_differ_only_by_the_feedback():
    x = STATES[3]
    u_pd = note_pd(x, REF)
    j_open, qdd_open = phi_jacobian(x, u_pd, REF, 0, KP, KD, P)
    j_closed, qdd_closed = phi_jacobian(x, U_HELD, REF, 1, KP, KD, P)
    # same qddot when the held input equals the PD law at x
    np.testing.assert_allclose(qdd_open, qdd_closed, rtol=1e-13, atol=1e-13)
    # the linear rows do not depend on the field
    rows = [0, 1, 3, 4, 6, 7]
    np.testing.assert_array_equal(j_open[rows], j_closed[rows])
    assert not np.allclose(j_open[[2, 5]], j_closed[[2, 5]])


# ----------------------------------------------------------------------------
# Algorithm 1 and the observer field (15)

def np_observer_rhs(xh, y, u, ref, field, gamma, eta, sigma):
    """Numpy re-implementation: returns (xhat_dot, lambda_min, dls)."""
    jac, _ = phi_jacobian(xh, u, ref, field, KP, KD, P)
    jtj = jac.T @ jac
    lam = np.linalg.eigvalsh(jtj)[0]
    v = gamma_matrix(gamma) @ (y - note_outputs(xh))
    if lam > eta:
        w = np.linalg.solve(jac, v)
        dls = False
    else:
        w = np.linalg.solve(sigma * np.eye(8) + jtj, jac.T @ v)
        dls = True
    return note_field(xh, field, u, ref) + w, lam, dls


INNOVATION = np.array([0.05, -0.03, 0.01])


def rhs_args(xh, y, u, ref, field, eta, gamma=GAMMA, sigma=SIGMA):
    return (y, u, ref, field, gamma, eta, sigma, KP, KD, P)


def check_rhs(xh, field, eta, u=U_HELD):
    y = note_outputs(xh) + INNOVATION
    expected, lam, dls = np_observer_rhs(xh, y, u, REF, field, GAMMA, eta, SIGMA)
    got, lam_first = observer_rhs(xh, rhs_args(xh, y, u, REF, field, eta), True)
    fbar = note_field(xh, field, u, REF)
    # compare the corrections (the field part is checked separately, to rounding)
    w, w_np = got - fbar, expected - fbar
    assert np.linalg.norm(w - w_np) <= 1e-6 * np.linalg.norm(w_np), (w, w_np)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6 * np.max(np.abs(expected)))
    got2, lam_later = observer_rhs(xh, rhs_args(xh, y, u, REF, field, eta), False)
    np.testing.assert_array_equal(got2, got)
    assert math.isnan(lam_later)
    assert math.isfinite(lam_first)
    return dls


@pytest.mark.parametrize('x', STATES, ids=STATE_IDS)
@pytest.mark.parametrize('field', [0, 1], ids=FIELD_IDS)
def test_algorithm1_inverse_when_lambda_above_eta(x, field):
    lam = lambda_np(x, field, U_HELD)[0]
    assert check_rhs(x, field, eta=0.5 * lam) is False


@pytest.mark.parametrize('x', STATES, ids=STATE_IDS)
@pytest.mark.parametrize('field', [0, 1], ids=FIELD_IDS)
def test_algorithm1_damped_when_lambda_below_eta(x, field):
    lam = lambda_np(x, field, U_HELD)[0]
    assert check_rhs(x, field, eta=2.0 * lam) is True


@pytest.mark.parametrize('x', STATES, ids=STATE_IDS)
@pytest.mark.parametrize('field', [0, 1], ids=FIELD_IDS)
def test_algorithm1_default_eta(x, field):
    lam = lambda_np(x, field, U_HELD)[0]
    assert abs(lam - 1e-3) > 1e-4      # clear of the threshold
    assert check_rhs(x, field, eta=1e-3) == bool(lam <= 1e-3)


@pytest.mark.parametrize('x', STATES[:4], ids=STATE_IDS[:4])
@pytest.mark.parametrize('field', [0, 1], ids=FIELD_IDS)
def test_observer_rhs_zero_innovation_is_the_field(x, field):
    y = note_outputs(x)
    for eta in (1e-12, 1e-3, 1e6):
        got, _ = observer_rhs(x, rhs_args(x, y, U_HELD, REF, field, eta), True)
        np.testing.assert_allclose(got, note_field(x, field, U_HELD, REF), rtol=1e-10,
                                   atol=1e-10)


# ----------------------------------------------------------------------------
# observer_step

def step(xh, y, u, dt, field, eta, gamma=GAMMA, sigma=SIGMA, ref=REF):
    return observer_step(xh, y, u, ref, dt, field, gamma, eta, sigma, KP, KD, P)


@pytest.mark.parametrize('x', STATES, ids=STATE_IDS)
@pytest.mark.parametrize('field', [0, 1], ids=FIELD_IDS)
def test_observer_step_lambda_within_documented_accuracy(x, field):
    eig = lambda_np(x, field, U_HELD)
    _, lam, _ = step(x, note_outputs(x) + INNOVATION, U_HELD, 1e-3, field, 1e-3)
    # the eigenvalue kernel's docstring: 1e-10 relative or 4 eps max|lambda|
    assert abs(lam - eig[0]) <= max(1e-10 * abs(eig[0]), 4 * EPS * eig[-1]), (lam, eig[0])


@pytest.mark.parametrize('x', [x for x, i in zip(STATES, STATE_IDS) if i != 's4'],
                         ids=[i for i in STATE_IDS if i != 's4'])
def test_observer_step_lambda_matches_eigvalsh(x):
    _, lam, _ = step(x, note_outputs(x) + INNOVATION, U_HELD, 1e-3, 0, 1e-3)
    eig = lambda_np(x, 0, U_HELD)
    np.testing.assert_allclose(lam, eig[0], rtol=1e-6)


def test_lambda_reference_is_sound():
    """The reference lambda_min (numpy eigvalsh of J^T J) agrees with sigma_min(J)^2."""
    for x in STATES:
        jac, _ = phi_jacobian(x, U_HELD, REF, 0, KP, KD, P)
        sv = np.linalg.svd(jac, compute_uv=False)
        np.testing.assert_allclose(np.linalg.eigvalsh(jac.T @ jac)[0], sv[-1] ** 2, rtol=1e-5)


@pytest.mark.parametrize('x', STATES, ids=STATE_IDS)
@pytest.mark.parametrize('field', [0, 1], ids=FIELD_IDS)
def test_observer_step_dls_flag_follows_reported_lambda(x, field):
    y = note_outputs(x) + INNOVATION
    _, lam, _ = step(x, y, U_HELD, 1e-3, field, 1e-3)
    for eta in (1e-12, 1e-9, 1e-6, 1e-3, 1.0, abs(lam) * 0.5, abs(lam) * 2.0):
        if eta <= 0.0:
            continue
        _, lam_e, dls = step(x, y, U_HELD, 1e-3, field, eta)
        assert lam_e == lam      # lambda_min does not depend on eta
        assert bool(dls) == (not lam > eta), (eta, lam, dls)


@pytest.mark.parametrize('i', range(3), ids=[f'w{i}' for i in range(3)])
def test_observer_step_dls_flag_matches_numpy_when_clear(i):
    assert len(well_states()) == 3
    x = well_states()[i]
    lam = lambda_np(x, 0, U_HELD)[0]
    y = note_outputs(x) + INNOVATION
    for eta, expected in ((lam / 10.0, False), (lam * 10.0, True), (1e-3, lam <= 1e-3)):
        _, _, dls = step(x, y, U_HELD, 1e-3, 0, eta)
        assert bool(dls) == expected, (eta, lam)


def branch_taken(x, y, u, field, eta):
    """Which Algorithm 1 branch the observer field used at x: True for DLS."""
    got, _ = observer_rhs(x, rhs_args(x, y, u, REF, field, eta), True)
    w = got - note_field(x, field, u, REF)
    jac, _ = phi_jacobian(x, u, REF, field, KP, KD, P)
    v = gamma_matrix(GAMMA) @ (y - note_outputs(x))
    w_inv = np.linalg.solve(jac, v)
    w_dls = np.linalg.solve(SIGMA * np.eye(8) + jac.T @ jac, jac.T @ v)
    return np.linalg.norm(w - w_dls) < np.linalg.norm(w - w_inv)


@pytest.mark.parametrize('x', [STATES[0], STATES[1], STATES[7]], ids=['xA', 'xill', 's5'])
def test_observer_step_dls_flag_matches_branch_taken(x):
    y = note_outputs(x) + INNOVATION
    lam_true = lambda_np(x, 0, U_HELD)[0]
    _, lam_rep, _ = step(x, y, U_HELD, 1e-3, 0, 1e-3)
    if abs(lam_rep - lam_true) < 0.1 * lam_true:
        eta = 0.5 * lam_true       # an accurate lambda_min: test a clear case
    else:                          # eta between the true and the reported value
        lo, hi = sorted([max(lam_rep, lam_true / 100.0), lam_true])
        eta = math.sqrt(lo * hi)
    taken = branch_taken(x, y, U_HELD, 0, eta)
    assert taken == (not lam_true > eta)    # the branch follows the true lambda_min
    _, _, dls = step(x, y, U_HELD, 1e-3, 0, eta)
    assert bool(dls) == taken


NO_FAULTS = np.zeros((0, 6))
NO_COLLISIONS = np.zeros((0, 7))


def closed_loop_rk4(x, dt, ref):
    def f(z):
        return note_field(z, 1, None, ref)
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def plant_rk4(x, u, dt):
    xn, _, _ = plant_step(x, u, 0.0, dt, NO_FAULTS, NO_COLLISIONS, np.zeros(2), 0, P)
    return xn


@pytest.mark.parametrize('x', STATES, ids=STATE_IDS)
@pytest.mark.parametrize('field', [0, 1], ids=FIELD_IDS)
def test_observer_step_without_gain_is_the_plant_step(x, field):
    """Gamma = 0: the observer step is the plant's RK4 step of the same field."""
    y = note_outputs(x) + INNOVATION        # ignored with zero gains
    for eta in (1e-12, 1e-3):
        xn, _, _ = step(x, y, U_HELD, 1e-3, field, eta, gamma=np.zeros(5))
        expected = plant_rk4(x, U_HELD, 1e-3) if field == 0 else closed_loop_rk4(x, 1e-3, REF)
        np.testing.assert_allclose(xn, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('x', STATES, ids=STATE_IDS)
@pytest.mark.parametrize('field', [0, 1], ids=FIELD_IDS)
def test_observer_step_zero_innovation(x, field):
    """
    With y = h(xhat) the step matches the plant RK4 step up to the ZOH of y.

    The first stage sees no innovation (checked exactly above); the later stages
    see y - h(xhat + O(dt)), so the gap is O(dt^2): it shrinks at least 8-fold
    over two halvings of dt (about 10-16-fold here; the asymptotic 16 is not reached
    at every state for these dt).
    """
    gaps = []
    for dt in (1e-3, 5e-4, 2.5e-4):
        xn, _, _ = step(x, note_outputs(x), U_HELD, dt, field, 1e-3)
        expected = plant_rk4(x, U_HELD, dt) if field == 0 else closed_loop_rk4(x, dt, REF)
        gaps.append(np.max(np.abs(xn - expected)))
    assert gaps[0] < 1e-3 * max(1.0, np.max(np.abs(x))), gaps
    assert gaps[0] > gaps[1] > gaps[2], gaps
    assert gaps[2] < gaps[0] / 8.0, gaps


# ----------------------------------------------------------------------------
# DriftObserver

def make_observer(**kw):
    return DriftObserver(P, **kw)


def test_drift_observer_step_matches_kernel():
    obs = make_observer(field='closed_loop', xhat0=X_A)
    y = note_outputs(X_A) + INNOVATION
    info = obs.step(y, U_HELD, REF, 1e-3)
    xn, lam, dls = step(X_A, y, U_HELD, 1e-3, 1, 1e-3)
    np.testing.assert_array_equal(obs.xhat, xn)
    np.testing.assert_allclose(info.innovation, INNOVATION, rtol=1e-9, atol=1e-15)
    assert info.lambda_min == lam
    assert info.dls_used == bool(dls)
    assert obs.last is info
    np.testing.assert_allclose(obs.clamped, note_clamped(xn), rtol=1e-14)
    obs.reset()
    np.testing.assert_array_equal(obs.xhat, np.zeros(8))
    assert obs.last is None


@pytest.mark.parametrize('y, u, ref, match', [
    ((np.nan, 0.0, 0.0), (0.0, 0.0), REF, r'^y: must be finite'),
    ((0.0, np.inf, 0.0), (0.0, 0.0), REF, r'^y: must be finite'),
    ((0.0, 0.0), (0.0, 0.0), REF, r'^y: expected 3 numbers'),
    ((0.0, 0.0, 0.0, 0.0), (0.0, 0.0), REF, r'^y: expected 3 numbers'),
    (0.0, (0.0, 0.0), REF, r'^y: expected 3 numbers'),
    ((0.0, 0.0, 0.0), (np.nan, 0.0), REF, r'^u: must be finite'),
    ((0.0, 0.0, 0.0), (0.0,), REF, r'^u: expected 2 numbers'),
    ((0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0, 0.0), r'^ref: expected 4 numbers'),
    ((0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0, np.nan, 0.0), r'^ref: must be finite'),
])
def test_drift_observer_rejects_bad_input(y, u, ref, match):
    obs = make_observer(xhat0=X_A)
    obs.step(note_outputs(X_A), U_HELD, REF, 1e-3)
    before, last = obs.xhat.copy(), obs.last
    with pytest.raises(ValueError, match=match):
        obs.step(y, u, ref, 1e-3)
    np.testing.assert_array_equal(obs.xhat, before)
    assert obs.last is last


@pytest.mark.parametrize('kwargs, match', [
    ({'field': 'closed'}, r'^field: expected one of'),
    ({'eta': 0.0}, r'^eta: must be a finite number > 0'),
    ({'eta': np.nan}, r'^eta: must be a finite number > 0'),
    ({'sigma': -1.0}, r'^sigma: must be a finite number > 0'),
    ({'sigma': np.inf}, r'^sigma: must be a finite number > 0'),
    ({'gamma': (1.0, 2.0, 3.0)}, r'^gamma: expected 5 numbers'),
    ({'gamma': (1.0, 2.0, 3.0, 4.0, np.nan)}, r'^gamma: must be finite'),
    ({'kp': (1.0,)}, r'^kp: expected 2 numbers'),
    ({'kd': (1.0, 2.0, 3.0)}, r'^kd: expected 2 numbers'),
    ({'xhat0': np.zeros(7)}, r'^xhat0: expected 8 numbers'),
    ({'xhat0': np.full(8, np.nan)}, r'^xhat0: must be finite'),
])
def test_drift_observer_rejects_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_observer(**kwargs)


def test_fields_table():
    assert observer.FIELDS == {'open_loop': 0, 'closed_loop': 1}


def test_observer_health_equals_the_offline_loops_account():
    """``flexarm-run``'s lambda_min and DLS from collected rows equal the offline loop's."""
    sc = apply_overrides(load_scenario('actuator_fault'),
                         ['duration=0.5', 'events[0].start=0.25', 'observer.eta=0.00005'])
    series = Simulation.from_scenario(sc).run()
    xhat = series['xhat'].copy()
    xhat[7] = np.nan  # a sample the collector did not get
    lam, dls = observer_health(xhat, series['y'], series['u'], series['ref'], sc.dt,
                               AnalysisSettings.from_scenario(sc))
    keep = np.arange(len(lam)) != 7
    assert np.array_equal(lam[keep], series['lambda_min'][keep])
    assert np.array_equal(dls[keep], series['dls'][keep])
    assert math.isnan(lam[7]) and not dls[7]
    assert 0 < series['dls'].sum() < len(lam)  # both of Algorithm 1's branches are taken
