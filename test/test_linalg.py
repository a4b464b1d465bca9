"""
The observer's small linear algebra (``flexarm_ros.core.linalg``) against numpy.

The Cholesky kernels are checked through :func:`~flexarm_ros.core.linalg.cholesky_solve`
and :func:`~flexarm_ros.core.linalg.is_positive_definite`, the smallest eigenvalue
through the observer's own kernel (``_min_eig_sym8_inplace``, which reads the lower
triangle, as ``numpy.linalg.eigvalsh`` does).

The matrices are 8x8: symmetric positive definite ones (condition numbers up
to 1e8), Gram matrices scaled like the observer's J^T J (entries up to 1e8),
the observer's own J^T J at random states, indefinite and exactly singular cases.
"""

import functools
import math

import numpy as np
import pytest

from flexarm_ros.core import linalg
from flexarm_ros.core.observer import phi_jacobian
from flexarm_ros.core.params import model_params, params_scalar

EPS = np.finfo(float).eps
N = 8
P = params_scalar(model_params())  # the kernels' one parameter type (compiled once)


def random_orthogonal(rng, n=N):
    q, r = np.linalg.qr(rng.normal(size=(n, n)))
    return q * np.sign(np.diag(r))


def observer_jacobian(seed):
    """J_Phi (open-loop field) at a random state, as the observer builds it."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-math.pi, math.pi, 2), rng.uniform(-0.5, 0.5, 2),
                        rng.uniform(-3.0, 3.0, 4)])
    jac, _ = phi_jacobian(x, rng.normal(size=2), np.zeros(4), 0, np.array([3.0, 1.0]),
                          np.array([1.5, 1.0]), P)
    return jac


def spd_matrices():
    """Symmetric positive definite matrices, among them J^T J with entries up to 1e8."""
    rng = np.random.default_rng(12)
    mats = {}
    a = rng.normal(size=(N, N))
    mats['gram_normal'] = a.T @ a + 0.1 * np.eye(N)
    mats['spd_cond1e8'] = (lambda u: u @ np.diag(np.logspace(3, -5, N)) @ u.T)(
        random_orthogonal(rng))
    j = np.diag(np.logspace(0, 4, N)) @ rng.normal(size=(N, N))
    mats['jtj_1e8'] = j.T @ j
    j = np.diag([1.0, 1.0, 1e4, 1.0, 1.0, 1e4, 1.0, 1.0]) @ rng.normal(size=(N, N))
    mats['jtj_rows'] = j.T @ j
    for seed in (0, 1, 2):
        j = observer_jacobian(seed)
        mats[f'observer_jtj{seed}'] = j.T @ j
    mats['diag'] = np.diag(np.logspace(-2, 6, N))
    return mats


def symmetric_matrices():
    rng = np.random.default_rng(13)
    mats = dict(spd_matrices())
    a = rng.normal(size=(N, N))
    mats['indefinite'] = a + a.T
    mats['negative_definite'] = -spd_matrices()['gram_normal']
    u = random_orthogonal(rng)
    mats['repeated_min'] = u @ np.diag([-2.0, -2.0, -2.0, 1.0, 3.0, 3.0, 5.0, 7.0]) @ u.T
    mats['tridiagonal'] = (np.diag(rng.normal(size=N)) + np.diag(np.ones(N - 1), 1)
                           + np.diag(np.ones(N - 1), -1))
    mats['zero'] = np.zeros((N, N))
    mats['rank1_1e8'] = 1e8 * np.outer(np.arange(1.0, N + 1), np.arange(1.0, N + 1)) / N ** 2
    return mats


# The matrices are made when a test asks (not at import: every xdist worker collects this
# module, and phi_jacobian would compile in each before the session's warm-up is done);
# their names are here for the parametrizations (test_matrix_names checks them).
SPD_NAMES = sorted(['gram_normal', 'spd_cond1e8', 'jtj_1e8', 'jtj_rows', 'observer_jtj0',
                    'observer_jtj1', 'observer_jtj2', 'diag'])
SYM_NAMES = sorted(SPD_NAMES + ['indefinite', 'negative_definite', 'repeated_min',
                                'tridiagonal', 'zero', 'rank1_1e8'])
SPD = functools.cache(spd_matrices)
SYM = functools.cache(symmetric_matrices)


def test_matrix_names():
    assert sorted(SPD()) == SPD_NAMES and sorted(SYM()) == SYM_NAMES


def rhs(seed=21):
    return np.random.default_rng(seed).normal(size=N)


# ----------------------------------------------------------------------------
# cholesky_solve, is_positive_definite

def shifts_for(a):
    """Shifts that keep ``a - shift I`` positive definite: 0, the DLS -sigma's, 0.5 lambda_min."""
    lam = np.linalg.eigvalsh(a)[0]
    return [0.0, -1e-2, -1.0, -1e3, 0.5 * lam]


