"""
The drift-observability observer of Gaz et al. (CDC 2022), eqs. (15), (18), (19).

::

    xhat_dot = fbar(xhat) + J_Phi^dagger(xhat) Gamma (y - h(xhat))

with the observability map (18)
``Phi = (th_c1, L th_c1, L^2 th_c1, th_c2, L th_c2, L^2 th_c2, y_tip, L y_tip)``.
The Lie derivatives are taken along one of two fields:

``closed_loop``
    The paper's ``fbar = f + g u(x)``: the PD law (17) written in the state,
    with the reference held over the step. ``J_Phi`` then carries
    ``G du/dx``, and the observer's own prediction uses ``u(xhat)``.
``open_loop``
    ``f + g u`` with ``u`` the torque command, a known input held over the step
    (zero-order hold); ``J_Phi`` is taken at constant ``u``.

Six rows of ``J_Phi`` are constant (the outputs are linear in q); the two
second-derivative rows are ``C d qddot / dx``, computed analytically.
``J_Phi^dagger`` follows Algorithm 1: the inverse when
``lambda_min(J^T J) > eta``, else the damped least squares inverse
``(sigma I + J^T J)^-1 J^T``. The test ``lambda_min > eta`` is made exactly by
a Cholesky factorization of ``J^T J - eta I`` at every stage; the observer
reports ``lambda_min`` itself at the first stage of each step.
"""

import numpy as np

from ._jit import njit
from .integrators import make_stepper
from .linalg import cholesky_solve, gram, is_positive_definite, min_eig_symmetric, transpose_times
from .model import accel_jacobian, clamped_angles, generalized_input, outputs

__all__ = [
    'DriftObserver',
    'FIELDS',
    'ObserverStepInfo',
    'observer_rhs',
    'observer_step',
    'phi_jacobian',
]

#: Field names and their codes in the kernels.
FIELDS = {'open_loop': 0, 'closed_loop': 1}


@njit
def _pd_of_state(x, ref, kp, kd, p):
    """PD torque (17) at state ``x`` for the reference ``ref = (th_d, dth_d)``."""
    thc = clamped_angles(x, p)
    u = np.empty(2)
    u[0] = kp[0] * (ref[0] - thc[0]) + kd[0] * (ref[2] - thc[2])
    u[1] = kp[1] * (ref[1] - thc[1]) + kd[1] * (ref[3] - thc[3])
    return u


@njit
def phi_jacobian(x, u, ref, field, kp, kd, p):
    """
    Jacobian ``J_Phi(x)`` (8, 8) of the observability map, and ``qddot`` along the field.

    Parameters
    ----------
    x : ndarray (8,)
        State at which the map is differentiated.
    u : ndarray (2,)
        Held torque command (used by ``open_loop``).
    ref : ndarray (4,)
        Held reference ``(th_c1,d, th_c2,d, dth_c1,d, dth_c2,d)`` (used by ``closed_loop``).
    field : int
        0 for ``open_loop``, 1 for ``closed_loop``.
    kp, kd : ndarray (2,)
        PD gains (used by ``closed_loop``).
    p : FlexarmParams
        Model parameters.

    """
    dtau = np.zeros((4, 8))
    if field == 1:
        ue = _pd_of_state(x, ref, kp, kd, p)
        # du/dx: -kp_i C_i on q, -kd_i C_i on qdot, C_1 = e1, C_2 = (0, 1, dphi10, dphi20)
        # d tau / dx = G du/dx, du/dx = -(kp_i C_i, kd_i C_i) with
        # C_1 = (1, 0, 0, 0), C_2 = (0, 1, dphi10, dphi20)
        dtau[0, 0] = -kp[0]
        dtau[0, 4] = -kd[0]
        for j in range(1, 4):
            cj = 1.0 if j == 1 else (p.dphi10 if j == 2 else p.dphi20)
            dtau[1, j] = -kp[1] * cj
            dtau[1, 4 + j] = -kd[1] * cj
            dtau[2, j] = p.dphi10 * dtau[1, j]
            dtau[2, 4 + j] = p.dphi10 * dtau[1, 4 + j]
            dtau[3, j] = p.dphi20 * dtau[1, j]
            dtau[3, 4 + j] = p.dphi20 * dtau[1, 4 + j]
    else:
        ue = u
    tau = generalized_input(ue, p)
    qdd, dqdd = accel_jacobian(x[:4], x[4:], tau, dtau, p)
    cy1 = p.phi1e / p.l2 - p.dphi10
    cy2 = p.phi2e / p.l2 - p.dphi20
    jac = np.zeros((8, 8))
    jac[0, 0] = 1.0
    jac[1, 4] = 1.0
    jac[3, 1] = 1.0
    jac[3, 2] = p.dphi10
    jac[3, 3] = p.dphi20
    jac[4, 5] = 1.0
    jac[4, 6] = p.dphi10
    jac[4, 7] = p.dphi20
    jac[6, 2] = cy1
    jac[6, 3] = cy2
    jac[7, 6] = cy1
    jac[7, 7] = cy2
    for k in range(8):
        jac[2, k] = dqdd[0, k]
        jac[5, k] = dqdd[1, k] + p.dphi10 * dqdd[2, k] + p.dphi20 * dqdd[3, k]
    return jac, qdd


