"""
Dynamic model of the Flexarm: a planar arm with a rigid link and a flexible forearm.

Generalized coordinates ``q = (theta1, theta2, delta1, delta2)``, state
``x = (q, qdot)`` in R^8, inputs the two motor torques ``u`` [N m]. The model is
eq. (2) of Gaz et al. (CDC 2022) with the inertia matrix of De Luca et al.
(CDC 1990)::

    B(q) qddot + c(q, qdot) + K q + D qdot = G u + tau_ext

``B`` is arrowhead-shaped, so ``qddot`` is solved in closed form through the
scalar Schur complement of its (1, 1) entry. All kernels are numba-compiled
functions on 1-D float arrays taking a :class:`~flexarm_ros.core.params.FlexarmParams`
``p``; :class:`FlexarmModel` wraps them for interactive use.

Points of the arm (for collisions): a point at fraction ``s`` of link 1 is
``s l1 (cos theta1, sin theta1)``; a point at fraction ``s`` of link 2 is
``O1 + R(theta1 + theta2) (s l2, w(s l2))`` with the deflection
``w = phi1(s l2) delta1 + phi2(s l2) delta2``. The model gives the mode shapes
only through ``phi_i'(0)`` and ``phi_i(l2)``; between them each shape is taken
as the quadratic ``phi_i(s l2) = phi_i'(0) l2 s + (phi_ie - phi_i'(0) l2) s^2``,
which is exact at the base and at the tip (the paper's point O2e).
"""

import math

import numpy as np

from ._jit import njit
from .params import FlexarmParams, model_params, params_scalar

__all__ = [
    'FlexarmModel',
    'accel',
    'accel_jacobian',
    'clamped_angles',
    'coriolis',
    'coriolis_jacobian',
    'energy',
    'generalized_input',
    'input_matrix',
    'mass_matrix',
    'mass_matrix_derivative',
    'outputs',
    'output_matrix',
    'plant_rhs',
    'point',
    'point_jacobian',
    'rigid_point',
    'rigid_point_jacobian',
    'solve_mass',
]


@njit
def mass_matrix(q, p):
    """Inertia matrix B(q), shape (4, 4)."""
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    hd = p.h1 * q[2] + p.h2 * q[3]
    b = np.zeros((4, 4))
    b[0, 0] = p.J1 + p.J2 + 2.0 * p.h3 * c2 - 2.0 * hd * s2
    b[0, 1] = p.J2 + p.h3 * c2 - hd * s2
    b[1, 0] = b[0, 1]
    b[0, 2] = p.h1 * c2
    b[2, 0] = b[0, 2]
    b[0, 3] = p.h2 * c2
    b[3, 0] = b[0, 3]
    b[1, 1] = p.J2
    b[2, 2] = 1.0
    b[3, 3] = 1.0
    return b


@njit
def mass_matrix_derivative(q, p):
    """Partial derivatives of B: ``dB[k] = dB/dq_k``, shape (4, 4, 4)."""
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    hd = p.h1 * q[2] + p.h2 * q[3]
    db = np.zeros((4, 4, 4))
    # theta2
    a = -p.h3 * s2 - hd * c2
    db[1, 0, 0] = 2.0 * a
    db[1, 0, 1] = a
    db[1, 1, 0] = a
    db[1, 0, 2] = -p.h1 * s2
    db[1, 2, 0] = -p.h1 * s2
    db[1, 0, 3] = -p.h2 * s2
    db[1, 3, 0] = -p.h2 * s2
    # delta1, delta2
    db[2, 0, 0] = -2.0 * p.h1 * s2
    db[2, 0, 1] = -p.h1 * s2
    db[2, 1, 0] = -p.h1 * s2
    db[3, 0, 0] = -2.0 * p.h2 * s2
    db[3, 0, 1] = -p.h2 * s2
    db[3, 1, 0] = -p.h2 * s2
    return db


