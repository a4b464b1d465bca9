"""
Run a scenario on the node graph: node processes (or one executor), a collector, the run loop.

:class:`GraphRun` starts the nodes of :data:`~flexarm_ros.nodes.common.NODE_NAMES`
(and ``injector`` when :mod:`flexarm_ros.nodes.injector` exists) with the
per-node parameters of
:func:`~flexarm_ros.nodes.common.scenario_parameters` written to one
parameter file: each as its own process (``python -m flexarm_ros.nodes.<name>
--ros-args --params-file P -r __ns:=/NS``, :class:`NodeProcess`) or, in
process, all on one executor (:data:`EXECUTORS`). Its :class:`Collector`
node, in the orchestrator's process, subscribes to the graph's topics and
files every sample under the step ``k`` recovered from its stamp;
:meth:`Collector.series` turns that into the dict of
:data:`~flexarm_ros.core.simulator.SERIES` the offline simulator returns, so
that :func:`~flexarm_ros.core.metrics.summarize` reads either.

Start: the collector, then the nodes, the plant with ``autostart: false``
(it publishes ``/clock`` 0 and takes no step); once the collector sees every
node's publishers (and the graph their subscriptions), the orchestrator calls
the plant's ``~/start`` (:meth:`GraphRun.start_plant`), again while the plant
refuses because its own view of the loop is not connected yet, so that no
subscriber misses sample 0. The plant's ``start_delay`` is raised to
``start_timeout``: it does not take ``~/start`` with an unconnected loop
before the orchestrator gives up. The run ends when the plant reports ``run
complete`` on ``/diagnostics`` and the samples are in (or all ``n_steps``
samples are in), when a node process dies, or after the wall-clock timeout.
Shutdown sends SIGINT to the node processes, waits, then SIGTERM and SIGKILL.

``epsilon`` and ``flag`` come from ``monitor/stamped``, filed by stamp like
every other sample (the unstamped ``monitor/epsilon`` and ``monitor/flag``
are not needed). What the topics do not carry is derived from what they do,
with the core's functions: ``u_ext`` is the paper-mapped collision torque
at ``x_k`` and ``u_motor`` the applied torque
(``sim/applied_torque``, their sum) minus it; ``lambda_min`` and ``dls`` are
those of the observer step from the collected ``xhat_k`` with ``y_k``, ``u_k``
and ``ref_k`` (the observer publishes them at 1 Hz on ``/diagnostics`` only).

With :attr:`RunOptions.record` the ``recorder`` node
(:mod:`flexarm_ros.nodes.recorder`) records every topic of the graph: started
before the other nodes (a process, or a node of the executor), with
``use_sim_time`` and the scenario's YAML, the plant starts only once it has a
subscription to every topic of the graph (:meth:`GraphRun.unrecorded_topics`),
so that step 0 is in the file; it is stopped with SIGINT after the graph's
processes, so that it takes what is still in flight, and closes the file with
its summary. A recorder that dies does not stop the run: ``recording`` in the
graph facts says what happened.
"""

import collections
import ctypes
import dataclasses
import importlib
import importlib.util
import inspect
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
import yaml

from flexarm_ros.bag.series import events_from_messages
from flexarm_ros.contract.codec import decode_clock, MessageError
from flexarm_ros.contract.diagnostics import status_name
from flexarm_ros.contract.stamps import index_from_ns
from flexarm_ros.contract.topics import (
    CLOCK_QOS, COMMAND_QOS, DIAGNOSTICS_QOS, EVENTS_QOS, LAYOUTS, NAMESPACE, ros_namespace,
    SENSOR_QOS, Topics)
from flexarm_ros.core.observer import FIELDS, observer_step
from flexarm_ros.core.perturbations import perturbations_from_events, split_applied_torque
from flexarm_ros.core.simulator import SERIES
from flexarm_ros.nodes.common import NODE_NAMES, scenario_parameters, write_params_file
from flexarm_ros.nodes.drain import Drained, DrainedSubscriptions, take_all

__all__ = [
    'CLOCK_MODES',
    'COLLECTED',
    'Collector',
    'DEFAULT_EXECUTOR',
    'EXECUTORS',
    'GraphRun',
    'Interrupted',
    'LAST_NODE',
    'RECORDER',
    'MODES',
    'NodeProcess',
    'OrchestratorError',
    'RunOptions',
    'RunResult',
    'align_unstamped',
    'available_executors',
    'check_record_path',
    'default_timeout',
    'graph_node_names',
    'injector_available',
    'interrupt_on_signals',
    'make_executor',
    'node_class',
    'node_command',
    'normalize_namespace',
    'ros_environment',
    'run_graph',
    'stop_processes',
]

#: How the nodes run: one process each, or all in the orchestrator's process.
MODES = ('processes', 'in-process')
#: The plant's stepping modes.
CLOCK_MODES = ('lockstep', 'realtime')
#: Module of the optional event injector node.
INJECTOR_MODULE = 'flexarm_ros.nodes.injector'
#: The node started last (it closes the loop; see graph_node_names).
LAST_NODE = 'controller'
#: The recording node (:mod:`flexarm_ros.nodes.recorder`), started before the others.
RECORDER = 'recorder'
#: Scheduling niceness of the node processes off the loop's critical path: the
#: loop (plant -> observer -> controller) has a deadline every sample in
#: realtime, the monitor, the injector and the recorder only have to keep up
#: on average (deep input histories), so under CPU contention they yield.
NICENESS = {'monitor': 5, 'injector': 10, RECORDER: 10, 'markers': 10}
#: Wall time the recorder gets after SIGINT to drain its queue and close the file [s].
_RECORDER_STOP = 30.0
#: In process, at the stop: the recorder takes messages until its count rests this long [s],
_RECORDER_REST = 0.2
#: ... or at most this long [s].
_RECORDER_CATCH_UP = 3.0


def _events_executor():
    try:
        from rclpy.experimental.events_executor import EventsExecutor
    except ImportError:
        return None
    return EventsExecutor


def _executor_table():
    table = {
        'single': lambda context: SingleThreadedExecutor(context=context),
        'multi': lambda context: MultiThreadedExecutor(context=context),
    }
    events = _events_executor()
    if events is not None:
        table['events'] = lambda context: events(context=context)
    return table


#: Executor factories by name: ``single`` (SingleThreadedExecutor), ``multi``
#: (MultiThreadedExecutor) and, when rclpy has it, ``events`` (the
#: experimental EventsExecutor).
EXECUTORS = _executor_table()
#: Executor of the in-process graph and of the collector: the fastest of
#: :data:`EXECUTORS` measured by ``bench/bench_graph.py``.
DEFAULT_EXECUTOR = 'events' if 'events' in EXECUTORS else 'single'

