"""
The settings sections of a scenario: controller and reference, observer, monitor, sensors.

Frozen dataclasses of the validated values, and the checks that build them
from a scenario mapping with the rules of :mod:`flexarm_ros.schema` (ranges,
lengths and choices of ``controller.*``, ``reference.*``, ``observer.*``,
``monitor.*`` and ``sensors.*``).
"""

import dataclasses
from dataclasses import dataclass
import math
import typing

from flexarm_ros.core import keypath as kp
from flexarm_ros.core.yamlsafe import excerpt
from flexarm_ros.schema import PAPER_REFERENCE, SENSOR_PROFILES, SETTINGS

__all__ = [
    'ControllerConfig',
    'MonitorConfig',
    'ObserverConfig',
    'SensorConfig',
    'SetpointReference',
    'SinusoidReference',
    'WaypointsReference',
    'controller_config',
    'monitor_config',
    'observer_config',
    'sensor_config',
]


def _settings(prefix):
    """Return the settings named ``prefix.*``, keyed by their name in the section."""
    return {s.name[len(prefix) + 1:]: s for s in SETTINGS if s.name.startswith(prefix + '.')}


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

    def to_dict(self):
        """Plain dict of the ``controller.reference`` section."""
        return {'type': self.type, 'times': [float(t) for t in self.times],
                'positions': [_tuple2(p) for p in self.positions]}


_REFERENCE = _settings('reference')
#: Keys of a ``controller.reference`` section by reference type.
_REFERENCE_KEYS = {kind: ('type',) + tuple(k for k, s in _REFERENCE.items() if s.variant == kind)
                   for kind in _REFERENCE['type'].choices}


def _reference(value, key):
    """Validate a ``controller.reference`` section."""
    kp.mapping(value, key)
    kind = kp.setting_value(_REFERENCE['type'], value.get('type', PAPER_REFERENCE['type']),
                            kp.join(key, 'type'))
    kp.check_keys(value, key, _REFERENCE_KEYS[kind])
    required = () if kind == 'sinusoid' else _REFERENCE_KEYS[kind][1:]
    kp.check_keys(value, key, _REFERENCE_KEYS[kind], required=required)
    if kind == 'sinusoid':
        return SinusoidReference(**{
            name: kp.setting_value(_REFERENCE[name], value.get(name, PAPER_REFERENCE[name]),
                                   kp.join(key, name))
            for name in _REFERENCE_KEYS[kind][1:]})
    if kind == 'setpoint':
        return SetpointReference(kp.setting_value(_REFERENCE['value'], value['value'],
                                                  kp.join(key, 'value')))
    tkey, pkey = kp.join(key, 'times'), kp.join(key, 'positions')
    times = kp.sequence(value['times'], tkey, 'times')
    least = _REFERENCE['times'].min_length
    if len(times) < least:
        raise kp.fail(tkey, f'expected at least {least} times, got {len(times)}')
    times = tuple(kp.number(t, f'{tkey}[{i}]', **_REFERENCE['times'].bounds())
                  for i, t in enumerate(times))
    for i in range(1, len(times)):
        if not times[i] > times[i - 1]:
            raise kp.fail(f'{tkey}[{i}]', f'times must be strictly increasing, got '
                          f'{excerpt(times[i])} after {excerpt(times[i - 1])}')
    positions = kp.sequence(value['positions'], pkey, 'positions')
    if len(positions) != len(times):
        raise kp.fail(pkey, f'expected {len(times)} positions (one per time), '
                            f'got {len(positions)}')
    positions = tuple(kp.numbers(p, f'{pkey}[{i}]', 2) for i, p in enumerate(positions))
    return WaypointsReference(times, positions)


# ----------------------------------------------------------------------------
# Settings sections.

def _to_dict(self):
    """Return the section as a plain dict (pairs and gain vectors as lists of floats)."""
    out = {}
    for item in dataclasses.fields(self):
        value = getattr(self, item.name)
        if hasattr(value, 'to_dict'):
            value = value.to_dict()
        elif isinstance(value, tuple):
            value = [float(v) for v in value]
        out[item.name] = value
    return out


