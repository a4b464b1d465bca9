"""
Offline closed loop: plant, sensors, observer, PD controller and monitor in one loop.

Step ``k`` (time ``t_k = k dt``), in the order the node graph also follows:

1. the plant's sensors sample ``y_k = h(x_k)`` (with the sensor model);
2. the controller computes ``u_k`` from the estimate ``xhat_k`` and the reference at ``t_k``;
3. the monitor takes ``eps_k = |th_c,meas - th_c_hat_k|^2`` and updates the flag;
4. the plant integrates ``x_k -> x_{k+1}`` under ``u_k`` (saturation, faults, collisions);
5. the observer integrates ``xhat_k -> xhat_{k+1}`` with ``y_k``, ``u_k`` and the reference held.

The loop is one numba kernel run over chunks of steps (progress is reported
between chunks); it calls the same step kernels as the nodes.

With the residual detector (``monitor.detector`` ``residual`` or ``both``,
:mod:`~flexarm_ros.core.residual`), :meth:`Simulation.run` adds the series
:data:`RESIDUAL_SERIES` and the isolation decisions (``isolation``, rows of
:data:`~flexarm_ros.core.isolation.RESULT_FIELDS`), computed after the loop
from its ``t``, ``y`` and ``u`` with the observer's model
(:func:`~flexarm_ros.core.residual.residual_detection`): exact, since the
detector does not feed back into the loop. The paper's detector runs in any
case (its ``epsilon`` and ``flag`` are part of the loop).

Before the series are allocated, :func:`check_series_memory` compares their
size (:func:`series_bytes`) with :data:`MEMORY_FRACTION` of the available
memory (``MemAvailable`` of ``/proc/meminfo``, or the free physical pages,
and at most the address-space limit ``ulimit -v``); the environment variable
``FLEXARM_MAX_SERIES_BYTES`` sets the limit instead (``0``: none). A run
over the limit raises :class:`MemoryLimitError` (a ``ValueError``).
"""

import math
import os
import time

import numpy as np

from ._jit import njit
from .controller import _pd_law_into, _reference_eval_into, PDController, Reference
from .integrators import INTEGRATORS
from .model import _clamped_angles_into
from .monitor import Monitor, monitor_epsilon, monitor_update
from .observer import _observer_step_ws, _observer_workspace, FIELDS
from .params import params_scalar
from .perturbations import perturbations_from_events, PerturbationSet
from .plant import _plant_step_into
from .residual import residual_detection, RESIDUAL_DETECTORS
from .sensors import _sense_into, SensorModel

__all__ = ['MEMORY_FRACTION', 'MEMORY_LIMIT_ENV', 'MemoryLimitError', 'RESIDUAL_SERIES',
           'SERIES',
           'SimulationError', 'Simulation', 'available_memory', 'check_series_memory',
           'run_loop', 'series_bytes']

#: Names and per-sample shapes of the recorded time series.
SERIES = {
    't': (), 'x': (8,), 'xhat': (8,), 'y': (3,), 'u': (2,), 'u_motor': (2,),
    'u_ext': (2,), 'ref': (4,), 'epsilon': (), 'flag': (), 'lambda_min': (), 'dls': (),
}
#: The per-sample series of the residual detector (added with ``monitor.detector``
#: ``residual`` or ``both``): ``d_hat`` [N m], its statistic and its flag.
RESIDUAL_SERIES = {'disturbance': (2,), 'residual_stat': (), 'residual_flag': ()}


#: Bytes per value of each series (float64 but for ``flag`` int8 and ``dls`` bool).
_ITEMSIZE = {'flag': 1, 'dls': 1, 'residual_flag': 1}
#: Share of the available memory that the series of one run may take (the
#: rest is for their copies: ``--save``, figures, a re-run).
MEMORY_FRACTION = 0.5
#: Environment variable that sets the limit of :func:`check_series_memory`
#: [bytes] instead (``0``: no limit).
MEMORY_LIMIT_ENV = 'FLEXARM_MAX_SERIES_BYTES'


