"""
Fixed-step integrators with zero-order hold of the inputs over a step.

The integrators are generated per right-hand side: :func:`make_stepper` turns a
jitted field ``f(x, args, first) -> (xdot, info)`` into jitted ``rk4(x, h, args)`` and
``euler(x, h, args)`` steps. ``args`` is a tuple holding everything the
zero-order hold keeps constant over the step (inputs, parameters); ``first`` is True
at the first stage only, and ``info`` is a float the caller may log from it
(the observer computes and reports the smallest eigenvalue of J^T J there).
Generating the steppers, instead of passing ``f`` as an argument, keeps every
kernel cacheable on disk by numba.
"""

from ._jit import njit

__all__ = ['INTEGRATORS', 'make_stepper']

#: Integrator names accepted by the simulator and the plant, mapped to their codes.
INTEGRATORS = {'rk4': 0, 'euler': 1}


def make_stepper(f):
    """
    Return the jitted ``(rk4_step, euler_step)`` pair for the field ``f``.

    ``rk4_step(x, h, args)`` is one classical Runge-Kutta step of size ``h``,
    ``euler_step(x, h, args)`` one explicit Euler step; both return
    ``(x_next, info_of_stage_1)``.
    """
    def rk4_step(x, h, args):
        k1, info = f(x, args, True)
        k2, _ = f(x + 0.5 * h * k1, args, False)
        k3, _ = f(x + 0.5 * h * k2, args, False)
        k4, _ = f(x + h * k3, args, False)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), info

    def euler_step(x, h, args):
        k1, info = f(x, args, True)
        return x + h * k1, info

    rk4_step.__qualname__ = rk4_step.__name__ = f'rk4_{f.__name__}'
    euler_step.__qualname__ = euler_step.__name__ = f'euler_{f.__name__}'
    return njit(rk4_step), njit(euler_step)
