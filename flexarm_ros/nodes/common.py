"""
What the nodes of the suite share: parameters, the base node and the executables' main loop.

Topics, QoS, stamps, byte layouts and statuses are the graph contract's
(:mod:`flexarm_ros.contract`, re-exported here for the nodes). Parameters are
declared from :class:`ParamSpec` lists whose defaults come from the core
(``flexarm_ros.core.params.load_config()``), so that the shared file
``config/flexarm.yaml`` loads into any node with ``--params-file``.
:func:`scenario_parameters` and :func:`write_params_file` turn a core
:class:`~flexarm_ros.core.scenario.Scenario` into such a file, one entry per
node.
"""

import inspect
import json
import math
import os
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult)
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import (
    ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor)
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args
import yaml

from flexarm_ros.contract.dds import DDS_PROFILE_ENV, DDS_PROFILE_XML, use_dds_profile
from flexarm_ros.contract.diagnostics import diagnostic_array
from flexarm_ros.contract.messages import joint_state, joint_values, JointStateMessage
from flexarm_ros.contract.stamps import (
    index_from_ns, ns_from_stamp, stamp_from_ns, stamp_ns, time_from_ns, time_from_stamp)
from flexarm_ros.contract.topics import (
    CLOCK_QOS, COMMAND_PUB_QOS, COMMAND_QOS, DEEP_SENSOR_QOS, DIAGNOSTICS_QOS, EVENTS_QOS,
    JOINTS, NAMESPACE, ros_namespace, SENSOR_QOS, STATE_NAMES, TIP_NAME, Topics)
from flexarm_ros.core.observer import FIELDS
from flexarm_ros.core.params import load_config, MODEL_KEYS, model_params
from flexarm_ros.core.scenario import (
    DEFAULT_DT, DT_RANGE, MAX_DURATION, PAPER_REFERENCE, scenario_from_dict)
from flexarm_ros.core.simulator import Simulation
from flexarm_ros.core.yamlsafe import safe_load
from flexarm_ros.nodes import signals

__all__ = [
    'CLOCK_QOS',
    'COMMAND_PUB_QOS',
    'COMMAND_QOS',
    'DDS_PROFILE_ENV',
    'DDS_PROFILE_XML',
    'DEEP_SENSOR_QOS',
    'DEFAULT_NODE_EXECUTOR',
    'DIAGNOSTICS_QOS',
    'EVENTS_QOS',
    'EXECUTOR_ENV',
    'FlexarmNode',
    'JOINTS',
    'JointStateMessage',
    'NAMESPACE',
    'NODE_EXECUTORS',
    'NODE_NAMES',
    'ParamSpec',
    'SENSOR_QOS',
    'STATE_NAMES',
    'TIP_NAME',
    'Topics',
    'check_model',
    'controller_gain_specs',
    'dt_spec',
    'index_from_ns',
    'joint_state',
    'joint_values',
    'make_node_executor',
    'model_specs',
    'model_values',
    'monitor_specs',
    'node_executor_name',
    'ns_from_stamp',
    'observer_specs',
    'parse_events',
    'reference_defaults',
    'reference_parameters',
    'ros_namespace',
    'run',
    'scenario_parameters',
    'spin_until_shutdown',
    'stamp_from_ns',
    'stamp_ns',
    'steady_clock',
    'time_from_ns',
    'time_from_stamp',
    'use_dds_profile',
    'write_params_file',
]

# Every process that imports the node layer (nodes, orchestrator, tests) gets the
# suite's Fast DDS profile before it creates its first participant.
use_dds_profile()

#: Node names, also the keys of :func:`scenario_parameters`.
NODE_NAMES = ('plant', 'observer', 'controller', 'monitor')


def steady_clock():
    """Return a wall (steady) clock for timers that must not follow simulated time."""
    return Clock(clock_type=ClockType.STEADY_TIME)


# ----------------------------------------------------------------------------
# Parameters.

_KINDS = {
    'bool': ParameterType.PARAMETER_BOOL,
    'integer': ParameterType.PARAMETER_INTEGER,
    'double': ParameterType.PARAMETER_DOUBLE,
    'string': ParameterType.PARAMETER_STRING,
    'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
}


