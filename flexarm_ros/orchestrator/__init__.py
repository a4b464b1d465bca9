"""
Run a scenario on the node graph and collect its series (``flexarm-run``).

:func:`run_graph` starts the nodes, steps the plant, collects every sample
and returns a :class:`RunResult` whose series are those of the offline
simulator. The parts, each a module to read on its own:

- :mod:`~flexarm_ros.orchestrator.graph`: the table of the nodes it starts
  (:data:`NODES`: module, node class, console script, niceness, where the
  parameters come from), their parameters, command lines and environment;
- :mod:`~flexarm_ros.orchestrator.processes`: process supervision
  (:class:`NodeProcess`, :func:`stop_processes`, the parent-death signal);
- :mod:`~flexarm_ros.orchestrator.forked`: node processes forked from a
  fork server (:mod:`flexarm_ros.forkserver`), which has imported numba and
  the numeric core once, instead of started from scratch;
- :mod:`~flexarm_ros.orchestrator.spin`: the orchestrator's context,
  executor (:data:`EXECUTORS`) and spin thread;
- :mod:`~flexarm_ros.orchestrator.collection`: the :class:`Collector` node
  that files every sample by step and assembles the series;
- :mod:`~flexarm_ros.orchestrator.recording`: the recorder's lifecycle in a
  run and :func:`check_record_path`;
- :mod:`~flexarm_ros.orchestrator.options`: :class:`RunOptions` and
  :class:`RunResult`;
- :mod:`~flexarm_ros.orchestrator.run`: :class:`GraphRun`, which composes
  them, :func:`run_graph` and the interrupt handling.
"""

from flexarm_ros.orchestrator.collection import align_unstamped, COLLECTED, Collector
from flexarm_ros.orchestrator.graph import (
    CLOCK_MODES, graph_node_names, LAST_NODE, MODES, NICENESS, node_class, node_command,
    NODES, NodeSpec, normalize_namespace, OrchestratorError, RECORDER, ros_environment,
    run_parameters)
from flexarm_ros.orchestrator.options import default_timeout, RunOptions, RunResult
from flexarm_ros.orchestrator.processes import NodeProcess, stop_processes
from flexarm_ros.orchestrator.recording import check_record_path, Recording
from flexarm_ros.orchestrator.run import GraphRun, interrupt_on_signals, Interrupted, run_graph
from flexarm_ros.orchestrator.spin import DEFAULT_EXECUTOR, EXECUTORS, make_executor, Spinner

__all__ = [
    'CLOCK_MODES',
    'COLLECTED',
    'Collector',
    'DEFAULT_EXECUTOR',
    'EXECUTORS',
    'GraphRun',
    'Interrupted',
    'LAST_NODE',
    'MODES',
    'NICENESS',
    'NODES',
    'NodeProcess',
    'NodeSpec',
    'OrchestratorError',
    'RECORDER',
    'Recording',
    'RunOptions',
    'RunResult',
    'Spinner',
    'align_unstamped',
    'check_record_path',
    'default_timeout',
    'graph_node_names',
    'interrupt_on_signals',
    'make_executor',
    'node_class',
    'node_command',
    'normalize_namespace',
    'ros_environment',
    'run_graph',
    'run_parameters',
    'stop_processes',
]
