#!/usr/bin/env python3
"""
Design of the residual detector's elastic bound term on a campaign of its own.

The bound of the residual detector on joint i is ``threshold_i + relative
u_bar_i + elastic_i m_bar`` (:mod:`flexarm_ros.core.residual`), ``m_bar``
the low-passed magnitude of the estimated modal elastic forces. The term
does not change the filter, only the statistic, so one simulation per run
gives every ``elastic`` setting: this script simulates the runs of a
campaign spec (default ``residual_design``: the events of the evaluation
campaign ``residual_detector`` drawn with another seed), runs the detector
at the spec's base settings with ``elastic = (0, 0)`` and ``(1, 1)`` (their
bounds differ by ``m_bar``), and prints for each setting of a grid the
false alarms over the nominal hours, the events detected and the median
detection delays, counted as the campaigns count them
(:func:`~flexarm_ros.campaign.runs.setting_figures`).

Run: ``python bench/residual_elastic.py [SPEC] [--workers N] [--runs N]
[--threshold T1 T2]`` (320 runs: about 90 s on 2 workers; ``--threshold``
replaces ``monitor.residual_threshold`` of every run).
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import itertools
import math
import time
import types

import numpy as np

#: The settings compared: ``elastic_1`` x ``elastic_2``.
ELASTIC_1 = (0.0, 0.003, 0.005, 0.007, 0.01, 0.015, 0.02)
ELASTIC_2 = (0.0, 0.005)


def _settings(monitor, elastic):
    """Return the monitor section ``monitor`` with ``residual_elastic = elastic``."""
    names = [n for n in dir(monitor) if n.startswith('residual_')]
    values = {n: getattr(monitor, n) for n in names}
    values['residual_elastic'] = tuple(elastic)
    return types.SimpleNamespace(**values)


def run_figures(item):
    """Simulate one run; return its figures per ``(elastic_1, elastic_2)`` of the grid."""
    from flexarm_ros.campaign.runs import setting_figures
    from flexarm_ros.core.metrics import summarize
    from flexarm_ros.core.params import params_scalar
    from flexarm_ros.core.residual import residual_detection, residual_flag_series
    from flexarm_ros.core.scenario import scenario_from_dict
    from flexarm_ros.core.simulator import Simulation, SimulationError
    run_id, data, window = item
    scenario = scenario_from_dict(data, source=f'run {run_id}')
    sim = Simulation.from_scenario(scenario)
    try:
        series = sim.run()
    except SimulationError as exc:
        series = exc.series
    t = np.ascontiguousarray(series['t'], dtype=float)
    p = params_scalar(sim.p)
    det = {}
    for key in ((0.0, 0.0), (1.0, 1.0)):
        det[key] = residual_detection(t, series['y'], series['u'], scenario.dt, p,
                                      _settings(scenario.monitor, key), scenario.sensors)
    d = np.abs(det[0.0, 0.0]['disturbance'])
    b0 = det[0.0, 0.0]['residual_bound']
    m_bar = det[1.0, 1.0]['residual_bound'][:, 0] - b0[:, 0]
    events = [ev.to_dict() for ev in scenario.events]
    kind = events[0]['type'] if events else 'none'
    out = {}
    for c1, c2 in itertools.product(ELASTIC_1, ELASTIC_2):
        bound = b0 + np.stack([c1 * m_bar, c2 * m_bar], axis=1)
        stat = np.max(d / bound, axis=1)
        flag = residual_flag_series(t, stat, 1.0, scenario.monitor.residual_dwell,
                                    scenario.monitor.residual_activation)
        summary = summarize({'t': t, 'flag': flag}, events, scenario.dt,
                            attribution_window=window)
        out[c1, c2] = setting_figures(summary, scenario.duration, window)
    return kind, out


def main(argv=None):
    from flexarm_ros.campaign.spec import expand, load_spec, resolve_spec
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('spec', nargs='?', default='residual_design', help='campaign spec')
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--runs', type=int, default=None, help='only the first N runs')
    ap.add_argument('--threshold', type=float, nargs=2, default=None, metavar=('T1', 'T2'),
                    help='monitor.residual_threshold of every run [N m] (default: the base)')
    args = ap.parse_args(argv)
    spec, base = load_spec(resolve_spec(args.spec))
    runs = expand(spec, base)[:args.runs]
    if args.threshold is not None:
        for _, data, _ in runs:
            data['monitor'] = dict(data['monitor'], residual_threshold=list(args.threshold))
    items = [(run_id, data, spec.attribution_window) for run_id, data, _ in runs]
    start = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_figures, items, chunksize=4))
    wall = time.perf_counter() - start
    thresholds = runs[0][1]['monitor']['residual_threshold'] if runs else None
    print(f'{spec.name} (seed {spec.seed}): {len(results)} runs in {wall:.0f} s on '
          f'{args.workers} workers; residual detector at the base settings (thresholds '
          f'{thresholds} N m), the bound threshold + relative u_bar + elastic m_bar')
    print(f"{'elastic':>14} {'false alarms':>13} {'nominal h':>10} {'per hour':>9} "
          f"{'detected':>10} {'faults [s]':>11} {'collisions [s]':>15}")
    for key in itertools.product(ELASTIC_1, ELASTIC_2):
        fa = sum(r[key]['false_alarms'] for _, r in results)
        hours = sum(r[key]['nominal_seconds'] for _, r in results) / 3600.0
        delays = {'actuator_fault': [], 'collision': []}
        n_ev = det = 0
        for kind, r in results:
            if kind == 'none':
                continue
            n_ev += 1
            if r[key]['detected']:
                det += 1
                delays[kind].append(r[key]['detection_delay'])
        med = {k: (float(np.median(v)) if v else math.nan) for k, v in delays.items()}
        print(f'{key[0]:>6g}, {key[1]:<6g} {fa:>13d} {hours:>10.2f} {fa / hours:>9.2f} '
              f'{det:>4d} / {n_ev:<3d} {med["actuator_fault"]:>11.3f} '
              f'{med["collision"]:>15.3f}')


if __name__ == '__main__':
    main()
