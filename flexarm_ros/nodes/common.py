"""
What the nodes of the suite share: topics, QoS, stamps, messages and parameters.

Time stamps are integer nanoseconds of simulated time: the sample ``k`` of a
run with step ``dt`` is stamped ``round(k dt 1e9)`` ns (:func:`stamp_ns`), and
every node recovers its time with :func:`time_from_stamp`. Parameters are
declared from :class:`ParamSpec` lists whose defaults come from the core
(``flexarm_ros.core.params.load_config()``), so that the shared file
``config/flexarm.yaml`` loads into any node with ``--params-file``.
:func:`scenario_parameters` and :func:`write_params_file` turn a core
:class:`~flexarm_ros.core.scenario.Scenario` into such a file, one entry per
node.
"""

import array
import hashlib
import inspect
import json
import math
import os
import sys
import tempfile

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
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
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy)
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState
import yaml

from flexarm_ros.core.observer import FIELDS
from flexarm_ros.core.params import load_config, MODEL_KEYS, model_params
from flexarm_ros.core.scenario import (
    DEFAULT_DT, DT_RANGE, MAX_DURATION, PAPER_REFERENCE, scenario_from_dict)
from flexarm_ros.core.simulator import Simulation
from flexarm_ros.core.yamlsafe import safe_load

