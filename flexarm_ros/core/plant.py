"""
The emulated plant: the model integrated at a fixed step with perturbations.

One plant step takes the torque command held over the step (zero-order hold),
saturates it, passes it through the active actuator faults, adds the active
collisions and integrates the dynamics. The same kernel runs in the offline
simulator and in the plant node.
"""

import math

import numpy as np

from ._jit import njit
from .integrators import INTEGRATORS
from .model import _accel_terms, _mass_terms
from .params import params_record
from .perturbations import (_apply_faults_inplace, active_collisions, collision_force,
                            PerturbationSet)
from .sensors import _saturate_inplace, _sense_into, SensorModel

__all__ = ['Plant', 'PlantStepResult', 'plant_step']


@njit(inline='always')
def _plant_stage(x, u_motor, table, mask, p, out):
    """
    Write the plant field with motor torques and collisions into ``out`` (8,).

    Returns the paper-mapped ``u_ext`` (2 floats). The field is
    :func:`~flexarm_ros.core.model.plant_rhs` at the generalized force of
    :func:`~flexarm_ros.core.perturbations.collision_force`. ``mask`` None
    means no collision is active: the force is then ``G u_motor`` with the
    zero collision terms still added, as ``collision_force`` does, so the
    result is the same to the bit.
    """
    if mask is None:
        ue0 = 0.0
        ue1 = 0.0
        tau0 = u_motor[0] + 0.0 + 0.0
        tau1 = u_motor[1] + 0.0 + 0.0
        tau2 = p.dphi10 * (u_motor[1] + 0.0) + 0.0
        tau3 = p.dphi20 * (u_motor[1] + 0.0) + 0.0
    else:
        tau, u_ext = collision_force(x, u_motor, table, mask, p)
        ue0 = u_ext[0]
        ue1 = u_ext[1]
        tau0 = tau[0]
        tau1 = tau[1]
        tau2 = tau[2]
        tau3 = tau[3]
    c2 = math.cos(x[1])
    s2 = math.sin(x[1])
    hd = p.h1 * x[2] + p.h2 * x[3]
    b12, b13, b14, g, s = _mass_terms(hd, c2, s2, p)
    qdd0, qdd1, qdd2, qdd3 = _accel_terms(x[2], x[3], x[4], x[5], x[6], x[7], tau0, tau1,
                                          tau2, tau3, hd, c2, s2, b12, b13, b14, g, s, p)
    out[0] = x[4]
    out[1] = x[5]
    out[2] = x[6]
    out[3] = x[7]
    out[4] = qdd0
    out[5] = qdd1
    out[6] = qdd2
    out[7] = qdd3
    return ue0, ue1


@njit
def _plant_integrate_into(x, h, u_motor, table, mask, integrator, p, ks, xn, u_ext):
    """
    One RK4 (``integrator`` 0) or Euler step of :func:`_plant_stage`, written into ``xn`` (8,).

    ``u_ext`` (2,) receives the paper-mapped collision torque at the step's
    first stage; ``ks`` (5, 8) is scratch. The stage combinations are fused
    loops with the arithmetic of the classical RK4 and explicit Euler steps
    (:mod:`flexarm_ros.core.integrators`).
    """
    u_ext[0], u_ext[1] = _plant_stage(x, u_motor, table, mask, p, ks[0])
    if integrator != 0:
        for i in range(8):
            xn[i] = x[i] + h * ks[0, i]
        return
    xs = ks[4]
    hh = 0.5 * h
    for i in range(8):
        xs[i] = x[i] + hh * ks[0, i]
    _plant_stage(xs, u_motor, table, mask, p, ks[1])
    for i in range(8):
        xs[i] = x[i] + hh * ks[1, i]
    _plant_stage(xs, u_motor, table, mask, p, ks[2])
    for i in range(8):
        xs[i] = x[i] + h * ks[2, i]
    _plant_stage(xs, u_motor, table, mask, p, ks[3])
    h6 = h / 6.0
    for i in range(8):
        xn[i] = x[i] + h6 * (ks[0, i] + 2.0 * ks[1, i] + 2.0 * ks[2, i] + ks[3, i])


@njit
def plant_step(x, u_cmd, t, dt, faults, collisions, torque_limit, integrator, p):
    """
    Advance the plant from ``t`` to ``t + dt`` under the held command ``u_cmd`` (2,).

    Returns ``(x_next, u_motor, u_ext)``: the motor torques delivered after
    saturation and faults, and the paper-mapped collision joint torques at ``t``.
    """
    ks = np.empty((5, 8))
    xn = np.empty(8)
    u_motor = np.empty(2)
    u_ext = np.empty(2)
    _plant_step_into(x, u_cmd, t, dt, faults, collisions, torque_limit, integrator, p, ks, xn,
                     u_motor, u_ext)
    return xn, u_motor, u_ext


