"""
Many short graphs in processes mode: how often a node does not end at the stop.

Each loop runs ``--runs`` graphs of the ``actuator_fault`` scenario
(``duration=D``, the fault at 0.1 s, no markers, no recording) one after
the other, each with :func:`flexarm_ros.orchestrator.run_graph`, and counts

* the nodes that did not end on SIGINT (stopped by SIGTERM or SIGKILL, or
  with an exit code other than 0): a Fast DDS participant deletion that
  deadlocked against the discovery of other nodes stopping, in the runs of
  this script before the stop went one node at a time;
* the runs that did not end ``ok`` (with their error);
* the requests of ``~/connected`` or ``~/start`` sent again after an answer
  that did not come (``asking again`` in the output).

``--loops L`` runs L such loops at once, each in a process and on a DDS domain
of its own (the load of three pytest-xdist workers on two cores, as CI runs).
``--stop together`` sends the SIGINTs to all the nodes of a graph at once, as
the orchestrator did before; the default is its stop now, one node at a time.
Usage::

    python bench/graph_stops.py [--runs 100] [--loops 3] [--stop one-at-a-time|together]
                                [--duration 0.3] [--domain 61]

The runs that failed keep their output in ``graph_stops_<domain>_<run>.log``
in the working directory.
"""

import argparse
import functools
import io
import json
import os
import statistics
import subprocess
import sys
import time

from machine import busy_core_seconds  # bench/machine.py (bench/ is no package)


def one_loop(runs, duration, stop, out):
    """Run the graphs; print one JSON line per run to ``out``."""
    from flexarm_ros.core.scenario import apply_overrides, load_scenario
    from flexarm_ros.orchestrator import run as run_module
    from flexarm_ros.orchestrator import run_graph, RunOptions
    from flexarm_ros.orchestrator.processes import stop_processes
    if stop == 'together':
        run_module.stop_processes = functools.partial(stop_processes, one_at_a_time=False)
    scenario = apply_overrides(load_scenario('actuator_fault'),
                               [f'duration={duration}', 'events[0].start=0.1'])
    domain = os.environ.get('ROS_DOMAIN_ID')
    for k in range(runs):
        log = io.StringIO()
        t0 = time.monotonic()
        result = run_graph(scenario, RunOptions(mode='processes', namespace=f'stops{k}',
                                                output=log, markers=False))
        wall = time.monotonic() - t0
        stops = result.graph.get('stop', {})
        not_sigint = sorted(name for name, code in result.exit_codes.items()
                            if code != 0 or stops.get(name, {}).get('ended_by') != 'SIGINT')
        text = log.getvalue()
        # the stop's wall time: the nodes' times one after the other, or the longest
        seconds = [v['seconds'] or 0.0 for v in stops.values()] or [0.0]
        stop_wall = sum(seconds) if stop == 'one-at-a-time' else max(seconds)
        row = {'run': k, 'status': result.status, 'error': result.error, 'wall': round(wall, 3),
               'stop_seconds': round(stop_wall, 4),
               'not_sigint': {name: [result.exit_codes.get(name),
                                     stops.get(name, {}).get('ended_by')]
                              for name in not_sigint},
               'asked_again': text.count('asking again')}
        if not_sigint or result.status != 'ok':
            with open(f'graph_stops_{domain}_{k}.log', 'w', encoding='utf-8') as stream:
                stream.write(text)
        out.write(json.dumps(row) + '\n')
        out.flush()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=100, help='graphs per loop')
    parser.add_argument('--loops', type=int, default=3, help='loops at once')
    parser.add_argument('--stop', choices=('one-at-a-time', 'together'),
                        default='one-at-a-time')
    parser.add_argument('--duration', type=float, default=0.3, help='sim time per graph [s]')
    parser.add_argument('--domain', type=int, default=61, help="the first loop's ROS_DOMAIN_ID")
    parser.add_argument('--loop', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.loop:
        one_loop(args.runs, args.duration, args.stop, sys.stdout)
        return 0
    procs = []
    t0, busy0 = time.monotonic(), busy_core_seconds()
    for i in range(args.loops):
        env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain + i),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        procs.append(subprocess.Popen(
            [sys.executable, __file__, '--loop', '--runs', str(args.runs), '--stop', args.stop,
             '--duration', str(args.duration)], env=env, stdout=subprocess.PIPE, text=True))
    rows = []
    for i, proc in enumerate(procs):
        for line in proc.stdout:
            row = json.loads(line)
            row['loop'] = i
            rows.append(row)
            if row['not_sigint'] or row['status'] != 'ok':
                print(f'loop {i} run {row["run"]}: {row["status"]} {row["error"] or ""} '
                      f'not ended by SIGINT with 0: {row["not_sigint"]}', flush=True)
        proc.wait()
    hung = sum(1 for r in rows if r['not_sigint'])
    failed = sum(1 for r in rows if r['status'] != 'ok')
    print(f'stop {args.stop}: {len(rows)} graphs in {time.monotonic() - t0:.0f} s, '
          f'{busy_core_seconds() - busy0:.0f} busy core-s '
          f'({args.loops} loops at once, duration {args.duration:g} s)')
    print(f'  graphs with a node not ended by SIGINT with 0: {hung}')
    print(f'  runs not ok: {failed}')
    print(f'  requests sent again after no answer: {sum(r["asked_again"] for r in rows)}')
    if rows:
        print(f'  wall per graph: median {statistics.median(r["wall"] for r in rows):.2f} s; '
              f'its stop: median '
              f'{statistics.median(r["stop_seconds"] for r in rows):.3f} s, '
              f'max {max(r["stop_seconds"] for r in rows):.3f} s')
    return 0 if len(rows) == args.loops * args.runs else 1


if __name__ == '__main__':
    sys.exit(main())
