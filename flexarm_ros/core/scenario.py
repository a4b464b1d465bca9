"""
Scenarios: initial state, duration, settings overrides and scheduled events.

A scenario is a YAML file (in ``config/scenarios/`` for the shipped ones) that
says how long to run, from which plant and observer state, and which faults
and collisions happen when. Controller, observer and monitor settings default
to the shared parameter file ``config/flexarm.yaml`` (:func:`params.load_config`);
a scenario restates only what its experiment changes.

:func:`load_scenario` reads and validates a file into a frozen
:class:`Scenario`. Every key is checked; a bad value raises
:class:`ScenarioError` whose message starts with the key path, e.g.
``events[1].force: expected 2 numbers, got 3``. Numbers may be written as
arithmetic expressions over ``pi`` (see :func:`expr.parse_number`).
:meth:`Scenario.to_dict` gives back a plain dict that
:func:`scenario_from_dict` turns into an equal scenario, and
:func:`apply_overrides` applies command-line ``key=value`` overrides.

The module imports neither ROS nor anything beyond numpy and PyYAML.
"""

import dataclasses
from dataclasses import dataclass, field
import math
import os
import re
import types
import typing

import numpy as np
import yaml

from flexarm_ros.core.expr import parse_number, ScenarioError
from flexarm_ros.core.params import (
    CONFIG_DIR, load_config, MODEL_KEYS, model_params, ParameterError)
from flexarm_ros.core.yamlsafe import excerpt, safe_load, YamlLoadError

__all__ = [
    'ActuatorFault',
    'Collision',
    'COLLISION_PRESETS',
    'ControllerConfig',
    'MonitorConfig',
    'ObserverConfig',
    'PAPER_REFERENCE',
    'SCENARIO_DIR',
    'SENSOR_PROFILES',
    'Scenario',
    'ScenarioError',
    'SensorConfig',
    'SetpointReference',
    'SinusoidReference',
    'WaypointsReference',
    'apply_overrides',
    'list_scenarios',
    'load_scenario',
    'parse_number',
    'scenario_from_dict',
]

#: Directory of the shipped scenario files, looked up by bare name.
SCENARIO_DIR = os.path.join(CONFIG_DIR, 'scenarios')

#: Longest scenario allowed [s].
MAX_DURATION = 3600.0
#: Range of the integration step [s].
DT_RANGE = (1e-5, 1e-2)
#: Default integration step [s].
DEFAULT_DT = 1e-3

#: The paper's reference, eq. (20): theta_c,des = (2 sin(0.05 pi t), 2 sin(0.1 pi t)).
PAPER_REFERENCE = types.MappingProxyType({
    'type': 'sinusoid',
    'amplitude': (2.0, 2.0),
    'omega': (0.05 * math.pi, 0.1 * math.pi),
    'phase': (0.0, 0.0),
    'offset': (0.0, 0.0),
})

#: Sensor and actuator non-idealities of each profile (0 = off).
SENSOR_PROFILES = types.MappingProxyType({
    'ideal': types.MappingProxyType({
        'encoder_cpr': 0,
        'tip_noise_std': 0.0,
        'torque_limit': (0.0, 0.0),
        'command_timeout': 0.0,
        'seed': 0,
    }),
    'realistic': types.MappingProxyType({
        'encoder_cpr': 4096 * 4,
        'tip_noise_std': 1e-4,
        'torque_limit': (10.0, 5.0),
        'command_timeout': 0.05,
        'seed': 0,
    }),
})

#: Named collision points: name -> (link, position as a fraction of the link).
#: ``O1`` is the elbow (end of link 1), ``O2e`` the deformed forearm tip.
COLLISION_PRESETS = types.MappingProxyType({
    'O1': (1, 1.0),
    'O2e': (2, 1.0),
})

_FAULT_MODES = ('efficiency', 'stuck', 'zero', 'bias')
_MAPPINGS = ('paper', 'full')
_FIELDS = ('open_loop', 'closed_loop')


# ----------------------------------------------------------------------------
# Validation helpers. Each takes the key path of the value it checks.

def _join(parent, key):
    """Key path of ``key`` inside ``parent`` (``''`` for the top level)."""
    return f'{parent}.{key}' if parent else str(key)


def _fail(key, message):
    """Build the :class:`ScenarioError` for ``key``."""
    return ScenarioError(f'{key}: {message}', key)


def _mapping(value, key):
    """Check that ``value`` is a mapping with string keys."""
    if not isinstance(value, dict):
        raise _fail(key, f'expected a mapping, got {excerpt(value)}')
    for name in value:
        if not isinstance(name, str):
            raise _fail(_join(key, excerpt(name, 40)), 'keys must be strings')
    return value


def _check_keys(value, key, allowed, required=()):
    """Reject keys outside ``allowed`` and report the first missing required key."""
    _mapping(value, key)
    for name in value:
        if name not in allowed:
            raise _fail(_join(key, _short_key(name, 40)),
                        f"unknown key (allowed: {', '.join(allowed)})")
    for name in required:
        if name not in value:
            raise _fail(_join(key, name), 'missing required key')


def _bounded(number, key, gt=None, ge=None, lt=None, le=None):
    """Check the bounds of an already parsed number."""
    if gt is not None and not number > gt:
        raise _fail(key, f'must be > {_fmt(gt)}, got {excerpt(number)}')
    if ge is not None and not number >= ge:
        raise _fail(key, f'must be >= {_fmt(ge)}, got {excerpt(number)}')
    if lt is not None and not number < lt:
        raise _fail(key, f'must be < {_fmt(lt)}, got {excerpt(number)}')
    if le is not None and not number <= le:
        raise _fail(key, f'must be <= {_fmt(le)}, got {excerpt(number)}')
    return number


