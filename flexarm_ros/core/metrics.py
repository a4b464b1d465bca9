"""
Figures of merit of one run: flag switches, detection delays, errors.

:func:`summarize` turns the time series of a run (the dict of
:data:`~flexarm_ros.core.simulator.SERIES`, whether it comes from
:meth:`Simulation.run <flexarm_ros.core.simulator.Simulation.run>` or from a
recording) and the injected events into a JSON-serializable dict with the
quantities the paper reports: when the monitor flag leaves 1 (convergence of
the estimate), how long after each fault or collision it switches 2 -> 3
(detection delay), how long it stays 3 (apparent duration of the event) and
the 2 -> 3 switches that no event explains (false alarms).
:func:`format_summary` renders that dict as text.

Attribution rule: a 2 -> 3 switch at ``ts`` detects the latest event that
started at or before ``ts``, is not yet detected and ended at most
``attribution_window`` seconds before ``ts``; a later switch inside the window
of an event already detected (from its start to ``attribution_window`` after
its end: the flag fell back while the event went on, then rose again) is a
*re-detection*, counted apart; a switch no event explains is a false alarm.

Events may be given as the scenario's dataclasses
(:class:`~flexarm_ros.core.scenario.ActuatorFault`,
:class:`~flexarm_ros.core.scenario.Collision`), as the simulator's
(:class:`~flexarm_ros.core.perturbations.Fault`,
:class:`~flexarm_ros.core.perturbations.Collision`) or as plain dicts of the
scenario-file schema (``type``, ``start``, ``end``, ...).

The module needs numpy only (and :mod:`~flexarm_ros.core.isolation` for a
run with isolation decisions).
"""

import math

import numpy as np

__all__ = [
    'ATTRIBUTION_WINDOW',
    'event_record',
    'event_records',
    'flag_switches',
    'format_summary',
    'summarize',
]

#: Default time after an event's end during which a 2 -> 3 switch is still
#: attributed to it [s].
ATTRIBUTION_WINDOW = 10.0

_FAULT_KINDS = ('actuator_fault', 'ActuatorFault', 'Fault')