def _fmt(value):
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


class ParamSpec:
    """
    One node parameter: its default, its descriptor and the check of its values.

    Parameters
    ----------
    name : str
    default : bool, int, float, str or sequence of float
        Also fixes the type (a sequence is a double array).
    description : str
    lo, hi : float, optional
        Range of a number (inclusive; also the descriptor's range when both
        are given); for a double array, the bound of every element.
    strict : bool
        The lower bound is exclusive (``> lo``).
    length : int, optional
        Exact length of a double array.
    min_length : int, optional
        Least length of a double array.
    pairs : bool
        A double array holding pairs (even length).
    choices : sequence of str, optional
        Allowed values of a string.
    read_only : bool

    """

    def __init__(self, name, default, description, lo=None, hi=None, strict=False,
                 length=None, min_length=None, pairs=False, choices=None, read_only=False):
        if isinstance(default, bool):
            kind = 'bool'
        elif isinstance(default, (int, np.integer)):
            kind = 'integer'
            default = int(default)
        elif isinstance(default, (float, np.floating)):
            kind = 'double'
            default = float(default)
        elif isinstance(default, str):
            kind = 'string'
        else:
            kind = 'double_array'
            default = [float(v) for v in default]
        self.name = name
        self.kind = kind
        self.default = default
        self.description = description
        self.lo = lo
        self.hi = hi
        self.strict = strict
        self.length = length
        self.min_length = min_length
        self.pairs = pairs
        self.choices = tuple(choices) if choices is not None else None
        self.read_only = read_only
        self.check(default)

    @property
    def constraints(self):
        """Human-readable constraints, the descriptor's ``additional_constraints``."""
        parts = []
        if self.kind == 'double_array':
            if self.length is not None:
                parts.append(f'exactly {self.length} finite values')
            else:
                least = self.min_length or 0
                parts.append(f'at least {least} finite values' if least else 'finite values')
            if self.pairs:
                parts.append('pairs (even length)')
        elif self.kind == 'double':
            parts.append('finite')
        if self.choices is not None:
            parts.append('one of: ' + ', '.join(self.choices))
        if self.lo is not None:
            parts.append(('> ' if self.strict else '>= ') + _fmt(self.lo))
        if self.hi is not None:
            parts.append('<= ' + _fmt(self.hi))
        return ', '.join(parts)

    def descriptor(self):
        """Return the ``rcl_interfaces/ParameterDescriptor`` of the parameter."""
        desc = ParameterDescriptor(
            name=self.name, type=_KINDS[self.kind], description=self.description,
            additional_constraints=self.constraints, read_only=self.read_only)
        if self.lo is not None and self.hi is not None:
            if self.kind == 'double':
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(self.lo), to_value=float(self.hi), step=0.0)]
            elif self.kind == 'integer':
                desc.integer_range = [IntegerRange(
                    from_value=int(self.lo), to_value=int(self.hi), step=0)]
        return desc

    def _bounds(self, value, where):
        if self.lo is not None:
            if self.strict and not value > self.lo:
                raise ValueError(f'{where}: must be > {_fmt(self.lo)}, got {value!r}')
            if not value >= self.lo:
                raise ValueError(f'{where}: must be >= {_fmt(self.lo)}, got {value!r}')
        if self.hi is not None and not value <= self.hi:
            raise ValueError(f'{where}: must be <= {_fmt(self.hi)}, got {value!r}')

    def check(self, value):
        """
        Validate a value of the parameter.

        Parameters
        ----------
        value : object
            As rclpy gives it (a double array may be a list or an ``array.array``).

        Returns
        -------
        bool, int, float, str or tuple of float
            The normalized value.

        Raises
        ------
        ValueError
            With a message naming the parameter and the reason.

        """
        name = self.name
        if self.kind == 'bool':
            if not isinstance(value, bool):
                raise ValueError(f'{name}: expected a bool, got {value!r}')
            return value
        if self.kind == 'string':
            if not isinstance(value, str):
                raise ValueError(f'{name}: expected a string, got {value!r}')
            if self.choices is not None and value not in self.choices:
                raise ValueError(f"{name}: expected one of {', '.join(self.choices)}, "
                                 f'got {value!r}')
            return value
        if self.kind == 'integer':
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f'{name}: expected an integer, got {value!r}')
            value = int(value)
            self._bounds(value, name)
            return value
        if self.kind == 'double':
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f'{name}: expected a number, got {value!r}')
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f'{name}: must be finite, got {value!r}')
            self._bounds(value, name)
            return value
        if isinstance(value, (str, bytes)):
            raise ValueError(f'{name}: expected an array of numbers, got {value!r}')
        try:
            values = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f'{name}: expected an array of numbers, got {value!r}') from None
        if self.length is not None and len(values) != self.length:
            raise ValueError(f'{name}: expected {self.length} values, got {len(values)}')
        if self.min_length is not None and len(values) < self.min_length:
            raise ValueError(f'{name}: expected at least {self.min_length} values, '
                             f'got {len(values)}')
        if self.pairs and len(values) % 2:
            raise ValueError(f'{name}: expected pairs of values (even length), '
                             f'got {len(values)}')
        for i, val in enumerate(values):
            if not math.isfinite(val):
                raise ValueError(f'{name}[{i}]: must be finite, got {val!r}')
            self._bounds(val, f'{name}[{i}]')
        return values


