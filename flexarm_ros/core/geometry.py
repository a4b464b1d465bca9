"""
Geometry of the arm for drawing: links, the deformed forearm, contact forces, flag colours.

The shape is the model's (:mod:`flexarm_ros.core.model`): link 1 is the
segment from the base ``(0, 0)`` to the elbow ``O1 = l1 (cos theta1, sin
theta1)``; the point at fraction ``s`` of the forearm is ``O1 + R(theta1 +
theta2) (s l2, w(s))`` with the deflection ``w(s) = phi1(s) delta1 + phi2(s)
delta2`` and the quadratic mode shapes ``phi_i(s) = phi_i'(0) l2 s + (phi_ie -
phi_i'(0) l2) s^2`` (exact slope at the base, exact value at the tip O2e).
The functions here are that formula vectorised over ``s`` and over samples,
equal to :func:`~flexarm_ros.core.model.point` to rounding.

:func:`arm_scene` gathers what the markers (:mod:`flexarm_ros.contract.markers`)
and the animations (:mod:`flexarm_ros.animation`) draw at one sample: the true
and estimated arms, the rigid arm at the reference angles, the active contact
forces and the colour of the monitor's flag. Everything is in metres in the
plane of the arm (z = 0), in the frame of the base.
"""

import collections

import numpy as np

from .model import point

__all__ = [
    'FLAG_COLORS',
    'FORCE_SCALE',
    'ArmScene',
    'active_forces',
    'arm_points',
    'arm_scene',
    'flag_color',
    'forearm_polyline',
    'link1_segment',
    'reference_points',
]

#: RGBA colour of each monitor flag: 1 not active (grey), 2 no anomaly (green),
#: 3 anomaly detected (red); an unknown flag is drawn grey.
FLAG_COLORS = {
    1: (0.55, 0.55, 0.55, 1.0),
    2: (0.10, 0.65, 0.25, 1.0),
    3: (0.85, 0.10, 0.10, 1.0),
}
_UNKNOWN_FLAG = (0.55, 0.55, 0.55, 1.0)
#: Length of a drawn force per newton [m/N] (the arrow ends at its point of application).
FORCE_SCALE = 0.2

#: What is drawn at one sample (see :func:`arm_scene`).
ArmScene = collections.namedtuple('ArmScene', 'true estimate reference forces flag color')
ArmScene.__doc__ = """
What is drawn at one sample.

true : numpy.ndarray, shape (n + 1, 2)
    Base, then the forearm polyline from the elbow (s = 0) to the tip (s = 1).
estimate : numpy.ndarray, shape (n + 1, 2), or None
    The same for the estimated state.
reference : numpy.ndarray, shape (3, 2), or None
    Base, elbow and tip of the rigid arm at the reference clamped angles.
forces : list of tuple
    ``(index, point (2,), force (2,) [N])`` per active collision, ``index``
    its position in the run's events.
flag : int or None
    The monitor's flag.
color : tuple of float
    RGBA of the flag (:data:`FLAG_COLORS`).
"""


def link1_segment(q, p):
    """
    Return the base and the elbow of link 1.

    Parameters
    ----------
    q : array_like, shape (4,) or (m, 4)
        Generalized coordinates ``(theta1, theta2, delta1, delta2)``.
    p : FlexarmParams
        The model.

    Returns
    -------
    numpy.ndarray, shape (2, 2) or (m, 2, 2)
        ``[(0, 0), O1]`` [m].

    """
    q = np.asarray(q, dtype=float)
    th1 = q[..., 0]
    out = np.zeros(q.shape[:-1] + (2, 2))
    out[..., 1, 0] = p.l1 * np.cos(th1)
    out[..., 1, 1] = p.l1 * np.sin(th1)
    return out


def forearm_polyline(q, p, n=21):
    """
    Points of the deformed forearm from the elbow (s = 0) to the tip (s = 1).

    Parameters
    ----------
    q : array_like, shape (4,) or (m, 4)
        Generalized coordinates.
    p : FlexarmParams
        The model (``l1``, ``l2``, ``dphi10``, ``dphi20``, ``phi1e``, ``phi2e``).
    n : int
        Number of points (>= 2), at ``s = 0, 1/(n-1), ..., 1``.

    Returns
    -------
    numpy.ndarray, shape (n, 2) or (m, n, 2)
        World positions [m]; row ``j`` is ``point(q, 2, j / (n - 1), p)``.

    Raises
    ------
    ValueError
        If ``n < 2`` or ``q`` has not 4 columns.

    """
    if int(n) != n or n < 2:
        raise ValueError(f'n: expected an integer >= 2, got {n!r}')
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f'q: expected shape (4,) or (m, 4), got {q.shape}')
    s = np.linspace(0.0, 1.0, int(n))
    a1 = p.dphi10 * p.l2
    a2 = p.dphi20 * p.l2
    ph1 = a1 * s + (p.phi1e - a1) * s * s
    ph2 = a2 * s + (p.phi2e - a2) * s * s
    th1 = q[..., 0:1]
    th12 = q[..., 0:1] + q[..., 1:2]
    w = ph1 * q[..., 2:3] + ph2 * q[..., 3:4]
    r = s * p.l2
    c12, s12 = np.cos(th12), np.sin(th12)
    out = np.empty(q.shape[:-1] + (int(n), 2))
    out[..., 0] = p.l1 * np.cos(th1) + c12 * r - s12 * w
    out[..., 1] = p.l1 * np.sin(th1) + s12 * r + c12 * w
    return out