__all__ = [
    'CLOCK_QOS',
    'COMMAND_PUB_QOS',
    'COMMAND_QOS',
    'DDS_PROFILE_ENV',
    'DDS_PROFILE_XML',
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

#: Default namespace of every node (``--ros-args -r __ns:=/arm2`` overrides it).
NAMESPACE = 'flexarm'
#: Node names, also the keys of :func:`scenario_parameters`.
NODE_NAMES = ('plant', 'observer', 'controller', 'monitor')
#: Joint names of the encoders, the torques and the reference.
JOINTS = ('joint1', 'joint2')
#: Names of the generalized coordinates in ``sim/state`` and ``estimated_state``.
STATE_NAMES = ('joint1', 'joint2', 'mode1', 'mode2')
#: Name of the single entry of ``tip_deflection/stamped``.
TIP_NAME = 'tip'

NS_PER_S = 1_000_000_000
_isfinite = math.isfinite


class Topics:
    """Topic names: relative to the node namespace except ``/clock`` and ``/diagnostics``."""

    ENCODERS = 'encoders'
    TIP_DEFLECTION = 'tip_deflection'
    TIP_DEFLECTION_STAMPED = 'tip_deflection/stamped'
    TORQUE_COMMAND = 'torque_command'
    REFERENCE = 'reference'
    ESTIMATED_STATE = 'estimated_state'
    ESTIMATED_ENCODERS = 'estimated_encoders'
    EPSILON = 'monitor/epsilon'
    FLAG = 'monitor/flag'
    SIM_STATE = 'sim/state'
    APPLIED_TORQUE = 'sim/applied_torque'
    EVENTS = 'sim/events'
    #: epsilon and flag with the stamp of the sample they answer (JointState,
    #: names ``epsilon``, ``flag``; position = [epsilon, flag]).
    MONITOR_STAMPED = 'monitor/stamped'
    CLOCK = '/clock'
    DIAGNOSTICS = '/diagnostics'


#: Sensor streams (encoders, tip, estimates, true state): best effort, keep last 5.
SENSOR_QOS = qos_profile_sensor_data
#: Commands, reference, monitor outputs and ``sim/applied_torque``: reliable, keep last 10.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: ``/clock``: reliable, keep last 1 (only the newest time matters; a reliable
#: writer also serves the best-effort clock subscription of rclpy's TimeSource).
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: What the publishers of the reliable streams (``torque_command``, ``reference``,
#: ``sim/applied_torque``, the monitor's outputs) offer: COMMAND_QOS with a keep
#: last 1000 writer history. The depth is not part of QoS matching; a reliable
#: writer keeps a sample for a reader only while it is among its last ``depth``,
#: so with 10 a recorder or collector lagging by more than 10 steps lost
#: reliable samples once the loop ran faster than it (seen in processes mode).
COMMAND_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
#: ``/diagnostics``: reliable, keep last 10 (the usual diagnostics profile).
DIAGNOSTICS_QOS = COMMAND_QOS
#: ``sim/events``: reliable, transient local (late joiners get the history), keep last 1000.
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


# ----------------------------------------------------------------------------
# Fast DDS transport.

#: Environment variable of :func:`use_dds_profile`: ``0`` turns the profile off,
#: a path uses that Fast DDS XML file instead.
DDS_PROFILE_ENV = 'FLEXARM_DDS_PROFILE'
#: Fast DDS participant profile of the suite: the builtin transports (shared
#: memory and UDPv4) with a larger shared-memory segment and port queue. With
#: the defaults (512 kB, 512 descriptors) a process that falls behind the
#: graph for some tens of milliseconds (the collector of ``flexarm-run`` on a
#: loaded machine) overflows its port queue: Fast DDS drops best-effort
#: samples for every reader of the writer and loses reliable ones that have
#: left the writer's keep-last history (``bench/bench_graph.py`` notes).
DDS_PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>flexarm_shm</transport_id>
      <type>SHM</type>
      <segment_size>4194304</segment_size>
      <port_queue_capacity>8192</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>flexarm_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="flexarm" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>flexarm_shm</transport_id>
        <transport_id>flexarm_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""
_PROFILE_VARS = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')


def use_dds_profile(environ=None):
    """
    Point Fast DDS at :data:`DDS_PROFILE_XML` unless told otherwise.

    Sets ``FASTRTPS_DEFAULT_PROFILES_FILE`` in ``environ`` (before any rclpy
    context exists, it applies to this process; child processes inherit it)
    to a copy of :data:`DDS_PROFILE_XML` in the temporary directory. Nothing
    changes when a profile file is already set, when ``RMW_IMPLEMENTATION``
    names another middleware, or when :data:`DDS_PROFILE_ENV` is ``0``.

    Parameters
    ----------
    environ : dict, optional
        Default ``os.environ``.

    Returns
    -------
    str or None
        The profile file in use, None when none is set.

    """
    environ = os.environ if environ is None else environ
    for var in _PROFILE_VARS:
        if environ.get(var):
            return environ[var]
    choice = environ.get(DDS_PROFILE_ENV, '').strip()
    if choice == '0' or environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') not in (
            '', 'rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp'):
        return None
    if choice:
        path = choice
    else:
        digest = hashlib.sha1(DDS_PROFILE_XML.encode()).hexdigest()[:12]
        path = os.path.join(tempfile.gettempdir(), f'flexarm_fastdds_{digest}.xml')
        if not os.path.isfile(path):
            tmp = f'{path}.{os.getpid()}'
            with open(tmp, 'w', encoding='utf-8') as stream:
                stream.write(DDS_PROFILE_XML)
            os.replace(tmp, path)
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
    return path


# Every process that imports the suite (nodes, orchestrator, tests) gets the
# profile before it creates its first participant.
use_dds_profile()


# ----------------------------------------------------------------------------
# Stamps.

def ros_namespace(namespace, what='--namespace', error=ValueError):
    """
    Return ``'/a/b'`` for ``'a/b'``, ``'/a/b'`` or ``'/a/b/'``.

    Parameters
    ----------
    namespace : str
        The namespace (not the root).
    what : str
        How to name it in an error.
    error : type
        Exception class raised (a ValueError subclass).

    Raises
    ------
    ValueError
        ``error``, if it is empty or not a valid ROS namespace.

    """
    text = str(namespace).strip().strip('/')
    if not text:
        raise error(f'{what}: expected a non-empty namespace, got {namespace!r}')
    for part in text.split('/'):
        if not part or not (part[0].isalpha() or part[0] == '_') \
                or not all(c.isalnum() or c == '_' for c in part):
            raise error(f'{what}: {namespace!r} is not a valid ROS namespace (letters, '
                        f'digits and _ per part, not starting with a digit)')
    return '/' + text


def stamp_ns(k, dt):
    """Integer nanoseconds of sample ``k`` for the step ``dt`` [s]: ``round(k dt 1e9)``."""
    return int(round(k * dt * 1e9))


def stamp_from_ns(ns):
    """Return the ``builtin_interfaces/Time`` of ``ns`` integer nanoseconds."""
    ns = int(ns)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def ns_from_stamp(stamp):
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def time_from_ns(ns):
    """Time [s] of integer nanoseconds (the nearest float)."""
    return ns / 1e9


def time_from_stamp(stamp):
    """Time [s] of a ``builtin_interfaces/Time`` (the nearest float to its nanoseconds)."""
    return time_from_ns(ns_from_stamp(stamp))


def index_from_ns(ns, dt):
    """Sample index ``k`` whose stamp is nearest to ``ns`` for the step ``dt`` [s]."""
    return int(round(ns / (dt * 1e9)))


def steady_clock():
    """Return a wall (steady) clock for timers that must not follow simulated time."""
    return Clock(clock_type=ClockType.STEADY_TIME)


# ----------------------------------------------------------------------------
# Messages.

def joint_state(stamp, names, position=None, velocity=None, effort=None):
    """
    Build a ``sensor_msgs/JointState``.

    Parameters
    ----------
    stamp : builtin_interfaces.msg.Time
        ``header.stamp``.
    names : sequence of str
        ``name``.
    position, velocity, effort : sequence of float, optional
        The arrays; left empty when None.

    Returns
    -------
    sensor_msgs.msg.JointState

    """
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    if position is not None:
        msg.position = array.array('d', [float(v) for v in position])
    if velocity is not None:
        msg.velocity = array.array('d', [float(v) for v in velocity])
    if effort is not None:
        msg.effort = array.array('d', [float(v) for v in effort])
    return msg


def joint_values(msg, field, names=JOINTS):
    """
    Read one array of a ``JointState`` in the order of ``names``.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        The message.
    field : {'position', 'velocity', 'effort'}
        The array to read.
    names : sequence of str
        Expected joint names. The message may list them in any order, or give
        no names at all (then the values are taken in the order of ``names``).

    Returns
    -------
    numpy.ndarray, shape (len(names),)

    Raises
    ------
    ValueError
        On wrong or repeated names, a wrong number of values or a non-finite value.

    """
    values = getattr(msg, field)
    count = len(names)
    if len(values) != count:
        raise ValueError(f'{field}: expected {count} values, got {len(values)}')
    given = msg.name
    # the per-sample hot path: names in order (or none), checked without numpy
    if given and tuple(given) != tuple(names):
        given = list(given)
        if len(given) != count or sorted(given) != sorted(names):
            raise ValueError(f'name: expected {list(names)} (any order), got {given}')
        values = [values[given.index(name)] for name in names]
    for value in values:
        if not _isfinite(value):
            raise ValueError(f'{field}: values must be finite, got '
                             f'{np.array(values, dtype=float).tolist()}')
    return np.array(values, dtype=float)


class JointStateMessage:
    """
    One ``sensor_msgs/JointState`` kept by a publisher and refilled for every sample.

    Building a message runs the generated Python constructors (JointState,
    Header, Time: about 10 us per message); refilling the stamp and the
    arrays of a kept one in place takes well under a microsecond. rclpy
    serializes the message when it is published, so it can be refilled right
    after.

    Parameters
    ----------
    names : sequence of str
        ``name``, fixed.
    position, velocity, effort : int
        Lengths of the arrays (0 leaves one empty).

    """

    __slots__ = ('msg', '_stamp', '_position', '_velocity', '_effort')

    def __init__(self, names, position=0, velocity=0, effort=0):
        msg = JointState()
        msg.name = list(names)
        msg.position = array.array('d', bytes(8 * position))
        msg.velocity = array.array('d', bytes(8 * velocity))
        msg.effort = array.array('d', bytes(8 * effort))
        self.msg = msg
        self._stamp = msg.header.stamp
        self._position = msg.position
        self._velocity = msg.velocity
        self._effort = msg.effort

    def fill(self, ns, position=(), velocity=(), effort=()):
        """
        Set the stamp and the values; return the message.

        Parameters
        ----------
        ns : int
            ``header.stamp`` in integer nanoseconds.
        position, velocity, effort : sequence of float
            The values, as many as the lengths given to the constructor (the
            first ones are set; omitted arrays keep their values).

        Returns
        -------
        sensor_msgs.msg.JointState

        """
        stamp = self._stamp
        stamp.sec = ns // NS_PER_S
        stamp.nanosec = ns % NS_PER_S
        for out, values in ((self._position, position), (self._velocity, velocity),
                            (self._effort, effort)):
            for i, value in enumerate(values):
                out[i] = value
        return self.msg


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
    A node of the suite: namespace, sim time, declared parameters and diagnostics.

    Parameters
    ----------
    node_name : str
    component : str
        Suffix of the node's diagnostic status name.
    **kwargs
        Passed to ``rclpy.node.Node`` (``context``, ``cli_args``,
        ``parameter_overrides``, ``namespace``...); the namespace defaults to
        :data:`NAMESPACE`.

    Notes
    -----
    ``use_sim_time`` is set True unless it was given as an override (on the
    command line, in a parameter file or in ``parameter_overrides``).
    Subclasses declare their parameters with :meth:`declare_specs`, build
    their state, then call :meth:`enable_parameter_validation`; live changes
    are checked by each :class:`ParamSpec`, then by :meth:`validate_parameters`
    on the merged values, and applied by :meth:`apply_parameters` once rclpy
    has stored them.

    """

    def __init__(self, node_name, component, **kwargs):
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__(node_name, **kwargs)
        overrides = getattr(self, '_parameter_overrides', {})
        if 'use_sim_time' not in overrides:
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        self.param_specs = {}
        self.param_values = {}
        self.status_name = f'{self.get_fully_qualified_name()}: {component}'
        self.hardware_id = self.get_namespace().strip('/') or NAMESPACE
        self.diagnostics_publisher = self.create_publisher(
            DiagnosticArray, Topics.DIAGNOSTICS, DIAGNOSTICS_QOS)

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
        stamp : builtin_interfaces.msg.Time, optional
            Sim time of the sample the status describes; default the node clock.

        """
        status = DiagnosticStatus(level=level, name=self.status_name, message=message,
                                  hardware_id=self.hardware_id)
        status.values = [KeyValue(key=str(k), value=_kv(v)) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
        msg.status = [status]
        self.diagnostics_publisher.publish(msg)


def _kv(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (float, np.floating)):
        return f'{float(value):.6g}'
    return str(value)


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
    of the context; then it is destroyed and rclpy shut down.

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
        0; 1 when the parameters were invalid (the reason is logged); 2 for
        an unknown executor (nothing is started).

    """
    argv = list(sys.argv if args is None else args)
    logger = get_logger(node_class.__name__)
    try:
        name = node_executor_name(remove_ros_args(argv))
    except ValueError as exc:
        logger.fatal(str(exc))
        return 2
    rclpy.init(args=argv)
    node = None
    executor = None
    status = 0
    try:
        node = node_class()
        executor, _ = make_node_executor(name, node)
        spin_until_shutdown(executor, node.context)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:
        logger.fatal(f'invalid parameters: {exc}')
        status = 1
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status