#: Topics of the collector: key -> (message type, topic, contract QoS).
COLLECTED = {
    'x': (JointState, Topics.SIM_STATE, SENSOR_QOS),
    'xhat': (JointState, Topics.ESTIMATED_STATE, SENSOR_QOS),
    'enc': (JointState, Topics.ENCODERS, SENSOR_QOS),
    'tip': (JointState, Topics.TIP_DEFLECTION_STAMPED, SENSOR_QOS),
    'u': (JointState, Topics.TORQUE_COMMAND, COMMAND_QOS),
    'ref': (JointState, Topics.REFERENCE, COMMAND_QOS),
    'applied': (JointState, Topics.APPLIED_TORQUE, COMMAND_QOS),
    'monitor': (JointState, Topics.MONITOR_STAMPED, COMMAND_QOS),
}
#: Keys whose publishers the collector waits for before the plant starts.
_READY_KEYS = ('x', 'enc', 'tip', 'applied', 'xhat', 'u', 'ref', 'monitor')
#: The node publishing each collected key.
_PUBLISHER = {'x': 'plant', 'enc': 'plant', 'tip': 'plant', 'applied': 'plant',
              'xhat': 'observer', 'u': 'controller', 'ref': 'controller', 'monitor': 'monitor'}
#: Sampled keys whose every step is expected.
_STAMPED_KEYS = ('x', 'xhat', 'enc', 'tip', 'u', 'ref', 'applied', 'monitor')
#: Period of the collector's batches (:meth:`Collector.drain`) [s].
DRAIN_PERIOD = 0.01
#: Wall time to wait for the last samples once the plant reports completion [s].
_GRACE = 3.0
_POLL = 0.01
#: Wall time between the collector seeing every node and the plant's ``~/start`` [s].
_SETTLE = 0.5
#: Wall time between two ``~/start`` calls the plant refused [s].
_START_RETRY = 0.1
_SPIN_TIMEOUT = 0.05


class OrchestratorError(RuntimeError):
    """The graph could not be started or run (a node died, a timeout, bad settings)."""


# ----------------------------------------------------------------------------
# Settings.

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


def injector_available():
    """Whether :mod:`flexarm_ros.nodes.injector` exists."""
    try:
        return importlib.util.find_spec(INJECTOR_MODULE) is not None
    except (ImportError, ValueError):
        return False


def graph_node_names(per_node=None):
    """
    Names of the nodes to start, in start order (the controller last).

    The controller closes the loop. :class:`GraphRun` starts them all at once
    (the plant waits for its ``~/start``, so the order does not decide who
    sees sample 0); a plant with ``autostart`` would start once a
    ``torque_command`` publisher is matched, and starting the controller last
    keeps the other nodes from missing the first samples.

    Parameters
    ----------
    per_node : dict, optional
        ``{node: params}`` of :func:`scenario_parameters`; its nodes are
        started, plus ``injector`` when its module exists.

    Returns
    -------
    list of str

    """
    names = list(per_node) if per_node is not None else list(NODE_NAMES)
    if 'injector' not in names and injector_available():
        names.append('injector')
    first = [n for n in ('plant', 'monitor', 'observer', 'controller')
             if n in names and n != LAST_NODE]
    rest = [n for n in names if n not in first and n != LAST_NODE]
    return first + rest + ([LAST_NODE] if LAST_NODE in names else [])


def node_command(name, params_file, namespace, python=None):
    """Command line of one node process."""
    return [python or sys.executable, '-m', f'flexarm_ros.nodes.{name}', '--ros-args',
            '--params-file', os.fspath(params_file), '-r', f'__ns:={namespace}']


def node_class(name):
    """Return the node class (a ``FlexarmNode`` subclass) of ``flexarm_ros.nodes.<name>``."""
    from flexarm_ros.nodes.common import FlexarmNode
    module = importlib.import_module(f'flexarm_ros.nodes.{name}')
    found = [obj for _, obj in inspect.getmembers(module, inspect.isclass)
             if issubclass(obj, FlexarmNode) and obj is not FlexarmNode
             and obj.__module__ == module.__name__]
    if len(found) != 1:
        raise OrchestratorError(f'flexarm_ros.nodes.{name}: expected one node class, found '
                                f'{[c.__name__ for c in found]}')
    return found[0]


def available_executors():
    """Names of :data:`EXECUTORS`."""
    return tuple(EXECUTORS)


def make_executor(name, context):
    """Build the executor ``name`` of :data:`EXECUTORS` on ``context``."""
    try:
        factory = EXECUTORS[name]
    except KeyError:
        raise ValueError(f'executor: expected one of {", ".join(EXECUTORS)}, '
                         f'got {name!r}') from None
    return factory(context)


def check_record_path(path, overwrite=False, chunk_size=None):
    """
    Check that a recording can be written to ``path``; return its absolute path.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.mcap`` file.
    overwrite : bool
        An existing file may be replaced.
    chunk_size : int, optional
        The recorder's chunk size (the free space needed is a few chunks);
        default :data:`flexarm_ros.bag.DEFAULT_CHUNK_SIZE`.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        Naming ``--record`` and the reason: not a ``.mcap`` name, a directory,
        a missing or unwritable directory, an existing file (without
        ``overwrite``), not enough free space.

    """
    from flexarm_ros.bag.writer import DEFAULT_CHUNK_SIZE, MIN_FREE_CHUNKS
    text = os.fspath(path)
    full = os.path.abspath(os.path.expanduser(text)) if text else ''
    if os.path.splitext(full)[1].lower() != '.mcap':
        raise ValueError(f'--record: expected a .mcap file, got {text!r}')
    if os.path.isdir(full):
        raise ValueError(f'--record: {text!r} is a directory')
    parent = os.path.dirname(full)
    if not os.path.isdir(parent):
        raise ValueError(f'--record: directory {parent!r} does not exist')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f'--record: directory {parent!r} is not writable')
    if os.path.lexists(full):
        if not overwrite:
            raise ValueError(f'--record: {text!r} exists')
        if not os.path.isfile(full) or not os.access(full, os.W_OK):
            raise ValueError(f'--record: {text!r} exists and cannot be replaced')
    needed = MIN_FREE_CHUNKS * int(chunk_size or DEFAULT_CHUNK_SIZE)
    free = shutil.disk_usage(parent).free
    if free < needed:
        raise ValueError(f'--record: only {free} bytes free in {parent!r}, need at least '
                         f'{needed}')
    return full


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
        arm for Foxglove and RViz) with the scenario's model.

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


# ----------------------------------------------------------------------------
# Node processes.

_PR_SET_PDEATHSIG = 1