@njit
def _solve_structured(jac, v, p):
    """
    Solve ``J_Phi w = v`` using the six constant rows of ``J_Phi``.

    The constant rows fix ``w_0 = v_0``, ``w_4 = v_1`` and give ``w_1, w_2`` in
    terms of ``w_3`` (and ``w_5, w_6`` in terms of ``w_7``); the two dense rows
    then leave a 2x2 system in ``(w_3, w_7)``. Returns ``(w, ok)``; ``ok`` is
    False when that system (hence ``J_Phi``) is singular.
    """
    cy1 = p.phi1e / p.l2 - p.dphi10
    cy2 = p.phi2e / p.l2 - p.dphi20
    r = cy2 / cy1
    # particular solution (w_3 = w_7 = 0) and the two null directions of the constant rows
    w = np.zeros(8)
    w[0] = v[0]
    w[4] = v[1]
    w[2] = v[6] / cy1
    w[1] = v[3] - p.dphi10 * w[2]
    w[6] = v[7] / cy1
    w[5] = v[4] - p.dphi10 * w[6]
    # direction e_a: (0, dphi10 r - dphi20, -r, 1, 0, 0, 0, 0); e_b the same on the rates
    ea1 = p.dphi10 * r - p.dphi20
    a11 = jac[2, 1] * ea1 - jac[2, 2] * r + jac[2, 3]
    a12 = jac[2, 5] * ea1 - jac[2, 6] * r + jac[2, 7]
    a21 = jac[5, 1] * ea1 - jac[5, 2] * r + jac[5, 3]
    a22 = jac[5, 5] * ea1 - jac[5, 6] * r + jac[5, 7]
    b1 = v[2]
    b2 = v[5]
    for k in range(8):
        b1 -= jac[2, k] * w[k]
        b2 -= jac[5, k] * w[k]
    det = a11 * a22 - a12 * a21
    if det == 0.0 or not np.isfinite(det):
        return w, False
    alpha = (b1 * a22 - a12 * b2) / det
    beta = (a11 * b2 - a21 * b1) / det
    w[1] += ea1 * alpha
    w[2] -= r * alpha
    w[3] = alpha
    w[5] += ea1 * beta
    w[6] -= r * beta
    w[7] = beta
    return w, True


@njit
def _correction(jac, jtj, v, eta, sigma, p):
    """``J^dagger v`` by Algorithm 1 given ``jtj = J^T J``; returns ``(w, dls_used)``."""
    if is_positive_definite(jtj, eta):
        w, ok = _solve_structured(jac, v, p)
        if ok:
            return w, False
    w, _ = cholesky_solve(jtj, transpose_times(jac, v), -sigma)
    return w, True


@njit
def observer_rhs(xh, args, first):
    """
    Observer vector field (15) with inputs held; returns ``(xhat_dot, lambda_min)``.

    ``args = (y, u, ref, field, gamma, eta, sigma, kp, kd, p)``. ``lambda_min``
    is computed only when ``first`` (else NaN); the DLS decision is exact at
    every call.
    """
    y, u, ref, field, gamma, eta, sigma, kp, kd, p = args
    jac, qdd = phi_jacobian(xh, u, ref, field, kp, kd, p)
    yh = outputs(xh, p)
    e0 = y[0] - yh[0]
    e1 = y[1] - yh[1]
    e2 = y[2] - yh[2]
    v = np.empty(8)
    v[0] = gamma[0] * e0
    v[1] = gamma[1] * e0
    v[2] = gamma[2] * e0
    v[3] = gamma[0] * e1
    v[4] = gamma[1] * e1
    v[5] = gamma[2] * e1
    v[6] = gamma[3] * e2
    v[7] = gamma[4] * e2
    jtj = gram(jac)
    w, _ = _correction(jac, jtj, v, eta, sigma, p)
    out = np.empty(8)
    for i in range(4):
        out[i] = xh[4 + i] + w[i]
        out[4 + i] = qdd[i] + w[4 + i]
    lam = np.nan
    if first:
        lam = min_eig_symmetric(jtj, True)
    return out, lam


