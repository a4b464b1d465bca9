"""
Benchmark of the node graph run by the orchestrator (``flexarm-run``).

Prints, in one run (variants compared in one invocation run alternately,
``--rounds`` times, so that a change of machine load hits them alike):

* lockstep throughput (simulated seconds per wall second, as the plant
  reports it at ``run complete``) of the five-node graph as separate
  processes on each node executor of
  :data:`flexarm_ros.nodes.common.NODE_EXECUTORS` (chosen through
  ``FLEXARM_EXECUTOR``), optionally the node processes of another checkout
  (``--baseline DIR``, e.g. ``git archive HEAD | tar -x -C DIR``), and in one
  process on each executor of :data:`flexarm_ros.orchestrator.EXECUTORS`,
  with the collector recording every series as ``flexarm-run`` does; with
  each, the CPU time per step of every process (from ``/proc``, counted over
  the steps after the first tenth) -- where the time goes;
* ``--experiments``: the same graph (events executor) with the nodes off sim
  time (no ``/clock`` subscription per node, ``use_sim_time:=false``) and with
  the collector off, to show what those cost;
* realtime mode at sensor rates of 250, 500, 1000 and 2000 Hz (the plant's
  ``dt``) on each node executor: the share of steps whose command missed its
  step, counted by the plant (``commands_missed`` / (``commands_missed`` +
  ``commands_on_time``)), the real-time factor the plant's timer achieved (a
  rate counts as kept only with fewer than 1 % misses and at least 0.95 x
  real time: a plant whose timer falls behind waits for the commands), the
  sensor-to-command latency as the plant measures it (its
  :class:`~flexarm_ros.core.stepping.LatencyMeter` on ``/diagnostics``: the
  receive time of the command answering ``y_k`` minus the send time of
  ``y_k``, as the floor's plant measures it) and the CPU per step of every
  process; ``--probe`` adds a probe node in this process (its own context and
  thread) for the jitter of the plant's timer, at the price of CPU taken from
  the graph (about a third of a core at 250 Hz). The realtime runs are
  separate processes with the collector off (``/diagnostics`` only), so that
  it does not take CPU from the loop; ``--recording`` adds a run with the
  recorder on (the bag checked for every step of ``sim/state``,
  ``encoders`` and ``torque_command``), ``--busy-core`` one with a core kept
  busy by an unrelated process;
* ``--experiment-c [RATE ...]``: experiment C in realtime as ``flexarm-run``
  runs it, its 2 -> 3 switch against the offline run's at the same ``dt``;
* ``--floor`` (on unless ``--no-floor``): the floor of those figures, the
  simplest rclpy programs doing the same job on this machine at the same
  moment (``bench/floor.py``: bare raw-bytes processes plant -> observer ->
  controller -> plant, ``--floor-chains`` minimal, full message volume with a
  monitor, and full volume with a naive recording process), run in the same
  rounds as the graph's variants, with the environment the graph's nodes
  get; a table at the end gives each figure of the graph beside the floor's
  and the ratio graph / floor. The floor's realtime latency is the plant's
  command receive time minus its publish time of the sample (the graph's:
  minus the probe's receive time of the encoders), over the steps after a
  warm-up (a fifth of the run, at most 1 s); ``--floor-busy-core`` adds the
  floor chains with one core kept busy by an unrelated process;
* ``--micro``: the per-message costs behind those figures, in this process:
  building a JointState versus refilling a kept one, publishing, taking
  (deserializing into Python), one publish-take-callback round per
  executor, and the lateness of a 1 kHz wall timer per executor versus a
  thread sleeping to its deadlines.

Usage::

    python bench/bench_graph.py [--seconds 3] [--realtime-seconds 5] [--json FILE]
    python bench/bench_graph.py --skip-realtime --rounds 2 --experiments
    python bench/bench_graph.py --skip-lockstep --rates 500 1000 --node-executors events
    python bench/bench_graph.py --micro --skip-lockstep --skip-realtime
    python bench/bench_graph.py --baseline /tmp/flexarm-head   # A/B against another checkout
    python bench/bench_graph.py --rates 1000 --floor-chains minimal full --floor-busy-core

The machine's load average is printed with the figures: on a shared 2-core
machine they move with whatever else runs.
"""

import argparse
import array
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

from builtin_interfaces.msg import Time
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexarm_ros.bag import BagError, open_bag
from flexarm_ros.contract.codec import decode_stamp
from flexarm_ros.contract.topics import full_topic
from flexarm_ros.core.metrics import flag_switches
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation
from flexarm_ros.nodes.common import (
    COMMAND_QOS, EXECUTOR_ENV, JOINTS, JointStateMessage, make_node_executor, NODE_EXECUTORS,
    SENSOR_QOS, steady_clock, Topics)
from flexarm_ros.orchestrator import (
    DEFAULT_EXECUTOR, EXECUTORS, GraphRun, normalize_namespace, ros_environment, run_graph,
    RunOptions)
from flexarm_ros.orchestrator.graph import NICENESS

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import floor  # noqa: E402, I100 - bench/floor.py, the floor baselines (bench/ is no package)

RATES = (250, 500, 1000, 2000)
#: A realtime run counts only if the plant's timer kept this share of real time.
MIN_REAL_TIME_FACTOR = 0.95
#: Node processes whose CPU is reported.
_NODES = ('plant', 'observer', 'controller', 'monitor', 'injector', 'recorder', 'markers',
          'markers_floor')
#: The markers node's floor (its subscriptions and takes, no drawing), run as a process.
MARKERS_FLOOR = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'markers_floor.py')