def _section_class(name, prefix, doc, extra=(), namespace=None, defaults=None):
    """
    Build the frozen dataclass of a settings section: one field per ``prefix.*`` setting.

    The fields, their order and their documentation come from the schema; a
    setting added there is a field here.
    """
    items = _settings(prefix)
    fields = []
    for key in items:
        fields.append((key, typing.Any) if defaults is None
                      else (key, typing.Any, dataclasses.field(default=defaults[key])))
    lines = [f'{key} : {item.kind}\n    {item.full_description}.' for key, item in items.items()]
    lines += [f'{key} : object\n    {text}' for key, text in
              (pair[::2] for pair in extra)]
    cls = dataclasses.make_dataclass(
        name, fields + [pair[:2] for pair in extra], frozen=True,
        namespace={'to_dict': _to_dict, **(namespace or {})})
    cls.__module__ = __name__
    cls.__doc__ = f'{doc}\n\nAttributes\n----------\n' + '\n'.join(lines)
    return cls


#: PD controller of eq. (17), (21): ``kp``, ``kd`` and the ``reference``.
ControllerConfig = _section_class(
    'ControllerConfig', 'controller', 'PD controller of eq. (17), (21).',
    extra=[('reference', typing.Any, 'SinusoidReference, SetpointReference or '
            'WaypointsReference: desired clamped-angle trajectory.')])
#: Observer of eq. (15), (18), (19), (22), Algorithm 1: ``field``, ``gamma``, ``eta``, ``sigma``.
ObserverConfig = _section_class(
    'ObserverConfig', 'observer', 'Observer of eq. (15), (18), (19), (22) and Algorithm 1.')
#: Monitor of eq. (23): ``threshold`` and ``dwell``.
MonitorConfig = _section_class('MonitorConfig', 'monitor', 'Monitor of eq. (23).')


def _encoder_resolution(self):
    """Return the encoder quantization step [rad]; 0.0 when the encoders are exact."""
    return 2.0 * math.pi / self.encoder_cpr if self.encoder_cpr else 0.0


def _sensors_to_dict(self):
    """Return the ``sensors`` section as a plain dict: the profile and what differs from it."""
    out = {'profile': self.profile}
    for name, default in SENSOR_PROFILES[self.profile].items():
        value = getattr(self, name)
        if value != default:
            out[name] = list(value) if isinstance(value, tuple) else value
    return out


#: Sensor and actuator non-idealities, resolved from a profile (``'ideal'`` by default).
SensorConfig = _section_class(
    'SensorConfig', 'sensors', 'Sensor and actuator non-idealities, resolved from a profile.',
    namespace={'encoder_resolution': property(_encoder_resolution),
               'to_dict': _sensors_to_dict},
    defaults={'profile': 'ideal', **SENSOR_PROFILES['ideal']})


_SENSORS = _settings('sensors')


def sensor_config(value, key='sensors'):
    """Validate the ``sensors`` section: a profile and the values that differ from it."""
    kp.check_keys(value, key, tuple(_SENSORS))
    profile = kp.setting_value(_SENSORS['profile'], value.get('profile', 'ideal'),
                               kp.join(key, 'profile'))
    vals = dict(SENSOR_PROFILES[profile])
    for name, item in _SENSORS.items():
        if name != 'profile' and name in value:
            vals[name] = kp.setting_value(item, value[name], kp.join(key, name))
    return SensorConfig(profile=profile, **vals)


def _with_declared(defaults, key, items):
    """Return shared defaults whose section ``key`` falls back to the declared defaults."""
    defaults = dict(defaults) if isinstance(defaults, dict) else {}
    section = {name: item.default for name, item in items.items() if item.default is not None}
    if isinstance(defaults.get(key), dict):
        section.update(defaults[key])
    defaults[key] = section
    return defaults


def _values(data, key, defaults):
    """Return the checked settings of section ``key``, the scenario's over the shared file's."""
    items = _settings(key)
    merged = kp.section(data, key, tuple(items), _with_declared(defaults, key, items))
    return {name: kp.setting_value(item, merged[name], kp.join(key, name))
            for name, item in items.items()}


def controller_config(data, defaults):
    """Validate the ``controller`` section (gains, and the reference: the paper's if absent)."""
    items = _settings('controller')
    ctrl = kp.section(data, 'controller', tuple(items) + ('reference',),
                      _with_declared(_with_reference_default(defaults), 'controller', items))
    gains = {name: kp.setting_value(item, ctrl[name], f'controller.{name}')
             for name, item in items.items()}
    return ControllerConfig(reference=_reference(ctrl['reference'], 'controller.reference'),
                            **gains)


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


def observer_config(data, defaults):
    """Validate the ``observer`` section over the shared defaults."""
    return ObserverConfig(**_values(data, 'observer', defaults))


def monitor_config(data, defaults):
    """Validate the ``monitor`` section over the shared defaults."""
    return MonitorConfig(**_values(data, 'monitor', defaults))
