"""
Actuator faults and collisions acting on the plant.

Faults act on the motor torques the plant receives:

``efficiency``  motor i delivers ``e u_i`` (the paper's 10 %: ``e = 0.1``);
``stuck``       motor i keeps delivering the torque it had when the fault began;
``zero``        motor i delivers no torque;
``bias``        motor i delivers ``u_i + b``.

A collision is a planar force ``F`` [N] (world frame) at the point at fraction
``s`` of link 1 or 2 (the paper's O1 is link 1 at 1.0, O2e link 2 at 1.0),
mapped either

``paper``  to extra joint torques ``u_ext = J_P(th_c)^T F`` with the rigid-arm
           Jacobian in the clamped angles, added to the motor torques (so
           they enter through G), as in Sec. V-D of the paper; or
``full``   to the generalized force ``J_P(q)^T F`` of the deformed point.

Both are encoded for the kernels as float tables. Activity is decided at the
start of each step (``start <= t_k < end``) and held over the step; the
configuration-dependent mapping is evaluated at every integrator stage.

Fault table rows: ``(start, end, motor_index, mode, value, stuck_torque)``.
Collision table rows: ``(start, end, link, position, Fx, Fy, mapping)``.
"""

import math

import numpy as np

from ._jit import njit
from .model import clamped_angles, generalized_input, point_jacobian, rigid_point_jacobian
from .names import COLLISION_PRESETS, FAULT_MODES, MAPPINGS

__all__ = [
    'perturbations_from_events',
    'split_applied_torque',
    'COLLISION_PRESETS',
    'Collision',
    'FAULT_MODES',
    'Fault',
    'MAPPINGS',
    'PerturbationSet',
    'active_collisions',
    'apply_faults',
    'collision_force',
    'collision_table',
    'fault_table',
]


class Fault:
    """An actuator fault on motor 1 or 2 from ``start`` to ``end`` [s] (``inf``: never ends)."""

    def __init__(self, motor, mode='efficiency', start=0.0, end=math.inf,
                 efficiency=None, bias=None):
        if motor not in (1, 2):
            raise ValueError(f'motor: expected 1 or 2, got {motor!r}')
        if mode not in FAULT_MODES:
            raise ValueError(f'mode: expected one of {sorted(FAULT_MODES)}, got {mode!r}')
        _check_window(start, end)
        value = 0.0
        if mode == 'efficiency':
            if efficiency is None or not 0.0 <= float(efficiency) <= 1.0:
                raise ValueError(f'efficiency: expected a fraction in [0, 1], got {efficiency!r}')
            value = float(efficiency)
        elif mode == 'bias':
            if bias is None or not math.isfinite(float(bias)):
                raise ValueError(f'bias: expected a finite torque [N m], got {bias!r}')
            value = float(bias)
        self.motor = int(motor)
        self.mode = mode
        self.start = float(start)
        self.end = float(end)
        self.value = value

    def row(self):
        """Return the fault as a table row."""
        return [self.start, self.end, self.motor - 1, FAULT_MODES[self.mode], self.value, np.nan]

    def __repr__(self):
        return (f'Fault(motor={self.motor}, mode={self.mode!r}, start={self.start}, '
                f'end={self.end}, value={self.value})')


class Collision:
    """
    A planar force ``force`` [N] on ``link``.

    The force acts at fraction ``position`` of the link from ``start`` to ``end``.
    """

    def __init__(self, link, position=1.0, force=(-1.0, -1.0), start=0.0, end=math.inf,
                 mapping='paper'):
        if link not in (1, 2):
            raise ValueError(f'link: expected 1 or 2, got {link!r}')
        if not 0.0 <= float(position) <= 1.0:
            raise ValueError(f'position: expected a fraction in [0, 1], got {position!r}')
        if mapping not in MAPPINGS:
            raise ValueError(f'mapping: expected one of {sorted(MAPPINGS)}, got {mapping!r}')
        force = np.asarray(force, dtype=float)
        if force.shape != (2,) or not np.all(np.isfinite(force)):
            raise ValueError(f'force: expected 2 finite numbers [N], got {force.tolist()!r}')
        _check_window(start, end)
        self.link = int(link)
        self.position = float(position)
        self.force = (float(force[0]), float(force[1]))
        self.start = float(start)
        self.end = float(end)
        self.mapping = mapping

    @classmethod
    def preset(cls, name, **kwargs):
        """Collision at the paper's point ``'O1'`` or ``'O2e'``."""
        if name not in COLLISION_PRESETS:
            raise ValueError(f'preset: expected one of {sorted(COLLISION_PRESETS)}, got {name!r}')
        link, pos = COLLISION_PRESETS[name]
        return cls(link, pos, **kwargs)

    def row(self):
        """Return the collision as a table row."""
        return [self.start, self.end, float(self.link), self.position,
                self.force[0], self.force[1], float(MAPPINGS[self.mapping])]

    def __repr__(self):
        return (f'Collision(link={self.link}, position={self.position}, force={self.force}, '
                f'start={self.start}, end={self.end}, mapping={self.mapping!r})')


def _check_window(start, end):
    if not math.isfinite(float(start)) or float(start) < 0.0:
        raise ValueError(f'start: expected a finite time >= 0 [s], got {start!r}')
    if math.isnan(float(end)) or float(end) <= float(start):
        raise ValueError(f'end: must be after start ({start!r}), got {end!r}')


def fault_table(faults):
    """Float table (n, 6) of :class:`Fault` objects (n may be 0)."""
    rows = [f.row() for f in faults]
    return np.array(rows, dtype=float).reshape(len(rows), 6)


