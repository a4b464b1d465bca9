"""
``flexarm-analyze``: run the observer and the monitor again over a recording.

Examples::

    flexarm-analyze run.mcap
    flexarm-analyze run.mcap -p observer.eta=0.1 -p monitor.threshold=0.02 --summary a.json
    flexarm-analyze rosbag2_dir/ --scenario my_scenario.yaml --save rerun.npz

The bag (a ``.mcap`` file or a rosbag2 directory, from ``flexarm-sim
--record``, the node graph's ``recorder`` or ``ros2 bag record``) gives the
measured outputs, the torque commands, the references, the true state when
recorded (``sim/state``) and the events (``sim/events``). The observer and
the monitor run over them (:mod:`flexarm_ros.core.analysis`) with the
settings of the bag's scenario (its ``flexarm`` metadata record), else of
``--scenario FILE``, else the defaults of ``config/flexarm.yaml``; ``-p``
overrides them as in ``flexarm-sim`` (``observer.*``, ``monitor.*``,
``controller.kp/kd``, ``observer_initial_state``, ``model.*``). Events come
from ``sim/events`` when the bag has them, else from that scenario.

With ``monitor.detector`` ``residual`` or ``both`` (``-p monitor.detector=both``),
or when the bag has the residual detector's output (``monitor/disturbance``),
the residual detector and the isolation run again too, from the recorded
measurements and commands, with the scenario's ``monitor.residual_*``,
``sensors`` and ``model`` (:func:`~flexarm_ros.core.residual.residual_detection`).

stdout gets the summary of ``flexarm-sim`` (flag switches, detection delays,
errors against ``sim/state``, the residual detector's switches, detections and
isolation decisions) and, when the bag has the monitor's output, a comparison
of the recorded detectors with the re-run. Exit status: 0 on
success, 2 on a bad bag or bad arguments (``flexarm-analyze: error:
<message>``), 1 when the estimate diverged (the partial summary and series
are still written) or an output file could not be written.
"""

import argparse
import os
import sys

import numpy as np

from flexarm_ros.cli.sim import _check_outputs, run_settings, write_outputs
from flexarm_ros.core.analysis import AnalysisSettings, rerun
from flexarm_ros.core.metrics import flag_switches, format_summary, summarize
from flexarm_ros.core.params import params_scalar
from flexarm_ros.core.residual import residual_detection
from flexarm_ros.core.scenario import (
    apply_overrides, load_scenario, scenario_from_dict, ScenarioError)
from flexarm_ros.core.simulator import check_series_memory, RESIDUAL_DETECTORS

__all__ = ['AnalysisInputError', 'PROG', 'analyze_recording', 'build_parser',
           'compare_detectors', 'compare_residual', 'format_comparison',
           'format_residual_comparison', 'main', 'rerun_residual', 'scenario_for']

PROG = 'flexarm-analyze'


class AnalysisInputError(ValueError):
    """The recording cannot be analyzed as asked (missing topics, bad settings)."""


