"""
Anomaly monitor (23): epsilon and the three-valued diagnosis flag.

``eps = |th_c - th_c_hat|^2`` (measured minus estimated clamped angles). The flag
``F`` is 1 while monitoring is not active (observer transient), 2 in normal
operation, 3 when an anomaly is detected. A switch 1->2 or 3->2 needs ``eps``
below the threshold for ``dwell`` seconds without interruption; 2->3 needs it
above the threshold for ``dwell`` seconds. There is no 1->3 switch. The monitor
state for the kernels is a float array ``(flag, since)``: ``since`` is the time
at which the switching condition began to hold without interruption (NaN
when it does not hold).
"""

import numpy as np

from ._jit import njit

__all__ = [
    'ACTIVE',
    'ANOMALY',
    'FLAG_NAMES',
    'Monitor',
    'NOT_ACTIVE',
    'flag_series',
    'monitor_epsilon',
    'monitor_update',
]

NOT_ACTIVE = 1
ACTIVE = 2
ANOMALY = 3
FLAG_NAMES = {NOT_ACTIVE: 'not active', ACTIVE: 'normal', ANOMALY: 'anomaly'}


@njit
def monitor_epsilon(thc_meas, thc_hat):
    """``eps`` (23) from measured (2,) and estimated (>= 2,) clamped angles [rad^2]."""
    d0 = thc_meas[0] - thc_hat[0]
    d1 = thc_meas[1] - thc_hat[1]
    return d0 * d0 + d1 * d1


@njit
def monitor_update(state, eps, t, threshold, dwell):
    """
    Update the monitor state in place with the sample ``eps`` at time ``t``; return the flag.

    The dwell is measured between samples: the switch happens at the first
    sample whose time is at least ``dwell`` after the first sample of the
    uninterrupted run (a 1e-9 s tolerance absorbs the rounding of ``k dt``).
    """
    flag = int(state[0])
    if flag == 2:
        cond = eps > threshold
        target = 3
    else:
        cond = eps < threshold
        target = 2
    if not cond:
        state[1] = np.nan
        return flag
    if np.isnan(state[1]):
        state[1] = t
    if t - state[1] >= dwell - 1e-9:
        state[0] = target
        state[1] = np.nan
        return target
    return flag


@njit
def flag_series(t, eps, threshold, dwell):
    """
    Compute the flag of every sample of an epsilon series from flag 1 (int8).

    The same :func:`monitor_update` the loop runs, so that a run's flag is
    re-derived exactly for other (threshold, dwell) settings; a NaN sample
    leaves the state as it is (the flag holds).
    """
    n = t.shape[0]
    out = np.empty(n, dtype=np.int8)
    state = np.empty(2)
    state[0] = NOT_ACTIVE
    state[1] = np.nan
    for k in range(n):
        if np.isnan(eps[k]):
            out[k] = int(state[0])
        else:
            out[k] = monitor_update(state, eps[k], t[k], threshold, dwell)
    return out


class Monitor:
    """
    Stateful monitor for the nodes and scripts.

    Parameters
    ----------
    threshold : float
        ``eps_bar`` [rad^2], > 0.
    dwell : float
        ``t_d`` [s], >= 0.

    """

    def __init__(self, threshold=0.05, dwell=1.5):
        if not np.isfinite(threshold) or threshold <= 0.0:
            raise ValueError(f'threshold: must be a finite number > 0, got {threshold!r}')
        if not np.isfinite(dwell) or dwell < 0.0:
            raise ValueError(f'dwell: must be a finite number >= 0, got {dwell!r}')
        self.threshold = float(threshold)
        self.dwell = float(dwell)
        self.reset()

    def reset(self):
        """Back to flag 1 (not active)."""
        self.state = np.array([float(NOT_ACTIVE), np.nan])
        self.epsilon = np.nan

    @property
    def flag(self):
        """Current flag: 1, 2 or 3."""
        return int(self.state[0])

    def update(self, thc_meas, thc_hat, t):
        """Feed one sample; returns ``(eps, flag)``."""
        eps = monitor_epsilon(np.asarray(thc_meas, dtype=float),
                              np.asarray(thc_hat, dtype=float))
        if not np.isfinite(eps):
            raise ValueError(f'epsilon: non-finite sample {eps!r}; monitor state unchanged')
        self.epsilon = eps
        return eps, monitor_update(self.state, eps, float(t), self.threshold, self.dwell)