def collision_table(collisions):
    """Float table (n, 7) of :class:`Collision` objects (n may be 0)."""
    rows = [c.row() for c in collisions]
    return np.array(rows, dtype=float).reshape(len(rows), 7)


@njit
def apply_faults(u, t, table):
    """
    Motor torques (2,) delivered for the command ``u`` at time ``t``.

    A ``stuck`` fault records the torque delivered when it first becomes
    active in column 5 of its row (the table is updated in place).
    """
    out = u.copy()
    _apply_faults_inplace(out, t, table)
    return out


@njit
def _apply_faults_inplace(out, t, table):
    """:func:`apply_faults` applied to ``out`` (2,) in place."""
    for r in range(table.shape[0]):
        i = int(table[r, 2])
        if not (table[r, 0] <= t < table[r, 1]):
            continue
        mode = int(table[r, 3])
        if mode == 0:
            out[i] = table[r, 4] * out[i]
        elif mode == 1:
            if np.isnan(table[r, 5]):
                table[r, 5] = out[i]
            out[i] = table[r, 5]
        elif mode == 2:
            out[i] = 0.0
        else:
            out[i] = out[i] + table[r, 4]


@njit
def active_collisions(t, table):
    """Boolean mask of the collisions active at time ``t``."""
    mask = np.zeros(table.shape[0], dtype=np.bool_)
    for r in range(table.shape[0]):
        mask[r] = table[r, 0] <= t < table[r, 1]
    return mask


@njit
def collision_force(x, u_motor, table, mask, p):
    """
    Total generalized force (4,) on the plant: motor torques plus active collisions.

    Returns ``(tau, u_ext)``: ``tau`` the generalized force fed to the dynamics,
    ``u_ext`` (2,) the extra joint torques of the paper-mapped collisions.
    """
    u_ext = np.zeros(2)
    tau_full = np.zeros(4)
    for r in range(table.shape[0]):
        if not mask[r]:
            continue
        link = int(table[r, 2])
        pos = table[r, 3]
        fx = table[r, 4]
        fy = table[r, 5]
        if int(table[r, 6]) == 0:
            thc = clamped_angles(x, p)
            jac = rigid_point_jacobian(thc[:2], link, pos, p)
            u_ext[0] += jac[0, 0] * fx + jac[1, 0] * fy
            u_ext[1] += jac[0, 1] * fx + jac[1, 1] * fy
        else:
            jac = point_jacobian(x[:4], link, pos, p)
            for k in range(4):
                tau_full[k] += jac[0, k] * fx + jac[1, k] * fy
    tau = generalized_input(u_motor + u_ext, p) + tau_full
    return tau, u_ext


class PerturbationSet:
    """The faults and collisions of a run, in the form the plant kernels take."""

    def __init__(self, faults=(), collisions=()):
        self.faults = list(faults)
        self.collisions = list(collisions)
        self.fault_rows = fault_table(self.faults)
        self.collision_rows = collision_table(self.collisions)

    def reset(self):
        """Forget recorded stuck torques."""
        self.fault_rows = fault_table(self.faults)


def split_applied_torque(applied, x, t, rows, p):
    """
    Split the applied joint torques into the motors' part and the paper-mapped collisions'.

    ``sim/applied_torque`` carries ``u_motor + u_ext``; ``u_ext`` is the
    paper-mapped collision torque at the true state, recomputed here.

    Parameters
    ----------
    applied : numpy.ndarray, shape (n, 2)
        Applied torques (NaN where missing).
    x : numpy.ndarray, shape (n, 8), or None
        True states (NaN where missing).
    t : numpy.ndarray, shape (n,)
        Sample times [s].
    rows : numpy.ndarray
        Collision table (:func:`collision_table`) of the run's events.
    p : FlexarmParams
        The model.

    Returns
    -------
    tuple
        ``(u_motor, u_ext, missing)``: (n, 2) arrays and the number of
        samples during a collision without a true state (NaN there).

    """
    applied = np.asarray(applied, dtype=float)
    u_ext = np.zeros_like(applied)
    missing = 0
    if rows.shape[0]:
        zero = np.zeros(2)
        for i in range(t.shape[0]):
            if not np.any((rows[:, 0] <= t[i]) & (t[i] < rows[:, 1])):
                continue
            if x is None or np.isnan(x[i, 0]):
                u_ext[i] = np.nan
                missing += 1
                continue
            mask = active_collisions(t[i], rows)
            u_ext[i] = collision_force(x[i], zero, rows, mask, p)[1]
    return applied - u_ext, u_ext, missing


def perturbations_from_events(events):
    """
    Build the :class:`PerturbationSet` of scenario events.

    Parameters
    ----------
    events : iterable
        :class:`~flexarm_ros.core.scenario.ActuatorFault` (``motor``, ``mode``,
        ``efficiency``, ``bias``) and
        :class:`~flexarm_ros.core.scenario.Collision` (``link``, ``position``,
        ``force``, ``mapping``) objects, each with ``start`` and ``end``.

    Returns
    -------
    PerturbationSet

    """
    faults, collisions = [], []
    for ev in events:
        if hasattr(ev, 'motor'):
            faults.append(Fault(ev.motor, ev.mode, ev.start, ev.end, efficiency=ev.efficiency,
                                bias=ev.bias))
        else:
            collisions.append(Collision(ev.link, ev.position, ev.force, ev.start, ev.end,
                                        ev.mapping))
    return PerturbationSet(faults, collisions)
