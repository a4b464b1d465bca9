"""
Time series of a run read back from a bag.

:func:`series_from_bag` turns a recording of the arm's topics (by
``flexarm-sim --record``, by the node graph's ``recorder``, by ``ros2 bag
record``) into the dict of series the offline simulator returns
(:data:`~flexarm_ros.core.simulator.SERIES`), on the step grid of the
recording, so that :func:`~flexarm_ros.core.metrics.summarize`,
:func:`~flexarm_ros.plotting.plot_run` and :mod:`flexarm_ros.core.analysis`
take it as they take a simulated run.

* The grid: sample ``k`` is stamped ``stamp_ns(k, dt)``; ``dt`` is the
  scenario's (``flexarm`` metadata record) when the stamps are on its grid,
  else the most common step between the stamps. The series cover the stamped
  samples from the first to the last; a sample missing on a topic is NaN.
* Stamped topics are filed by header stamp (not by log time): ``sim/state``
  (``x``), ``estimated_state`` (``xhat``), ``encoders`` and
  ``tip_deflection/stamped`` (``y``), ``torque_command`` (``u``),
  ``reference`` (``ref``), ``sim/applied_torque`` (``u_motor + u_ext``: split
  with the paper-mapped collision torque at ``x_k``, as the simulator
  reports them), ``monitor/stamped`` (``epsilon``, ``flag``).
* Without ``monitor/stamped``, ``monitor/epsilon`` and ``monitor/flag``
  (unstamped) are filed by log time, relative to the log times of the stamped
  estimates, and, when ``encoders`` and ``estimated_encoders`` are recorded,
  matched to the sample whose ``|th_c - th_c_hat|^2`` they equal; without
  ``tip_deflection/stamped``, ``tip_deflection`` is filed by log time.
* ``flag`` holds the last recorded value over samples without one (1 before
  the first); ``lambda_min`` and ``dls`` are not recorded (the observer
  reports them at 1 Hz only): :mod:`flexarm_ros.core.analysis` recomputes them.
* Events come from ``sim/events`` (the injector's and the plant's JSON:
  schedules, fires, clears), else from the metadata's scenario.

A key whose topics are absent from the bag is absent from the series (so
that a plot of a bag with only the sensors skips the figures that need the
rest); :attr:`RecordedRun.notes` says what was missing or odd.
"""

import bisect
import json
import os

import numpy as np
import yaml

from flexarm_ros.bag.definitions import BagError
from flexarm_ros.bag.offline import METADATA_NAME
from flexarm_ros.bag.reader import BagReader, open_bag
from flexarm_ros.contract.codec import MessageError
from flexarm_ros.contract.topics import LAYOUTS, normalize_namespace, Topics
from flexarm_ros.core.model import clamped_angles
from flexarm_ros.core.monitor import monitor_epsilon, NOT_ACTIVE
from flexarm_ros.core.perturbations import perturbations_from_events, split_applied_torque
from flexarm_ros.core.scenario import Collision, MAX_DURATION, scenario_from_dict, ScenarioError
from flexarm_ros.core.simulator import RESIDUAL_SERIES, SERIES
from flexarm_ros.core.yamlsafe import safe_load

__all__ = ['RecordedRun', 'detect_namespace', 'events_from_messages', 'recorded_scenario',
           'series_from_bag']

#: Stamped topics read into the series: key -> topic. Their fields, joint names and
#: widths are the contract's byte layouts (:data:`~flexarm_ros.contract.topics.LAYOUTS`).
_STAMPED = {
    'x': Topics.SIM_STATE,
    'xhat': Topics.ESTIMATED_STATE,
    'enc': Topics.ENCODERS,
    'tip': Topics.TIP_DEFLECTION_STAMPED,
    'thc_hat': Topics.ESTIMATED_ENCODERS,
    'u': Topics.TORQUE_COMMAND,
    'ref': Topics.REFERENCE,
    'applied': Topics.APPLIED_TORQUE,
    'monitor': Topics.MONITOR_STAMPED,
    'disturbance': Topics.DISTURBANCE,
}
#: Unstamped topics: key -> topic.
_UNSTAMPED = {
    'tip_raw': Topics.TIP_DEFLECTION,
    'eps_raw': Topics.EPSILON,
    'flag_raw': Topics.FLAG,
    'rflag_raw': Topics.RESIDUAL_FLAG,
    'events': Topics.EVENTS,
}
#: Relative topics that mark an arm's namespace, in order of preference.
_MARKERS = (Topics.ENCODERS, Topics.SIM_STATE, Topics.TIP_DEFLECTION_STAMPED,
            Topics.ESTIMATED_STATE, Topics.TORQUE_COMMAND, Topics.MONITOR_STAMPED)
