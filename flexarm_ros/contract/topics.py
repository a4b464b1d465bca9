"""
Topics of the graph: names, types, QoS, stamps and byte layouts.

Every layer that talks to the graph (the nodes, the recorder, ``flexarm-sim
--record``, the orchestrator, replay and the bag readers) takes the names,
the QoS and the layouts from here; :data:`TOPICS` lists every topic with its
type, the QoS its publishers offer, the node that publishes it and, for the
per-sample ``sensor_msgs/JointState`` topics, its :class:`JointStateLayout`.
"""

import collections
import re

from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy)

from flexarm_ros.contract.codec import JointStateLayout

__all__ = [
    'CLOCK_QOS',
    'COMMAND_PUB_QOS',
    'COMMAND_QOS',
    'DEEP_SENSOR_QOS',
    'DIAGNOSTICS_QOS',
    'EVENTS_QOS',
    'ISOLATION_QOS',
    'JOINTS',
    'LAYOUTS',
    'MARKERS_QOS',
    'MONITOR_STAMPED_NAMES',
    'NAMESPACE',
    'SENSOR_QOS',
    'STATE_NAMES',
    'TIP_NAME',
    'TOPICS',
    'TopicSpec',
    'Topics',
    'VIZ_TOPICS',
    'full_topic',
    'normalize_namespace',
    'ros_namespace',
]

#: Default namespace of every node (``--ros-args -r __ns:=/arm2`` overrides it).
NAMESPACE = 'flexarm'
#: Joint names of the encoders, the torques and the reference.
JOINTS = ('joint1', 'joint2')
#: Names of the generalized coordinates in ``sim/state`` and ``estimated_state``.
STATE_NAMES = ('joint1', 'joint2', 'mode1', 'mode2')
#: Name of the single entry of ``tip_deflection/stamped``.
TIP_NAME = 'tip'
#: Joint names of ``monitor/stamped`` (position = [epsilon, flag]).
MONITOR_STAMPED_NAMES = ('epsilon', 'flag')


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
    #: The residual detector (``monitor.detector`` residual or both): the estimated
    #: disturbance torques ``d_hat`` [N m] as the effort of the two joints, with
    #: the stamp of the sample.
    DISTURBANCE = 'monitor/disturbance'
    #: The residual detector's flag (1, 2, 3; no stamp, as ``monitor/flag``).
    RESIDUAL_FLAG = 'monitor/residual_flag'
    #: The isolation decisions (``diagnostic_msgs/DiagnosticStatus``, level WARN,
    #: message :func:`~flexarm_ros.core.names.describe`, values the
    #: :data:`~flexarm_ros.core.names.RESULT_FIELDS`), one per decision.
    ISOLATION = 'monitor/isolation'
    #: The arm drawn for Foxglove and RViz (``visualization_msgs/MarkerArray``,
    #: :mod:`flexarm_ros.contract.markers`).
    MARKERS = 'markers'
    #: Viewer copies of ``sim/state``, ``estimated_state``, ``reference`` and
    #: ``monitor/flag`` (:data:`VIZ_TOPICS`): the first sample of each period of
    #: ``1 / viz_rate`` of sim time, from the node that publishes the full topic.
    VIZ_STATE = 'viz/state'
    VIZ_ESTIMATED_STATE = 'viz/estimated_state'
    VIZ_REFERENCE = 'viz/reference'
    VIZ_FLAG = 'viz/flag'
    CLOCK = '/clock'
    DIAGNOSTICS = '/diagnostics'


