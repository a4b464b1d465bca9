"""
Benchmark of the node graph run by the orchestrator (``flexarm-run``).

Prints, in one run:

* lockstep throughput (simulated seconds per wall second, as the plant
  reports it at ``run complete``) of the five-node graph as separate
  processes and in one process on each executor of
  :data:`flexarm_ros.orchestrator.EXECUTORS`, with the collector recording
  every series as ``flexarm-run`` does;
* realtime mode at sensor rates of 250, 500, 1000 and 2000 Hz (the plant's
  ``dt``): the share of steps whose command missed its step, counted by the
  plant (``commands_missed`` / (``commands_missed`` + ``commands_on_time``)),
  the real-time factor the plant's timer achieved (a rate counts as kept only
  with fewer than 1 % misses and at least 0.95 x real time: a plant whose timer
  falls behind waits for the commands), and the sensor-to-command
  latency (a probe node in its own context and thread subscribes to
  ``encoders`` and ``torque_command``: wall receive time of the command of
  step ``k`` minus that of the encoders of step ``k``; the plant does not
  expose the latency itself). The realtime runs are separate processes with
  the collector off (``/diagnostics`` only), so that it does not take CPU from
  the loop.

Usage::

    python bench/bench_graph.py [--seconds 3] [--realtime-seconds 5] [--json FILE]
    python bench/bench_graph.py --skip-realtime
    python bench/bench_graph.py --rates 500 1000

The machine's load average is printed with the figures: on a shared 2-core
machine they move with whatever else runs.
"""

import argparse
import json
import os
import sys
import tempfile
import threading
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.nodes.common import COMMAND_QOS, SENSOR_QOS, Topics
from flexarm_ros.orchestrator import (
    DEFAULT_EXECUTOR, EXECUTORS, GraphRun, normalize_namespace, ros_environment, RunOptions)

RATES = (250, 500, 1000, 2000)
#: A realtime run counts only if the plant's timer kept this share of real time.
MIN_REAL_TIME_FACTOR = 0.95
#: ``--node-on-events``: run a node module with ``rclpy.spin`` on an EventsExecutor.
NODE_ON_EVENTS = '--node-on-events'


def _node_on_events(argv):
    """
    Run ``-m flexarm_ros.nodes.<name> ...`` with ``rclpy.spin`` replaced (an experiment).

    The nodes' ``common.run`` spins with ``rclpy.spin`` (a
    SingleThreadedExecutor); this measures what an EventsExecutor there would
    give, without changing the nodes.
    """
    import runpy

    from rclpy.experimental.events_executor import EventsExecutor

    def spin(node, executor=None):
        executor = EventsExecutor(context=node.context)
        executor.add_node(node)
        while node.context.ok():
            executor.spin_once(timeout_sec=0.05)

    rclpy.spin = spin
    module = argv[argv.index('-m') + 1]
    sys.argv = [module] + argv[argv.index('-m') + 2:]
    runpy.run_module(module, run_name='__main__', alter_sys=True)


def _events_python(workdir):
    """Write an executable that :class:`RunOptions` can use as the nodes' interpreter."""
    path = os.path.join(workdir, 'python-nodes-on-events')
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write(f'#!/bin/sh\nexec {sys.executable} {os.path.abspath(__file__)} '
                     f'{NODE_ON_EVENTS} "$@"\n')
    os.chmod(path, 0o755)
    return path


