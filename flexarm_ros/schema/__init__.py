"""
The configuration schema: every setting of the suite declared once, and what is derived from it.

:data:`SETTINGS` (in :mod:`flexarm_ros.schema.settings`) holds each setting of
the model, the run (``dt``, integrator, clock), the sensors, the controller
and its reference, the observer, the monitor and the injector's events, with
its type, unit, range, default and description
(:class:`~flexarm_ros.schema.setting.Setting`). From it come:

- the scenario loader's rules (:mod:`flexarm_ros.core.scenario` reads the
  ranges, lengths and choices of the settings a scenario file holds);
- the nodes' parameters, descriptors and checks (:func:`node_settings`, turned
  into ``ParamSpec`` by :mod:`flexarm_ros.nodes.params`);
- the parameter files ``flexarm-run`` writes (:func:`scenario_parameters`);
- the README's parameter tables (:func:`flexarm_ros.schema.markdown.tables`,
  ``python -m flexarm_ros.schema --markdown``).

ROS-free: it imports the core's name tables and nothing of rclpy.
"""

from flexarm_ros.core.params import load_config
from flexarm_ros.schema.setting import KINDS, Setting
from flexarm_ros.schema.settings import (
    BIG, CLOCK_MODES, COLLISION_PRESETS, DEFAULT_DT, DT_RANGE, EVENT_TYPES, FAULT_MODES,
    MAPPINGS, MAX_BIAS, MAX_DURATION, MAX_FORCE, NODE_NAMES, PAPER_REFERENCE, REPUBLISH_AFTER,
    SENSOR_PROFILES, SETTINGS)

__all__ = [
    'BIG',
    'CLOCK_MODES',
    'COLLISION_PRESETS',
    'DEFAULT_DT',
    'DT_RANGE',
    'EVENT_TYPES',
    'FAULT_MODES',
    'KINDS',
    'MAPPINGS',
    'MAX_BIAS',
    'MAX_DURATION',
    'MAX_FORCE',
    'NODE_NAMES',
    'PAPER_REFERENCE',
    'REPUBLISH_AFTER',
    'SENSOR_PROFILES',
    'SETTINGS',
    'Setting',
    'node_settings',
    'param_value',
    'scenario_parameters',
    'setting',
]


def _index(settings):
    """``{name: [Setting]}``: a name may be declared again for other nodes only."""
    out = {}
    for item in settings:
        for other in out.get(item.name, ()):
            if not item.nodes or not other.nodes or set(item.nodes) & set(other.nodes):
                raise RuntimeError(f'flexarm_ros.schema: {item.name} is declared twice for '
                                   f'the same node')  # pragma: no cover - a declaration error
        out.setdefault(item.name, []).append(item)
    return out


_BY_NAME = _index(SETTINGS)


def setting(name, node=None):
    """
    Return the :class:`Setting` called ``name`` (of ``node``).

    Names are scoped by node: the recorder's ``scenario`` (YAML text) is not
    the injector's (a file or name). ``node`` may be left out for a name that
    is declared once.

    Raises
    ------
    KeyError
        For a name that is not declared (for ``node``), or one declared for
        several nodes when ``node`` is not given.

    """
    items = _BY_NAME[name]
    if node is not None:
        items = [item for item in items if node in item.nodes]
        if not items:
            raise KeyError(f'{name} (a parameter of {node})')
    if len(items) > 1:
        nodes = ', '.join(item.nodes[0] for item in items)
        raise KeyError(f'{name}: declared for {nodes}; name the node')
    return items[0]


def _lookup(data, dotted):
    """Value at ``'a.b.c'`` in nested mappings (``KeyError`` when absent)."""
    for part in dotted.split('.'):
        if not isinstance(data, dict):
            raise KeyError(dotted)
        data = data[part]
    return data


def _flat(value):
    """Flatten nested sequences (waypoint position pairs) into a list of floats."""
    out = []
    for item in value:
        if isinstance(item, (list, tuple)):
            out.extend(float(v) for v in item)
        else:
            out.append(float(item))
    return out


def param_value(item, value):
    """
    Return ``value`` as the plain Python value of the parameter ``item``.

    Parameters
    ----------
    item : Setting
        The setting whose kind decides the conversion.
    value : object
        A number, a string, or a sequence (nested pairs are flattened).

    Returns
    -------
    bool, int, float, str or list of float

    """
    if item.kind == 'double_array':
        return _flat(value)
    if item.kind == 'integer':
        return int(value)
    if item.kind == 'double':
        return float(value)
    return value


def node_settings(node, config=None, profile='ideal'):
    """
    Return the settings a node declares, their defaults resolved.

    Parameters
    ----------
    node : str
        ``'plant'``, ``'observer'``, ``'controller'``, ``'monitor'``, ``'markers'``,
        ``'injector'`` or ``'recorder'``.
    config : dict, optional
        A :func:`~flexarm_ros.core.params.load_config` mapping for the shared
        defaults; default the package's ``flexarm.yaml``.
    profile : str
        Sensor profile whose values are the defaults of ``sensors.*``.

    Returns
    -------
    list of Setting
        In the order of :data:`SETTINGS`.

    """
    config = load_config() if config is None else config
    out = []
    for item in SETTINGS:
        if node not in item.nodes:
            continue
        default = item.default
        if item.shared is not None:
            try:
                default = _lookup(config, item.shared)
            except KeyError:
                if default is None:
                    raise
        elif item.name.startswith('sensors.') and item.name != 'sensors.profile':
            default = SENSOR_PROFILES[profile][item.name.split('.', 1)[1]]
        if default is not item.default:
            item = item.with_default(
                _flat(default) if item.kind == 'double_array' else default)
        out.append(item)
    return out


def _scenario_value(item, scenario, run):
    """Value of ``item`` in ``scenario`` (None when it does not apply)."""
    if callable(item.scenario):
        return item.scenario(scenario, run)
    if item.variant is not None and scenario.controller.reference.type != item.variant:
        return None
    value = scenario
    for part in item.scenario.split('.'):
        value = value[part] if hasattr(value, 'keys') else getattr(value, part)
    return value


def scenario_parameters(scenario, clock_mode='lockstep', integrator='rk4'):
    """
    Per-node parameters that run a scenario on the node graph.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
        The run to reproduce.
    clock_mode : {'lockstep', 'realtime'}
        The plant's stepping mode.
    integrator : {'rk4', 'euler'}
        The plant's integrator (the offline simulator defaults to ``'rk4'``).

    Returns
    -------
    dict
        ``{node_name: {parameter: value}}`` for the nodes of :data:`NODE_NAMES`:
        every setting with a ``scenario`` source, plain Python values. With a
        ``plant_model`` (model mismatch) the plant's ``model.*`` are the
        plant's model; the observer and the controller keep the nominal one.

    """
    run = {'clock_mode': clock_mode, 'integrator': integrator}
    out = {node: {} for node in NODE_NAMES}
    for item in SETTINGS:
        if item.scenario is None:
            continue
        value = _scenario_value(item, scenario, run)
        if value is None:
            continue
        for node in item.nodes:
            if node in out:
                out[node][item.name] = param_value(item, value)
    plant_model = getattr(scenario, 'plant_model_values', None)
    if plant_model is not None:  # model mismatch: the plant alone gets its own model
        for key, value in plant_model.items():
            out['plant'][f'model.{key}'] = float(value)
    return out
