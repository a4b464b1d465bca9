"""
The residual detector in a campaign: its figures per setting and its isolation scored.

One run's residual detector (:func:`~flexarm_ros.core.residual.residual_detection`
at the scenario's monitor settings) gives the statistic ``s``; a grid setting
``(scale, dwell)`` is the detector with every threshold multiplied by
``scale``, whose flag is re-derived from ``s`` with the loop's own kernel
(:func:`~flexarm_ros.core.residual.residual_flag_series` at threshold
``scale``: ``s / scale > 1`` is ``s > scale``) and whose isolation is re-run on it.

The isolation is scored against the run's event:

* truth ``fault motor i``, ``collision link j``; a motor-1 bias and a
  contact on link 1 are the **indistinguishable** pair (both a torque on
  joint 1 that does not follow the command, :mod:`~flexarm_ros.core.isolation`),
  counted apart: right when the decision is the pair or the exact cause;
* the decision is the first one whose window starts in ``[start - 0.05 s,
  end + attribution window]``; ``class_ok`` (fault against collision) and
  ``where_ok`` (which motor, which link) are scored on the others.
"""

import math

import numpy as np

from flexarm_ros.core.isolation import (isolation_series, MIN_FIT, MIN_SLOPE, RATIO,
                                        RESULT_FIELDS)
from flexarm_ros.core.metrics import summarize
from flexarm_ros.core.params import params_scalar
from flexarm_ros.core.residual import residual_detection, residual_flag_series

__all__ = ['PAIR', 'decision_label', 'residual_figures', 'truth_label']

#: Label of the indistinguishable pair (decision and truth).
PAIR = 'motor 1 bias or link 1'
#: How early a decision's window may start before the event [s] (one dwell of noise).
_EARLY = 0.05


def truth_label(facts):
    """Return the truth of a run's event facts: ``fault motor i``, ``collision link j``, 'none'."""
    if facts['kind'] == 'actuator_fault':
        return f"fault motor {facts['motor']}"
    if facts['kind'] == 'collision':
        return f"collision link {facts['link']}"
    return 'none'


def _indistinguishable(facts):
    return (facts['kind'] == 'actuator_fault' and facts['motor'] == 1
            and facts['mode'] == 'bias') or (facts['kind'] == 'collision'
                                             and facts['link'] == 1)


def decision_label(row):
    """Return the label of an isolation row (dict of RESULT_FIELDS), 'none' without one."""
    if row is None:
        return 'none'
    cls = int(row['class'])
    if cls == 1:
        return f"fault motor {int(row['motor'])}"
    if cls == 2:
        return f"collision link {int(row['link'])}"
    return PAIR


def _scored(facts, decision):
    truth = truth_label(facts)
    label = decision_label(decision)
    pair = _indistinguishable(facts)
    out = {'truth': truth, 'decision': label, 'indistinguishable': pair,
           'class_ok': math.nan, 'where_ok': math.nan, 'isolation_delay': math.nan,
           'torque_1_est': math.nan, 'torque_2_est': math.nan}
    if truth == 'none' or decision is None:
        return out
    out['isolation_delay'] = decision['time'] - facts['event_start']
    out['torque_1_est'] = decision['torque_1']
    out['torque_2_est'] = decision['torque_2']
    if pair:
        ok = label in (PAIR, truth)
        out['class_ok'] = float(ok)
        out['where_ok'] = float(ok)
    else:
        out['class_ok'] = float(label.split()[0] == truth.split()[0])
        out['where_ok'] = float(label == truth)
    return out