class LatencyProbe(Node):
    """Wall receive times of ``encoders`` and ``torque_command`` by stamp."""

    def __init__(self, namespace, context):
        super().__init__('latency_probe', namespace=namespace, context=context,
                         start_parameter_services=False)
        self.encoders = {}
        self.commands = {}
        self.create_subscription(JointState, Topics.ENCODERS, self._encoders, SENSOR_QOS)
        self.create_subscription(JointState, Topics.TORQUE_COMMAND, self._command, COMMAND_QOS)

    def _encoders(self, msg):
        st = msg.header.stamp
        self.encoders[st.sec * 1_000_000_000 + st.nanosec] = time.monotonic()

    def _command(self, msg):
        st = msg.header.stamp
        self.commands[st.sec * 1_000_000_000 + st.nanosec] = time.monotonic()

    def latencies(self):
        """Command minus encoders receive time of every step both were seen [s]."""
        common = sorted(set(self.encoders) & set(self.commands))
        return np.array([self.commands[k] - self.encoders[k] for k in common])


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
        self._stop.set()
        self._thread.join(5.0)
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _scenario(seconds, dt=1e-3):
    return apply_overrides(load_scenario('actuator_fault'),
                           [f'duration={seconds}', f'dt={dt}', 'events=[]'])


def _run(scenario, opts, probe_ns=None):
    """Run the graph once; returns (graph facts, plant status, latencies or None, error)."""
    probe = ProbeThread(probe_ns) if probe_ns else None
    run = GraphRun(scenario, opts)
    error = None
    try:
        run.start()
        if run.wait() != 'ok':
            error = run.error
    except Exception as exc:  # noqa: B902 - a failed configuration is reported, not fatal
        error = f'{type(exc).__name__}: {exc}'
    finally:
        run.stop()
    latencies = probe.node.latencies() if probe else None
    if probe:
        probe.close()
    status = dict(run.collector.plant_status) if run.collector is not None else {}
    return run.graph_facts(), status, latencies, error


def _float(status, key):
    try:
        return float(status[key])
    except (KeyError, ValueError):
        return float('nan')


def lockstep(seconds, executors, stream, events_nodes=True):
    """Lockstep throughput of every configuration; returns rows."""
    rows = []
    configs = [('processes', DEFAULT_EXECUTOR, None)]
    if 'events' in EXECUTORS and events_nodes:
        configs.append(('processes', DEFAULT_EXECUTOR, 'events'))
    configs += [('in-process', ex, None) for ex in executors]
    tmp = tempfile.mkdtemp(prefix='bench-graph-')
    for mode, executor, nodes in configs:
        sc = _scenario(seconds)
        ns = f'bench_{mode.replace("-", "_")}_{executor}' + (f'_{nodes}' if nodes else '')
        python = _events_python(tmp) if nodes else None
        opts = RunOptions(mode=mode, executor=executor, namespace=ns, output=None,
                          python=python)
        load = os.getloadavg()[0]
        facts, status, _, error = _run(sc, opts)
        row = {'mode': mode, 'executor': executor, 'node_executor': nodes or 'rclpy.spin',
               'sim_seconds': seconds,
               'sim_s_per_wall_s': _float(status, 'sim_seconds_per_wall_second'),
               'step_timeouts': facts.get('step_timeouts'),
               'missing_samples': facts.get('missing_samples', {}),
               'wall_time': facts.get('wall_time'), 'load_before': round(load, 2),
               'error': error}
        rows.append(row)
        where = 'separate processes' if mode == 'processes' else 'one process'
        if nodes:
            where += ', nodes on ' + nodes
        stream.write(f"  {where:<34} {executor:<7} {row['sim_s_per_wall_s']:8.3f} x   "
                     f"timeouts {row['step_timeouts']}   wall {row['wall_time']} s   "
                     f'load {load:.1f}' + (f'   ERROR {error}' if error else '') + '\n')
        stream.flush()
    return rows


