"""
The residual detector: the motor-space disturbance estimated with the state.

Every anomaly the emulator models enters the dynamics (2) as a generalized
force ``G d`` with ``d`` in R^2 (joint torques): an actuator fault on motor i
is ``d_i = u_delivered,i - u_i`` (a loss ``(e - 1) u_i``, a bias ``b``, ...),
and a collision mapped as in the paper is ``d = J_P(th_c)^T F``. The
detector estimates ``d`` jointly with the state ``x`` by an extended Kalman
filter on the augmented state ``z = (q, qdot, d)`` in R^10::

    qdot = v,   B(q) vdot = G (u + d) - c(q, v) - K q - D v,   d_dot = w_d

(``d`` a random walk of intensity ``disturbance_noise`` [N^2 m^2 / s],
white accelerations of intensity ``velocity_noise`` for the model's
error), measured through the linear outputs (4)-(5) with the encoders'
quantization variance ``(2 pi / cpr)^2 / 12`` and the tip sensor's noise.
Step ``k`` updates with ``y_k`` and then predicts under the command ``u_k``
held over ``dt``: the mean by one RK4 step, the covariance by the
second-order transition ``I + A dt + A^2 dt^2 / 2`` of the Jacobian ``A``.

The detection statistic is ``s_k = max_i |d_hat_i| / b_i`` with the bound
``b_i = threshold_i + relative u_bar_i``: a model within a few per cent of
the plant leaves in ``d_hat`` a few per cent of the torques the motion takes,
so the bound grows with ``u_bar_i``, the magnitude of the torques on joint i
(the command, or the model's inertial and Coriolis/centrifugal terms when
larger: a fast motion) low-passed with the time constant :data:`U_TAU` (an
adaptive threshold; a loss of a share ``1 - e > relative`` of the torque
stays above it). The modes add ``elastic_i m_bar``, ``m_bar`` the
magnitude ``|k_1 delta_1| + |k_2 delta_2|`` of the estimated elastic forces
low-passed alike: the modal frequencies known within 5 % leave up to 10 %
of these forces unexplained in the modal rows of (2), and the filter, which
has only ``G d`` to explain them with, puts a share of them into ``d_hat``
through the inertial coupling of the modes with the joints. They are large
when the arm whips (after a collision, the paper's loop may spin it at
10 rad/s), small in the tracking it was designed for. The residual flag runs
the paper's three-valued logic on ``s``
(:func:`~flexarm_ros.core.monitor.monitor_update` with the threshold 1), so
1 -> 2 needs ``s < 1`` for ``dwell`` (for ``activation`` at least, the first
time: the filter's own transient, started with the rates unknown, must be
over), 3 -> 2 ``s < 1`` for ``dwell``, and 2 -> 3 ``s > 1`` for ``dwell``
(:func:`residual_flag_update`).

The filter state is one float array (:data:`STATE_SIZE`): ``z`` (10), the
covariance ``P`` (100, row-major), the monitor's ``(flag, since)``, a
started marker, ``u_bar`` (2) and ``m_bar``; a NaN or infinite update leaves it unchanged.
"""

import math

import numpy as np

from ._jit import njit
from .model import (_outputs_into, accel, accel_jacobian, coriolis, generalized_input,
                    input_matrix, mass_matrix, output_matrix, solve_mass)
from .monitor import monitor_update
from .names import DETECTORS, RESIDUAL_DETECTORS
from .sensors import _saturate_inplace

__all__ = ['DETECTORS', 'N_AUG', 'RESIDUAL_DETECTORS', 'STATE_SIZE', 'U_TAU', 'ResidualDetector',
           'measurement_variances', 'prime',
           'residual_detection', 'residual_flag_series', 'residual_flag_update',
           'residual_init', 'residual_series', 'residual_step']

#: Size of the augmented state ``(q, qdot, d)``.
N_AUG = 10
_P0 = 10
_MON = _P0 + N_AUG * N_AUG
#: Length of the detector's state array.
STATE_SIZE = _MON + 6
#: Time constant of the low-passed torque magnitude ``u_bar`` [s].
U_TAU = 0.2
#: Least measurement variance [rad^2]: (1e-5 rad)^2, for exact sensors.
_VAR_FLOOR = 1e-10
#: Initial standard deviations: angles (from the first sample), modes, rates, d.
_INIT_STD = (1e-3, 1e-3, 0.05, 0.05, 1.0, 1.0, 2.0, 2.0, 0.5, 0.5)