@njit
def coriolis(q, qd, p):
    """Coriolis and centrifugal terms c(q, qdot), shape (4,)."""
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    hd = p.h1 * q[2] + p.h2 * q[3]
    a = p.h3 * s2 + hd * c2
    pd = p.h1 * qd[2] + p.h2 * qd[3]
    w1 = qd[0]
    w2 = qd[1]
    c = np.empty(4)
    c[0] = -(2.0 * w1 * w2 + w2 * w2) * a - 2.0 * (w1 + w2) * pd * s2
    c[1] = w1 * w1 * a
    c[2] = w1 * w1 * p.h1 * s2
    c[3] = w1 * w1 * p.h2 * s2
    return c


@njit
def coriolis_jacobian(q, qd, p):
    """Jacobians of c: returns ``(dc/dq, dc/dqdot)``, each of shape (4, 4)."""
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    hd = p.h1 * q[2] + p.h2 * q[3]
    a = p.h3 * s2 + hd * c2
    da2 = p.h3 * c2 - hd * s2          # da/dtheta2
    pd = p.h1 * qd[2] + p.h2 * qd[3]
    w1 = qd[0]
    w2 = qd[1]
    m = 2.0 * w1 * w2 + w2 * w2
    w1s = w1 * w1
    dq = np.zeros((4, 4))
    dv = np.zeros((4, 4))
    dq[0, 1] = -m * da2 - 2.0 * (w1 + w2) * pd * c2
    dq[0, 2] = -m * p.h1 * c2
    dq[0, 3] = -m * p.h2 * c2
    dq[1, 1] = w1s * da2
    dq[1, 2] = w1s * p.h1 * c2
    dq[1, 3] = w1s * p.h2 * c2
    dq[2, 1] = w1s * p.h1 * c2
    dq[3, 1] = w1s * p.h2 * c2
    dv[0, 0] = -2.0 * w2 * a - 2.0 * pd * s2
    dv[0, 1] = -2.0 * (w1 + w2) * a - 2.0 * pd * s2
    dv[0, 2] = -2.0 * (w1 + w2) * p.h1 * s2
    dv[0, 3] = -2.0 * (w1 + w2) * p.h2 * s2
    dv[1, 0] = 2.0 * w1 * a
    dv[2, 0] = 2.0 * w1 * p.h1 * s2
    dv[3, 0] = 2.0 * w1 * p.h2 * s2
    return dq, dv


@njit
def solve_mass(q, r, p):
    """
    Solve ``B(q) a = r`` in closed form for one (4,) or several (4, m) right-hand sides.

    B is arrowhead-shaped: rows 2 to 4 give ``a_2..4`` from ``a_1``, and row 1
    reduces to a scalar equation whose coefficient is the Schur complement
    ``s = b11 - b12^2 / J2 - b13^2 - b14^2 > 0``.
    """
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    hd = p.h1 * q[2] + p.h2 * q[3]
    b11 = p.J1 + p.J2 + 2.0 * p.h3 * c2 - 2.0 * hd * s2
    b12 = p.J2 + p.h3 * c2 - hd * s2
    b13 = p.h1 * c2
    b14 = p.h2 * c2
    g = b12 / p.J2
    s = b11 - b12 * g - b13 * b13 - b14 * b14
    r2 = r.reshape((4, -1))
    out = np.empty(r2.shape)
    for j in range(r2.shape[1]):
        a1 = (r2[0, j] - g * r2[1, j] - b13 * r2[2, j] - b14 * r2[3, j]) / s
        out[0, j] = a1
        out[1, j] = (r2[1, j] - b12 * a1) / p.J2
        out[2, j] = r2[2, j] - b13 * a1
        out[3, j] = r2[3, j] - b14 * a1
    return out.reshape(r.shape)


@njit
def input_matrix(p):
    """Input matrix G, shape (4, 2)."""
    g = np.zeros((4, 2))
    g[0, 0] = 1.0
    g[1, 1] = 1.0
    g[2, 1] = p.dphi10
    g[3, 1] = p.dphi20
    return g


@njit
def generalized_input(u, p):
    """Generalized force ``G u`` of the motor torques ``u`` (2,), shape (4,)."""
    tau = np.empty(4)
    tau[0] = u[0]
    tau[1] = u[1]
    tau[2] = p.dphi10 * u[1]
    tau[3] = p.dphi20 * u[1]
    return tau


