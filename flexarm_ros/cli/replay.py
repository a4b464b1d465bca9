"""
``flexarm-replay``: republish a recorded bag with its original timing.

Examples::

    flexarm-replay run.mcap
    flexarm-replay run.mcap --rate 0.5 --start 10 --topics encoders torque_command
    flexarm-replay rosbag2_dir/ --rate 0 --no-clock --quiet
    flexarm-replay run.mcap --namespace /arm2 --loop --domain-id 42

Re-diagnosis of a recorded run by fresh observer and monitor nodes (they
estimate and monitor again from the recorded sensors, commands and
reference; at 0.2x the observer keeps up with its keep-last-5 sensor
subscriptions on a loaded 2-core machine, at 0.5x it does not)::

    flexarm-replay run.mcap --write-params run.yaml
    observer --ros-args --params-file run.yaml -p use_sim_time:=true &
    monitor --ros-args --params-file run.yaml -p use_sim_time:=true &
    flexarm-replay run.mcap --rate 0.2 --wait-for-subscribers --delay 1 --topics encoders
        tip_deflection/stamped torque_command reference

The bag is a bare ``.mcap`` file or a rosbag2 directory. Each topic is
republished with the QoS its recording offered, the CDR bytes unchanged, at
wall time ``w0 + (L - L0) / rate`` for log time ``L``; ``/clock`` is
synthesized from the log times (a recorded ``/clock`` is then not replayed;
with ``--no-clock`` it is, like any topic). See :mod:`flexarm_ros.replay`.
``--start-paused`` waits for a call of ``/<node name>/resume``
(``std_srvs/srv/Trigger``), as ``ros2 bag play --start-paused`` does, for
consumers that must have discovered the publishers before the first message.
The summary (messages per topic, wall time, achieved rate, lateness
percentiles) goes to stdout, notes and warnings to stderr. Exit status: 0,
2 on bad arguments or an unreadable, truncated or corrupt bag
(``flexarm-replay: error: <message>``), 1 on a ROS failure, 130 (143) after
SIGINT (SIGTERM), once the summary of what was published is printed.
"""

import argparse
import os
import signal
import sys
import time

import yaml

from flexarm_ros.bag import BagError, open_bag
from flexarm_ros.replay import DEFAULT_CLOCK_PERIOD, ReplayError

__all__ = ['PROG', 'build_parser', 'main', 'scenario_of_bag', 'write_bag_params']

PROG = 'flexarm-replay'
#: Suggestion appended to errors found while reading a bag's messages.
RECOVER_HINT = 'the bag may be truncated or corrupt: try `mcap recover IN -o OUT`'