#: Keys of the payload of ``sim/events`` that are not part of the event.
_EVENT_EXTRA = ('source', 'action', 'time', 'preset', 'cancelled')
#: Steps searched around the log-time position of an unstamped epsilon.
_MATCH_BACK = 3
_MATCH_AHEAD = 50


class RecordedRun:
    """
    A run read from a bag (:func:`series_from_bag`).

    Attributes
    ----------
    series : dict of numpy.ndarray
        ``t`` and the keys of :data:`~flexarm_ros.core.simulator.SERIES` whose
        topics the bag has, on the step grid (NaN where a sample is missing;
        ``flag`` int8, held over missing samples).
    events : list
        Faults and collisions (:class:`~flexarm_ros.core.scenario.ActuatorFault`,
        :class:`~flexarm_ros.core.scenario.Collision`), sorted by start.
    events_source : str
        ``'sim/events'``, ``'scenario'`` or ``'none'``.
    dt : float
        Step [s].
    k0 : int
        Step index of the first sample (``t[0] = k0 dt``).
    namespace : str
        The arm's namespace (``'/flexarm'``; ``''`` for the root).
    scenario : Scenario or None
        From the ``flexarm`` metadata record.
    metadata : dict
        The ``flexarm`` metadata record (``source``, ``namespace``, ...).
    recorded : dict of numpy.ndarray
        What the bag has beyond the series: ``thc_hat`` (n, 4), the
        estimated clamped angles and rates (``estimated_encoders``).
    present : dict
        Series key -> number of samples recorded.
    notes : list of str
        Warnings: missing topics and samples, off-grid stamps, alignments.
    path : str
        The bag.

    """

    def __init__(self, series, events, events_source, dt, k0, namespace, scenario, metadata,
                 recorded, present, notes, path):
        self.series = series
        self.events = events
        self.events_source = events_source
        self.dt = dt
        self.k0 = k0
        self.namespace = namespace
        self.scenario = scenario
        self.metadata = metadata
        self.recorded = recorded
        self.present = present
        self.notes = notes
        self.path = path

    @property
    def n(self):
        """Number of samples of the grid."""
        return int(len(self.series['t']))

    def has(self, *keys):
        """Whether every key is in :attr:`series`."""
        return all(key in self.series for key in keys)

    def __repr__(self):
        """Summarize the run: path, grid and keys."""
        keys = ', '.join(k for k in self.series if k != 't')
        return (f'RecordedRun({self.path!r}, namespace={self.namespace!r}, n={self.n}, '
                f'dt={self.dt!r}, k0={self.k0}, keys=[{keys}], events={len(self.events)})')


def _full(topic, ns):
    return topic if topic.startswith('/') else f'{ns}/{topic}'


def detect_namespace(topics, hint=None):
    """
    Find the arm's namespace among a bag's topics.

    Parameters
    ----------
    topics : iterable of str
        Topic names of the bag.
    hint : str, optional
        Namespace to prefer (e.g. the metadata's).

    Returns
    -------
    str
        The namespace that has ``encoders`` (else another topic of the arm).

    Raises
    ------
    BagError
        If no arm topic is found, or several namespaces have one and ``hint``
        does not decide.

    """
    topics = set(topics)
    if hint is not None:
        try:
            hint = normalize_namespace(hint)
        except ValueError:
            hint = None
    for marker in _MARKERS:
        suffix = '/' + marker
        found = sorted(t[:-len(suffix)] for t in topics if t.endswith(suffix))
        if not found:
            continue
        if hint is not None and hint in found:
            return hint
        if len(found) > 1:
            raise BagError(f"several arms record {marker}: {', '.join(n or '/' for n in found)}; "
                           f'choose one with the namespace')
        return found[0]
    raise BagError('no arm topics in the bag (no <namespace>/' + Topics.ENCODERS + ', '
                   + ', '.join(_MARKERS[1:]) + ')')