@njit
def accel(q, qd, tau, p):
    """
    Generalized accelerations ``qddot = B^-1 (tau - c - K q - D qdot)``.

    Parameters
    ----------
    q, qd : ndarray, shape (4,)
        Configuration [rad, rad, -, -] and its rate.
    tau : ndarray, shape (4,)
        Total generalized force: ``G u`` plus any external generalized force.
    p : FlexarmParams
        Model parameters.

    """
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    hd = p.h1 * q[2] + p.h2 * q[3]
    b12, b13, b14, g, s = _mass_terms(hd, c2, s2, p)
    qdd0, qdd1, qdd2, qdd3 = _accel_terms(q[2], q[3], qd[0], qd[1], qd[2], qd[3], tau[0],
                                          tau[1], tau[2], tau[3], hd, c2, s2, b12, b13, b14,
                                          g, s, p)
    out = np.empty(4)
    out[0] = qdd0
    out[1] = qdd1
    out[2] = qdd2
    out[3] = qdd3
    return out


@njit
def _mass_terms(hd, c2, s2, p):
    """
    Entries of B needed by its closed-form solve: ``(b12, b13, b14, g, s)``.

    ``g = b12 / J2`` and ``s`` is the Schur complement of :func:`solve_mass`;
    ``c2, s2`` are ``cos, sin`` of ``theta2`` and ``hd = h1 delta1 + h2 delta2``.
    Same operations as :func:`solve_mass`, so the results agree to the bit.
    """
    b11 = p.J1 + p.J2 + 2.0 * p.h3 * c2 - 2.0 * hd * s2
    b12 = p.J2 + p.h3 * c2 - hd * s2
    b13 = p.h1 * c2
    b14 = p.h2 * c2
    g = b12 / p.J2
    s = b11 - b12 * g - b13 * b13 - b14 * b14
    return b12, b13, b14, g, s


@njit
def _solve_mass_terms(r0, r1, r2, r3, b12, b13, b14, g, s, p):
    """Solve ``B a = r`` for one right-hand side given :func:`_mass_terms`; ``a`` as 4 floats."""
    a1 = (r0 - g * r1 - b13 * r2 - b14 * r3) / s
    return a1, (r1 - b12 * a1) / p.J2, r2 - b13 * a1, r3 - b14 * a1


@njit
def _accel_terms(q2, q3, w1, w2, v2, v3, tau0, tau1, tau2, tau3, hd, c2, s2, b12, b13, b14,
                 g, s, p):
    """
    :func:`accel` on scalars, allocation-free: returns ``qddot`` as 4 floats.

    Takes ``delta1, delta2``, the rates ``qdot``, ``tau``, ``hd = h1 delta1 +
    h2 delta2``, ``cos, sin`` of ``theta2`` and :func:`_mass_terms`. The
    operations are those of :func:`coriolis` and :func:`solve_mass`, in the
    same order, so the result agrees with the array path to the bit.
    """
    a = p.h3 * s2 + hd * c2
    pd = p.h1 * v2 + p.h2 * v3
    cor0 = -(2.0 * w1 * w2 + w2 * w2) * a - 2.0 * (w1 + w2) * pd * s2
    cor1 = w1 * w1 * a
    cor2 = w1 * w1 * p.h1 * s2
    cor3 = w1 * w1 * p.h2 * s2
    r0 = tau0 - cor0
    r1 = tau1 - cor1
    r2 = tau2 - cor2 - p.k1 * q2 - p.d1 * v2
    r3 = tau3 - cor3 - p.k2 * q3 - p.d2 * v3
    return _solve_mass_terms(r0, r1, r2, r3, b12, b13, b14, g, s, p)