def residual_figures(series, scenario, sim, facts, scales, dwells, attribution_window,
                     setting_figures):
    """
    Compute the residual detector's grid rows and its noise floor for one run.

    Parameters
    ----------
    series : dict
        The run's series (``t``, ``y``, ``u``; ``u_motor``, ``u_ext`` for the
        true disturbance).
    scenario : Scenario
        The run's scenario (its monitor and sensors sections).
    sim : Simulation
        The run's simulation (the observer's model ``p``).
    facts : dict
        The run's event facts (:func:`~flexarm_ros.campaign.runs.event_facts`).
    scales, dwells : sequence of float
        The grid.
    attribution_window : float
        As the paper detector's.
    setting_figures : callable
        :func:`~flexarm_ros.campaign.runs.setting_figures`.

    Returns
    -------
    tuple
        ``(rows, floor)``: the grid rows (``detector`` 'residual', ``threshold``
        the scale), and the largest ``|d_hat_i|`` over the nominal time at the
        scenario's setting (``residual_max_i``, ``residual_excess_i``,
        ``residual_stat_max``: :func:`_floor`).

    """
    t = np.ascontiguousarray(series['t'], dtype=float)
    p = params_scalar(sim.p)
    mon = scenario.monitor
    det = residual_detection(t, series['y'], series['u'], scenario.dt, p, mon, scenario.sensors)
    d, stat = det['disturbance'], det['residual_stat']
    y = np.ascontiguousarray(series['y'], dtype=float)
    u = np.ascontiguousarray(series['u'], dtype=float)
    thresholds = np.asarray(mon.residual_threshold, dtype=float)
    events = [ev.to_dict() for ev in scenario.events]
    duration = scenario.duration
    rows = []
    floor = {}
    for scale in scales:
        for dwell in dwells:
            flag = residual_flag_series(t, stat, float(scale), float(dwell),
                                        mon.residual_activation)
            summary = summarize({'t': t, 'flag': flag}, events, scenario.dt,
                                attribution_window=attribution_window)
            figures = setting_figures(summary, duration, attribution_window)
            iso = isolation_series(t, flag, stat / scale, d, u, y, mon.residual_window,
                                   thresholds * scale, RATIO, MIN_SLOPE, MIN_FIT, p)
            decision = _first_decision(iso, facts, attribution_window)
            rows.append(dict(facts, detector='residual', threshold=float(scale),
                             dwell=float(dwell), **figures, **_scored(facts, decision)))
            if scale == 1.0 and dwell == mon.residual_dwell:
                excess = np.abs(d) - (det['residual_bound'] - thresholds)
                floor = _floor(t, d, excess, stat, flag, facts, attribution_window)
    return rows, floor


def _first_decision(iso, facts, attribution_window):
    if facts['kind'] == 'none':
        return None
    lo = facts['event_start'] - _EARLY
    hi = facts['event_end'] + attribution_window
    for row in iso:
        rec = dict(zip(RESULT_FIELDS, (float(v) for v in row)))
        if lo <= rec['window_start'] <= hi:
            return rec
    return None


def _floor(t, d, excess, stat, flag, facts, attribution_window):
    """
    Return the noise floor of a run: its largest values once the flag first left 1.

    Outside the event's window: ``residual_max_i`` of ``|d_hat_i|``,
    ``residual_excess_i`` of ``|d_hat_i| - relative u_bar_i`` (what the
    constant part of the bound must exceed) and ``residual_stat_max`` of ``s``.
    """
    keys = ('residual_max_1', 'residual_max_2', 'residual_excess_1', 'residual_excess_2',
            'residual_stat_max')
    out = dict.fromkeys(keys, math.nan)
    active = np.nonzero(flag >= 2)[0]
    if not active.size:
        return out
    mask = np.zeros(t.shape[0], dtype=bool)
    mask[active[0]:] = True
    if facts['kind'] != 'none':
        mask &= ~((t >= facts['event_start'])
                  & (t <= facts['event_end'] + attribution_window))
    mask &= np.isfinite(d[:, 0])
    if mask.any():
        for i in range(2):
            out[f'residual_max_{i + 1}'] = float(np.abs(d[mask, i]).max())
            out[f'residual_excess_{i + 1}'] = float(excess[mask, i].max())
        out['residual_stat_max'] = float(stat[mask].max())
    return out
