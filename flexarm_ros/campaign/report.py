"""
The report of a campaign: ROC, detection delays, false alarms, the worst runs.

From the tables of :mod:`flexarm_ros.campaign.engine`:

* **ROC**: per (threshold, dwell) of the grid, the detection rate (events
  detected among the runs with an event that started after the monitor
  converged) against the false alarms per hour of nominal monitored time
  (:func:`~flexarm_ros.campaign.runs.setting_figures`), with a Wilson 95 %
  interval on the rate (the normal quantile, ``scipy.special.ndtri``) and the
  exact Poisson 95 % interval on the false-alarm rate (chi-square quantiles
  through the inverse regularized gamma function, ``scipy.special.gammaincinv``,
  as ``scipy.stats.chi2.ppf`` computes them: ``scipy.stats`` itself takes over a
  second to import, in every process that imports this module);
* **detection delays** per event kind and size class, at a chosen setting
  (the paper's: threshold 0.05, dwell 1.5 s);
* the **worst runs** (missed events, longest delays, false alarms), each
  written as a scenario file with the ``flexarm-sim`` command that reproduces it.

Figures are PNG and SVG (matplotlib, Agg); the text is ``report.md``.
"""

import json
import math
import os

import numpy as np
from scipy import special

from flexarm_ros.cli.output import write_atomic

__all__ = ['PAPER_SETTING', 'delay_table', 'detector_rows', 'roc_lines', 'roc_points', 'wilson',
           'worst_runs', 'write_report']

PAPER_SETTING = (0.05, 1.5)


def _write_text(path, text):
    def write(tmp):
        with open(tmp, 'w', encoding='utf-8') as stream:
            stream.write(text)
    write_atomic(path, write)


def _read(out_dir, name):
    import pyarrow.parquet as pq
    path = os.path.join(out_dir, f'{name}.parquet')
    if not os.path.exists(path):
        raise FileNotFoundError(f'{path}: no campaign table (run flexarm-campaign SPEC --out '
                                f'{out_dir} first)')
    return pq.read_table(path).to_pylist()


def wilson(k, n, level=0.95):
    """Wilson score interval of a proportion ``k / n``; (nan, nan) for n = 0."""
    if n == 0:
        return (math.nan, math.nan)
    z = float(special.ndtri(0.5 + level / 2))
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def poisson_rate(k, exposure_h, level=0.95):
    """Exact (Garwood) interval of a Poisson rate ``k / exposure_h`` [1/h]."""
    if exposure_h <= 0:
        return (math.nan, math.nan)
    a = 1 - level
    # the chi-square quantile with 2k degrees of freedom, halved: gammaincinv(k, p)
    lo = 0.0 if k == 0 else float(special.gammaincinv(k, a / 2))
    hi = float(special.gammaincinv(k + 1, 1 - a / 2))
    return (lo / exposure_h, hi / exposure_h)


def _eligible(row):
    """Tell whether a run's event started after the monitor converged (detectable)."""
    return row['kind'] != 'none' and row['converged'] \
        and row['event_start'] >= row['convergence_time']


def detector_rows(grid, detector='paper'):
    """Return the grid rows of one detector (rows without the column are the paper's)."""
    return [g for g in grid if g.get('detector', 'paper') == detector]


def roc_points(grid, detector='paper'):
    """Per (threshold, dwell): detection rate and false alarms per hour, with intervals."""
    grid = detector_rows(grid, detector)
    keys = sorted({(g['threshold'], g['dwell']) for g in grid})
    out = []
    for thr, dwell in keys:
        rows = [g for g in grid if g['threshold'] == thr and g['dwell'] == dwell]
        events = [g for g in rows if _eligible(g)]
        detected = sum(1 for g in events if g['detected'])
        alarms = sum(int(g['false_alarms']) for g in rows)
        hours = sum(float(g['nominal_seconds']) for g in rows) / 3600.0
        delays = [g['detection_delay'] for g in events if g['detected']]
        out.append({'threshold': thr, 'dwell': dwell, 'events': len(events),
                    'detected': detected,
                    'detection_rate': detected / len(events) if events else math.nan,
                    'detection_rate_ci': wilson(detected, len(events)),
                    'false_alarms': alarms, 'nominal_hours': hours,
                    'false_alarms_per_hour': alarms / hours if hours > 0 else math.nan,
                    'false_alarms_per_hour_ci': poisson_rate(alarms, hours),
                    'median_delay': float(np.median(delays)) if delays else math.nan,
                    'not_converged': sum(1 for g in rows if not g['converged'])})
    return out


