"""
``flexarm-sim``: run a scenario offline and report what the monitor saw.

Examples::

    flexarm-sim --list
    flexarm-sim nominal --summary nominal.json --plot figs/
    flexarm-sim actuator_fault -p observer.eta=1e-2 -p duration=20 --save run.npz
    flexarm-sim my_scenario.yaml --integrator euler --quiet --save run.csv
    flexarm-sim collisions --record collisions.mcap

``--record`` writes the messages the node graph would have published for the
run (topics, types, stamps, QoS, ``/diagnostics``, ``sim/events``) as an MCAP
bag (:func:`flexarm_ros.bag.offline.write_sim_bag`), which ``flexarm-analyze``,
``flexarm-plot`` and ``ros2 bag`` read. The bag is created (as ``PATH.partial``)
before the run, so that a path that cannot be written fails at once, and
replaces ``PATH`` when it is complete.

The formatted summary goes to stdout, the progress bar and notes to stderr.
Exit status: 0 on success, 2 on bad arguments or an invalid scenario
(``flexarm-sim: error: <message>``), 1 when the simulation diverged (the
summary, series and figures of the partial run are still written when asked)
or an output file could not be written.
"""

import argparse
import json
import os
import sys

import numpy as np

from flexarm_ros.cli.output import OutputError, write_atomic, write_figures
from flexarm_ros.core.metrics import format_summary, summarize
from flexarm_ros.core.model import output_matrix
from flexarm_ros.core.scenario import (
    apply_overrides, list_scenarios, load_scenario, SCENARIO_DIR, ScenarioError)
from flexarm_ros.core.simulator import Simulation, SimulationError

__all__ = ['PROG', 'build_parser', 'main', 'run_settings', 'save_series', 'series_columns',
           'write_outputs']

PROG = 'flexarm-sim'
#: Suffixes accepted by ``--save``.
SAVE_FORMATS = ('.npz', '.csv')
#: Series with rows per run, not per sample (left out of a CSV file).
PER_RUN = ('isolation',)