@njit
def accel_jacobian(q, qd, tau, dtau, p):
    """
    Generalized accelerations and their Jacobian with respect to the state.

    Parameters
    ----------
    q, qd : ndarray, shape (4,)
        Configuration [rad, rad, -, -] and its rate.
    tau : ndarray, shape (4,)
        Generalized force at this state.
    dtau : ndarray, shape (4, 8)
        ``d tau / dx`` (zero for an input held constant; ``G du/dx`` for a
        state-feedback input).
    p : FlexarmParams
        Model parameters.

    Returns
    -------
    qdd : ndarray, shape (4,)
    dqdd : ndarray, shape (4, 8)
        ``d qddot / dx = B^-1 (d r/dx - [dB/dq_k qddot]_k)`` with
        ``r = tau - c - K q - D qdot``.

    """
    qdd = accel(q, qd, tau, p)
    dcq, dcv = coriolis_jacobian(q, qd, p)
    # dB/dq_k qddot, from the structure of dB (only theta2, delta1, delta2 enter B)
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    hd = p.h1 * q[2] + p.h2 * q[3]
    a = -p.h3 * s2 - hd * c2
    bq = np.zeros((4, 4))
    bq[0, 1] = 2.0 * a * qdd[0] + a * qdd[1] - p.h1 * s2 * qdd[2] - p.h2 * s2 * qdd[3]
    bq[1, 1] = a * qdd[0]
    bq[2, 1] = -p.h1 * s2 * qdd[0]
    bq[3, 1] = -p.h2 * s2 * qdd[0]
    for k, hk in ((2, p.h1), (3, p.h2)):
        bq[0, k] = -hk * s2 * (2.0 * qdd[0] + qdd[1])
        bq[1, k] = -hk * s2 * qdd[0]
    rhs = np.empty((4, 8))
    for i in range(4):
        for k in range(4):
            rhs[i, k] = dtau[i, k] - dcq[i, k] - bq[i, k]
            rhs[i, 4 + k] = dtau[i, 4 + k] - dcv[i, k]
    rhs[2, 2] -= p.k1
    rhs[3, 3] -= p.k2
    rhs[2, 6] -= p.d1
    rhs[3, 7] -= p.d2
    return qdd, solve_mass(q, rhs, p)


@njit
def plant_rhs(x, tau, p):
    """State derivative ``xdot = (qdot, qddot)`` for the generalized force ``tau`` (4,)."""
    q = x[:4]
    qd = x[4:]
    qdd = accel(q, qd, tau, p)
    out = np.empty(8)
    for i in range(4):  # element by element: a slice assignment compiles numba's shape-error
        out[i] = qd[i]  # formatting (8 s, bench/bench_compile.py)
        out[4 + i] = qdd[i]
    return out


@njit
def output_matrix(p):
    """Rows of the linear output map on q: theta_c1, theta_c2, y_tip; shape (3, 4)."""
    c = np.zeros((3, 4))
    c[0, 0] = 1.0
    c[1, 1] = 1.0
    c[1, 2] = p.dphi10
    c[1, 3] = p.dphi20
    c[2, 2] = p.phi1e / p.l2 - p.dphi10
    c[2, 3] = p.phi2e / p.l2 - p.dphi20
    return c


@njit
def outputs(x, p):
    """Measured outputs ``y = h(x) = (theta_c1, theta_c2, y_tip)`` [rad], eqs. (4)-(5)."""
    y = np.empty(3)
    _outputs_into(x, p, y)
    return y


@njit
def _outputs_into(x, p, y):
    """:func:`outputs` written into ``y`` (3,)."""
    y[0] = x[0]
    y[1] = x[1] + p.dphi10 * x[2] + p.dphi20 * x[3]
    y[2] = (p.phi1e / p.l2 - p.dphi10) * x[2] + (p.phi2e / p.l2 - p.dphi20) * x[3]


@njit
def clamped_angles(x, p):
    """Clamped angles and rates ``(theta_c1, theta_c2, dtheta_c1, dtheta_c2)``, eq. (16)."""
    out = np.empty(4)
    _clamped_angles_into(x, p, out)
    return out


