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

The rules (types, ranges, lengths, choices) are those of
:mod:`flexarm_ros.schema`; the settings sections are in
:mod:`.scenario_sections`, the events in :mod:`.scenario_events` and the key
path checks in :mod:`.keypath`. No ROS.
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

from flexarm_ros.core import keypath as kp
from flexarm_ros.core.expr import parse_number, ScenarioError
from flexarm_ros.core.params import (
    CONFIG_DIR, load_config, MODEL_KEYS, model_params, ParameterError)
from flexarm_ros.core.scenario_events import ActuatorFault, Collision, events as _events
from flexarm_ros.core.scenario_sections import (
    controller_config, ControllerConfig, monitor_config, MonitorConfig, observer_config,
    ObserverConfig, sensor_config, SensorConfig, SetpointReference, SinusoidReference,
    WaypointsReference)
from flexarm_ros.core.yamlsafe import excerpt, safe_load, YamlLoadError
from flexarm_ros.schema import (
    COLLISION_PRESETS, DEFAULT_DT, DT_RANGE, MAX_DURATION, PAPER_REFERENCE, SENSOR_PROFILES,
    setting)

__all__ = [
    'ActuatorFault',
    'Collision',
    'COLLISION_PRESETS',
    'ControllerConfig',
    'DEFAULT_DT',
    'DT_RANGE',
    'MAX_DURATION',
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
            kp.set_path(data, key, value)
        source = self.source if self.source.endswith('(with overrides)') \
            else f'{self.source} (with overrides)'
        return scenario_from_dict(data, source=source, defaults=self.to_dict())


_DISCRIMINATOR = re.compile(r'\.(type|mode|preset)$')


_TOP_KEYS = ('name', 'description', 'duration', 'dt', 'initial_state',
             'observer_initial_state', 'model', 'controller', 'observer', 'monitor',
             'sensors', 'events', 'plant_model')


def _model_values(data, defaults):
    """Model section: the shared values with the scenario's overrides."""
    given = kp.mapping(data.get('model', {}), 'model')
    for name in given:
        if name not in MODEL_KEYS:
            raise kp.fail(kp.join('model', kp.short_key(name, 40)),
                          f"unknown key (allowed: {', '.join(MODEL_KEYS)})")
    base = defaults.get('model') if isinstance(defaults, dict) else None
    base = base if isinstance(base, dict) else {}
    values = {k: v for k, v in base.items() if k in MODEL_KEYS}
    for name, val in given.items():
        values[name] = parse_number(val, kp.join('model', name))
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
    given = kp.mapping(data['plant_model'], 'plant_model')
    values = dict(model_values)
    for name, val in given.items():
        key = kp.join('plant_model', kp.short_key(str(name), 40))
        if name not in MODEL_KEYS:
            raise kp.fail(key, f"unknown key (allowed: {', '.join(MODEL_KEYS)})")
        if isinstance(val, str) and val.strip().endswith('%'):
            text = val.strip()[:-1].strip()
            try:
                rel = float(text)
            except ValueError:
                raise kp.fail(key, f'expected a number or a relative change like "+5 %", '
                                   f'got {excerpt(val)}') from None
            if not (math.isfinite(rel) and rel > -100.0):
                raise kp.fail(key, f'relative change must be finite and > -100 %, '
                                   f'got {excerpt(val)}')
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
    kp.check_keys(data, '', _TOP_KEYS, required=('name', 'duration', 'initial_state'))
    name = kp.string(data['name'], 'name')
    if not name.strip():
        raise kp.fail('name', 'must not be empty')
    description = kp.string(data.get('description', ''), 'description')
    duration = kp.number(data['duration'], 'duration', gt=0.0, le=MAX_DURATION)
    dt = kp.setting_value(setting('dt'), data.get('dt', DEFAULT_DT), 'dt')
    ratio = duration / dt
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise kp.fail('duration', f'{excerpt(duration)} s is not an integer multiple of '
                                  f'dt = {excerpt(dt)} s')
    x0 = kp.setting_value(setting('initial_state'), data['initial_state'], 'initial_state')
    estimate = setting('initial_estimate')
    xhat0 = kp.setting_value(estimate, data.get('observer_initial_state', estimate.default),
                             'observer_initial_state')
    model_values = _model_values(data, defaults)
    plant_model_values = _plant_model_values(data, model_values)

    controller = controller_config(data, defaults)
    observer = observer_config(data, defaults)
    monitor = monitor_config(data, defaults)
    sensors = sensor_config(kp.mapping(data.get('sensors', {}), 'sensors'), 'sensors')
    events = _events(data.get('events', []), duration)
    return {'name': name, 'description': description, 'duration': duration, 'dt': dt,
            'x0': x0, 'xhat0': xhat0, 'model_values': model_values, 'controller': controller,
            'observer': observer, 'monitor': monitor, 'sensors': sensors, 'events': events,
            'plant_model_values': plant_model_values}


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
            raise ScenarioError(f'{kp.short_key(key)}: cannot parse value {excerpt(text)}: '
                                f'{detail}', key) from None
        overrides[key] = value
    return scenario.with_overrides(overrides)
