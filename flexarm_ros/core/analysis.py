"""
Offline re-run of the observer and the monitor over recorded signals.

Given the measured outputs ``y_k`` (encoders and tip), the torque commands
``u_k`` and the references ``ref_k`` of a run on its step grid (from a
recording or from the offline simulator), :func:`rerun` runs the observer
(15) with Algorithm 1 and the monitor (23) again, step by step in the order
of the closed loop (:mod:`~flexarm_ros.core.simulator`): at step ``k`` the
monitor compares ``y_k`` with the clamped angles of ``xhat_k``, then the
observer integrates ``xhat_k -> xhat_{k+1}`` with ``y_k``, ``u_k`` and
``ref_k`` held. The kernels are the core's own (the fused observer step of
:mod:`~flexarm_ros.core.observer`, :func:`~flexarm_ros.core.monitor.monitor_update`),
so that with the settings of the run the result equals the simulator's
``xhat``, ``epsilon`` and ``flag`` to the bit, and with other settings
(``-p observer.eta=...`` on ``flexarm-analyze``) it shows what those would
have done on the same data.

Missing samples (NaN) are handled as the nodes do: the observer integrates
over a missing measurement or input with the last valid one (zeros before
the first), and the monitor takes no sample (``epsilon`` NaN, flag held)
where the encoders or the estimate are missing.

The module needs numpy and numba only (no ROS).
"""

import math

import numpy as np

# Absolute import on purpose: ``_jit`` hashes the core modules that import it
# relatively into the name of the kernel cache, because a cached kernel does
# not see edits of the kernels it calls. Nothing calls the kernel of this
# module, and numba re-compiles it when this file changes, so it needs no
# place in that hash (and editing it does not re-compile the whole core).
from flexarm_ros.core._jit import njit
from flexarm_ros.core.model import _clamped_angles_into
from flexarm_ros.core.monitor import monitor_epsilon, monitor_update, NOT_ACTIVE
from flexarm_ros.core.observer import (_observer_step_ws, _observer_workspace, FIELDS,
                                       observer_step)
from flexarm_ros.core.params import params_scalar

__all__ = ['AnalysisSettings', 'RerunResult', 'analysis_loop', 'observer_health', 'rerun']


class AnalysisSettings:
    """
    Observer, controller-gain and monitor settings of a re-run.

    Parameters
    ----------
    params : FlexarmParams
        Model parameters (``scenario.model``).
    field : {'open_loop', 'closed_loop'}
        Observer field.
    gamma : sequence of 5 floats
        Observer gains.
    eta, sigma : float
        Algorithm 1 threshold and damping (> 0).
    kp, kd : sequence of 2 floats
        PD gains (the closed-loop field's input Jacobian uses them).
    threshold : float
        Monitor threshold [rad^2] (> 0).
    dwell : float
        Monitor dwell [s] (>= 0).
    xhat0 : sequence of 8 floats, optional
        Initial estimate (default zero).

    Raises
    ------
    ValueError
        On an unknown field, wrong lengths or out-of-range values.

    """

    def __init__(self, params, field, gamma, eta, sigma, kp, kd, threshold, dwell,
                 xhat0=None):
        if field not in FIELDS:
            raise ValueError(f'observer.field: expected one of {sorted(FIELDS)}, '
                             f'got {field!r}')
        self.params = params
        self.field = field
        self.gamma = _vector(gamma, 5, 'observer.gamma')
        self.kp = _vector(kp, 2, 'controller.kp')
        self.kd = _vector(kd, 2, 'controller.kd')
        self.eta = _positive(eta, 'observer.eta')
        self.sigma = _positive(sigma, 'observer.sigma')
        self.threshold = _positive(threshold, 'monitor.threshold')
        dwell = float(dwell)
        if not (math.isfinite(dwell) and dwell >= 0.0):
            raise ValueError(f'monitor.dwell: must be a finite number >= 0, got {dwell!r}')
        self.dwell = dwell
        self.xhat0 = np.zeros(8) if xhat0 is None else _vector(xhat0, 8, 'xhat0')

    @classmethod
    def from_scenario(cls, scenario):
        """
        Take the settings of a :class:`~flexarm_ros.core.scenario.Scenario`.

        Parameters
        ----------
        scenario : Scenario
            Model, ``controller.kp/kd``, ``observer``, ``monitor`` and
            ``observer_initial_state`` are used.

        Returns
        -------
        AnalysisSettings

        """
        obs = scenario.observer
        return cls(scenario.model, obs.field, obs.gamma, obs.eta, obs.sigma,
                   scenario.controller.kp, scenario.controller.kd,
                   scenario.monitor.threshold, scenario.monitor.dwell, scenario.xhat0)

    def __repr__(self):
        """Show the settings that change the result."""
        return (f'AnalysisSettings(field={self.field!r}, gamma={self.gamma.tolist()}, '
                f'eta={self.eta!r}, sigma={self.sigma!r}, kp={self.kp.tolist()}, '
                f'kd={self.kd.tolist()}, threshold={self.threshold!r}, '
                f'dwell={self.dwell!r})')