@pytest.mark.parametrize('name', SPD_NAMES)
def test_cholesky_solve_with_shifts(name):
    a = SPD()[name]
    b = rhs()
    a0 = a.copy()
    for shift in shifts_for(a):
        m = a - shift * np.eye(N)
        x, ok = linalg.cholesky_solve(a, b, shift)
        assert ok, shift
        np.testing.assert_array_equal(a, a0)
        x_np = np.linalg.solve(m, b)
        cond = np.linalg.cond(m)
        err = np.linalg.norm(x - x_np) / np.linalg.norm(x_np)
        assert err <= max(1e-14, 100 * N * EPS * cond), (shift, err, cond)
        res = np.linalg.norm(m @ x - b) / (np.linalg.norm(m, 2) * np.linalg.norm(x))
        assert res < 100 * N * EPS, (shift, res)


@pytest.mark.parametrize('name', SYM_NAMES)
def test_is_positive_definite_matches_eigenvalues(name):
    a = SYM()[name]
    eig = np.linalg.eigvalsh(a)
    lam, big = eig[0], max(np.max(np.abs(eig)), 1e-300)
    # stay clear of lambda_min by more than the rounding level of the data
    margin = max(1e-6 * abs(lam), 1e3 * EPS * big, 1e-12)
    for shift in (lam - margin, lam + margin, lam - 10.0, lam + 10.0, 0.0):
        if abs(shift - lam) < margin:
            continue
        assert bool(linalg.is_positive_definite(a, shift)) == (lam > shift), (shift, lam)


@pytest.mark.parametrize('name', ['indefinite', 'negative_definite', 'repeated_min', 'zero'])
def test_cholesky_solve_not_positive_definite(name):
    a = SYM()[name]
    b = rhs()
    x, ok = linalg.cholesky_solve(a, b, 0.0)
    assert not ok
    np.testing.assert_array_equal(x, b)


def test_cholesky_singular_gram():
    j = np.random.default_rng(5).normal(size=(N, N))
    j[:, 4] = 0.0
    jtj = j.T @ j                       # exact zero row and column 4
    assert not linalg.is_positive_definite(jtj, 0.0)
    assert not linalg.cholesky_solve(jtj, rhs(), 0.0)[1]
    # the damped system (sigma I + J^T J) is fine
    x, ok = linalg.cholesky_solve(jtj, rhs(), -1e-2)
    assert ok
    np.testing.assert_allclose(x, np.linalg.solve(jtj + 1e-2 * np.eye(N), rhs()),
                               rtol=1e-10)


def test_cholesky_shift_at_eigenvalue():
    a = np.diag(np.arange(1.0, N + 1))
    assert linalg.is_positive_definite(a, 0.999)
    assert not linalg.is_positive_definite(a, 1.0)     # a - I is singular: not PD
    assert not linalg.cholesky_solve(a, rhs(), 1.0)[1]


def test_cholesky_rejects_nan():
    a = np.eye(N)
    a[2, 2] = np.nan
    assert not linalg.is_positive_definite(a, 0.0)
    assert not linalg.cholesky_solve(a, rhs(), 0.0)[1]


# ----------------------------------------------------------------------------
# the smallest eigenvalue

def min_eig(a):
    """Return the observer's smallest eigenvalue of the symmetric 8x8 ``a`` (lower triangle)."""
    return linalg._min_eig_sym8_inplace(np.array(a, dtype=float), np.empty((4, N)))


@pytest.mark.parametrize('name', SYM_NAMES)
def test_min_eig(name):
    a = SYM()[name]
    eig = np.linalg.eigvalsh(a)
    lam = min_eig(a)
    big = np.max(np.abs(eig))
    # docstring: 1e-10 relative or 4 eps max|lambda|; numpy's own error is ~n eps max|lambda|
    tol = 1e-9 * abs(eig[0]) + 64 * EPS * big
    np.testing.assert_allclose(lam, eig[0], rtol=0, atol=tol)


@pytest.mark.parametrize('seed', range(20))
def test_min_eig_random_gram(seed):
    rng = np.random.default_rng(100 + seed)
    j = np.diag(10.0 ** rng.uniform(-2, 4, N)) @ rng.normal(size=(N, N))
    jtj = j.T @ j
    eig = np.linalg.eigvalsh(jtj)
    tol = 1e-9 * abs(eig[0]) + 64 * EPS * np.max(np.abs(eig))
    np.testing.assert_allclose(min_eig(jtj), eig[0], rtol=0, atol=tol)


@pytest.mark.xfail(strict=True, reason=(
    "limit of any Gram-based method: on the observer's J^T J (max eig ~1e10) "
    "min_eig's error is its documented 4 eps max|lambda| ~ 1e-5, larger than "
    'lambda_min itself (1e-7..1e-4); the observer therefore computes lambda_min from '
    'J^-1 (test_observer.py checks that value against the SVD)'))
@pytest.mark.parametrize('seed', range(4))
def test_min_eig_relative_accuracy_on_observer_gram(seed):
    j = observer_jacobian(seed)
    jtj = j.T @ j
    sv = np.linalg.svd(j, compute_uv=False)
    np.testing.assert_allclose(np.linalg.eigvalsh(jtj)[0], sv[-1] ** 2, rtol=1e-5)
    np.testing.assert_allclose(min_eig(jtj), np.linalg.eigvalsh(jtj)[0],
                               rtol=1e-6)