def _size_class(row):
    if row['kind'] == 'collision':
        edges = (0.5, 1.0, 2.0, 3.0)
        unit = 'N'
    elif row['mode'] == 'bias':
        edges = (0.2, 0.5, 1.0)
        unit = 'N m'
    elif row['mode'] == 'efficiency':
        edges = (0.2, 0.5, 0.8, 1.0)
        unit = 'loss'
    else:
        return f"{row['mode']}"
    size = row['size']
    for lo, hi in zip(edges, edges[1:]):
        if size <= hi:
            return f"{row['mode'] + ' ' if row['kind'] != 'collision' else ''}{lo:g}-{hi:g} {unit}"
    return f'> {edges[-1]:g} {unit}'


def _group(row):
    if row['kind'] == 'collision':
        return f"collision link {row['link']}"
    return f"fault motor {row['motor']}"


def delay_table(grid, setting=PAPER_SETTING, detector='paper'):
    """Tabulate the detection delays at ``setting`` per event group and size class."""
    rows = [g for g in detector_rows(grid, detector)
            if (g['threshold'], g['dwell']) == setting and _eligible(g)]
    table = {}
    for g in rows:
        table.setdefault((_group(g), _size_class(g)), []).append(g)
    out = []
    for (group, size), items in sorted(table.items()):
        delays = np.array([g['detection_delay'] for g in items if g['detected']])
        out.append({'group': group, 'size': size, 'runs': len(items),
                    'detected': int(delays.size),
                    'median_delay': float(np.median(delays)) if delays.size else math.nan,
                    'p90_delay': float(np.percentile(delays, 90)) if delays.size else math.nan,
                    'delays': delays.tolist()})
    return out


def worst_runs(runs, limit=10):
    """List the missed events (largest first), the longest delays, the false alarms."""
    eligible = [r for r in runs if _eligible(r)]
    missed = sorted((r for r in eligible if not r['detected']), key=lambda r: -r['size'])
    slow = sorted((r for r in eligible if r['detected']), key=lambda r: -r['detection_delay'])
    alarms = sorted((r for r in runs if r['false_alarms'] > 0),
                    key=lambda r: -r['false_alarms'])
    return {'missed': missed[:limit], 'slowest': slow[:limit], 'false_alarms': alarms[:limit]}


