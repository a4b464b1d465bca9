"""
``flexarm-plot``: the paper's figures from a recording.

Examples::

    flexarm-plot run.mcap --out figs/
    flexarm-plot rosbag2_dir/ --out figs/ --name fault --formats png
    flexarm-plot run.mcap --animate run.gif --start 9 --end 14 --fps 15 --speed 0.5

Reads the bag (a ``.mcap`` file or a rosbag2 directory) with
:func:`~flexarm_ros.bag.series.series_from_bag` and writes, with
:func:`~flexarm_ros.plotting.plot_run`, ``<out>/<name>_<figure>.<format>``
for the figures of Gaz et al. (CDC 2022): ``states`` (Fig. 2, actual and
estimated), ``outputs`` (Fig. 3), ``monitor`` (Figs. 4, 6, 8: epsilon with
its threshold and the flag), ``torques`` (Figs. 5, 7) and, for a bag with
the residual detector's output, ``residual`` (``d_hat`` with the thresholds,
the true disturbance when ``sim/applied_torque`` is recorded, the residual
flag), with the event
windows of ``sim/events`` shaded. A figure whose topics are all missing from
the bag is skipped with a note; lines whose topics are missing are left out.

``--animate FILE`` (``.gif``, or ``.mp4`` with the ``imageio-ffmpeg``
package) writes instead, or as well with ``--out``, an animation of the arm,
true and estimated, beside epsilon and the flag
(:func:`~flexarm_ros.animation.animate_run`), for ``--start`` to ``--end``
of the run at ``--fps`` frames per second, ``--speed`` seconds of the run
per second, with a progress bar on stderr. It needs ``sim/state``,
``estimated_state`` and the monitor's outputs in the bag.

Exit status: 0 on success (also when some figures were skipped), 2 on a bad
bag or bad arguments (``flexarm-plot: error: <message>``), 1 when a file could
not be written.
"""

import argparse
import os
import sys

import numpy as np

from flexarm_ros.cli.output import write_figures
from flexarm_ros.core.model import output_matrix
from flexarm_ros.core.params import load_config, model_params
from flexarm_ros.plotting import FIGURES

__all__ = ['PROG', 'SOURCES', 'build_parser', 'main', 'plot_recording']

PROG = 'flexarm-plot'
#: The topics each figure is drawn from (relative to the namespace), for the notes.
SOURCES = {
    'states': 'sim/state, estimated_state',
    'outputs': 'encoders, tip_deflection[/stamped]',
    'monitor': 'monitor/stamped or monitor/epsilon and monitor/flag',
    'torques': 'torque_command, sim/applied_torque',
    'residual': 'monitor/disturbance',
}