_POSITIVE_MODEL_KEYS = ('l1', 'l2', 'J1', 'J2', 'f1', 'f2')
_NONNEGATIVE_MODEL_KEYS = ('zeta1', 'zeta2')
_BIG = 1e9


def model_specs(config=None):
    """
    Read-only ``model.*`` parameters (plant, observer) with the shared file's defaults.

    Parameters
    ----------
    config : dict, optional
        A :func:`~flexarm_ros.core.params.load_config` mapping; default the
        package's ``flexarm.yaml``.

    Returns
    -------
    list of ParamSpec

    """
    model = (config or load_config())['model']
    specs = []
    for key, unit in MODEL_KEYS.items():
        bounds = {}
        if key in _POSITIVE_MODEL_KEYS:
            bounds = {'lo': 0.0, 'hi': _BIG, 'strict': True}
        elif key in _NONNEGATIVE_MODEL_KEYS:
            bounds = {'lo': 0.0, 'hi': _BIG}
        specs.append(ParamSpec(
            f'model.{key}', float(model[key]),
            f'Flexarm model parameter {key} [{unit}] (De Luca et al., CDC 1990)',
            read_only=True, **bounds))
    return specs


def model_values(values):
    """Return the ``model`` section (key -> float) of a node's parameter values."""
    return {key: values[f'model.{key}'] for key in MODEL_KEYS}


def controller_gain_specs(config=None):
    """``controller.kp`` and ``controller.kd`` (controller, observer)."""
    ctrl = (config or load_config())['controller']
    return [
        ParamSpec('controller.kp', ctrl['kp'],
                  'PD proportional gains KP of eq. (17) [N m/rad], joints 1 and 2',
                  lo=0.0, length=2),
        ParamSpec('controller.kd', ctrl['kd'],
                  'PD derivative gains KD of eq. (17) [N m s/rad], joints 1 and 2',
                  lo=0.0, length=2),
    ]


def observer_specs(config=None):
    """``observer.field``, ``observer.gamma``, ``observer.eta``, ``observer.sigma``."""
    obs = (config or load_config())['observer']
    return [
        ParamSpec('observer.field', obs['field'],
                  'Vector field of the observability map: closed_loop (the paper, f + g u(x) '
                  'with the PD law and the reference) or open_loop (f + g u, u the command)',
                  choices=sorted(FIELDS)),
        ParamSpec('observer.gamma', obs['gamma'],
                  'Observer gains (gamma1, gamma2, gamma3) of the clamped-angle chains and '
                  '(gamma4, gamma5) of the tip chain, eq. (19), (22)',
                  lo=0.0, strict=True, length=5),
        ParamSpec('observer.eta', float(obs['eta']),
                  'Algorithm 1: DLS switching threshold on min eig(J^T J)',
                  lo=0.0, hi=_BIG, strict=True),
        ParamSpec('observer.sigma', float(obs['sigma']),
                  'Algorithm 1: damping of the damped least-squares inverse',
                  lo=0.0, hi=_BIG, strict=True),
    ]


