"""
Isolation: which motor or which link, and how large, from the residual detector.

The residual detector (:mod:`~flexarm_ros.core.residual`) estimates the
disturbance ``d`` (2,) in joint-torque space. The causes the emulator models
leave these signatures in it:

==========================  =========================================  ==============
cause                       ``d``                                      direction
==========================  =========================================  ==============
motor i, efficiency ``e``   ``(e - 1) u_i``                            joint i only
motor i, zero / stuck       ``-u_i`` / ``u_i(t0) - u_i``               joint i only
motor i, bias ``b``         ``b``                                      joint i only
contact on link 1           ``s l1 n(th_1) . F``                       joint 1 only
contact on link 2           ``J_P(th_c)^T F`` (paper's mapping)        both joints
==========================  =========================================  ==============

So a contact on link 1 enters exactly as a torque on joint 1, as any fault
of motor 1 does: by direction they are one class, **joint 1 (motor 1 or
link 1)**. Their time courses differ (a loss or a stuck motor follows the
command ``u_1``; a contact, like a bias, does not), but in the closed loop
the controller answers a contact by moving ``u_1`` against it, so over a
short window a contact can follow the command too: the time course is
reported as a fact (``follows``, with the efficiency a loss would have), not
as the class (campaigns measure it at chance level for telling the two
apart). A motor-1 bias and a contact on link 1 are the same near-constant
torque on joint 1 (the contact's drifts only with ``th_1``). A contact on
link 2 gives both joints a torque, unless its line of action passes through
a joint.

The decision, over the window from the start of the exceedance that raised
the flag (``s > 1``) to ``window`` seconds later (or to the switch, if later),
its first :data:`SKIP` share left out (the filter's rise after the onset,
when ``d_hat`` has not settled in its direction):

1. direction: ``rms_i = sqrt(mean d_i^2)`` [N m] (the torques themselves: a
   single motor's fault or a link-1 contact leaves only what the filter
   leaks on the other joint); joint 1 only if
   ``rms_2 < ratio rms_1``, joint 2 only if ``rms_1 < ratio rms_2``, else both
   (a contact on link 2);
2. for one joint ``i``, whether ``d_i`` *follows the command* (``follows``):
   a loss ``d_i = a u_i`` (fit through the origin, ``a`` in
   ``[-1.15, -min_slope]``, explaining at least ``min_fit`` of the energy of
   ``d_i``: efficiency ``max(1 + a, 0)``, 0 for a motor giving nothing) or a
   stuck motor ``d_i = c - u_i`` (slope within 0.4 of -1); both need ``d_i``
   to vary with ``u_i`` (correlation explaining ``min_fit`` of the variance;
   when both fit, the smaller residual wins). The class: a fault of motor 2
   for joint 2 alone (a bias if it does not follow), joint 1 (motor 1 or link
   1) for joint 1 alone, a contact on link 2 for both;
3. size: the mean ``d_i`` [N m] (and the efficiency of a loss);
   for a contact on link 2 the force at the tip ``O2e`` equivalent to the
   mean ``d`` (``F = J_O2e(th_c)^-T d``: with the paper's mapping the point of
   contact is not identifiable from one configuration, any point of the link
   with another force gives the same ``d``), for joint 1 alone the normal
   force at the elbow ``O1`` (``d_1 / l1``).

State array (:data:`ISO_SIZE`): running sums of the window, the decision and
its time. Results (:data:`RESULT_FIELDS`) are floats.
"""

import math

import numpy as np

from ._jit import njit
from .model import rigid_point_jacobian
from .names import CLASSES, describe, RESULT_FIELDS

__all__ = ['CLASSES', 'ISO_SIZE', 'Isolator', 'MIN_FIT', 'MIN_SLOPE', 'RATIO', 'RESULT_FIELDS',
           'SKIP',
           'describe', 'isolation_init', 'isolation_series', 'isolation_update']

#: Share of the window left out at its start (the filter's rise after the onset).
SKIP = 0.4
#: Default decision constants: direction ratio, least loss slope, least explained share.
RATIO = 0.3
MIN_SLOPE = 0.1
MIN_FIT = 0.6
_N_RES = len(RESULT_FIELDS)
# sums: n, then per joint (u, d, uu, ud, dd), the measured angles (2)
_SUMS = 1 + 10 + 2
#: Length of the isolation state: start time, sums, result.
ISO_SIZE = 1 + _SUMS + _N_RES


