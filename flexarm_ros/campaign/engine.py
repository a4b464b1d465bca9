"""
Running a campaign on Dask distributed: a local cluster or an existing scheduler.

Dask does the scheduling, the retries and the spreading over machines (we do
not write a scheduler): each run is one task, :func:`~flexarm_ros.campaign.runs.run_one`
on a worker. A worker that dies takes its tasks with it and the scheduler
gives them to another worker (``distributed.scheduler.allowed-failures``
times, then the run is reported failed). The client writes each result to
``DIR/runs/RUN_ID.json`` (a temporary file renamed into place) as soon as it
arrives, so a campaign that is stopped, or whose client dies, is resumed by
running it again: runs already in ``DIR/runs`` are not redone. At the end
the results become two tables in Parquet (pyarrow): ``runs.parquet``, one row
per run at the scenario's monitor settings, and ``grid.parquet``, one row per
run and (threshold, dwell) of the detector grid; ``--csv`` adds both as CSV.
"""

import json
import os
import sys
import time

from flexarm_ros.cli.output import write_atomic

__all__ = ['CampaignResult', 'done_runs', 'load_results', 'run_campaign', 'write_tables']

RUNS_DIR = 'runs'


class CampaignResult:
    """What :func:`run_campaign` did: counts, wall time, failures and the table paths."""

    def __init__(self, total, skipped, done, failed, wall, workers, tables):
        self.total = total
        self.skipped = skipped
        self.done = done
        self.failed = failed
        self.wall = wall
        self.workers = workers
        self.tables = tables

    def as_dict(self):
        """Plain dict (for JSON)."""
        return dict(vars(self))


def _run_path(out_dir, run_id):
    return os.path.join(out_dir, RUNS_DIR, f'{run_id}.json')


def done_runs(out_dir):
    """Ids of the runs whose results are in ``out_dir`` already."""
    folder = os.path.join(out_dir, RUNS_DIR)
    if not os.path.isdir(folder):
        return set()
    # a result being written is a hidden temporary file (cli.output.write_atomic)
    return {name[:-5] for name in os.listdir(folder)
            if name.endswith('.json') and not name.startswith('.')}


def _write_result(out_dir, run_id, result):
    def write(tmp):
        with open(tmp, 'w', encoding='utf-8') as stream:
            json.dump(result, stream, allow_nan=True)
    write_atomic(_run_path(out_dir, run_id), write)


class _Progress:
    """A one-line progress bar with ETA on a stream (a terminal or a log)."""

    def __init__(self, total, stream=sys.stderr, width=30):
        self.total = max(1, total)
        self.stream = stream
        self.width = width
        self.start = time.monotonic()
        self.last = 0.0
        self.tty = getattr(stream, 'isatty', lambda: False)()

    def update(self, done, failed=0, force=False):
        now = time.monotonic()
        if not force and now - self.last < (0.2 if self.tty else 5.0):
            return
        self.last = now
        frac = done / self.total
        elapsed = now - self.start
        eta = elapsed / frac - elapsed if frac > 0 else float('nan')
        bar = '#' * int(self.width * frac)
        text = (f'[{bar:<{self.width}}] {done}/{self.total} runs  {elapsed:6.1f} s  '
                f'ETA {eta:6.1f} s' + (f'  failed {failed}' if failed else ''))
        self.stream.write(('\r' if self.tty else '') + text + ('' if self.tty else '\n'))
        self.stream.flush()

    def close(self):
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()


#: Dask's setting of how a nanny starts its worker process.
_MP_METHOD = 'distributed.worker.multiprocessing-method'
#: What the worker processes of a local cluster import before they are forked.
WORKER_PRELOAD = ['distributed', 'numpy', 'flexarm_ros.campaign.runs']


def _worker_start_method():
    """
    Have the local cluster fork its workers from a preloaded server, where that is possible.

    Dask starts a worker process with multiprocessing's ``spawn`` by default: a
    new interpreter that imports distributed, then numba and the numeric core
    for its first run (1.9 core-s a worker here). With ``forkserver`` (Linux,
    macOS) one server imports :data:`WORKER_PRELOAD` once per client process and
    forks each worker from it, so the workers of later clusters and the
    replacements of dead ones start at once. Returns the config context to
    make the cluster in, and whether it forks; a method the user configured for
    Dask is kept.
    """
    import multiprocessing

    import dask
    from distributed.utils import get_mp_context
    if (dask.config.get(_MP_METHOD) != 'spawn'
            or 'forkserver' not in multiprocessing.get_all_start_methods()):
        return dask.config.set({}), False
    context = dask.config.set({_MP_METHOD: 'forkserver'})
    get_mp_context().set_forkserver_preload(WORKER_PRELOAD)  # after Dask's own (its list)
    return context, True


