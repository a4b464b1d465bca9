"""
Benchmark of the campaign engine: Dask throughput against the single-run rate.

In one invocation:

* the **single-run rate**: the first ``--runs`` runs of the spec, one after the
  other in this process with :func:`~flexarm_ros.campaign.runs.run_one`
  (after one warm-up run: the compiled kernels are loaded from the cache);
* for each ``--workers`` W: the same runs on a Dask ``LocalCluster`` of W
  worker processes (each warmed up by one run first, its cluster start timed
  apart), through :func:`~flexarm_ros.campaign.engine.run_campaign` into a
  fresh directory: throughput, its ratio to W x the single-run rate
  (target >= 0.9), and the engine's overhead per run,
  ``(W x wall - sum of the runs' own times) / runs``;
* the throughput a cluster of N workers would reach, from the measured
  per-run time and overhead: ``N / (t_run + overhead)`` runs per second
  (as long as the scheduler keeps up: Dask's is quoted at ~1 ms per task);
* with ``--starts K``: the machine's busy core-seconds (``/proc/stat``) of a
  process that starts K one-worker clusters in a row, each running one task
  that imports the campaign's run code, with the workers forked from the
  preloaded server (the engine's default) and spawned (Dask's default),
  alternating, ``--repeat`` times.

Usage::

    python bench/bench_campaign.py [--spec paper_detector] [--runs 40] [--workers 1 2]
    python bench/bench_campaign.py --runs 0 --workers --starts 3 --repeat 2
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

from machine import busy_core_seconds  # bench/machine.py (bench/ is no package)

from flexarm_ros.campaign import engine
from flexarm_ros.campaign.engine import load_results, run_campaign
from flexarm_ros.campaign.runs import run_one
from flexarm_ros.campaign.spec import expand, load_spec


def _warm(run):
    """Warm-up on a worker: one short run (compiled kernels loaded)."""
    run_id, data, facts = run
    run_one(run_id, dict(data, duration=1.0, events=[]), [0.05], [1.5], 5.0, facts)
    return os.getpid()


def _import_runs():
    import flexarm_ros.campaign.runs  # noqa: F401 -- what a campaign task imports first
    return os.getpid()


def _starts_child(method, count):
    """In a fresh process: start ``count`` one-worker clusters, one task each."""
    if method == 'spawn':  # Dask's default: the engine's switch to the forkserver left out
        import dask
        engine._worker_start_method = lambda: (dask.config.set({}), False)
    for _ in range(count):
        client, cluster = engine._client(1, None)
        try:
            client.submit(_import_runs, pure=False).result(timeout=300)
        finally:
            client.close()
            cluster.close()


def _starts(count, repeat, out):
    """Busy core-seconds of ``count`` cluster starts, forked against spawned workers."""
    figures = {'forkserver': [], 'spawn': []}
    for _ in range(repeat):
        for method in figures:
            busy, wall = busy_core_seconds(), time.perf_counter()
            subprocess.run([sys.executable, os.path.abspath(__file__), '--starts-child', method,
                            str(count)], check=True)
            figures[method].append((busy_core_seconds() - busy, time.perf_counter() - wall))
    for method, values in figures.items():
        text = ', '.join(f'{b:.2f} core-s ({w:.2f} s)' for b, w in values)
        out.write(f'  {count} one-worker cluster starts, workers {method}: {text}\n')
    return figures


def main(argv=None):
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--spec', default='paper_detector')
    parser.add_argument('--runs', type=int, default=40)
    parser.add_argument('--workers', type=int, nargs='*', default=[1, 2])
    parser.add_argument('--starts', type=int, default=0, metavar='K')
    parser.add_argument('--repeat', type=int, default=2)
    parser.add_argument('--starts-child', nargs=2, metavar=('METHOD', 'K'),
                        help=argparse.SUPPRESS)
    parser.add_argument('--json', metavar='FILE')
    args = parser.parse_args(argv)
    if args.starts_child:
        _starts_child(args.starts_child[0], int(args.starts_child[1]))
        return 0
    spec, base = load_spec(args.spec)
    runs = expand(spec, base)[:args.runs]
    thr, dwell = list(spec.detector.threshold), list(spec.detector.dwell)
    out = sys.stdout
    out.write(f'bench_campaign: {os.cpu_count()} CPUs, spec {spec.name}, {len(runs)} runs of '
              f'{spec.duration or "the base"} s, grid {len(thr)} x {len(dwell)}, load '
              f'{os.getloadavg()[0]:.2f}\n')
    result = {'runs': len(runs), 'clusters': []}
    if args.starts:
        result['starts'] = _starts(args.starts, args.repeat, out)
    if not runs:
        return _finish(args, out, result)
    _warm(runs[0])
    start = time.perf_counter()
    own = [run_one(r[0], r[1], thr, dwell, spec.attribution_window, r[2]) for r in runs]
    single_wall = time.perf_counter() - start
    single_rate = len(runs) / single_wall
    sim_seconds = sum(r['run']['duration'] for r in own)
    out.write(f'  single process: {single_wall:.2f} s, {single_rate:.3f} runs/s '
              f'({single_wall / len(runs) * 1e3:.0f} ms per run, '
              f'{sim_seconds / single_wall:.0f}x real time)\n')
    result.update(single_wall_s=single_wall, single_rate=single_rate)
    for workers in args.workers:
        t0 = time.perf_counter()
        client, cluster = engine._client(workers, None)  # the engine's own local cluster
        client.wait_for_workers(workers)
        started = time.perf_counter() - t0
        client.run(_warm, runs[0])
        with tempfile.TemporaryDirectory(prefix='bench-campaign-') as tmp:
            t1 = time.perf_counter()
            res = run_campaign(spec, runs, tmp, stream=None, client=client)
            wall = time.perf_counter() - t1
            own_times = sum(r['run']['wall_seconds'] for r in load_results(tmp))
            same = sorted(json.dumps(r['run']['flag_switches']) for r in load_results(tmp)) == \
                sorted(json.dumps(r['run']['flag_switches']) for r in own)
        client.close()
        cluster.close()
        rate = len(runs) / wall
        ratio = rate / (workers * single_rate)
        overhead = (workers * wall - own_times) / len(runs)
        out.write(f'  {workers} worker(s): cluster start {started:.2f} s; {wall:.2f} s for the '
                  f'runs, {rate:.3f} runs/s = {ratio:.2f} x {workers} x the single-run rate; '
                  f'overhead {overhead * 1e3:.0f} ms per run (tables written, failed '
                  f'{len(res.failed)}); results equal the single process: {same}\n')
        result['clusters'].append({'workers': workers, 'start_s': started, 'wall_s': wall,
                                   'rate': rate, 'ratio': ratio, 'overhead_s': overhead,
                                   'same_results': same})
    if result['clusters']:
        per_run = single_wall / len(runs)
        overhead = max(0.0, min(c['overhead_s'] for c in result['clusters']))
        for n in (8, 32, 128):
            out.write(f'  expected on {n} workers: {n / (per_run + overhead):.1f} runs/s '
                      f'({per_run * 1e3:.0f} ms per run + {overhead * 1e3:.0f} ms overhead)\n')
        one = [c for c in result['clusters'] if c['workers'] == 1]
        two = [c for c in result['clusters'] if c['workers'] == 2]
        if one and two:
            out.write(f"  scaling 1 -> 2 workers: {two[0]['rate'] / one[0]['rate']:.2f}x\n")
    return _finish(args, out, result)


def _finish(args, out, result):
    out.write(f'load average at the end {os.getloadavg()[0]:.2f}\n')
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(result, stream, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
