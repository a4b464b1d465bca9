"""
``flexarm-run``: run a scenario on the ROS 2 node graph and report what the monitor saw.

Examples::

    flexarm-run actuator_fault -p duration=16 --summary fault.json
    flexarm-run nominal --in-process --save run.npz --plot figs/
    flexarm-run my_scenario.yaml --realtime --profile realistic --domain-id 42
    flexarm-run collisions --namespace arm2 --timeout 600 --quiet
    flexarm-run nominal --record nominal.mcap
    flexarm-run nominal --no-record

The nodes (plant, observer, controller, monitor, and injector when it exists)
run as separate processes, or with ``--in-process`` on one executor in this
process; a collector node records the series, and the summary is the one
``flexarm-sim`` prints, with a line about the graph. Every topic of the graph
is recorded into an MCAP file (``--record FILE``, replaced if it exists;
default ``flexarm_<scenario>_<YYYYmmdd_HHMMSS>.mcap`` in the working
directory; ``--no-record``) by a ``recorder`` node started before the plant
steps; the summary names the file and its message count. The summary goes to
stdout, the node output (prefixed ``[node]``) and notes to stderr. Exit
status: 0 on success, 2 on bad arguments or an invalid scenario
(``flexarm-run: error: <message>``), 1 when a node died (named, with its exit
code), the plant diverged, the run timed out or an output could not be
written (the recording included: a recorder that died does not stop the
run, but the exit status is 1); 130 (143) after SIGINT (SIGTERM), once the
graph is shut down.
"""

import argparse
import datetime
import os
import re
import signal
import sys

from flexarm_ros.cli.sim import _check_outputs, run_settings, write_outputs
from flexarm_ros.core.metrics import format_summary, summarize
from flexarm_ros.core.scenario import (
    apply_overrides, load_scenario, ScenarioError, SENSOR_PROFILES)
from flexarm_ros.core.simulator import Simulation

__all__ = ['PROG', 'build_parser', 'default_record_path', 'format_graph', 'format_recording',
           'main']

PROG = 'flexarm-run'


def build_parser():
    """Build the argument parser of ``flexarm-run``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Run a Flexarm scenario on the ROS 2 node graph (plant, observer, '
                    'controller, monitor) and summarize the monitor flag like flexarm-sim.')
    parser.add_argument('scenario',
                        help='scenario YAML file, or the bare name of a bundled scenario '
                             '(see flexarm-sim --list)')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='KEY=VALUE',
                        help='override a scenario setting, e.g. observer.eta=0.01, '
                             "'events[0].start=11', duration=10 (repeatable)")
    parser.add_argument('--in-process', action='store_true',
                        help='run all nodes in this process on one executor instead of one '
                             'process each')
    parser.add_argument('--executor', default=None,
                        help='executor of --in-process and of the collector: single, multi '
                             'or events (default: the fastest available)')
    parser.add_argument('--realtime', action='store_true',
                        help='step the plant on a wall-clock timer (clock_mode realtime) '
                             'instead of in lockstep with the controller')
    parser.add_argument('--domain-id', type=int, metavar='N',
                        help="ROS_DOMAIN_ID of the run (default: the environment's)")
    parser.add_argument('--namespace', default='flexarm', metavar='NS',
                        help='namespace of the nodes (default: %(default)s)')
    parser.add_argument('--profile', choices=sorted(SENSOR_PROFILES),
                        help='sensor/actuator profile (sets sensors.profile)')
    parser.add_argument('--integrator', choices=('rk4', 'euler'), default='rk4',
                        help='plant integrator (default: %(default)s)')
    parser.add_argument('--summary', metavar='FILE', help='write the summary as JSON')
    parser.add_argument('--save', metavar='FILE',
                        help='write all time series (.npz compressed, or .csv with a header)')
    parser.add_argument('--plot', metavar='DIR', help='write the figures (png and svg)')
    parser.add_argument('--timeout', type=float, metavar='S',
                        help='wall-clock limit of the whole run [s] (default: 120 + 20 x '
                             'duration in lockstep, duration + 120 in realtime)')
    parser.add_argument('--quiet', action='store_true',
                        help='no node output and no notes on stderr')
    parser.add_argument('--no-markers', action='store_true',
                        help='do not start the markers node (the arm on the markers topic '
                             'for Foxglove and RViz)')
    record = parser.add_mutually_exclusive_group()
    record.add_argument('--record', metavar='FILE',
                        help='record every topic of the graph into this .mcap file (replaced '
                             'if it exists; a directory: the default name in it); default '
                             'flexarm_<scenario>_<YYYYmmdd_HHMMSS>.mcap in the working '
                             'directory')
    record.add_argument('--no-record', action='store_true', help='record nothing')
    return parser


def default_record_path(scenario_name, directory=None, now=None):
    """
    Return ``flexarm_<scenario>_<YYYYmmdd_HHMMSS>.mcap`` (in ``directory``, default the cwd).

    Parameters
    ----------
    scenario_name : str
        The scenario's name (characters other than letters, digits, ``.``,
        ``_`` and ``-`` become ``_``).
    directory : str, optional
        Where the file goes.
    now : datetime.datetime, optional
        The time in the name; default the local time.

    Returns
    -------
    str

    """
    now = now or datetime.datetime.now()
    name = re.sub(r'[^A-Za-z0-9._-]', '_', str(scenario_name)) or 'run'
    return os.path.join(directory or os.getcwd(), f'flexarm_{name}_{now:%Y%m%d_%H%M%S}.mcap')


def _record_target(args, scenario):
    """Return the recording's path and whether it may replace a file (path None: none)."""
    if args.no_record:
        return None, False
    if args.record is None:
        return default_record_path(scenario.name), False
    if os.path.isdir(args.record):
        return default_record_path(scenario.name, args.record), False
    return args.record, True