class SimulationError(RuntimeError):
    """The closed loop left the finite numbers (observer or plant diverged)."""


class MemoryLimitError(ValueError):
    """The series of a run would not fit in the memory allowed for them."""


def series_bytes(n, residual=False):
    """Bytes of the :data:`SERIES` (with :data:`RESIDUAL_SERIES` if ``residual``) of n samples."""
    shapes = dict(SERIES, **(RESIDUAL_SERIES if residual else {}))
    per_sample = sum(_ITEMSIZE.get(k, 8) * math.prod(s) for k, s in shapes.items())
    return int(n) * per_sample


def available_memory():
    """
    Memory available to this process [bytes], or None if it cannot be told.

    ``MemAvailable`` of ``/proc/meminfo`` (else the free physical pages),
    at most the soft address-space limit (``ulimit -v``) less what the
    process already maps.
    """
    avail = None
    try:
        with open('/proc/meminfo', encoding='ascii') as stream:
            for line in stream:
                if line.startswith('MemAvailable:'):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf('SC_AVPHYS_PAGES') * os.sysconf('SC_PAGE_SIZE')
        except (ValueError, OSError, AttributeError):
            avail = None
    try:
        import resource
        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY:
            used = 0
            try:
                with open('/proc/self/statm', encoding='ascii') as stream:
                    used = int(stream.read().split()[0]) * os.sysconf('SC_PAGE_SIZE')
            except (OSError, ValueError, IndexError):
                pass
            room = max(soft - used, 0)
            avail = room if avail is None else min(avail, room)
    except (ImportError, ValueError, OSError):
        pass
    return avail


def _memory_limit():
    """Return ``(limit [bytes] or None, how it was set)``."""
    text = os.environ.get(MEMORY_LIMIT_ENV, '').strip()
    if text:
        try:
            value = float(text)
        except ValueError:
            raise MemoryLimitError(f'{MEMORY_LIMIT_ENV}: expected a number of bytes, got '
                                   f'{text[:40]!r}') from None
        if not value >= 0:
            raise MemoryLimitError(f'{MEMORY_LIMIT_ENV}: must be >= 0, got {text[:40]!r}')
        return (None if value == 0 else value), f'set by {MEMORY_LIMIT_ENV}'
    avail = available_memory()
    if avail is None:
        return None, 'unknown'
    return MEMORY_FRACTION * avail, (f'{MEMORY_FRACTION:.0%} of the available '
                                     f'{avail / 1e9:.3g} GB; {MEMORY_LIMIT_ENV} sets it')


def check_series_memory(n, dt, what='the run', residual=False):
    """
    Refuse a run whose series would not fit in memory, before allocating them.

    Parameters
    ----------
    n : int
        Number of samples.
    dt : float
        Sampling step [s] (for the message).
    what : str, optional
        What is checked, to start the message.
    residual : bool, optional
        Count the residual detector's series too.

    Returns
    -------
    int
        The estimate [bytes].

    Raises
    ------
    MemoryLimitError
        If the estimate exceeds the limit (see the module docstring); the
        message names dt, the duration, the estimate and the limit.

    """
    need = series_bytes(n, residual)
    limit, how = _memory_limit()
    if limit is not None and need > limit:
        raise MemoryLimitError(
            f'{what}: dt = {dt!r} s over duration = {n * dt:.6g} s is {n} samples, whose '
            f'series need about {need / 1e9:.3g} GB; the limit is {limit / 1e9:.3g} GB '
            f'({how}): use a larger dt or a shorter duration')
    return need