@njit
def _clamped_angles_into(x, p, out):
    """:func:`clamped_angles` written into ``out`` (4,)."""
    out[0] = x[0]
    out[1] = x[1] + p.dphi10 * x[2] + p.dphi20 * x[3]
    out[2] = x[4]
    out[3] = x[5] + p.dphi10 * x[6] + p.dphi20 * x[7]


@njit
def energy(x, p):
    """Mechanical energy ``1/2 qdot^T B qdot + 1/2 q^T K q`` [J]."""
    b = mass_matrix(x[:4], p)
    qd = x[4:]
    kin = 0.0
    for i in range(4):
        for j in range(4):
            kin += qd[i] * b[i, j] * qd[j]
    return 0.5 * kin + 0.5 * (p.k1 * x[2] * x[2] + p.k2 * x[3] * x[3])


@njit
def _shape(s, p):
    """Quadratic mode-shape values and their s-derivative at fraction s of link 2."""
    l2 = p.l2
    a1 = p.dphi10 * l2
    a2 = p.dphi20 * l2
    return (a1 * s + (p.phi1e - a1) * s * s,
            a2 * s + (p.phi2e - a2) * s * s)


@njit
def point(q, link, s, p):
    """World position (2,) of the point at fraction ``s`` in [0, 1] of ``link`` (1 or 2)."""
    out = np.empty(2)
    c1 = math.cos(q[0])
    s1 = math.sin(q[0])
    if link == 1:
        out[0] = s * p.l1 * c1
        out[1] = s * p.l1 * s1
        return out
    ph1, ph2 = _shape(s, p)
    w = ph1 * q[2] + ph2 * q[3]
    r = s * p.l2
    c12 = math.cos(q[0] + q[1])
    s12 = math.sin(q[0] + q[1])
    out[0] = p.l1 * c1 + c12 * r - s12 * w
    out[1] = p.l1 * s1 + s12 * r + c12 * w
    return out


@njit
def point_jacobian(q, link, s, p):
    """Jacobian ``dP/dq`` (2, 4) of :func:`point`; ``J^T F`` is the generalized force of F."""
    jac = np.zeros((2, 4))
    c1 = math.cos(q[0])
    s1 = math.sin(q[0])
    if link == 1:
        jac[0, 0] = -s * p.l1 * s1
        jac[1, 0] = s * p.l1 * c1
        return jac
    ph1, ph2 = _shape(s, p)
    w = ph1 * q[2] + ph2 * q[3]
    r = s * p.l2
    c12 = math.cos(q[0] + q[1])
    s12 = math.sin(q[0] + q[1])
    # d/d(theta1 + theta2) of R (r, w)
    dx = -s12 * r - c12 * w
    dy = c12 * r - s12 * w
    jac[0, 0] = -p.l1 * s1 + dx
    jac[1, 0] = p.l1 * c1 + dy
    jac[0, 1] = dx
    jac[1, 1] = dy
    jac[0, 2] = -s12 * ph1
    jac[1, 2] = c12 * ph1
    jac[0, 3] = -s12 * ph2
    jac[1, 3] = c12 * ph2
    return jac


@njit
def rigid_point(thc, link, s, p):
    """Point at fraction s of a link of the rigid arm posed at the clamped angles (2,)."""
    out = np.empty(2)
    c1 = math.cos(thc[0])
    s1 = math.sin(thc[0])
    if link == 1:
        out[0] = s * p.l1 * c1
        out[1] = s * p.l1 * s1
        return out
    out[0] = p.l1 * c1 + s * p.l2 * math.cos(thc[0] + thc[1])
    out[1] = p.l1 * s1 + s * p.l2 * math.sin(thc[0] + thc[1])
    return out


@njit
def rigid_point_jacobian(thc, link, s, p):
    """
    Jacobian (2, 2) of :func:`rigid_point` with respect to the clamped angles.

    This is the paper's ``J_P(theta_c)``: a force F at the point gives the extra
    joint torques ``u_ext = J_P^T F`` that add to the commanded torques.
    """
    jac = np.zeros((2, 2))
    c1 = math.cos(thc[0])
    s1 = math.sin(thc[0])
    if link == 1:
        jac[0, 0] = -s * p.l1 * s1
        jac[1, 0] = s * p.l1 * c1
        return jac
    r = s * p.l2
    c12 = math.cos(thc[0] + thc[1])
    s12 = math.sin(thc[0] + thc[1])
    jac[0, 0] = -p.l1 * s1 - r * s12
    jac[1, 0] = p.l1 * c1 + r * c12
    jac[0, 1] = -r * s12
    jac[1, 1] = r * c12
    return jac