def _figure(figsize):
    """Make a figure with one axes on its own Agg canvas (no pyplot, no global backend)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _save(fig, path_base):
    """Write ``fig`` as ``path_base.png`` and ``.svg``; return the paths."""
    fig.tight_layout()
    out = []
    for ext in ('png', 'svg'):
        fig.savefig(f'{path_base}.{ext}', dpi=110)
        out.append(f'{path_base}.{ext}')
    return out


def _plot_roc(points, path_base, setting, residual=None):
    """
    Draw the paper detector's ROC, a curve per dwell; ``residual`` adds the other detector.

    ``residual`` is ``(points, setting)`` of the residual detector (its
    ``threshold`` the scale of its thresholds), drawn dashed with its setting
    marked by a diamond.
    """
    fig, ax = _figure((6.4, 4.4))
    if residual is not None:
        for dwell in sorted({p['dwell'] for p in residual[0]}):
            pts = sorted((p for p in residual[0] if p['dwell'] == dwell),
                         key=lambda p: p['threshold'])
            ax.plot([p['false_alarms_per_hour'] for p in pts],
                    [p['detection_rate'] for p in pts], ls='--', marker='s', ms=3,
                    label=f'residual, dwell {dwell:g} s (scales '
                    f"{pts[0]['threshold']:g}..{pts[-1]['threshold']:g})")
        for p in residual[0]:
            if (p['threshold'], p['dwell']) == residual[1]:
                ax.plot([p['false_alarms_per_hour']], [p['detection_rate']], 'D', ms=10,
                        color='tab:red', zorder=5, label='residual: default setting')
    for dwell in sorted({p['dwell'] for p in points}):
        # a curve per dwell, in threshold order (the flag's dynamics make the false-alarm
        # rate not monotonic in the threshold: the points are joined as they are set)
        pts = sorted((p for p in points if p['dwell'] == dwell), key=lambda p: p['threshold'])
        ax.plot([p['false_alarms_per_hour'] for p in pts], [p['detection_rate'] for p in pts],
                marker='o', ms=3, label=f'dwell {dwell:g} s (thresholds '
                f"{pts[0]['threshold']:g}..{pts[-1]['threshold']:g})")
    paper = [p for p in points if (p['threshold'], p['dwell']) == setting]
    for p in paper:
        lo, hi = p['detection_rate_ci']
        ax.errorbar([p['false_alarms_per_hour']], [p['detection_rate']],
                    yerr=[[p['detection_rate'] - lo], [hi - p['detection_rate']]], fmt='*',
                    ms=14, color='k', zorder=5,
                    label=f'paper: threshold {setting[0]:g}, dwell {setting[1]:g} s')
    ax.set_xscale('symlog', linthresh=1.0)
    ax.set_xlabel('false alarms per hour of nominal running')
    ax.set_ylabel('detection rate')
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title('ROC over the threshold x dwell grid' if residual is None
                 else 'ROC: paper detector (solid) and residual detector (dashed)', fontsize=9)
    return _save(fig, path_base)


def _plot_delays(table, path_base, setting):
    rows = [r for r in table if r['delays']]
    fig, ax = _figure((7.0, 0.35 * max(4, len(rows)) + 1.2))
    if rows:
        ax.boxplot([r['delays'] for r in rows], orientation='horizontal', widths=0.6)
        ax.set_yticks(range(1, len(rows) + 1),
                      [f"{r['group']}, {r['size']} ({r['detected']}/{r['runs']})"
                       for r in rows], fontsize=7)
    ax.set_xlabel('detection delay [s]')
    ax.set_title(f'detection delays at threshold {setting[0]:g}, dwell {setting[1]:g} s',
                 fontsize=9)
    ax.grid(True, axis='x', alpha=0.3)
    return _save(fig, path_base)


def _fmt(value, spec='.3g'):
    return '-' if value is None or (isinstance(value, float) and math.isnan(value)) \
        else format(value, spec)


def _describe(row):
    if row['kind'] == 'collision':
        return (f"collision link {row['link']} at {row['position']:.2f}, "
                f"force {row['size']:.2f} N, {row['event_end'] - row['event_start']:.2f} s")
    if row['kind'] == 'none':
        return 'nominal'
    extra = {'efficiency': f" {row['efficiency']:.2f}", 'bias': f" {row['bias']:+.2f} N m"}
    return f"fault motor {row['motor']} {row['mode']}{extra.get(row['mode'], '')}"


def roc_lines(points, setting, mark, first='threshold'):
    """Return the Markdown table of ROC ``points``, the row of ``setting`` marked ``mark``."""
    lines = [f'| {first} | dwell [s] | detected / events | rate (95 % CI) | false alarms | '
             'nominal hours | per hour (95 % CI) | median delay [s] |',
             '|---|---|---|---|---|---|---|---|']
    for p in points:
        tag = f' **({mark})**' if (p['threshold'], p['dwell']) == setting else ''
        lo, hi = p['detection_rate_ci']
        flo, fhi = p['false_alarms_per_hour_ci']
        lines.append(f"| {p['threshold']:g}{tag} | {p['dwell']:g} | {p['detected']} / "
                     f"{p['events']} | {_fmt(p['detection_rate'])} ({_fmt(lo)}-{_fmt(hi)}) | "
                     f"{p['false_alarms']} | {p['nominal_hours']:.2f} | "
                     f"{_fmt(p['false_alarms_per_hour'])} ({_fmt(flo)}-{_fmt(fhi)}) | "
                     f"{_fmt(p['median_delay'])} |")
    return lines


def write_report(out_dir, setting=PAPER_SETTING):
    """Write ``DIR/report/`` (report.md, figures, worst runs' scenarios); return its path."""
    import yaml
    runs = _read(out_dir, 'runs')
    grid = _read(out_dir, 'grid')
    rep = os.path.join(out_dir, 'report')
    os.makedirs(os.path.join(rep, 'scenarios'), exist_ok=True)
    points = roc_points(grid)
    if setting not in {(p['threshold'], p['dwell']) for p in points}:
        setting = min(((p['threshold'], p['dwell']) for p in points),
                      key=lambda s: abs(math.log(s[0] / PAPER_SETTING[0])) + abs(s[1] - 1.5))
    delays = delay_table(grid, setting)
    worst = worst_runs([g for g in detector_rows(grid)
                        if (g['threshold'], g['dwell']) == setting])
    scen = {r['run_id']: r['scenario'] for r in runs}
    res_rows = detector_rows(grid, 'residual')
    residual = None
    if res_rows:
        from flexarm_ros.campaign.residual_report import residual_setting
        res_points = roc_points(grid, 'residual')
        residual = (res_points, residual_setting(runs, res_points))
    figs = _plot_roc(points, os.path.join(rep, 'roc'), setting, residual)
    figs += _plot_delays(delays, os.path.join(rep, 'delays'), setting)
    kinds = {}
    for r in runs:
        kinds[r['kind']] = kinds.get(r['kind'], 0) + 1
    lines = [f'# Campaign report: {os.path.basename(os.path.abspath(out_dir))}', '',
             f"{len(runs)} runs ({', '.join(f'{k} {v}' for k, v in sorted(kinds.items()))}); "
             f"{sum(1 for r in runs if r['diverged'])} diverged; "
             f"{sum(1 for r in runs if not r['converged'])} never converged at the scenario's "
             f'monitor setting.', '',
             '## ROC (detection rate against false alarms per hour)', '',
             '![ROC](roc.png)', '',
             ] + roc_lines(points, setting, 'paper')
    lines += ['', f'## Detection delays at threshold {setting[0]:g}, dwell {setting[1]:g} s',
              '', '![delays](delays.png)', '',
              '| event | size | detected / runs | median [s] | p90 [s] |', '|---|---|---|---|---|']
    for d in delays:
        lines.append(f"| {d['group']} | {d['size']} | {d['detected']} / {d['runs']} | "
                     f"{_fmt(d['median_delay'])} | {_fmt(d['p90_delay'])} |")
    lines += ['', '## Worst runs (each reproduced by the command beside it)', '']
    for title, key in (('Missed events, largest first', 'missed'),
                       ('Longest detection delays', 'slowest'),
                       ('False alarms', 'false_alarms')):
        lines += [f'### {title}', '']
        if not worst[key]:
            lines += ['none', '']
            continue
        lines += ['| run | event | delay [s] | false alarms | reproduce |',
                  '|---|---|---|---|---|']
        for r in worst[key]:
            path = os.path.join(rep, 'scenarios', f"{r['run_id']}.yaml")
            data = json.loads(scen[r['run_id']])
            data['monitor'] = dict(data.get('monitor') or {}, threshold=setting[0],
                                   dwell=setting[1])
            _write_text(path, yaml.safe_dump(data, sort_keys=False))
            lines.append(f"| {r['run_id']} | {_describe(r)} | {_fmt(r['detection_delay'])} | "
                         f"{r['false_alarms']} | `flexarm-sim {path}` |")
        lines.append('')
    if residual is not None:
        from flexarm_ros.campaign.residual_report import residual_section
        more, more_figs, res_json = residual_section(runs, grid, rep, residual[0], residual[1],
                                                     points, setting)
        lines += more
        figs += more_figs
    _write_text(os.path.join(rep, 'report.md'), '\n'.join(lines) + '\n')
    with open(os.path.join(rep, 'roc.json'), 'w', encoding='utf-8') as fh:
        json.dump({'setting': setting, 'points': points, 'delays': delays,
                   'residual': res_json if residual is not None else None}, fh, indent=1)
    return rep, figs