def _client(workers, scheduler, threads_per_worker=1):
    """Make a Dask client: on ``scheduler`` if given, else on a new LocalCluster."""
    from distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler, timeout='30s'), None
    # No dashboard; the scheduler's HTTP server (health, metrics) on a free port: its
    # default, 8787, made every campaign after the first on a machine warn "Port 8787 is
    # already in use".
    # A nanny writes its "pre-spawn" variables (OMP_NUM_THREADS=1, PYTHONHASHSEED, ...)
    # into this process's environment before it starts a worker: they stayed there, in
    # every process started here later (node processes that no longer matched the fork
    # server's settings were executed instead). The environment is put back once the
    # workers run. A forked worker gets them from the forkserver, which started with
    # them, so the nannies' restarts need not write them again.
    environ = dict(os.environ)
    context, forks = _worker_start_method()
    try:
        with context:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=threads_per_worker,
                                   processes=True, dashboard_address=None, silence_logs=40,
                                   scheduler_kwargs={'dashboard_address': ':0'})
    finally:
        os.environ.clear()
        os.environ.update(environ)
    if forks:
        for nanny in cluster.workers.values():
            nanny.pre_spawn_env = {}
    return Client(cluster), cluster


def run_campaign(spec, runs, out_dir, workers=None, scheduler=None, csv=False,
                 stream=sys.stderr, retries=2, client=None):
    """
    Run every run of ``runs`` not yet in ``out_dir`` and write the tables.

    Parameters
    ----------
    spec : CampaignSpec
        The validated spec (its detector grid and attribution window).
    runs : list
        ``(run_id, scenario dict, facts)`` from :func:`~flexarm_ros.campaign.spec.expand`.
    out_dir : str
        The campaign directory (made if missing).
    workers : int, optional
        Local cluster size (default: the CPUs of this machine).
    scheduler : str, optional
        Address of an existing scheduler (``tcp://HOST:PORT``).
    csv : bool
        Also write the tables as CSV.
    stream : file-like
        Where the progress bar goes (None: no progress).
    retries : int
        Extra attempts of a run whose task raised (a dead worker is retried by
        the scheduler itself).
    client : distributed.Client, optional
        Use this client (tests, notebooks) instead of making one.

    """
    from distributed import as_completed
    from flexarm_ros.campaign.runs import run_one
    os.makedirs(os.path.join(out_dir, RUNS_DIR), exist_ok=True)
    with open(os.path.join(out_dir, 'spec.json'), 'w', encoding='utf-8') as fh:
        json.dump(spec.model_dump(mode='json'), fh, indent=2)
    have = done_runs(out_dir)
    todo = [r for r in runs if r[0] not in have]
    start = time.monotonic()
    failed = []
    own = client is None
    cluster = None
    n_workers = 0
    if todo:
        if own:
            client, cluster = _client(workers or os.cpu_count() or 1, scheduler)
        try:
            n_workers = len(client.scheduler_info().get('workers', {}))
            thr = list(spec.detector.threshold)
            dwell = list(spec.detector.dwell)
            res = (None if spec.residual is None
                   else (list(spec.residual.scale), list(spec.residual.dwell)))
            futures = {}
            for run_id, data, facts in todo:
                fut = client.submit(run_one, run_id, data, thr, dwell, spec.attribution_window,
                                    facts, res, key=f'flexarm-run-{spec.name}-{run_id}',
                                    retries=retries, pure=False)
                futures[fut] = run_id
            progress = _Progress(len(runs), stream) if stream is not None else None
            done = len(runs) - len(todo)
            for fut in as_completed(futures):
                run_id = futures[fut]
                try:
                    _write_result(out_dir, run_id, fut.result())
                    done += 1
                except Exception as exc:  # noqa: B902 - a failed run is reported, not fatal
                    failed.append((run_id, f'{type(exc).__name__}: {exc}'))
                fut.release()
                if progress:
                    progress.update(done, len(failed))
            if progress:
                progress.update(done, len(failed), force=True)
                progress.close()
        finally:
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
    wall = time.monotonic() - start
    tables = write_tables(out_dir, [r[0] for r in runs], csv=csv)
    return CampaignResult(len(runs), len(runs) - len(todo), len(todo) - len(failed), failed,
                          wall, n_workers, tables)


def load_results(out_dir, run_ids=None):
    """Read the results of ``out_dir/runs`` (those of ``run_ids`` if given) as dicts."""
    done = done_runs(out_dir)
    ids = sorted(done) if run_ids is None else [r for r in run_ids if r in done]
    out = []
    for run_id in ids:
        with open(_run_path(out_dir, run_id), 'r', encoding='utf-8') as stream:
            out.append(json.load(stream))
    return out


def write_tables(out_dir, run_ids=None, csv=False):
    """Write ``runs.parquet`` and ``grid.parquet`` (and CSV); returns their paths."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq
    results = load_results(out_dir, run_ids)
    rows = [r['run'] for r in results]
    grid = [g for r in results for g in r['grid']]
    paths = {}
    for name, data in (('runs', rows), ('grid', grid)):
        # one schema for rows of different columns (the detectors' grid rows differ;
        # from_pylist would take the first row's keys only): missing values are nulls
        keys = list(dict.fromkeys(k for row in data for k in row))
        table = pa.Table.from_pylist([{k: row.get(k) for k in keys} for row in data]) \
            if data else pa.table({})
        path = os.path.join(out_dir, f'{name}.parquet')
        write_atomic(path, lambda tmp, table=table: pq.write_table(table, tmp))
        paths[name] = path
        if csv:
            cpath = os.path.join(out_dir, f'{name}.csv')
            write_atomic(cpath, lambda tmp, table=table: pacsv.write_csv(table, tmp))
            paths[f'{name}_csv'] = cpath
    return paths
