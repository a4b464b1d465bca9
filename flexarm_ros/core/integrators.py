"""
Fixed-step integrators with zero-order hold of the inputs over a step: their names.

The plant's and the observer's kernels fuse their stages into one loop each
(:func:`~flexarm_ros.core.plant.plant_step`,
:func:`~flexarm_ros.core.observer.observer_step`) with the arithmetic of the
classical Runge-Kutta step ``x + (h / 6) (k1 + 2 k2 + 2 k3 + k4)`` or of the
explicit Euler step ``x + h k1``; the inputs are held over the step.
"""

__all__ = ['INTEGRATORS']

#: Integrator names accepted by the simulator and the plant, mapped to their codes.
INTEGRATORS = {'rk4': 0, 'euler': 1}