def realtime(seconds, rates, stream, nodes=None):
    """Realtime miss share, achieved rate and latency per sensor rate; returns rows."""
    rows = []
    for rate in rates:
        dt = 1.0 / rate
        sc = _scenario(seconds, dt)
        ns = f'bench_rt_{rate}'
        python = _events_python(tempfile.mkdtemp(prefix='bench-graph-')) if nodes else None
        opts = RunOptions(mode='processes', clock_mode='realtime', namespace=ns + (nodes or ''),
                          collect=False, output=None, python=python)
        load = os.getloadavg()[0]
        facts, status, lat, error = _run(sc, opts, normalize_namespace(opts.namespace))
        missed = facts.get('commands_missed')
        ontime = facts.get('commands_on_time')
        total = (missed or 0) + (ontime or 0)
        share = 100.0 * missed / total if total else float('nan')
        row = {'rate_hz': rate, 'node_executor': nodes or 'rclpy.spin', 'steps': total,
               'missed': missed, 'missed_percent': share,
               'real_time_factor': _float(status, 'sim_seconds_per_wall_second'),
               'latency_samples': int(lat.size) if lat is not None else 0,
               'load_before': round(load, 2), 'error': error}
        if lat is not None and lat.size:
            row['latency_p50_ms'] = float(np.percentile(lat, 50) * 1e3)
            row['latency_p99_ms'] = float(np.percentile(lat, 99) * 1e3)
        rows.append(row)
        p50 = row.get('latency_p50_ms', float('nan'))
        p99 = row.get('latency_p99_ms', float('nan'))
        label = 'nodes on ' + (nodes or 'rclpy.spin')
        stream.write(f'  {label:<20} {rate:5d} Hz   missed {share:6.2f} % of {total:6d} steps   '
                     f"plant at {row['real_time_factor']:.3f} x real time   "
                     f'latency p50 {p50:7.3f} ms  p99 {p99:8.3f} ms   load {load:.1f}'
                     + (f'   ERROR {error}' if error else '') + '\n')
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
    parser.add_argument('--executors', nargs='+', default=list(EXECUTORS),
                        help='in-process executors (default: all available)')
    parser.add_argument('--no-events-nodes', action='store_true',
                        help='skip the runs with the node processes on an EventsExecutor')
    parser.add_argument('--skip-lockstep', action='store_true')
    parser.add_argument('--skip-realtime', action='store_true')
    parser.add_argument('--json', metavar='FILE', help='also write the figures as JSON')
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == NODE_ON_EVENTS:
        _node_on_events(argv[1:])
        return 0
    args = parser.parse_args(argv)
    os.environ.update({k: v for k, v in ros_environment(None).items()
                       if k.startswith('ROS_')})
    if not os.environ.get('ROS_DOMAIN_ID'):
        os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 101)
    out = sys.stdout
    out.write(f"bench_graph: {os.cpu_count()} CPUs, ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, "
              f'load average {os.getloadavg()[0]:.2f}; collector executor {DEFAULT_EXECUTOR}\n')
    result = {'cpus': os.cpu_count(), 'default_executor': DEFAULT_EXECUTOR}
    if not args.skip_lockstep:
        out.write(f'lockstep throughput ({args.seconds:g} s of actuator_fault without events, '
                  f'dt = 1 ms, collector on), sim s per wall s:\n')
        result['lockstep'] = lockstep(args.seconds, args.executors, out,
                                      not args.no_events_nodes)
    if not args.skip_realtime:
        out.write(f'realtime ({args.realtime_seconds:g} s per rate, separate processes, '
                  f'collector off, latency = torque_command(k) - encoders(k) receive):\n')
        variants = [None] + (['events'] if 'events' in EXECUTORS and not args.no_events_nodes
                             else [])
        result['realtime'] = []
        for nodes in variants:
            rows = realtime(args.realtime_seconds, args.rates, out, nodes)
            result['realtime'] += rows
            # a plant whose timer falls behind sees few late commands: it must keep real time
            ok = [r['rate_hz'] for r in rows if r['missed_percent'] < 1.0 and not r['error']
                  and r['real_time_factor'] >= MIN_REAL_TIME_FACTOR]
            best = max(ok) if ok else None
            result[f"highest_rate_under_1_percent_missed_{nodes or 'rclpy_spin'}"] = best
            out.write(f'highest rate with < 1 % missed commands and the plant at >= '
                      f'{MIN_REAL_TIME_FACTOR} x real time (nodes on '
                      f"{nodes or 'rclpy.spin'}): {best or 'none'} Hz\n")
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(result, stream, indent=2, default=str)
            stream.write('\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