@njit
def _plant_step_into(x, u_cmd, t, dt, faults, collisions, torque_limit, integrator, p, ks, xn,
                     u_motor, u_ext):
    """
    :func:`plant_step` writing ``xn`` (8,), ``u_motor`` and ``u_ext`` (2,).

    ``ks`` (5, 8) is scratch; ``xn`` must not be ``x``. Without an active
    collision the field skips the collision code (see :func:`_plant_stage`);
    the result is the same to the bit.
    """
    u_motor[0] = u_cmd[0]
    u_motor[1] = u_cmd[1]
    _saturate_inplace(u_motor, torque_limit)
    _apply_faults_inplace(u_motor, t, faults)
    active = False
    for r in range(collisions.shape[0]):
        if collisions[r, 0] <= t < collisions[r, 1]:
            active = True
    if active:
        mask = active_collisions(t, collisions)
        _plant_integrate_into(x, dt, u_motor, collisions, mask, integrator, p, ks, xn, u_ext)
    else:
        _plant_integrate_into(x, dt, u_motor, collisions, None, integrator, p, ks, xn, u_ext)


class PlantStepResult:
    """What one plant step delivered: motor torques after faults and collision torques."""

    __slots__ = ('u_motor', 'u_ext')

    def __init__(self, u_motor, u_ext):
        self.u_motor = u_motor
        self.u_ext = u_ext


@njit
def _plant_record_step(x, u_cmd, t, dt, faults, collisions, torque_limit, integrator, rec, ks,
                       xn, u_motor, u_ext):
    """
    :func:`_plant_step_into` for the model as a record (:func:`params_record`).

    Returns 0, 1 for a non-finite command, 2 when the next state is not
    finite (``xn`` is then not to be used).
    """
    for i in range(2):
        if not math.isfinite(u_cmd[i]):
            return 1
    _plant_step_into(x, u_cmd, t, dt, faults, collisions, torque_limit, integrator, rec[0], ks,
                     xn, u_motor, u_ext)
    for i in range(8):
        if not math.isfinite(xn[i]):
            return 2
    return 0


@njit
def _sense_record(x, tip_noise, cpr, rec, y):
    """:func:`~flexarm_ros.core.sensors.sense` into ``y`` (3,), the model as a record."""
    _sense_into(x, tip_noise, cpr, rec[0], y)


class Plant:
    """
    The Flexarm hardware emulator's physics, for the plant node and scripts.

    Parameters
    ----------
    params : FlexarmParams
    x0 : sequence of 8 floats
        Initial state.
    dt : float
        Physics step [s].
    sensors : SensorModel, optional
    perturbations : PerturbationSet, optional
    integrator : {'rk4', 'euler'}

    Notes
    -----
    :meth:`step` and :meth:`measure` are one compiled call each on work
    arrays kept between steps, with the model passed as a record array
    (:func:`~flexarm_ros.core.params.params_record`); the arithmetic is that
    of :func:`plant_step` and :func:`~flexarm_ros.core.sensors.sense`.

    """

    def __init__(self, params, x0, dt=1e-3, sensors=None, perturbations=None,
                 integrator='rk4'):
        if integrator not in INTEGRATORS:
            raise ValueError(f'integrator: expected one of {sorted(INTEGRATORS)}, '
                             f'got {integrator!r}')
        if not np.isfinite(dt) or dt <= 0.0:
            raise ValueError(f'dt: must be a finite step > 0 [s], got {dt!r}')
        self.p = params
        self._rec = params_record(params)
        self.dt = float(dt)
        self.integrator = integrator
        self.sensors = SensorModel() if sensors is None else sensors
        self.perturbations = PerturbationSet() if perturbations is None else perturbations
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (8,) or not np.all(np.isfinite(x0)):
            raise ValueError(f'x0: expected 8 finite numbers, got {x0!r}')
        self.x = x0.copy()
        self.t = 0.0
        self.k = 0
        self._ks = np.empty((5, 8))

    def measure(self):
        """Sample the sensors at the current state: ``(th_c1, th_c2, y_tip)``."""
        sensors = self.sensors
        noise = float(sensors.noise(1)[0]) if sensors.tip_noise_std != 0.0 else 0.0
        y = np.empty(3)
        _sense_record(self.x, noise, sensors.encoder_cpr, self._rec, y)
        return y

    def step(self, u_cmd):
        """
        Integrate one step under the torque command ``u_cmd`` (2,).

        Raises ``ValueError`` for a non-finite or wrongly sized command and
        ``FloatingPointError`` if the state would become non-finite; the state
        is unchanged in both cases.
        """
        u = np.asarray(u_cmd, dtype=float)
        if u.shape != (2,):
            raise ValueError(f'torque command: expected 2 finite numbers, got {u_cmd!r}')
        rows = self.perturbations.fault_rows.copy()
        xn = np.empty(8)
        u_motor = np.empty(2)
        u_ext = np.empty(2)
        status = _plant_record_step(
            self.x, u, self.t, self.dt, rows, self.perturbations.collision_rows,
            np.asarray(self.sensors.torque_limit, dtype=float), INTEGRATORS[self.integrator],
            self._rec, self._ks, xn, u_motor, u_ext)
        if status == 1:
            raise ValueError(f'torque command: expected 2 finite numbers, got {u_cmd!r}')
        if status == 2:
            raise FloatingPointError('plant state would become non-finite; step refused')
        self.perturbations.fault_rows = rows
        self.x = xn
        self.k += 1
        self.t = self.k * self.dt
        return PlantStepResult(u_motor, u_ext)
