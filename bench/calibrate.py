#!/usr/bin/env python3
r"""Sweep the observer's Algorithm 1 settings (eta, sigma) and both fields over the paper's runs.

For every (field, eta, sigma) the three bundled scenarios (experiments A, C, D)
are run offline and scored against the issue's acceptance bounds:

* nominal: flag 2 reached by 12 s and flag 3 never raised in 40 s;
* actuator fault: detected (paper: about 3 s after the fault);
* collisions: both detected (paper: slightly under 2 s each), no flag 3 before
  the first one.

Among the settings that meet every bound, the one whose delays are nearest to
the paper's (sum of absolute differences, with 3 s and 2 s as anchors) is
reported as the recommended default. The full table is written as CSV and as a
Markdown table.

Usage::

    python bench/calibrate.py [--out DIR] [--jobs N] [--quick]
    python bench/calibrate.py --fields closed_loop --etas 0.005,0.01,0.02 \
        --sigmas 0.5,1,2 --tag refine
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import csv
import itertools
import math
import os
import sys
import time

from flexarm_ros.core.metrics import summarize
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation, SimulationError

ETAS = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)
SIGMAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0)
FIELDS = ('open_loop', 'closed_loop')
SCENARIOS = ('nominal', 'actuator_fault', 'collisions')
PAPER_FAULT_DELAY = 3.0
PAPER_COLLISION_DELAY = 2.0


def run_one(job):
    """Run one scenario with one observer setting; return the summary (or the failure)."""
    name, field, eta, sigma = job
    sc = apply_overrides(load_scenario(name), [
        f'observer.field={field}', f'observer.eta={eta!r}', f'observer.sigma={sigma!r}'])
    sim = Simulation.from_scenario(sc)
    try:
        series = sim.run()
    except SimulationError as exc:
        return job, {'diverged': True, 'error': str(exc)}
    summary = summarize(series, sim.events, sc.dt, sc.name)
    summary['diverged'] = False
    return job, summary


def _delays(summary):
    return [ev['detection_delay'] if ev['detected'] else None for ev in summary['events']]


def score(results):
    """Score acceptance and distance to the paper for one (field, eta, sigma)."""
    nom, flt, col = (results[s] for s in SCENARIOS)
    row = {'diverged': any(r['diverged'] for r in (nom, flt, col))}
    if row['diverged']:
        row.update(ok=False, distance=math.inf)
        return row
    n_alarms = sum(1 for sw in nom['flag_switches'] if sw['to'] == 3)
    conv = nom['convergence_time']
    fault_delay = _delays(flt)[0]
    col_delays = _delays(col)
    row.update(
        nominal_convergence=conv,
        nominal_flag3=n_alarms,
        fault_convergence=flt['convergence_time'],
        fault_delay=fault_delay,
        fault_false_alarms=flt['false_alarms']['count'],
        collisions_convergence=col['convergence_time'],
        collision1_delay=col_delays[0],
        collision2_delay=col_delays[1],
        collision1_duration=col['events'][0]['flag3_duration'],
        collision2_duration=col['events'][1]['flag3_duration'],
        collisions_flag3_before_first=col['flag3_before_first_event'],
        collisions_false_alarms=col['false_alarms']['count'],
    )
    ok = (conv is not None and conv <= 12.0 and n_alarms == 0 and fault_delay is not None
          and None not in col_delays and not col['flag3_before_first_event']
          and not flt['flag3_before_first_event'])
    row['ok'] = ok
    if fault_delay is None or None in col_delays:
        row['distance'] = math.inf
    else:
        row['distance'] = (abs(fault_delay - PAPER_FAULT_DELAY)
                           + sum(abs(d - PAPER_COLLISION_DELAY) for d in col_delays))
    return row


COLUMNS = ('field', 'eta', 'sigma', 'ok', 'distance', 'diverged', 'nominal_convergence',
           'nominal_flag3', 'fault_convergence', 'fault_delay', 'fault_false_alarms',
           'collisions_convergence', 'collision1_delay', 'collision1_duration',
           'collision2_delay', 'collision2_duration', 'collisions_flag3_before_first',
           'collisions_false_alarms')


def _fmt(value):
    if value is None:
        return '-'
    if isinstance(value, float):
        return 'inf' if math.isinf(value) else f'{value:.3g}'
    return str(value)


def _floats(text):
    try:
        return tuple(float(v) for v in text.split(','))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f'expected comma-separated numbers: {text!r}') from exc


def _names(text):
    names = tuple(v.strip() for v in text.split(','))
    bad = [n for n in names if n not in FIELDS]
    if bad:
        raise argparse.ArgumentTypeError(f'unknown field {bad[0]!r}; expected {FIELDS}')
    return names


def main(argv=None):
    """Run the sweep and write ``calibration.csv`` and ``calibration.md``."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', default='bench/results', help='output directory')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1)
    parser.add_argument('--quick', action='store_true', help='a 4x3 grid per field')
    parser.add_argument('--fields', type=_names, default=FIELDS,
                        help='comma-separated fields (default: both)')
    parser.add_argument('--etas', type=_floats, help='comma-separated eta values')
    parser.add_argument('--sigmas', type=_floats, help='comma-separated sigma values')
    parser.add_argument('--tag', default='calibration', help='output file stem')
    args = parser.parse_args(argv)
    etas, sigmas = (ETAS[1:5], SIGMAS[1:4]) if args.quick else (ETAS, SIGMAS)
    etas = args.etas or etas
    sigmas = args.sigmas or sigmas
    fields = args.fields
    grid = list(itertools.product(fields, etas, sigmas))
    jobs = [(s, f, e, g) for (f, e, g) in grid for s in SCENARIOS]
    t0 = time.perf_counter()
    results = {}
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for i, (job, summary) in enumerate(pool.map(run_one, jobs), 1):
            results[job] = summary
            print(f'\r{i}/{len(jobs)} runs', end='', file=sys.stderr, flush=True)
    print(file=sys.stderr)
    rows = []
    for field, eta, sigma in grid:
        row = score({s: results[(s, field, eta, sigma)] for s in SCENARIOS})
        row.update(field=field, eta=eta, sigma=sigma)
        rows.append(row)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, args.tag + '.csv'), 'w', newline='') as stream:
        writer = csv.DictWriter(stream, COLUMNS, extrasaction='ignore')
        writer.writeheader()
        writer.writerows(rows)
    lines = ['| ' + ' | '.join(COLUMNS) + ' |', '|' + '---|' * len(COLUMNS)]
    for row in rows:
        lines.append('| ' + ' | '.join(_fmt(row.get(c)) for c in COLUMNS) + ' |')
    with open(os.path.join(args.out, args.tag + '.md'), 'w') as stream:
        stream.write('\n'.join(lines) + '\n')
    passing = sorted((r for r in rows if r['ok']), key=lambda r: r['distance'])
    print(f'{len(jobs)} runs in {time.perf_counter() - t0:.1f} s; '
          f'{len(passing)} of {len(rows)} settings meet every bound')
    for field in fields:
        best = [r for r in passing if r['field'] == field]
        if best:
            b = best[0]
            print(f'best {field}: eta={b["eta"]:g} sigma={b["sigma"]:g} '
                  f'(fault delay {_fmt(b["fault_delay"])} s, collision delays '
                  f'{_fmt(b["collision1_delay"])} / {_fmt(b["collision2_delay"])} s, '
                  f'nominal convergence {_fmt(b["nominal_convergence"])} s)')
        else:
            print(f'best {field}: no setting meets every bound')
    return 0


if __name__ == '__main__':
    sys.exit(main())