@njit
def run_loop(k0, k1, dt, x, xh, mon, faults, collisions, noise, cpr, torque_limit,
             integrator, ref_kind, ref_coef, ref_times, ref_points, kp, kd, field, gamma,
             eta, sigma, threshold, dwell, p, pp, out_t, out_x, out_xh, out_y, out_u,
             out_um, out_ue, out_ref, out_eps, out_flag, out_lam, out_dls):
    """
    Run steps ``k0 <= k < k1``; returns ``(x, xhat, k_stop)``, ``k_stop = k1`` on success.

    ``x``, ``xh`` are the states at ``t_k0`` (not modified); ``mon`` and
    ``faults`` are updated in place; ``noise[k - k0]`` is the tip-sensor noise
    of sample ``k``; ``p`` is the model of the observer and the controller,
    ``pp`` the plant's (the same for a run without model mismatch), each a
    :class:`~flexarm_ros.core.params.FlexarmParams` or, as :meth:`Simulation.run`
    passes them, a :func:`~flexarm_ros.core.params.params_scalar` (the nodes'
    type: the kernels then compile once for both). The steps are those of the public kernels
    (:func:`~flexarm_ros.core.plant.plant_step`,
    :func:`~flexarm_ros.core.observer.observer_step`, ...) in their
    allocation-free form, with all work arrays made once per call.
    """
    obs_ws = _observer_workspace(field, kp, kd, p)
    plant_ws = np.empty((5, 8))
    bufs = np.empty((4, 8))
    x = x.copy()
    xh = xh.copy()
    xn = bufs[0]
    xhn = bufs[1]
    y = bufs[2][:3]
    u = bufs[2][3:5]
    u_motor = bufs[2][5:7]
    thc_hat = bufs[3][:4]
    ref = bufs[3][4:]
    u_ext = np.empty(2)
    for k in range(k0, k1):
        t = k * dt
        _sense_into(x, noise[k - k0], cpr, pp, y)
        _clamped_angles_into(xh, p, thc_hat)
        _reference_eval_into(t, ref_kind, ref_coef, ref_times, ref_points, ref)
        _pd_law_into(thc_hat, ref, kp, kd, u)
        eps = monitor_epsilon(y, thc_hat)
        flag = monitor_update(mon, eps, t, threshold, dwell)
        _plant_step_into(x, u, t, dt, faults, collisions, torque_limit, integrator, pp, plant_ws,
                         xn, u_motor, u_ext)
        lam, dls = _observer_step_ws(xh, y, u, ref, dt, field, gamma, eta, sigma, kp, kd, p,
                                     obs_ws, xhn)
        out_t[k] = t
        # element by element: a row assignment (out_x[k] = x) compiles numba's shape-error
        # formatting, 4.6 s of this loop's compilation (bench/bench_compile.py)
        for i in range(8):
            out_x[k, i] = x[i]
            out_xh[k, i] = xh[i]
        for i in range(4):
            out_ref[k, i] = ref[i]
        for i in range(3):
            out_y[k, i] = y[i]
        for i in range(2):
            out_u[k, i] = u[i]
            out_um[k, i] = u_motor[i]
            out_ue[k, i] = u_ext[i]
        out_eps[k] = eps
        out_flag[k] = flag
        out_lam[k] = lam
        out_dls[k] = dls
        finite = True
        for i in range(8):
            if not (math.isfinite(xn[i]) and math.isfinite(xhn[i])):
                finite = False
        if not finite:
            return x, xh, k
        # the new states become the current ones; the old arrays take the next results
        x, xn = xn, x
        xh, xhn = xhn, xh
    return x, xh, k1