@njit
def isolation_init(state):
    """Clear the isolation state (no window, no decision)."""
    for i in range(ISO_SIZE):
        state[i] = 0.0
    state[0] = np.nan
    for i in range(_N_RES):
        state[1 + _SUMS + i] = np.nan
    state[1 + _SUMS] = 0.0


@njit
def _clear_sums(state):
    for i in range(1, 1 + _SUMS):
        state[i] = 0.0


@njit
def _follows(state, j, min_slope, min_fit):
    """
    Whether ``d_j`` follows the command ``u_j`` over the window, as a fault of motor j does.

    Returns the efficiency ``1 + a`` of a loss (``d = a u``, ``a`` in
    ``[-1.15, -min_slope]``, the fit through the origin explaining at least
    ``min_fit`` of the energy of ``d``), -1.0 for a stuck motor (``d = c - u``:
    the fit of ``d`` on ``u`` of slope within 0.4 of -1 explaining ``min_fit``
    of its variance), the one whose model ``d = a u`` or ``d = c - u`` leaves
    the smaller residual when both qualify, else NaN (a torque that does not
    follow the command). Both need ``d`` to vary with ``u`` (their correlation
    explaining ``min_fit`` of the variance of ``d``): under a steady command a
    loss and a constant torque are alike.
    """
    n = state[1]
    su = state[2 + 5 * j]
    sd = state[3 + 5 * j]
    suu = state[4 + 5 * j]
    sud = state[5 + 5 * j]
    sdd = state[6 + 5 * j]
    var_u = suu / n - (su / n) ** 2
    var_d = sdd / n - (sd / n) ** 2
    cov = sud / n - (su / n) * (sd / n)
    stuck = np.inf  # the residual energy of d = c - u, if that fit qualifies
    # d must vary with u: a constant command cannot tell a fault from a constant torque
    varies = var_u > 1e-10 and var_d > 1e-14 and cov * cov / (var_u * var_d) >= min_fit
    if varies:
        slope = cov / var_u
        if abs(slope + 1.0) <= 0.4:
            stuck = max(sdd + 2.0 * sud + suu - (sd + su) ** 2 / n, 0.0)
    if varies and suu > 1e-14 and sdd > 1e-18:
        a = sud / suu
        loss = sdd - a * sud  # the residual energy of d = a u
        # a loss of 90 % (d = -0.9 u) fits both through the origin: the better fit wins
        if -1.15 <= a <= -min_slope and 1.0 - loss / sdd >= min_fit and loss <= stuck:
            return max(1.0 + a, 0.0)
    return -1.0 if stuck < np.inf else np.nan


@njit
def _decide(state, t, thresholds, ratio, min_slope, min_fit, p, res):
    """Write the decision of the window's sums into ``res``."""
    n = state[1]
    rms = np.empty(2)
    mean_d = np.empty(2)
    for i in range(2):
        mean_d[i] = state[3 + 5 * i] / n
        rms[i] = math.sqrt(max(state[6 + 5 * i] / n, 0.0))
    for i in range(_N_RES):
        res[i] = np.nan
    res[0] = 1.0
    res[9] = t
    res[10] = state[0]
    res[4] = mean_d[0]
    res[5] = mean_d[1]
    res[2] = 0.0
    res[3] = 0.0
    if rms[1] < ratio * rms[0] or rms[0] < ratio * rms[1]:
        j = 0 if rms[1] < ratio * rms[0] else 1
        eff = _follows(state, j, min_slope, min_fit)
        res[11] = 0.0 if np.isnan(eff) else 1.0
        res[6] = eff if eff >= 0.0 else np.nan
        if j == 1:
            res[1] = 1.0
            res[2] = 2.0
        else:
            res[1] = 3.0
            res[2] = 1.0
            res[3] = 1.0
            res[7] = mean_d[0] / p.l1  # normal force at O1, in the link's frame
            res[8] = 0.0
    else:
        res[1] = 2.0
        res[3] = 2.0
        res[11] = 0.0
        thc = np.empty(2)
        thc[0] = state[12] / n
        thc[1] = state[13] / n
        # link 2 as an int64, not the literal 2: the argument types of the collision model's
        # call, so that the two share one compiled (and cached) signature
        jac = rigid_point_jacobian(thc, np.int64(2), 1.0, p)
        det = jac[0, 0] * jac[1, 1] - jac[0, 1] * jac[1, 0]
        if abs(det) > 1e-9:
            # solve J^T F = d
            res[7] = (jac[1, 1] * mean_d[0] - jac[1, 0] * mean_d[1]) / det
            res[8] = (-jac[0, 1] * mean_d[0] + jac[0, 0] * mean_d[1]) / det