def monitor_specs(config=None):
    """``monitor.threshold`` and ``monitor.dwell``."""
    mon = (config or load_config())['monitor']
    return [
        ParamSpec('monitor.threshold', float(mon['threshold']),
                  'Anomaly threshold epsilon bar on |th_c - th_c_hat|^2 [rad^2], eq. (23)',
                  lo=0.0, hi=_BIG, strict=True),
        ParamSpec('monitor.dwell', float(mon['dwell']),
                  'Dwell time t_d the condition must hold before the flag switches [s]',
                  lo=0.0, hi=MAX_DURATION),
    ]


def dt_spec():
    """``dt``: the physics and sampling step (plant, observer)."""
    return ParamSpec('dt', DEFAULT_DT, 'Physics and sensor sampling step [s]',
                     lo=DT_RANGE[0], hi=DT_RANGE[1])


#: Longest ``events`` text read as JSON (longer ones go to the bounded YAML loader).
_MAX_JSON = 1 << 20


def parse_events(text):
    """
    Read the plant's ``events`` parameter: a YAML (or JSON) list of scenario events.

    Parameters
    ----------
    text : str
        The ``events`` list with the schema of the scenario files, e.g.
        ``'[{type: actuator_fault, start: 12, motor: 1, mode: efficiency,
        efficiency: 0.1}]'``; empty for none.

    Returns
    -------
    flexarm_ros.core.perturbations.PerturbationSet

    Raises
    ------
    ValueError
        If the text is not YAML or an event is invalid (the message names it).

    """
    try:
        # JSON (what the injector and flexarm-run set) first: PyYAML takes ~3 ms per event
        data = json.loads(text) if len(text) <= _MAX_JSON else None
    except (ValueError, RecursionError):
        data = None
    if data is None:
        try:
            data = safe_load(text, source='events') if text.strip() else []
        except yaml.YAMLError as exc:
            detail = ' '.join(str(exc).split())
            raise ValueError(f'events: not valid YAML: {detail}') from None
    if data is None:
        data = []
    scenario = scenario_from_dict(
        {'name': 'plant', 'duration': MAX_DURATION, 'initial_state': [0.0] * 8,
         'events': data}, source='parameter events')
    return Simulation.from_scenario(scenario).perturbations


