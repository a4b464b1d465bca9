"""
Benchmark of the recording: its cost to the lockstep loop, the writer, the recorder node.

Prints, in one run:

* lockstep throughput (simulated seconds per wall second, as the plant
  reports it at ``run complete``) of the same scenario without and with the
  ``recorder`` node, side by side and as a ratio, in one process and as
  separate processes (the recorder as a sixth process, as ``flexarm-run``
  records by default); the runs of a pair alternate, so that the load of the
  machine moves both alike, and ``--repeats`` gives several pairs;
* :class:`~flexarm_ros.bag.BagWriter` write throughput in messages/s and MB/s
  of JointState-size CDR payloads (the 8 positions and 8 velocities of
  ``sim/state`` with their names; random values, 1000 distinct payloads), for
  each compression;
* the recorder node's per-message callback cost (the raw subscription's
  callback called directly with CDR bytes: clock, stamp, queue) and the time
  its writer thread takes per message to drain the queue into the file.

Usage::

    python bench/bench_bag.py [--seconds 2] [--repeats 1] [--messages 50000] [--json FILE]
    python bench/bench_bag.py --skip-graph

The default run takes about two minutes on a loaded 2-core machine (mostly the
node processes' start). The machine's load average is printed with the
figures: on a shared machine they move with whatever else runs.
"""

import argparse
import json
import os
import shlex
import statistics
import sys
import tempfile
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from flexarm_ros.bag import BagWriter, COMPRESSIONS, open_bag
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.nodes.common import joint_state, SENSOR_QOS, stamp_from_ns, STATE_NAMES
from flexarm_ros.nodes.recorder import RecorderNode
from flexarm_ros.orchestrator import DEFAULT_EXECUTOR, GraphRun, ros_environment, RunOptions


def _scenario(seconds):
    return apply_overrides(load_scenario('actuator_fault'),
                           [f'duration={seconds}', 'dt=0.001', 'events=[]'])


def _state_message(k, rng):
    """Return a ``sim/state`` JointState of step ``k`` with random values."""
    values = rng.normal(0.0, 1.0, 8)
    return joint_state(stamp_from_ns(k * 1_000_000), STATE_NAMES, values[:4], values[4:])


def _float(status, key):
    try:
        return float(status[key])
    except (KeyError, ValueError):
        return float('nan')


def _run_once(scenario, opts):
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
    status = dict(run.collector.plant_status) if run.collector is not None else {}
    facts = run.graph_facts()
    recording = facts.get('recording') or {}
    if recording.get('error') and error is None:
        error = f"recording: {recording['error'].splitlines()[0]}"
    return _float(status, 'sim_seconds_per_wall_second'), recording, error


def graph(seconds, repeats, stream):
    """Lockstep throughput without and with recording, per mode; returns rows."""
    rows = []
    tmp = tempfile.mkdtemp(prefix='bench-bag-')
    sc = _scenario(seconds)
    for mode in ('in-process', 'processes'):
        pairs = []
        for rep in range(repeats):
            pair = {}
            for record in (False, True):
                ns = f"bench_bag_{mode.replace('-', '_')}_{rep}_{int(record)}"
                path = os.path.join(tmp, f'{ns}.mcap') if record else None
                opts = RunOptions(mode=mode, executor=DEFAULT_EXECUTOR, namespace=ns,
                                  output=None, record=path)
                load = os.getloadavg()[0]
                speed, recording, error = _run_once(sc, opts)
                pair['record' if record else 'plain'] = {
                    'sim_s_per_wall_s': speed, 'load_before': round(load, 2), 'error': error,
                    'messages': recording.get('messages'),
                    'file_bytes': os.path.getsize(path) if path and os.path.exists(path)
                    else None}
            pairs.append(pair)
            plain, rec = pair['plain'], pair['record']
            ratio = rec['sim_s_per_wall_s'] / plain['sim_s_per_wall_s']
            pair['ratio'] = ratio
            errors = '; '.join(e for e in (plain['error'], rec['error']) if e)
            stream.write(f"  {mode:<11} without {plain['sim_s_per_wall_s']:7.3f} x   with "
                         f"{rec['sim_s_per_wall_s']:7.3f} x   ratio {ratio:5.3f}   "
                         f"({rec['messages']} messages, {rec['file_bytes']} bytes; load "
                         f"{plain['load_before']:.1f} / {rec['load_before']:.1f})"
                         + (f'   ERROR {errors}' if errors else '') + '\n')
            stream.flush()
        ratios = [p['ratio'] for p in pairs]
        rows.append({'mode': mode, 'executor': DEFAULT_EXECUTOR, 'sim_seconds': seconds,
                     'pairs': pairs, 'median_ratio': statistics.median(ratios)})
        if repeats > 1:
            stream.write(f'  {mode:<11} median ratio with/without recording: '
                         f'{statistics.median(ratios):.3f}\n')
    return rows