def measurement_variances(encoder_cpr, tip_noise_std):
    """
    Variances (3,) of the measured outputs for the filter.

    Parameters
    ----------
    encoder_cpr : int
        Counts per revolution of the encoders (0: not quantized; a 1e-5 rad
        floor is taken then).
    tip_noise_std : float
        Standard deviation of the tip sensor's noise [rad] (a 1e-5 rad floor).

    Returns
    -------
    numpy.ndarray

    """
    enc = (2.0 * math.pi / encoder_cpr) ** 2 / 12.0 if encoder_cpr > 0 else 0.0
    enc = max(enc, _VAR_FLOOR)
    return np.array([enc, enc, max(tip_noise_std ** 2, _VAR_FLOOR)])


@njit
def residual_init(state, y):
    """Start the filter at the first sample ``y`` (3,): angles measured, the rest zero."""
    for i in range(STATE_SIZE):
        state[i] = 0.0
    state[0] = y[0]
    state[1] = y[1]
    for i in range(N_AUG):
        state[_P0 + i * N_AUG + i] = _INIT_STD[i] * _INIT_STD[i]
    state[_MON] = 1.0
    state[_MON + 1] = np.nan
    state[_MON + 2] = 1.0
    state[_MON + 3] = np.nan
    state[_MON + 4] = np.nan
    state[_MON + 5] = np.nan


@njit
def _force(z, u, p):
    """Generalized force ``G (u + d)`` (4,) of the augmented state ``z``."""
    ud = np.empty(2)
    ud[0] = u[0] + z[8]
    ud[1] = u[1] + z[9]
    return generalized_input(ud, p)


@njit
def _matmul_into(a, b, out, transpose_b=False):
    """
    Write ``a @ b`` (``a @ b.T`` if ``transpose_b``) into ``out``, a third array.

    Plain loops: the matrices are at most 10 x 10. numba compiles the library
    code of ``@`` (BLAS), of ``np.linalg.inv`` (LAPACK) and of slice
    assignments again in every process that compiles a kernel using them:
    8.8 s of the residual group's 26.0 s (``bench/bench_compile.py``), and the
    step is faster without them.
    """
    n, m = a.shape
    cols = b.shape[0] if transpose_b else b.shape[1]
    for i in range(n):
        for j in range(cols):
            acc = 0.0
            for k in range(m):
                acc += a[i, k] * (b[j, k] if transpose_b else b[k, j])
            out[i, j] = acc


