"""
The residual detector in a campaign: its figures per setting and its isolation scored.

One run's residual detector (:func:`~flexarm_ros.core.residual.residual_detection`
at the scenario's monitor settings) gives the statistic ``s``; a grid setting
``(scale, dwell)`` is the detector with every threshold multiplied by
``scale``, whose flag is re-derived from ``s`` with the loop's own kernel
(:func:`~flexarm_ros.core.residual.residual_flag_series` at threshold
``scale``: ``s / scale > 1`` is ``s > scale``) and whose isolation is re-run on it.

The isolation is scored against the run's event:

* truth ``fault motor i``, ``collision link j``; a fault of motor 1 and a
  contact on link 1 are one direction, a torque on joint 1 (the class
  :data:`PAIR`, :mod:`~flexarm_ros.core.isolation`): counted apart, right
  (``where_ok``) when the decision is that class, with the time-course hint
  scored (``hint_ok``: a loss, dead or stuck motor follows the command, a
  bias or a contact does not);
* a contact on link 2 whose true joint torques over the decision's window
  have the smaller below :data:`DEGENERATE` of the larger (its line of action
  through a joint, within the resolution of the estimate's direction) is a
  single-joint torque like a motor's: **degenerate**, counted apart too;
* the decision is the first one whose window starts in ``[start - 0.05 s,
  end + attribution window]``; ``class_ok`` (fault against collision) and
  ``where_ok`` (which motor, which link) are scored on the others, and the
  true mean torques over the samples the decision summed are kept beside the
  estimated ones.
"""

import math

import numpy as np

from flexarm_ros.core.isolation import (isolation_series, MIN_FIT, MIN_SLOPE, RATIO,
                                        RESULT_FIELDS, SKIP)
from flexarm_ros.core.metrics import summarize
from flexarm_ros.core.params import params_scalar
from flexarm_ros.core.residual import residual_detection, residual_flag_series

__all__ = ['PAIR', 'decision_label', 'residual_figures', 'truth_label']

#: Label of the joint-1 class: a motor-1 fault or a link-1 contact (one direction).
PAIR = 'joint 1 (motor 1 or link 1)'
#: A link-2 contact is degenerate when its smaller joint torque is below this share of
#: the larger: its line of action (nearly) through a joint, within what the estimate
#: leaks between the joints for a single-joint cause (the isolation's RATIO; measured
#: in campaigns: the faults' estimated ratio stays below it).
DEGENERATE = RATIO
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
    return (facts['kind'] == 'actuator_fault' and facts['motor'] == 1) or (
        facts['kind'] == 'collision' and facts['link'] == 1)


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


def _true_torques(t, true_d, decision, window):
    """Return the mean true disturbance (2,) over the samples the decision summed."""
    if decision is None:
        return None
    lo = decision['window_start'] + SKIP * window - 1e-9
    mask = (t >= lo) & (t <= decision['time'] + 1e-9)
    return true_d[mask].mean(0) if mask.any() else None


def _scored(facts, decision, true=None):
    truth = truth_label(facts)
    label = decision_label(decision)
    pair = _indistinguishable(facts)
    out = {'truth': truth, 'decision': label, 'indistinguishable': pair, 'degenerate': False,
           'class_ok': math.nan, 'where_ok': math.nan, 'isolation_delay': math.nan,
           'torque_1_est': math.nan, 'torque_2_est': math.nan,
           'torque_1_true': math.nan, 'torque_2_true': math.nan}
    if truth == 'none' or decision is None:
        return out
    out['isolation_delay'] = decision['time'] - facts['event_start']
    out['torque_1_est'] = decision['torque_1']
    out['torque_2_est'] = decision['torque_2']
    if true is not None:
        out['torque_1_true'], out['torque_2_true'] = float(true[0]), float(true[1])
        if truth == 'collision link 2':
            # a contact on link 2 whose line of action passes (nearly) through a joint
            # gives that joint's torque only: a single-joint torque, as a motor's
            a, b = sorted(abs(float(v)) for v in true)
            out['degenerate'] = bool(b > 0 and a < DEGENERATE * b)
    if out['degenerate']:
        ok = label != 'none'  # any single-joint or link-2 decision is consistent
        out['class_ok'] = out['where_ok'] = math.nan
        out['degenerate_ok'] = float(ok)
        return out
    if pair:
        out['where_ok'] = float(label == PAIR)  # the joint; the class is not identifiable
        if label == PAIR:
            # the time-course hint: a loss, dead or stuck motor follows the command
            expected = facts['kind'] == 'actuator_fault' and facts['mode'] != 'bias'
            out['hint_ok'] = float((decision.get('follows') == 1.0) == expected)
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
    # a run with the residual detector has its series already (the same call)
    det = series if 'residual_stat' in series else residual_detection(
        t, series['y'], series['u'], scenario.dt, p, mon, scenario.sensors)
    d, stat = det['disturbance'], det['residual_stat']
    y = np.ascontiguousarray(series['y'], dtype=float)
    u = np.ascontiguousarray(series['u'], dtype=float)
    thresholds = np.asarray(mon.residual_threshold, dtype=float)
    true_d = np.asarray(series['u_motor']) + np.asarray(series['u_ext']) - u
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
            true = _true_torques(t, true_d, decision, mon.residual_window)
            rows.append(dict(facts, detector='residual', threshold=float(scale),
                             dwell=float(dwell), **figures, **_scored(facts, decision, true)))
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
    ``residual_excess_i`` of ``|d_hat_i| - relative u_bar_i - elastic_i
    m_bar`` (what the constant part of the bound must exceed) and
    ``residual_stat_max`` of ``s``.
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