def _scenario_from_metadata(meta, path, notes):
    text = meta.get('scenario')
    if not text:
        return None
    try:
        data = safe_load(text, source='the scenario text')
        return scenario_from_dict(data, source=f'{path} (flexarm metadata)')
    except (yaml.YAMLError, ScenarioError, TypeError, ValueError) as exc:
        detail = ' '.join(str(exc).split())
        notes.append(f'the scenario of the flexarm metadata record is unusable: {detail}')
        return None


def recorded_scenario(reader):
    """
    Return the scenario of a bag's ``flexarm`` metadata record, read without its messages.

    None when the bag has none or an unusable one (:func:`series_from_bag`
    then says why in its notes).

    """
    return _scenario_from_metadata(reader.metadata(METADATA_NAME), reader.path, [])


def _event_key(event):
    return json.dumps({k: v for k, v in event.items() if k != 'end'}, sort_keys=True)


def _validate_events(events):
    """Scenario event objects of the payloads (scenario schema), one by one."""
    out = []
    for event in events:
        scenario = scenario_from_dict(
            {'name': 'recording', 'duration': MAX_DURATION, 'initial_state': [0.0] * 8,
             'events': [event]}, source='sim/events')
        out.append(scenario.events[0])
    return out


def events_from_messages(payloads, notes=None):
    """
    Rebuild the events of a run from the ``sim/events`` payloads.

    Parameters
    ----------
    payloads : iterable of str
        The JSON texts, in recording order: an event in the scenario schema
        with ``source``, ``action`` (``schedule``, ``fire``, ``clear``),
        ``time`` and, for a clear of an event that had not begun,
        ``cancelled: true``.
    notes : list, optional
        Receives a line per payload that could not be used.

    Returns
    -------
    list
        :class:`~flexarm_ros.core.scenario.ActuatorFault` and
        :class:`~flexarm_ros.core.scenario.Collision` objects with the final
        end of each event (a clear cuts it), sorted by start; cancelled events
        and repeated announcements of one event are left out.

    """
    notes = [] if notes is None else notes
    events = []
    for i, text in enumerate(payloads):
        try:
            payload = json.loads(text)
        except ValueError as exc:
            notes.append(f'sim/events message {i} is not JSON ({exc}): ignored')
            continue
        if not isinstance(payload, dict) or 'type' not in payload:
            notes.append(f'sim/events message {i} is not an event: ignored')
            continue
        action = payload.get('action', 'schedule')
        event = {k: v for k, v in payload.items() if k not in _EVENT_EXTRA}
        key = _event_key(event)
        if action == 'clear':
            match = None
            for j in range(len(events) - 1, -1, -1):
                if _event_key(events[j]) == key:
                    match = j
                    break
            if payload.get('cancelled'):
                if match is not None:
                    del events[match]
                continue
            if match is None:
                notes.append(f'sim/events: a clear without its fire ({text}): the event is '
                             f'taken as cleared')
                events.append(event)
            else:
                events[match] = event
            continue
        if event not in events:
            events.append(event)
    out = []
    for event in events:
        try:
            out.extend(_validate_events([event]))
        except ScenarioError as exc:
            notes.append(f'sim/events: invalid event ignored: {exc}')
    return sorted(out, key=lambda e: e.start)


def _grid_dt(stamps, scenario, notes):
    """Return the step [s] of the stamps: the scenario's when they are on its grid."""
    uniq = np.unique(np.asarray(stamps, dtype=np.int64))
    if scenario is not None:
        dt = float(scenario.dt)
        if uniq.size < 2 or np.all(_steps(uniq, dt)[1]):
            return dt
        notes.append(f'the stamps are not on the grid of the scenario dt = {dt!r} s: '
                     f'the step is taken from the stamps')
    if uniq.size < 2:
        raise BagError('cannot tell the step: fewer than two distinct stamps and no '
                       'scenario in the flexarm metadata')
    diffs = np.diff(uniq)
    values, counts = np.unique(diffs, return_counts=True)
    step_ns = int(values[np.argmax(counts)])
    return step_ns / 1e9


