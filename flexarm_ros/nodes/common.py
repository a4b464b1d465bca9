"""
What the nodes of the suite share, re-exported from the modules that hold it.

- topics, QoS, stamps and messages: the graph contract (:mod:`flexarm_ros.contract`);
- the base node :class:`FlexarmNode`, :class:`ViewerCopy` and :func:`steady_clock`: :mod:`.base`;
- parameters from the schema (:class:`ParamSpec`, :func:`node_specs`): :mod:`.params`;
- the plant's ``events`` parameter (:func:`parse_events`): :mod:`.events`;
- the parameter files of a scenario (:func:`scenario_parameters`,
  :func:`write_params_file`): :mod:`.paramfile`;
- executors and the executables' main loop (:func:`run`): :mod:`.executors`.

Importing it applies the suite's Fast DDS profile (:mod:`.base`).
"""

from flexarm_ros.contract.dds import DDS_PROFILE_ENV, DDS_PROFILE_XML, use_dds_profile
from flexarm_ros.contract.messages import joint_state, joint_values, JointStateMessage
from flexarm_ros.contract.stamps import (
    index_from_ns, ns_from_stamp, stamp_from_ns, stamp_ns, time_from_ns, time_from_stamp)
from flexarm_ros.contract.topics import (
    CLOCK_QOS, COMMAND_PUB_QOS, COMMAND_QOS, DEEP_SENSOR_QOS, DIAGNOSTICS_QOS, EVENTS_QOS,
    JOINTS, NAMESPACE, ros_namespace, SENSOR_QOS, STATE_NAMES, TIP_NAME, Topics)
from flexarm_ros.nodes.base import FlexarmNode, steady_clock, ViewerCopy
from flexarm_ros.nodes.events import parse_events
from flexarm_ros.nodes.executors import (
    DEFAULT_NODE_EXECUTOR, EXECUTOR_ENV, make_node_executor, node_executor_name,
    NODE_EXECUTORS, run, SPIN_PERIOD, spin_until_shutdown)
from flexarm_ros.nodes.paramfile import NODE_NAMES, scenario_parameters, write_params_file
from flexarm_ros.nodes.params import check_model, model_values, node_specs, ParamSpec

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
    'SPIN_PERIOD',
    'STATE_NAMES',
    'TIP_NAME',
    'Topics',
    'ViewerCopy',
    'check_model',
    'index_from_ns',
    'joint_state',
    'joint_values',
    'make_node_executor',
    'model_values',
    'node_executor_name',
    'node_specs',
    'ns_from_stamp',
    'parse_events',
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