def build_parser():
    """Build the argument parser of ``flexarm-analyze``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Run the observer and the anomaly monitor of the Flexarm again over a '
                    'recording (MCAP file or rosbag2 directory) and summarize the flag, as '
                    'flexarm-sim does for a simulated run.')
    parser.add_argument('bag', help='a .mcap file or a rosbag2 directory')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='KEY=VALUE',
                        help='override a setting of the scenario, e.g. observer.eta=0.1, '
                             'monitor.threshold=0.02 (repeatable)')
    parser.add_argument('--scenario', metavar='FILE',
                        help="scenario file or bundled name whose settings replace the bag's")
    parser.add_argument('--namespace', metavar='NS',
                        help='namespace of the arm in the bag (default: the one with encoders)')
    parser.add_argument('--summary', metavar='FILE', help='write the summary as JSON')
    parser.add_argument('--save', metavar='FILE',
                        help='write the time series (.npz compressed, or .csv with a header)')
    parser.add_argument('--plot', metavar='DIR', help='write the figures (png and svg)')
    parser.add_argument('--allow-truncated', action='store_true',
                        help='read a bag cut off without its summary (e.g. after a crash) up '
                             'to the cut')
    parser.add_argument('--quiet', action='store_true', help='no notes on stderr')
    return parser


def scenario_for(recording, scenario_file=None, overrides=()):
    """
    Choose the scenario whose settings the re-run uses.

    Parameters
    ----------
    recording : flexarm_ros.bag.series.RecordedRun
        The bag read back.
    scenario_file : str, optional
        A scenario file or bundled name, used instead of the bag's scenario.
    overrides : sequence of str
        ``key=value`` items, as ``flexarm-sim -p``.

    Returns
    -------
    Scenario
        The file's, else the bag's (``flexarm`` metadata), else one built on
        the defaults of the shared parameter file, named after the bag and as
        long as the recording; with the overrides applied.

    Raises
    ------
    ScenarioError
        On a bad file or override.

    """
    if scenario_file is not None:
        scenario = load_scenario(scenario_file)
    elif recording.scenario is not None:
        scenario = recording.scenario
    else:
        name = os.path.splitext(os.path.basename(os.path.normpath(recording.path)))[0]
        steps = recording.k0 + recording.n
        scenario = scenario_from_dict(
            {'name': name or 'recording', 'duration': steps * recording.dt,
             'dt': recording.dt, 'initial_state': [0.0] * 8},
            source=f'{recording.path} (defaults of the shared parameter file)')
    if overrides:
        scenario = apply_overrides(scenario, overrides)
    return scenario


def _compare_flags(t, recorded_flag, flag, known):
    """Compare two flag series on the samples ``known`` (a mask over both)."""
    rec_sw = flag_switches(t[known], recorded_flag[known])
    new_sw = flag_switches(t[known], flag[known])
    return {'samples': int(np.count_nonzero(known)), 'flag_switches_equal': rec_sw == new_sw,
            'recorded_switches': rec_sw, 'rerun_switches': new_sw,
            'flag_mismatches': int(np.count_nonzero(recorded_flag[known] != flag[known]))}


def _max_abs_diff(recorded, value):
    """Return the largest ``|recorded - value|`` over the rows finite in both (None: none)."""
    rec = np.asarray(recorded, dtype=float).reshape(len(recorded), -1)
    val = np.asarray(value, dtype=float).reshape(len(value), -1)
    both = np.all(np.isfinite(rec), axis=1) & np.all(np.isfinite(val), axis=1)
    return float(np.max(np.abs(rec[both] - val[both]))) if both.any() else None


def compare_detectors(t, recorded_eps, recorded_flag, eps, flag):
    """
    Compare the recorded monitor output with the re-run's.

    Parameters
    ----------
    t : numpy.ndarray, shape (n,)
        Sample times [s].
    recorded_eps, recorded_flag : numpy.ndarray, shape (n,)
        From the bag (epsilon NaN where missing).
    eps, flag : numpy.ndarray, shape (m,)
        The re-run's, ``m <= n``.

    Returns
    -------
    dict
        ``samples`` compared, ``flag_switches_equal``, ``recorded_switches``,
        ``rerun_switches``, ``flag_mismatches`` (samples), ``max_abs_epsilon_diff``
        (None without a common finite sample).

    """
    m = min(len(eps), len(recorded_eps))
    out = _compare_flags(t[:m], recorded_flag[:m], flag[:m], np.ones(m, dtype=bool))
    out['max_abs_epsilon_diff'] = _max_abs_diff(recorded_eps[:m], eps[:m])
    return out


def compare_residual(t, recorded_d, recorded_flag, d, flag):
    """
    Compare the recorded residual detector (``monitor/disturbance``) with the re-run's.

    Parameters
    ----------
    t : numpy.ndarray, shape (n,)
        Sample times [s].
    recorded_d : numpy.ndarray, shape (n, 2)
        The recorded ``d_hat`` [N m] (NaN where missing).
    recorded_flag : numpy.ndarray, shape (n,)
        The recorded residual flag (0 where unknown).
    d, flag : numpy.ndarray
        The re-run's ``d_hat`` (m, 2) and flag (m,) (0 after its last step), ``m <= n``.

    Returns
    -------
    dict
        As :func:`compare_detectors` over the samples where both flags are
        known, with ``max_abs_disturbance_diff`` [N m] (None without a common
        finite sample) instead of the epsilon difference.

    """
    m = min(len(d), len(recorded_d))
    known = (np.asarray(recorded_flag[:m]) != 0) & (np.asarray(flag[:m]) != 0)
    out = _compare_flags(t[:m], recorded_flag[:m], flag[:m], known)
    out['max_abs_disturbance_diff'] = _max_abs_diff(recorded_d[:m], d[:m])
    return out


def _switches_text(switches):
    return ', '.join(f"{s['from']}->{s['to']} at {s['t']:.3f} s" for s in switches) or 'none'


def _comparison_text(what, c, diff_text):
    if c['flag_switches_equal']:
        flags = f"flag switches equal ({len(c['rerun_switches'])})"
    else:
        flags = (f"flag switches differ (recorded: {_switches_text(c['recorded_switches'])}; "
                 f"re-run: {_switches_text(c['rerun_switches'])})")
    return (f"recorded {what} vs re-run over {c['samples']} samples: {flags}, "
            f"{c['flag_mismatches']} flag samples differ, {diff_text}")


def format_comparison(comparison):
    """Render :func:`compare_detectors` as one line."""
    diff = comparison['max_abs_epsilon_diff']
    text = 'no common epsilon samples' if diff is None else f'max |d eps| = {diff:.3g} rad^2'
    return _comparison_text('detector', comparison, text)


def format_residual_comparison(comparison):
    """Render :func:`compare_residual` as one line."""
    diff = comparison['max_abs_disturbance_diff']
    text = 'no common disturbance samples' if diff is None else \
        f'max |d d_hat| = {diff:.3g} N m'
    return _comparison_text('residual detector', comparison, text)


def rerun_residual(recording, scenario, series, notes):
    """
    Run the residual detector and the isolation again over a recording's series.

    Parameters
    ----------
    recording : flexarm_ros.bag.series.RecordedRun
        The bag read back (its recorded ``disturbance`` asks for the re-run).
    scenario : Scenario
        ``monitor`` (``detector``, ``residual_*``), ``sensors`` and ``model``.
    series : dict of numpy.ndarray
        ``t``, ``y`` and ``u`` of the re-run (cut as its other series).
    notes : list of str
        Appended to: why the detector did not run, or where it stopped.

    Returns
    -------
    dict
        The series of :func:`~flexarm_ros.core.residual.residual_detection`
        (``disturbance``, ``residual_stat``, ``residual_bound``,
        ``residual_flag``, ``isolation``); empty when the scenario's detector
        is ``paper`` and the bag has no ``monitor/disturbance``, or without
        commands.

    """
    recorded = 'disturbance' in recording.series
    if scenario.monitor.detector not in RESIDUAL_DETECTORS and not recorded:
        return {}
    if 'u' not in series:
        notes.append(f'no {recording.namespace}/torque_command: the residual detector does not '
                     f'run again')
        return {}
    if scenario.monitor.detector not in RESIDUAL_DETECTORS:
        notes.append('the bag has monitor/disturbance: the residual detector runs again '
                     "too, with the scenario's monitor.residual_* settings")
    out = residual_detection(series['t'], series['y'], series['u'], recording.dt,
                             params_scalar(scenario.model), scenario.monitor, scenario.sensors)
    stopped = np.flatnonzero(out['residual_flag'] == 0)
    if stopped.size:
        notes.append(f'the residual detector stops at t = {series["t"][stopped[0]]:.3f} s '
                     f'(a missing measurement or command, or a non-finite step)')
    return out


def analyze_recording(recording, scenario):
    """
    Re-run observer and monitor over a recording with a scenario's settings.

    Parameters
    ----------
    recording : flexarm_ros.bag.series.RecordedRun
        The bag read back (needs ``y``; ``u`` for the ``open_loop`` field,
        ``ref`` for ``closed_loop``).
    scenario : Scenario
        Settings (observer, gains, monitor, initial estimate, model).

    Returns
    -------
    series : dict of numpy.ndarray
        The recorded series with ``xhat``, ``epsilon``, ``flag``,
        ``lambda_min`` and ``dls`` of the re-run (cut at a divergence), and
        the residual detector's (:func:`rerun_residual`).
    result : flexarm_ros.core.analysis.RerunResult
    notes : list of str

    Raises
    ------
    AnalysisInputError
        When the recording lacks what the observer needs.

    """
    rec = recording
    s = rec.series
    n = rec.n
    # The re-run's series, before they are allocated (MemoryLimitError, a ValueError).
    check_series_memory(n, rec.dt, what=f'{rec.path}: the re-run',
                        residual=(scenario.monitor.detector in RESIDUAL_DETECTORS
                                  or 'disturbance' in s))
    notes = []
    ns = rec.namespace
    if 'y' not in s or not np.isfinite(s['y'][:, :2]).any():
        raise AnalysisInputError(f'{rec.path}: no encoder samples ({ns}/encoders): nothing to '
                                 f'analyze')
    if not np.isfinite(s['y'][:, 2]).any():
        raise AnalysisInputError(f'{rec.path}: no tip samples ({ns}/tip_deflection/stamped or '
                                 f'{ns}/tip_deflection): the observer needs them')
    field = scenario.observer.field
    needed = {'open_loop': ('u', 'torque_command'), 'closed_loop': ('ref', 'reference')}
    key, topic = needed[field]
    if key not in s:
        raise AnalysisInputError(f'{rec.path}: no {ns}/{topic}: the {field} observer needs it '
                                 f'(try -p observer.field='
                                 f"{'closed_loop' if field == 'open_loop' else 'open_loop'})")
    u = s['u'] if 'u' in s else np.zeros((n, 2))
    ref = s['ref'] if 'ref' in s else np.zeros((n, 4))
    settings = AnalysisSettings.from_scenario(scenario)
    if scenario.dt != rec.dt:
        notes.append(f"the scenario dt = {scenario.dt!r} s differs from the recording's "
                     f"{rec.dt!r} s: the recording's is used")
    if rec.k0 > 0:
        if 'xhat' in s and np.all(np.isfinite(s['xhat'][0])):
            settings.xhat0 = np.array(s['xhat'][0], dtype=float)
            notes.append(f'the recording starts at t = {s["t"][0]:.3f} s: the re-run starts '
                         f'from the recorded estimate there')
        else:
            notes.append(f'the recording starts at t = {s["t"][0]:.3f} s: the re-run starts '
                         "from the scenario's initial estimate there")
    result = rerun(s['y'], u, ref, rec.dt, settings, k0=rec.k0)
    for what, count in result.held.items():
        if count:
            notes.append(f'{count} steps integrated with a held {what} (samples missing)')
    m = result.steps
    series = {key: np.asarray(val)[:m] for key, val in s.items()}
    series.update(result.series())
    series.update(rerun_residual(rec, scenario, series, notes))
    order = ('t', 'x', 'xhat', 'y', 'u', 'u_motor', 'u_ext', 'ref', 'epsilon', 'flag',
             'lambda_min', 'dls', 'disturbance', 'residual_stat', 'residual_bound',
             'residual_flag', 'isolation')
    return {k: series[k] for k in order if k in series}, result, notes


def _error(message):
    sys.stderr.write(f'{PROG}: error: {message}\n')


def main(argv=None):
    """
    Run ``flexarm-analyze``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit status: 0 ok, 1 diverged or output failure, 2 bad input.

    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    problem = _check_outputs(args)
    if problem:
        _error(problem)
        return 2

    def note(text):
        if not args.quiet:
            sys.stderr.write(f'{PROG}: {text}\n')

    try:
        from flexarm_ros.bag import BagError, open_bag
        from flexarm_ros.bag.series import recorded_scenario, series_from_bag
    except ImportError as exc:  # rclpy or a message package missing
        _error(f'reading bags needs the ROS 2 Python packages: {exc}')
        return 2
    try:
        with open_bag(args.bag, allow_truncated=args.allow_truncated) as reader:
            # a bad --scenario or -p is refused before the series are read (seconds for a
            # long bag); a bag without a scenario has its defaults checked after
            if args.scenario is not None or args.param:
                base = (load_scenario(args.scenario) if args.scenario is not None
                        else recorded_scenario(reader))
                if base is not None and args.param:
                    apply_overrides(base, args.param)
            recording = series_from_bag(reader, args.namespace)
        scenario = scenario_for(recording, args.scenario, args.param)
        series, result, notes = analyze_recording(recording, scenario)
    except (BagError, ScenarioError, AnalysisInputError) as exc:
        _error(' '.join(str(exc).split()))
        return 2
    except ValueError as exc:  # a setting the observer or monitor refuses
        _error(str(exc))
        return 2
    for text in recording.notes + notes:
        note(text)

    events = recording.events if recording.events_source == 'sim/events' \
        else list(scenario.events)
    settings = run_settings(scenario, recording.metadata.get('integrator'), args.param)
    summary = summarize(series, events, recording.dt, scenario.name, settings)
    status, failure = 'ok', None
    if result.diverged:
        status = 'diverged'
        failure = (f'the estimate became non-finite after t = {series["t"][-1]:.3f} s '
                   f'(observer {scenario.observer.field}, eta={scenario.observer.eta}, '
                   f'sigma={scenario.observer.sigma})')
    summary['status'] = status
    summary['error'] = failure
    summary['recording'] = {
        'path': os.path.abspath(recording.path), 'namespace': recording.namespace or '/',
        'source': recording.metadata.get('source'), 'samples': recording.n,
        'first_sample': recording.k0, 'dt': recording.dt,
        'events_from': recording.events_source if recording.events_source == 'sim/events'
        else 'scenario', 'notes': recording.notes + notes}
    lines = [format_summary(summary)]
    rs = recording.series
    if 'epsilon' in rs and 'flag' in rs:
        comparison = compare_detectors(rs['t'], rs['epsilon'], rs['flag'],
                                       series['epsilon'], series['flag'])
        summary['recorded_detector'] = comparison
        lines.append(format_comparison(comparison))
    if 'disturbance' in rs and 'disturbance' in series:
        comparison = compare_residual(rs['t'], rs['disturbance'], rs['residual_flag'],
                                      series['disturbance'], series['residual_flag'])
        summary['recorded_residual_detector'] = comparison
        lines.append(format_residual_comparison(comparison))
    # The files first, then the summary, then what failed.
    output_failed = False
    try:
        write_outputs(args, summary, series, scenario, events, note)
    except OSError as exc:
        _error(f'cannot write output: {exc}')
        output_failed = True
    sys.stdout.write('\n'.join(lines) + '\n')
    sys.stdout.flush()
    if failure is not None:
        _error(failure)
    return 1 if output_failed or failure is not None else 0


if __name__ == '__main__':
    sys.exit(main())