def build_parser():
    """Build the argument parser of ``flexarm-sim``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Run a Flexarm scenario offline (plant, observer, PD controller and '
                    'monitor of Gaz et al., CDC 2022) and summarize the monitor flag.')
    parser.add_argument('scenario', nargs='?',
                        help='scenario YAML file, or the bare name of a bundled scenario '
                             '(see --list)')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='KEY=VALUE',
                        help='override a scenario setting, e.g. observer.eta=0.01, '
                             "'events[0].start=11', duration=10 (repeatable)")
    parser.add_argument('--summary', metavar='FILE', help='write the summary as JSON')
    parser.add_argument('--save', metavar='FILE',
                        help='write all time series (.npz compressed, or .csv with a header)')
    parser.add_argument('--plot', metavar='DIR', help='write the figures (png and svg)')
    parser.add_argument('--record', metavar='PATH',
                        help="write the run as the node graph's messages to an MCAP bag "
                             '(a .mcap file, replaced if it exists; needs the ROS 2 Python '
                             'packages)')
    parser.add_argument('--integrator', choices=('rk4', 'euler'), default='rk4',
                        help='plant integrator (default: %(default)s)')
    parser.add_argument('--quiet', action='store_true',
                        help='no progress bar and no notes on stderr')
    parser.add_argument('--list', action='store_true',
                        help='list the bundled scenarios and exit')
    return parser


def series_columns(series):
    """
    Flatten the series into column names and a matrix for a CSV file.

    Parameters
    ----------
    series : dict of numpy.ndarray
        Arrays with the same first dimension n; a 2-D array ``key`` of width
        m gives the columns ``key0`` ... ``key<m-1>``.

    Returns
    -------
    names : list of str
    matrix : numpy.ndarray, shape (n, len(names)), float

    """
    names, cols = [], []
    for key, val in series.items():
        arr = np.asarray(val)
        arr = arr.reshape(arr.shape[0], -1)
        if arr.shape[1] == 1 and np.asarray(val).ndim == 1:
            names.append(key)
        else:
            names += [f'{key}{i}' for i in range(arr.shape[1])]
        cols.append(arr.astype(float))
    return names, np.hstack(cols) if cols else np.zeros((0, 0))


def save_series(series, path):
    """
    Write the series to ``path``: ``.npz`` (compressed, one array per key) or ``.csv``.

    The CSV file has one header row (``t,x0,...,x7,xhat0,...``, see
    :func:`series_columns`) and one row per sample; integer and boolean
    series are written as integers; the residual detector's ``isolation``
    decisions (:data:`PER_RUN`, a few rows per run, not one per sample) go
    to an ``.npz`` and to the summary only. The file is written whole or not at all
    (:func:`~flexarm_ros.cli.output.write_atomic`).

    Raises
    ------
    ValueError
        On another suffix.
    OSError
        If the file cannot be written.

    """
    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix == '.npz':
        arrays = {k: np.asarray(v) for k, v in series.items()}
        write_atomic(path, lambda tmp: np.savez_compressed(tmp, **arrays))
        return
    if suffix != '.csv':
        raise ValueError(f'--save: expected a .npz or .csv file, got {path!r}')
    series = {k: v for k, v in series.items() if k not in PER_RUN}
    names, matrix = series_columns(series)
    fmt = []
    for key, val in series.items():
        arr = np.asarray(val)
        width = 1 if arr.ndim == 1 else int(np.prod(arr.shape[1:]))
        kind = '%d' if arr.dtype.kind in 'biu' else '%.10g'
        fmt += [kind] * width
    write_atomic(path, lambda tmp: np.savetxt(tmp, matrix, fmt=fmt, delimiter=',',
                                              header=','.join(names), comments=''))


def run_settings(scenario, integrator, overrides=()):
    """Collect the settings of a run for the summary: all resolved ones but the events."""
    settings = scenario.to_dict()
    for key in ('name', 'description', 'duration', 'events'):
        settings.pop(key, None)
    settings.update({'source': scenario.source, 'overrides': list(overrides),
                     'integrator': integrator})
    return settings


def _list(out):
    names = list_scenarios()
    if not names:
        out.write(f'no scenarios in {SCENARIO_DIR}\n')
        return
    width = max(len(n) for n in names)
    for name in names:
        try:
            text = ' '.join(load_scenario(name).description.split())
        except ScenarioError as exc:
            text = f'(invalid: {exc})'
        if len(text) > 76:
            text = text[:73].rstrip() + '...'
        out.write(f'{name:<{width}}  {text}\n')


def _error(message):
    sys.stderr.write(f'{PROG}: error: {message}\n')


def _check_outputs(args):
    """Messages about output paths that cannot work, before the run."""
    if args.save is not None and os.path.splitext(args.save)[1].lower() not in SAVE_FORMATS:
        return f'--save: expected a .npz or .csv file, got {args.save!r}'
    for opt, path in (('--summary', args.summary), ('--save', args.save)):
        if path is None:
            continue
        parent = os.path.dirname(os.path.abspath(path))
        if os.path.isdir(path):
            return f'{opt}: {path!r} is a directory'
        if not os.path.isdir(parent):
            return f'{opt}: directory {parent!r} does not exist'
    if args.plot is not None and os.path.exists(args.plot) and not os.path.isdir(args.plot):
        return f'--plot: {args.plot!r} exists and is not a directory'
    return None


def write_outputs(args, summary, series, scenario, events, note):
    """
    Write the outputs asked for by ``--summary``, ``--save`` and ``--plot``.

    Parameters
    ----------
    args : argparse.Namespace
        With ``summary``, ``save`` and ``plot`` (each a path or None).
    summary : dict
        The run summary (written as JSON).
    series : dict
        The time series (npz or CSV; figures).
    scenario : Scenario
        The run's scenario (model for the estimated outputs, threshold, name).
    events : sequence
        The injected events (shaded in the figures).
    note : callable
        Called with a short text after each file written.

    Raises
    ------
    OutputError
        (an ``OSError``) If some outputs could not be written; it lists them.

    Notes
    -----
    Each output is written whole or not at all (a temporary file next to it
    and :func:`os.replace`, see :mod:`flexarm_ros.cli.output`) and
    independently of the others: one that fails does not stop the next.

    """
    failures = []

    def attempt(what, write):
        try:
            write()
        except (OSError, ValueError) as exc:
            failures.append((what, exc))

    def write_summary():
        text = json.dumps(summary, indent=2, allow_nan=False) + '\n'

        def write(tmp):
            with open(tmp, 'w', encoding='utf-8') as stream:
                stream.write(text)
        write_atomic(args.summary, write)
        note(f'wrote {args.summary}')

    def write_series():
        save_series(series, args.save)
        note(f'wrote {args.save}')

    def write_plots():
        from flexarm_ros.plotting import plot_run
        plot_series = dict(series)
        plot_series['yhat'] = np.asarray(series['xhat'])[:, :4] @ \
            np.asarray(output_matrix(scenario.model)).T
        paths = write_figures(args.plot, lambda tmp: plot_run(
            plot_series, events, tmp, scenario.name, threshold=scenario.monitor.threshold,
            residual_threshold=scenario.monitor.residual_threshold))
        note(f'wrote {len(paths)} figures to {args.plot}')

    if args.summary:
        attempt(f'--summary {args.summary}', write_summary)
    if args.save:
        attempt(f'--save {args.save}', write_series)
    if args.plot:
        attempt(f'--plot {args.plot}', write_plots)
    if failures:
        raise OutputError(failures)


def _open_record(path):
    """
    Create the ``--record`` bag before the run, as ``PATH.partial`` next to ``PATH``.

    Returns
    -------
    tuple or str
        ``(writer, PATH)``, or the error message. ``PATH`` is replaced once the
        bag is complete (:func:`_finish_record`), not before.

    """
    try:
        from flexarm_ros.bag import BagError, BagWriter
    except ImportError as exc:  # rclpy or a message package missing
        return f'--record needs the ROS 2 Python packages (rclpy, messages): {exc}'
    target = os.path.abspath(path)
    if os.path.splitext(target)[1].lower() != '.mcap':
        return f'--record: expected a .mcap file, got {path!r}'
    if os.path.isdir(target):
        return f'--record: {path!r} is a directory'
    if os.path.lexists(target) and not (os.path.isfile(target)
                                        and os.access(target, os.W_OK)):
        return f'--record: {path!r} exists and cannot be replaced'
    try:
        return BagWriter(target + '.partial', overwrite=True), target
    except BagError as exc:
        return f'--record: {exc}'.replace('.mcap.partial', '.mcap')


def _finish_record(record, scenario, series, integrator, wall_time):
    """Write the run into the ``--record`` bag and move it to its path; return that path."""
    from flexarm_ros.bag.offline import write_sim_bag
    writer, target = record
    try:
        write_sim_bag(writer, scenario, series, metadata={'integrator': integrator},
                      wall_time=wall_time)
        os.replace(writer.path, target)
    except BaseException:
        _discard_record(record)
        raise
    return target


def _discard_record(record):
    """Close and delete the partial ``--record`` bag of a run that did not finish."""
    if record is None:
        return
    writer = record[0]
    writer.close()
    try:
        os.unlink(writer.path)
    except OSError:
        pass


def _note(args, text):
    if not args.quiet:
        sys.stderr.write(text + '\n')


def main(argv=None):
    """
    Run ``flexarm-sim``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit status: 0 ok, 1 diverged or output failure, 2 bad arguments.

    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed usage and the error
        return exc.code if isinstance(exc.code, int) else 2
    if args.list:
        _list(sys.stdout)
        return 0
    if args.scenario is None:
        parser.print_usage(sys.stderr)
        _error('the scenario is required (a file or a name from --list)')
        return 2
    problem = _check_outputs(args)
    if problem:
        _error(problem)
        return 2
    try:
        scenario = load_scenario(args.scenario)
        if args.param:
            scenario = apply_overrides(scenario, args.param)
        sim = Simulation.from_scenario(scenario, integrator=args.integrator)
        sim.check_memory()  # MemoryLimitError, a ValueError: before any allocation
    except (ScenarioError, ValueError) as exc:
        _error(str(exc))
        return 2
    record = None
    if args.record is not None:
        record = _open_record(args.record)
        if isinstance(record, str):
            _error(record)
            return 2

    progress = None if args.quiet else sys.stderr
    status, failure = 'ok', None
    try:
        series = sim.run(progress=progress)
    except SimulationError as exc:
        if progress is not None:
            progress.write('\n')
        status, failure = 'diverged', str(exc)
        series = exc.series
    except KeyboardInterrupt:
        sys.stderr.write('\n')
        _error('interrupted')
        _discard_record(record)
        return 130

    summary = summarize(series, sim.events, sim.dt, scenario.name,
                        run_settings(scenario, args.integrator, args.param))
    summary['status'] = status
    summary['error'] = failure
    if status == 'ok':
        summary['wall_time'] = round(sim.wall_time, 3)

    # The files first, then the summary, then what failed: a failure in one
    # of them does not hide the others.
    output_failed = False
    try:
        write_outputs(args, summary, series, scenario, sim.events,
                      lambda text: _note(args, f'{PROG}: {text}'))
    except OSError as exc:
        _error(f'cannot write output: {exc}')
        output_failed = True
    if record is not None:
        from flexarm_ros.bag import BagError
        try:
            path = _finish_record(record, scenario, series, args.integrator,
                                  sim.wall_time if status == 'ok' else None)
            _note(args, f'{PROG}: wrote {path} ({record[0].message_count} messages)')
        except (BagError, OSError) as exc:
            _error(f'cannot write the bag: {exc}')
            output_failed = True
    sys.stdout.write(format_summary(summary) + '\n')
    sys.stdout.flush()
    if failure is not None:
        _error(failure)
    return 1 if output_failed or failure is not None else 0


if __name__ == '__main__':
    sys.exit(main())