def build_parser():
    """Build the argument parser of ``flexarm-plot``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Write the paper's figures (states, outputs, monitor, torques) of a "
                    'Flexarm recording (MCAP file or rosbag2 directory).')
    parser.add_argument('bag', help='a .mcap file or a rosbag2 directory')
    parser.add_argument('--out', metavar='DIR',
                        help='directory of the figures (created if missing)')
    parser.add_argument('--name', metavar='NAME',
                        help="file name prefix (default: the recorded scenario's name, else "
                             'the bag name)')
    parser.add_argument('--formats', default='png,svg', metavar='LIST',
                        help='comma-separated formats (default: %(default)s)')
    parser.add_argument('--namespace', metavar='NS',
                        help='namespace of the arm in the bag (default: the one with encoders)')
    parser.add_argument('--allow-truncated', action='store_true',
                        help='read a bag cut off without its summary up to the cut')
    parser.add_argument('--quiet', action='store_true', help='no notes on stderr')
    anim = parser.add_argument_group('animation')
    anim.add_argument('--animate', metavar='FILE',
                      help='write an animation of the arm and the monitor (.gif, or .mp4 '
                           'with imageio-ffmpeg)')
    anim.add_argument('--fps', type=float, default=25.0,
                      help='animation frames per second (default: %(default)s)')
    anim.add_argument('--speed', type=float, default=1.0,
                      help='seconds of the run per second of animation (default: %(default)s)')
    anim.add_argument('--start', type=float, help='start of the animated window [s]')
    anim.add_argument('--end', type=float, help='end of the animated window [s]')
    anim.add_argument('--dpi', type=int, default=80,
                      help='animation pixels per inch; frames are 8 x 4 inches '
                           '(default: %(default)s)')
    return parser


def plot_recording(recording, out_dir, name=None, formats=('png', 'svg')):
    """
    Write the figures of a recording.

    Parameters
    ----------
    recording : flexarm_ros.bag.series.RecordedRun
        The bag read back.
    out_dir : str or os.PathLike
        Directory of the figures.
    name : str, optional
        File name prefix; default the scenario's name, else the bag's.
    formats : sequence of str
        matplotlib formats.

    Returns
    -------
    paths : list of str
        The files written.
    skipped : list of str
        The figures not drawn (none of their series is in the bag).

    Raises
    ------
    ValueError
        On an unknown format.

    """
    from flexarm_ros.plotting import plot_run
    rec = recording
    scenario = rec.scenario
    if name is None:
        name = scenario.name if scenario is not None else os.path.splitext(
            os.path.basename(os.path.normpath(rec.path)))[0]
    threshold, model = _settings(rec)
    series = dict(rec.series)
    if 'xhat' in series:
        series['yhat'] = np.asarray(series['xhat'])[:, :4] @ np.asarray(output_matrix(model)).T
    # Rendered next to the target and moved in: each file whole or not at all.
    residual = (scenario.monitor.residual_threshold if scenario is not None
                else load_config()['monitor']['residual_threshold'])
    paths = write_figures(out_dir, lambda tmp: plot_run(series, rec.events, tmp, name,
                                                        formats=formats, threshold=threshold,
                                                        residual_threshold=residual))
    drawn = {os.path.basename(p)[len(name) + 1:].rsplit('.', 1)[0] for p in paths}
    return paths, [fig for fig in FIGURES if fig not in drawn]


def _supported_formats():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    return set(FigureCanvasAgg(Figure()).get_supported_filetypes())


def _error(message):
    sys.stderr.write(f'{PROG}: error: {message}\n')


def main(argv=None):
    """
    Run ``flexarm-plot``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit status: 0 ok, 1 a file could not be written, 2 bad input.

    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    if args.out is None and args.animate is None:
        _error('expected --out DIR, --animate FILE or both')
        return 2
    formats = tuple(f.strip().lower() for f in args.formats.split(',') if f.strip())
    if not formats:
        _error(f'--formats: expected a comma-separated list, got {args.formats!r}')
        return 2
    supported = _supported_formats()
    unknown = [f for f in formats if f not in supported]
    if unknown:
        _error(f'--formats: unknown format {unknown[0]!r} (expected some of '
               f"{', '.join(sorted(supported))})")
        return 2
    if args.out is not None and os.path.exists(args.out) and not os.path.isdir(args.out):
        _error(f'--out: {args.out!r} exists and is not a directory')
        return 2
    if args.name is not None and (not args.name.strip() or os.sep in args.name):
        _error(f'--name: expected a file name prefix, got {args.name!r}')
        return 2
    try:
        from flexarm_ros.bag import BagError, open_bag
        from flexarm_ros.bag.series import series_from_bag
    except ImportError as exc:
        _error(f'reading bags needs the ROS 2 Python packages: {exc}')
        return 2

    def note(text):
        if not args.quiet:
            sys.stderr.write(f'{PROG}: {text}\n')

    try:
        with open_bag(args.bag, allow_truncated=args.allow_truncated) as reader:
            recording = series_from_bag(reader, args.namespace)
    except BagError as exc:
        _error(' '.join(str(exc).split()))
        return 2
    for text in recording.notes:
        note(text)
    if args.animate is not None:
        status = _animate(recording, args, note)
        if status or args.out is None:
            return status
    try:
        paths, skipped = plot_recording(recording, args.out, args.name, formats)
    except ValueError as exc:
        _error(str(exc))
        return 2
    except OSError as exc:
        _error(f'cannot write the figures: {exc}')
        return 1
    ns = recording.namespace or '/'
    for fig in skipped:
        note(f'{fig} figure skipped: the bag has none of its topics ({SOURCES[fig]} '
             f'in {ns})')
    note(f'wrote {len(paths)} files to {args.out}')
    for path in paths:
        sys.stdout.write(path + '\n')
    return 0


def _settings(recording):
    scenario = recording.scenario
    if scenario is not None:
        return scenario.monitor.threshold, scenario.model
    return float(load_config()['monitor']['threshold']), model_params()


def _animate(recording, args, note):
    """Write the animation of ``--animate``; return the exit status."""
    from flexarm_ros.animation import animate_run, AnimationError
    from flexarm_ros.cli.output import write_atomic
    threshold, model = _settings(recording)
    show = None if args.quiet or not sys.stderr.isatty() else sys.stderr

    def progress(fraction):
        if show is not None:
            bar = int(round(30 * fraction))
            show.write(f'\r{PROG}: [{"#" * bar}{"." * (30 - bar)}] {100 * fraction:5.1f} %')
            show.flush()

    frames = []
    try:
        write_atomic(args.animate, lambda tmp: frames.append(animate_run(
            recording.series, recording.events, tmp, model, threshold, args.fps, args.speed,
            args.start, args.end, args.dpi, progress)))
    except AnimationError as exc:
        _error(f'--animate: {exc}')
        return 2
    except OSError as exc:
        _error(f'cannot write the animation: {exc}')
        return 1
    finally:
        if show is not None:
            show.write('\n')
    note(f'wrote {frames[0]} frames to {args.animate}')
    sys.stdout.write(args.animate + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
