"""
PD trajectory controller (17) on the clamped angles, with pluggable references (20).

::

    u = KP (th_c,des - th_c_hat) + KD (dth_c,des - dth_c_hat)

The law uses the estimated clamped angles and rates only. A reference is
encoded for the kernels as ``(kind, coef, times, points)``:

``sinusoid`` (kind 0)
    ``coef`` rows: amplitude, omega [rad/s], phase, offset (4, 2);
    ``th_d = A sin(omega t + phase) + offset``. The paper's (20) is
    ``A = (2, 2)``, ``omega = (0.05 pi, 0.1 pi)``.
``setpoint`` (kind 1)
    ``coef[0]`` the constant set-point (zero rate).
``waypoints`` (kind 2)
    piecewise-linear through ``points[i]`` at ``times[i]``, held before the
    first and after the last waypoint; the rate is the segment slope.
"""

import math

import numpy as np

from ._jit import njit
from .names import REFERENCE_KINDS

__all__ = [
    'PDController',
    'REFERENCE_KINDS',
    'Reference',
    'pd_law',
    'reference_eval',
]


@njit
def reference_eval(t, kind, coef, times, points):
    """Return the reference ``(th_c1,d, th_c2,d, dth_c1,d, dth_c2,d)`` at ``t``, shape (4,)."""
    out = np.empty(4)
    _reference_eval_into(t, kind, coef, times, points, out)
    return out


@njit
def _reference_eval_into(t, kind, coef, times, points, out):
    """:func:`reference_eval` written into ``out`` (4,)."""
    for i in range(4):
        out[i] = 0.0
    if kind == 0:
        for i in range(2):
            arg = coef[1, i] * t + coef[2, i]
            out[i] = coef[0, i] * math.sin(arg) + coef[3, i]
            out[2 + i] = coef[0, i] * coef[1, i] * math.cos(arg)
    elif kind == 1:
        out[0] = coef[0, 0]
        out[1] = coef[0, 1]
    else:
        n = times.shape[0]
        if t <= times[0]:
            out[0] = points[0, 0]
            out[1] = points[0, 1]
        elif t >= times[n - 1]:
            out[0] = points[n - 1, 0]
            out[1] = points[n - 1, 1]
        else:
            k = np.searchsorted(times, t, side='right') - 1
            span = times[k + 1] - times[k]
            a = (t - times[k]) / span
            for i in range(2):
                slope = (points[k + 1, i] - points[k, i]) / span
                out[i] = points[k, i] + a * (points[k + 1, i] - points[k, i])
                out[2 + i] = slope


@njit
def pd_law(thc_hat, ref, kp, kd):
    """PD torque (17) from the estimated clamped angles and rates ``thc_hat`` (4,)."""
    u = np.empty(2)
    _pd_law_into(thc_hat, ref, kp, kd, u)
    return u


@njit
def _pd_law_into(thc_hat, ref, kp, kd, u):
    """:func:`pd_law` written into ``u`` (2,)."""
    for i in range(2):
        u[i] = kp[i] * (ref[i] - thc_hat[i]) + kd[i] * (ref[2 + i] - thc_hat[2 + i])


class Reference:
    """
    A reference trajectory for the clamped angles.

    Build one with :meth:`sinusoid`, :meth:`setpoint` or :meth:`waypoints`;
    call it with a time to get ``(th_d (2,), dth_d (2,))`` stacked as (4,).
    """

    def __init__(self, kind, coef, times=None, points=None):
        if kind not in REFERENCE_KINDS:
            raise ValueError(f'reference.type: expected one of {sorted(REFERENCE_KINDS)}, '
                             f'got {kind!r}')
        self.kind = kind
        self.coef = np.ascontiguousarray(coef, dtype=float).reshape(4, 2)
        self.times = np.zeros(1) if times is None else np.ascontiguousarray(times, dtype=float)
        self.points = (np.zeros((1, 2)) if points is None
                       else np.ascontiguousarray(points, dtype=float).reshape(-1, 2))

    @classmethod
    def sinusoid(cls, amplitude=(2.0, 2.0), omega=(0.05 * math.pi, 0.1 * math.pi),
                 phase=(0.0, 0.0), offset=(0.0, 0.0)):
        """Build ``A sin(omega t + phase) + offset``; the defaults are the paper's (20)."""
        return cls('sinusoid', np.array([amplitude, omega, phase, offset], dtype=float))

    @classmethod
    def setpoint(cls, value):
        """Build a constant set-point (2,) [rad]."""
        coef = np.zeros((4, 2))
        coef[0] = np.asarray(value, dtype=float)
        return cls('setpoint', coef)

    @classmethod
    def waypoints(cls, times, positions):
        """Piecewise-linear through ``positions`` (m, 2) at strictly increasing ``times``."""
        times = np.asarray(times, dtype=float)
        positions = np.asarray(positions, dtype=float)
        if times.ndim != 1 or times.size < 2 or positions.shape != (times.size, 2):
            raise ValueError('reference.waypoints: need m >= 2 times and m positions of 2')
        if np.any(np.diff(times) <= 0.0):
            raise ValueError('reference.times: must be strictly increasing')
        return cls('waypoints', np.zeros((4, 2)), times, positions)

    @property
    def kernel_args(self):
        """``(kind, coef, times, points)`` as taken by :func:`reference_eval`."""
        return REFERENCE_KINDS[self.kind], self.coef, self.times, self.points

    def __call__(self, t):
        """Return the reference (4,) at time ``t`` [s]."""
        return reference_eval(float(t), *self.kernel_args)


class PDController:
    """
    The PD law (17) with its reference.

    Parameters
    ----------
    kp, kd : sequence of 2 floats
        Diagonal gains.
    reference : Reference, optional
        Defaults to the paper's sinusoids (20).

    """

    def __init__(self, kp=(3.0, 1.0), kd=(1.5, 1.0), reference=None):
        self.kp = np.asarray(kp, dtype=float).reshape(2)
        self.kd = np.asarray(kd, dtype=float).reshape(2)
        self.reference = Reference.sinusoid() if reference is None else reference

    def command(self, t, thc_hat):
        """Return the torque command, shape (2,), and the reference (4,) tracked at time ``t``."""
        thc_hat = np.asarray(thc_hat, dtype=float).reshape(4)
        ref = self.reference(t)
        return pd_law(thc_hat, ref, self.kp, self.kd), ref