def _vec(value, n, name):
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f'{name}: expected shape ({n},), got {arr.shape}')
    return arr


class FlexarmModel:
    """
    The Flexarm model with its parameters, for use outside the jitted loops.

    Parameters
    ----------
    params : FlexarmParams or dict, optional
        Model parameters; a dict is a ``model`` section (see
        ``config/flexarm.yaml``). Defaults to the package's parameter file.

    """

    n_q = 4
    n_x = 8
    n_u = 2
    n_y = 3

    def __init__(self, params=None):
        if params is None or isinstance(params, dict):
            params = model_params(params)
        if not isinstance(params, FlexarmParams):
            raise TypeError(f'params: expected FlexarmParams or dict, got {type(params)}')
        self.p = params
        # the kernels get the record the rest of the suite passes: compiled once, for one type
        self._k = params_scalar(params)

    @property
    def K(self):
        """Stiffness matrix diag(0, 0, w1^2, w2^2)."""
        return np.diag([0.0, 0.0, self.p.k1, self.p.k2])

    @property
    def D(self):
        """Damping matrix diag(0, 0, 2 z1 w1, 2 z2 w2)."""
        return np.diag([0.0, 0.0, self.p.d1, self.p.d2])

    @property
    def G(self):
        """Input matrix (4, 2)."""
        return input_matrix(self._k)

    def B(self, q):
        """Return the inertia matrix B at ``q``, shape (4, 4)."""
        return mass_matrix(_vec(q, 4, 'q'), self._k)

    def dB(self, q):
        """Partial derivatives dB/dq_k stacked as (4, 4, 4)."""
        return mass_matrix_derivative(_vec(q, 4, 'q'), self._k)

    def c(self, q, qd):
        """Return the Coriolis and centrifugal vector c at ``(q, qdot)``, shape (4,)."""
        return coriolis(_vec(q, 4, 'q'), _vec(qd, 4, 'qd'), self._k)

    def h(self, x):
        """Return the outputs (theta_c1, theta_c2, y_tip) (3,)."""
        return outputs(_vec(x, 8, 'x'), self._k)

    def forward_dynamics(self, x, u, tau_ext=None):
        """State derivative for motor torques ``u`` (2,) and an external generalized force (4,)."""
        x = _vec(x, 8, 'x')
        tau = generalized_input(_vec(u, 2, 'u'), self._k)
        if tau_ext is not None:
            tau = tau + _vec(tau_ext, 4, 'tau_ext')
        return plant_rhs(x, tau, self._k)

    def energy(self, x):
        """Mechanical energy [J]."""
        return energy(_vec(x, 8, 'x'), self._k)

    def elbow(self, q):
        """Elbow O1 (2,)."""
        return point(_vec(q, 4, 'q'), 1, 1.0, self._k)

    def tip(self, q):
        """Deformed tip O2e (2,)."""
        return point(_vec(q, 4, 'q'), 2, 1.0, self._k)

    def point(self, q, link, s):
        """Point at fraction s of link 1 or 2 (2,)."""
        _check_link(link, s)
        return point(_vec(q, 4, 'q'), int(link), float(s), self._k)

    def point_jacobian(self, q, link, s):
        """Jacobian dP/dq (2, 4) of :meth:`point`."""
        _check_link(link, s)
        return point_jacobian(_vec(q, 4, 'q'), int(link), float(s), self._k)


def _check_link(link, s):
    if link not in (1, 2):
        raise ValueError(f'link: expected 1 or 2, got {link!r}')
    if not 0.0 <= float(s) <= 1.0:
        raise ValueError(f'position: expected a fraction in [0, 1], got {s!r}')
