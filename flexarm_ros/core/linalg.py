"""
Small dense linear algebra for the observer's 8x8 problems, written for numba.

LAPACK through numpy costs several microseconds per call on matrices this small,
most of it wrapper overhead; these loops cost a fraction of that. Each is checked
against numpy in the tests.
"""

import numpy as np

from ._jit import njit

__all__ = [
    'cholesky_solve',
    'is_positive_definite',
]


@njit(inline='always')
def _cholesky_into(a, shift, low):
    """
    Lower Cholesky factor of ``a - shift I`` written into ``low``; False if not positive definite.

    Only the lower triangle of ``low`` is written (and read by the solves); on
    failure the columns after the failing one are left as they were.
    """
    n = a.shape[0]
    for j in range(n):
        s = a[j, j] - shift
        for k in range(j):
            s -= low[j, k] * low[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        low[j, j] = d
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= low[i, k] * low[j, k]
            low[i, j] = t / d
    return True


@njit(inline='always')
def _cholesky_solve_into(low, x):
    """Solve ``L L^T z = x`` in place for the lower factor ``low`` of :func:`_cholesky_into`."""
    n = low.shape[0]
    for i in range(n):
        s = x[i]
        for k in range(i):
            s -= low[i, k] * x[k]
        x[i] = s / low[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= low[k, i] * x[k]
        x[i] = s / low[i, i]


@njit
def is_positive_definite(a, shift):
    """
    Return True if the symmetric ``a - shift I`` is positive definite.

    That is, if ``min eig(a) > shift``.
    """
    n = a.shape[0]
    return _cholesky_into(a, shift, np.empty((n, n)))


@njit
def cholesky_solve(a, b, shift):
    """
    Solve ``(a - shift I) x = b`` for a symmetric positive definite left side.

    Returns ``(x, ok)``; ``ok`` is False if the matrix is not positive definite.
    """
    n = a.shape[0]
    low = np.empty((n, n))
    ok = _cholesky_into(a, shift, low)
    x = b.copy()
    if not ok:
        return x, False
    _cholesky_solve_into(low, x)
    return x, True


@njit
def _min_eig_sym8_inplace(m, work):
    """
    Smallest eigenvalue of the symmetric 8x8 ``m`` given by its lower triangle.

    Householder reduction to tridiagonal form (:func:`_tridiagonalize_sym8`),
    then bisection on the Sturm sequence count (:func:`_tridiagonal_min_eig`).
    The bracket starts from the Gershgorin lower bound and the smallest
    diagonal entry (a Rayleigh quotient, hence an upper bound); the result is
    accurate to ``1e-10`` relative or to the rounding level ``4 eps
    max|lambda|`` of the data, whichever is larger. Overwrites ``m``;
    ``work`` (>= 4, 8) is scratch.
    """
    _tridiagonalize_sym8(m, work[0], work[1])
    return _tridiagonal_min_eig(m, work[2], work[3])


@njit
def _tridiagonal_min_eig(m, d, e2):
    """
    Smallest eigenvalue of the tridiagonal matrix in ``m`` (diagonal and subdiagonal).

    Bisection on the Sturm count from the bracket of :func:`_min_eig_sym8_inplace`.
    Each round evaluates the count at the midpoint and, speculatively, at both
    midpoints the next step may take: the three recurrences are independent,
    so they overlap in the CPU's pipeline and two bisection steps cost little
    more than one. The midpoints, counts and stopping tests are exactly those
    of plain bisection, so the result is the same to the bit. ``d``, ``e2``
    (n,) are scratch.
    """
    n = m.shape[0]
    lo = np.inf
    hi = np.inf
    for i in range(n):
        d[i] = m[i, i]
    for i in range(1, n):
        e2[i] = m[i, i - 1] * m[i, i - 1]
    top = -np.inf
    for i in range(n):
        r = 0.0
        if i > 0:
            r += abs(m[i, i - 1])
        if i < n - 1:
            r += abs(m[i + 1, i])
        lo = min(lo, d[i] - r)
        top = max(top, d[i] + r)
        hi = min(hi, d[i])
    scale = max(abs(lo), abs(top), 1e-300)
    tol = 4.0 * np.finfo(np.float64).eps * scale
    small = np.finfo(np.float64).eps * scale
    while hi - lo > max(tol, 1e-10 * abs(hi)):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        left = 0.5 * (lo + mid)
        right = 0.5 * (mid + hi)
        c_mid, c_left, c_right = _sturm_counts3(d, e2, n, mid, left, right, small)
        if c_mid >= 1:
            hi = mid
            mid = left
            count = c_left
        else:
            lo = mid
            mid = right
            count = c_right
        # the next bisection step, whose midpoint 0.5 (lo + hi) is ``mid`` now
        if not hi - lo > max(tol, 1e-10 * abs(hi)):
            break
        if mid <= lo or mid >= hi:
            break
        if count >= 1:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


@njit
def _tridiagonalize_sym8(m, v, pvec):
    """
    Householder reduction of the symmetric 8x8 ``m`` in place, on its lower triangle only.

    Row ``i`` of the symmetric matrix is read as column ``i`` of the lower
    triangle. On return the diagonal of ``m`` and its subdiagonal hold the
    tridiagonal matrix; the other entries are not read any more. ``v``,
    ``pvec`` (8,) are scratch. The size is a literal so that the compiler can
    unroll the loops.
    """
    for k in range(6):
        norm = 0.0
        for i in range(k + 1, 8):
            norm += m[i, k] * m[i, k]
        norm = np.sqrt(norm)
        if norm == 0.0:
            continue
        alpha = -norm if m[k + 1, k] >= 0.0 else norm
        for i in range(k + 1, 8):
            v[i] = m[i, k]
        v[k + 1] -= alpha
        vv = 0.0
        for i in range(k + 1, 8):
            vv += v[i] * v[i]
        if vv == 0.0:
            continue
        beta = 2.0 / vv
        for i in range(k + 1, 8):
            s = 0.0
            for j in range(k + 1, i):
                s += m[i, j] * v[j]
            for j in range(i, 8):
                s += m[j, i] * v[j]
            pvec[i] = beta * s
        kk = 0.0
        for i in range(k + 1, 8):
            kk += v[i] * pvec[i]
        kk *= 0.5 * beta
        for i in range(k + 1, 8):
            pvec[i] -= kk * v[i]
        for i in range(k + 1, 8):
            vi = v[i]
            pi = pvec[i]
            for j in range(k + 1, i + 1):
                m[i, j] -= vi * pvec[j] + pi * v[j]
        m[k + 1, k] = alpha


@njit(inline='always')
def _sturm_counts3(d, e2, n, x_a, x_b, x_c, small):
    """
    Sturm counts (eigenvalues below) at three points, by three interleaved recurrences.

    Each recurrence is the one of plain bisection: pivots ``q_i = d_i - x -
    e2_i / q_(i-1)``, a zero pivot replaced by ``small``.
    """
    q_a = d[0] - x_a
    q_b = d[0] - x_b
    q_c = d[0] - x_c
    c_a = 1 if q_a < 0.0 else 0
    c_b = 1 if q_b < 0.0 else 0
    c_c = 1 if q_c < 0.0 else 0
    for i in range(1, n):
        if q_a == 0.0:
            q_a = small
        if q_b == 0.0:
            q_b = small
        if q_c == 0.0:
            q_c = small
        q_a = d[i] - x_a - e2[i] / q_a
        q_b = d[i] - x_b - e2[i] / q_b
        q_c = d[i] - x_c - e2[i] / q_c
        if q_a < 0.0:
            c_a += 1
        if q_b < 0.0:
            c_b += 1
        if q_c < 0.0:
            c_c += 1
    return c_a, c_b, c_c