#: Sensor streams (encoders, tip, estimates, true state): best effort, keep last 5.
SENSOR_QOS = qos_profile_sensor_data
#: Subscriptions that must not lose a sensor sample when they lag (the
#: monitor, collectors): best effort like the publishers, keep last 1000.
DEEP_SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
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
#: reliable samples once the loop ran faster than it.
COMMAND_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
#: ``/diagnostics``: reliable, keep last 10 (the usual diagnostics profile).
DIAGNOSTICS_QOS = COMMAND_QOS
#: ``markers``: reliable, keep last 10. A reliable writer serves reliable
#: readers (RViz's marker displays default to reliable) and best-effort ones
#: (Foxglove bridge); keep last: a viewer that lags gets the newest drawings,
#: and the writer never waits for it.
MARKERS_QOS = COMMAND_QOS
#: ``sim/events``: reliable, transient local (late joiners get the history), keep last 1000.
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: ``monitor/isolation``: reliable, transient local, keep last 10 (a few decisions
#: per run; a late joiner gets the latest).
ISOLATION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Byte layouts of the per-sample JointState topics.
LAYOUTS = {
    Topics.SIM_STATE: JointStateLayout(STATE_NAMES, position=4, velocity=4),
    Topics.ENCODERS: JointStateLayout(JOINTS, position=2),
    Topics.TIP_DEFLECTION_STAMPED: JointStateLayout((TIP_NAME,), position=1),
    Topics.ESTIMATED_ENCODERS: JointStateLayout(JOINTS, position=2, velocity=2),
    Topics.ESTIMATED_STATE: JointStateLayout(STATE_NAMES, position=4, velocity=4),
    Topics.TORQUE_COMMAND: JointStateLayout(JOINTS, effort=2),
    Topics.REFERENCE: JointStateLayout(JOINTS, position=2, velocity=2),
    Topics.APPLIED_TORQUE: JointStateLayout(JOINTS, effort=2),
    Topics.MONITOR_STAMPED: JointStateLayout(MONITOR_STAMPED_NAMES, position=2),
    Topics.DISTURBANCE: JointStateLayout(JOINTS, effort=2),
}

#: Full topic -> its viewer copy (same type, QoS and layout; thinned to
#: ``viz_rate`` per second of sim time, :class:`~flexarm_ros.core.sampling.PeriodSampler`).
VIZ_TOPICS = {Topics.SIM_STATE: Topics.VIZ_STATE,
              Topics.ESTIMATED_STATE: Topics.VIZ_ESTIMATED_STATE,
              Topics.REFERENCE: Topics.VIZ_REFERENCE,
              Topics.FLAG: Topics.VIZ_FLAG}
LAYOUTS.update({viz: LAYOUTS[full] for full, viz in VIZ_TOPICS.items() if full in LAYOUTS})

#: One topic of the graph.
TopicSpec = collections.namedtuple('TopicSpec', 'name type qos publishers stamped layout')
TopicSpec.__doc__ = """
One topic of the graph.

name : str
    Relative to the namespace unless absolute.
type : str
    ROS type name, e.g. ``'sensor_msgs/msg/JointState'``.
qos : rclpy.qos.QoSProfile
    What its publishers offer.
publishers : tuple of str
    The nodes that publish it.
stamped : bool
    Whether it carries the stamp of the sample (``header.stamp``).
layout : JointStateLayout or None
    The byte layout of a per-sample JointState topic.
"""

_JS = 'sensor_msgs/msg/JointState'


def _spec(name, type_name, qos, publishers, stamped=True):
    return TopicSpec(name, type_name, qos, tuple(publishers), stamped, LAYOUTS.get(name))


#: The topics of the graph but the viewer copies and ``/diagnostics``, in the
#: order the plant, observer, controller and monitor publish them within a step.
_FULL = (
    _spec(Topics.CLOCK, 'rosgraph_msgs/msg/Clock', CLOCK_QOS, ('plant',)),
    _spec(Topics.SIM_STATE, _JS, SENSOR_QOS, ('plant',)),
    _spec(Topics.ENCODERS, _JS, SENSOR_QOS, ('plant',)),
    _spec(Topics.TIP_DEFLECTION, 'std_msgs/msg/Float64', SENSOR_QOS, ('plant',), False),
    _spec(Topics.TIP_DEFLECTION_STAMPED, _JS, SENSOR_QOS, ('plant',)),
    _spec(Topics.ESTIMATED_ENCODERS, _JS, SENSOR_QOS, ('observer',)),
    _spec(Topics.ESTIMATED_STATE, _JS, SENSOR_QOS, ('observer',)),
    _spec(Topics.TORQUE_COMMAND, _JS, COMMAND_PUB_QOS, ('controller',)),
    _spec(Topics.REFERENCE, _JS, COMMAND_PUB_QOS, ('controller',)),
    _spec(Topics.EPSILON, 'std_msgs/msg/Float64', COMMAND_PUB_QOS, ('monitor',), False),
    _spec(Topics.FLAG, 'std_msgs/msg/UInt8', COMMAND_PUB_QOS, ('monitor',), False),
    _spec(Topics.MONITOR_STAMPED, _JS, COMMAND_PUB_QOS, ('monitor',)),
    _spec(Topics.DISTURBANCE, _JS, COMMAND_PUB_QOS, ('monitor',)),
    _spec(Topics.RESIDUAL_FLAG, 'std_msgs/msg/UInt8', COMMAND_PUB_QOS, ('monitor',), False),
    _spec(Topics.ISOLATION, 'diagnostic_msgs/msg/DiagnosticStatus', ISOLATION_QOS,
          ('monitor',), False),
    _spec(Topics.APPLIED_TORQUE, _JS, COMMAND_PUB_QOS, ('plant',)),
    _spec(Topics.EVENTS, 'std_msgs/msg/String', EVENTS_QOS, ('plant', 'injector'), False),
    _spec(Topics.MARKERS, 'visualization_msgs/msg/MarkerArray', MARKERS_QOS, ('markers',),
          False),
)
TOPICS = collections.OrderedDict((spec.name, spec) for spec in (
    *_FULL,
    *(spec._replace(name=VIZ_TOPICS[spec.name], layout=LAYOUTS.get(VIZ_TOPICS[spec.name]))
      for spec in _FULL if spec.name in VIZ_TOPICS),
    _spec(Topics.DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray', DIAGNOSTICS_QOS,
          ('plant', 'observer', 'controller', 'monitor', 'injector', 'recorder')),
))

_NAME = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*$')


def normalize_namespace(namespace, what='namespace', error=ValueError, allow_root=True):
    """
    Return ``namespace`` as an absolute ROS namespace without a trailing slash.

    The one validator of namespaces (``flexarm-run --namespace``,
    ``flexarm-replay --namespace``, the bag tools).

    Parameters
    ----------
    namespace : str
        ``'flexarm'``, ``'/flexarm'``, ``'/a/b/'``; ``''`` or ``'/'`` is the root.
    what : str
        How to name it in an error.
    error : type
        Exception class raised (a ValueError subclass).
    allow_root : bool
        Whether the root (``''``) is accepted.

    Returns
    -------
    str
        ``'/flexarm'``, ``'/a/b'``; ``''`` for the root.

    Raises
    ------
    ValueError
        ``error``, if a part is not a valid ROS name (letters, digits and ``_``,
        not starting with a digit), or the root when it is not allowed.

    """
    if not isinstance(namespace, str):
        raise error(f'{what}: expected a string, got {namespace!r}')
    text = namespace.strip().strip('/')
    if not text and not allow_root:
        raise error(f'{what}: expected a non-empty namespace, got {namespace!r}')
    parts = text.split('/') if text else []
    for part in parts:
        if not _NAME.match(part):
            raise error(f'{what}: {namespace!r} is not a valid ROS namespace (letters, '
                        f'digits and _ per part, not starting with a digit)')
    return ''.join('/' + p for p in parts)


def ros_namespace(namespace, what='--namespace', error=ValueError):
    """Return ``'/a/b'`` for ``'a/b'``, ``'/a/b'`` or ``'/a/b/'``; the root is an error."""
    return normalize_namespace(namespace, what, error, allow_root=False)


def full_topic(topic, namespace):
    """Full name of a graph topic in ``namespace`` (absolute topics stay as they are)."""
    if topic.startswith('/'):
        return topic
    return f'{normalize_namespace(namespace)}/{topic}'