def _values(bag_msg, layout):
    """
    ``(stamp_ns, values)`` of a JointState message of the arm, or None if it is not usable.

    The contract's byte layout of the topic decodes it
    (:meth:`~flexarm_ros.contract.codec.JointStateLayout.decode`, the nodes'
    own): a message of exactly the layout's bytes in one struct unpack, any
    other (names in another order or absent, big endian) through the general
    CDR parser; other names, sizes or a non-finite value make it unusable.
    """
    try:
        return layout.decode(bag_msg.data)
    except MessageError:
        return None


def _read(reader, ns, notes):
    """Decode the arm's topics: stamped values by stamp, unstamped ones with log times."""
    unknown = reader.unknown_types()
    topics = {}
    for key, topic in _STAMPED.items():
        topics[_full(topic, ns)] = ('s', key)
    for key, topic in _UNSTAMPED.items():
        topics[_full(topic, ns)] = ('u', key)
    # topics whose content a better one carries are not read
    has = {topics[t][1] for t in topics if t in reader.topics and t not in unknown}
    skip = set()
    if 'monitor' in has:
        skip |= {'eps_raw', 'flag_raw', 'thc_hat'}
    if 'tip' in has:
        skip.add('tip_raw')
    wanted = []
    for topic, (_, key) in topics.items():
        if topic not in reader.topics or key in skip:
            continue
        if topic in unknown:
            notes.append(f'{topic}: type {unknown[topic]} is not installed: skipped')
            continue
        wanted.append(topic)
    stamped = {key: [] for key in _STAMPED}
    logs = {key: [] for key in _STAMPED}
    raw = {key: [] for key in _UNSTAMPED}
    rejected = {}
    layouts = {key: LAYOUTS[topic] for key, topic in _STAMPED.items()}
    if not wanted:
        return stamped, logs, raw
    for bag_msg in reader.messages(topics=wanted):
        kind, key = topics[bag_msg.topic]
        if kind == 'u':
            raw[key].append((bag_msg.log_time_ns, reader.decode(bag_msg).data))
            continue
        item = _values(bag_msg, layouts[key])
        if item is None:
            rejected[bag_msg.topic] = rejected.get(bag_msg.topic, 0) + 1
            continue
        stamped[key].append(item)
        logs[key].append((bag_msg.log_time_ns, item[0]))
    for topic, count in sorted(rejected.items()):
        notes.append(f'{topic}: {count} messages with wrong names, sizes or non-finite '
                     f'values skipped')
    return stamped, logs, raw


def _steps(stamps, dt):
    """Nearest step of each stamp [ns], and whether the stamp is exactly on the grid."""
    stamps = np.asarray(stamps, dtype=np.int64)
    k = np.rint(stamps / (dt * 1e9)).astype(np.int64)
    # stamp_ns(k, dt) = round(k dt 1e9), vectorized with the same operations
    on_grid = np.rint(k * dt * 1e9).astype(np.int64) == stamps
    return k, on_grid


def _file(values, k0, n, dt, width, what, notes):
    """Array (n, width) of stamped values filed by step; NaN where missing."""
    out = np.full((n, width), np.nan)
    k, on_grid = _steps([v[0] for v in values], dt)
    idx = k - k0
    out[idx] = np.array([v[1] for v in values], dtype=float).reshape(len(values), width)
    off_grid = int(np.count_nonzero(~on_grid))
    duplicates = len(idx) - int(np.unique(idx).size)
    if off_grid:
        notes.append(f'{what}: {off_grid} stamps off the grid of dt = {dt!r} s (filed under '
                     f'the nearest sample)')
    if duplicates:
        notes.append(f'{what}: {duplicates} samples recorded twice (the last one kept)')
    return out


def _log_steps(log_times, reference):
    """
    Give each log time the step of the latest stamped reference message logged by then.

    ``reference`` is a list of ``(log_ns, stamp_ns)`` of a stamped topic.
    """
    ref = sorted(reference)
    ref_logs = [r[0] for r in ref]
    # the latest sample (largest stamp) among the messages logged at or before each time
    best = []
    top = None
    for _, stamp in ref:
        top = stamp if top is None else max(top, stamp)
        best.append(top)
    out = []
    for log_ns in log_times:
        j = bisect.bisect_right(ref_logs, log_ns) - 1
        out.append(best[j] if j >= 0 else (ref[0][1] if ref else 0))
    return out