@njit
def isolation_update(state, flag, stat, d, u, y, t, window, thresholds, ratio, min_slope,
                     min_fit, p):
    """
    Feed one sample of the residual detector; return True when a decision is made.

    ``flag`` and ``stat`` are the detector's after this sample, ``d`` (2,)
    its estimate, ``u`` (2,) the command, ``y`` (>= 2,) the measured clamped
    angles. The window starts with the first sample of ``stat > 1`` in flag 2
    and is cleared when ``stat`` falls back before the switch; once the flag
    is 3 the decision comes when the window is ``window`` seconds long, and
    holds until the flag returns to 2 (which clears it).
    """
    res = state[1 + _SUMS:]
    if flag != 3:
        if res[0] == 1.0 and flag == 2:
            isolation_init(state)
        if flag == 2 and stat > 1.0:
            if np.isnan(state[0]):
                _clear_sums(state)
                state[0] = t
        elif flag == 2:
            state[0] = np.nan
            _clear_sums(state)
            return False
        else:
            return False
    elif res[0] == 1.0:
        return False
    elif np.isnan(state[0]):
        state[0] = t
    if t - state[0] < SKIP * window - 1e-9:
        return False  # the filter's rise: not summed
    state[1] += 1.0
    for i in range(2):
        state[2 + 5 * i] += u[i]
        state[3 + 5 * i] += d[i]
        state[4 + 5 * i] += u[i] * u[i]
        state[5 + 5 * i] += u[i] * d[i]
        state[6 + 5 * i] += d[i] * d[i]
    state[12] += y[0]
    state[13] += y[1]
    if flag == 3 and t - state[0] >= window - 1e-9:
        _decide(state, t, thresholds, ratio, min_slope, min_fit, p, res)
        return True
    return False


@njit
def isolation_series(t, flag, stat, d, u, y, window, thresholds, ratio, min_slope, min_fit,
                     p):
    """
    Run :func:`isolation_update` over a run; return the decisions, one row each.

    Rows have the :data:`RESULT_FIELDS`; samples with a NaN statistic are
    skipped (the detector did not run there).
    """
    state = np.empty(ISO_SIZE)
    isolation_init(state)
    rows = []
    for k in range(t.shape[0]):
        if np.isnan(stat[k]):
            continue
        if isolation_update(state, int(flag[k]), stat[k], d[k], u[k], y[k], t[k], window,
                            thresholds, ratio, min_slope, min_fit, p):
            rows.append(state[1 + _SUMS:].copy())
    out = np.empty((len(rows), _N_RES))
    for i in range(len(rows)):
        for j in range(_N_RES):  # not out[i] = rows[i]: see bench/bench_compile.py
            out[i, j] = rows[i][j]
    return out


class Isolator:
    """
    Stateful isolation for the nodes and scripts.

    Parameters
    ----------
    params : FlexarmParams or numpy.record
        The model (the observer's).
    thresholds : sequence of float
        The residual detector's thresholds [N m] (2,).
    window : float
        Length of the decision window [s], > 0.
    ratio, min_slope, min_fit : float, optional
        The decision's constants (module docstring).

    """

    def __init__(self, params, thresholds, window, ratio=RATIO, min_slope=MIN_SLOPE,
                 min_fit=MIN_FIT):
        self.params = params
        self.thresholds = np.asarray(thresholds, dtype=float).reshape(2)
        self.window = float(window)
        self.ratio = float(ratio)
        self.min_slope = float(min_slope)
        self.min_fit = float(min_fit)
        self.state = np.empty(ISO_SIZE)
        self.reset()

    def reset(self):
        """Forget the window and the decision."""
        isolation_init(self.state)

    @property
    def result(self):
        """The latest decision as a dict of :data:`RESULT_FIELDS` (``decided`` 0: none)."""
        return dict(zip(RESULT_FIELDS, (float(v) for v in self.state[1 + _SUMS:])))

    def update(self, flag, stat, d, u, y, t):
        """Feed one sample of the detector (see :func:`isolation_update`); True on a decision."""
        return bool(isolation_update(self.state, int(flag), float(stat),
                                     np.asarray(d, dtype=float), np.asarray(u, dtype=float),
                                     np.asarray(y, dtype=float), float(t), self.window,
                                     self.thresholds, self.ratio, self.min_slope,
                                     self.min_fit, self.params))