@njit
def _gain_into(ph, s, gain):
    """
    Write the Kalman gain ``ph @ inv(s)`` into ``gain`` (``ph``'s shape).

    Through the Cholesky factor ``L`` of the innovation covariance ``s``
    (3, 3, symmetric positive definite): each row of the gain solves
    ``L L^T g = ph_i``. An ``s`` that is not positive definite gives NaN,
    and the step is then refused (:func:`residual_step`).
    """
    l00 = math.sqrt(s[0, 0])
    l10 = s[1, 0] / l00
    l20 = s[2, 0] / l00
    l11 = math.sqrt(s[1, 1] - l10 * l10)
    l21 = (s[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(s[2, 2] - l20 * l20 - l21 * l21)
    for i in range(ph.shape[0]):
        w0 = ph[i, 0] / l00
        w1 = (ph[i, 1] - l10 * w0) / l11
        w2 = (ph[i, 2] - l20 * w0 - l21 * w1) / l22
        g2 = w2 / l22
        g1 = (w1 - l21 * g2) / l11
        gain[i, 0] = (w0 - l10 * g1 - l20 * g2) / l00
        gain[i, 1] = g1
        gain[i, 2] = g2


@njit
def _symmetrize_into(pn, pm):
    """Write the symmetric part of ``pn`` into ``pm``."""
    for i in range(N_AUG):
        pm[i, i] = pn[i, i]
        for j in range(i):
            m = 0.5 * (pn[i, j] + pn[j, i])
            pm[i, j] = m
            pm[j, i] = m


@njit
def _torque_level(z, u, p):
    """
    Magnitude (2,) of the model's torque terms on the joints at ``z`` under ``u``.

    ``max(|u_i|, |(B qddot)_i| + |c_i|)``: the command, or the inertial and
    Coriolis/centrifugal torques when they are larger (a fast motion whose
    terms cancel); a model off by a few per cent is off by as much of them.
    """
    q = z[:4]
    qdd = accel(q, z[4:8], _force(z, u, p), p)
    b = mass_matrix(q, p)
    cor = coriolis(q, z[4:8], p)
    out = np.empty(2)
    for i in range(2):
        inertial = 0.0
        for k in range(4):
            inertial += b[i, k] * qdd[k]
        out[i] = max(abs(u[i]), abs(inertial) + abs(cor[i]))
    return out


@njit
def _elastic_level(z, p):
    """
    Magnitude ``|k_1 delta_1| + |k_2 delta_2|`` of the modal elastic forces at ``z``.

    The stiffnesses go as the squares of the modal frequencies: a model
    within 5 % of the plant's frequencies is within about 10 % of these
    forces, and that error, in the modal rows of (2), reaches ``d_hat``
    through the inertial coupling of the modes with the joints.
    """
    return abs(p.k1 * z[2]) + abs(p.k2 * z[3])


@njit
def _field(z, u, p, out):
    """Write ``(qdot, qddot)`` (8,) of the augmented model under ``u + d`` into ``out``."""
    qdd = accel(z[:4], z[4:8], _force(z, u, p), p)
    for i in range(4):
        out[i] = z[4 + i]
        out[4 + i] = qdd[i]


@njit
def _jacobian(z, u, p):
    """Jacobian ``A`` (10, 10) of the augmented field at ``z`` under ``u``."""
    zero = np.zeros((4, 8))
    _, dqdd = accel_jacobian(z[:4], z[4:8], _force(z, u, p), zero, p)
    bg = solve_mass(z[:4], input_matrix(p), p)
    a = np.zeros((N_AUG, N_AUG))
    for i in range(4):
        a[i, 4 + i] = 1.0
        for k in range(8):
            a[4 + i, k] = dqdd[i, k]
        a[4 + i, 8] = bg[i, 0]
        a[4 + i, 9] = bg[i, 1]
    return a


@njit
def _predict(z, pm, u, dt, q_vel, q_dist, p):
    """Propagate the mean ``z`` (RK4, ``d`` held) and the covariance ``pm`` in place."""
    a = _jacobian(z, u, p)
    f = np.empty((N_AUG, N_AUG))
    _matmul_into(a, a, f)
    for i in range(N_AUG):
        for j in range(N_AUG):
            f[i, j] = (1.0 if i == j else 0.0) + a[i, j] * dt + f[i, j] * (0.5 * dt * dt)
    k1 = np.empty(8)
    k2 = np.empty(8)
    k3 = np.empty(8)
    k4 = np.empty(8)
    zs = z.copy()
    _field(z, u, p, k1)
    for i in range(8):
        zs[i] = z[i] + 0.5 * dt * k1[i]
    _field(zs, u, p, k2)
    for i in range(8):
        zs[i] = z[i] + 0.5 * dt * k2[i]
    _field(zs, u, p, k3)
    for i in range(8):
        zs[i] = z[i] + dt * k3[i]
    _field(zs, u, p, k4)
    for i in range(8):
        z[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    fp = np.empty((N_AUG, N_AUG))
    _matmul_into(f, pm, fp)
    pn = np.empty((N_AUG, N_AUG))
    _matmul_into(fp, f, pn, True)
    for i in range(4, 8):
        pn[i, i] += q_vel * dt
    pn[8, 8] += q_dist * dt
    pn[9, 9] += q_dist * dt
    _symmetrize_into(pn, pm)


@njit
def _update(z, pm, y, r_var, p):
    """Correct ``z`` and ``pm`` in place with the sample ``y`` (3,)."""
    c = output_matrix(p)
    h = np.zeros((3, N_AUG))
    for i in range(3):
        for j in range(4):
            h[i, j] = c[i, j]
    yh = np.empty(3)
    _outputs_into(z, p, yh)
    ph = np.empty((N_AUG, 3))
    _matmul_into(pm, h, ph, True)
    s = np.empty((3, 3))
    _matmul_into(h, ph, s)
    for i in range(3):
        s[i, i] += r_var[i]
    gain = np.empty((N_AUG, 3))
    _gain_into(ph, s, gain)
    for i in range(N_AUG):
        for j in range(3):
            z[i] += gain[i, j] * (y[j] - yh[j])
    gs = np.empty((N_AUG, 3))
    _matmul_into(gain, s, gs)
    pn = np.empty((N_AUG, N_AUG))
    _matmul_into(gs, gain, pn, True)
    for i in range(N_AUG):
        for j in range(N_AUG):
            pn[i, j] = pm[i, j] - pn[i, j]
    _symmetrize_into(pn, pm)


@njit
def residual_flag_update(mon, stat, t, threshold, dwell, activation):
    """
    Update the flag state ``mon`` ``(flag, since)`` with the statistic ``stat``; return the flag.

    :func:`~flexarm_ros.core.monitor.monitor_update` on ``stat`` against
    ``threshold``, the 1 -> 2 switch after ``max(dwell, activation)``.
    """
    if int(mon[0]) == 1:
        return monitor_update(mon, stat, t, threshold, max(dwell, activation))
    return monitor_update(mon, stat, t, threshold, dwell)


@njit
def residual_flag_series(t, stat, threshold, dwell, activation):
    """
    Compute the residual flag of every sample of a statistic series from flag 1 (int8).

    The rule of :func:`residual_flag_update`, as the detector runs it: a
    run's flag is re-derived exactly for another threshold (a scale of the
    bounds) and dwell; a NaN sample leaves the state as it is.
    """
    n = t.shape[0]
    out = np.empty(n, dtype=np.int8)
    mon = np.empty(2)
    mon[0] = 1.0
    mon[1] = np.nan
    for k in range(n):
        if np.isnan(stat[k]):
            out[k] = int(mon[0])
        else:
            out[k] = residual_flag_update(mon, stat[k], t[k], threshold, dwell, activation)
    return out


@njit
def residual_step(state, y, u_cmd, t, dt, r_var, q_vel, q_dist, thresholds, relative, elastic,
                  dwell, activation, torque_limit, p, out):
    """
    Run one step of the detector in place; return its flag (0: the step failed).

    ``out`` (5,) receives ``(d_hat_1, d_hat_2, s, b_1, b_2)`` after the update
    with ``y_k`` (3,) and the command ``u_k`` (2,) (``b`` the bounds); then
    the filter predicts under ``u_k`` over ``dt``. The command is taken
    saturated at the motors' ``torque_limit`` (2,; 0: none), as the plant
    applies it: a saturated motor is not a fault. ``u_bar`` starts at the first level.
    On the first call (a fresh state) the filter starts at ``y``. A step
    whose results are not finite leaves ``state`` as it was and returns 0.
    """
    u = u_cmd.copy()
    _saturate_inplace(u, torque_limit)
    if state[_MON + 2] == 0.0:
        residual_init(state, y)
    z = state[:N_AUG].copy()
    pm = state[_P0:_MON].copy().reshape((N_AUG, N_AUG))
    _update(z, pm, y, r_var, p)
    d0 = z[8]
    d1 = z[9]
    ubar = np.empty(2)
    level = _torque_level(z, u, p)
    a = min(dt / U_TAU, 1.0)
    for i in range(2):
        prev = state[_MON + 3 + i]
        ubar[i] = level[i] if np.isnan(prev) else prev + a * (level[i] - prev)
    mlevel = _elastic_level(z, p)
    prev = state[_MON + 5]
    mbar = mlevel if np.isnan(prev) else prev + a * (mlevel - prev)
    b0 = thresholds[0] + relative * ubar[0] + elastic[0] * mbar
    b1 = thresholds[1] + relative * ubar[1] + elastic[1] * mbar
    stat = max(abs(d0) / b0, abs(d1) / b1)
    _predict(z, pm, u, dt, q_vel, q_dist, p)
    for i in range(N_AUG):
        if not math.isfinite(z[i]):
            return 0
    for i in range(N_AUG * N_AUG):
        if not math.isfinite(pm.flat[i]):
            return 0
    if not math.isfinite(stat):
        return 0
    for i in range(N_AUG):
        state[i] = z[i]
        for j in range(N_AUG):
            state[_P0 + i * N_AUG + j] = pm[i, j]
    state[_MON + 3] = ubar[0]
    state[_MON + 4] = ubar[1]
    state[_MON + 5] = mbar
    out[0] = d0
    out[1] = d1
    out[2] = stat
    out[3] = b0
    out[4] = b1
    return residual_flag_update(state[_MON:_MON + 2], stat, t, 1.0, dwell, activation)


@njit
def residual_series(t, y, u, dt, r_var, q_vel, q_dist, thresholds, relative, elastic, dwell,
                    activation, torque_limit, p, out_d, out_s, out_b, out_flag):
    """
    Run the detector over a run's samples; return the number of steps done.

    ``t`` (n,), ``y`` (n, 3), ``u`` (n, 2); writes ``d_hat`` into ``out_d``
    (n, 2), the statistic into ``out_s`` (n,), the bounds into ``out_b``
    (n, 2) and the flag into ``out_flag`` (n,). The steps are
    :func:`residual_step`, as the monitor node runs them; it stops at the
    first sample with a non-finite input or a failed step.
    """
    state = np.zeros(STATE_SIZE)
    res = np.empty(5)
    for k in range(t.shape[0]):
        ok = True
        for i in range(3):
            if not math.isfinite(y[k, i]):
                ok = False
        for i in range(2):
            if not math.isfinite(u[k, i]):
                ok = False
        if not ok:
            return k
        flag = residual_step(state, y[k], u[k], t[k], dt, r_var, q_vel, q_dist, thresholds,
                             relative, elastic, dwell, activation, torque_limit, p, res)
        if flag == 0:
            return k
        out_d[k, 0] = res[0]
        out_d[k, 1] = res[1]
        out_s[k] = res[2]
        out_b[k, 0] = res[3]
        out_b[k, 1] = res[4]
        out_flag[k] = flag
    return t.shape[0]


class ResidualDetector:
    """
    Stateful residual detector for the nodes and scripts.

    Parameters
    ----------
    params : FlexarmParams or numpy.record
        The model (the observer's).
    thresholds : sequence of float
        Thresholds [N m] on ``|d_hat_1|`` and ``|d_hat_2|``, > 0.
    dwell : float
        Dwell [s], >= 0.
    r_var : sequence of float
        Measurement variances (3,) (:func:`measurement_variances`).
    velocity_noise, disturbance_noise : float
        Process noise intensities, > 0.
    relative : float, optional
        Growth of the bounds with the low-passed command magnitude (>= 0).
    elastic : sequence of float, optional
        Growth (2,) of the bounds with the low-passed modal elastic force
        magnitude ``|k_1 delta_1| + |k_2 delta_2|`` (>= 0).
    activation : float, optional
        Least time [s] below the bounds before the first 1 -> 2 switch.
    torque_limit : sequence of float, optional
        The motors' saturation [N m] (2,; 0: none), applied to the commands.

    """

    def __init__(self, params, thresholds, dwell, r_var, velocity_noise, disturbance_noise,
                 relative=0.0, activation=0.0, torque_limit=(0.0, 0.0), elastic=(0.0, 0.0)):
        self.params = params
        self.thresholds = np.asarray(thresholds, dtype=float).reshape(2)
        self.r_var = np.asarray(r_var, dtype=float).reshape(3)
        self.dwell = float(dwell)
        self.velocity_noise = float(velocity_noise)
        self.disturbance_noise = float(disturbance_noise)
        self.relative = float(relative)
        self.elastic = np.asarray(elastic, dtype=float).reshape(2)
        self.activation = float(activation)
        self.torque_limit = np.asarray(torque_limit, dtype=float).reshape(2)
        if not (np.all(np.isfinite(self.thresholds)) and np.all(self.thresholds > 0.0)):
            raise ValueError(f'thresholds: must be finite and > 0, got {thresholds!r}')
        self.out = np.zeros(5)
        self.reset()

    #: The settings :meth:`configure` takes over (the model, the filter and the flag's).
    SETTINGS = ('params', 'thresholds', 'r_var', 'dwell', 'velocity_noise', 'disturbance_noise',
                'relative', 'elastic', 'activation', 'torque_limit')

    def configure(self, other):
        """Take the settings of the detector ``other``, keeping the filter's state."""
        for name in self.SETTINGS:
            setattr(self, name, getattr(other, name))

    def reset(self):
        """Forget everything: the next sample starts the filter again."""
        self.state = np.zeros(STATE_SIZE)
        self.out[:] = np.nan

    @property
    def flag(self):
        """Current flag: 1 (not active, also before the first sample), 2 or 3."""
        return int(self.state[_MON]) if self.state[_MON + 2] else 1

    @property
    def disturbance(self):
        """The latest ``d_hat`` (2,) [N m] (NaN before the first sample)."""
        return self.out[:2].copy()

    def update(self, y, u, t, dt):
        """Feed the sample ``y`` (3,) and the command ``u`` (2,) at ``t``; return the flag."""
        y = np.asarray(y, dtype=float).reshape(3)
        u = np.asarray(u, dtype=float).reshape(2)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
            raise ValueError('residual detector: non-finite sample or command; state unchanged')
        flag = residual_step(self.state, y, u, float(t), float(dt), self.r_var,
                             self.velocity_noise, self.disturbance_noise, self.thresholds,
                             self.relative, self.elastic, self.dwell, self.activation,
                             self.torque_limit,
                             self.params, self.out)
        if flag == 0:
            raise ValueError('residual detector: the step left the finite numbers; '
                             'state unchanged')
        return flag


def prime(detector, isolator, dt):
    """
    Compile (or load) the kernels of a detector and its isolation, then reset both.

    One zero sample through :meth:`ResidualDetector.update` and
    :meth:`~flexarm_ros.core.isolation.Isolator.update`, with the argument
    types the monitor node passes: what the node does at start and what
    ``python -m flexarm_ros.core.warmup`` does ahead of it.
    """
    y, u = np.zeros(3), np.zeros(2)
    isolator.update(detector.update(y, u, 0.0, float(dt)), 0.0, detector.disturbance, u, y, 0.0)
    detector.reset()
    isolator.reset()


def residual_detection(t, y, u, dt, p, monitor, sensors):
    """
    Run the residual detector and the isolation over a run's series.

    Parameters
    ----------
    t, y, u : numpy.ndarray
        Sample times (n,), measured outputs (n, 3) and commands (n, 2).
    dt : float
        The step [s].
    p : FlexarmParams or numpy.record
        The model the detector assumes (the observer's).
    monitor : MonitorConfig
        The scenario's monitor section (``residual_*``).
    sensors : SensorConfig
        The scenario's sensors (``encoder_cpr``, ``tip_noise_std``,
        ``torque_limit``).

    Returns
    -------
    dict
        ``disturbance`` (n, 2) [N m], ``residual_stat`` (n,), ``residual_bound``
        (n, 2) [N m], ``residual_flag`` (n,) int8 (NaN and 0 after a failed
        step), and ``isolation`` (m, 12)
        rows of :data:`~flexarm_ros.core.isolation.RESULT_FIELDS`.

    """
    from .isolation import isolation_series, MIN_FIT, MIN_SLOPE, RATIO
    n = t.shape[0]
    d = np.full((n, 2), np.nan)
    stat = np.full(n, np.nan)
    bound = np.full((n, 2), np.nan)
    flag = np.zeros(n, dtype=np.int8)
    thresholds = np.asarray(monitor.residual_threshold, dtype=float)
    r_var = measurement_variances(sensors.encoder_cpr, sensors.tip_noise_std)
    t = np.ascontiguousarray(t, dtype=float)
    y = np.ascontiguousarray(y, dtype=float)
    u = np.ascontiguousarray(u, dtype=float)
    residual_series(t, y, u, float(dt), r_var, monitor.residual_velocity_noise,
                    monitor.residual_disturbance_noise, thresholds, monitor.residual_relative,
                    np.asarray(monitor.residual_elastic, dtype=float),
                    monitor.residual_dwell, monitor.residual_activation,
                    np.asarray(sensors.torque_limit, dtype=float), p, d, stat, bound, flag)
    rows = isolation_series(t, flag, stat, d, u, y, monitor.residual_window, thresholds, RATIO,
                            MIN_SLOPE, MIN_FIT, p)
    return {'disturbance': d, 'residual_stat': stat, 'residual_bound': bound,
            'residual_flag': flag, 'isolation': rows}