def arm_points(q, p, n=21):
    """Return the base, then the forearm polyline: shape (n + 1, 2), or (m, n + 1, 2)."""
    line = forearm_polyline(q, p, n)
    base = np.zeros(line.shape[:-2] + (1, 2))
    return np.concatenate([base, line], axis=-2)


def reference_points(thc, p):
    """
    Return the base, elbow and tip of the rigid arm at the clamped angles ``thc``.

    Parameters
    ----------
    thc : array_like, shape (2,) or (m, 2)
        Reference clamped angles ``(theta_c1, theta_c2)`` [rad].
    p : FlexarmParams
        The model.

    Returns
    -------
    numpy.ndarray, shape (3, 2) or (m, 3, 2)

    """
    thc = np.asarray(thc, dtype=float)
    a1 = thc[..., 0]
    a12 = a1 + thc[..., 1]
    out = np.zeros(thc.shape[:-1] + (3, 2))
    out[..., 1, 0] = p.l1 * np.cos(a1)
    out[..., 1, 1] = p.l1 * np.sin(a1)
    out[..., 2, 0] = out[..., 1, 0] + p.l2 * np.cos(a12)
    out[..., 2, 1] = out[..., 1, 1] + p.l2 * np.sin(a12)
    return out


def active_forces(t, events, q, p):
    """
    Return the contact forces acting at time ``t``, at their points of the deformed arm.

    Parameters
    ----------
    t : float
        Sample time [s]; a collision acts while ``start <= t < end`` (the
        plant's rule, :func:`~flexarm_ros.core.perturbations.active_collisions`).
    events : sequence
        The run's events; those with a ``link`` (collisions: ``link``,
        ``position``, ``force``, ``start``, ``end``) count, faults are skipped.
    q : array_like, shape (4,)
        The true generalized coordinates (where the force is applied).
    p : FlexarmParams
        The model.

    Returns
    -------
    list of tuple
        ``(index, point (2,), force (2,))``, ``index`` the event's position in
        ``events``.

    """
    q = np.ascontiguousarray(q, dtype=float)[:4]
    out = []
    for i, ev in enumerate(events):
        if not hasattr(ev, 'link') or not ev.start <= t < ev.end:
            continue
        out.append((i, point(q, int(ev.link), float(ev.position), p),
                    np.asarray(ev.force, dtype=float).reshape(2)))
    return out


def flag_color(flag):
    """RGBA of a monitor flag (:data:`FLAG_COLORS`; grey if unknown or None)."""
    return FLAG_COLORS.get(None if flag is None else int(flag), _UNKNOWN_FLAG)


def arm_scene(t, x, p, xhat=None, ref=None, flag=None, events=(), n=21):
    """
    Gather what to draw at one sample.

    Parameters
    ----------
    t : float
        Sample time [s].
    x : array_like, shape (8,) or (4,)
        True state (only ``q`` is used).
    p : FlexarmParams
        The model.
    xhat : array_like, optional
        Estimated state.
    ref : array_like, optional
        Reference ``(theta_c1, theta_c2, ...)``: its first two entries.
    flag : int, optional
        The monitor's flag.
    events : sequence
        The run's events (:func:`active_forces`).
    n : int
        Points of each forearm polyline.

    Returns
    -------
    ArmScene

    """
    q = np.asarray(x, dtype=float)[:4]
    est = None
    if xhat is not None and np.all(np.isfinite(np.asarray(xhat, dtype=float)[:4])):
        est = arm_points(np.asarray(xhat, dtype=float)[:4], p, n)
    reference = None
    if ref is not None and np.all(np.isfinite(np.asarray(ref, dtype=float)[:2])):
        reference = reference_points(np.asarray(ref, dtype=float)[:2], p)
    flag = None if flag is None else int(flag)
    return ArmScene(arm_points(q, p, n), est, reference, active_forces(t, events, q, p),
                    flag, flag_color(flag))