_observer_rk4, _ = make_stepper(observer_rhs)


@njit
def observer_step(xh, y, u, ref, dt, field, gamma, eta, sigma, kp, kd, p):
    """
    Advance the estimate by one RK4 step with ``y``, ``u`` and ``ref`` held.

    Returns ``(xhat_next, lambda_min, dls_used)`` where ``lambda_min`` is
    ``min eig(J^T J)`` at ``xhat`` (the step's first stage) and ``dls_used``
    whether Algorithm 1 chose the damped inverse there.
    """
    args = (y, u, ref, field, gamma, eta, sigma, kp, kd, p)
    xn, lam = _observer_rk4(xh, dt, args)
    return xn, lam, not lam > eta


class ObserverStepInfo:
    """What one observer step reports: the innovation and Algorithm 1's state."""

    __slots__ = ('innovation', 'lambda_min', 'dls_used')

    def __init__(self, innovation, lambda_min, dls_used):
        self.innovation = innovation
        self.lambda_min = lambda_min
        self.dls_used = dls_used

    def __repr__(self):
        return (f'ObserverStepInfo(innovation={self.innovation!r}, '
                f'lambda_min={self.lambda_min!r}, dls_used={self.dls_used!r})')


class DriftObserver:
    """
    Stateful observer (15) with explicit steps, for the nodes and for scripting.

    Parameters
    ----------
    params : FlexarmParams
        Model parameters.
    field : {'open_loop', 'closed_loop'}
        Field along which the Lie derivatives of Phi are taken.
    gamma : sequence of 5 floats
        ``(g1, g2, g3, g4, g5)`` of eq. (19).
    eta, sigma : float
        Algorithm 1 threshold and damping, both > 0.
    kp, kd : sequence of 2 floats
        PD gains (the closed-loop field needs them).
    xhat0 : sequence of 8 floats, optional
        Initial estimate (default zero, as in the paper).

    """

    def __init__(self, params, field='open_loop', gamma=(6.0, 11.0, 6.0, 3.0, 2.0),
                 eta=1e-3, sigma=1e-2, kp=(3.0, 1.0), kd=(1.5, 1.0), xhat0=None):
        if field not in FIELDS:
            raise ValueError(f'field: expected one of {sorted(FIELDS)}, got {field!r}')
        self.p = params
        self.field = field
        self.gamma = _finite(gamma, 5, 'gamma')
        self.kp = _finite(kp, 2, 'kp')
        self.kd = _finite(kd, 2, 'kd')
        for name, val in (('eta', eta), ('sigma', sigma)):
            if not np.isfinite(val) or val <= 0.0:
                raise ValueError(f'{name}: must be a finite number > 0, got {val!r}')
        self.eta = float(eta)
        self.sigma = float(sigma)
        self.reset(xhat0)

    def reset(self, xhat0=None):
        """Restart from ``xhat0`` (default zero)."""
        self.xhat = np.zeros(8) if xhat0 is None else _finite(xhat0, 8, 'xhat0')
        self.last = None

    @property
    def clamped(self):
        """Estimated clamped angles and rates ``(th_c1, th_c2, dth_c1, dth_c2)``."""
        return clamped_angles(self.xhat, self.p)

    def step(self, y, u, ref, dt):
        """
        Advance by ``dt`` with the measurement ``y`` (3,), command ``u`` (2,), reference (4,).

        Returns an :class:`ObserverStepInfo`. Raises ``ValueError`` on a
        non-finite or wrongly sized input, leaving the estimate unchanged.
        """
        y = _finite(y, 3, 'y')
        u = _finite(u, 2, 'u')
        ref = _finite(ref, 4, 'ref')
        innovation = y - outputs(self.xhat, self.p)
        xn, lam, dls = observer_step(
            self.xhat, y, u, ref, float(dt), FIELDS[self.field], self.gamma, self.eta,
            self.sigma, self.kp, self.kd, self.p)
        if not np.all(np.isfinite(xn)):
            raise FloatingPointError('observer estimate became non-finite; estimate kept')
        self.xhat = xn
        self.last = ObserverStepInfo(innovation, float(lam), bool(dls))
        return self.last


def _finite(value, n, name):
    arr = np.array(value, dtype=float).reshape(-1) if np.ndim(value) else None
    if arr is None or arr.shape != (n,):
        raise ValueError(f'{name}: expected {n} numbers, got {value!r}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name}: must be finite, got {arr.tolist()!r}')
    return arr