def _die_with_parent():
    """In the child: get SIGTERM when the orchestrator dies (Linux); no-op elsewhere."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _child_setup(niceness):
    """Return the ``preexec_fn`` of a node process: parent-death signal, then niceness."""
    def setup():
        _die_with_parent()
        if niceness:
            try:
                os.nice(niceness)
            except OSError:
                pass
    return setup


def _describe_exit(code):
    if code is None:
        return 'still running'
    if code < 0:
        try:
            return f'exit code {code} ({signal.Signals(-code).name})'
        except ValueError:
            return f'exit code {code}'
    return f'exit code {code}'


class NodeProcess:
    """
    One node as a child process, its output kept (and forwarded, prefixed).

    Parameters
    ----------
    name : str
        Node name (the module ``flexarm_ros.nodes.<name>``).
    command : list of str
    env : dict
    output : file-like, optional
        Where the child's output lines go as ``[name] line``; None keeps them only.
    tail : int
        Output lines kept for error reports.

    """

    def __init__(self, name, command, env, output=None, tail=40, niceness=0):
        self.name = name
        self.niceness = int(niceness)
        self.command = list(command)
        self.env = env
        self.output = output
        self.lines = collections.deque(maxlen=tail)
        self.popen = None
        self.expected_exit = False
        self.starts = 0
        self._reader = None

    def start(self):
        """Start (or restart) the process; returns self."""
        if self.running:
            raise OrchestratorError(f'{self.name}: already running (pid {self.popen.pid})')
        self.expected_exit = False
        kwargs = {}
        if sys.platform.startswith('linux'):
            kwargs['preexec_fn'] = _child_setup(self.niceness)
        self.popen = subprocess.Popen(
            self.command, env=self.env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, start_new_session=True, **kwargs)
        self.starts += 1
        self._reader = threading.Thread(target=self._read, args=(self.popen.stdout,),
                                        name=f'{self.name}-output', daemon=True)
        self._reader.start()
        return self

    def _read(self, stream):
        for raw in iter(stream.readline, b''):
            line = raw.decode('utf-8', 'replace').rstrip('\n')
            self.lines.append(line)
            out = self.output
            if out is not None:
                try:
                    out.write(f'[{self.name}] {line}\n')
                    out.flush()
                except (OSError, ValueError):
                    pass
        stream.close()

    @property
    def pid(self):
        """Process id, or None before the start."""
        return self.popen.pid if self.popen is not None else None

    @property
    def running(self):
        """Whether the process was started and has not exited."""
        return self.popen is not None and self.popen.poll() is None

    @property
    def returncode(self):
        """Exit code (negative: killed by that signal), None while running."""
        return self.popen.poll() if self.popen is not None else None

    @property
    def died(self):
        """Whether the process exited without being asked to."""
        return (self.popen is not None and not self.expected_exit
                and self.popen.poll() is not None)

    def send(self, sig, expected=True):
        """Send ``sig``; ``expected`` marks the exit that follows as asked for."""
        if expected:
            self.expected_exit = True
        if self.running:
            try:
                self.popen.send_signal(sig)
            except ProcessLookupError:
                pass

    def kill(self, sig=signal.SIGKILL, wait=5.0):
        """Kill the process (as a failure would: the exit is expected) and reap it."""
        self.send(sig)
        if self.popen is not None:
            try:
                self.popen.wait(wait)
            except subprocess.TimeoutExpired:
                pass
        return self.returncode

    def wait(self, timeout):
        """Wait at most ``timeout`` s for the exit; returns the exit code or None."""
        if self.popen is None:
            return None
        try:
            return self.popen.wait(max(0.0, timeout))
        except subprocess.TimeoutExpired:
            return None

    def join_output(self, timeout=1.0):
        """Wait for the output reader to see the end of the child's output."""
        if self._reader is not None:
            self._reader.join(timeout)

    def describe(self):
        """``'<name> (pid N): exit code C'``."""
        return f'{self.name} (pid {self.pid}): {_describe_exit(self.returncode)}'


def stop_processes(processes, timeout=5.0):
    """
    Stop node processes: SIGINT, wait; SIGTERM, wait; then SIGKILL.

    Parameters
    ----------
    processes : iterable of NodeProcess
        The processes to stop (those never started are skipped).
    timeout : float
        Wall time each phase waits for all the processes [s].

    Returns
    -------
    dict
        ``{name: exit code}``; also records which phase ended each one in
        ``'_phase'`` of the result (``{name: 'SIGINT' | 'SIGTERM' | 'SIGKILL'
        | 'exited'}``).

    """
    procs = [p for p in processes if p.popen is not None]
    phase = {}
    for proc in procs:
        if not proc.running:
            phase[proc.name] = 'exited'
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [p for p in procs if p.running]
        if not alive:
            break
        for proc in alive:
            proc.send(sig)
        deadline = time.monotonic() + (timeout if sig != signal.SIGKILL else 5.0)
        for proc in alive:
            if proc.wait(deadline - time.monotonic()) is not None:
                phase[proc.name] = sig.name
    for proc in procs:
        proc.join_output()
    codes = {p.name: p.returncode for p in procs}
    codes['_phase'] = phase
    return codes


# ----------------------------------------------------------------------------
# The collector.

def align_unstamped(values, expected, start=0, window=5000, rtol=1e-9, atol=1e-15):
    """
    File unstamped samples under the steps whose recomputed value they equal.

    The monitor publishes ``monitor/epsilon`` without a stamp, one message
    per step it sees, in step order. Walking the messages in arrival order,
    each goes to the first step at or after the previous match (within
    ``window`` steps) whose ``expected`` value (recomputed from stamped data)
    it equals; a step whose expected value is unknown (NaN) takes the
    message when no known step within the window matches.

    Parameters
    ----------
    values : sequence of float
        The messages, in arrival order.
    expected : numpy.ndarray, shape (n,)
        The recomputed value of each step, NaN where unknown.
    start : int
        First candidate step.
    window : int
        Steps searched past the previous match.
    rtol, atol : float
        Tolerance of the comparison.

    Returns
    -------
    numpy.ndarray of int, shape (len(values),)
        The step of each message, -1 for none.

    """
    expected = np.asarray(expected, dtype=float)
    n = expected.shape[0]
    out = np.full(len(values), -1, dtype=np.int64)
    ptr = start
    for j, val in enumerate(values):
        if ptr >= n:
            break
        stop = min(n, ptr + window)
        seg = expected[ptr:stop]
        close = np.abs(seg - val) <= atol + rtol * abs(val)
        hits = np.flatnonzero(close)
        if hits.size:
            k = ptr + int(hits[0])
        elif np.isnan(seg[0]):
            k = ptr
        else:
            continue
        out[j] = k
        ptr = k + 1
    return out