def _vector(value, n, name):
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f'{name}: expected {n} numbers, got {arr.size}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name}: must be finite, got {arr.tolist()}')
    return arr


def _positive(value, name):
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f'{name}: must be a finite number > 0, got {value!r}')
    return value


@njit
def analysis_loop(k0, dt, y, u, ref, xh0, mon, field, gamma, eta, sigma, kp, kd, threshold,
                  dwell, p, out_xh, out_eps, out_flag, out_lam, out_dls, held):
    """
    Re-run observer and monitor over the rows of ``y`` (n, 3), ``u`` (n, 2), ``ref`` (n, 4).

    Row ``i`` is step ``k0 + i`` (time ``(k0 + i) dt``). ``p`` is the model
    as a :class:`~flexarm_ros.core.params.FlexarmParams` or, as :func:`rerun`
    passes it, a :func:`~flexarm_ros.core.params.params_scalar`. ``mon`` is the
    monitor state ``(flag, since)``, updated in place. Writes ``xhat_k``,
    ``epsilon_k``, the flag, ``lambda_min`` and the DLS branch of each step
    into the ``out_*`` arrays and counts in ``held`` (3,) the steps that used
    a held measurement, command and reference. Returns ``(rows done,
    diverged)``: ``(n, False)``, or ``(i + 1, True)`` when ``xhat_{k+1}`` of
    row ``i`` is not finite.
    """
    n = y.shape[0]
    ws = _observer_workspace(field, kp, kd, p)
    xh = xh0.copy()
    xn = np.empty(8)
    thc_hat = np.empty(4)
    yk = np.zeros(3)
    uk = np.zeros(2)
    rk = np.zeros(4)
    for i in range(n):
        t = (k0 + i) * dt
        _clamped_angles_into(xh, p, thc_hat)
        measured = math.isfinite(y[i, 0]) and math.isfinite(y[i, 1])
        if measured:
            eps = monitor_epsilon(y[i], thc_hat)
            flag = monitor_update(mon, eps, t, threshold, dwell)
        else:
            eps = np.nan
            flag = int(mon[0])
        # the observer holds the last valid value of each input (zeros before the first)
        fresh = True
        for j in range(3):
            if math.isfinite(y[i, j]):
                yk[j] = y[i, j]
            else:
                fresh = False
        if not fresh:
            held[0] += 1
        fresh = True
        for j in range(2):
            if math.isfinite(u[i, j]):
                uk[j] = u[i, j]
            else:
                fresh = False
        if not fresh:
            held[1] += 1
        fresh = True
        for j in range(4):
            if math.isfinite(ref[i, j]):
                rk[j] = ref[i, j]
            else:
                fresh = False
        if not fresh:
            held[2] += 1
        lam, dls = _observer_step_ws(xh, yk, uk, rk, dt, field, gamma, eta, sigma, kp, kd, p,
                                     ws, xn)
        for j in range(8):
            out_xh[i, j] = xh[j]
        out_eps[i] = eps
        out_flag[i] = flag
        out_lam[i] = lam
        out_dls[i] = dls
        finite = True
        for j in range(8):
            if not math.isfinite(xn[j]):
                finite = False
        if not finite:
            return i + 1, True
        xh, xn = xn, xh
    return n, False


class RerunResult:
    """
    What :func:`rerun` computed.

    Attributes
    ----------
    xhat : numpy.ndarray, shape (m, 8)
        Estimate ``xhat_k`` at each step (before the step's update).
    epsilon : numpy.ndarray, shape (m,)
        ``|th_c - th_c_hat|^2`` [rad^2]; NaN where the encoders are missing.
    flag : numpy.ndarray of int8, shape (m,)
        Monitor flag.
    lambda_min : numpy.ndarray, shape (m,)
        ``min eig(J^T J)`` at ``xhat_k``.
    dls : numpy.ndarray of bool, shape (m,)
        Whether Algorithm 1 chose the damped inverse at ``xhat_k``.
    steps : int
        ``m``: the number of steps done (the input length, or fewer when the
        estimate diverged).
    diverged : bool
        The estimate became non-finite in the last step done (``xhat_{k+1}``
        of its last row).
    held : dict
        Steps that integrated with a held measurement (``y``), command
        (``u``) or reference (``ref``).
    settings : AnalysisSettings

    """

    def __init__(self, xhat, epsilon, flag, lambda_min, dls, steps, diverged, held, settings):
        self.xhat = xhat
        self.epsilon = epsilon
        self.flag = flag
        self.lambda_min = lambda_min
        self.dls = dls
        self.steps = steps
        self.diverged = diverged
        self.held = held
        self.settings = settings

    def series(self):
        """Return the re-run series keyed as the simulator's (``xhat`` ... ``dls``)."""
        return {'xhat': self.xhat, 'epsilon': self.epsilon, 'flag': self.flag,
                'lambda_min': self.lambda_min, 'dls': self.dls}