def _num(value):
    """Python float of ``value``; ``None`` for NaN, infinities and ``None``."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _g(value):
    """Compact number for descriptions: ``1.0`` -> ``'1'``, ``0.1`` -> ``'0.1'``."""
    return f'{float(value):g}'


def _get(event, name, default=None):
    """Attribute or key ``name`` of an event object or dict."""
    if isinstance(event, dict):
        return event.get(name, default)
    return getattr(event, name, default)


def _describe_fault(event):
    motor = _get(event, 'motor')
    mode = _get(event, 'mode', 'efficiency')
    # scenario.ActuatorFault keeps efficiency/bias; perturbations.Fault keeps value.
    value = _get(event, mode) if mode in ('efficiency', 'bias') else None
    if value is None:
        value = _get(event, 'value')
    if mode == 'efficiency':
        return f'motor {motor} efficiency {_g(value)}'
    if mode == 'bias':
        return f'motor {motor} bias {_g(value)} N m'
    if mode == 'zero':
        return f'motor {motor} delivers zero torque'
    return f'motor {motor} {mode}'


def _describe_collision(event):
    link = _get(event, 'link')
    position = _get(event, 'position', 1.0)
    fx, fy = _get(event, 'force', (float('nan'), float('nan')))
    mapping = _get(event, 'mapping', 'paper')
    return (f'collision link {link} at {float(position):.1f}, '
            f'F=({_g(fx)},{_g(fy)}) N, {mapping}')


def event_record(event):
    """
    Describe one injected event: kind, description and time window.

    Parameters
    ----------
    event : object or dict
        A fault or collision (see the module docstring).

    Returns
    -------
    dict
        ``kind`` (``'actuator_fault'`` or ``'collision'``), ``description``,
        ``start`` [s] and ``end`` [s] (``math.inf`` when the event never ends).

    Raises
    ------
    ValueError
        If the kind of the event cannot be told.

    """
    kind = _get(event, 'type')
    if not isinstance(kind, str):
        kind = type(event).__name__
    if kind in _FAULT_KINDS:
        kind, description = 'actuator_fault', _describe_fault(event)
    elif kind == 'collision' or kind == 'Collision':
        kind, description = 'collision', _describe_collision(event)
    else:
        raise ValueError(f'event: expected an actuator fault or a collision, got {event!r}')
    end = _get(event, 'end')
    end = math.inf if end is None else float(end)
    return {'kind': kind, 'description': description, 'start': float(_get(event, 'start')),
            'end': end}


def event_records(events):
    """:func:`event_record` of each event, sorted by start time (stable)."""
    records = [event_record(e) for e in (events or ())]
    return sorted(records, key=lambda r: r['start'])


def flag_switches(t, flag):
    """
    List the changes of the monitor flag.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times [s].
    flag : array_like, shape (n,)
        Flag samples (1, 2 or 3).

    Returns
    -------
    list of dict
        One ``{'t': time of the first sample with the new value [s],
        'from': old flag, 'to': new flag}`` per change, in time order.

    """
    t = np.asarray(t, dtype=float).reshape(-1)
    flag = np.asarray(flag).reshape(-1)
    if t.shape != flag.shape:
        raise ValueError(f'flag: expected {t.shape[0]} samples like t, got {flag.shape[0]}')
    idx = np.flatnonzero(flag[1:] != flag[:-1]) + 1
    return [{'t': float(t[i]), 'from': int(flag[i - 1]), 'to': int(flag[i])} for i in idx]


def _jsonable(value):
    """Deep copy of ``value`` with only JSON types (non-finite floats become None)."""
    if isinstance(value, dict) or hasattr(value, 'items'):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return _num(value)
    return value


def _rms(err):
    return np.sqrt(np.mean(err * err, axis=0))


def summarize(series, events, dt, scenario_name='', settings=None,
              attribution_window=ATTRIBUTION_WINDOW):
    """
    Summarize a run: convergence, detections, false alarms and errors.

    Parameters
    ----------
    series : dict of numpy.ndarray
        At least ``t`` (n,) [s] and ``flag`` (n,); ``x``, ``xhat`` (n, 8),
        ``y`` (n, 3), ``ref`` (n, 4), ``lambda_min`` (n,) and ``dls`` (n,)
        are used when present.
    events : sequence
        The injected faults and collisions (see the module docstring).
    dt : float
        Sampling step [s]; the run covers ``n * dt`` seconds (the last
        sample at ``t[-1]`` holds for one step).
    scenario_name : str, optional
        Name reported as ``scenario``.
    settings : dict, optional
        Passed through (made JSON-serializable).
    attribution_window : float, optional
        How long after an event's end a 2 -> 3 switch is still attributed to
        it [s].

    Returns
    -------
    dict
        JSON-serializable: ``scenario``, ``settings``, ``duration`` [s],
        ``flag_switches``, ``convergence_time`` [s] (first 1 -> 2, or None),
        ``false_alarms`` (``count``, ``times``), ``flag3_before_first_event``,
        ``events`` (per event in time order: ``kind``, ``description``,
        ``start``, ``end`` (None if it never ends), ``detected``,
        ``detection_time``, ``detection_delay``, ``flag3_duration`` (from the
        detecting 2 -> 3 switch to the next 3 -> 2, or to the end of the run),
        ``recovery_time`` (that 3 -> 2 switch, or None), ``real_duration``
        (the part inside the run)), ``error_window`` ([t0, t1] from
        convergence to the first event start or the end of the run, or
        None), ``rms_tracking_error`` (2,) [rad] of the measured clamped
        angles against the reference, ``rms_estimation_error`` (8,) and
        ``max_estimation_error_after_convergence`` (8,) of ``x - xhat`` over
        that window (None without a window or without a complete sample in
        it), ``error_samples`` and ``error_samples_missing`` (``tracking``,
        ``estimation``: the samples of the window used, and those left out
        because a value is NaN or infinite, e.g. missing from a recording),
        ``dls_fraction`` and ``lambda_min`` (``min``, ``median``); with the
        residual detector's series (``residual_flag``, and ``isolation``
        rows), ``residual``: its ``flag_switches``, ``convergence_time``,
        ``false_alarms``, ``events`` (``kind``, ``start``, ``detected``,
        ``detection_time``, ``detection_delay``, by the same attribution) and
        ``isolation`` (per decision its fields, ``class_name`` and
        ``description``). Times are in seconds.

    """
    if not dt > 0.0:
        raise ValueError(f'dt: must be > 0, got {dt!r}')
    if attribution_window < 0.0:
        raise ValueError(f'attribution_window: must be >= 0, got {attribution_window!r}')
    t = np.asarray(series['t'], dtype=float).reshape(-1)
    flag = np.asarray(series['flag']).reshape(-1)
    n = t.shape[0]
    t_end = float(t[0] + n * dt) if n else 0.0
    switches = flag_switches(t, flag)
    records = event_records(events)

    convergence = next((s['t'] for s in switches if s['from'] == 1 and s['to'] == 2), None)

    detections, false_alarms, redetections = _attribute(
        switches, records, attribution_window)

    first_start = records[0]['start'] if records else math.inf
    before = t < first_start
    flag3_before = bool(np.any(flag[before] == 3))

    out_events = []
    for rec, det in zip(records, detections):
        item = {'kind': rec['kind'], 'description': rec['description'],
                'start': rec['start'], 'end': rec['end'], 'detected': det is not None,
                'detection_time': None, 'detection_delay': None, 'flag3_duration': None,
                'recovery_time': None,
                'real_duration': max(0.0, min(rec['end'], t_end) - rec['start'])}
        if det is not None:
            ts, recovery = det
            item['detection_time'] = ts
            item['detection_delay'] = ts - rec['start']
            item['recovery_time'] = recovery
            item['flag3_duration'] = (t_end if recovery is None else recovery) - ts
        out_events.append(item)

    summary = {
        'scenario': scenario_name,
        'settings': settings,
        'duration': n * dt,
        'samples': n,
        'final_flag': int(flag[-1]) if n else None,
        'flag_switches': switches,
        'convergence_time': convergence,
        'false_alarms': {'count': len(false_alarms), 'times': false_alarms},
        'redetections': {'count': len(redetections), 'times': redetections},
        'flag3_before_first_event': flag3_before,
        'events': out_events,
        'attribution_window': float(attribution_window),
    }
    summary.update(_errors(series, t, convergence, first_start, t_end))
    summary.update(_observer_stats(series))
    if 'residual_flag' in series:
        summary['residual'] = _residual_summary(series, t, records, attribution_window)
    return _jsonable(summary)


def _attribute(switches, records, attribution_window):
    """
    Attribute the 2 -> 3 switches to the events (see the module docstring).

    Returns
    -------
    detections : list
        Per record, ``(switch time, recovery time or None)`` or None.
    false_alarms : list of float
        The times of the switches no event explains.
    redetections : list of float
        The times of the switches inside the window of an event already detected.

    """
    detections = [None] * len(records)
    false_alarms = []
    redetections = []
    for i, sw in enumerate(switches):
        if not (sw['from'] == 2 and sw['to'] == 3):
            continue
        ts = sw['t']
        owner = None
        for j, rec in enumerate(records):
            if rec['start'] <= ts and detections[j] is None \
                    and ts <= rec['end'] + attribution_window:
                owner = j  # records are sorted by start: the last match is the latest
        if owner is None:
            inside = any(rec['start'] <= ts <= rec['end'] + attribution_window
                         for rec in records)
            (redetections if inside else false_alarms).append(ts)
            continue
        recovery = next((s['t'] for s in switches[i + 1:] if s['from'] == 3 and s['to'] == 2),
                        None)
        detections[owner] = (ts, recovery)
    return detections, false_alarms, redetections


def _residual_summary(series, t, records, attribution_window):
    """Summarize the residual detector: switches, detections and isolation decisions."""
    flag = np.asarray(series['residual_flag']).reshape(-1)
    switches = flag_switches(t, flag)
    detections, false_alarms, redetections = _attribute(
        switches, records, attribution_window)
    events = []
    for rec, det in zip(records, detections):
        events.append({'kind': rec['kind'], 'start': rec['start'], 'detected': det is not None,
                       'detection_time': None if det is None else det[0],
                       'detection_delay': None if det is None else det[0] - rec['start']})
    decisions = []
    rows = series.get('isolation')
    if rows is not None and len(rows):
        from .isolation import CLASSES, describe, RESULT_FIELDS
        for row in np.asarray(rows, dtype=float).reshape(-1, len(RESULT_FIELDS)):
            result = dict(zip(RESULT_FIELDS, (float(v) for v in row)))
            decisions.append(dict(result, class_name=CLASSES.get(int(result['class']), '?'),
                                  description=describe(result)))
    return {'flag_switches': switches,
            'convergence_time': next((s['t'] for s in switches
                                      if s['from'] == 1 and s['to'] == 2), None),
            'false_alarms': {'count': len(false_alarms), 'times': false_alarms},
            'redetections': {'count': len(redetections), 'times': redetections},
            'events': events, 'isolation': decisions}


def _errors(series, t, convergence, first_start, t_end):
    """RMS and max errors over [convergence, first event start)."""
    out = {'error_window': None, 'rms_tracking_error': None, 'rms_estimation_error': None,
           'max_estimation_error_after_convergence': None,
           'error_samples': {'tracking': 0, 'estimation': 0},
           'error_samples_missing': {'tracking': 0, 'estimation': 0}}
    if convergence is None:
        return out
    stop = min(first_start, t_end)
    mask = (t >= convergence) & (t < stop)
    if not np.any(mask):
        return out
    out['error_window'] = [convergence, stop]
    # Samples with a non-finite value (missing from a recording, or a diverged
    # run) are left out of the errors and counted.
    if 'y' in series and 'ref' in series:
        err = (np.asarray(series['y'], dtype=float)[mask, :2]
               - np.asarray(series['ref'], dtype=float)[mask, :2])
        err, missing = _complete_rows(err)
        out['error_samples']['tracking'] = int(err.shape[0])
        out['error_samples_missing']['tracking'] = missing
        if err.shape[0]:
            out['rms_tracking_error'] = _rms(err)
    if 'x' in series and 'xhat' in series:
        err = (np.asarray(series['x'], dtype=float)[mask]
               - np.asarray(series['xhat'], dtype=float)[mask])
        err, missing = _complete_rows(err)
        out['error_samples']['estimation'] = int(err.shape[0])
        out['error_samples_missing']['estimation'] = missing
        if err.shape[0]:
            out['rms_estimation_error'] = _rms(err)
            out['max_estimation_error_after_convergence'] = np.max(np.abs(err), axis=0)
    return out


def _complete_rows(err):
    """Rows of ``err`` (n, m) that are all finite, and the count of the others."""
    finite = np.all(np.isfinite(err.reshape(err.shape[0], -1)), axis=1)
    return err[finite], int(np.count_nonzero(~finite))


def _observer_stats(series):
    """Share of DLS steps and the spread of min eig(J^T J)."""
    out = {'dls_fraction': None, 'lambda_min': {'min': None, 'median': None}}
    if 'dls' in series and len(series['dls']):
        out['dls_fraction'] = float(np.mean(np.asarray(series['dls'], dtype=float)))
    if 'lambda_min' in series:
        lam = np.asarray(series['lambda_min'], dtype=float)
        lam = lam[np.isfinite(lam)]
        if lam.size:
            out['lambda_min'] = {'min': float(np.min(lam)), 'median': float(np.median(lam))}
    return out


def _f(value, fmt='.3f', none='-'):
    """Format a number or ``None`` (also anything that is not a number)."""
    if value is None:
        return none
    try:
        return format(value, fmt)
    except (TypeError, ValueError):
        return str(value)


def _vec(values, fmt='.3g'):
    """Format a vector; ``None`` (a non-finite value in JSON) as ``-``."""
    if values is None:
        return '-'
    return '[' + ', '.join(_f(v, fmt) for v in values) + ']'


def _missing_note(missing):
    """`` (N samples missing, left out)`` for the error window, or ``''``."""
    if not isinstance(missing, dict):
        return ''
    parts = [f'{count} {what}' for what, count in missing.items() if count]
    if not parts:
        return ''
    return f" (samples missing, left out: {', '.join(parts)})"


def format_summary(summary):
    """
    Render a :func:`summarize` dict as human-readable text.

    Parameters
    ----------
    summary : dict
        As returned by :func:`summarize` (extra keys ``status`` and
        ``error`` are shown when the status is not ``ok``).

    Returns
    -------
    str
        A few lines (no trailing newline): the run, the flag switches, the
        errors and a table of the events with their detection delays.

    """
    s = summary
    lines = [f"scenario {s.get('scenario') or '?'}: {_f(s.get('duration'), '.3f')} s, "
             f"{s.get('samples', '?')} samples"]
    if s.get('status') not in (None, 'ok'):
        lines.append(f"status: {s['status']}" + (f": {s['error']}" if s.get('error') else ''))
    settings = s.get('settings') or {}
    obs, mon = settings.get('observer'), settings.get('monitor')
    parts = []
    if isinstance(obs, dict):
        parts.append(f"observer {obs.get('field')} eta={obs.get('eta')} "
                     f"sigma={obs.get('sigma')}")
    if isinstance(mon, dict):
        parts.append(f"monitor threshold={mon.get('threshold')} rad^2 "
                     f"dwell={mon.get('dwell')} s")
    if settings.get('integrator'):
        parts.append(f"integrator {settings['integrator']} dt={settings.get('dt')} s")
    if parts:
        lines.append('settings: ' + '; '.join(parts))
    switches = s.get('flag_switches') or []
    text = ', '.join(f"{sw['from']}->{sw['to']} at {_f(sw['t'])} s" for sw in switches)
    lines.append(f"flag switches: {text or 'none'} (final flag {s.get('final_flag', '?')})")
    conv = s.get('convergence_time')
    lines.append('convergence (first 1->2): '
                 + (f'{conv:.3f} s' if conv is not None else 'never'))
    fa = s.get('false_alarms') or {'count': 0, 'times': []}
    times = ', '.join(_f(v) for v in fa['times'])
    lines.append(f"false alarms: {fa['count']}" + (f' (at {times} s)' if times else '')
                 + ('; flag 3 before the first event' if s.get('flag3_before_first_event')
                    else ''))
    window = s.get('error_window')
    if window is not None:
        lines.append(f'errors over {_f(window[0])}-{_f(window[1])} s'
                     + _missing_note(s.get('error_samples_missing')) + ':')
        lines.append(f"  rms tracking error th_c [rad]:  {_vec(s.get('rms_tracking_error'))}")
        lines.append(f"  rms estimation error x-xhat:    {_vec(s.get('rms_estimation_error'))}")
        lines.append('  max |x-xhat| after convergence: '
                     f"{_vec(s.get('max_estimation_error_after_convergence'))}")
    else:
        lines.append('errors: no window (the estimate never converged before an event)')
    lam = s.get('lambda_min') or {}
    dls = s.get('dls_fraction')
    lines.append(f"observer: DLS inverse on {_f(None if dls is None else 100 * dls, '.1f')} % "
                 f"of the steps; lambda_min min {_f(lam.get('min'), '.3g')}, "
                 f"median {_f(lam.get('median'), '.3g')}")
    events = s.get('events') or []
    if not events:
        lines.append('events: none')
        return '\n'.join(lines + _residual_lines(s.get('residual')))
    lines.append('events (times in s; flag3 = apparent duration, real = inside the run):')
    width = max(len(e['description']) for e in events)
    header = (f"  {'#':>2}  {'kind':<14}  {'description':<{width}}  {'start':>7}  "
              f"{'end':>7}  {'detected':>8}  {'delay':>7}  {'flag3':>7}  {'real':>7}")
    lines.append(header)
    for i, e in enumerate(events, 1):
        det = _f(e['detection_time']) if e['detected'] else 'no'
        lines.append(
            f"  {i:>2}  {e['kind']:<14}  {e['description']:<{width}}  {_f(e['start']):>7}  "
            f"{_f(e['end'], none='inf'):>7}  {det:>8}  {_f(e['detection_delay']):>7}  "
            f"{_f(e['flag3_duration']):>7}  {_f(e['real_duration']):>7}")
    return '\n'.join(lines + _residual_lines(s.get('residual')))


def _residual_lines(res):
    """Lines of the residual detector's part of a summary (none without it)."""
    if not res:
        return []
    switches = res.get('flag_switches') or []
    text = ', '.join(f"{sw['from']}->{sw['to']} at {_f(sw['t'])} s" for sw in switches)
    lines = [f"residual detector: flag switches {text or 'none'}; false alarms "
             f"{(res.get('false_alarms') or {}).get('count', 0)}"]
    for i, e in enumerate(res.get('events') or [], 1):
        det = (f"detected at {_f(e['detection_time'])} s (delay {_f(e['detection_delay'])} s)"
               if e['detected'] else 'not detected')
        lines.append(f"  event {i} ({e['kind']}, start {_f(e['start'])} s): {det}")
    for d in res.get('isolation') or []:
        lines.append(f"  isolation at {_f(d['time'])} s: {d['description']}")
    return lines
