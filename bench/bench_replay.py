"""
Benchmark of ``flexarm-replay`` (:class:`flexarm_ros.replay.Replayer`).

Records an offline run (``flexarm-sim``'s loop, written as the node graph's
topics by :func:`flexarm_ros.bag.offline.write_sim_bag`, about 13 messages
per 1 ms step) and replays it in this process, without subscribers, on a
domain of its own:

* ``--rate 0`` throughput: bag messages per wall second and bag (sim)
  seconds per wall second, for all topics and for the four inputs of a
  re-diagnosis (encoders, tip_deflection/stamped, torque_command,
  reference), next to the speed of reading the bag alone (the reader's
  share of the cost);
* ``--rate 1``: lateness of the publications against their schedule
  (p50, p99, max), for all topics and for the four inputs.

Usage::

    python bench/bench_replay.py [--scenario nominal] [--duration 10] [--json FILE]

The machine's load average is printed with the figures: on a shared 2-core
machine they move with whatever else runs.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions

from flexarm_ros.bag import open_bag
from flexarm_ros.bag.offline import write_sim_bag
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation
from flexarm_ros.replay import Replayer

#: The inputs of a re-diagnosis (relative to the recorded namespace).
INPUTS = ['encoders', 'tip_deflection/stamped', 'torque_command', 'reference']


def parse_args(argv=None):
    """Parse the command line of the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', default='nominal', help='bundled scenario or YAML file')
    parser.add_argument('--duration', type=float, default=10.0,
                        help='simulated seconds of the recorded run (default: %(default)s)')
    parser.add_argument('--skip-rate-1', action='store_true',
                        help='only the rate-0 throughput')
    parser.add_argument('--json', metavar='FILE', help='also write the figures as JSON')
    return parser.parse_args(argv)


def record(scenario, path):
    """Simulate ``scenario`` and write its bag; returns (sim wall time, write wall time)."""
    start = time.perf_counter()
    series = Simulation.from_scenario(scenario).run()
    simulated = time.perf_counter() - start
    start = time.perf_counter()
    write_sim_bag(path, scenario, series)
    return simulated, time.perf_counter() - start


def read_speed(path, topics=None):
    """Messages per second and bag seconds per second of iterating the bag, no publishing."""
    with open_bag(path) as reader:
        names = None
        if topics:
            ns = reader.metadata('flexarm').get('namespace', '/flexarm')
            names = [f'{ns}/{t}' for t in topics]
        start = time.perf_counter()
        count = 0
        first = last = None
        for msg in reader.messages(topics=names):
            count += 1
            first = msg.log_time_ns if first is None else first
            last = msg.log_time_ns
        wall = time.perf_counter() - start
    return {'messages_per_second': count / wall, 'speed': (last - first) / 1e9 / wall,
            'messages': count, 'wall_time': wall}


def replay(path, context, rate, topics=None):
    """Replay once in this process; returns the result's figures."""
    with Replayer(path, context=context, rate=rate, topics=topics) as replayer:
        result = replayer.run()
    figures = result.as_dict()
    figures['lateness_ms'] = ({k: v * 1e3 for k, v in figures['lateness'].items()}
                              if figures['lateness'] else None)
    del figures['counts'], figures['lateness']
    return figures


def main(argv=None):
    """Run the benchmark and print its figures."""
    args = parse_args(argv)
    scenario = apply_overrides(load_scenario(args.scenario), [f'duration={args.duration}'])
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 101))
    out = {'scenario': scenario.name, 'duration': scenario.duration,
           'load_average_before': os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, 'run.mcap')
        simulated, written = record(scenario, path)
        with open_bag(path) as reader:
            out['bag'] = {'messages': reader.message_count, 'topics': len(reader.topics),
                          'bytes': os.path.getsize(path)}
        print(f'{scenario.name}, {scenario.duration:g} s at {scenario.dt:g} s: '
              f"{out['bag']['messages']} messages on {out['bag']['topics']} topics, "
              f"{out['bag']['bytes'] / 1e6:.1f} MB (simulated in {simulated:.2f} s, "
              f'written in {written:.2f} s)')
        print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
        out['read'] = {'all': read_speed(path), 'inputs': read_speed(path, INPUTS)}
        for key, label in (('all', 'all topics'), ('inputs', 'the 4 inputs')):
            r = out['read'][key]
            print(f"read only, {label:<12}: {r['messages_per_second']:9.0f} messages/s, "
                  f"{r['speed']:6.2f} bag s per wall s")
        context = Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            out['rate_0'] = {'all': replay(path, context, 0.0),
                             'inputs': replay(path, context, 0.0, INPUTS)}
            for key, label in (('all', 'all topics'), ('inputs', 'the 4 inputs')):
                r = out['rate_0'][key]
                print(f"--rate 0, {label:<12}: {r['messages_per_second']:9.0f} messages/s "
                      f"(+ {r['clock_messages']} clock), {r['speed']:6.2f} bag s per wall s")
            if not args.skip_rate_1:
                out['rate_1'] = {'all': replay(path, context, 1.0),
                                 'inputs': replay(path, context, 1.0, INPUTS)}
                for key, label in (('all', 'all topics'), ('inputs', 'the 4 inputs')):
                    r = out['rate_1'][key]
                    late = r['lateness_ms']
                    print(f"--rate 1, {label:<12}: lateness p50 {late['p50']:.3f} ms, "
                          f"p99 {late['p99']:.3f} ms, max {late['max']:.3f} ms "
                          f"({r['speed']:.4f} x achieved)")
        finally:
            rclpy.try_shutdown(context=context)
    out['load_average_after'] = os.getloadavg()
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(out, stream, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