class Collector(DrainedSubscriptions, Node):
    """
    Records the graph's samples by step, and the plant's and monitor's statuses.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
        The run (``n_steps``, ``dt``; the model and events for the derived series).
    namespace : str
        Namespace of the graph.
    context : rclpy.context.Context, optional
    collect : bool
        Subscribe to the series' topics; False listens to ``/diagnostics`` and
        ``/clock`` only.
    depth : int, optional
        History depth of the collector's subscriptions (reliability and
        durability are the contract's): deep, so that a collector that falls
        behind catches up instead of losing samples. Default ``n_steps + 100``
        within 100..10000 (much deeper histories make the matching slow).
    name : str
        Node name.

    Notes
    -----
    ``eps`` and ``flags`` hold the ``monitor/stamped`` answers in arrival
    order; the series files them by stamp. :attr:`start_client` calls the
    plant's ``~/start``.

    """

    def __init__(self, scenario, namespace=NAMESPACE, context=None, collect=True,
                 depth=None, name='collector'):
        super().__init__(name, namespace=normalize_namespace(namespace), context=context,
                         start_parameter_services=False)
        self.scenario = scenario
        self.n = int(scenario.n_steps)
        self.dt = float(scenario.dt)
        self.collect = collect
        self.lock = threading.Lock()
        ns = self.get_namespace().rstrip('/')
        self.plant_status_name = status_name(ns, 'plant')
        self.monitor_status_name = status_name(ns, 'monitor')
        #: ``sim/events`` payloads (JSON texts) in arrival order: the scenario's
        #: initial events and every event the injector added.
        self.event_payloads = []
        n = self.n
        self.data = {
            'x': np.full((n, 8), np.nan), 'xhat': np.full((n, 8), np.nan),
            'enc': np.full((n, 2), np.nan), 'tip': np.full((n, 1), np.nan),
            'u': np.full((n, 2), np.nan), 'ref': np.full((n, 4), np.nan),
            'applied': np.full((n, 2), np.nan), 'monitor': np.full((n, 2), np.nan),
        }
        self.counts = dict.fromkeys(COLLECTED, 0)
        self.out_of_range = 0
        self.unfiled = 0
        self.eps = []
        self.flags = []
        self.last_k = {key: -1 for key in _STAMPED_KEYS}
        self.first_sample_wall = None
        self.last_sample_wall = None
        self.plant_status = {}
        self.plant_level = None
        self.plant_message = None
        self.complete_wall = None
        self.completions = 0
        self.failure = None
        self.step_timeout_reports = 0
        self.monitor_flags = []
        self.monitor_status = {}
        self.clock_count = 0
        self.clock_ns = None
        self.subs = {}
        if depth is None:
            depth = min(max(n + 100, 100), 10_000)
        self.depth = int(depth)
        if collect:
            for key, (msg_type, topic, contract) in COLLECTED.items():
                qos = QoSProfile(history=contract.history, depth=self.depth,
                                 reliability=contract.reliability,
                                 durability=contract.durability)
                self.subs[key] = self.create_subscription(
                    msg_type, topic, Drained(self._callback(key)), qos, raw=True)
            self.subs['events'] = self.create_subscription(
                String, Topics.EVENTS, self.events_callback, EVENTS_QOS)
        self.subs['diag'] = self.create_subscription(
            DiagnosticArray, Topics.DIAGNOSTICS, self.diagnostics_callback,
            QoSProfile(history=DIAGNOSTICS_QOS.history, depth=1000,
                       reliability=DIAGNOSTICS_QOS.reliability,
                       durability=DIAGNOSTICS_QOS.durability))
        self.subs['clock'] = self.create_subscription(
            Clock, Topics.CLOCK, Drained(self.clock_callback), CLOCK_QOS, raw=True)
        self.start_client = self.create_client(Trigger, 'plant/start')

    # ------------------------------------------------------------------ callbacks

    def _callback(self, key):
        """Raw callback of a collected topic: decode with the contract's layout, file by step."""
        layout = LAYOUTS[COLLECTED[key][1]]
        arr = self.data[key]
        n, dt = self.n, self.dt
        counts, last = self.counts, self.last_k
        monitor = key == 'monitor'

        def callback(data):
            counts[key] += 1
            now = time.monotonic()
            if self.first_sample_wall is None:
                self.first_sample_wall = now
            self.last_sample_wall = now
            try:
                ns, values = layout.decode(data)
            except MessageError:  # leave the sample missing
                if monitor:
                    self.unfiled += 1
                return
            k = index_from_ns(ns, dt)
            if monitor:
                self.eps.append(float(values[0]))
                self.flags.append(int(values[1]))
            if not 0 <= k < n:
                self.out_of_range += 1
                if monitor:
                    self.unfiled += 1
                return
            arr[k] = values
            if k > last[key]:
                last[key] = k
        return callback

    def drain(self):
        """
        Take and file every message the sample and ``/clock`` subscriptions hold.

        Those subscriptions are not dispatched per message by the executor
        (:mod:`flexarm_ros.nodes.drain`: at 1 kHz that costs more CPU than the
        loop's nodes); the orchestrator's spin thread calls this every
        :data:`DRAIN_PERIOD`, and once more before the series are read.

        Returns
        -------
        int
            Messages taken.

        """
        count = 0
        for sub in self.subs.values():
            callback = sub.callback
            if isinstance(callback, Drained):
                for data in take_all(sub):
                    callback(data)
                    count += 1
        return count

    def events_callback(self, msg):
        """Keep every ``sim/events`` payload: the ground truth of the run's events."""
        self.event_payloads.append(msg.data)

    def events(self, notes=None):
        """Return the run's faults and collisions from ``sim/events`` (scenario and injected)."""
        return events_from_messages(self.event_payloads, notes)

    def clock_callback(self, data):
        """Count ``/clock`` and keep the latest time."""
        self.clock_count += 1
        try:
            self.clock_ns = decode_clock(data)
        except MessageError:
            pass

    def diagnostics_callback(self, msg):
        """Follow the plant's status (completion, timeouts) and the monitor's flag changes."""
        for status in msg.status:
            if status.name == self.plant_status_name:
                values = {kv.key: kv.value for kv in status.values}
                with self.lock:
                    self.plant_status = values
                    self.plant_level = status.level
                    self.plant_message = status.message
                if status.message == 'run complete':
                    self.completions += 1
                    self.complete_wall = time.monotonic()
                elif status.message.startswith('plant diverged'):
                    self.failure = status.message
                elif status.message == 'step timeout':
                    self.step_timeout_reports += 1
            elif status.name == self.monitor_status_name:
                values = {kv.key: kv.value for kv in status.values}
                self.monitor_status = values
                stamp = msg.header.stamp
                try:
                    self.monitor_flags.append(
                        (stamp.sec * 1_000_000_000 + stamp.nanosec, int(values['flag'])))
                except (KeyError, ValueError):
                    pass

    # ------------------------------------------------------------------ state

    def ready(self, last=None):
        """
        Whether every node but ``last`` reaches the collector.

        The publishers of the nodes but ``last`` on the collected topics are
        matched (without collection: known in the graph), and the graph knows
        the subscriptions of the observer, the controller and the monitor.
        """
        ns = self.get_namespace().rstrip('/')
        keys = [key for key in _READY_KEYS if _PUBLISHER[key] != last]
        if self.collect:
            if not all(self.subs[key].get_publisher_count() >= 1 for key in keys):
                return False
        elif not all(self.count_publishers(f'{ns}/{COLLECTED[key][1]}') >= 1 for key in keys):
            return False
        enc = int(self.collect) + int(last != 'observer') + int(last != 'monitor')
        est = int(last != 'controller') + int(last != 'monitor')
        return (self.count_subscribers(f'{ns}/{Topics.ENCODERS}') >= enc
                and self.count_subscribers(f'{ns}/{Topics.ESTIMATED_ENCODERS}') >= est)

    @property
    def plant_steps(self):
        """The plant's ``k`` in its last status, or -1."""
        try:
            return int(self.plant_status.get('k', -1))
        except ValueError:
            return -1

    @property
    def step_timeouts(self):
        """Lockstep step timeouts counted by the plant (its last status), or None."""
        try:
            return int(self.plant_status['step_timeouts'])
        except (KeyError, ValueError):
            return None

    def missing(self):
        """Missing samples per stamped key (``monitor``: the epsilon/flag answers)."""
        return {key: int(np.count_nonzero(np.isnan(arr[:, 0]))) for key, arr in self.data.items()}

    def all_in(self):
        """Whether every step of every collected topic is in."""
        if not self.collect:
            return False
        return all(self.last_k[key] == self.n - 1
                   and not np.isnan(self.data[key][:, 0]).any() for key in _STAMPED_KEYS)

    def samples_done(self):
        """Count the leading steps the run covers (1 + the last step of ``sim/state``)."""
        return self.last_k['x'] + 1

    # ------------------------------------------------------------------ series

    def series(self, n=None):
        """
        Assemble the series of the first ``n`` steps (default all) as the simulator does.

        Returns
        -------
        dict of numpy.ndarray
            Keyed as :data:`SERIES`; missing samples are NaN (``flag`` holds
            the last known value, ``dls`` False).

        """
        try:
            self.drain()  # what came since the spin thread's last batch
        except Exception:  # noqa: B902 - the context may be gone after the stop
            pass
        n = self.n if n is None else int(n)
        sc = self.scenario
        d = {key: arr[:n].copy() for key, arr in self.data.items()}
        out = {'t': np.arange(n) * self.dt}
        out['x'] = d['x']
        out['xhat'] = d['xhat']
        out['y'] = np.hstack([d['enc'], d['tip']])
        out['u'] = d['u']
        out['ref'] = d['ref']
        events = self.events() if self.event_payloads else list(sc.events)
        rows = perturbations_from_events(events).collision_rows
        out['u_motor'], out['u_ext'], _ = split_applied_torque(d['applied'], d['x'], out['t'],
                                                               rows, sc.model)
        # epsilon and flag: monitor/stamped, filed by stamp
        eps = d['monitor'][:, 0]
        known = ~np.isnan(d['monitor'][:, 1])
        flag = np.zeros(n, dtype=np.int8)
        last = 1
        for k in range(n):  # a step without an answer keeps the last flag
            if known[k]:
                last = int(d['monitor'][k, 1])
            flag[k] = last
        out['epsilon'] = eps
        out['flag'] = flag
        out['lambda_min'], out['dls'] = self._observer_health(d, n)
        return {key: out[key] for key in SERIES}

    def _observer_health(self, d, n):
        """``lambda_min`` and ``dls`` of the observer steps from the collected estimates."""
        sc = self.scenario
        lam = np.full(n, np.nan)
        dls = np.zeros(n, dtype=np.bool_)
        obs = sc.observer
        field = FIELDS[obs.field]
        gamma = np.asarray(obs.gamma, dtype=float)
        kp = np.asarray(sc.controller.kp, dtype=float)
        kd = np.asarray(sc.controller.kd, dtype=float)
        y = np.hstack([d['enc'], d['tip']])
        for k in range(n):
            xh, u, ref = d['xhat'][k], d['u'][k], d['ref'][k]
            if np.isnan(xh[0]) or np.isnan(y[k, 0]) or np.isnan(y[k, 2]) \
                    or np.isnan(u[0]) or np.isnan(ref[0]):
                continue
            _, lam[k], dls[k] = observer_step(xh, y[k], u, ref, self.dt, field, gamma,
                                              float(obs.eta), float(obs.sigma), kp, kd,
                                              sc.model)
        return lam, dls


