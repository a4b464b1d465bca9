"""
What the orchestrator starts: the table of its nodes, their parameters and command lines.

:data:`NODES` lists every node ``flexarm-run`` can start, in start order, with
its module (run as ``python -m``), its node class (built on the
orchestrator's executor in process), its console script (``ros2 run
flexarm_ros <script>``), its scheduling niceness and where its parameters come
from. :func:`run_parameters` turns a scenario into the per-node parameters
of a run, :func:`graph_node_names` picks the nodes of the graph in start
order, :func:`node_command` builds the command line of one node process and
:func:`ros_environment` its environment.
"""

import dataclasses
import importlib
import os
import sys

from flexarm_ros.contract.topics import ros_namespace
from flexarm_ros.nodes.common import NODE_NAMES, scenario_parameters

__all__ = [
    'CLOCK_MODES',
    'LAST_NODE',
    'MODES',
    'NICENESS',
    'NODES',
    'NodeSpec',
    'OrchestratorError',
    'RECORDER',
    'check_node_names',
    'graph_node_names',
    'node_class',
    'node_command',
    'normalize_namespace',
    'ros_environment',
    'run_parameters',
]

#: How the nodes run: one process each, or all in the orchestrator's process.
MODES = ('processes', 'in-process')
#: The plant's stepping modes.
CLOCK_MODES = ('lockstep', 'realtime')


class OrchestratorError(RuntimeError):
    """The graph could not be started or run (a node died, a timeout, bad settings)."""


@dataclasses.dataclass(frozen=True)
class NodeSpec:
    """
    One node the orchestrator starts.

    Attributes
    ----------
    name : str
        Node name (also its key in the parameter file).
    module : str
        Module of the node: a process runs ``python -m <module>``.
    class_name : str
        The node class in ``module``, built in process.
    script : str
        Its console script (``ros2 run flexarm_ros <script>``).
    niceness : int
        Scheduling niceness of its process: the loop (plant -> observer ->
        controller) has a deadline every sample in realtime; the monitor, the
        injector and the recorder only have to keep up on average (deep
        input histories), so under CPU contention they yield.
    params : str
        Where its parameters come from.

    """

    name: str
    module: str
    class_name: str
    script: str
    niceness: int
    params: str


#: The nodes of ``flexarm-run``, the graph's in start order (the recorder,
#: when recording, is started before them all).
NODES = {spec.name: spec for spec in (
    NodeSpec('plant', 'flexarm_ros.nodes.plant', 'PlantNode', 'plant', 0,
             'scenario_parameters: model, sensors, events, initial state, dt, duration; '
             'autostart off and start_delay >= start_timeout (run_parameters)'),
    NodeSpec('monitor', 'flexarm_ros.nodes.monitor', 'MonitorNode', 'monitor', 5,
             'scenario_parameters: monitor threshold and dwell'),
    NodeSpec('observer', 'flexarm_ros.nodes.observer', 'ObserverNode', 'observer', 0,
             'scenario_parameters: model, gains, observer settings, initial estimate'),
    NodeSpec('injector', 'flexarm_ros.nodes.injector', 'InjectorNode', 'injector', 10,
             'its defaults (RunOptions.node_params only)'),
    NodeSpec('markers', 'flexarm_ros.nodes.markers', 'MarkersNode', 'markers', 10,
             "the plant's model.* (RunOptions.markers; run_parameters)"),
    NodeSpec('controller', 'flexarm_ros.nodes.controller', 'ControllerNode', 'controller', 0,
             'scenario_parameters: gains and reference'),
    NodeSpec('recorder', 'flexarm_ros.nodes.recorder', 'RecorderNode', 'recorder', 10,
             'recording.Recording: path, use_sim_time, the scenario YAML, '
             'RunOptions.record_params'),
)}
#: The recording node (:mod:`flexarm_ros.nodes.recorder`), started before the others.
RECORDER = 'recorder'
#: The node started last (it closes the loop; see :func:`graph_node_names`).
LAST_NODE = 'controller'
#: Niceness of the node processes off the loop's critical path (from :data:`NODES`).
NICENESS = {spec.name: spec.niceness for spec in NODES.values() if spec.niceness}
#: The graph's nodes always started, whatever the scenario's parameters name.
_ALWAYS = ('injector',)


