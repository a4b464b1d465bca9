"""
The cost of a ``flexarm-run``: node processes forked from the forkserver, or executed.

Runs ``flexarm-run SCENARIO -p duration=D --no-record`` (processes mode, the
whole graph) ``--repeat`` times with each way of starting the node
processes, alternating, and prints for each run its wall time and the
machine's busy core-seconds over it (``/proc/stat``: the forked nodes are
children of the forkserver, not of the command, so the command's own
rusage does not see them; run on an otherwise idle machine). Usage::

    python bench/bench_start.py [--repeat 3] [--duration 1] [--scenario nominal]
"""

import argparse
import os
import statistics
import subprocess
import sys
import time

from machine import busy_core_seconds  # bench/machine.py (bench/ is no package)

from flexarm_ros.orchestrator.forked import FORK_ENV


def run_once(scenario, duration, fork, domain):
    """Run the graph once; return ``(wall s, busy core-s)``."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env[FORK_ENV] = '1' if fork else '0'
    command = [sys.executable, '-m', 'flexarm_ros.cli.run', scenario, '-p',
               f'duration={duration}', '--no-record', '--namespace', 'bench_start']
    busy0, wall0 = busy_core_seconds(), time.monotonic()
    proc = subprocess.run(command, env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    wall, busy = time.monotonic() - wall0, busy_core_seconds() - busy0
    if proc.returncode != 0:
        raise SystemExit(f'flexarm-run failed ({proc.returncode}):\n{proc.stderr[-2000:]}')
    return wall, busy


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--duration', type=float, default=1.0)
    parser.add_argument('--scenario', default='nominal')
    parser.add_argument('--domain', type=int, default=1 + os.getpid() % 101)
    args = parser.parse_args(argv)
    results = {'executed': [], 'forked': []}
    for _ in range(args.repeat):
        for label, fork in (('executed', False), ('forked', True)):
            wall, busy = run_once(args.scenario, args.duration, fork, args.domain)
            results[label].append((wall, busy))
            print(f'{label:9s} wall {wall:6.2f} s  busy {busy:6.2f} core-s', flush=True)
    print(f'\n{args.scenario}, {args.duration} s of sim time, {os.cpu_count()} cores; '
          f'medians of {args.repeat}:')
    med = {k: (statistics.median(w for w, _ in v), statistics.median(b for _, b in v))
           for k, v in results.items()}
    for label, (wall, busy) in med.items():
        print(f'  {label:9s} wall {wall:6.2f} s  busy {busy:6.2f} core-s')
    print(f'  forked / executed: wall {med["forked"][0] / med["executed"][0]:.2f}, '
          f'busy {med["forked"][1] / med["executed"][1]:.2f}')


if __name__ == '__main__':
    main()
