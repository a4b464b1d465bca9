"""A run's settings (:class:`RunOptions`) and its outcome (:class:`RunResult`)."""

import dataclasses
import math

from flexarm_ros.contract.topics import NAMESPACE
from flexarm_ros.orchestrator.graph import (
    check_node_names, CLOCK_MODES, MODES, normalize_namespace, ros_environment)
from flexarm_ros.orchestrator.recording import check_record_path
from flexarm_ros.orchestrator.spin import DEFAULT_EXECUTOR, EXECUTORS

__all__ = ['RunOptions', 'RunResult', 'default_timeout']


def default_timeout(scenario, clock_mode='lockstep'):
    """Wall-clock limit of a run [s]: generous for lockstep (the graph may run at 0.1x)."""
    if clock_mode == 'realtime':
        return scenario.duration + 120.0
    return 120.0 + 20.0 * scenario.duration


@dataclasses.dataclass
class RunOptions:
    """
    How :class:`GraphRun` runs a scenario.

    Attributes
    ----------
    mode : {'processes', 'in-process'}
        One process per node, or every node on the orchestrator's executor.
    executor : str
        A key of :data:`EXECUTORS`: the executor of the in-process graph and
        of the collector.
    clock_mode : {'lockstep', 'realtime'}
        The plant's ``clock_mode``.
    integrator : {'rk4', 'euler'}
        The plant's integrator.
    namespace : str
        Namespace of the nodes.
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` of the run; None keeps the environment's.
    timeout : float, optional
        Wall-clock limit of the whole run [s]; None for :func:`default_timeout`.
    start_timeout : float
        Wall time for the nodes to come up [s].
    stop_timeout : float
        Wall time a node process gets to exit after SIGINT, then after
        SIGTERM [s], before SIGKILL.
    node_params : dict
        ``{node: {parameter: value}}`` merged over the scenario's parameters
        (e.g. ``{'plant': {'step_timeout': 0.2}}``).
    collect : bool
        Record the series; False subscribes to ``/diagnostics`` only (benchmarks).
    output : file-like, optional
        Where node output lines go (prefixed ``[name]``); None drops them.
    python : str, optional
        Interpreter of the node processes; default ``sys.executable``.
    record : str, optional
        Record every topic of the graph into this ``.mcap`` file (the
        ``recorder`` node, started before the plant steps, stopped once the
        samples are in); None records nothing.
    record_overwrite : bool
        The recording may replace an existing file.
    record_params : dict
        Recorder parameters merged over the orchestrator's (``compression``,
        ``chunk_size``, ``queue_size``...).
    markers : bool
        Start the ``markers`` node (:mod:`flexarm_ros.nodes.markers`, the
        arm for Foxglove and RViz) with the plant's model.

    """

    mode: str = 'processes'
    executor: str = DEFAULT_EXECUTOR
    clock_mode: str = 'lockstep'
    integrator: str = 'rk4'
    namespace: str = NAMESPACE
    domain_id: object = None
    timeout: object = None
    start_timeout: float = 60.0
    stop_timeout: float = 5.0
    node_params: dict = dataclasses.field(default_factory=dict)
    collect: bool = True
    output: object = None
    python: object = None
    record: object = None
    record_overwrite: bool = False
    record_params: dict = dataclasses.field(default_factory=dict)
    markers: bool = True

    def check(self):
        """Raise ``ValueError`` on an invalid option."""
        if self.mode not in MODES:
            raise ValueError(f'mode: expected one of {", ".join(MODES)}, got {self.mode!r}')
        if self.executor not in EXECUTORS:
            raise ValueError(f'executor: expected one of {", ".join(EXECUTORS)}, '
                             f'got {self.executor!r}')
        if self.clock_mode not in CLOCK_MODES:
            raise ValueError(f'clock_mode: expected one of {", ".join(CLOCK_MODES)}, '
                             f'got {self.clock_mode!r}')
        if self.timeout is not None and not (self.timeout > 0 and math.isfinite(self.timeout)):
            raise ValueError(f'--timeout: expected a finite number > 0 [s], got {self.timeout!r}')
        normalize_namespace(self.namespace)
        ros_environment(self.domain_id, {})
        check_node_names(self.node_params)
        if self.record is not None:
            check_record_path(self.record, self.record_overwrite,
                              self.record_params.get('chunk_size'))


@dataclasses.dataclass
class RunResult:
    """
    What one run of the graph gave.

    Attributes
    ----------
    status : str
        ``'ok'``, ``'timeout'``, ``'failed'`` (a node died, the plant
        diverged, the graph did not start) or ``'interrupted'``.
    error : str or None
        What went wrong.
    series : dict of numpy.ndarray
        Keyed as :data:`~flexarm_ros.core.simulator.SERIES`, one row per
        sample that ran (all ``n_steps`` on success).
    died : list of tuple
        ``(node, exit code)`` of node processes that exited unasked.
    exit_codes : dict
        ``{node: exit code}`` after the shutdown (processes mode).
    plant_status : dict
        The key-values of the plant's last ``/diagnostics`` status
        (``step_timeouts``, ``commands_missed``...), as strings.
    graph : dict
        Facts for the summary: mode, executor, clock mode, namespace, domain,
        node names, step timeouts, missing samples, wall times, throughput.
    signum : int or None
        The signal of an ``'interrupted'`` run.
    events : list or None
        The run's faults and collisions as ``sim/events`` announced them (the
        scenario's and those injected at run time); None without collection.

    """

    status: str
    error: object
    series: dict
    died: list
    exit_codes: dict
    plant_status: dict
    graph: dict
    signum: object = None
    events: object = None
