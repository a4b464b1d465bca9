"""
The residual detector's part of a campaign report, beside the paper detector.

* its **noise floor**: the largest ``|d_hat_i|`` per run over the nominal
  monitored time (:func:`~flexarm_ros.campaign.residual.residual_figures`),
  and the largest excess over the bound's growth, which the thresholds are
  designed to exceed;
* its ROC over the scale x dwell grid, and the two detectors side by side at
  their settings (detection rate, false alarms per hour, median delays of
  faults and of collisions);
* the **confusion matrix** of the isolation (truth x decision, the
  indistinguishable pair apart) with the accuracy of the class and of the
  motor or link (Wilson 95 % intervals), and the isolation delays;
* delay box plots of both detectors per event group.
"""

import math
import os

import numpy as np

from flexarm_ros.campaign.report import (_eligible, _figure, _fmt, _plot_delays, _save,
                                         delay_table, detector_rows, roc_lines, wilson)
from flexarm_ros.campaign.residual import PAIR
from flexarm_ros.core.params import load_config

__all__ = ['DECISIONS', 'TRUTHS', 'confusion', 'default_setting', 'residual_section',
           'residual_setting']

#: Rows of the confusion matrix (motor-1 faults split: a bias does not follow the command).
TRUTHS = ('fault motor 1', 'fault motor 1 bias', 'fault motor 2', 'collision link 1',
          'collision link 2')
#: Columns: the decisions, and none (detected but not isolated, or not detected).
DECISIONS = (PAIR, 'fault motor 2', 'collision link 2', 'none')


def residual_setting(runs, points):
    """Return the setting reported: scale 1 at the shipped dwell, or the nearest in the grid."""
    default = default_setting()
    keys = [(p['threshold'], p['dwell']) for p in points]
    if default in keys:
        return default
    return min(keys, key=lambda k: abs(math.log(k[0])) + abs(k[1] - default[1]))


def default_setting():
    """Return the residual detector's shipped setting: scale 1 and ``monitor.residual_dwell``."""
    return (1.0, float(load_config()['monitor']['residual_dwell']))


def _truth_row(g):
    if g['kind'] == 'actuator_fault' and g['motor'] == 1 and g['mode'] == 'bias':
        return 'fault motor 1 bias'
    return g['truth']


def confusion(grid, setting):
    """
    Count truth x decision over the eligible events at ``setting``, and the accuracies.

    Returns
    -------
    dict
        ``matrix`` {truth: {decision: count}}, ``class`` and ``where``
        (correct, scored, rate, 95 % interval) over the distinguishable
        events that were isolated, ``pair`` the same for the
        indistinguishable pair, ``degenerate`` for the contacts on link 2
        through a joint, ``not_isolated`` counts, the isolation delays per
        truth and the relative size error of the estimated torques.

    """
    rows = [g for g in detector_rows(grid, 'residual')
            if (g['threshold'], g['dwell']) == setting and _eligible(g)]
    matrix = {t: dict.fromkeys(DECISIONS, 0) for t in TRUTHS}
    delays = {t: [] for t in TRUTHS}
    scored = {'class': [0, 0], 'where': [0, 0], 'pair': [0, 0], 'degenerate': [0, 0],
              'hint': [0, 0]}
    not_isolated = {'distinguishable': 0, 'pair': 0}
    size_errors = []
    for g in rows:
        truth = _truth_row(g)
        matrix[truth][g['decision']] += 1
        pair = bool(g['indistinguishable'])
        if g['decision'] == 'none':
            not_isolated['pair' if pair else 'distinguishable'] += 1
            continue
        delays[truth].append(g['isolation_delay'])
        est = np.array([g['torque_1_est'], g['torque_2_est']], dtype=float)
        true = np.array([g.get('torque_1_true', math.nan), g.get('torque_2_true', math.nan)],
                        dtype=float)
        if np.all(np.isfinite(true)) and np.linalg.norm(true) > 0:
            size_errors.append(float(np.linalg.norm(est - true) / np.linalg.norm(true)))
        if g.get('degenerate'):
            scored['degenerate'][0] += int(g.get('degenerate_ok') == 1.0)
            scored['degenerate'][1] += 1
        elif pair:
            scored['pair'][0] += int(g['where_ok'] == 1.0)
            scored['pair'][1] += 1
            if g.get('hint_ok') is not None and not math.isnan(g['hint_ok']):
                scored['hint'][0] += int(g['hint_ok'] == 1.0)
                scored['hint'][1] += 1
        else:
            scored['class'][0] += int(g['class_ok'] == 1.0)
            scored['class'][1] += 1
            scored['where'][0] += int(g['where_ok'] == 1.0)
            scored['where'][1] += 1
    acc = {}
    for key, (k, n) in scored.items():
        acc[key] = {'correct': k, 'scored': n, 'rate': k / n if n else math.nan,
                    'ci': wilson(k, n)}
    return {'matrix': matrix, **acc, 'not_isolated': not_isolated,
            'isolation_delays': dict(delays),
            'size_error_median': float(np.median(size_errors)) if size_errors else math.nan,
            'size_error_p90': (float(np.percentile(size_errors, 90)) if size_errors
                               else math.nan)}