def _cpu_snapshot(run, extra=None):
    """CPU seconds of every node process and of this process (the collector, in-process nodes)."""
    out = {'orchestrator': sum(os.times()[:2])}
    procs = dict(run.processes, **(extra or {}))
    recorder = getattr(run.recording, 'recorder', None)  # a NodeProcess, or an in-process node
    if getattr(recorder, 'pid', None) is not None:
        procs['recorder'] = recorder
    for name, proc in procs.items():
        pid = proc.pid
        if pid is not None:
            out[name] = floor.cpu_seconds(pid)
    return out


@contextlib.contextmanager
def _environ(values):
    """Set environment variables for the block (node processes inherit them)."""
    old = {key: os.environ.get(key) for key in values}
    os.environ.update({k: v for k, v in values.items() if v is not None})
    for key, value in values.items():
        if value is None:
            os.environ.pop(key, None)
    try:
        yield
    finally:
        for key, value in old.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _baseline_python(tree, workdir):
    """Write an interpreter wrapper that imports ``flexarm_ros`` from ``tree`` first."""
    tree = os.path.abspath(tree)
    if not os.path.isfile(os.path.join(tree, 'flexarm_ros', 'nodes', 'plant.py')):
        raise SystemExit(f'--baseline: {tree} has no flexarm_ros/nodes/plant.py')
    path = os.path.join(workdir, 'python-baseline')
    with open(path, 'w', encoding='utf-8') as stream:
        # in the tree: ``python -m`` puts the working directory first on sys.path
        stream.write(f'#!/bin/sh\ncd {tree} || exit 1\n'
                     f'PYTHONPATH={tree}${{PYTHONPATH:+:$PYTHONPATH}} '
                     f'exec {sys.executable} "$@"\n')
    os.chmod(path, 0o755)
    return path


class LatencyProbe(Node):
    """
    Wall receive times of ``encoders`` and ``torque_command`` by stamp (raw, cheap).

    The sensor-to-command latency of sample ``k`` is the receive time of the
    first command computed from ``y_k`` minus that of ``y_k``: the observer
    steps ``xhat_k -> xhat_{k+1}`` with ``y_k`` and the controller answers
    ``xhat_{k+1}`` with the command stamped ``t_{k+1}``, which the plant
    applies over ``[t_{k+1}, t_{k+2})``. (The command stamped ``t_k`` was
    computed before ``y_k`` existed.)
    """

    def __init__(self, namespace, context):
        super().__init__('latency_probe', namespace=namespace, context=context,
                         start_parameter_services=False)
        self.encoders = {}
        self.commands = {}
        self.create_subscription(JointState, Topics.ENCODERS, self._encoders, SENSOR_QOS,
                                 raw=True)
        self.create_subscription(JointState, Topics.TORQUE_COMMAND, self._command, COMMAND_QOS,
                                 raw=True)

    def _encoders(self, data):
        self.encoders[decode_stamp(data)] = time.monotonic()

    def _command(self, data):
        self.commands[decode_stamp(data)] = time.monotonic()

    def latencies(self, dt=1e-3):
        """Receive time of the command answering ``y_k`` minus that of ``y_k``, per k [s]."""
        step = int(round(dt * 1e9))
        common = sorted(k for k in self.encoders if k + step in self.commands)
        return np.array([self.commands[k + step] - self.encoders[k] for k in common])

    def late_percent(self, dt=1e-3, margin=5):
        """
        Share of samples whose answering command came more than ``dt`` late or never [%].

        The last ``margin`` samples seen are left out (their answers may be in flight).
        """
        step = int(round(dt * 1e9))
        stamps = sorted(self.encoders)[:-margin]
        if not stamps:
            return float('nan')
        late = sum(1 for k in stamps if k + step not in self.commands
                   or self.commands[k + step] - self.encoders[k] > dt)
        return 100.0 * late / len(stamps)

    def jitter(self, dt):
        """Inter-arrival time of consecutive encoder samples minus ``dt`` [s]."""
        stamps = sorted(self.encoders)
        pairs = [(a, b) for a, b in zip(stamps, stamps[1:]) if b - a == round(dt * 1e9)]
        return np.array([self.encoders[b] - self.encoders[a] - dt for a, b in pairs])


