"""Tests of detector campaigns: specs, runs, the Dask engine, the report."""

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
import warnings

import numpy as np
import pyarrow.parquet as pq
import pytest

from flexarm_ros.campaign.engine import done_runs, run_campaign
from flexarm_ros.campaign.report import poisson_rate, roc_points, wilson, write_report
from flexarm_ros.campaign.runs import run_one
from flexarm_ros.campaign.spec import check_runs, expand, load_spec, spec_from_dict, SpecError
from flexarm_ros.cli import campaign as cli
from flexarm_ros.core.monitor import flag_series
from flexarm_ros.core.scenario import scenario_from_dict
from flexarm_ros.core.simulator import Simulation

SPEC = {
    'name': 'tiny', 'base': 'actuator_fault', 'runs': 4, 'seed': 7, 'duration': 6.0,
    'events': {'kinds': {'none': 1, 'actuator_fault': 1, 'collision': 1},
               'start': [3.0, 4.0],
               'collision': {'duration': [0.5, 1.0], 'force': [2.0, 3.0]}},
    'detector': {'threshold': [0.02, 0.05], 'dwell': [0.5, 1.5]},
}


def _spec(**changes):
    data = json.loads(json.dumps(SPEC))
    data.update(changes)
    return spec_from_dict(data)


@pytest.mark.parametrize('change, key', [
    ({'runz': 3}, 'runz: unknown key'),
    ({'runs': 0}, 'runs:'),
    ({'events': {'start': [5.0, 2.0]}}, 'events.start: empty range'),
    ({'events': {'start': [1.0, 60.0]}}, 'events.start: the latest start'),
    ({'events': {'actuator_fault': {'modes': ['melted']}}}, 'events.actuator_fault.modes.0'),
    ({'events': {'actuator_fault': {'efficiency': [0.5, 1.5]}}},
     'events.actuator_fault.efficiency: range'),
    ({'events': {'kinds': {'none': 0}}}, 'events.kinds: weights'),
    ({'detector': {'threshold': []}}, 'detector.threshold:'),
    ({'sensors': {'profiles': ['perfect']}}, 'sensors.profiles: unknown sensor profile'),
    ({'base': 'no_such_scenario'}, 'base:'),
])
def test_bad_specs_name_the_key(change, key):
    data = json.loads(json.dumps(SPEC))
    data.update(change)
    with pytest.raises(SpecError) as info:
        spec_from_dict(data, source='s.yaml')
    assert str(info.value).startswith(key), str(info.value)
    assert str(info.value).endswith('(in s.yaml)')


def test_spec_file_errors(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('name: x\nbase: nominal\nruns: 2\nrunz: 1\n')
    with pytest.raises(SpecError, match=r'^runz: unknown key \(in .*bad.yaml\)'):
        load_spec(str(path))
    with pytest.raises(SpecError, match='not found'):
        load_spec(str(tmp_path / 'missing.yaml'))
    assert cli.main([str(path), '--out', str(tmp_path / 'o')]) == 2
    assert not (tmp_path / 'o').exists()  # nothing runs on a bad spec


def test_expand_is_deterministic_and_each_run_is_a_plain_scenario():
    spec = _spec(runs=30)
    runs = expand(spec, spec.base)
    again = expand(_spec(runs=10), spec.base)
    assert [r[1] for r in runs[:10]] == [r[1] for r in again]  # run i does not depend on N
    check_runs(runs)
    kinds = {r[2]['kind'] for r in runs}
    assert kinds == {'none', 'actuator_fault', 'collision'}
    for _, data, facts in runs:
        sc = scenario_from_dict(data)
        assert sc.duration == 6.0 and sc.sensors.profile == 'realistic'
        assert sc.sensors.seed == facts['noise_seed']
        for ev in sc.events:
            assert 3.0 <= ev.start <= 4.0
        if facts['kind'] == 'collision':
            f = np.hypot(*sc.events[0].force)
            assert 2.0 - 1e-5 <= f <= 3.0 + 1e-5
    other = expand(_spec(runs=10, seed=8), spec.base)
    assert [r[1]['events'] for r in other] != [r[1]['events'] for r in again]


def test_flag_series_reproduces_the_loops_flag():
    sc = scenario_from_dict(expand(_spec(), 'actuator_fault')[1][1])
    series = Simulation.from_scenario(sc).run()
    flag = flag_series(series['t'], series['epsilon'], sc.monitor.threshold, sc.monitor.dwell)
    np.testing.assert_array_equal(flag, series['flag'])
    assert set(np.unique(flag)) <= {1, 2, 3}


def test_one_run_equals_flexarm_sim(tmp_path):
    spec = _spec(runs=2)
    run_id, data, facts = expand(spec, spec.base)[1]
    res = run_one(run_id, data, [0.05], [1.5], spec.attribution_window, facts)
    path = tmp_path / 'run.yaml'
    path.write_text(json.dumps(data))
    out = subprocess.run([sys.executable, '-m', 'flexarm_ros.cli.sim', str(path), '--summary',
                          str(tmp_path / 's.json'), '--quiet'],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / 's.json').read_text())
    assert json.loads(res['run']['flag_switches']) == summary['flag_switches']
    conv = summary['convergence_time']
    assert res['run']['convergence_time'] == (math.nan if conv is None else conv) or \
        (conv is None and math.isnan(res['run']['convergence_time']))
    ev = summary['events'][0] if summary['events'] else None
    assert res['run']['detected'] == bool(ev and ev['detected'])
    if ev and ev['detected']:
        assert res['run']['detection_delay'] == ev['detection_delay']
    assert res['run']['false_alarms'] == summary['false_alarms']['count']
    assert res['run']['rms_estimation_error_max'] == max(summary['rms_estimation_error'])
    assert res['run']['rms_tracking_error_max'] == max(summary['rms_tracking_error'])
    # the grid row of the scenario's own setting is the run's own figures
    assert res['grid'][0]['detected'] == res['run']['detected']
    assert res['grid'][0]['false_alarms'] == res['run']['false_alarms']