def _matrix(value, n, width, name):
    arr = np.ascontiguousarray(np.asarray(value, dtype=float))
    if arr.ndim != 2 or arr.shape != (n, width):
        raise ValueError(f'{name}: expected shape ({n}, {width}), got {arr.shape}')
    return arr


def observer_health(xhat, y, u, ref, dt, settings):
    """
    ``lambda_min`` and the DLS choice of each observer step, from given estimates.

    What ``flexarm-run`` reports of a graph run's observer (which publishes
    them at 1 Hz on ``/diagnostics`` only): the step from ``xhat_k`` with
    ``y_k``, ``u_k`` and ``ref_k`` held, as the node takes it.

    Parameters
    ----------
    xhat, y, u, ref : array_like
        Rows (n, 8), (n, 3), (n, 2) and (n, 4); a row with a NaN in any of
        them (a sample not collected) is skipped.
    dt : float
        Step [s].
    settings : AnalysisSettings
        The observer's model, field, gains, ``eta`` and ``sigma``.

    Returns
    -------
    lambda_min : ndarray (n,)
        NaN where skipped.
    dls : ndarray of bool (n,)

    """
    xhat, y, u, ref = (np.asarray(a, dtype=float) for a in (xhat, y, u, ref))
    n = len(xhat)
    lam = np.full(n, np.nan)
    dls = np.zeros(n, dtype=np.bool_)
    field = FIELDS[settings.field]
    p = params_scalar(settings.params)  # the kernels' record, as the nodes and loops pass it
    for k in range(n):
        if np.isnan(xhat[k, 0]) or np.isnan(y[k, 0]) or np.isnan(y[k, 2]) \
                or np.isnan(u[k, 0]) or np.isnan(ref[k, 0]):
            continue
        _, lam[k], dls[k] = observer_step(xhat[k], y[k], u[k], ref[k], float(dt), field,
                                          settings.gamma, settings.eta, settings.sigma,
                                          settings.kp, settings.kd, p)
    return lam, dls


def rerun(y, u, ref, dt, settings, k0=0):
    """
    Run the observer and the monitor over recorded ``y``, ``u`` and ``ref``.

    Parameters
    ----------
    y : array_like, shape (n, 3)
        Measured ``(theta_c1, theta_c2, y_tip)`` [rad] of steps ``k0 ... k0 + n - 1``;
        NaN where missing.
    u : array_like, shape (n, 2)
        Torque commands [N m] (the ``open_loop`` field integrates with them).
    ref : array_like, shape (n, 4)
        References ``(th_c1, th_c2, dth_c1, dth_c2)`` (the ``closed_loop``
        field predicts with the PD law on them).
    dt : float
        Step [s], > 0.
    settings : AnalysisSettings
        Observer, gains, monitor and initial estimate.
    k0 : int
        Step index of the first row (times are ``k dt``, the monitor dwell
        is measured on them).

    Returns
    -------
    RerunResult

    Raises
    ------
    ValueError
        On inconsistent shapes or a bad ``dt``.

    """
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f'dt: must be a finite number > 0, got {dt!r}')
    y = np.asarray(y, dtype=float)
    n = y.shape[0] if y.ndim == 2 else -1
    y = _matrix(y, max(n, 0), 3, 'y')
    u = _matrix(u, n, 2, 'u')
    ref = _matrix(ref, n, 4, 'ref')
    s = settings
    out_xh = np.full((n, 8), np.nan)
    out_eps = np.full(n, np.nan)
    out_flag = np.zeros(n, dtype=np.int8)
    out_lam = np.full(n, np.nan)
    out_dls = np.zeros(n, dtype=np.bool_)
    held = np.zeros(3, dtype=np.int64)
    mon = np.array([float(NOT_ACTIVE), np.nan])
    done, diverged = n, False
    if n:
        done, diverged = analysis_loop(
            int(k0), dt, y, u, ref, s.xhat0, mon, FIELDS[s.field], s.gamma, s.eta, s.sigma,
            s.kp, s.kd, s.threshold, s.dwell, params_scalar(s.params), out_xh, out_eps,
            out_flag, out_lam, out_dls, held)
    cut = slice(0, done)
    return RerunResult(out_xh[cut], out_eps[cut], out_flag[cut], out_lam[cut], out_dls[cut],
                       int(done), bool(diverged),
                       {'y': int(held[0]), 'u': int(held[1]), 'ref': int(held[2])}, s)
