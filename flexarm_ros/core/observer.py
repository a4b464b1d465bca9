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
``(sigma I + J^T J)^-1 J^T``. ``J^T J`` has eigenvalues spread over some
1e17, so its smallest one cannot be resolved from the Gram matrix itself; the
test ``lambda_min > eta`` is made at every stage on the inverse instead, by a
Cholesky factorization of ``I / eta - J^-T J^-1``, and the observer reports
``lambda_min = 1 / lambda_max(J^-T J^-1)`` (accurate to about 1e-10 relative)
at the first stage of each step, with whether the damped inverse was used.
"""

import math

import numpy as np

from ._jit import njit
from .linalg import _cholesky_into, _cholesky_solve_into, _min_eig_sym8_inplace
from .model import (_accel_terms, _clamped_angles_into, _mass_terms, _outputs_into,
                    _solve_mass_terms, clamped_angles)
from .names import FIELDS
from .params import params_record

__all__ = [
    'DriftObserver',
    'FIELDS',
    'ObserverStepInfo',
    'observer_rhs',
    'observer_step',
    'phi_jacobian',
]


@njit
def _input_jacobian_into(dtau, field, kp, kd, p):
    """
    Write ``d tau / dx`` (4, 8) of the field's input into ``dtau``.

    Zero for ``open_loop``; ``G du/dx`` of the PD law (17) for ``closed_loop``,
    with ``du/dx = -(kp_i C_i, kd_i C_i)``, ``C_1 = (1, 0, 0, 0)`` and
    ``C_2 = (0, 1, dphi10, dphi20)``.
    """
    for i in range(4):
        for k in range(8):
            dtau[i, k] = 0.0
    if field == 1:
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


@njit
def _constant_rows_into(jac, p):
    """Write the six constant rows of ``J_Phi`` (and zeros in the two others) into ``jac``."""
    cy1 = p.phi1e / p.l2 - p.dphi10
    cy2 = p.phi2e / p.l2 - p.dphi20
    for i in range(8):
        for k in range(8):
            jac[i, k] = 0.0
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


@njit(inline='always')
def _phi_rows_into(x, u, ref, field, kp, kd, p, dtau, rhs, jac):
    """
    Compute the two state-dependent rows of ``J_Phi`` and ``qddot`` along the field, fused.

    Writes rows 2 (``C_1 d qddot/dx``) and 5 (``C_2 d qddot/dx``) of ``jac``;
    returns ``qddot`` as 4 floats. ``dtau`` is :func:`_input_jacobian_into`'s
    matrix, ``rhs`` (4, 8) scratch. The trigonometric functions, ``B``, ``c``
    and their derivatives are evaluated once, as scalars, with the operations
    of :func:`~flexarm_ros.core.model.accel_jacobian` in the same order: the
    result agrees with :func:`phi_jacobian`'s reference path to the bit.
    """
    q2 = x[2]
    q3 = x[3]
    w1 = x[4]
    w2 = x[5]
    v2 = x[6]
    v3 = x[7]
    if field == 1:
        thc1 = x[1] + p.dphi10 * x[2] + p.dphi20 * x[3]
        thc3 = x[5] + p.dphi10 * x[6] + p.dphi20 * x[7]
        u0 = kp[0] * (ref[0] - x[0]) + kd[0] * (ref[2] - x[4])
        u1 = kp[1] * (ref[1] - thc1) + kd[1] * (ref[3] - thc3)
    else:
        u0 = u[0]
        u1 = u[1]
    c2 = math.cos(x[1])
    s2 = math.sin(x[1])
    hd = p.h1 * q2 + p.h2 * q3
    b12, b13, b14, g, s = _mass_terms(hd, c2, s2, p)
    qdd0, qdd1, qdd2, qdd3 = _accel_terms(q2, q3, w1, w2, v2, v3, u0, u1, p.dphi10 * u1,
                                          p.dphi20 * u1, hd, c2, s2, b12, b13, b14, g, s, p)
    # d c / dq and d c / dqdot (model.coriolis_jacobian)
    a = p.h3 * s2 + hd * c2
    da2 = p.h3 * c2 - hd * s2
    pd = p.h1 * v2 + p.h2 * v3
    m = 2.0 * w1 * w2 + w2 * w2
    w1s = w1 * w1
    dq01 = -m * da2 - 2.0 * (w1 + w2) * pd * c2
    dq02 = -m * p.h1 * c2
    dq03 = -m * p.h2 * c2
    dq11 = w1s * da2
    dq12 = w1s * p.h1 * c2
    dq13 = w1s * p.h2 * c2
    dq21 = w1s * p.h1 * c2
    dq31 = w1s * p.h2 * c2
    dv00 = -2.0 * w2 * a - 2.0 * pd * s2
    dv01 = -2.0 * (w1 + w2) * a - 2.0 * pd * s2
    dv02 = -2.0 * (w1 + w2) * p.h1 * s2
    dv03 = -2.0 * (w1 + w2) * p.h2 * s2
    dv10 = 2.0 * w1 * a
    dv20 = 2.0 * w1 * p.h1 * s2
    dv30 = 2.0 * w1 * p.h2 * s2
    # dB/dq_k qddot (only theta2, delta1, delta2 enter B)
    ab = -p.h3 * s2 - hd * c2
    bq01 = 2.0 * ab * qdd0 + ab * qdd1 - p.h1 * s2 * qdd2 - p.h2 * s2 * qdd3
    bq11 = ab * qdd0
    bq21 = -p.h1 * s2 * qdd0
    bq31 = -p.h2 * s2 * qdd0
    bq02 = -p.h1 * s2 * (2.0 * qdd0 + qdd1)
    bq12 = -p.h1 * s2 * qdd0
    bq03 = -p.h2 * s2 * (2.0 * qdd0 + qdd1)
    bq13 = -p.h2 * s2 * qdd0
    # d r / dx = d tau/dx - d c/dx - [dB/dq_k qddot]_k - (K, D); the entries of
    # d c/dx and of the dB term left out are exact zeros
    for i in range(4):
        for k in range(8):
            rhs[i, k] = dtau[i, k]
    rhs[0, 1] = rhs[0, 1] - dq01 - bq01
    rhs[0, 2] = rhs[0, 2] - dq02 - bq02
    rhs[0, 3] = rhs[0, 3] - dq03 - bq03
    rhs[1, 1] = rhs[1, 1] - dq11 - bq11
    rhs[1, 2] = rhs[1, 2] - dq12 - bq12
    rhs[1, 3] = rhs[1, 3] - dq13 - bq13
    rhs[2, 1] = rhs[2, 1] - dq21 - bq21
    rhs[3, 1] = rhs[3, 1] - dq31 - bq31
    rhs[0, 4] -= dv00
    rhs[0, 5] -= dv01
    rhs[0, 6] -= dv02
    rhs[0, 7] -= dv03
    rhs[1, 4] -= dv10
    rhs[2, 4] -= dv20
    rhs[3, 4] -= dv30
    rhs[2, 2] -= p.k1
    rhs[3, 3] -= p.k2
    rhs[2, 6] -= p.d1
    rhs[3, 7] -= p.d2
    for k in range(8):
        a0, a1, a2, a3 = _solve_mass_terms(rhs[0, k], rhs[1, k], rhs[2, k], rhs[3, k], b12,
                                           b13, b14, g, s, p)
        jac[2, k] = a0
        jac[5, k] = a1 + p.dphi10 * a2 + p.dphi20 * a3
    return qdd0, qdd1, qdd2, qdd3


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
    rows = np.empty((8, 8))
    dtau = rows[:4]
    _input_jacobian_into(dtau, field, kp, kd, p)
    jac = np.empty((8, 8))
    _constant_rows_into(jac, p)
    qdd0, qdd1, qdd2, qdd3 = _phi_rows_into(x, u, ref, field, kp, kd, p, dtau, rows[4:], jac)
    qdd = np.empty(4)
    qdd[0] = qdd0
    qdd[1] = qdd1
    qdd[2] = qdd2
    qdd[3] = qdd3
    return jac, qdd


@njit(inline='always')
def _solve_structured_into(jac, v, p, w):
    """
    Solve ``J_Phi w = v`` using the six constant rows of ``J_Phi``; ``w`` (8,) is the output.

    The constant rows fix ``w_0 = v_0``, ``w_4 = v_1`` and give ``w_1, w_2`` in
    terms of ``w_3`` (and ``w_5, w_6`` in terms of ``w_7``); the two dense rows
    then leave a 2x2 system in ``(w_3, w_7)``. Returns ``ok``, False when
    that system (hence ``J_Phi``) is singular.
    """
    cy1 = p.phi1e / p.l2 - p.dphi10
    cy2 = p.phi2e / p.l2 - p.dphi20
    r = cy2 / cy1
    # particular solution (w_3 = w_7 = 0) and the two null directions of the constant rows
    w[0] = v[0]
    w[4] = v[1]
    w[2] = v[6] / cy1
    w[1] = v[3] - p.dphi10 * w[2]
    w[3] = 0.0
    w[6] = v[7] / cy1
    w[5] = v[4] - p.dphi10 * w[6]
    w[7] = 0.0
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
        return False
    alpha = (b1 * a22 - a12 * b2) / det
    beta = (a11 * b2 - a21 * b1) / det
    w[1] += ea1 * alpha
    w[2] -= r * alpha
    w[3] = alpha
    w[5] += ea1 * beta
    w[6] -= r * beta
    w[7] = beta
    return True


@njit(inline='always')
def _inverse_test_into(jac, eta, p, inv, neg_gram, low, e):
    """
    Algorithm 1's test ``lambda_min(J^T J) > eta``, made on ``J^-1``.

    ``inv`` (8, 8) receives ``J^-1`` (columns by :func:`_solve_structured_into`),
    ``neg_gram`` (8, 8) receives ``-(J^-1)^T J^-1``, whose eigenvalues are
    ``-1 / lambda_i(J^T J)``. The test is the Cholesky factorization of
    ``I / eta - (J^-1)^T J^-1`` (positive definite exactly when every
    ``1 / lambda_i < 1 / eta``). Working on the inverse keeps the test accurate
    to rounding relative to ``1 / lambda_min``; the Gram matrix ``J^T J`` of the
    observer has eigenvalues spread over 1e17 and cannot resolve its smallest
    one. Returns ``(invertible, passed)``; ``low``, ``e`` are scratch.
    """
    for i in range(8):
        for k in range(8):
            e[k] = 0.0
        e[i] = 1.0
        if not _solve_structured_into(jac, e, p, low[i]):
            return False, False
        for k in range(8):
            inv[k, i] = low[i, k]
    for i in range(8):
        for j in range(i, 8):
            acc = 0.0
            for k in range(8):
                acc += inv[k, i] * inv[k, j]
            neg_gram[i, j] = -acc
            neg_gram[j, i] = -acc
    return True, _cholesky_into(neg_gram, -1.0 / eta, low)


@njit(inline='always')
def _correction_into(jac, tab, jtj, v, eta, sigma, p, low, w, inv, neg_gram, e):
    """
    ``w = J^dagger v`` (8,) by Algorithm 1; returns ``(dls_used, invertible)``.

    The test ``lambda_min(J^T J) > eta`` is :func:`_inverse_test_into`; when it
    passes ``w = J^-1 v``. Otherwise the damped inverse solves
    ``(sigma I + J^T J) w = J^T v`` by Cholesky (if even that fails,
    ``w = J^T v``). ``jtj``, ``low``, ``inv``, ``neg_gram`` (8, 8) and ``e``
    (8,) are scratch; on return ``neg_gram`` holds ``-(J^-1)^T J^-1`` when
    ``invertible``.
    """
    invertible, passed = _inverse_test_into(jac, eta, p, inv, neg_gram, low, e)
    if passed:
        for i in range(8):
            acc = 0.0
            for k in range(8):
                acc += inv[i, k] * v[k]
            w[i] = acc
        return False, True
    _gram_phi_into(jac, tab, jtj)
    for i in range(8):
        acc = 0.0
        for k in range(8):
            acc += jac[k, i] * v[k]
        w[i] = acc
    if _cholesky_into(jtj, -sigma, low):
        _cholesky_solve_into(low, w)
    return True, invertible


@njit
def _gram_tables_into(jac, tab):
    """
    Constant-row parts of ``J_Phi^T J_Phi`` for :func:`_gram_phi_into`, into ``tab`` (3, 8, 8).

    ``J^T J`` is summed as the row outer products in row order, skipping the
    zeros of the left factor. The constant rows come in
    three groups around the dense rows 2 and 5: rows 0-1, rows 3-4 and rows
    6-7, and within a group the two rows have disjoint supports (one on the
    positions, one on the rates), so at most one of them contributes to an
    entry. ``tab[0]`` is rows 0-1's sum, started at zero;
    ``tab[1]``, ``tab[2]`` hold the single contributing product of rows 3-4 and
    6-7, or zero where none contributes: adding it is exact, because a sum
    started at +0 is never -0. Only the upper triangles are written.
    """
    for g in range(3):
        for i in range(8):
            for j in range(i, 8):
                tab[g, i, j] = 0.0
    for k in (0, 1, 3, 4, 6, 7):
        g = 0 if k < 2 else (1 if k < 5 else 2)
        for i in range(8):
            jki = jac[k, i]
            if jki != 0.0:
                for j in range(i, 8):
                    tab[g, i, j] += jki * jac[k, j]


@njit(inline='always')
def _gram_phi_into(jac, tab, out):
    """
    ``J_Phi^T J_Phi`` into ``out`` from rows 2, 5 of ``jac`` and :func:`_gram_tables_into`.

    The additions of the row-by-row sum of outer products that skips the
    zeros of the left factor, in the same order.
    """
    for i in range(8):
        ai = jac[2, i]
        bi = jac[5, i]
        for j in range(i, 8):
            s = tab[0, i, j]
            if ai != 0.0:
                s += ai * jac[2, j]
            s += tab[1, i, j]
            if bi != 0.0:
                s += bi * jac[5, j]
            s += tab[2, i, j]
            out[i, j] = s
            out[j, i] = s


@njit(inline='always')
def _observer_stage(xh, y, u, ref, field, gamma, eta, sigma, kp, kd, p, first, dtau, rhs,
                    jac, tab, jtj, low, work, v, w, out, inv, neg_gram, e):
    """
    Observer field (15) at ``xh`` into ``out``; returns ``(lambda_min, dls_used)``.

    ``jac`` must hold the constant rows of ``J_Phi`` (:func:`_constant_rows_into`),
    ``tab`` their Gram parts (:func:`_gram_tables_into`) and ``dtau`` the input
    Jacobian (:func:`_input_jacobian_into`); ``rhs`` (4, 8), ``jtj``, ``low``
    (8, 8), ``work`` (4, 8), ``v``, ``w``, ``e`` (8,), ``inv``, ``neg_gram``
    (8, 8) are scratch. ``lambda_min`` is computed only when ``first`` (else
    NaN), as ``1 / lambda_max((J^-1)^T J^-1)`` (0 for a singular ``J``).
    """
    qdd0, qdd1, qdd2, qdd3 = _phi_rows_into(xh, u, ref, field, kp, kd, p, dtau, rhs, jac)
    e0 = y[0] - xh[0]
    e1 = y[1] - (xh[1] + p.dphi10 * xh[2] + p.dphi20 * xh[3])
    e2 = y[2] - ((p.phi1e / p.l2 - p.dphi10) * xh[2] + (p.phi2e / p.l2 - p.dphi20) * xh[3])
    v[0] = gamma[0] * e0
    v[1] = gamma[1] * e0
    v[2] = gamma[2] * e0
    v[3] = gamma[0] * e1
    v[4] = gamma[1] * e1
    v[5] = gamma[2] * e1
    v[6] = gamma[3] * e2
    v[7] = gamma[4] * e2
    dls, invertible = _correction_into(jac, tab, jtj, v, eta, sigma, p, low, w, inv,
                                       neg_gram, e)
    out[0] = xh[4] + w[0]
    out[1] = xh[5] + w[1]
    out[2] = xh[6] + w[2]
    out[3] = xh[7] + w[3]
    out[4] = qdd0 + w[4]
    out[5] = qdd1 + w[5]
    out[6] = qdd2 + w[6]
    out[7] = qdd3 + w[7]
    lam = np.nan
    if first:
        lam = 0.0
        if invertible:
            # neg_gram is not needed any more: reduce it in place
            lam = -1.0 / _min_eig_sym8_inplace(neg_gram, work)
    return lam, dls


@njit
def _observer_workspace(field, kp, kd, p):
    """
    Work arrays of :func:`_observer_step_ws` (12, 8, 8), with the constants of a run written.

    Slot 0 holds the constant rows of ``J_Phi``, slot 1 the input Jacobian
    (rows 0-3), slots 4-6 the Gram tables; they depend on ``field``, ``kp``,
    ``kd`` and ``p`` only. The other slots are scratch.
    """
    ws = np.empty((12, 8, 8))
    _constant_rows_into(ws[0], p)
    _input_jacobian_into(ws[1][:4], field, kp, kd, p)
    _gram_tables_into(ws[0], ws[4:7])
    return ws


@njit
def observer_rhs(xh, args, first):
    """
    Observer vector field (15) with inputs held; returns ``(xhat_dot, lambda_min)``.

    ``args = (y, u, ref, field, gamma, eta, sigma, kp, kd, p)``. ``lambda_min``
    is computed only when ``first`` (else NaN); the DLS decision is exact at
    every call.
    """
    y, u, ref, field, gamma, eta, sigma, kp, kd, p = args
    ws = _observer_workspace(field, kp, kd, p)
    out = np.empty(8)
    lam, _ = _observer_stage(xh, y, u, ref, field, gamma, eta, sigma, kp, kd, p, first,
                             ws[1][:4], ws[1][4:], ws[0], ws[4:7], ws[2], ws[3], ws[7][:4],
                             ws[7][4], ws[7][5], out, ws[9], ws[10], ws[11][0])
    return out, lam


@njit
def observer_step(xh, y, u, ref, dt, field, gamma, eta, sigma, kp, kd, p):
    """
    Advance the estimate by one RK4 step with ``y``, ``u`` and ``ref`` held.

    Returns ``(xhat_next, lambda_min, dls_used)`` where ``lambda_min`` is
    ``min eig(J^T J)`` at ``xhat`` (the step's first stage) and ``dls_used``
    whether Algorithm 1 chose the damped inverse there.
    """
    ws = _observer_workspace(field, kp, kd, p)
    xn = np.empty(8)
    lam, dls = _observer_step_ws(xh, y, u, ref, dt, field, gamma, eta, sigma, kp, kd, p, ws, xn)
    return xn, lam, dls


@njit
def _observer_step_ws(xh, y, u, ref, dt, field, gamma, eta, sigma, kp, kd, p, ws, xn):
    """
    :func:`observer_step` writing ``xhat_next`` into ``xn`` (8,); returns ``(lambda, dls)``.

    ``ws`` are the work arrays of :func:`_observer_workspace`, made for the
    same ``field``, ``kp``, ``kd`` and ``p`` (a loop over steps makes them
    once); ``xn`` must not be ``xh``. The four stages share the work arrays
    and the stage combinations are fused loops; the arithmetic is that of
    the classical RK4 step ``x + (h / 6) (k1 + 2 k2 + 2 k3 + k4)`` on
    :func:`observer_rhs`.
    """
    jac = ws[0]
    dtau = ws[1][:4]
    rhs = ws[1][4:]
    jtj = ws[2]
    low = ws[3]
    tab = ws[4:7]
    work = ws[7][:4]
    v = ws[7][4]
    w = ws[7][5]
    xs = ws[7][6]
    ks = ws[8]
    h = dt
    hh = 0.5 * h
    inv = ws[9]
    neg_gram = ws[10]
    e = ws[11][0]
    lam = np.nan
    dls = False
    # the four stages in one loop, the first from a copy of xh: one call site, so that the
    # stage is inlined once (two sites took 8.6 s more to compile, for the same speed)
    for st in range(4):
        if st == 0:
            for i in range(8):
                xs[i] = xh[i]
        else:
            c = hh if st < 3 else h
            for i in range(8):
                xs[i] = xh[i] + c * ks[st - 1, i]
        lst, dst = _observer_stage(xs, y, u, ref, field, gamma, eta, sigma, kp, kd, p, st == 0,
                                   dtau, rhs, jac, tab, jtj, low, work, v, w, ks[st], inv,
                                   neg_gram, e)
        if st == 0:
            lam = lst
            dls = dst
    h6 = h / 6.0
    for i in range(8):
        xn[i] = xh[i] + h6 * (ks[0, i] + 2.0 * ks[1, i] + 2.0 * ks[2, i] + ks[3, i])
    return lam, dls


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


@njit
def _observer_record_workspace(field, kp, kd, rec):
    """:func:`_observer_workspace` for the parameters as a record array (:func:`params_record`)."""
    return _observer_workspace(field, kp, kd, rec[0])


@njit
def _observer_record_step(xh, y, u, ref, dt, field, gamma, eta, sigma, kp, kd, rec, ws, xn,
                          out):
    """
    One step of :class:`DriftObserver`: checks, innovation, RK4 step and clamped angles.

    ``rec`` is the :func:`params_record` of the model; ``ws`` the workspace
    of :func:`_observer_workspace`. Writes ``xhat_next`` into ``xn`` and into
    ``out`` (7,) the innovation ``y - h(xhat)`` and the clamped angles and
    rates of ``xhat_next``. Returns ``(status, lambda_min, dls_used)``:
    status 0, or 1 for a non-finite input and 2 for a non-finite estimate
    (then ``xn`` is not to be used). The arithmetic is that of
    :func:`observer_step`, to the bit.
    """
    for i in range(3):
        if not math.isfinite(y[i]):
            return 1, math.nan, False
    for i in range(2):
        if not math.isfinite(u[i]):
            return 1, math.nan, False
    for i in range(4):
        if not math.isfinite(ref[i]):
            return 1, math.nan, False
    p = rec[0]
    _outputs_into(xh, p, out[:3])
    for i in range(3):
        out[i] = y[i] - out[i]
    lam, dls = _observer_step_ws(xh, y, u, ref, dt, field, gamma, eta, sigma, kp, kd, p, ws, xn)
    for i in range(8):
        if not math.isfinite(xn[i]):
            return 2, lam, dls
    _clamped_angles_into(xn, p, out[3:7])
    return 0, lam, dls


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

    Notes
    -----
    A step is one compiled call (:func:`_observer_record_step`) on work
    arrays kept between steps, rebuilt when ``field``, ``kp`` or ``kd`` are
    assigned (not when modified in place): about a third of the cost of
    separate calls with the model as a named tuple.

    """

    def __init__(self, params, field='open_loop', gamma=(6.0, 11.0, 6.0, 3.0, 2.0),
                 eta=1e-3, sigma=1e-2, kp=(3.0, 1.0), kd=(1.5, 1.0), xhat0=None):
        if field not in FIELDS:
            raise ValueError(f'field: expected one of {sorted(FIELDS)}, got {field!r}')
        self.p = params
        self._rec = params_record(params)
        self.field = field
        self.gamma = _finite(gamma, 5, 'gamma')
        self.kp = _finite(kp, 2, 'kp')
        self.kd = _finite(kd, 2, 'kd')
        for name, val in (('eta', eta), ('sigma', sigma)):
            if not np.isfinite(val) or val <= 0.0:
                raise ValueError(f'{name}: must be a finite number > 0, got {val!r}')
        self.eta = float(eta)
        self.sigma = float(sigma)
        self._ws_key = None
        self._ws = None
        self._out = np.empty(7)
        self.reset(xhat0)

    def reset(self, xhat0=None):
        """Restart from ``xhat0`` (default zero)."""
        self.xhat = np.zeros(8) if xhat0 is None else _finite(xhat0, 8, 'xhat0')
        self.last = None
        self._thc = None

    @property
    def clamped(self):
        """Estimated clamped angles and rates ``(th_c1, th_c2, dth_c1, dth_c2)``."""
        thc = self._thc
        if thc is None or thc[0] is not self.xhat:
            thc = self._thc = (self.xhat, clamped_angles(self.xhat, self.p))
        return thc[1]

    def _workspace(self):
        """Return the field code; rebuild the work arrays when field, kp or kd were assigned."""
        src = (self.field, self.kp, self.kd)
        key = self._ws_key
        if key is None or src[0] != key[0] or src[1] is not key[1] or src[2] is not key[2]:
            field = FIELDS[self.field]
            self._kp = np.ascontiguousarray(self.kp, dtype=float)
            self._kd = np.ascontiguousarray(self.kd, dtype=float)
            self._ws = _observer_record_workspace(field, self._kp, self._kd, self._rec)
            self._field_code = field
            self._ws_key = src
        return self._field_code

    def step(self, y, u, ref, dt):
        """
        Advance by ``dt`` with the measurement ``y`` (3,), command ``u`` (2,), reference (4,).

        Returns an :class:`ObserverStepInfo`. Raises ``ValueError`` on a
        non-finite or wrongly sized input, leaving the estimate unchanged.
        """
        y_arr = np.asarray(y, dtype=float)
        u_arr = np.asarray(u, dtype=float)
        ref_arr = np.asarray(ref, dtype=float)
        if y_arr.shape != (3,) or u_arr.shape != (2,) or ref_arr.shape != (4,):
            _finite(y, 3, 'y')
            _finite(u, 2, 'u')
            _finite(ref, 4, 'ref')
        field = self._workspace()
        xn = np.empty(8)
        out = self._out
        status, lam, dls = _observer_record_step(
            self.xhat, y_arr, u_arr, ref_arr, float(dt), field, self.gamma, self.eta,
            self.sigma, self._kp, self._kd, self._rec, self._ws, xn, out)
        if status == 1:
            _finite(y, 3, 'y')
            _finite(u, 2, 'u')
            _finite(ref, 4, 'ref')
        if status == 2:
            raise FloatingPointError('observer estimate became non-finite; estimate kept')
        self.xhat = xn
        self._thc = (xn, out[3:7].copy())
        self.last = ObserverStepInfo(out[:3].copy(), float(lam), bool(dls))
        return self.last


def _finite(value, n, name):
    arr = np.array(value, dtype=float).reshape(-1) if np.ndim(value) else None
    if arr is None or arr.shape != (n,):
        raise ValueError(f'{name}: expected {n} numbers, got {value!r}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name}: must be finite, got {arr.tolist()!r}')
    return arr