def _local_campaign(tmp_path, runs=4, **kwargs):
    spec = _spec(runs=runs)
    out = tmp_path / 'c'
    result = run_campaign(spec, expand(spec, spec.base), str(out), workers=2, stream=None,
                          **kwargs)
    return spec, out, result


def test_local_campaign_is_resumable_and_reproducible(tmp_path):
    spec, out, result = _local_campaign(tmp_path, csv=True)
    assert (result.done, result.skipped, result.failed) == (4, 0, [])
    table = pq.read_table(out / 'runs.parquet').to_pylist()
    grid = pq.read_table(out / 'grid.parquet').to_pylist()
    assert sorted(r['run_id'] for r in table) == [f'tiny-{i:06d}' for i in range(4)]
    assert len(grid) == 4 * 4
    assert (out / 'runs.csv').exists()
    again = run_campaign(spec, expand(spec, spec.base), str(out), workers=1, stream=None)
    assert (again.done, again.skipped) == (0, 4)  # nothing redone
    os.remove(out / 'runs' / 'tiny-000002.json')
    third = run_campaign(spec, expand(spec, spec.base), str(out), workers=1, stream=None)
    assert (third.done, third.skipped) == (1, 3)
    table2 = pq.read_table(out / 'runs.parquet').to_pylist()
    key = sorted(table, key=lambda r: r['run_id'])
    key2 = sorted(table2, key=lambda r: r['run_id'])
    drop = ('wall_seconds',)  # NaN != NaN: the rows are compared as JSON text
    as_text = [json.dumps({k: v for k, v in r.items() if k not in drop}, sort_keys=True)
               for r in key]
    as_text2 = [json.dumps({k: v for k, v in r.items() if k not in drop}, sort_keys=True)
                for r in key2]
    assert as_text == as_text2
    rep, figures = write_report(str(out))
    text = open(os.path.join(rep, 'report.md'), encoding='utf-8').read()
    assert '| 0.05 **(paper)** | 1.5 |' in text
    assert all(os.path.getsize(f) > 1000 for f in figures)


