"""
The emulated plant: the model integrated at a fixed step with perturbations.

One plant step takes the torque command held over the step (zero-order hold),
saturates it, passes it through the active actuator faults, adds the active
collisions and integrates the dynamics. The same kernel runs in the offline
simulator and in the plant node.
"""

import numpy as np

from ._jit import njit
from .integrators import INTEGRATORS, make_stepper
from .model import plant_rhs
from .perturbations import active_collisions, apply_faults, collision_force, PerturbationSet
from .sensors import saturate, sense, SensorModel

__all__ = ['Plant', 'PlantStepResult', 'perturbed_rhs', 'plant_step']


@njit
def perturbed_rhs(x, args, first):
    """Plant field with motor torques and collisions; ``args = (u_motor, table, mask, p)``."""
    u_motor, table, mask, p = args
    tau, _ = collision_force(x, u_motor, table, mask, p)
    return plant_rhs(x, tau, p), 0.0


_plant_rk4, _plant_euler = make_stepper(perturbed_rhs)


@njit
def plant_step(x, u_cmd, t, dt, faults, collisions, torque_limit, integrator, p):
    """
    Advance the plant from ``t`` to ``t + dt`` under the held command ``u_cmd`` (2,).

    Returns ``(x_next, u_motor, u_ext)``: the motor torques delivered after
    saturation and faults, and the paper-mapped collision joint torques at ``t``.
    """
    u_motor = apply_faults(saturate(u_cmd, torque_limit), t, faults)
    mask = active_collisions(t, collisions)
    _, u_ext = collision_force(x, u_motor, collisions, mask, p)
    args = (u_motor, collisions, mask, p)
    if integrator == 0:
        xn, _ = _plant_rk4(x, dt, args)
    else:
        xn, _ = _plant_euler(x, dt, args)
    return xn, u_motor, u_ext


class PlantStepResult:
    """What one plant step delivered: motor torques after faults and collision torques."""

    __slots__ = ('u_motor', 'u_ext')

    def __init__(self, u_motor, u_ext):
        self.u_motor = u_motor
        self.u_ext = u_ext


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

    """

    def __init__(self, params, x0, dt=1e-3, sensors=None, perturbations=None,
                 integrator='rk4'):
        if integrator not in INTEGRATORS:
            raise ValueError(f'integrator: expected one of {sorted(INTEGRATORS)}, '
                             f'got {integrator!r}')
        if not np.isfinite(dt) or dt <= 0.0:
            raise ValueError(f'dt: must be a finite step > 0 [s], got {dt!r}')
        self.p = params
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

    def measure(self):
        """Sample the sensors at the current state: ``(th_c1, th_c2, y_tip)``."""
        return sense(self.x, float(self.sensors.noise(1)[0]), self.sensors.encoder_cpr, self.p)

    def step(self, u_cmd):
        """
        Integrate one step under the torque command ``u_cmd`` (2,).

        Raises ``ValueError`` for a non-finite or wrongly sized command and
        ``FloatingPointError`` if the state would become non-finite; the state
        is unchanged in both cases.
        """
        u = np.asarray(u_cmd, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(f'torque command: expected 2 finite numbers, got {u_cmd!r}')
        rows = self.perturbations.fault_rows.copy()
        xn, u_motor, u_ext = plant_step(
            self.x, u, self.t, self.dt, rows, self.perturbations.collision_rows,
            self.sensors.torque_limit, INTEGRATORS[self.integrator], self.p)
        if not np.all(np.isfinite(xn)):
            raise FloatingPointError('plant state would become non-finite; step refused')
        self.perturbations.fault_rows = rows
        self.x = xn
        self.k += 1
        self.t = self.k * self.dt
        return PlantStepResult(u_motor, u_ext)