def _align(values, guess, expected, n):
    """
    Find the steps (index into the grid) of unstamped messages; -1 where none fits.

    ``guess`` is each message's grid index from its log time; with
    ``expected`` (n,) (NaN where unknown) a message goes to the first sample
    from just before its guess on (and after the previous message's) whose
    expected value it equals; else to its guess, kept increasing.
    """
    out = np.full(len(values), -1, dtype=np.int64)
    prev = -1
    for j, (g, val) in enumerate(zip(guess, values)):
        lo = max(prev + 1, g - _MATCH_BACK)
        if lo >= n:
            break
        if expected is not None:
            hi = min(n, max(lo, g) + _MATCH_AHEAD)
            seg = expected[lo:hi]
            hits = np.flatnonzero(np.abs(seg - val) <= 1e-12 * max(abs(val), 1e-300))
            if hits.size:
                prev = out[j] = lo + int(hits[0])
                continue
        k = min(max(prev + 1, g), n - 1)
        if k <= prev:
            break
        prev = out[j] = k
    return out


def _split_applied(applied, x, t, events, p, notes):
    """``u_motor`` and ``u_ext`` from the applied torques and the true state."""
    rows = perturbations_from_events(events).collision_rows
    u_motor, u_ext, missing = split_applied_torque(applied, x, t, rows, p)
    if missing:
        notes.append(f'u_motor/u_ext: {missing} samples during a collision without '
                     f'sim/state (NaN: the collision torque needs the true state)')
    return u_motor, u_ext