def normalize_namespace(namespace):
    """Return ``'/ns'`` for ``'ns'``, ``'/ns'`` or ``'/ns/'``; raise ``ValueError`` if invalid."""
    return ros_namespace(namespace)


def ros_environment(domain_id=None, environ=None):
    """
    Environment of the node processes: the domain and localhost discovery.

    Parameters
    ----------
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` to set (0..232); None keeps the inherited one.
    environ : mapping, optional
        Base environment; default ``os.environ``.

    Returns
    -------
    dict
        A copy with ``ROS_DOMAIN_ID`` (when given), ``ROS_AUTOMATIC_DISCOVERY_RANGE``
        set to ``LOCALHOST`` unless already set, and ``PYTHONUNBUFFERED=1``.

    """
    env = dict(os.environ if environ is None else environ)
    if domain_id is not None:
        domain_id = int(domain_id)
        if not 0 <= domain_id <= 232:
            raise ValueError(f'--domain-id: expected 0..232, got {domain_id}')
        env['ROS_DOMAIN_ID'] = str(domain_id)
    if not env.get('ROS_AUTOMATIC_DISCOVERY_RANGE'):
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


def check_node_names(names, what='node_params'):
    """Raise ``ValueError`` naming ``what`` for a name not among the graph's :data:`NODES`."""
    graph = [name for name in NODES if name != RECORDER]
    unknown = [name for name in names if name not in graph]
    if unknown:
        raise ValueError(f'{what}: unknown node {unknown[0]!r} (expected one of '
                         f'{", ".join(graph)})')


def run_parameters(scenario, clock_mode, integrator, start_timeout, node_params=None,
                   markers=True):
    """
    Per-node parameters of a run of ``scenario`` on the graph.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
        The run.
    clock_mode, integrator : str
        The plant's stepping mode and integrator.
    start_timeout : float
        Wall time the orchestrator gives the nodes to come up [s].
    node_params : dict, optional
        ``{node: {parameter: value}}`` merged over the scenario's parameters.
    markers : bool
        Also start the ``markers`` node (the arm for Foxglove and RViz), with
        the plant's model.

    Returns
    -------
    dict
        ``{node: {parameter: value}}`` of :func:`scenario_parameters`, with
        the plant waiting for its ``~/start`` (``autostart`` off), called once
        every node is connected, and its ``start_delay`` raised to
        ``start_timeout``: within it, ``~/start`` does not take an
        unconnected loop.

    """
    per_node = scenario_parameters(scenario, clock_mode, integrator)
    plant = per_node.setdefault('plant', {})
    plant['autostart'] = False
    plant['start_delay'] = max(float(plant.get('start_delay', 0.0)), float(start_timeout))
    if markers:
        per_node['markers'] = {k: v for k, v in plant.items() if k.startswith('model.')}
    for node, params in (node_params or {}).items():
        per_node.setdefault(node, {}).update(params)
    return per_node


def graph_node_names(per_node=None):
    """
    Names of the nodes to start, in start order (the controller last).

    The controller closes the loop. :class:`~flexarm_ros.orchestrator.GraphRun`
    starts them all at once (the plant waits for its ``~/start``, so the
    order does not decide who sees sample 0); a plant with ``autostart``
    would start once a ``torque_command`` publisher is matched, and starting
    the controller last keeps the other nodes from missing the first samples.

    Parameters
    ----------
    per_node : dict, optional
        ``{node: params}`` of :func:`run_parameters`; its nodes are started,
        plus the injector. Default the scenario's nodes.

    Returns
    -------
    list of str
        In the order of :data:`NODES`.

    Raises
    ------
    ValueError
        For a node that is not in :data:`NODES`.

    """
    if per_node is None:
        per_node = dict.fromkeys(NODE_NAMES)
    check_node_names(per_node)
    return [name for name in NODES
            if name != RECORDER and (name in per_node or name in _ALWAYS)]


def node_command(name, params_file, namespace, python=None):
    """Command line of one node process: ``python -m <module> --ros-args ...``."""
    return [python or sys.executable, '-m', NODES[name].module, '--ros-args',
            '--params-file', os.fspath(params_file), '-r', f'__ns:={namespace}']


def node_class(name):
    """Return the node class of :data:`NODES` ``[name]`` (its module imported on demand)."""
    spec = NODES[name]
    return getattr(importlib.import_module(spec.module), spec.class_name)