# ----------------------------------------------------------------------------
# The run.

class GraphRun:
    """
    One run of a scenario on the node graph (processes or in-process), with its collector.

    Use as a context manager, or :meth:`start`, :meth:`wait`, :meth:`stop` and
    :meth:`result`; :func:`run_graph` does all of it.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
    options : RunOptions, optional
    workdir : str, optional
        Where the parameter file goes; default a temporary directory removed by :meth:`stop`.

    """

    def __init__(self, scenario, options=None, workdir=None):
        self.scenario = scenario
        self.options = options or RunOptions()
        self.options.check()
        opts = self.options
        self.namespace = normalize_namespace(opts.namespace)
        self.per_node = scenario_parameters(scenario, opts.clock_mode, opts.integrator)
        # the plant waits for its ~/start (start_plant), called once every node is
        # connected; within start_timeout, ~/start does not take an unconnected loop
        plant = self.per_node.setdefault('plant', {})
        plant['autostart'] = False
        plant['start_delay'] = max(float(plant.get('start_delay', 0.0)),
                                   float(opts.start_timeout))
        if opts.markers:
            self.per_node['markers'] = {k: v for k, v in plant.items() if k.startswith('model.')}
        for node, params in opts.node_params.items():
            self.per_node.setdefault(node, {}).update(params)
        self.names = graph_node_names(self.per_node)
        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix='flexarm-run-')
            workdir = self._tmp.name
        self.workdir = workdir
        self.params_file = write_params_file(
            os.path.join(workdir, 'params.yaml'),
            {name: self.per_node.get(name, {}) for name in self.names}, self.namespace)
        self.env = ros_environment(opts.domain_id)
        self.processes = {}
        self.nodes = {}
        self.context = None
        self.executor = None
        self.collector = None
        self.status = None
        self.error = None
        self.died = []
        self.exit_codes = {}
        self.start_wall = None
        self.plant_start_wall = None
        self.end_wall = None
        self._thread = None
        self._spin_errors = []
        self._stop_spin = threading.Event()
        self._stopped = False
        self.deadline = None
        self._init_recording()

    # ------------------------------------------------------------------ recording

    def _init_recording(self):
        """Write the recorder's parameter file when recording (:attr:`RunOptions.record`)."""
        opts = self.options
        self.recorder = None
        self.recording = None
        self.record_path = None
        self._recorder_died = None
        if opts.record is None:
            return
        self.record_path = check_record_path(opts.record, opts.record_overwrite,
                                             opts.record_params.get('chunk_size'))
        params = {'path': self.record_path, 'use_sim_time': True,
                  'overwrite': bool(opts.record_overwrite),
                  'scenario': yaml.safe_dump(self.scenario.to_dict(), sort_keys=False)}
        params.update(opts.record_params)
        self.recorder_params_file = write_params_file(
            os.path.join(self.workdir, 'recorder.yaml'), {RECORDER: params}, self.namespace)
        self.recording = {'path': self.record_path, 'messages': None, 'topics': None,
                          'complete': False, 'error': None}

    def _start_recorder(self):
        """Start the recorder (a process, or a node of the executor); a failure is reported."""
        if self.record_path is None:
            return
        opts = self.options
        if opts.mode == 'processes':
            self.recorder = NodeProcess(
                RECORDER, node_command(RECORDER, self.recorder_params_file, self.namespace,
                                       opts.python), self.env, opts.output,
                niceness=NICENESS[RECORDER]).start()
            self._note(f'started {RECORDER} (pid {self.recorder.pid}): {self.record_path}')
            return
        try:
            node = node_class(RECORDER)(
                context=self.context,
                cli_args=['--ros-args', '--params-file', self.recorder_params_file, '-r',
                          f'__ns:={self.namespace}'])
        except Exception as exc:  # noqa: B902 - any failure: reported, the run goes on
            self.recording['error'] = f'recorder failed to start: {exc}'
            self._note(self.recording['error'])
            return
        self.recorder = node
        self.nodes[RECORDER] = node
        self.executor.add_node(node)

    def _recorder_failed(self):
        """Return why the recorder stopped recording (it died), or None."""
        rec = self.recorder
        if isinstance(rec, NodeProcess) and rec.died:
            rec.expected_exit = True
            rec.join_output(0.5)
            tail = '\n'.join(list(rec.lines)[-5:])
            return f'recorder died ({_describe_exit(rec.returncode)})' + \
                (f'\n--- last output of {RECORDER}:\n{tail}' if tail else '')
        return None

    def unrecorded_topics(self):
        """
        Topics of the graph the recorder has no subscription to (yet).

        The graph's topics are those under the namespace, ``/clock`` and
        ``/diagnostics`` with a publisher other than the recorder, as the
        collector's graph view shows them; in process, a subscription counts
        once it has matched every publisher.

        Returns
        -------
        list of str

        """
        col = self.collector
        ns = self.namespace

        def is_recorder(info):
            return info.node_name == RECORDER and info.node_namespace == ns
        counts = self.recorder.subscription_counts() if isinstance(self.recorder, Node) \
            else None
        missing = []
        for name, _ in col.get_topic_names_and_types():
            if not (name.startswith(ns + '/') or name in (Topics.CLOCK, Topics.DIAGNOSTICS)):
                continue
            publishers = [i for i in col.get_publishers_info_by_topic(name)
                          if not is_recorder(i)]
            if not publishers:
                continue
            if counts is not None:
                if counts.get(name, 0) < len(col.get_publishers_info_by_topic(name)):
                    missing.append(name)
            elif not any(is_recorder(i) for i in col.get_subscriptions_info_by_topic(name)):
                missing.append(name)
        return missing

    def _wait_recorder(self):
        """Wait until the recorder subscribes to every topic of the graph, so step 0 is in."""
        if self.recorder is None:
            return
        limit = min(self.deadline, time.monotonic() + self.options.start_timeout)
        while True:
            missing = self.unrecorded_topics()
            if not missing:
                return
            failed = self._recorder_failed()
            if failed is None and time.monotonic() >= limit:
                failed = (f'the recorder did not subscribe to {", ".join(missing)} within '
                          f'{self.options.start_timeout:g} s')
            if failed is not None:
                self.recording['error'] = failed
                self._note(f'{failed}; the run goes on without a complete recording')
                return
            self.check()
            time.sleep(_POLL)

    def _stop_recorder(self, phase):
        """
        Stop the recorder in two phases around the stop of the graph's processes.

        ``'before'``: note whether the recorder died; in process, let it take
        what is still in its queues (until its count rests). ``'after'`` (the
        graph's processes are gone, so nothing is in flight any more): SIGINT
        to the recorder process, wait for it to close the file, then force.
        The in-process recorder is destroyed with the other nodes.
        """
        rec = self.recorder
        if rec is None:
            return
        if phase == 'before':
            self._recorder_died = self._recorder_failed()
            if isinstance(rec, Node) and self._thread is not None and self._thread.is_alive():
                limit = time.monotonic() + _RECORDER_CATCH_UP
                last, rest = -1, time.monotonic()
                while time.monotonic() < limit:
                    if rec.received != last:
                        last, rest = rec.received, time.monotonic()
                    elif time.monotonic() - rest >= _RECORDER_REST:
                        break
                    time.sleep(_POLL)
            return
        if not isinstance(rec, NodeProcess):
            return
        rec.send(signal.SIGINT)
        if rec.wait(max(self.options.stop_timeout, _RECORDER_STOP)) is None:
            stop_processes([rec], self.options.stop_timeout)
        rec.join_output()
        self.exit_codes[RECORDER] = rec.returncode
        if self._recorder_died and not self.recording['error']:
            self.recording['error'] = self._recorder_died
        elif rec.returncode != 0 and not self.recording['error']:
            self.recording['error'] = f'recorder exited with {_describe_exit(rec.returncode)}'

    def _finish_recording(self):
        """Read the message and topic counts of the closed recording into :attr:`recording`."""
        if self.recording is None:
            return
        from flexarm_ros.bag import BagError, open_bag
        rec = self.recording
        if isinstance(self.recorder, Node) and self.recorder.failure and not rec['error']:
            rec['error'] = self.recorder.failure
        try:
            with open_bag(self.record_path) as bag:
                rec['messages'], rec['topics'] = bag.message_count, len(bag.topics)
            rec['complete'] = True
        except BagError as exc:
            try:
                with open_bag(self.record_path, allow_truncated=True) as bag:
                    rec['messages'], rec['topics'] = bag.message_count, len(bag.topics)
            except BagError:
                pass
            if not rec['error']:
                rec['error'] = str(exc)

    # ------------------------------------------------------------------ start

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def start(self):
        """
        Start the collector and the nodes, then the plant's stepping; return once it steps.

        Raises
        ------
        OrchestratorError
            When a node dies or the graph does not come up within ``start_timeout``.

        """
        opts = self.options
        self.start_wall = time.monotonic()
        timeout = opts.timeout if opts.timeout is not None else \
            default_timeout(self.scenario, opts.clock_mode)
        self.deadline = self.start_wall + timeout
        self.context = Context()
        kwargs = {'context': self.context,
                  'signal_handler_options': SignalHandlerOptions.NO}
        if opts.mode == 'in-process' and opts.output is None:
            # quiet: the in-process nodes log errors only
            kwargs['args'] = ['flexarm-run', '--ros-args', '--log-level', 'error']
        if opts.domain_id is not None:
            kwargs['domain_id'] = int(opts.domain_id)
        elif os.environ.get('ROS_DOMAIN_ID'):
            kwargs['domain_id'] = int(os.environ['ROS_DOMAIN_ID'])
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE',
                              self.env['ROS_AUTOMATIC_DISCOVERY_RANGE'])
        rclpy.init(**kwargs)
        self.executor = make_executor(opts.executor, self.context)
        self.collector = Collector(self.scenario, self.namespace, self.context,
                                   collect=opts.collect)
        self.executor.add_node(self.collector)
        self._thread = threading.Thread(target=self._spin, name='flexarm-run-spin',
                                        daemon=True)
        self._thread.start()
        self._start_recorder()
        col = self.collector
        for name in self.names:  # the plant takes no step before start_plant()
            self._start_node(name)
        start_limit = min(self.deadline, time.monotonic() + opts.start_timeout)
        self._wait(col.ready, start_limit, f'the nodes {", ".join(self.names)} to come up')
        self._wait_recorder()
        time.sleep(_SETTLE)  # the node-to-node links match like the collector's did
        self.plant_start_wall = time.monotonic()
        start_limit = min(self.deadline, time.monotonic() + opts.start_timeout)
        self.start_plant(start_limit)
        return self

    def start_plant(self, deadline):
        """
        Call the plant's ``~/start`` until it steps (it publishes sample 0, then answers).

        The plant refuses while its own view of the loop is not connected (an
        endpoint it knows of is not matched yet): the call is repeated every
        :data:`_START_RETRY` seconds.

        Parameters
        ----------
        deadline : float
            ``time.monotonic()`` limit.

        Returns
        -------
        str
            The plant's answer (``started ...`` or ``already running ...``).

        Raises
        ------
        OrchestratorError
            ``timed out ...`` with the plant's last refusal, or a node died.

        """
        client = self.collector.start_client
        name = client.srv_name
        self._wait(client.service_is_ready, deadline, f'the plant service {name}')
        answer = 'no answer'
        while True:
            future = client.call_async(Trigger.Request())
            try:
                self._wait(future.done, deadline,
                           f'the plant to answer {name} (last answer: {answer})')
            except OrchestratorError:
                client.remove_pending_request(future)
                raise
            response = future.result()
            if response is None:
                raise OrchestratorError(f'{name} failed: {future.exception()}')
            answer = response.message
            if response.success:
                self._note(f'plant: {answer}')
                return answer
            if time.monotonic() >= deadline:
                raise OrchestratorError(
                    f'timed out after {time.monotonic() - self.start_wall:.1f} s waiting for '
                    f'the plant to accept {name} (last answer: {answer})')
            self.check()
            time.sleep(_START_RETRY)

    def _node_args(self):
        return ['--ros-args', '--params-file', self.params_file, '-r',
                f'__ns:={self.namespace}']

    def _start_node(self, name):
        opts = self.options
        if opts.mode == 'processes':
            proc = self.processes.get(name)
            if proc is None:
                proc = NodeProcess(name, node_command(name, self.params_file, self.namespace,
                                                      opts.python), self.env, opts.output,
                                   niceness=NICENESS.get(name, 0))
                self.processes[name] = proc
            proc.start()
            self._note(f'started {name} (pid {proc.pid})')
            return proc
        cls = node_class(name)
        try:
            node = cls(context=self.context, cli_args=self._node_args())
        except Exception as exc:  # noqa: B902 - any failure of a node constructor
            raise OrchestratorError(f'node {name} failed to start: '
                                    f'{type(exc).__name__}: {exc}') from exc
        self.nodes[name] = node
        self.executor.add_node(node)
        return node

    def _note(self, text):
        out = self.options.output
        if out is not None:
            try:
                out.write(f'[flexarm-run] {text}\n')
                out.flush()
            except (OSError, ValueError):
                pass

    def _spin(self):
        # spin_once in a loop, not spin(): EventsExecutor.spin() busy-waits (100 % of a
        # core when idle, rclpy 7.1) and does not return on shutdown from another thread.
        executor, context, stop = self.executor, self.context, self._stop_spin
        drain = self.collector.drain
        next_drain = 0.0
        try:
            while not stop.is_set() and context.ok():
                executor.spin_once(timeout_sec=DRAIN_PERIOD)
                now = time.monotonic()
                if now >= next_drain:
                    next_drain = now + DRAIN_PERIOD
                    with self.collector.lock:
                        drain()
        except ExternalShutdownException:
            pass
        except Exception as exc:  # noqa: B902 - reported by check()
            self._spin_errors.append(exc)

    def _wait(self, condition, deadline, what):
        while not condition():
            self.check()
            if time.monotonic() >= deadline:
                raise OrchestratorError(f'timed out after '
                                        f'{time.monotonic() - self.start_wall:.1f} s waiting '
                                        f'for {what}')
            time.sleep(_POLL)

    def check(self):
        """Raise :class:`OrchestratorError` if a node process died or a callback raised."""
        if self._spin_errors:
            exc = self._spin_errors[0]
            raise OrchestratorError(f'a callback raised {type(exc).__name__}: {exc}') from exc
        dead = [p for p in self.processes.values() if p.died]
        if dead:
            for proc in dead:
                proc.expected_exit = True
                proc.join_output(0.5)
                self.died.append((proc.name, proc.returncode))
            text = '; '.join(f'node {p.name} died ({_describe_exit(p.returncode)})'
                             for p in dead)
            tails = ''.join(f'\n--- last output of {p.name}:\n' + '\n'.join(list(p.lines)[-10:])
                            for p in dead if p.lines)
            raise OrchestratorError(text + tails)
        return True

    # ------------------------------------------------------------------ process control

    def kill(self, name, sig=signal.SIGKILL):
        """Kill a node process (a failure injected on purpose: not reported as a death)."""
        return self.processes[name].kill(sig)

    def restart(self, name):
        """Start a node process again (after :meth:`kill` or an exit)."""
        proc = self.processes[name]
        if proc.running:
            raise OrchestratorError(f'{name}: still running')
        return proc.start()

    # ------------------------------------------------------------------ run loop

    def finished(self):
        """Whether the run is over: the plant completed and the samples are in."""
        col = self.collector
        if col.failure is not None:
            return True
        if col.all_in():
            return True
        if col.completions == 0:
            return False
        if not col.collect:
            return True
        return time.monotonic() - col.complete_wall >= _GRACE

    def wait(self, condition=None):
        """
        Wait for the end of the run (or ``condition()``), a death or the deadline.

        Returns the status (``'ok'``, ``'timeout'``, ``'failed'``) and sets
        :attr:`status` and :attr:`error`; a KeyboardInterrupt propagates.

        """
        condition = condition or self.finished
        try:
            self._wait(condition, self.deadline, 'the run to complete')
        except OrchestratorError as exc:
            self.status = 'timeout' if str(exc).startswith('timed out') else 'failed'
            self.error = str(exc)
            return self.status
        self.end_wall = time.monotonic()
        if self.collector.failure is not None:
            self.status, self.error = 'failed', self.collector.failure
        else:
            self.status = 'ok'
        return self.status

    def stop(self):
        """Stop the nodes (SIGINT, SIGTERM, SIGKILL), the executor and the context; idempotent."""
        if self._stopped:
            return self.exit_codes
        self._stopped = True
        if self.end_wall is None:
            self.end_wall = time.monotonic()
        self._stop_recorder('before')
        if self.processes:
            codes = stop_processes(self.processes.values(), self.options.stop_timeout)
            self.stop_phases = codes.pop('_phase')
            self.exit_codes = codes
        self._stop_recorder('after')
        self._stop_spin.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self.executor is not None:
            for node in self.nodes.values():
                try:
                    self.executor.remove_node(node)
                except Exception:  # noqa: B902 - best effort at shutdown
                    pass
            try:
                self.executor.shutdown(timeout_sec=5.0)
            except Exception:  # noqa: B902
                pass
        if self.context is not None:
            rclpy.try_shutdown(context=self.context)
        for node in list(self.nodes.values()) + [self.collector]:
            try:
                if node is not None:
                    node.destroy_node()
            except Exception:  # noqa: B902
                pass
        self._finish_recording()
        if self._tmp is not None:
            self._tmp.cleanup()
        return self.exit_codes

    # ------------------------------------------------------------------ result

    def graph_facts(self):
        """Mode, executor, nodes, timings, timeouts and missing samples, for the summary."""
        col = self.collector
        opts = self.options
        facts = {
            'mode': opts.mode, 'executor': opts.executor, 'clock_mode': opts.clock_mode,
            'namespace': self.namespace, 'domain_id': self.env.get('ROS_DOMAIN_ID'),
            'nodes': list(self.names),
            'injector': 'injector' in self.names,
        }
        if self.recording is not None:
            facts['recording'] = dict(self.recording)
        if col is None:
            return facts
        status = dict(col.plant_status)
        facts['step_timeouts'] = col.step_timeouts
        for key in ('commands_on_time', 'commands_missed', 'rejected_commands',
                    'stale_commands'):
            if key in status:
                try:
                    facts[key] = int(status[key])
                except ValueError:
                    facts[key] = status[key]
        if 'sim_seconds_per_wall_second' in status:
            try:
                facts['plant_sim_seconds_per_wall_second'] = float(
                    status['sim_seconds_per_wall_second'])
            except ValueError:
                pass
        done = col.samples_done()
        if col.first_sample_wall is not None and col.last_sample_wall is not None:
            wall = col.last_sample_wall - col.first_sample_wall
            facts['stepping_wall_time'] = round(wall, 3)
            if wall > 0 and done > 1:
                facts['sim_seconds_per_wall_second'] = round((done - 1) * col.dt / wall, 4)
        if self.start_wall is not None and self.end_wall is not None:
            facts['wall_time'] = round(self.end_wall - self.start_wall, 3)
        if col.collect:
            facts['missing_samples'] = {k: v for k, v in col.missing().items() if v}
        if 'samples' in col.monitor_status:
            facts['monitor_samples'] = int(col.monitor_status['samples'])
        facts['out_of_range_samples'] = col.out_of_range
        return facts

    def result(self):
        """Return the :class:`RunResult` (after :meth:`wait`; :meth:`stop` may come before)."""
        col = self.collector
        series = {}
        if col is not None and col.collect:
            try:
                col.drain()
            except Exception:  # noqa: B902 - the context may be gone after the stop
                pass
            n = col.n if self.status == 'ok' else col.samples_done()
            series = col.series(n)
        graph = self.graph_facts()
        if col is not None and col.collect:
            graph['unfiled_monitor_messages'] = getattr(col, 'unfiled', 0)
        events = None
        if col is not None and col.collect:
            events = col.events() if col.event_payloads else list(self.scenario.events)
        return RunResult(status=self.status or 'failed', error=self.error, series=series,
                         died=list(self.died), exit_codes=dict(self.exit_codes),
                         plant_status=dict(col.plant_status) if col is not None else {},
                         graph=graph, signum=getattr(self, 'signum', None), events=events)


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived (raised in the main thread by :func:`interrupt_on_signals`)."""

    def __init__(self, signum):
        super().__init__(f'interrupted by {signal.Signals(signum).name}')
        self.signum = signum


def interrupt_on_signals():
    """
    Make the first SIGINT or SIGTERM raise :class:`Interrupted`, and ignore later ones.

    The shutdown that follows the first signal is then not cut short. Call
    from the main thread; returns the previous handlers.
    """
    seen = []

    def handler(signum, frame):
        if not seen:
            seen.append(signum)
            raise Interrupted(signum)
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    return previous


def run_graph(scenario, options=None):
    """
    Run ``scenario`` on the node graph and collect its series.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
        The run.
    options : RunOptions, optional
        How to run it; default :class:`RunOptions()`.

    Returns
    -------
    RunResult
        ``status`` ``'interrupted'`` after :class:`Interrupted` or
        KeyboardInterrupt (the graph is shut down first).

    """
    run = GraphRun(scenario, options)
    try:
        try:
            run.start()
        except OrchestratorError as exc:
            run.status = 'timeout' if str(exc).startswith('timed out') else 'failed'
            run.error = str(exc)
        else:
            run.wait()
    except (Interrupted, KeyboardInterrupt) as exc:
        run.status = 'interrupted'
        run.error = str(exc) or 'interrupted'
        run.signum = getattr(exc, 'signum', signal.SIGINT)
    finally:
        run.stop()
    return run.result()
