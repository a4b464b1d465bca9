"""
``flexarm-campaign``: detector campaigns of many runs on Dask, and their report.

Examples::

    flexarm-campaign config/campaigns/paper_detector.yaml --out study/
    flexarm-campaign SPEC --out study/ --workers 2 --csv
    flexarm-campaign SPEC --out study/ --scheduler tcp://10.0.0.5:8786
    flexarm-campaign report study/

The first form validates the spec and every run's scenario before any run
starts (exit 2 on a bad spec, the message naming the key), then runs what is
not yet in ``--out`` (a campaign stopped half-way is resumed by the same
command) on a local Dask cluster of ``--workers`` processes, or on the
cluster of ``--scheduler``, with a progress bar on stderr. ``report DIR``
writes ``DIR/report/`` (``report.md``, ROC and delay figures, the worst
runs as scenario files). Exit status: 0 on success, 1 when some runs failed,
2 on bad arguments.
"""

import argparse
import os
import sys

__all__ = ['build_parser', 'main', 'PROG']

PROG = 'flexarm-campaign'


def _error(text):
    sys.stderr.write(f'{PROG}: error: {text}\n')


def build_parser():
    """Build the argument parser (``SPEC --out DIR`` or ``report DIR``)."""
    parser = argparse.ArgumentParser(
        prog=PROG, description='Run a detector campaign (many offline runs drawn from a '
                               'spec) on Dask distributed, or write its report.')
    parser.add_argument('spec', help="a campaign spec (YAML), or 'report'")
    parser.add_argument('directory', nargs='?', help='with report: the campaign directory')
    parser.add_argument('--out', help='campaign directory (results, tables)')
    parser.add_argument('--workers', type=int, default=None,
                        help='local cluster worker processes (default: the CPU count)')
    parser.add_argument('--scheduler', help='address of an existing Dask scheduler '
                                            '(tcp://HOST:PORT) instead of a local cluster')
    parser.add_argument('--csv', action='store_true', help='also write the tables as CSV')
    parser.add_argument('--runs', type=int, default=None,
                        help='only the first N runs of the spec (a quick look)')
    parser.add_argument('--threshold', type=float, default=0.05,
                        help='report: monitor threshold of the delay figures (default 0.05)')
    parser.add_argument('--dwell', type=float, default=1.5,
                        help='report: monitor dwell of the delay figures [s] (default 1.5)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    return parser


def _report(args):
    from flexarm_ros.campaign.report import write_report
    if not args.directory or not os.path.isdir(args.directory):
        _error(f'report: expected a campaign directory, got {args.directory!r}')
        return 2
    try:
        path, figures = write_report(args.directory, (args.threshold, args.dwell))
    except (FileNotFoundError, ValueError, KeyError) as exc:
        _error(f'report: {exc}')
        return 2
    print(f'report written to {os.path.join(path, "report.md")} '
          f'({len(figures)} figures)')
    return 0


def main(argv=None):
    """Entry point of ``flexarm-campaign``."""
    args = build_parser().parse_args(argv)
    if args.spec == 'report':
        return _report(args)
    if args.directory:
        _error(f'unexpected argument {args.directory!r} (did you mean --out?)')
        return 2
    if not args.out:
        _error('--out DIR is required')
        return 2
    if args.workers is not None and args.workers < 1:
        _error(f'--workers: expected at least 1, got {args.workers}')
        return 2
    if args.runs is not None and args.runs < 1:
        _error(f'--runs: expected at least 1, got {args.runs}')
        return 2
    from flexarm_ros.campaign.engine import run_campaign
    from flexarm_ros.campaign.spec import check_runs, expand, load_spec, SpecError
    try:
        spec, base = load_spec(args.spec)
        runs = expand(spec, base)
        if args.runs is not None:
            runs = runs[:args.runs]
        check_runs(runs)
    except SpecError as exc:
        _error(str(exc))
        return 2
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as exc:
        _error(f'--out: {exc}')
        return 2
    result = run_campaign(spec, runs, args.out, workers=args.workers,
                          scheduler=args.scheduler, csv=args.csv,
                          stream=None if args.quiet else sys.stderr)
    print(f'{result.total} runs: {result.done} run now, {result.skipped} already in '
          f'{args.out}, {len(result.failed)} failed; {result.wall:.1f} s on '
          f'{result.workers} workers; tables: {", ".join(result.tables.values())}')
    for run_id, why in result.failed[:20]:
        print(f'  failed: {run_id}: {why}')
    return 1 if result.failed else 0


if __name__ == '__main__':
    sys.exit(main())
