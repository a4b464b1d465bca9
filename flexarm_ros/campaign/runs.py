"""
One run of a campaign: the offline loop of a scenario, and its rows of figures.

:func:`run_one` simulates a plain scenario dict (the same
:class:`~flexarm_ros.core.simulator.Simulation` ``flexarm-sim`` runs) and
re-derives the monitor flag for every (threshold, dwell) of the detector
grid from the run's epsilon with the loop's own kernel
(:func:`~flexarm_ros.core.monitor.flag_series`); the observer does not
depend on the monitor, so one simulation serves the whole grid. It needs no
ROS and no Dask: the engine ships it to the workers as it is.

Figures per setting: whether and when the flag converged (first 1 -> 2),
whether the run's event was detected and after how long (the attribution of
:func:`~flexarm_ros.core.metrics.summarize`), the false alarms (2 -> 3
switches no event explains), and the *nominal monitored time*: the time
after convergence outside ``[start, end + attribution_window]`` of the
event, over which false alarms per hour are counted.
"""

import json
import math
import time

import numpy as np

from flexarm_ros.campaign.residual import residual_figures
from flexarm_ros.core.metrics import summarize
from flexarm_ros.core.monitor import flag_series
from flexarm_ros.core.scenario import scenario_from_dict
from flexarm_ros.core.simulator import Simulation, SimulationError

__all__ = ['event_facts', 'run_one', 'setting_figures']


def event_facts(events, duration):
    """Flat columns describing a run's (first) event; ``kind`` 'none' without one."""
    out = {'kind': 'none', 'event_start': math.nan, 'event_end': math.nan, 'motor': 0,
           'mode': '', 'efficiency': math.nan, 'bias': math.nan, 'link': 0,
           'position': math.nan, 'force_x': math.nan, 'force_y': math.nan, 'size': math.nan}
    if not events:
        return out
    ev = events[0]
    end = ev.get('end')
    out.update(kind=ev['type'], event_start=float(ev['start']),
               event_end=float(duration if end is None else end))
    if ev['type'] == 'actuator_fault':
        out.update(motor=int(ev['motor']), mode=ev['mode'])
        if ev['mode'] == 'efficiency':
            out['efficiency'] = float(ev['efficiency'])
            out['size'] = 1.0 - out['efficiency']  # torque loss, as a fraction
        elif ev['mode'] == 'bias':
            out['bias'] = float(ev['bias'])
            out['size'] = abs(out['bias'])  # [N m]
        else:
            out['size'] = 1.0
    else:
        fx, fy = (float(v) for v in ev['force'])
        out.update(link=int(ev['link']), position=float(ev['position']), force_x=fx,
                   force_y=fy, size=math.hypot(fx, fy))  # [N]
    return out


def setting_figures(summary, duration, attribution_window):
    """Convergence, detection, false alarms and nominal monitored time of a run's summary."""
    conv = summary['convergence_time']
    nominal = 0.0
    if conv is not None:
        nominal = duration - conv
        for ev in summary['events']:
            end = duration if ev['end'] is None else ev['end']
            lo = max(conv, ev['start'])
            hi = min(duration, end + attribution_window)
            nominal -= max(0.0, hi - lo)
    first = summary['events'][0] if summary['events'] else None
    return {'converged': conv is not None,
            'convergence_time': math.nan if conv is None else conv,
            'detected': bool(first and first['detected']),
            'detection_delay': (first['detection_delay'] if first and first['detected']
                                else math.nan),
            'flag3_duration': (first['flag3_duration'] if first and first['detected']
                               else math.nan),
            'false_alarms': summary['false_alarms']['count'],
            'nominal_seconds': max(0.0, nominal)}


def run_one(run_id, scenario_data, thresholds, dwells, attribution_window, facts=None,
            residual=None):
    """
    Simulate one run and compute its figures.

    ``residual`` is ``(scales, dwells)`` of the residual detector's grid
    (:mod:`flexarm_ros.campaign.residual`), or None to leave it out.

    Returns
    -------
    dict
        ``{'run': row, 'grid': [row per (threshold, dwell)]}``: ``run`` has
        the run's parameters, its flag switches (JSON), detection, false
        alarms and errors at the scenario's own monitor settings; the grid
        rows the figures of :func:`setting_figures` per setting.

    """
    start = time.perf_counter()
    scenario = scenario_from_dict(scenario_data, source=f'campaign run {run_id}')
    sim = Simulation.from_scenario(scenario)
    try:
        series = sim.run()
        diverged = False
    except SimulationError as exc:  # the samples up to the divergence are the run's
        series, diverged = exc.series, True
    events = [ev.to_dict() for ev in scenario.events]
    duration = scenario.duration
    base = {'run_id': run_id, **(facts or {}), **event_facts(events, duration)}
    own = summarize(series, events, scenario.dt, scenario.name,
                    attribution_window=attribution_window)
    figures = setting_figures(own, duration, attribution_window)
    est = own.get('rms_estimation_error')
    track = own.get('rms_tracking_error')
    run_row = dict(base, threshold=scenario.monitor.threshold, dwell=scenario.monitor.dwell,
                   **figures, wall_seconds=math.nan, duration=duration, dt=scenario.dt,
                   flag_switches=json.dumps(own['flag_switches']),
                   rms_estimation_error_max=(float(max(est)) if est else math.nan),
                   rms_tracking_error_max=(float(max(track)) if track else math.nan),
                   diverged=diverged,
                   scenario=json.dumps(scenario_data, sort_keys=True))
    t = np.ascontiguousarray(series['t'], dtype=float)
    eps = np.ascontiguousarray(series['epsilon'], dtype=float)
    grid = []
    for thr in thresholds:
        for dwell in dwells:
            flag = flag_series(t, eps, float(thr), float(dwell))
            summary = summarize({'t': t, 'flag': flag}, events, scenario.dt,
                                attribution_window=attribution_window)
            grid.append(dict(base, detector='paper', threshold=float(thr), dwell=float(dwell),
                             **setting_figures(summary, duration, attribution_window)))
    if residual is not None:
        rows, floor = residual_figures(series, scenario, sim, base, residual[0], residual[1],
                                       attribution_window, setting_figures)
        grid.extend(rows)
        run_row.update(floor)
    run_row['wall_seconds'] = time.perf_counter() - start  # simulation and grid
    return {'run': run_row, 'grid': grid}