def reference_parameters(reference):
    """
    Turn a scenario's reference into the controller's ``reference.*`` parameters.

    Parameters
    ----------
    reference : SinusoidReference, SetpointReference or WaypointsReference
        ``scenario.controller.reference``.

    Returns
    -------
    dict
        ``reference.type`` and the keys of that type.

    """
    kind = reference.type
    out = {'reference.type': kind}
    if kind == 'sinusoid':
        for key in ('amplitude', 'omega', 'phase', 'offset'):
            out[f'reference.{key}'] = [float(v) for v in getattr(reference, key)]
    elif kind == 'setpoint':
        out['reference.value'] = [float(v) for v in reference.value]
    else:
        out['reference.times'] = [float(v) for v in reference.times]
        out['reference.positions'] = [float(v) for pair in reference.positions for v in pair]
    return out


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
        ``{node_name: {parameter: value}}`` for the nodes of :data:`NODE_NAMES`,
        plain Python values ready for :func:`write_params_file`.

    """
    model = {f'model.{key}': float(val) for key, val in scenario.model_values.items()}
    ctrl = scenario.controller
    gains = {'controller.kp': [float(v) for v in ctrl.kp],
             'controller.kd': [float(v) for v in ctrl.kd]}
    sens = scenario.sensors
    plant = dict(model)
    plant.update({
        'initial_state': [float(v) for v in scenario.x0],
        'dt': float(scenario.dt),
        'duration': float(scenario.duration),
        'clock_mode': clock_mode,
        'integrator': integrator,
        'sensors.profile': sens.profile,
        'sensors.encoder_cpr': int(sens.encoder_cpr),
        'sensors.tip_noise_std': float(sens.tip_noise_std),
        'sensors.torque_limit': [float(v) for v in sens.torque_limit],
        'sensors.command_timeout': float(sens.command_timeout),
        'sensors.seed': int(sens.seed),
        'events': json.dumps([ev.to_dict() for ev in scenario.events]),
    })
    obs = scenario.observer
    observer = dict(model)
    observer.update(gains)
    observer.update({
        'observer.field': obs.field,
        'observer.gamma': [float(v) for v in obs.gamma],
        'observer.eta': float(obs.eta),
        'observer.sigma': float(obs.sigma),
        'initial_estimate': [float(v) for v in scenario.xhat0],
        'dt': float(scenario.dt),
        # realtime: skip to the newest sample when starved instead of building a backlog
        'max_lag': 2 if clock_mode == 'realtime' else 0,
        # a lost (best-effort) estimate is sent again instead of stalling the loop
        'republish_after': 0.05,
    })
    controller = dict(gains)
    controller.update(reference_parameters(ctrl.reference))
    monitor = {'monitor.threshold': float(scenario.monitor.threshold),
               'monitor.dwell': float(scenario.monitor.dwell)}
    return {'plant': plant, 'observer': observer, 'controller': controller,
            'monitor': monitor}


def _nest(flat):
    out = {}
    for key, value in flat.items():
        node = out
        parts = key.split('.')
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        if isinstance(value, tuple):
            value = list(value)
        node[parts[-1]] = value
    return out


def write_params_file(path, per_node, namespace=NAMESPACE):
    """
    Write a ROS 2 parameter file with one entry per node.

    Parameters
    ----------
    path : str or os.PathLike
        The YAML file to write.
    per_node : dict
        ``{node_name: {parameter: value}}``, e.g. from :func:`scenario_parameters`.
    namespace : str
        Namespace of the nodes (``'flexarm'``, ``'/arm2'``); the entries are
        keyed ``/<namespace>/<node_name>``. ``'**'`` matches any namespace.

    Returns
    -------
    str
        The path written.

    """
    namespace = namespace.strip('/')
    doc = {}
    for node, params in per_node.items():
        key = f'/{namespace}/{node}' if namespace else f'/{node}'
        doc[key] = {'ros__parameters': _nest(params)}
    path = os.fspath(path)
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write('# Generated by flexarm_ros.nodes.common.write_params_file\n')
        yaml.dump(doc, stream, Dumper=_NoAliasDumper, default_flow_style=None,
                  sort_keys=False, width=99)
    return path


class _NoAliasDumper(yaml.SafeDumper):
    """Safe dumper without anchors and aliases (the ROS 2 parameter parser refuses them)."""

    def ignore_aliases(self, data):
        return True


def reference_defaults(config=None):
    """Return the default reference: the shared file's, else the paper's (20)."""
    ctrl = (config or load_config()).get('controller', {})
    ref = dict(PAPER_REFERENCE)
    ref.update(ctrl.get('reference') or {})
    return ref


# ----------------------------------------------------------------------------
# The node base class.

class FlexarmNode(Node):
    """
    A node of the suite: namespace, declared parameters and diagnostics.

    Parameters
    ----------
    node_name : str
    component : str
        Suffix of the node's diagnostic status name.
    sim_time : bool
        Default of ``use_sim_time``. The loop nodes (plant, observer,
        controller, monitor) take their time from the stamps of their inputs
        and default to False, so that they do not subscribe to ``/clock``
        (a 1 kHz stream); the injector and the recorder default to True.
    **kwargs
        Passed to ``rclpy.node.Node`` (``context``, ``cli_args``,
        ``parameter_overrides``, ``namespace``...); the namespace defaults to
        :data:`NAMESPACE`.

    Notes
    -----
    ``use_sim_time`` given as an override (on the command line, in a
    parameter file or in ``parameter_overrides``) wins over ``sim_time``.
    Subclasses declare their parameters with :meth:`declare_specs`, build
    their state, then call :meth:`enable_parameter_validation`; live changes
    are checked by each :class:`ParamSpec`, then by :meth:`validate_parameters`
    on the merged values, and applied by :meth:`apply_parameters` once rclpy
    has stored them.

    """

    def __init__(self, node_name, component, sim_time=True, **kwargs):
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__(node_name, **kwargs)
        overrides = getattr(self, '_parameter_overrides', {})
        if 'use_sim_time' not in overrides and sim_time:
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        self.param_specs = {}
        self.param_values = {}
        self._throttle = {}
        self.status_name = f'{self.get_fully_qualified_name()}: {component}'
        self.hardware_id = self.get_namespace().strip('/') or NAMESPACE
        self.diagnostics_publisher = self.create_publisher(
            DiagnosticArray, Topics.DIAGNOSTICS, DIAGNOSTICS_QOS)

    def log_throttled(self, level, message, period=1.0):
        """
        Log ``message`` at ``level`` at most once per ``period`` wall seconds per call site.

        rclpy's own ``throttle_duration_sec`` finds the caller's frame and
        source file on every call, logged or not (hundreds of microseconds):
        on a per-sample path that cost more than the sample's work.
        """
        frame = sys._getframe(1)
        key = (frame.f_code, frame.f_lineno)
        now = time.monotonic()
        last = self._throttle.get(key)
        if last is not None and now - last < period:
            return False
        self._throttle[key] = now
        # one call site per severity: rclpy files a logging call site with its
        # severity and raises when the same site logs at another one later
        logger = self.get_logger()
        if level == 'error':
            logger.error(message)
        elif level in ('warning', 'warn'):
            logger.warning(message)
        elif level == 'info':
            logger.info(message)
        elif level == 'fatal':
            logger.fatal(message)
        else:
            logger.debug(message)
        return True

    def declare_specs(self, specs):
        """
        Declare parameters and return their (validated) values.

        Raises
        ------
        ValueError
            If an override (parameter file, command line) fails its check.

        """
        out = {}
        for spec in specs:
            param = self.declare_parameter(spec.name, spec.default, spec.descriptor())
            out[spec.name] = spec.check(param.value)
            self.param_specs[spec.name] = spec
        self.param_values.update(out)
        return out

    def enable_parameter_validation(self):
        """Register the live-change validation and the post-set application."""
        self.add_on_set_parameters_callback(self.parameters_callback)
        self.add_post_set_parameters_callback(self.parameters_set_callback)

    def parameters_callback(self, parameters):
        """Validate a set-parameters request; the node state is not touched."""
        changes = {}
        for param in parameters:
            spec = self.param_specs.get(param.name)
            if spec is None:
                continue
            try:
                changes[param.name] = spec.check(param.value)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if changes:
            merged = dict(self.param_values)
            merged.update(changes)
            try:
                self.validate_parameters(merged, set(changes))
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def parameters_set_callback(self, parameters):
        """Apply parameters rclpy has accepted and stored."""
        changes = {p.name: self.param_specs[p.name].check(p.value)
                   for p in parameters if p.name in self.param_specs}
        if changes:
            self.param_values.update(changes)
            self.apply_parameters(set(changes))

    def validate_parameters(self, values, changed):
        """
        Check the merged parameter values of a request (override in subclasses).

        Parameters
        ----------
        values : dict
            Every parameter of :attr:`param_specs`, with the request applied.
        changed : set of str
            The names the request sets.

        Raises
        ------
        ValueError
            To refuse the request; the message is the reason given back.

        """

    def apply_parameters(self, changed):
        """Take accepted values of :attr:`param_values` into use (override in subclasses)."""

    def publish_status(self, level, message, values, stamp=None):
        """
        Publish one status on ``/diagnostics``.

        Parameters
        ----------
        level : bytes
            ``DiagnosticStatus.OK``, ``WARN`` or ``ERROR``.
        message : str
            The status message.
        values : dict
            Key-values of the status (formatted with ``str``, floats with 6
            significant digits).
        stamp : int or builtin_interfaces.msg.Time, optional
            Sim time of the sample the status describes ([ns] or a Time);
            default the node clock.

        """
        if stamp is None:
            stamp = self.get_clock().now().to_msg()
        self.diagnostics_publisher.publish(diagnostic_array(
            self.status_name, self.hardware_id, level, message, values, stamp))


def check_model(values):
    """Validate the ``model.*`` values; return :class:`FlexarmParams` or raise ``ValueError``."""
    return model_params(model_values(values))


# ----------------------------------------------------------------------------
# Executors and the main loop of the node executables.

#: Environment variable that picks the executor of :func:`run`: ``single``,
#: ``multi`` or ``events``. The ``--executor NAME`` argument of a node
#: executable (before ``--ros-args``) overrides it.
EXECUTOR_ENV = 'FLEXARM_EXECUTOR'
#: Longest wait of one ``spin_once`` in :func:`spin_until_shutdown` [s]: how
#: late a shutdown from another thread is noticed (signals wake it at once).
SPIN_PERIOD = 0.1


def _node_executors():
    table = {'single': SingleThreadedExecutor, 'multi': MultiThreadedExecutor}
    try:
        from rclpy.experimental.events_executor import EventsExecutor
    except ImportError:  # rclpy before Jazzy
        return table
    table['events'] = EventsExecutor
    return table


#: Executors of :func:`run` by name: ``single`` (rclpy's default
#: SingleThreadedExecutor), ``multi`` (MultiThreadedExecutor) and, when rclpy
#: ships it, ``events`` (the experimental EventsExecutor). Each is called with
#: ``context=``.
NODE_EXECUTORS = _node_executors()
#: The executor of :func:`run` when none is chosen: the events executor, by
#: far the fastest in ``bench/bench_graph.py`` (its per-message overhead is a
#: third of the SingleThreadedExecutor's).
DEFAULT_NODE_EXECUTOR = 'events' if 'events' in NODE_EXECUTORS else 'single'


def node_executor_name(argv=(), environ=None):
    """
    Name of the executor a node executable runs on.

    Parameters
    ----------
    argv : sequence of str
        Command-line arguments without the ROS ones: ``--executor NAME`` or
        ``--executor=NAME`` chooses (the last one given wins); the others are
        ignored.
    environ : mapping, optional
        Environment to read :data:`EXECUTOR_ENV` from when ``argv`` does not
        choose; default ``os.environ``.

    Returns
    -------
    str
        A key of :data:`NODE_EXECUTORS`; :data:`DEFAULT_NODE_EXECUTOR` when
        nothing chooses (or the variable is empty).

    Raises
    ------
    ValueError
        For a name that is not in :data:`NODE_EXECUTORS`, or ``--executor``
        without a value.

    """
    environ = os.environ if environ is None else environ
    name, where = None, None
    argv = list(argv)
    for i, arg in enumerate(argv):
        if arg == '--executor':
            if i + 1 >= len(argv):
                raise ValueError(f'--executor: expected one of {", ".join(NODE_EXECUTORS)}')
            name, where = argv[i + 1], '--executor'
        elif arg.startswith('--executor='):
            name, where = arg.split('=', 1)[1], '--executor'
    if name is None:
        name, where = environ.get(EXECUTOR_ENV, '').strip(), EXECUTOR_ENV
        if not name:
            return DEFAULT_NODE_EXECUTOR
    if name not in NODE_EXECUTORS:
        raise ValueError(f'{where}: expected one of {", ".join(NODE_EXECUTORS)}, '
                         f'got {name!r}')
    return name


def _coroutine_callbacks(node):
    """Names of the node's timer, service and subscription callbacks that are coroutines."""
    out = []
    for entity in list(node.timers) + list(node.services) + list(node.subscriptions):
        callback = getattr(entity, 'callback', None)
        if inspect.iscoroutinefunction(callback):
            out.append(getattr(callback, '__name__', repr(callback)))
    return out


