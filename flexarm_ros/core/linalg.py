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
    'gram',
    'is_positive_definite',
    'lu_solve',
    'min_eig_symmetric',
    'transpose_times',
]


@njit
def gram(a):
    """
    ``a^T a`` for a square matrix, as a sum of row outer products skipping zeros.

    The observer's J_Phi has six sparse rows; skipping their zeros makes this a
    third of the dense cost. The result is symmetric by construction.
    """
    n = a.shape[0]
    out = np.zeros((n, n))
    for k in range(n):
        for i in range(n):
            aki = a[k, i]
            if aki == 0.0:
                continue
            for j in range(i, n):
                out[i, j] += aki * a[k, j]
    for i in range(n):
        for j in range(i + 1, n):
            out[j, i] = out[i, j]
    return out


@njit
def transpose_times(a, v):
    """``a^T v`` for a square matrix and a vector."""
    n = a.shape[0]
    out = np.zeros(n)
    for k in range(n):
        vk = v[k]
        for i in range(n):
            out[i] += a[k, i] * vk
    return out


@njit
def lu_solve(a, b):
    """
    Solve ``a x = b`` by Gaussian elimination with partial pivoting.

    Returns ``(x, ok)``; ``ok`` is False when a pivot is exactly zero.
    ``a`` and ``b`` are not modified.
    """
    n = a.shape[0]
    m = a.copy()
    x = b.copy()
    for k in range(n):
        piv = k
        big = abs(m[k, k])
        for i in range(k + 1, n):
            if abs(m[i, k]) > big:
                big = abs(m[i, k])
                piv = i
        if big == 0.0:
            return x, False
        if piv != k:
            for j in range(n):
                tmp = m[k, j]
                m[k, j] = m[piv, j]
                m[piv, j] = tmp
            tmp = x[k]
            x[k] = x[piv]
            x[piv] = tmp
        inv = 1.0 / m[k, k]
        for i in range(k + 1, n):
            f = m[i, k] * inv
            if f != 0.0:
                for j in range(k + 1, n):
                    m[i, j] -= f * m[k, j]
                x[i] -= f * x[k]
    for k in range(n - 1, -1, -1):
        s = x[k]
        for j in range(k + 1, n):
            s -= m[k, j] * x[j]
        x[k] = s / m[k, k]
    return x, True


@njit
def _cholesky(a, shift):
    """Lower Cholesky factor of ``a - shift I``; ``(L, ok)``, ok False if not positive definite."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        s = a[j, j] - shift
        for k in range(j):
            s -= low[j, k] * low[j, k]
        if not s > 0.0:
            return low, False
        d = np.sqrt(s)
        low[j, j] = d
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= low[i, k] * low[j, k]
            low[i, j] = t / d
    return low, True


@njit
def is_positive_definite(a, shift):
    """
    Return True if the symmetric ``a - shift I`` is positive definite.

    That is, if ``min eig(a) > shift``.
    """
    _, ok = _cholesky(a, shift)
    return ok


@njit
def cholesky_solve(a, b, shift):
    """
    Solve ``(a - shift I) x = b`` for a symmetric positive definite left side.

    Returns ``(x, ok)``; ``ok`` is False if the matrix is not positive definite.
    """
    n = a.shape[0]
    low, ok = _cholesky(a, shift)
    x = b.copy()
    if not ok:
        return x, False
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
    return x, True


@njit
def min_eig_symmetric(a, psd=False):
    """
    Smallest eigenvalue of a symmetric matrix.

    Householder reduction to tridiagonal form, then bisection on the Sturm
    sequence count. The bracket starts from the Gershgorin lower bound and the
    smallest diagonal entry (a Rayleigh quotient, hence an upper bound); the
    result is accurate to ``1e-10`` relative or to the rounding level
    ``4 eps max|lambda|`` of the data, whichever is larger. With ``psd`` (the
    matrix is known to be positive semidefinite, e.g. a Gram matrix) the
    bracket starts at ``-4 eps max|lambda|`` instead.
    """
    n = a.shape[0]
    m = a.copy()
    for k in range(n - 2):
        norm = 0.0
        for i in range(k + 1, n):
            norm += m[i, k] * m[i, k]
        norm = np.sqrt(norm)
        if norm == 0.0:
            continue
        alpha = -norm if m[k + 1, k] >= 0.0 else norm
        v = np.zeros(n)
        for i in range(k + 1, n):
            v[i] = m[i, k]
        v[k + 1] -= alpha
        vv = 0.0
        for i in range(k + 1, n):
            vv += v[i] * v[i]
        if vv == 0.0:
            continue
        beta = 2.0 / vv
        pvec = np.zeros(n)
        for i in range(k + 1, n):
            s = 0.0
            for j in range(k + 1, n):
                s += m[i, j] * v[j]
            pvec[i] = beta * s
        kk = 0.0
        for i in range(k + 1, n):
            kk += v[i] * pvec[i]
        kk *= 0.5 * beta
        for i in range(k + 1, n):
            pvec[i] -= kk * v[i]
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                m[i, j] -= v[i] * pvec[j] + pvec[i] * v[j]
        m[k + 1, k] = alpha
        m[k, k + 1] = alpha
    d = np.empty(n)
    e2 = np.zeros(n)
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
    if psd:
        lo = max(lo, -tol)
    while hi - lo > max(tol, 1e-10 * abs(hi)):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        count = 0
        qv = d[0] - mid
        if qv < 0.0:
            count += 1
        for i in range(1, n):
            if qv == 0.0:
                qv = np.finfo(np.float64).eps * scale
            qv = d[i] - mid - e2[i] / qv
            if qv < 0.0:
                count += 1
        if count >= 1:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)