class ProbeThread:
    """A :class:`LatencyProbe` in a context and executor thread of its own."""

    def __init__(self, namespace):
        self.context = Context()
        kwargs = {'context': self.context, 'signal_handler_options': SignalHandlerOptions.NO}
        if os.environ.get('ROS_DOMAIN_ID'):
            kwargs['domain_id'] = int(os.environ['ROS_DOMAIN_ID'])
        rclpy.init(**kwargs)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.node = LatencyProbe(namespace, self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        """Stop the thread, destroy the node and shut the context down."""
        self._stop.set()
        self._thread.join(5.0)
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _scenario(seconds, dt=1e-3):
    return apply_overrides(load_scenario('actuator_fault'),
                           [f'duration={seconds}', f'dt={dt}', 'events=[]'])


def _run(scenario, opts, env, probe_ns=None, floor_node=False):
    """
    Run the graph once (with :data:`MARKERS_FLOOR` as a process if ``floor_node``).

    Returns (graph facts, plant status, latency probe or None, error, CPU per step).
    The CPU per step [ms] of each process is counted from the step ``n // 10``
    seen by the collector to the end (lockstep with the collector on only).
    """
    probe = ProbeThread(probe_ns) if probe_ns else None
    with _environ(env):
        run = GraphRun(scenario, opts)
    extra = {}
    if floor_node:
        extra['markers_floor'] = subprocess.Popen(
            [sys.executable, MARKERS_FLOOR, '--ros-args', '-r', f'__ns:={run.namespace}'],
            env=dict(ros_environment(None), **env),
            preexec_fn=lambda: os.nice(NICENESS['markers']))
    error = None
    cpu = {}
    try:
        run.start()
        col = run.collector
        first = None
        if opts.collect and opts.clock_mode == 'lockstep':
            k0 = max(1, int(scenario.n_steps) // 10)
            if run.wait(lambda: col.last_k['x'] >= k0 or col.completions) == 'ok':
                first = (col.last_k['x'], _cpu_snapshot(run, extra))
        elif opts.clock_mode == 'realtime':
            # the plant steps from its start, on the wall clock
            first = (0, _cpu_snapshot(run, extra))
        if run.wait() != 'ok':
            error = run.error
        if first is not None and error is None:
            last = _cpu_snapshot(run, extra)
            steps = (col.samples_done() if opts.clock_mode == 'lockstep'
                     else int(scenario.n_steps)) - first[0]
            if steps > 0:
                cpu = {name: round(1e3 * (last[name] - value) / steps, 3)
                       for name, value in first[1].items()
                       if value is not None and last.get(name) is not None}
    except Exception as exc:  # noqa: B902 - a failed configuration is reported, not fatal
        error = f'{type(exc).__name__}: {exc}'
    finally:
        run.stop()
        for proc in extra.values():
            proc.terminate()
            proc.wait(10)
    if probe:
        probe.close()
    status = dict(run.collector.plant_status) if run.collector is not None else {}
    return run.graph_facts(), status, probe.node if probe else None, error, cpu


def _float(status, key):
    try:
        return float(status[key])
    except (KeyError, ValueError):
        return float('nan')


def _cpu_text(cpu):
    if not cpu:
        return ''
    total = sum(cpu.values())
    parts = ' '.join(f'{name} {value:.2f}' for name, value in cpu.items()
                     if name in _NODES or name == 'orchestrator')
    return f'   CPU ms/step: total {total:.2f} ({parts})'


def lockstep_variants(node_executors, executors, baseline=None, experiments=False,
                      markers_off=False):
    """
    List the lockstep configurations: ``(label, mode, executor, env, python, options)``.

    Parameters
    ----------
    node_executors : sequence of str
        Keys of :data:`NODE_EXECUTORS` for the node processes.
    executors : sequence of str
        Keys of :data:`EXECUTORS` for the in-process graph.
    baseline : str, optional
        Interpreter wrapper running the node processes of another checkout.
    experiments : bool
        Add the sim-time-off and collector-off runs (events executor).
    markers_off : bool
        Add each node executor's run without the ``markers`` node, and with
        its floor (:data:`MARKERS_FLOOR`) in its place, beside it.

    """
    out = []
    if baseline:
        out.append(('processes, baseline nodes', 'processes', DEFAULT_EXECUTOR, {}, baseline,
                    {}))
    for name in node_executors:
        out.append((f'processes, nodes on {name}', 'processes', DEFAULT_EXECUTOR,
                    {EXECUTOR_ENV: name}, None, {}))
        if markers_off:
            out.append((f'processes, nodes on {name}, markers off', 'processes',
                        DEFAULT_EXECUTOR, {EXECUTOR_ENV: name}, None, {'markers': False}))
            out.append((f'processes, nodes on {name}, markers floor', 'processes',
                        DEFAULT_EXECUTOR, {EXECUTOR_ENV: name}, None,
                        {'markers': False, 'floor_node': True}))
    if experiments:
        name = 'events' if 'events' in node_executors else node_executors[-1]
        wall = {node: {'use_sim_time': False}
                for node in ('plant', 'observer', 'controller', 'monitor', 'injector')}
        out.append((f'processes, {name}, nodes off sim time', 'processes', DEFAULT_EXECUTOR,
                    {EXECUTOR_ENV: name}, None, {'node_params': wall}))
        out.append((f'processes, {name}, collector off', 'processes', DEFAULT_EXECUTOR,
                    {EXECUTOR_ENV: name}, None, {'collect': False}))
    for name in executors:
        out.append((f'one process, {name}', 'in-process', name, {}, None, {}))
    return out


def floor_variants(chains, busy_core=False):
    """
    List the floor configurations: ``(label, chain, busy)``.

    Parameters
    ----------
    chains : sequence of str
        Keys of :data:`floor.CHAINS`.
    busy_core : bool
        Also each chain with one core kept busy by another process.

    """
    out = [(f'floor: {chain}', chain, False) for chain in chains]
    if busy_core:
        out += [(f'floor: {chain}, busy core', chain, True) for chain in chains]
    return out


def _floor_run(label, chain, busy, mode, seconds, rate, rnd):
    """Run one floor chain in the environment of the graph's nodes; returns a row."""
    load = os.getloadavg()[0]
    row = {'variant': label, 'floor': True, 'chain': chain, 'busy_core': busy, 'round': rnd,
           'load_before': round(load, 2), 'error': None}
    try:
        res = floor.run_floor(chain, mode, seconds, env=ros_environment(None), busy=busy,
                              rate_hz=rate, warmup_s=min(1.0, seconds / 5))
    except (floor.FloorError, OSError) as exc:
        row['error'] = f'{type(exc).__name__}: {exc}'
        return row
    row.update(res)
    return row


def lockstep(seconds, variants, rounds, stream, floors=()):
    """
    Lockstep throughput and CPU per step of every variant, ``rounds`` times; returns rows.

    The floor chains ``floors`` (see :func:`floor_variants`) run in each round
    after the graph's variants, for as many simulated seconds.
    """
    rows = []
    for rnd in range(rounds):
        for i, (label, mode, executor, env, python, extra) in enumerate(variants):
            sc = _scenario(seconds)
            ns = f'bench_ls_{rnd}_{i}'
            options = dict(extra)
            floor_node = options.pop('floor_node', False)
            opts = RunOptions(mode=mode, executor=executor, namespace=ns, output=None,
                              python=python, **options)
            load = os.getloadavg()[0]
            facts, status, _, error, cpu = _run(sc, opts, env, floor_node=floor_node)
            row = {'variant': label, 'round': rnd, 'mode': mode, 'executor': executor,
                   'node_executor': env.get(EXECUTOR_ENV, 'baseline' if python else None),
                   'sim_seconds': seconds,
                   'sim_s_per_wall_s': _float(status, 'sim_seconds_per_wall_second'),
                   'step_timeouts': facts.get('step_timeouts'),
                   'missing_samples': facts.get('missing_samples', {}),
                   'wall_time': facts.get('wall_time'), 'load_before': round(load, 2),
                   'cpu_ms_per_step': cpu, 'error': error}
            rows.append(row)
            stream.write(f"  {label:<40} {row['sim_s_per_wall_s']:7.3f} x   "
                         f"timeouts {row['step_timeouts']}   load {load:.1f}"
                         + _cpu_text(cpu) + (f'   ERROR {error}' if error else '') + '\n')
            stream.flush()
        for label, chain, busy in floors:
            row = _floor_run(label, chain, busy, 'lockstep', seconds, 1000, rnd)
            row['sim_s_per_wall_s'] = row.get('real_time_factor', float('nan'))
            rows.append(row)
            stream.write(f"  {label:<40} {row['sim_s_per_wall_s']:7.3f} x   "
                         f"timeouts {row.get('timeouts')}   load {row['load_before']:.1f}"
                         + _floor_cpu_text(row) + _floor_error(row) + '\n')
            stream.flush()
    return rows


def _floor_cpu_text(row):
    """CPU per step of a floor row's processes, and what its recorder lost."""
    cpu = row.get('cpu_ms_per_step') or {}
    text = ''
    if cpu:
        text = f'   CPU ms/step: total {sum(cpu.values()):.2f} (' + ' '.join(
            f'{name} {value:.2f}' for name, value in cpu.items()) + ')'
    if 'recorder_lost_pct' in row:
        text += f"   recorder lost {row['recorder_lost_pct']:.2f} %"
    return text


def _floor_error(row):
    return f"   ERROR {row['error']}" if row.get('error') else ''


def _summary(rows, key, group='variant'):
    """Median of ``key`` per group, in first-seen order."""
    out = {}
    for row in rows:
        value = row.get(key)
        if value is not None and not row.get('error') and np.isfinite(value):
            out.setdefault(row[group], []).append(value)
    return {name: float(np.median(values)) for name, values in out.items()}


@contextlib.contextmanager
def _busy_core(busy):
    """Keep one core busy with an unrelated CPU-bound process for the block (if ``busy``)."""
    proc = (subprocess.Popen([sys.executable, '-c', floor.BUSY_LOOP]) if busy else None)
    try:
        yield
    finally:
        if proc is not None:
            proc.kill()
            proc.wait()


#: Topics whose every step a realtime recording must hold.
RECORDED_STEPS = (Topics.SIM_STATE, Topics.ENCODERS, Topics.TORQUE_COMMAND)


def _bag_steps(path, namespace, n_steps):
    """
    Distinct sample stamps per topic of :data:`RECORDED_STEPS` in the bag at ``path``.

    Returns ``{'steps': n_steps, topic: count...}``; a bag that does not open
    gives ``{'steps': n_steps, 'error': message}``.
    """
    out = {'steps': n_steps}
    names = {full_topic(topic, namespace): topic for topic in RECORDED_STEPS}
    stamps = {topic: set() for topic in RECORDED_STEPS}
    try:
        with open_bag(path) as bag:
            for msg in bag.messages(list(names)):
                stamps[names[msg.topic]].add(decode_stamp(msg.data))
    except BagError as exc:
        out['open_error'] = str(exc)
        return out
    out.update({topic: len(values) for topic, values in stamps.items()})
    return out


def _recording_text(rec):
    if not rec:
        return ''
    if rec.get('open_error'):
        return f"   bag: {rec['open_error']}"
    parts = ' '.join(f'{topic} {rec.get(topic, 0)}' for topic in RECORDED_STEPS)
    return f"   bag of {rec['steps']} steps: {parts}"


def realtime(seconds, rates, variants, rounds, stream, floors=(), workdir=None, probe=False):
    """
    Realtime miss share, achieved rate, latency and timer jitter per rate; returns rows.

    The floor chains ``floors`` (see :func:`floor_variants`) run at each rate
    in each round after the graph's variants, for as many seconds; a floor's
    ``missed_percent`` is its share of late or missing commands.
    """
    rows = []
    workdir = workdir or tempfile.mkdtemp(prefix='bench-graph-rt-')
    for rate in rates:
        dt = 1.0 / rate
        for rnd in range(rounds):
            for i, (label, env, python, extra) in enumerate(variants):
                sc = _scenario(seconds, dt)
                ns = f'bench_rt_{rate}_{rnd}_{i}'
                record = (os.path.join(workdir, f'{ns}.mcap') if extra.get('record') else None)
                opts = RunOptions(mode='processes', clock_mode='realtime', namespace=ns,
                                  collect=False, output=None, python=python, record=record)
                load = os.getloadavg()[0]
                with _busy_core(extra.get('busy')):
                    facts, status, probe_node, error, cpu = _run(
                        sc, opts, env, normalize_namespace(opts.namespace) if probe else None)
                missed = facts.get('commands_missed')
                ontime = facts.get('commands_on_time')
                total = (missed or 0) + (ontime or 0)
                share = 100.0 * missed / total if total else float('nan')
                # latency as the plant sees it (its LatencyMeter on /diagnostics), like the
                # floor's; the probe, when asked for, adds its own view and the timer jitter
                samples = _float(status, 'latency_samples')
                row = {'rate_hz': rate, 'variant': label, 'round': rnd, 'steps': total,
                       'missed': missed, 'missed_percent': share,
                       'real_time_factor': _float(status, 'sim_seconds_per_wall_second'),
                       'latency_samples': samples, 'load_before': round(load, 2),
                       'late_percent': 100.0 * _float(status, 'latency_late') / samples
                       if samples > 0 else float('nan'),
                       'latency_p50_ms': _float(status, 'latency_p50_ms'),
                       'latency_p99_ms': _float(status, 'latency_p99_ms'),
                       'latency_max_ms': _float(status, 'latency_max_ms'), 'error': error}
                if probe_node is not None:
                    lat = probe_node.latencies(dt)
                    jit = probe_node.jitter(dt)
                    row['probe_late_percent'] = probe_node.late_percent(dt)
                    if lat.size:
                        row['probe_latency_p50_ms'] = float(np.percentile(lat, 50) * 1e3)
                        row['probe_latency_p99_ms'] = float(np.percentile(lat, 99) * 1e3)
                    if jit.size:
                        row['period_jitter_p50_ms'] = float(np.percentile(np.abs(jit), 50) * 1e3)
                        row['period_jitter_p99_ms'] = float(np.percentile(np.abs(jit), 99) * 1e3)
                row['cpu_ms_per_step'] = cpu
                if record:
                    row['recording'] = _bag_steps(record, opts.namespace, int(sc.n_steps))
                    row['recording']['error'] = (facts.get('recording') or {}).get('error')
                rows.append(row)
                nan = float('nan')
                jitter = ''
                if 'period_jitter_p99_ms' in row:
                    jitter = (f"   probe: late {row['probe_late_percent']:.2f} %, latency p99 "
                              f"{row.get('probe_latency_p99_ms', nan):.3f} ms, period jitter "
                              f"p50 {row['period_jitter_p50_ms']:.3f} p99 "
                              f"{row['period_jitter_p99_ms']:.3f} ms")
                stream.write(
                    f'  {label:<18} {rate:5d} Hz   missed {share:6.2f} % of {total:6d} steps   '
                    f"late {row['late_percent']:6.2f} %   "
                    f"plant {row['real_time_factor']:.3f} x real time   latency p50 "
                    f"{row['latency_p50_ms']:6.3f} p99 {row['latency_p99_ms']:7.3f} ms"
                    f'{jitter}   load {load:.1f}'
                    + _cpu_text(cpu) + _recording_text(row.get('recording'))
                    + (f'   ERROR {error}' if error else '') + '\n')
                stream.flush()
            for label, chain, busy in floors:
                row = _floor_run(label, chain, busy, 'realtime', seconds, rate, rnd)
                row['rate_hz'] = rate
                row['missed_percent'] = row.get('late_or_missing_pct', float('nan'))
                row.setdefault('real_time_factor', float('nan'))
                rows.append(row)
                nan = float('nan')
                stream.write(
                    f"  {label:<18} {rate:5d} Hz   missed {row['missed_percent']:6.2f} % of "
                    f"{row.get('steps_measured', 0):6d} steps   timer "
                    f"{row['real_time_factor']:.3f} x real time   latency p50 "
                    f"{row.get('latency_p50_ms', nan):6.3f} p99 "
                    f"{row.get('latency_p99_ms', nan):7.3f} ms   (late "
                    f"{row.get('late_pct', nan):.2f} %, missing {row.get('missing_pct', nan):.2f}"
                    f" %)   load {row['load_before']:.1f}"
                    + _floor_cpu_text(row) + _floor_error(row) + '\n')
                stream.flush()
    return rows


# ----------------------------------------------------------------------------
# Per-message costs.

def _per_call(func, n):
    """CPU time of this thread per call of ``func(i)`` [us], after a short warm-up."""
    for i in range(min(200, n)):
        func(i)
    start = time.thread_time()
    for i in range(n):
        func(i)
    return (time.thread_time() - start) / n * 1e6


def _round_trip(node, executor, msg_type, msg, n):
    """CPU [us] per publish + take + callback of one message, through ``executor``."""
    got = [0]
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE)
    topic = f'bench_round_trip_{id(executor)}'
    pub = node.create_publisher(msg_type, topic, qos)
    sub = node.create_subscription(msg_type, topic, lambda m: got.__setitem__(0, got[0] + 1),
                                   qos)
    try:
        executor.add_node(node)
        executor.spin_once(timeout_sec=0.1)
        time.sleep(0.3)

        def once(i):
            target = got[0] + 1
            pub.publish(msg)
            while got[0] < target:
                executor.spin_once(timeout_sec=0.5)
        return _per_call(once, n)
    finally:
        executor.remove_node(node)
        node.destroy_subscription(sub)
        node.destroy_publisher(pub)


def _timer_lateness(context, name, period, seconds):
    """Lateness of a wall timer's calls behind their schedule [s] (rclpy timer on ``name``)."""
    node = Node(f'bench_timer_{name}', context=context, start_parameter_services=False)
    calls = []
    node.create_timer(period, lambda: calls.append(time.monotonic()), clock=steady_clock())
    executor, _ = make_node_executor(name, node, context)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    return _lateness(np.array(calls), period)


def _thread_lateness(period, seconds):
    """Lateness of a thread that sleeps to each deadline ``t0 + k period`` [s]."""
    calls = []

    def loop():
        start = time.monotonic()
        k = 0
        while True:
            k += 1
            deadline = start + k * period
            now = time.monotonic()
            if now - start >= seconds:
                return
            if deadline > now:
                time.sleep(deadline - now)
            calls.append(time.monotonic())
    thread = threading.Thread(target=loop)
    thread.start()
    thread.join()
    return _lateness(np.array(calls), period)


def _lateness(calls, period):
    """Each call's distance from the nearest tick of the grid ``calls[0] + k period`` [s]."""
    if calls.size < 2:
        return np.array([])
    rel = calls - calls[0]
    return np.abs(rel - np.round(rel / period) * period)


def micro(stream, n=3000, rate=1000.0, seconds=3.0):
    """Per-message costs and wall-timer lateness in this process; returns a dict."""
    context = Context()
    kwargs = {'context': context, 'signal_handler_options': SignalHandlerOptions.NO}
    if os.environ.get('ROS_DOMAIN_ID'):
        kwargs['domain_id'] = int(os.environ['ROS_DOMAIN_ID'])
    rclpy.init(**kwargs)
    out = {}
    try:
        node = Node('bench_micro', context=context, start_parameter_services=False)
        kept = JointStateMessage(JOINTS, position=2, velocity=2)
        values = (0.1, 0.2)

        def build(i):
            msg = JointState()
            msg.header.stamp = Time(sec=i, nanosec=i)
            msg.name = list(JOINTS)
            msg.position = array.array('d', [float(v) for v in values])
            msg.velocity = array.array('d', [float(v) for v in values])
            return msg
        out['build_joint_state_us'] = _per_call(build, n)
        out['refill_kept_joint_state_us'] = _per_call(
            lambda i: kept.fill(i, values, values), n)
        msg = kept.fill(1, values, values)
        for label, qos in (('best_effort', SENSOR_QOS), ('reliable', COMMAND_QOS)):
            pub = node.create_publisher(JointState, f'bench_nosub_{label}', qos)
            out[f'publish_joint_state_no_subscriber_{label}_us'] = _per_call(
                lambda i: pub.publish(msg), n)
            node.destroy_publisher(pub)
        for msg_type, sample in ((JointState, msg), (Float64, Float64(data=1.0))):
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=n + 10,
                             reliability=ReliabilityPolicy.RELIABLE)
            topic = f'bench_take_{msg_type.__name__}'
            pub = node.create_publisher(msg_type, topic, qos)
            sub = node.create_subscription(msg_type, topic, lambda m: None, qos)
            time.sleep(0.3)
            for raw in (False, True):
                for _ in range(n):
                    pub.publish(sample)
                time.sleep(0.2)
                handle = sub.handle
                taken = 0
                start = time.thread_time()
                while True:
                    with handle:
                        got = handle.take_message(msg_type, raw)
                    if got is None:
                        break
                    taken += 1
                cost = (time.thread_time() - start) / max(taken, 1) * 1e6
                kind = 'raw' if raw else 'to_python'
                out[f'take_{msg_type.__name__}_{kind}_us'] = cost
            node.destroy_subscription(sub)
            node.destroy_publisher(pub)
        # (multi hands callbacks to a thread pool: spin_once returns before they ran)
        executors = [name for name in NODE_EXECUTORS if name != 'multi']
        for name in executors:
            executor, _ = make_node_executor(name, None, context)
            try:
                out[f'round_trip_joint_state_{name}_us'] = _round_trip(
                    node, executor, JointState, msg, max(300, n // 5))
            finally:
                executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        period = 1.0 / rate
        lateness = {name: _timer_lateness(context, name, period, seconds)
                    for name in executors}
        lateness['thread'] = _thread_lateness(period, seconds)
        for name, late in lateness.items():
            if late.size:
                out[f'timer_{name}_offset_p50_ms'] = float(np.percentile(late, 50) * 1e3)
                out[f'timer_{name}_offset_p99_ms'] = float(np.percentile(late, 99) * 1e3)
                out[f'timer_{name}_calls_per_s'] = late.size / seconds
    finally:
        rclpy.try_shutdown(context=context)
    for key, value in out.items():
        stream.write(f'  {key:<48} {value:10.2f}\n')
    stream.flush()
    return out


def _ratio(graph, base):
    if base is None or graph is None or not np.isfinite(base) or base == 0:
        return float('nan')
    return graph / base


def floor_table(result, stream):
    """
    Print each figure of the graph beside the floor chains' and the ratios graph / floor.

    Parameters
    ----------
    result : dict
        The benchmark's result, with the rows of ``lockstep`` and ``realtime``.
    stream : file
        Where the table goes.

    Returns
    -------
    list of dict
        One per figure and graph variant: ``metric, variant, graph`` and, per
        floor variant, ``floor`` and ``ratio`` (medians over the rounds).

    """
    metrics = []  # (label, rows, key)
    if result.get('lockstep'):
        metrics.append(('lockstep, x real time', result['lockstep'], 'sim_s_per_wall_s'))
    rt = result.get('realtime') or []
    for rate in sorted({r['rate_hz'] for r in rt}):
        rows = [r for r in rt if r['rate_hz'] == rate]
        metrics += [(f'{rate} Hz, missed %', rows, 'missed_percent'),
                    (f'{rate} Hz, latency p50 ms', rows, 'latency_p50_ms'),
                    (f'{rate} Hz, latency p99 ms', rows, 'latency_p99_ms')]
    floors = list(dict.fromkeys(r['variant'] for _, rows, _ in metrics for r in rows
                                if r.get('floor')))
    names = [label.replace('floor: ', '') for label in floors]
    width = max([16] + [len(n) + 2 for n in names])
    stream.write('graph vs floor (medians over rounds; ratio = graph / floor; missed % = '
                 'late or missing commands):\n')
    stream.write(f"  {'figure':<24} {'graph variant':<34} {'graph':>8}"
                 + ''.join(f' | {n:>{width - 8}} {"ratio":>7}' for n in names) + '\n')
    table = []
    for label, rows, key in metrics:
        med = _summary(rows, key)
        for variant, graph in med.items():
            if variant in floors:
                continue
            entry = {'metric': label, 'variant': variant, 'graph': graph, 'floors': {}}
            line = f'  {label:<24} {variant:<34} {graph:8.3f}'
            for name in floors:
                base = med.get(name)
                ratio = _ratio(graph, base)
                entry['floors'][name] = {'floor': base, 'ratio': ratio}
                base_text = f'{base:.3f}' if base is not None else '-'
                line += f' | {base_text:>{width - 8}} {ratio:7.2f}'
            table.append(entry)
            stream.write(line + '\n')
        if not any(v not in floors for v in med):
            line = f"  {label:<24} {'(no graph figure)':<34} {'-':>8}"
            for name in floors:
                base = med.get(name)
                line += f" | {(f'{base:.3f}' if base is not None else '-'):>{width - 8}} {'':>7}"
            stream.write(line + '\n')
    stream.flush()
    return table


def _first_detection(t, flag):
    """Time of the first 2 -> 3 switch of the flag [s], or None."""
    return next((sw['t'] for sw in flag_switches(t, flag) if sw['from'] == 2 and sw['to'] == 3),
                None)


def experiment_c(rates, stream):
    """
    Experiment C in realtime at each rate against the offline loop at the same ``dt``.

    The graph runs as ``flexarm-run actuator_fault --realtime -p dt=...`` does
    (collector on); the figure is its first 2 -> 3 switch minus the offline
    run's, with the plant's missed-command share.
    """
    rows = []
    for rate in rates:
        dt = 1.0 / rate
        sc = apply_overrides(load_scenario('actuator_fault'), [f'dt={dt}'])
        offline = Simulation.from_scenario(sc).run()
        t_off = _first_detection(offline['t'], offline['flag'])
        opts = RunOptions(mode='processes', clock_mode='realtime', namespace=f'bench_c_{rate}',
                          output=None)
        load = os.getloadavg()[0]
        result = run_graph(sc, opts)
        series = result.series or {}
        t_graph = (_first_detection(series['t'], series['flag'])
                   if series and len(series.get('t', ())) else None)
        missed = _float(result.plant_status, 'commands_missed')
        ontime = _float(result.plant_status, 'commands_on_time')
        share = 100.0 * missed / (missed + ontime) if missed + ontime > 0 else float('nan')
        row = {'rate_hz': rate, 'status': result.status, 'error': result.error,
               'offline_detection_s': t_off, 'graph_detection_s': t_graph,
               'missed_percent': share, 'load_before': round(load, 2),
               'switches': flag_switches(series['t'], series['flag']) if series else []}
        row['difference_s'] = (t_graph - t_off if t_graph is not None and t_off is not None
                               else None)
        rows.append(row)
        diff = '-' if row['difference_s'] is None else f"{row['difference_s']:+.3f} s"
        stream.write(
            f'  {rate:5d} Hz   2 -> 3 offline {t_off if t_off is not None else "-"} s   graph '
            f'{t_graph if t_graph is not None else "-"} s   difference {diff}   missed '
            f'{share:6.2f} %   status {result.status}   load {load:.1f}'
            + (f'   ERROR {result.error}' if result.error else '') + '\n')
        stream.write('           switches: ' + ', '.join(
            f"{sw['from']}->{sw['to']} at {sw['t']:.3f} s" for sw in row['switches']) + '\n')
        stream.flush()
    return rows


def main(argv=None):
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=3.0,
                        help='simulated seconds of each lockstep run (default: %(default)s)')
    parser.add_argument('--realtime-seconds', type=float, default=5.0,
                        help='simulated (= wall) seconds of each realtime run')
    parser.add_argument('--rates', type=int, nargs='+', default=list(RATES),
                        help='realtime sensor rates [Hz] (default: 250 500 1000 2000)')
    parser.add_argument('--executors', nargs='+', default=[e for e in EXECUTORS if e != 'multi'],
                        help='in-process executors (default: all available but multi, which '
                             'is 5x slower than single)')
    parser.add_argument('--node-executors', nargs='+',
                        default=[e for e in NODE_EXECUTORS if e != 'multi'],
                        help='executors of the node processes (FLEXARM_EXECUTOR; default: '
                             'all available but multi)')
    parser.add_argument('--baseline', metavar='DIR',
                        help='also run the node processes from this checkout of the package '
                             '(a directory holding flexarm_ros/), e.g. an earlier commit')
    parser.add_argument('--rounds', type=int, default=1,
                        help='repeat the variants this many times, alternately')
    parser.add_argument('--experiments', action='store_true',
                        help='lockstep also with the nodes off sim time and the collector off')
    parser.add_argument('--markers-off', action='store_true',
                        help='lockstep also without the markers node, and with its floor '
                             '(bench/markers_floor.py: its subscriptions, no drawing) in '
                             'its place, beside each run with it')
    parser.add_argument('--micro', action='store_true',
                        help='also measure the per-message costs and timer lateness')
    parser.add_argument('--skip-lockstep', action='store_true')
    parser.add_argument('--skip-realtime', action='store_true')
    parser.add_argument('--floor', action=argparse.BooleanOptionalAction, default=True,
                        help='also run the floor chains of bench/floor.py in the same rounds '
                             'and print the ratios graph / floor (default: on)')
    parser.add_argument('--floor-chains', nargs='+', choices=list(floor.CHAINS),
                        default=list(floor.CHAINS),
                        help='floor chains to run (default: all)')
    parser.add_argument('--floor-busy-core', action='store_true',
                        help='also run the floor chains with one core kept busy by another '
                             'process')
    parser.add_argument('--probe', action='store_true',
                        help='realtime also with a latency probe in this process (receive '
                             'times of encoders and torque_command: timer jitter); it takes '
                             'CPU from the graph, so the figures compared with the floor are '
                             "the plant's own")
    parser.add_argument('--recording', action='store_true',
                        help='realtime also with the recorder on (the bag is checked for every '
                             'step of sim/state, encoders and torque_command)')
    parser.add_argument('--busy-core', action='store_true',
                        help='realtime also with one core kept busy by another process')
    parser.add_argument('--experiment-c', type=int, nargs='*', metavar='RATE',
                        help='run experiment C (actuator_fault, 16 s) in realtime at these '
                             'sensor rates [Hz] as flexarm-run does, and compare its 2 -> 3 '
                             'switch with the offline run at the same dt (default rates: '
                             '--rates)')
    parser.add_argument('--json', metavar='FILE', help='also write the figures as JSON')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    for name in args.node_executors:
        if name not in NODE_EXECUTORS:
            parser.error(f'--node-executors: {name!r} is not one of {", ".join(NODE_EXECUTORS)}')
    for name in args.executors:
        if name not in EXECUTORS:
            parser.error(f'--executors: {name!r} is not one of {", ".join(EXECUTORS)}')
    if args.rounds < 1:
        parser.error('--rounds: expected at least 1')
    os.environ.update({k: v for k, v in ros_environment(None).items()
                       if k.startswith('ROS_')})
    if not os.environ.get('ROS_DOMAIN_ID'):
        os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 101)
    workdir = tempfile.mkdtemp(prefix='bench-graph-')
    baseline = _baseline_python(args.baseline, workdir) if args.baseline else None
    out = sys.stdout
    out.write(f"bench_graph: {os.cpu_count()} CPUs, ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, "
              f'load average {os.getloadavg()[0]:.2f}; collector executor {DEFAULT_EXECUTOR}\n')
    result = {'cpus': os.cpu_count(), 'default_executor': DEFAULT_EXECUTOR,
              'load_average_start': os.getloadavg()}
    floors = floor_variants(args.floor_chains, args.floor_busy_core) if args.floor else []
    if args.micro:
        out.write('per-message costs in one process (CPU us per call) and 1 kHz wall timer '
                  'lateness (ms):\n')
        result['micro'] = micro(out)
    if not args.skip_lockstep:
        out.write(f'lockstep throughput ({args.seconds:g} s of actuator_fault without events, '
                  f'dt = 1 ms, collector on unless said), sim s per wall s:\n')
        variants = lockstep_variants(args.node_executors, args.executors, baseline,
                                     args.experiments, args.markers_off)
        rows = lockstep(args.seconds, variants, args.rounds, out, floors)
        result['lockstep'] = rows
        result['lockstep_median'] = _summary(rows, 'sim_s_per_wall_s')
        if args.rounds > 1:
            out.write('  median over rounds: ' + ', '.join(
                f'{k} {v:.3f} x' for k, v in result['lockstep_median'].items()) + '\n')
    if not args.skip_realtime:
        out.write(f'realtime ({args.realtime_seconds:g} s per rate, separate processes, '
                  f"collector off, latency = the plant's receive time of the command "
                  f'answering y_k - its send time of y_k, late = latency > dt, missed = no '
                  f'command when the step was due):\n')
        variants = ([('baseline nodes', {}, baseline, {})] if baseline else []) + [
            (f'nodes on {name}', {EXECUTOR_ENV: name}, None, {})
            for name in args.node_executors]
        name = 'events' if 'events' in args.node_executors else args.node_executors[-1]
        if args.recording:
            variants.append((f'{name}, recording', {EXECUTOR_ENV: name}, None,
                             {'record': True}))
        if args.busy_core:
            variants.append((f'{name}, busy core', {EXECUTOR_ENV: name}, None, {'busy': True}))
        rows = realtime(args.realtime_seconds, args.rates, variants, args.rounds, out, floors,
                        workdir, args.probe)
        result['realtime'] = rows
        for label in [v[0] for v in variants] + [f[0] for f in floors]:
            # a plant whose timer falls behind sees few late commands: it must keep real time
            ok = [r['rate_hz'] for r in rows if r['variant'] == label and not r['error']
                  and r['missed_percent'] < 1.0
                  and r['real_time_factor'] >= MIN_REAL_TIME_FACTOR]
            best = max(ok) if ok else None
            result[f'highest_rate_under_1_percent_missed ({label})'] = best
            out.write(f'highest rate with < 1 % missed commands and the plant at >= '
                      f"{MIN_REAL_TIME_FACTOR} x real time ({label}): {best or 'none'} Hz\n")
    if args.experiment_c is not None:
        out.write('experiment C (actuator_fault) in realtime, separate processes, collector on '
                  '(as flexarm-run), against the offline run at the same dt:\n')
        result['experiment_c'] = experiment_c(args.experiment_c or args.rates, out)
    if floors:
        result['floor_comparison'] = floor_table(result, out)
    result['load_average_end'] = os.getloadavg()
    out.write(f'load average at the end {os.getloadavg()[0]:.2f}\n')
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(result, stream, indent=2, default=str)
            stream.write('\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