def make_node_executor(name, node=None, context=None):
    """
    Build the executor ``name`` of :data:`NODE_EXECUTORS`, with ``node`` added.

    Parameters
    ----------
    name : str
        A key of :data:`NODE_EXECUTORS`.
    node : rclpy.node.Node, optional
        Added to the executor. The events executor of rclpy 7 does not run
        coroutine callbacks (it drops the coroutine): a node with such a
        callback gets ``single`` instead, and a log line says so.
    context : rclpy.context.Context, optional
        Default the node's, else rclpy's default context.

    Returns
    -------
    tuple
        ``(executor, name)``: the executor and the name of its kind.

    Raises
    ------
    ValueError
        For a name not in :data:`NODE_EXECUTORS`.

    """
    if name not in NODE_EXECUTORS:
        raise ValueError(f'executor: expected one of {", ".join(NODE_EXECUTORS)}, '
                         f'got {name!r}')
    if node is not None:
        context = context or node.context
        if name == 'events':
            coroutines = _coroutine_callbacks(node)
            if coroutines:
                node.get_logger().info(
                    f'events executor: {", ".join(coroutines)} are coroutines, which it does '
                    f'not run; using the single-threaded executor')
                name = 'single'
    executor = NODE_EXECUTORS[name](context=context or rclpy.get_default_context())
    if node is not None:
        executor.add_node(node)
    return executor, name