def _error(message):
    sys.stderr.write(f'{PROG}: error: {message}\n')


def _note(args, text):
    if not args.quiet:
        sys.stderr.write(f'{PROG}: {text}\n')
        sys.stderr.flush()


def format_graph(graph):
    """One line about the graph of a run: mode, executor, clock, timeouts, speed."""
    mode = graph.get('mode')
    where = (f"{len(graph.get('nodes', []))} node processes" if mode == 'processes'
             else f"{len(graph.get('nodes', []))} nodes in one process")
    if graph.get('recording') is not None:
        where += ' + recorder'
    parts = [f"{where} (executor {graph.get('executor')})", str(graph.get('clock_mode'))]
    timeouts = graph.get('step_timeouts')
    if graph.get('clock_mode') == 'lockstep':
        parts.append('step timeouts: ' + ('n/a' if timeouts is None else str(timeouts)))
    else:
        missed = graph.get('commands_missed')
        ontime = graph.get('commands_on_time')
        if missed is not None and ontime is not None:
            total = missed + ontime
            share = 100.0 * missed / total if total else 0.0
            parts.append(f'missed commands: {missed} of {total} ({share:.2f} %)')
    speed = graph.get('sim_seconds_per_wall_second')
    if speed is not None:
        parts.append(f'{speed:.3g} sim s per wall s')
    missing = graph.get('missing_samples')
    if missing:
        parts.append('missing samples: ' + ', '.join(f'{k} {v}' for k, v in missing.items()))
    return 'graph: ' + '; '.join(parts)


def format_recording(recording):
    """One line about the recording of a run: its file and message count, or what failed."""
    count = recording.get('messages')
    what = f"{count} messages on {recording.get('topics')} topics" if count is not None \
        else 'no messages readable'
    line = f"recording: {recording.get('path')} ({what})"
    if recording.get('error'):
        first = str(recording['error']).splitlines()[0]
        line += ': incomplete: ' + first if not recording.get('complete') else ': ' + first
    return line


def _options(args, orchestrator, scenario):
    executor = args.executor or orchestrator.DEFAULT_EXECUTOR
    record, overwrite = _record_target(args, scenario)
    opts = orchestrator.RunOptions(
        mode='in-process' if args.in_process else 'processes', executor=executor,
        clock_mode='realtime' if args.realtime else 'lockstep', integrator=args.integrator,
        namespace=args.namespace, domain_id=args.domain_id, timeout=args.timeout,
        output=None if args.quiet else sys.stderr, record=record, record_overwrite=overwrite,
        markers=not args.no_markers)
    opts.check()
    return opts


def main(argv=None):
    """
    Run ``flexarm-run``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit status: 0 ok, 1 failure or timeout, 2 bad arguments, 128 + signal
        number when interrupted.

    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed usage and the error
        return exc.code if isinstance(exc.code, int) else 2
    problem = _check_outputs(args)
    if problem:
        _error(problem)
        return 2
    overrides = ([f'sensors.profile={args.profile}'] if args.profile else []) + args.param
    try:
        scenario = load_scenario(args.scenario)
        if overrides:
            scenario = apply_overrides(scenario, overrides)
        sim = Simulation.from_scenario(scenario, integrator=args.integrator)
        sim.check_memory()  # the collector's series are as large
    except (ScenarioError, ValueError) as exc:
        _error(str(exc))
        return 2
    from flexarm_ros import orchestrator
    try:
        opts = _options(args, orchestrator, scenario)
    except ValueError as exc:
        _error(str(exc))
        return 2

    _note(args, f'running {scenario.name} ({scenario.n_steps} steps of {scenario.dt} s) on '
                f'the node graph: {opts.mode}, {opts.clock_mode}, namespace '
                f'{orchestrator.normalize_namespace(opts.namespace)}')
    previous = orchestrator.interrupt_on_signals()
    try:
        result = orchestrator.run_graph(scenario, opts)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    series = result.series
    samples = len(series['t']) if series else 0
    recording = result.graph.get('recording')
    output_failed = False  # the files first, then the summary, then what failed
    if samples:
        settings = run_settings(scenario, args.integrator, overrides)
        events = result.events if result.events is not None else sim.events
        summary = summarize(series, events, sim.dt, scenario.name, settings)
        summary['status'] = result.status
        summary['error'] = result.error
        summary['graph'] = result.graph
        summary['wall_time'] = result.graph.get('wall_time')
        try:
            write_outputs(args, summary, series, scenario, events,
                          lambda text: _note(args, text))
        except OSError as exc:
            _error(f'cannot write output: {exc}')
            output_failed = True
        sys.stdout.write(format_summary(summary) + '\n' + format_graph(result.graph) + '\n')
        if recording is not None:
            sys.stdout.write(format_recording(recording) + '\n')
        sys.stdout.flush()
    elif recording is not None:
        sys.stdout.write(format_recording(recording) + '\n')
        sys.stdout.flush()
    if result.status == 'interrupted':
        _error(result.error)
        signum = result.signum or signal.SIGINT
        return 128 + int(signum)
    if result.status != 'ok':
        _error(result.error or result.status)
        return 1
    if recording is not None and recording.get('error'):
        _error(f"recording {recording['path']}: {recording['error']}")
        return 1
    return 1 if output_failed else 0


if __name__ == '__main__':
    sys.exit(main())