def test_roc_counts_and_intervals():
    grid = [
        {'threshold': 0.05, 'dwell': 1.5, 'kind': 'collision', 'converged': True,
         'convergence_time': 1.0, 'event_start': 5.0, 'detected': True, 'detection_delay': 1.2,
         'false_alarms': 0, 'nominal_seconds': 1800.0},
        {'threshold': 0.05, 'dwell': 1.5, 'kind': 'actuator_fault', 'converged': True,
         'convergence_time': 1.0, 'event_start': 5.0, 'detected': False,
         'detection_delay': math.nan, 'false_alarms': 1, 'nominal_seconds': 1800.0},
        {'threshold': 0.05, 'dwell': 1.5, 'kind': 'collision', 'converged': True,
         'convergence_time': 6.0, 'event_start': 5.0, 'detected': False,
         'detection_delay': math.nan, 'false_alarms': 0, 'nominal_seconds': 0.0},
    ]
    (p,) = roc_points(grid)
    assert (p['events'], p['detected'], p['false_alarms']) == (2, 1, 1)  # 3rd: before conv.
    assert p['detection_rate'] == 0.5 and p['false_alarms_per_hour'] == pytest.approx(1.0)
    lo, hi = wilson(1, 2)
    assert lo < 0.5 < hi
    lo, hi = poisson_rate(0, 2.0)
    assert lo == 0.0 and hi == pytest.approx(-math.log(0.025) / 2.0, rel=1e-6)
    # the exact (Garwood) bounds of k = 3 counts in 2 h, checked against the Poisson
    # distribution itself: P(X >= 3; lo) = P(X <= 3; hi) = 2.5 %
    lo, hi = poisson_rate(3, 2.0)

    def cdf(k, mean):
        return sum(math.exp(-mean) * mean ** i / math.factorial(i) for i in range(k + 1))
    assert 1 - cdf(2, 2.0 * lo) == pytest.approx(0.025, rel=1e-9)
    assert cdf(3, 2.0 * hi) == pytest.approx(0.025, rel=1e-9)
    # the Wilson bounds solve |p - k/n| = z sqrt(p (1 - p) / n), z the 97.5 % normal quantile
    z = 1.959963984540054
    for bound in wilson(1, 2):
        assert abs(bound - 0.5) == pytest.approx(z * math.sqrt(bound * (1 - bound) / 2))


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def test_scheduler_and_killed_worker_lose_no_run(tmp_path):
    port = _free_port()
    env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES='5')
    sched = subprocess.Popen([sys.executable, '-m', 'distributed.cli.dask_scheduler',
                              '--host', '127.0.0.1', '--port', str(port),
                              '--dashboard-address', ':0'], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = []

    def worker():
        return subprocess.Popen([sys.executable, '-m', 'distributed.cli.dask_worker',
                                 f'tcp://127.0.0.1:{port}', '--nthreads', '1',
                                 '--nworkers', '1', '--no-nanny'], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        workers = [worker(), worker()]
        spec = _spec(runs=8, duration=12.0)
        out = tmp_path / 'c'
        from distributed import Client
        client = Client(f'tcp://127.0.0.1:{port}', timeout='60s')
        client.wait_for_workers(2, timeout=120)
        killed = []
        pids = client.run(os.getpid)  # worker address -> pid (no nanny: the process itself)

        def kill_one():
            # once a first result is in, kill a worker while it is running a campaign run
            while time.monotonic() < deadline and not killed:
                busy = {addr: keys for addr, keys in client.processing().items() if keys}
                if done_runs(str(out)) and busy:
                    addr, keys = next(iter(busy.items()))
                    os.kill(pids[addr], signal.SIGKILL)
                    killed.append(list(keys))
                    workers.append(worker())  # a replacement joins
                    return
                time.sleep(0.02)

        import threading
        deadline = time.monotonic() + 300
        thread = threading.Thread(target=kill_one, daemon=True)
        thread.start()
        result = run_campaign(spec, expand(spec, spec.base), str(out), stream=None,
                              client=client)
        thread.join(10)
        client.close()
        assert killed and killed[0], 'no worker was killed while running a campaign run'
        assert result.failed == []
        table = pq.read_table(out / 'runs.parquet').to_pylist()
        ids = [r['run_id'] for r in table]
        assert sorted(ids) == [f'tiny-{i:06d}' for i in range(8)]  # every run exactly once
    finally:
        for proc in workers + [sched]:
            proc.kill()
            proc.wait()


def _worker_parent():
    """In a worker: its parent's pid and command line."""
    with open(f'/proc/{os.getppid()}/cmdline', 'rb') as stream:
        return os.getppid(), stream.read().replace(b'\0', b' ').decode()


def _worker_env(name):
    return os.environ.get(name)


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='reads /proc')
def test_local_workers_are_forked_from_a_preloaded_server():
    from flexarm_ros.campaign.engine import _client, WORKER_PRELOAD
    parents = []
    environ = dict(os.environ)
    for _ in range(2):  # the second cluster's worker comes from the same server
        client, cluster = _client(1, None)
        try:
            parents.append(client.submit(_worker_parent, pure=False).result(timeout=120))
            # the nanny's variables are the worker's, not this process's
            assert client.submit(_worker_env, 'OMP_NUM_THREADS', pure=False).result() == '1'
            assert dict(os.environ) == environ
        finally:
            client.close()
            cluster.close()
    (pid, command), (pid2, _) = parents
    assert pid != os.getpid() and pid == pid2  # not spawned by this process: forked
    assert 'forkserver' in command, command
    assert 'flexarm_ros.campaign.runs' in WORKER_PRELOAD


def test_cli_runs_and_reports(tmp_path, capsys):
    spec_path = tmp_path / 'spec.yaml'
    spec_path.write_text(json.dumps(dict(SPEC, runs=2)))
    out = tmp_path / 'c'
    # port 8787 (the scheduler's default HTTP port) taken, as by another campaign
    with socket.socket() as taken, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        try:
            taken.bind(('', 8787))
            taken.listen()
        except OSError:
            pass  # taken already
        assert cli.main([str(spec_path), '--out', str(out), '--workers', '1', '--quiet']) == 0
    assert not [w for w in caught if '8787' in str(w.message)], [str(w.message) for w in caught]
    assert '2 runs: 2 run now' in capsys.readouterr().out
    assert cli.main(['report', str(out)]) == 0
    assert (out / 'report' / 'report.md').exists()
    assert cli.main(['report', str(tmp_path / 'none')]) == 2