def _fmt(bound):
    """Bound as written in messages: ``0`` rather than ``0.0``."""
    if isinstance(bound, float) and bound.is_integer():
        return str(int(bound))
    return repr(bound)


def _number(value, key, **bounds):
    """Parse a finite number (or expression) and check its bounds."""
    return _bounded(parse_number(value, key), key, **bounds)


def _sequence(value, key, what):
    """Check that ``value`` is a list (tuple, 1-D array) and return it as a list."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise _fail(key, f'expected a list of {what}, got {excerpt(value)}')
    return list(value)


def _numbers(value, key, count, **bounds):
    """Parse a list of exactly ``count`` numbers into a tuple of floats."""
    items = _sequence(value, key, f'{count} numbers')
    if len(items) != count:
        raise _fail(key, f'expected {count} numbers, got {len(items)}')
    return tuple(_number(item, f'{key}[{i}]', **bounds) for i, item in enumerate(items))


def _integer(value, key, choices=None, ge=None):
    """Check an integer (``bool`` and floats rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise _fail(key, f'expected an integer, got {excerpt(value)}')
    value = int(value)
    if choices is not None and value not in choices:
        allowed = ' or '.join(str(c) for c in choices)
        raise _fail(key, f'must be {allowed}, got {excerpt(value)}')
    if ge is not None:
        _bounded(value, key, ge=ge)
    return value


def _string(value, key, choices=None, what='value'):
    """Check a string, optionally one of ``choices``."""
    if not isinstance(value, str):
        raise _fail(key, f'expected a string, got {excerpt(value)}')
    if choices is not None and value not in choices:
        raise _fail(key, f'unknown {what} {excerpt(value)} '
                         f"(expected one of {', '.join(choices)})")
    return value


def _section(data, key, allowed, defaults):
    """Merge a scenario section over the known keys of the shared defaults."""
    given = _mapping(data.get(key, {}), key)
    _check_keys(given, key, allowed)
    base = defaults.get(key) if isinstance(defaults, dict) else None
    merged = {k: v for k, v in (base or {}).items() if k in allowed} \
        if isinstance(base, dict) else {}
    merged.update(given)
    for name in allowed:
        if name not in merged:
            raise _fail(_join(key, name),
                        'no value in the scenario nor in the shared parameter file')
    return merged


def _tuple2(values):
    """Format a pair for to_dict()."""
    return [float(v) for v in values]


# ----------------------------------------------------------------------------
# Reference trajectories of the clamped angles.

@dataclass(frozen=True)
class SinusoidReference:
    """
    Reference ``offset + amplitude * sin(omega * t + phase)`` per joint.

    Attributes
    ----------
    amplitude, omega, phase, offset : tuple of 2 floats
        In rad, rad/s, rad and rad.

    """

    amplitude: tuple
    omega: tuple
    phase: tuple = (0.0, 0.0)
    offset: tuple = (0.0, 0.0)
    type: typing.ClassVar[str] = 'sinusoid'  # noqa: A003 (the YAML key)

    def evaluate(self, t):
        """
        Desired clamped angles and rates at time ``t``.

        Parameters
        ----------
        t : float
            Time [s].

        Returns
        -------
        position, velocity : numpy.ndarray, shape (2,)
            theta_c,des [rad] and its derivative [rad/s].

        """
        amp = np.asarray(self.amplitude)
        omega = np.asarray(self.omega)
        arg = omega * t + np.asarray(self.phase)
        return np.asarray(self.offset) + amp * np.sin(arg), amp * omega * np.cos(arg)

    def to_dict(self):
        """Plain dict of the ``controller.reference`` section."""
        return {'type': self.type, 'amplitude': _tuple2(self.amplitude),
                'omega': _tuple2(self.omega), 'phase': _tuple2(self.phase),
                'offset': _tuple2(self.offset)}


@dataclass(frozen=True)
class SetpointReference:
    """
    Constant reference.

    Attributes
    ----------
    value : tuple of 2 floats
        Desired clamped angles [rad].

    """

    value: tuple
    type: typing.ClassVar[str] = 'setpoint'  # noqa: A003 (the YAML key)

    def evaluate(self, t):
        """Desired clamped angles [rad] and rates (zero) at time ``t`` [s]."""
        return np.asarray(self.value, dtype=float), np.zeros(2)

    def to_dict(self):
        """Plain dict of the ``controller.reference`` section."""
        return {'type': self.type, 'value': _tuple2(self.value)}


@dataclass(frozen=True)
class WaypointsReference:
    """
    Piecewise-linear reference through waypoints.

    Held at the first position before ``times[0]`` and at the last one after
    ``times[-1]``.

    Attributes
    ----------
    times : tuple of float
        Strictly increasing waypoint times [s], at least two.
    positions : tuple of (float, float)
        Clamped angles at those times [rad].

    """

    times: tuple
    positions: tuple
    type: typing.ClassVar[str] = 'waypoints'  # noqa: A003 (the YAML key)

    def evaluate(self, t):
        """
        Desired clamped angles and rates at time ``t``.

        Parameters
        ----------
        t : float
            Time [s].

        Returns
        -------
        position, velocity : numpy.ndarray, shape (2,)
            The interpolated angles [rad] and the slope of the current segment
            [rad/s] (the segment starting at ``t`` on a waypoint; zero outside
            ``[times[0], times[-1])``).

        """
        times = np.asarray(self.times)
        pos = np.asarray(self.positions)
        position = np.array([np.interp(t, times, pos[:, 0]), np.interp(t, times, pos[:, 1])])
        seg = int(np.searchsorted(times, t, side='right')) - 1
        if seg < 0 or seg >= len(times) - 1:
            return position, np.zeros(2)
        velocity = (pos[seg + 1] - pos[seg]) / (times[seg + 1] - times[seg])
        return position, velocity

    def to_dict(self):
        """Plain dict of the ``controller.reference`` section."""
        return {'type': self.type, 'times': [float(t) for t in self.times],
                'positions': [_tuple2(p) for p in self.positions]}


_REFERENCE_KEYS = {
    'sinusoid': ('type', 'amplitude', 'omega', 'phase', 'offset'),
    'setpoint': ('type', 'value'),
    'waypoints': ('type', 'times', 'positions'),
}


def _reference(value, key):
    """Validate a ``controller.reference`` section."""
    _mapping(value, key)
    kind = _string(value.get('type', 'sinusoid'), _join(key, 'type'),
                   tuple(_REFERENCE_KEYS), what='reference type')
    _check_keys(value, key, _REFERENCE_KEYS[kind])
    if kind == 'sinusoid':
        vals = {name: _numbers(value.get(name, PAPER_REFERENCE[name]), _join(key, name), 2)
                for name in ('amplitude', 'omega', 'phase', 'offset')}
        return SinusoidReference(**vals)
    if kind == 'setpoint':
        _check_keys(value, key, _REFERENCE_KEYS[kind], required=('value',))
        return SetpointReference(_numbers(value['value'], _join(key, 'value'), 2))
    _check_keys(value, key, _REFERENCE_KEYS[kind], required=('times', 'positions'))
    tkey, pkey = _join(key, 'times'), _join(key, 'positions')
    times = _sequence(value['times'], tkey, 'times')
    if len(times) < 2:
        raise _fail(tkey, f'expected at least 2 times, got {len(times)}')
    times = tuple(_number(t, f'{tkey}[{i}]', ge=0.0) for i, t in enumerate(times))
    for i in range(1, len(times)):
        if not times[i] > times[i - 1]:
            raise _fail(f'{tkey}[{i}]', f'times must be strictly increasing, got '
                        f'{excerpt(times[i])} after {excerpt(times[i - 1])}')
    positions = _sequence(value['positions'], pkey, 'positions')
    if len(positions) != len(times):
        raise _fail(pkey, f'expected {len(times)} positions (one per time), '
                          f'got {len(positions)}')
    positions = tuple(_numbers(p, f'{pkey}[{i}]', 2) for i, p in enumerate(positions))
    return WaypointsReference(times, positions)


# ----------------------------------------------------------------------------
# Settings sections.

@dataclass(frozen=True)
class ControllerConfig:
    """
    PD controller of eq. (17), (21).

    Attributes
    ----------
    kp, kd : tuple of 2 floats
        Diagonal proportional [N m/rad] and derivative [N m s/rad] gains.
    reference : SinusoidReference, SetpointReference or WaypointsReference
        Desired clamped-angle trajectory.

    """

    kp: tuple
    kd: tuple
    reference: typing.Any

    def to_dict(self):
        """Plain dict of the ``controller`` section."""
        return {'kp': _tuple2(self.kp), 'kd': _tuple2(self.kd),
                'reference': self.reference.to_dict()}


@dataclass(frozen=True)
class ObserverConfig:
    """
    Observer of eq. (15), (18), (19), (22) and Algorithm 1.

    Attributes
    ----------
    field : str
        Vector field of the observability map: ``'open_loop'`` (f with u a
        known input) or ``'closed_loop'`` (the paper's f + g u(x)).
    gamma : tuple of 5 floats
        Gains (gamma1, gamma2, gamma3) of the clamped-angle chains and
        (gamma4, gamma5) of the tip chain.
    eta : float
        DLS switching threshold on min eig(J^T J).
    sigma : float
        DLS damping.

    """

    field: str
    gamma: tuple
    eta: float
    sigma: float

    def to_dict(self):
        """Plain dict of the ``observer`` section."""
        return {'field': self.field, 'gamma': [float(g) for g in self.gamma],
                'eta': self.eta, 'sigma': self.sigma}


@dataclass(frozen=True)
class MonitorConfig:
    """
    Monitor of eq. (23).

    Attributes
    ----------
    threshold : float
        epsilon bar [rad^2].
    dwell : float
        t_d [s], time the condition must hold before the flag switches.

    """

    threshold: float
    dwell: float

    def to_dict(self):
        """Plain dict of the ``monitor`` section."""
        return {'threshold': self.threshold, 'dwell': self.dwell}


@dataclass(frozen=True)
class SensorConfig:
    """
    Sensor and actuator non-idealities, resolved from a profile.

    Attributes
    ----------
    profile : str
        ``'ideal'`` or ``'realistic'`` (see :data:`SENSOR_PROFILES`).
    encoder_cpr : int
        Encoder counts per revolution after quadrature decoding; 0 = exact.
    tip_noise_std : float
        Standard deviation of the tip-sensor noise [rad]; 0 = none.
    torque_limit : tuple of 2 floats
        Motor torque saturation [N m]; 0 = none.
    command_timeout : float
        Torque commands older than this are replaced by zero [s]; 0 = never.
    seed : int
        Seed of the noise generator.

    """

    profile: str = 'ideal'
    encoder_cpr: int = 0
    tip_noise_std: float = 0.0
    torque_limit: tuple = (0.0, 0.0)
    command_timeout: float = 0.0
    seed: int = 0

    @property
    def encoder_resolution(self):
        """Encoder quantization step [rad]; 0.0 when the encoders are exact."""
        return 2.0 * math.pi / self.encoder_cpr if self.encoder_cpr else 0.0

    def to_dict(self):
        """Plain dict of the ``sensors`` section: the profile and what differs from it."""
        out = {'profile': self.profile}
        for name, default in SENSOR_PROFILES[self.profile].items():
            value = getattr(self, name)
            if value != default:
                out[name] = list(value) if isinstance(value, tuple) else value
        return out


_SENSOR_KEYS = ('profile', 'encoder_cpr', 'tip_noise_std', 'torque_limit',
                'command_timeout', 'seed')


def _sensors(value, key):
    """Validate the ``sensors`` section."""
    _check_keys(value, key, _SENSOR_KEYS)
    profile = _string(value.get('profile', 'ideal'), _join(key, 'profile'),
                      tuple(SENSOR_PROFILES), what='sensor profile')
    vals = dict(SENSOR_PROFILES[profile])
    if 'encoder_cpr' in value:
        vals['encoder_cpr'] = _integer(value['encoder_cpr'], _join(key, 'encoder_cpr'), ge=0)
    if 'seed' in value:
        vals['seed'] = _integer(value['seed'], _join(key, 'seed'), ge=0)
    for name in ('tip_noise_std', 'command_timeout'):
        if name in value:
            vals[name] = _number(value[name], _join(key, name), ge=0.0)
    if 'torque_limit' in value:
        vals['torque_limit'] = _numbers(value['torque_limit'], _join(key, 'torque_limit'),
                                        2, ge=0.0)
    return SensorConfig(profile=profile, **vals)


# ----------------------------------------------------------------------------
# Events.

def _end_to_dict(end):
    """``math.inf`` becomes ``None`` (YAML ``null``)."""
    return None if math.isinf(end) else end


@dataclass(frozen=True)
class ActuatorFault:
    """
    A motor that stops delivering the commanded torque.

    Attributes
    ----------
    start, end : float
        Active for ``start <= t < end`` [s]; ``end`` is ``math.inf`` for
        "until the end".
    motor : int
        1 or 2.
    mode : str
        ``'efficiency'``: delivers ``efficiency * u``; ``'stuck'``: keeps the
        torque it delivered at ``start``; ``'zero'``: delivers nothing;
        ``'bias'``: delivers ``u + bias``.
    efficiency : float or None
        In [0, 1], mode ``'efficiency'`` only (else None).
    bias : float or None
        [N m], mode ``'bias'`` only (else None).

    """

    start: float
    end: float
    motor: int
    mode: str
    efficiency: typing.Optional[float] = None
    bias: typing.Optional[float] = None
    type: typing.ClassVar[str] = 'actuator_fault'  # noqa: A003 (the YAML key)

    def active(self, t):
        """Whether the fault acts at time ``t`` [s]."""
        return self.start <= t < self.end

    def delivered(self, torque, held=0.0):
        """
        Torque the faulty motor delivers while the fault is active.

        Parameters
        ----------
        torque : float
            Commanded torque of this motor [N m].
        held : float, optional
            Torque delivered just before ``start`` [N m], used by ``'stuck'``.

        Returns
        -------
        float
            Delivered torque [N m].

        """
        if self.mode == 'efficiency':
            return self.efficiency * torque
        if self.mode == 'stuck':
            return held
        if self.mode == 'zero':
            return 0.0
        return torque + self.bias

    def to_dict(self):
        """Plain dict of the event entry."""
        out = {'type': self.type, 'start': self.start, 'end': _end_to_dict(self.end),
               'motor': self.motor, 'mode': self.mode}
        if self.mode == 'efficiency':
            out['efficiency'] = self.efficiency
        if self.mode == 'bias':
            out['bias'] = self.bias
        return out


@dataclass(frozen=True)
class Collision:
    """
    A planar force pushing on a point of the arm.

    Attributes
    ----------
    start, end : float
        Active for ``start <= t < end`` [s]; ``end`` may be ``math.inf``.
    link : int
        1 (rigid link) or 2 (flexible forearm).
    position : float
        Fraction of the link length in [0, 1]; 1 on link 1 is the elbow O1,
        1 on link 2 the deformed tip O2e.
    force : tuple of 2 floats
        Force in the world frame [N].
    mapping : str
        ``'paper'``: F mapped to extra joint torques J_P(theta_c)^T F as in the
        paper; ``'full'``: generalized force J_P(q)^T F on all coordinates.

    """

    start: float
    end: float
    link: int
    position: float
    force: tuple
    mapping: str = 'paper'
    type: typing.ClassVar[str] = 'collision'  # noqa: A003 (the YAML key)

    def active(self, t):
        """Whether the force acts at time ``t`` [s]."""
        return self.start <= t < self.end

    def to_dict(self):
        """Plain dict of the event entry."""
        return {'type': self.type, 'start': self.start, 'end': _end_to_dict(self.end),
                'link': self.link, 'position': self.position,
                'force': _tuple2(self.force), 'mapping': self.mapping}


_EVENT_KEYS = {
    'actuator_fault': ('type', 'start', 'end', 'motor', 'mode', 'efficiency', 'bias'),
    'collision': ('type', 'start', 'end', 'preset', 'link', 'position', 'force', 'mapping'),
}


def _event(value, key, duration):
    """Validate one entry of ``events``."""
    _mapping(value, key)
    if 'type' not in value:
        raise _fail(_join(key, 'type'), 'missing required key')
    kind = _string(value['type'], _join(key, 'type'), tuple(_EVENT_KEYS), what='event type')
    _check_keys(value, key, _EVENT_KEYS[kind], required=('start',))
    start = _number(value['start'], _join(key, 'start'), ge=0.0)
    if not start < duration:
        raise _fail(_join(key, 'start'),
                    f'must be < duration = {excerpt(duration)}, got {excerpt(start)}')
    end = value.get('end')
    if end is None:
        end = math.inf
    else:
        end = _number(end, _join(key, 'end'))
        if not end > start:
            raise _fail(_join(key, 'end'),
                        f'must be > start = {excerpt(start)}, got {excerpt(end)}')
    if kind == 'actuator_fault':
        _check_keys(value, key, _EVENT_KEYS[kind], required=('motor', 'mode'))
        motor = _integer(value['motor'], _join(key, 'motor'), choices=(1, 2))
        mode = _string(value['mode'], _join(key, 'mode'), _FAULT_MODES, what='fault mode')
        extra = {}
        for name in ('efficiency', 'bias'):
            if mode == name and name not in value:
                raise _fail(_join(key, name), f'required for mode {excerpt(mode)}')
            if mode != name and name in value:
                raise _fail(_join(key, name), f'not allowed for mode {excerpt(mode)}')
        if mode == 'efficiency':
            extra['efficiency'] = _number(value['efficiency'], _join(key, 'efficiency'),
                                          ge=0.0, le=1.0)
        if mode == 'bias':
            extra['bias'] = _number(value['bias'], _join(key, 'bias'))
        return ActuatorFault(start=start, end=end, motor=motor, mode=mode, **extra)
    _check_keys(value, key, _EVENT_KEYS[kind], required=('force',))
    if 'preset' in value:
        preset = _string(value['preset'], _join(key, 'preset'), tuple(COLLISION_PRESETS),
                         what='collision preset')
        for name in ('link', 'position'):
            if name in value:
                raise _fail(_join(key, name), "not allowed together with 'preset'")
        link, position = COLLISION_PRESETS[preset]
    else:
        for name in ('link', 'position'):
            if name not in value:
                raise _fail(_join(key, name), "missing required key (or give 'preset')")
        link = _integer(value['link'], _join(key, 'link'), choices=(1, 2))
        position = _number(value['position'], _join(key, 'position'), ge=0.0, le=1.0)
    force = _numbers(value['force'], _join(key, 'force'), 2)
    mapping = _string(value.get('mapping', 'paper'), _join(key, 'mapping'), _MAPPINGS,
                      what='force mapping')
    return Collision(start=start, end=end, link=link, position=position, force=force,
                     mapping=mapping)


def _events(value, duration):
    """Validate the ``events`` list."""
    items = _sequence(value, 'events', 'events')
    events = tuple(_event(item, f'events[{i}]', duration) for i, item in enumerate(items))
    for i, ev in enumerate(events):
        for j in range(i):
            other = events[j]
            if isinstance(ev, ActuatorFault) and isinstance(other, ActuatorFault) \
                    and ev.motor == other.motor and ev.start < other.end \
                    and other.start < ev.end:
                raise _fail(f'events[{i}]', f'overlaps events[{j}], a fault of the same '
                                            f'motor {ev.motor}')
    return events


# ----------------------------------------------------------------------------
# The scenario.

def _frozen_array(values):
    """Read-only float copy."""
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Scenario:
    """
    A validated scenario; build it with :func:`load_scenario` or :func:`scenario_from_dict`.

    Attributes
    ----------
    name : str
        Short name.
    description : str
        Free text (what the paper reports for its experiments).
    duration : float
        Length of the run [s].
    dt : float
        Integration and sampling step [s]; ``duration`` is a multiple of it.
    x0 : numpy.ndarray, shape (8,)
        Plant initial state (theta1, theta2, delta1, delta2 and their rates)
        [rad, rad, -, -, rad/s, rad/s, 1/s, 1/s]; read-only.
    xhat0 : numpy.ndarray, shape (8,)
        Observer initial state, same layout; read-only.
    model_values : mapping
        Model section (keys of :data:`params.MODEL_KEYS`, floats): the shared
        file's values with the scenario's overrides; read-only.
    controller : ControllerConfig
    observer : ObserverConfig
    monitor : MonitorConfig
    sensors : SensorConfig
    events : tuple of ActuatorFault and Collision
        In the order of the file.
    source : str
        Where the scenario came from (file path or ``'<dict>'``); not compared.
    model : params.FlexarmParams
        Derived from ``model_values``; not an init argument.

    """

    name: str
    description: str
    duration: float
    dt: float
    x0: np.ndarray
    xhat0: np.ndarray
    model_values: typing.Mapping
    controller: ControllerConfig
    observer: ObserverConfig
    monitor: MonitorConfig
    sensors: SensorConfig = SensorConfig()
    events: tuple = ()
    source: str = '<dict>'
    plant_model_values: typing.Optional[typing.Mapping] = None
    model: typing.Any = field(init=False, repr=False)

    def __post_init__(self):
        """Freeze the arrays and the model mapping, derive :attr:`model`."""
        object.__setattr__(self, 'x0', _frozen_array(self.x0))
        object.__setattr__(self, 'xhat0', _frozen_array(self.xhat0))
        values = {k: float(v) for k, v in dict(self.model_values).items()}
        object.__setattr__(self, 'model_values', types.MappingProxyType(values))
        object.__setattr__(self, 'events', tuple(self.events))
        object.__setattr__(self, 'model', model_params(values))
        if self.plant_model_values is not None:
            plant = {k: float(v) for k, v in dict(self.plant_model_values).items()}
            object.__setattr__(self, 'plant_model_values', types.MappingProxyType(plant))

    @property
    def plant_model(self):
        """The plant's model: :attr:`plant_model_values` if set, else :attr:`model`."""
        if self.plant_model_values is None:
            return self.model
        return model_params(dict(self.plant_model_values))

    def __eq__(self, other):
        """Equal when every setting is equal (``source`` is ignored)."""
        if not isinstance(other, Scenario):
            return NotImplemented
        return (self.name == other.name and self.description == other.description
                and self.duration == other.duration and self.dt == other.dt
                and np.array_equal(self.x0, other.x0)
                and np.array_equal(self.xhat0, other.xhat0)
                and dict(self.model_values) == dict(other.model_values)
                and self.controller == other.controller and self.observer == other.observer
                and self.monitor == other.monitor and self.sensors == other.sensors
                and self.events == other.events
                and (None if self.plant_model_values is None else dict(self.plant_model_values))
                == (None if other.plant_model_values is None
                    else dict(other.plant_model_values)))

    __hash__ = None

    def __reduce__(self):
        """Pickle through the init fields (the model mapping is read-only, not picklable)."""
        args = tuple(dict(getattr(self, f.name))
                     if f.name in ('model_values', 'plant_model_values')
                     and getattr(self, f.name) is not None
                     else getattr(self, f.name)
                     for f in dataclasses.fields(self) if f.init)
        return (type(self), args)

    @property
    def n_steps(self):
        """Number of integration steps, ``duration / dt``."""
        return int(round(self.duration / self.dt))

    @property
    def actuator_faults(self):
        """The :class:`ActuatorFault` events."""
        return tuple(e for e in self.events if isinstance(e, ActuatorFault))

    @property
    def collisions(self):
        """The :class:`Collision` events."""
        return tuple(e for e in self.events if isinstance(e, Collision))

    def to_dict(self):
        """
        Plain, YAML-serializable dict of the fully resolved scenario.

        Returns
        -------
        dict
            Every setting spelled out (model, controller, observer and monitor
            included), so the dict does not depend on the shared parameter
            file; ``scenario_from_dict(s.to_dict()) == s``.

        """
        return {
            'name': self.name,
            'description': self.description,
            'duration': self.duration,
            'dt': self.dt,
            'initial_state': [float(v) for v in self.x0],
            'observer_initial_state': [float(v) for v in self.xhat0],
            'model': dict(self.model_values),
            'controller': self.controller.to_dict(),
            'observer': self.observer.to_dict(),
            'monitor': self.monitor.to_dict(),
            'sensors': self.sensors.to_dict(),
            'events': [e.to_dict() for e in self.events],
            **({} if self.plant_model_values is None
               else {'plant_model': dict(self.plant_model_values)}),
        }

    def with_overrides(self, overrides=None, **kwargs):
        """
        Copy with some settings replaced, validated like a file.

        Parameters
        ----------
        overrides : mapping, optional
            Dotted key paths to values, e.g. ``{'observer.eta': 0.01,
            'events[0].start': 11.0, 'initial_state[0]': 'pi/4'}``.
        **kwargs
            More of the same; ``__`` stands for ``.`` (``observer__eta=0.01``).

        Returns
        -------
        Scenario

        Raises
        ------
        ScenarioError
            On a malformed key path or an invalid resulting scenario.

        Notes
        -----
        Setting a ``type`` of the reference or of an event, an event ``mode``
        or a collision ``preset`` first drops the keys that depended on the
        old value, so that e.g. ``{'controller.reference.type': 'setpoint',
        'controller.reference.value': [0, 0]}`` works.

        """
        items = list(dict(overrides or {}).items())
        items += [(k.replace('__', '.'), v) for k, v in kwargs.items()]
        data = self.to_dict()
        # Discriminators first, so that their dependent keys can be given too.
        items.sort(key=lambda kv: _DISCRIMINATOR.search(str(kv[0])) is None)
        for key, value in items:
            _set_path(data, key, value)
        source = self.source if self.source.endswith('(with overrides)') \
            else f'{self.source} (with overrides)'
        return scenario_from_dict(data, source=source, defaults=self.to_dict())


_SEGMENT = re.compile(r'^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$')
_DISCRIMINATOR = re.compile(r'\.(type|mode|preset)$')
#: Keys dropped when the key on the left is overridden.
_DEPENDENT = {
    'type': None,   # everything but start/end (events) or everything (reference)
    'mode': ('efficiency', 'bias'),
    'preset': ('link', 'position'),
}


def _short_key(text, limit=80):
    """Shorten a key path for a message to at most ``limit`` characters (quoted if odd)."""
    if not text.isprintable():
        return excerpt(text, limit)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _split_path(dotted):
    """Split ``'events[1].force[0]'`` into ``['events', 1, 'force', 0]``."""
    if not isinstance(dotted, str) or not dotted:
        raise ScenarioError(f'{excerpt(dotted)}: expected a dotted key path', str(dotted))
    parts = []
    for segment in dotted.split('.'):
        match = _SEGMENT.match(segment.strip())
        if match is None:
            raise ScenarioError(f'{_short_key(dotted)}: malformed key path', dotted)
        parts.append(match.group(1))
        parts += [int(i) for i in re.findall(r'\[(\d+)\]', match.group(2))]
    return parts


def _set_path(data, dotted, value):
    """Set ``value`` at the key path ``dotted`` inside nested dicts and lists."""
    parts = _split_path(dotted)
    node = data
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = _format_path(parts[:depth + 1])
        if isinstance(part, int):
            if not isinstance(node, list):
                raise ScenarioError(f'{where}: cannot index a non-list', where)
            if part >= len(node):
                raise ScenarioError(f'{where}: index out of range (length {len(node)})', where)
        elif not isinstance(node, dict):
            raise ScenarioError(f'{where}: parent is not a mapping', where)
        if last:
            if not isinstance(part, int) and part in _DEPENDENT and isinstance(node, dict) \
                    and node.get(part) != value:
                dropped = _DEPENDENT[part]
                if dropped is None:
                    keep = ('start', 'end') if where.startswith('events') else ()
                    dropped = [k for k in node if k not in keep]
                for name in dropped:
                    node.pop(name, None)
            node[part] = value
            return
        if not isinstance(part, int) and part not in node:
            node[part] = {}
        node = node[part]


def _format_path(parts):
    """Inverse of :func:`_split_path`."""
    out = ''
    for part in parts:
        out = f'{out}[{part}]' if isinstance(part, int) else _join(out, part)
    return out


_TOP_KEYS = ('name', 'description', 'duration', 'dt', 'initial_state',
             'observer_initial_state', 'model', 'controller', 'observer', 'monitor',
             'sensors', 'events', 'plant_model')


def _model_values(data, defaults):
    """Model section: the shared values with the scenario's overrides."""
    given = _mapping(data.get('model', {}), 'model')
    for name in given:
        if name not in MODEL_KEYS:
            raise _fail(_join('model', _short_key(name, 40)),
                        f"unknown key (allowed: {', '.join(MODEL_KEYS)})")
    base = defaults.get('model') if isinstance(defaults, dict) else None
    base = base if isinstance(base, dict) else {}
    values = {k: v for k, v in base.items() if k in MODEL_KEYS}
    for name, val in given.items():
        values[name] = parse_number(val, _join('model', name))
    try:
        model_params(values)
    except ParameterError as exc:
        msg = str(exc)
        raise ScenarioError(msg, msg.split(':', 1)[0]) from None
    return {k: float(v) for k, v in values.items()}


def _plant_model_values(data, model_values):
    """
    Resolve the ``plant_model`` section: the plant's own model (model mismatch), or None.

    Each key of :data:`params.MODEL_KEYS` takes an absolute value or a change
    relative to the nominal model (the ``model`` section), written
    ``'+5 %'`` / ``'-3%'``; keys not given are the nominal ones. The
    observer and the controller keep the nominal model.
    """
    if 'plant_model' not in data or data['plant_model'] is None:
        return None
    given = _mapping(data['plant_model'], 'plant_model')
    values = dict(model_values)
    for name, val in given.items():
        key = _join('plant_model', _short_key(str(name), 40))
        if name not in MODEL_KEYS:
            raise _fail(key, f"unknown key (allowed: {', '.join(MODEL_KEYS)})")
        if isinstance(val, str) and val.strip().endswith('%'):
            text = val.strip()[:-1].strip()
            try:
                rel = float(text)
            except ValueError:
                raise _fail(key, f'expected a number or a relative change like "+5 %", got '
                                 f'{excerpt(val)}') from None
            if not (math.isfinite(rel) and rel > -100.0):
                raise _fail(key, f'relative change must be finite and > -100 %, got '
                                 f'{excerpt(val)}')
            values[name] = model_values[name] * (1.0 + rel / 100.0)
        else:
            values[name] = parse_number(val, key)
    try:
        model_params(values)
    except ParameterError as exc:
        text = str(exc)
        msg = 'plant_model.' + (text[len('model.'):] if text.startswith('model.') else text)
        raise ScenarioError(msg, msg.split(':', 1)[0]) from None
    return {k: float(v) for k, v in values.items()}


def _build(data, defaults):
    """Validate a scenario mapping (no source suffix on errors)."""
    if not isinstance(data, dict):
        raise ScenarioError(f'scenario: expected a mapping, got {type(data).__name__}',
                            'scenario')
    _check_keys(data, '', _TOP_KEYS, required=('name', 'duration', 'initial_state'))
    name = _string(data['name'], 'name')
    if not name.strip():
        raise _fail('name', 'must not be empty')
    description = _string(data.get('description', ''), 'description')
    duration = _number(data['duration'], 'duration', gt=0.0, le=MAX_DURATION)
    dt = _number(data.get('dt', DEFAULT_DT), 'dt', ge=DT_RANGE[0], le=DT_RANGE[1])
    ratio = duration / dt
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise _fail('duration', f'{excerpt(duration)} s is not an integer multiple of '
                                f'dt = {excerpt(dt)} s')
    x0 = _numbers(data['initial_state'], 'initial_state', 8)
    xhat0 = _numbers(data.get('observer_initial_state', [0.0] * 8),
                     'observer_initial_state', 8)
    model_values = _model_values(data, defaults)
    plant_model_values = _plant_model_values(data, model_values)

    ctrl = _section(data, 'controller', ('kp', 'kd', 'reference'),
                    _with_reference_default(defaults))
    controller = ControllerConfig(
        kp=_numbers(ctrl['kp'], 'controller.kp', 2, ge=0.0),
        kd=_numbers(ctrl['kd'], 'controller.kd', 2, ge=0.0),
        reference=_reference(ctrl['reference'], 'controller.reference'))

    obs = _section(data, 'observer', ('field', 'gamma', 'eta', 'sigma'), defaults)
    observer = ObserverConfig(
        field=_string(obs['field'], 'observer.field', _FIELDS, what='observer field'),
        gamma=_numbers(obs['gamma'], 'observer.gamma', 5, gt=0.0),
        eta=_number(obs['eta'], 'observer.eta', gt=0.0),
        sigma=_number(obs['sigma'], 'observer.sigma', gt=0.0))

    mon = _section(data, 'monitor', ('threshold', 'dwell'), defaults)
    monitor = MonitorConfig(
        threshold=_number(mon['threshold'], 'monitor.threshold', gt=0.0),
        dwell=_number(mon['dwell'], 'monitor.dwell', ge=0.0))

    sensors = _sensors(_mapping(data.get('sensors', {}), 'sensors'), 'sensors')
    events = _events(data.get('events', []), duration)
    return {'name': name, 'description': description, 'duration': duration, 'dt': dt,
            'x0': x0, 'xhat0': xhat0, 'model_values': model_values, 'controller': controller,
            'observer': observer, 'monitor': monitor, 'sensors': sensors, 'events': events,
            'plant_model_values': plant_model_values}


def _with_reference_default(defaults):
    """Shared defaults whose controller section has a reference (the paper's if absent)."""
    out = dict(defaults) if isinstance(defaults, dict) else {}
    ctrl = out.get('controller')
    ctrl = dict(ctrl) if isinstance(ctrl, dict) else {}
    if 'reference' not in ctrl:
        ref = dict(PAPER_REFERENCE)
        ctrl['reference'] = {k: list(v) if isinstance(v, tuple) else v for k, v in ref.items()}
    out['controller'] = ctrl
    return out


def scenario_from_dict(data, source='<dict>', defaults=None):
    """
    Validate a scenario mapping.

    Parameters
    ----------
    data : dict
        The scenario, with the schema of the files in ``config/scenarios/``.
    source : str, optional
        Where ``data`` came from; appended to error messages as ``(in ...)``.
    defaults : dict, optional
        Parameter sections (``model``, ``controller``, ``observer``,
        ``monitor``) used for what the scenario does not set; defaults to
        :func:`params.load_config`.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        On any invalid key or value; the message starts with its key path.

    """
    if defaults is None:
        defaults = load_config()
    try:
        fields = _build(data, defaults)
    except ScenarioError as exc:
        raise ScenarioError(f'{exc} (in {source})', exc.key, source) from None
    return Scenario(source=source, **fields)


def _load_yaml(stream, source=None):
    """
    Parse one YAML document with :func:`yamlsafe.safe_load`.

    Returns ``None`` for an empty document; raises
    :class:`~flexarm_ros.core.yamlsafe.YamlLoadError` (a ``yaml.YAMLError``)
    on bad YAML, an alias, deep nesting, a text too long or a duplicate key.
    """
    return safe_load(stream, source=source)


def _resolve(path_or_name):
    """File path of a scenario given as a path or as a bare name."""
    text = os.fspath(path_or_name)
    if os.path.isfile(text):
        return text, False
    if text and os.path.isdir(text):
        raise ScenarioError(f'{text}: is a directory, not a scenario file', text, text)
    if os.sep in text or '/' in text or not text:
        return text, False
    name = text if text.endswith(('.yaml', '.yml')) else f'{text}.yaml'
    return os.path.join(SCENARIO_DIR, name), True


def load_scenario(path_or_name, defaults=None):
    """
    Read and validate a scenario file.

    Parameters
    ----------
    path_or_name : str or os.PathLike
        A YAML file, or the bare name of a file in :data:`SCENARIO_DIR`
        (``'nominal'`` or ``'nominal.yaml'``, see :func:`list_scenarios`); an
        existing file of that name in the working directory takes precedence.
    defaults : dict, optional
        Shared parameter sections, as for :func:`scenario_from_dict`.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        If the file is missing, unreadable, empty, not YAML, has duplicate
        keys, is not a mapping or fails validation.

    """
    path, by_name = _resolve(path_or_name)
    try:
        with open(path, 'r', encoding='utf-8') as stream:
            data = _load_yaml(stream, source=path)
    except FileNotFoundError:
        hint = f" (known scenarios: {', '.join(list_scenarios()) or 'none'})" \
            if by_name else ''
        raise ScenarioError(f'{path}: scenario file not found{hint}', path, path) from None
    except OSError as exc:
        raise ScenarioError(f'{path}: cannot read scenario file: {exc}', path, path) from None
    except YamlLoadError as exc:
        if exc.key is not None:  # a duplicate key: its path first
            raise ScenarioError(f'{exc} (in {path})', exc.key, path) from None
        raise ScenarioError(str(exc), path, path) from None
    except yaml.YAMLError as exc:
        raise ScenarioError(f'{path}: not valid YAML: {exc}', path, path) from None
    if data is None:
        raise ScenarioError(f'{path}: scenario file is empty', path, path)
    if not isinstance(data, dict):
        raise ScenarioError(f'{path}: expected a mapping at the top level, got '
                            f'{type(data).__name__}', path, path)
    return scenario_from_dict(data, source=path, defaults=defaults)


def list_scenarios(directory=None):
    """
    Names of the scenario files in a directory.

    Parameters
    ----------
    directory : str, optional
        Defaults to :data:`SCENARIO_DIR`.

    Returns
    -------
    list of str
        Sorted file names without the ``.yaml`` suffix, usable with
        :func:`load_scenario`.

    """
    directory = SCENARIO_DIR if directory is None else directory
    try:
        names = os.listdir(directory)
    except OSError:
        return []
    return sorted(n[:-5] for n in names
                  if n.endswith('.yaml') and os.path.isfile(os.path.join(directory, n)))


def apply_overrides(scenario, items):
    """
    Apply command-line ``key=value`` overrides.

    Parameters
    ----------
    scenario : Scenario
        The scenario to start from; it is not modified.
    items : iterable of str
        ``'observer.eta=0.01'``, ``'controller.kp=[2, 1]'``,
        ``'events[0].end=null'``...; the value is parsed as YAML (scalar or
        list) and the result validated like a file. Later items win.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        On an item without ``=``, an unparsable value or an invalid result.

    """
    if isinstance(items, str):
        items = [items]
    overrides = {}
    for item in items:
        if not isinstance(item, str) or '=' not in item:
            raise ScenarioError(f'{excerpt(item)}: expected key=value', str(item))
        key, text = item.split('=', 1)
        key = key.strip()
        if not key:
            raise ScenarioError(f'{excerpt(item)}: expected key=value', item)
        try:
            value = _load_yaml(text, source='the value')
        except yaml.YAMLError as exc:
            detail = ' '.join(str(exc).split())
            raise ScenarioError(f'{_short_key(key)}: cannot parse value {excerpt(text)}: '
                                f'{detail}', key) from None
        overrides[key] = value
    return scenario.with_overrides(overrides)