def _floor_lines(runs):
    """Return the noise floor of the runs without an event: |d_hat|, its excess over the growth."""
    nominal = [r for r in runs if r['kind'] == 'none']
    out = None
    lines = []
    for key, what in (('residual_max', '|d_hat|'),
                      ('residual_excess', '|d_hat| less the growth of the bound (relative u_bar '
                                          '+ elastic m_bar: what the thresholds must exceed)')):
        vals = [(r.get(f'{key}_1', math.nan), r.get(f'{key}_2', math.nan)) for r in nominal]
        vals = np.array([v for v in vals if all(math.isfinite(x) for x in v)]).reshape(-1, 2)
        if not vals.size:
            continue
        fig = {'runs': int(vals.shape[0]), 'max': vals.max(0).tolist(),
               'median': np.median(vals, 0).tolist(), 'p95': np.percentile(vals, 95, 0).tolist(),
               'p99': np.percentile(vals, 99, 0).tolist()}
        if out is None:
            out = fig
            lines += ['### Noise floor (runs without an event)', '']
        else:
            out['excess'] = fig
        lines += [f"Largest {what} per run over the monitored time, {fig['runs']} runs:", '',
                  '| joint | median [N m] | p95 [N m] | p99 [N m] | max [N m] |',
                  '|---|---|---|---|---|']
        for i in range(2):
            lines.append(f"| {i + 1} | {fig['median'][i]:.4f} | {fig['p95'][i]:.4f} | "
                         f"{fig['p99'][i]:.4f} | {fig['max'][i]:.4f} |")
        lines.append('')
    return lines, out


def _median_delay(grid, detector, setting, kind):
    d = [g['detection_delay'] for g in detector_rows(grid, detector)
         if (g['threshold'], g['dwell']) == setting and _eligible(g) and g['kind'] == kind
         and g['detected']]
    return (float(np.median(d)) if d else math.nan), len(d)


def _side_by_side(grid, res_points, res_setting, paper_points, paper_setting):
    lines = ['### The two detectors on the same runs', '',
             '| detector (setting) | detected / events | false alarms per hour (95 % CI) | '
             'median delay, faults [s] | median delay, collisions [s] |',
             '|---|---|---|---|---|']
    for name, points, setting in (('paper', paper_points, paper_setting),
                                  ('residual', res_points, res_setting)):
        p = next(q for q in points if (q['threshold'], q['dwell']) == setting)
        fd, fn = _median_delay(grid, name, setting, 'actuator_fault')
        cd, cn = _median_delay(grid, name, setting, 'collision')
        flo, fhi = p['false_alarms_per_hour_ci']
        label = (f'paper (threshold {setting[0]:g} rad^2, dwell {setting[1]:g} s)'
                 if name == 'paper' else
                 f'residual (threshold x {setting[0]:g}, dwell {setting[1]:g} s)')
        lines.append(f"| {label} | {p['detected']} / {p['events']} | "
                     f"{_fmt(p['false_alarms_per_hour'])} ({_fmt(flo)}-{_fmt(fhi)}) over "
                     f"{p['nominal_hours']:.2f} h | {_fmt(fd)} ({fn}) | {_fmt(cd)} ({cn}) |")
    return lines + ['']


def _confusion_lines(conf):
    lines = ['### Isolation: confusion matrix', '',
             '| truth \\ decision | ' + ' | '.join(DECISIONS) + ' |',
             '|---|' + '---|' * len(DECISIONS)]
    for t in TRUTHS:
        lines.append(f'| {t} | ' + ' | '.join(str(conf['matrix'][t][d]) for d in DECISIONS)
                     + ' |')
    lines.append('')
    for key, what in (('class', 'class (fault or collision), distinguishable events'),
                      ('where', 'motor or link, distinguishable events'),
                      ('pair', f'motor-1 faults and link-1 contacts: decided {PAIR}'),
                      ('hint', 'their time-course hint (a loss, dead or stuck motor '
                               'follows the command, a bias or a contact does not)'),
                      ('degenerate', 'contacts on link 2 through a joint (single-joint '
                                     'torque, counted apart): isolated at all')):
        a = conf[key]
        lines.append(f"- {what}: {a['correct']} / {a['scored']} = {_fmt(a['rate'])} "
                     f"(95 % CI {_fmt(a['ci'][0])}-{_fmt(a['ci'][1])})")
    lines.append(f"- size: median |d_hat - d| / |d| over the decision's samples "
                 f"{_fmt(conf['size_error_median'])} (p90 {_fmt(conf['size_error_p90'])})")
    ni = conf['not_isolated']
    lines.append(f"- detected or not, but not isolated: {ni['distinguishable']} "
                 f"distinguishable, {ni['pair']} of the pair")
    for t in TRUTHS:
        d = conf['isolation_delays'][t]
        if d:
            lines.append(f'- isolation delay, {t}: median {np.median(d):.3f} s '
                         f'(p90 {np.percentile(d, 90):.3f} s, {len(d)} events)')
    return lines + ['']