def writer(messages, stream):
    """Measure the BagWriter throughput per compression; return rows."""
    rows = []
    rng = np.random.default_rng(1)
    payloads = [serialize_message(_state_message(k, rng)) for k in range(1000)]
    size = len(payloads[0])
    tmp = tempfile.mkdtemp(prefix='bench-bag-writer-')
    for compression in COMPRESSIONS:
        path = os.path.join(tmp, f'writer_{compression}.mcap')
        t0 = time.perf_counter()
        with BagWriter(path, compression=compression) as bag:
            bag.add_topic('/flexarm/sim/state', 'sensor_msgs/msg/JointState', [SENSOR_QOS])
            for k in range(messages):
                ns = k * 1_000_000
                bag.write('/flexarm/sim/state', payloads[k % 1000], ns, ns)
        wall = time.perf_counter() - t0
        file_bytes = os.path.getsize(path)
        row = {'compression': compression, 'messages': messages, 'payload_bytes': size,
               'messages_per_s': messages / wall,
               'payload_mb_per_s': messages * size / wall / 1e6, 'file_bytes': file_bytes,
               'ratio': file_bytes / (messages * size)}
        with open_bag(path) as bag:
            assert bag.message_count == messages
        rows.append(row)
        stream.write(f"  {compression:<5} {row['messages_per_s']:10.0f} messages/s   "
                     f"{row['payload_mb_per_s']:6.1f} MB/s of payload   file "
                     f"{row['ratio']:.2f} x the payload\n")
        stream.flush()
    return rows


def recorder_callback(messages, stream):
    """Per-message cost of the recorder's callback and of its writer thread."""
    context = Context()
    kwargs = {'context': context, 'signal_handler_options': SignalHandlerOptions.NO}
    if os.environ.get('ROS_DOMAIN_ID'):
        kwargs['domain_id'] = int(os.environ['ROS_DOMAIN_ID'])
    rclpy.init(**kwargs)
    tmp = tempfile.mkdtemp(prefix='bench-bag-recorder-')
    ns = f'/bench_bag_cb_{os.getpid()}'
    source = Node('source', namespace=ns, context=context)
    source.create_publisher(JointState, 'sim/state', SENSOR_QOS)
    rec = RecorderNode(context=context, namespace=ns, parameter_overrides=[
        Parameter('path', value=os.path.join(tmp, 'callback.mcap')),
        Parameter('topics', value=['sim/state']),
        Parameter('queue_size', value=messages + 1)])
    topic = f'{ns}/sim/state'
    deadline = time.monotonic() + 10.0
    while topic not in rec.topics and time.monotonic() < deadline:
        rec.discover()
        time.sleep(0.05)
    row = {}
    try:
        callback = rec._records[topic].subscription.callback
        rng = np.random.default_rng(2)
        payloads = [serialize_message(_state_message(k, rng)) for k in range(1000)]
        t0 = time.perf_counter()
        for k in range(messages):
            callback(payloads[k % 1000])
        cb_wall = time.perf_counter() - t0
        while rec.written < messages and time.perf_counter() - t0 < 120.0:
            time.sleep(0.001)
        drain_wall = time.perf_counter() - t0
        row = {'messages': messages, 'callback_us': cb_wall / messages * 1e6,
               'written_per_s': rec.written / drain_wall}
        stream.write(f"  callback {row['callback_us']:.2f} us per message (clock, stamp, "
                     f"enqueue); writer thread {row['written_per_s']:.0f} messages/s "
                     f'(zstd, with the callbacks running meanwhile)\n')
    except (KeyError, AttributeError) as exc:
        stream.write(f'  recorder callback: not measured ({exc})\n')
    finally:
        rec.destroy_node()
        source.destroy_node()
        rclpy.try_shutdown(context=context)
    return row


def main(argv=None):
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=2.0,
                        help='simulated seconds of each lockstep run (default: %(default)s)')
    parser.add_argument('--repeats', type=int, default=1,
                        help='pairs of runs (without, with recording) per mode')
    parser.add_argument('--messages', type=int, default=50_000,
                        help='messages of the writer and callback measurements')
    parser.add_argument('--skip-graph', action='store_true', help='no lockstep runs')
    parser.add_argument('--json', metavar='FILE', help='also write the figures as JSON')
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    os.environ.update({k: v for k, v in ros_environment(None).items()
                       if k.startswith('ROS_')})
    if not os.environ.get('ROS_DOMAIN_ID'):
        os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 101)
    out = sys.stdout
    command = ' '.join(shlex.quote(a) for a in [sys.executable, sys.argv[0]] + argv)
    out.write(f'$ {command}\n')
    out.write(f"bench_bag: {os.cpu_count()} CPUs, ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, "
              f'load average {os.getloadavg()[0]:.2f}\n')
    result = {'command': command, 'cpus': os.cpu_count()}
    if not args.skip_graph:
        out.write(f'lockstep throughput ({args.seconds:g} s of actuator_fault without events, '
                  f'dt = 1 ms, collector on, executor {DEFAULT_EXECUTOR}), sim s per wall s, '
                  f'without and with the recorder:\n')
        result['graph'] = graph(args.seconds, args.repeats, out)
    out.write(f'BagWriter.write, {args.messages} sim/state JointState messages:\n')
    result['writer'] = writer(args.messages, out)
    out.write(f'recorder node, {args.messages} messages:\n')
    result['recorder'] = recorder_callback(args.messages, out)
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(result, stream, indent=2, default=str)
            stream.write('\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