def series_from_bag(reader, namespace=None):
    """
    Rebuild the series, events and settings of a run from a bag.

    Parameters
    ----------
    reader : BagReader or str or os.PathLike
        An open bag (:func:`~flexarm_ros.bag.open_bag`), or its path.
    namespace : str, optional
        The arm's namespace; default the one that has ``encoders`` (the
        metadata's when several do).

    Returns
    -------
    RecordedRun

    Raises
    ------
    BagError
        If the bag cannot be read, has no arm topic or no stamped sample.

    """
    if not isinstance(reader, BagReader):
        with open_bag(reader) as opened:
            return series_from_bag(opened, namespace)
    notes = list(reader.warnings)
    path = reader.path
    meta = reader.metadata(METADATA_NAME)
    if namespace is None:
        ns = detect_namespace(reader.topics, meta.get('namespace'))
    else:
        try:
            ns = normalize_namespace(namespace)
        except ValueError as exc:
            raise BagError(str(exc)) from None
        if not any(_full(m, ns) in reader.topics for m in _MARKERS):
            raise BagError(f'{path}: no topics of the namespace {ns or "/"!r} (e.g. '
                           f'{_full(Topics.ENCODERS, ns)}); topics: '
                           f"{', '.join(sorted(reader.topics)) or 'none'}")
    scenario = _scenario_from_metadata(meta, path, notes)
    stamped, logs, raw = _read(reader, ns, notes)
    all_stamps = [s for key in _STAMPED for s, _ in stamped[key]]
    if not all_stamps:
        raise BagError(f'{path}: no stamped samples of the arm {ns or "/"!r} (none of '
                       + ', '.join(_full(_STAMPED[k], ns) for k in _STAMPED) + ')')
    dt = _grid_dt(all_stamps, scenario, notes)
    ks = [int(round(s / (dt * 1e9))) for s in (min(all_stamps), max(all_stamps))]
    k0, n = ks[0], ks[1] - ks[0] + 1
    densest = max(len(v) for v in stamped.values())
    if n > 10 * densest + 10_000:
        raise BagError(f'{path}: the stamps of {ns or "/"} span {n} steps of {dt!r} s for at '
                       f'most {densest} messages per topic: mixed time bases (sim time and '
                       f'wall time)?')
    d = {}
    present = {}
    for key, topic in _STAMPED.items():
        if stamped[key]:
            d[key] = _file(stamped[key], k0, n, dt, LAYOUTS[topic].count, _full(topic, ns),
                           notes)
    t = (k0 + np.arange(n)) * dt
    series = {'t': t}
    recorded = {}
    # events (needed for u_ext)
    if raw['events']:
        events = events_from_messages([text for _, text in raw['events']], notes)
        events_source = 'sim/events'
    elif scenario is not None:
        events = sorted(scenario.events, key=lambda e: e.start)
        events_source = 'scenario'
        if events:
            notes.append('no sim/events in the bag: events from the scenario of the '
                         'flexarm metadata')
    else:
        events, events_source = [], 'none'
    # outputs: the stamped tip, else the unstamped one filed by log time
    if 'tip' not in d and raw['tip_raw'] and ('enc' in d):
        steps = _log_steps([lt for lt, _ in raw['tip_raw']], logs['enc'])
        guess = [int(round(s / (dt * 1e9))) - k0 for s in steps]
        idx = _align([v for _, v in raw['tip_raw']], guess, None, n)
        tip = np.full((n, 1), np.nan)
        for j, i in enumerate(idx):
            if i >= 0:
                tip[i, 0] = raw['tip_raw'][j][1]
        d['tip'] = tip
        notes.append(f'{_full(Topics.TIP_DEFLECTION, ns)} filed by log time (no '
                     f'{_full(Topics.TIP_DEFLECTION_STAMPED, ns)})')
    if 'enc' in d or 'tip' in d:
        series['y'] = np.hstack([d.get('enc', np.full((n, 2), np.nan)),
                                 d.get('tip', np.full((n, 1), np.nan))])
    for key in ('x', 'xhat', 'u'):
        if key in d:
            series[key] = d[key]
    if 'applied' in d:
        p = scenario.model if scenario is not None else None
        if p is None and any(isinstance(e, Collision) and e.mapping == 'paper' for e in events):
            from flexarm_ros.core.params import model_params
            p = model_params()
            notes.append('u_ext: collision torques with the default model (no scenario)')
        series['u_motor'], series['u_ext'] = _split_applied(
            d['applied'], d.get('x'), t, events, p, notes)
    if 'ref' in d:
        series['ref'] = d['ref']
    if 'thc_hat' in d:
        recorded['thc_hat'] = d['thc_hat']
    eps, flag = _monitor(d, raw, logs, k0, n, dt, ns,
                         scenario.model if scenario is not None else None, notes)
    if eps is not None:
        series['epsilon'] = eps
        series['flag'] = flag
    if 'disturbance' in d:
        series['disturbance'] = d['disturbance']
        series['residual_flag'] = _residual_flag(stamped['disturbance'], raw['rflag_raw'], k0,
                                                 n, dt, ns, notes)
    series = {key: series[key] for key in ('t',) + tuple(SERIES) + tuple(RESIDUAL_SERIES)
              if key in series}
    for key, arr in series.items():
        if key == 't':
            continue
        if key == 'flag':
            present[key] = int(np.count_nonzero(np.isfinite(eps)))
            continue
        if key == 'residual_flag':
            present[key] = int(np.count_nonzero(arr))
            continue
        flat = np.asarray(arr, dtype=float).reshape(n, -1)
        present[key] = int(np.count_nonzero(np.all(np.isfinite(flat), axis=1)))
    _coverage_notes(series, present, n, ns, notes)
    if scenario is not None and k0 == 0 and n < scenario.n_steps:
        notes.append(f"the recording covers {n} of the scenario's {scenario.n_steps} steps "
                     f'(to t = {t[-1]:.3f} s)')
    if k0 > 0:
        notes.append(f'the recording starts at sample {k0} (t = {t[0]:.3f} s)')
    return RecordedRun(series, events, events_source, dt, k0, ns, scenario, meta, recorded,
                       present, notes, os.fspath(path))


def _residual_flag(disturbance, flags, k0, n, dt, ns, notes):
    """
    File the unstamped ``monitor/residual_flag`` by the stamps of ``monitor/disturbance``.

    The monitor publishes the two for each sample, one after the other: the
    j-th flag answers the j-th disturbance. Returns ``(n,)`` int8, 0 where
    unknown (all of it when the counts differ).
    """
    out = np.zeros(n, dtype=np.int8)
    if len(flags) != len(disturbance):
        if flags:
            notes.append(f'{_full(Topics.RESIDUAL_FLAG, ns)}: {len(flags)} messages for '
                         f'{len(disturbance)} of {_full(Topics.DISTURBANCE, ns)}: not filed')
        return out
    k, _ = _steps([stamp for stamp, _ in disturbance], dt)
    out[k - k0] = [int(v) for _, v in flags]
    return out