def _plot_confusion(conf, path_base):
    fig, ax = _figure((7.2, 3.6))
    m = np.array([[conf['matrix'][t][d] for d in DECISIONS] for t in TRUTHS], dtype=float)
    share = m / np.maximum(m.sum(1, keepdims=True), 1.0)
    ax.imshow(share, cmap='Blues', vmin=0.0, vmax=1.0, aspect='auto')
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            ax.text(j, i, f'{int(m[i, j])}', ha='center', va='center', fontsize=8,
                    color='white' if share[i, j] > 0.6 else 'black')
    ax.set_xticks(range(len(DECISIONS)), [d.replace(' or ', '\nor ') for d in DECISIONS],
                  fontsize=7)
    ax.set_yticks(range(len(TRUTHS)), TRUTHS, fontsize=7)
    ax.set_xlabel('decision')
    ax.set_ylabel('truth')
    ax.set_title('residual detector: isolation (counts; shade: share of the row)', fontsize=9)
    return _save(fig, path_base)


def _plot_compare(grid, res_setting, paper_setting, path_base):
    groups = (('fault motor 1', 'actuator_fault', 1), ('fault motor 2', 'actuator_fault', 2),
              ('collision link 1', 'collision', 1), ('collision link 2', 'collision', 2))
    data, labels = [], []
    for name, kind, which in groups:
        for det, setting in (('paper', paper_setting), ('residual', res_setting)):
            d = [g['detection_delay'] for g in detector_rows(grid, det)
                 if (g['threshold'], g['dwell']) == setting and _eligible(g)
                 and g['kind'] == kind and g['detected']
                 and (g['motor'] if kind == 'actuator_fault' else g['link']) == which]
            data.append(d if d else [math.nan])
            labels.append(f'{name}, {det} ({len(d)})')
    fig, ax = _figure((7.0, 4.2))
    ax.boxplot(data, orientation='horizontal', widths=0.6)
    ax.set_yticks(range(1, len(labels) + 1), labels, fontsize=7)
    if any(v > 0 for d in data for v in d):  # a campaign without events has no delays
        ax.set_xscale('log')
    ax.set_xlabel('detection delay [s] (log)')
    ax.set_title('detection delays: paper detector and residual detector, same runs',
                 fontsize=9)
    ax.grid(True, axis='x', alpha=0.3)
    return _save(fig, path_base)


def residual_section(runs, grid, rep, res_points, res_setting, paper_points, paper_setting):
    """Return ``(lines, figures, json)`` of the residual detector's report section."""
    conf = confusion(grid, res_setting)
    floor_lines, floor = _floor_lines(runs)
    delays = delay_table(grid, res_setting, 'residual')
    figs = _plot_confusion(conf, os.path.join(rep, 'confusion'))
    figs += _plot_compare(grid, res_setting, paper_setting, os.path.join(rep, 'delays_compare'))
    figs += _plot_delays(delays, os.path.join(rep, 'delays_residual'), res_setting)
    lines = ['', '## The residual detector', '']
    lines += _side_by_side(grid, res_points, res_setting, paper_points, paper_setting)
    lines += ['![delays of both detectors](delays_compare.png)', '']
    lines += floor_lines
    lines += ['### ROC over the threshold scale x dwell grid (in roc.png, dashed)', '']
    lines += roc_lines(res_points, res_setting, 'default', first='threshold scale') + ['']
    lines += _confusion_lines(conf)
    lines += ['![confusion matrix](confusion.png)', '',
              f'### Detection delays at threshold x {res_setting[0]:g}, dwell '
              f'{res_setting[1]:g} s', '', '![delays](delays_residual.png)', '',
              '| event | size | detected / runs | median [s] | p90 [s] |',
              '|---|---|---|---|---|']
    for d in delays:
        lines.append(f"| {d['group']} | {d['size']} | {d['detected']} / {d['runs']} | "
                     f"{_fmt(d['median_delay'])} | {_fmt(d['p90_delay'])} |")
    out = {'setting': res_setting, 'points': res_points, 'floor': floor,
           'confusion': {k: v for k, v in conf.items() if k != 'isolation_delays'},
           'delays': delays}
    return lines, figs, out