def build_parser():
    """Build the argument parser of ``flexarm-replay``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Republish a recorded bag (.mcap file or rosbag2 directory) with its '
                    'original timing, driving /clock from the log times.')
    parser.add_argument('bag', help='.mcap file or rosbag2 directory')
    parser.add_argument('--rate', type=float, default=1.0, metavar='R',
                        help='bag seconds per wall second; 0 = as fast as possible '
                             '(default: %(default)s)')
    parser.add_argument('--start', type=float, default=0.0, metavar='S',
                        help='skip the first S seconds of the bag (default: %(default)s)')
    parser.add_argument('--topics', nargs='+', metavar='T',
                        help='replay only these topics: absolute names, or names relative '
                             'to the recorded namespace (encoders, tip_deflection/stamped)')
    parser.add_argument('--loop', action='store_true',
                        help='replay again from the start whenever the bag ends (consumers '
                             'see their time jump back)')
    parser.add_argument('--namespace', metavar='NS',
                        help='publish the recorded namespace under NS (e.g. /arm2), or '
                             'OLD:=NEW to name the recorded one')
    parser.add_argument('--no-clock', action='store_true',
                        help='do not synthesize /clock (a recorded /clock is then replayed '
                             'as recorded)')
    parser.add_argument('--clock-period', type=float, default=DEFAULT_CLOCK_PERIOD,
                        metavar='P',
                        help='bag seconds between the clocks published while waiting for '
                             'the next message; 0 = only at the log times '
                             '(default: %(default)s)')
    parser.add_argument('--wait-for-subscribers', action='store_true',
                        help='start only once every replayed topic has a subscriber')
    parser.add_argument('--start-paused', action='store_true',
                        help='wait for a call of the std_srvs/srv/Trigger service '
                             '/<node name>/resume before the first message')
    parser.add_argument('--node-name', default='flexarm_replay', metavar='NAME',
                        help='name of the replayer node (default: %(default)s)')
    parser.add_argument('--delay', type=float, default=0.5, metavar='S',
                        help='wall seconds between creating the publishers (and, with '
                             '--wait-for-subscribers or --start-paused, the wait) and the '
                             'first message, for discovery (default: %(default)s)')
    parser.add_argument('--allow-truncated', action='store_true',
                        help='replay what a truncated bag (recorder killed) holds up to the '
                             'cut instead of refusing it')
    parser.add_argument('--write-params', metavar='FILE',
                        help="write the ROS parameter file of the bag's recorded scenario "
                             '(plant, observer, controller, monitor) and exit')
    parser.add_argument('--domain-id', type=int, metavar='N',
                        help="ROS_DOMAIN_ID (default: the environment's)")
    parser.add_argument('--quiet', action='store_true', help='no notes or warnings on stderr')
    return parser


def _error(message):
    sys.stderr.write(f'{PROG}: error: {message}\n')
    sys.stderr.flush()


class _Notes:
    """Notes and warnings on stderr unless quiet."""

    def __init__(self, quiet):
        self.quiet = quiet

    def note(self, text):
        """Write a note."""
        if not self.quiet:
            sys.stderr.write(f'{PROG}: {text}\n')
            sys.stderr.flush()

    def warn(self, text):
        """Write a warning."""
        self.note(f'warning: {text}')


class _Interrupted(Exception):
    def __init__(self, signum):
        super().__init__(f'interrupted by {signal.Signals(signum).name}')
        self.signum = signum


def _interrupt_on_signals():
    """Make the first SIGINT/SIGTERM raise :class:`_Interrupted`, ignore later ones."""
    seen = []

    def handler(signum, frame):
        if not seen:
            seen.append(signum)
            raise _Interrupted(signum)
    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}


def _check_args(args):
    for name in ('rate', 'start', 'delay', 'clock_period'):
        value = getattr(args, name)
        if not value == value or value in (float('inf'), float('-inf')) or value < 0:
            option = '--' + name.replace('_', '-')
            raise ReplayError(f'{option}: expected a finite number >= 0, got {value!r}')
    from rclpy.exceptions import InvalidNodeNameException
    from rclpy.validate_node_name import validate_node_name
    try:
        validate_node_name(args.node_name)
    except InvalidNodeNameException:
        raise ReplayError(f'--node-name: {args.node_name!r} is not a valid node name (letters, '
                          f'digits and _, not starting with a digit)') from None
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ReplayError(f'--domain-id: expected 0..232, got {args.domain_id}')


def scenario_of_bag(reader):
    """
    Read the scenario a bag was recorded from (its ``flexarm`` metadata record).

    Parameters
    ----------
    reader : flexarm_ros.bag.BagReader
        The open bag.

    Returns
    -------
    flexarm_ros.core.scenario.Scenario

    Raises
    ------
    ReplayError
        If the bag has no scenario, or it does not validate.

    """
    from flexarm_ros.core.scenario import scenario_from_dict, ScenarioError
    from flexarm_ros.core.yamlsafe import safe_load
    text = reader.metadata('flexarm').get('scenario')
    if not text:
        raise ReplayError('the bag has no recorded scenario (no flexarm metadata record); '
                          'write the parameter file from the scenario instead')
    try:
        return scenario_from_dict(safe_load(text, source='the bag metadata'),
                                  source='the bag metadata')
    except (ScenarioError, yaml.YAMLError, ValueError) as exc:
        raise ReplayError(f'recorded scenario: {exc}') from None


def write_bag_params(reader, path, namespace=None):
    """
    Write the parameter file that re-runs a bag's nodes with the recorded settings.

    Parameters
    ----------
    reader : flexarm_ros.bag.BagReader
        The open bag.
    path : str
        The YAML file to write.
    namespace : str, optional
        Namespace of the nodes; default the recorded one (else ``flexarm``).

    Returns
    -------
    str
        The path written.

    Raises
    ------
    ReplayError
        Without a usable recorded scenario.
    OSError
        If the file cannot be written.

    """
    from flexarm_ros.nodes.common import NAMESPACE, scenario_parameters, write_params_file
    from flexarm_ros.replay import recorded_namespace
    scenario = scenario_of_bag(reader)
    if namespace is None:
        namespace = recorded_namespace(reader.topics, reader.metadata('flexarm')) or NAMESPACE
    return write_params_file(path, scenario_parameters(scenario), namespace)


def _write_params(args, reader, notes):
    from flexarm_ros.replay import parse_namespace
    namespace = parse_namespace(args.namespace)[1] if args.namespace else None
    try:
        path = write_bag_params(reader, args.write_params, namespace)
    except OSError as exc:
        _error(f'cannot write {args.write_params}: {exc}')
        return 1
    notes.note(f'wrote {path}')
    return 0


def _with_hint(exc):
    text = str(exc)
    return text if 'mcap recover' in text else f'{text}; {RECOVER_HINT}'


def _replay(args, reader, notes):
    """Initialize ROS, replay, shut down; return the exit status."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from flexarm_ros.contract.dds import use_dds_profile
    from flexarm_ros.replay import format_result, Replayer

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    use_dds_profile()  # the suite's transport settings, before the first participant
    context = Context()
    # args: not sys.argv, whose OLD:=NEW would read as a (deprecated) ROS remapping
    kwargs = {'args': [PROG], 'context': context,
              'signal_handler_options': SignalHandlerOptions.NO}
    if args.domain_id is not None:
        kwargs['domain_id'] = args.domain_id
    replayer = None
    status = 0
    previous = _interrupt_on_signals()
    try:
        rclpy.init(**kwargs)
        replayer = Replayer(reader, context=context, rate=args.rate, start=args.start,
                            topics=args.topics, loop=args.loop, namespace=args.namespace,
                            clock=not args.no_clock, clock_period=args.clock_period,
                            node_name=args.node_name, warn=notes.warn)
        what = ', '.join(sorted(replayer.publishers)) or 'only the clock'
        notes.note(f"replaying {args.bag} at {'full speed' if args.rate == 0 else args.rate}"
                   f"{' in a loop' if args.loop else ''}: {what}"
                   + (' + /clock' if replayer.clock_publisher is not None else ''))
        if replayer.skipped_clock:
            notes.note('the recorded /clock is replaced by the clock synthesized from the log '
                       'times (--no-clock replays it as recorded)')
        if args.wait_for_subscribers:
            notes.note('waiting for a subscriber on every replayed topic')
            replayer.wait_for_subscribers()
        if args.start_paused:
            notes.note(f'paused: call {replayer.node.get_fully_qualified_name()}/resume '
                       f'(std_srvs/srv/Trigger) to start')
            replayer.wait_for_resume()
        if args.delay > 0:
            time.sleep(args.delay)
        try:
            result = replayer.run()
        except BagError as exc:
            _print_partial(replayer, args, format_result)
            _error(_with_hint(exc))
            return 2
        sys.stdout.write(format_result(result, args.bag) + '\n')
        sys.stdout.flush()
    except _Interrupted as exc:
        _print_partial(replayer, args, format_result)
        _error(str(exc))
        status = 128 + int(exc.signum)
    except KeyboardInterrupt:
        _print_partial(replayer, args, format_result)
        _error('interrupted')
        status = 128 + int(signal.SIGINT)
    except (ReplayError, BagError) as exc:
        _error(str(exc))
        status = 2
    except RuntimeError as exc:  # rclpy's RCLError and the like
        _error(f'ROS failure: {exc}')
        status = 1
    finally:
        try:
            if replayer is not None:
                replayer.close()
            rclpy.try_shutdown(context=context)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return status


def _print_partial(replayer, args, format_result):
    result = getattr(replayer, 'last_result', None) if replayer is not None else None
    if result is not None and (result.total or result.clock_messages):
        sys.stdout.write(format_result(result, args.bag) + '\n')
        sys.stdout.flush()


def main(argv=None):
    """
    Run ``flexarm-replay``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit status: 0 ok, 1 failure, 2 bad arguments or bag, 128 + signal
        number when interrupted.

    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed usage and the error
        return exc.code if isinstance(exc.code, int) else 2
    notes = _Notes(args.quiet)
    try:
        _check_args(args)
        if args.namespace:
            from flexarm_ros.replay import parse_namespace
            parse_namespace(args.namespace)
        reader = open_bag(args.bag, allow_truncated=args.allow_truncated)
    except (ReplayError, BagError) as exc:
        _error(str(exc))
        return 2
    try:
        if args.write_params:
            try:
                return _write_params(args, reader, notes)
            except ReplayError as exc:
                _error(str(exc))
                return 2
        return _replay(args, reader, notes)
    finally:
        reader.close()


if __name__ == '__main__':
    sys.exit(main())