def _coverage_notes(series, present, n, ns, notes):
    sources = {'x': Topics.SIM_STATE, 'xhat': Topics.ESTIMATED_STATE, 'y': Topics.ENCODERS,
               'u': Topics.TORQUE_COMMAND, 'ref': Topics.REFERENCE,
               'u_motor': Topics.APPLIED_TORQUE, 'epsilon': Topics.EPSILON}
    absent = [_full(topic, ns) for key, topic in sources.items() if key not in series]
    if absent:
        notes.append('not in the bag: ' + ', '.join(absent))
    for key, count in present.items():
        if key in ('u_ext', 'flag') or count == n:
            continue
        notes.append(f'{key}: {n - count} of {n} samples missing (NaN)')


def _monitor(d, raw, logs, k0, n, dt, ns, p, notes):
    """``epsilon`` and ``flag``: from ``monitor/stamped``, else the unstamped topics."""
    eps = np.full(n, np.nan)
    flag = np.zeros(n, dtype=np.int8)
    known = np.zeros(n, dtype=bool)
    if 'monitor' in d:
        mon = d['monitor']
        eps[:] = mon[:, 0]
        known = np.isfinite(mon[:, 1])
        flag[known] = mon[known, 1].astype(np.int8)
    elif raw['eps_raw'] or raw['flag_raw']:
        reference = logs['thc_hat'] or logs['enc'] or logs['xhat'] or next(
            (v for v in logs.values() if v), [])
        expected = None
        thc_hat = d.get('thc_hat')
        if thc_hat is None and 'xhat' in d and p is not None:
            # what the observer publishes on estimated_encoders
            thc_hat = np.full((n, 4), np.nan)
            for i in np.flatnonzero(np.isfinite(d['xhat'][:, 0])):
                thc_hat[i] = clamped_angles(d['xhat'][i], p)
        if 'enc' in d and thc_hat is not None:
            expected = np.full(n, np.nan)
            for i in range(n):
                if not (np.isnan(d['enc'][i, 0]) or np.isnan(thc_hat[i, 0])):
                    expected[i] = monitor_epsilon(d['enc'][i], thc_hat[i])
        e_logs = [lt for lt, _ in raw['eps_raw']]
        e_vals = [float(v) for _, v in raw['eps_raw']]
        e_guess = [int(round(s / (dt * 1e9))) - k0 for s in _log_steps(e_logs, reference)]
        e_idx = _align(e_vals, e_guess, expected, n)
        for j, i in enumerate(e_idx):
            if i >= 0:
                eps[i] = e_vals[j]
        f_vals = [int(v) for _, v in raw['flag_raw']]
        if len(f_vals) == len(e_vals):
            f_idx = e_idx
        else:
            f_logs = [lt for lt, _ in raw['flag_raw']]
            f_guess = [int(round(s / (dt * 1e9))) - k0 for s in _log_steps(f_logs, reference)]
            f_idx = _align(f_vals, f_guess, None, n)
            notes.append(f'{_full(Topics.FLAG, ns)}: {len(f_vals)} messages for '
                         f'{len(e_vals)} epsilon messages: filed by log time')
        for j, i in enumerate(f_idx):
            if i >= 0:
                flag[i] = f_vals[j]
                known[i] = True
        how = 'matched to the recomputed epsilon' if expected is not None else \
            'by log time only (may be off by a sample)'
        notes.append(f'epsilon/flag from the unstamped {_full(Topics.EPSILON, ns)} and '
                     f'{_full(Topics.FLAG, ns)}, {how} (no {_full(Topics.MONITOR_STAMPED, ns)})')
        unfiled = int(np.count_nonzero(e_idx < 0))
        if unfiled:
            notes.append(f'{_full(Topics.EPSILON, ns)}: {unfiled} messages could not be filed')
    else:
        return None, None
    last = NOT_ACTIVE
    for i in range(n):  # a sample without a flag keeps the last one
        if known[i]:
            last = int(flag[i])
        else:
            flag[i] = last
    return eps, flag