class Simulation:
    """
    One offline run of the closed loop.

    Parameters
    ----------
    params : FlexarmParams
    x0, xhat0 : sequence of 8 floats
        Initial plant state and estimate.
    duration, dt : float
        Run length and step [s]; ``duration / dt`` steps are run.
    controller : PDController
    observer : dict
        ``field``, ``gamma``, ``eta``, ``sigma``.
    monitor : Monitor
    sensors : SensorModel
    perturbations : PerturbationSet
    integrator : {'rk4', 'euler'}
    name : str
    plant_params : FlexarmParams, optional
        The plant's own model (model mismatch); ``params`` stays the model
        of the observer and the controller. Default: ``params``.
    residual : MonitorConfig, optional
        The residual detector's settings (``residual_*`` of a scenario's
        monitor section): run it after the loop (see the module docstring).
        Default: None (the paper's detector only).

    """

    def __init__(self, params, x0, xhat0=None, duration=40.0, dt=1e-3, controller=None,
                 observer=None, monitor=None, sensors=None, perturbations=None,
                 integrator='rk4', name='run', plant_params=None, residual=None):
        self.p = params
        self.plant_params = params if plant_params is None else plant_params
        self.x0 = np.asarray(x0, dtype=float).reshape(8)
        self.xhat0 = np.zeros(8) if xhat0 is None else np.asarray(xhat0, float).reshape(8)
        self.dt = float(dt)
        self.n_steps = int(round(duration / dt))
        self.duration = self.n_steps * self.dt
        self.controller = PDController() if controller is None else controller
        obs = {'field': 'open_loop', 'gamma': (6.0, 11.0, 6.0, 3.0, 2.0),
               'eta': 1e-3, 'sigma': 1e-2}
        obs.update(observer or {})
        if obs['field'] not in FIELDS:
            raise ValueError(f'observer.field: expected one of {sorted(FIELDS)}, '
                             f"got {obs['field']!r}")
        self.observer = obs
        self.monitor = Monitor() if monitor is None else monitor
        self.sensors = SensorModel() if sensors is None else sensors
        self.perturbations = PerturbationSet() if perturbations is None else perturbations
        if integrator not in INTEGRATORS:
            raise ValueError(f'integrator: expected one of {sorted(INTEGRATORS)}, '
                             f'got {integrator!r}')
        self.integrator = integrator
        self.name = name
        self.residual = residual

    @classmethod
    def from_scenario(cls, scenario, integrator='rk4'):
        """Build the run described by a :class:`~flexarm_ros.core.scenario.Scenario`."""
        ref = scenario.controller.reference
        reference = _reference_from_config(ref)
        controller = PDController(scenario.controller.kp, scenario.controller.kd, reference)
        observer = {'field': scenario.observer.field, 'gamma': tuple(scenario.observer.gamma),
                    'eta': scenario.observer.eta, 'sigma': scenario.observer.sigma}
        monitor = Monitor(scenario.monitor.threshold, scenario.monitor.dwell)
        sc = scenario.sensors
        sensors = SensorModel('ideal', encoder_cpr=sc.encoder_cpr,
                              tip_noise_std=sc.tip_noise_std,
                              torque_limit=tuple(sc.torque_limit),
                              command_timeout=sc.command_timeout, seed=sc.seed)
        sensors.profile = sc.profile
        return cls(scenario.model, scenario.x0, scenario.xhat0, scenario.duration, scenario.dt,
                   controller, observer, monitor, sensors,
                   perturbations_from_events(scenario.events), integrator, scenario.name,
                   plant_params=(None if scenario.plant_model_values is None
                                 else scenario.plant_model),
                   residual=(scenario.monitor if scenario.monitor.detector in RESIDUAL_DETECTORS
                             else None))

    def check_memory(self):
        """
        Refuse a run whose series would not fit in memory (:func:`check_series_memory`).

        Returns
        -------
        int
            The estimate [bytes].

        Raises
        ------
        MemoryLimitError

        """
        return check_series_memory(self.n_steps, self.dt, what=self.name,
                                   residual=self.residual is not None)

    @property
    def events(self):
        """The injected faults and collisions."""
        return self.perturbations.faults + self.perturbations.collisions

    def run(self, progress=None, chunk_seconds=1.0):
        """
        Run the whole loop; returns a dict of arrays keyed as :data:`SERIES`.

        With the residual detector, also :data:`RESIDUAL_SERIES` and
        ``isolation`` (m, 12): its decisions (:meth:`residual_series`).

        Parameters
        ----------
        progress : file-like or callable or None
            Where to report progress between chunks (a callable gets the
            fraction done); None for silence.
        chunk_seconds : float
            Simulated time per kernel call.

        Raises
        ------
        SimulationError
            If the state or the estimate becomes non-finite; the series up to
            that step are attached as ``exc.series``.
        MemoryLimitError
            Before anything is allocated, if the series would not fit in
            memory (:meth:`check_memory`).

        """
        n = self.n_steps
        self.check_memory()
        series = {k: np.zeros((n,) + s) for k, s in SERIES.items()}
        series['flag'] = np.zeros(n, dtype=np.int8)
        series['dls'] = np.zeros(n, dtype=np.bool_)
        self.monitor.reset()
        self.sensors.reset()
        self.perturbations.reset()
        mon = self.monitor.state
        faults = self.perturbations.fault_rows
        obs = self.observer
        args_ref = self.controller.reference.kernel_args
        x = self.x0.copy()
        xh = self.xhat0.copy()
        chunk = max(1, int(round(chunk_seconds / self.dt)))
        p = params_scalar(self.p)  # the nodes' parameter type: the kernels compile once
        pp = p if self.plant_params is self.p else params_scalar(self.plant_params)
        t_wall = time.perf_counter()
        k = 0
        while k < n:
            k1 = min(n, k + chunk)
            noise = self.sensors.noise(k1 - k)
            x, xh, k_stop = run_loop(
                k, k1, self.dt, x, xh, mon, faults, self.perturbations.collision_rows, noise,
                self.sensors.encoder_cpr, self.sensors.torque_limit,
                INTEGRATORS[self.integrator], *args_ref, self.controller.kp,
                self.controller.kd, FIELDS[obs['field']], np.asarray(obs['gamma'], float),
                float(obs['eta']), float(obs['sigma']), self.monitor.threshold,
                self.monitor.dwell, p, pp, series['t'], series['x'], series['xhat'],
                series['y'], series['u'], series['u_motor'], series['u_ext'], series['ref'],
                series['epsilon'], series['flag'], series['lambda_min'], series['dls'])
            if k_stop < k1:
                cut = {key: val[:k_stop + 1] for key, val in series.items()}
                cut.update(self.residual_series(cut))
                err = SimulationError(
                    f'{self.name}: state or estimate became non-finite after '
                    f't = {k_stop * self.dt:.3f} s (observer {obs["field"]}, '
                    f'eta={obs["eta"]}, sigma={obs["sigma"]})')
                err.series = cut
                raise err
            k = k1
            _report(progress, k / n, self.name)
        self.wall_time = time.perf_counter() - t_wall
        self.final_state = x
        self.final_estimate = xh
        if progress is not None and not callable(progress):
            progress.write('\n')
        series.update(self.residual_series(series))
        return series

    def residual_series(self, series):
        """
        Run the residual detector over a run's series (none without it).

        Parameters
        ----------
        series : dict of numpy.ndarray
            ``t``, ``y`` and ``u`` of the run (or of its first samples).

        Returns
        -------
        dict
            :data:`RESIDUAL_SERIES` and ``isolation``
            (:func:`~flexarm_ros.core.residual.residual_detection`), or an
            empty dict when the run has no residual detector.

        """
        if self.residual is None:
            return {}
        return residual_detection(series['t'], series['y'], series['u'], self.dt,
                                  params_scalar(self.p), self.residual, self.sensors)


def _report(progress, fraction, name):
    if progress is None:
        return
    if callable(progress):
        progress(fraction)
        return
    bar = int(round(30 * fraction))
    progress.write(f'\r{name}: [{"#" * bar}{"." * (30 - bar)}] {100 * fraction:5.1f} %')
    progress.flush()


def _reference_from_config(ref):
    kind = ref.type
    if kind == 'sinusoid':
        return Reference.sinusoid(ref.amplitude, ref.omega, ref.phase, ref.offset)
    if kind == 'setpoint':
        return Reference.setpoint(ref.value)
    return Reference.waypoints(ref.times, ref.positions)