def spin_until_shutdown(executor, context, stop=None, period=SPIN_PERIOD):
    """
    Spin ``executor`` until ``context`` is shut down (or ``stop`` is set).

    ``spin_once`` in a loop rather than ``spin()``: the events executor's
    ``spin()`` keeps a core busy while idle and does not return when the
    context is shut down from elsewhere; ``spin_once`` sleeps until an event
    or ``period``. SIGINT and SIGTERM shut the context down (rclpy's signal
    handlers, or the events executor's own), which ends the loop.

    Parameters
    ----------
    executor : rclpy.executors.Executor
        Any executor of :data:`NODE_EXECUTORS`.
    context : rclpy.context.Context
        The context whose shutdown ends the loop.
    stop : threading.Event, optional
        Also ends the loop when set (from another thread).
    period : float
        Longest wait of one ``spin_once`` [s].

    Raises
    ------
    rclpy.executors.ExternalShutdownException
        When the executor notices the shutdown first (as ``rclpy.spin`` does).

    """
    spin_once = executor.spin_once
    ok = context.ok
    if stop is None:
        while ok():
            spin_once(timeout_sec=period)
        return
    is_set = stop.is_set
    while ok() and not is_set():
        spin_once(timeout_sec=period)


def run(node_class, args=None):
    """
    Run one node until shutdown: the ``main()`` of every executable.

    The node spins on the executor of :func:`node_executor_name` (default
    :data:`DEFAULT_NODE_EXECUTOR`) until SIGINT, SIGTERM or another shutdown
    of the context; then it is destroyed and rclpy shut down. A signal at any
    moment, startup included, ends it cleanly with status 0
    (:mod:`flexarm_ros.nodes.signals`).

    Parameters
    ----------
    node_class : type
        A :class:`FlexarmNode` subclass, built without arguments.
    args : list of str, optional
        Command-line arguments (default ``sys.argv``): ``--executor NAME`` and
        the ROS arguments (``--ros-args ...``) for ``rclpy.init``.

    Returns
    -------
    int
        0 (also after SIGINT or SIGTERM); 1 when the parameters were invalid
        (the reason is logged); 2 for an unknown executor (nothing is started).

    """
    signals.install()
    argv = list(sys.argv if args is None else args)
    logger = get_logger(node_class.__name__)
    node = None
    executor = None
    context = None
    status = 0
    try:
        signals.begin()
        try:
            name = node_executor_name(remove_ros_args(argv))
        except ValueError as exc:
            logger.fatal(str(exc))
            return 2
        rclpy.init(args=argv, context=rclpy.get_default_context())
        context = rclpy.get_default_context()
        node = node_class()
        executor, _ = make_node_executor(name, node)
        signals.set_phase('spinning')
        if signals.received() is None:
            spin_until_shutdown(executor, node.context)
    except (signals.Interrupted, KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:
        if not _interrupted(context):
            logger.fatal(f'invalid parameters: {exc}')
            status = 1
    except Exception:  # noqa: B902 -- a signal shut the context down under the constructor
        if not _interrupted(context):
            raise
    finally:
        signals.set_phase('stopping')
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def _interrupted(context):
    """Whether a signal ended the startup (its handler ran, or rclpy's shut the context)."""
    return signals.received() is not None or (context is not None and not context.ok())
