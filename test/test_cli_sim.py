"""Tests of the ``flexarm-sim`` command (run in-process) and of the figures."""

import csv
import json
import os

import numpy as np
import pytest
import yaml

from flexarm_ros.cli.sim import main, save_series, series_columns
from flexarm_ros.core.metrics import flag_switches
from flexarm_ros.core.scenario import SCENARIO_DIR
from flexarm_ros.core.simulator import SERIES
from flexarm_ros.plotting import FIGURES, plot_run, reduce_points

DURATION = 3.0
DT = 1e-3
N = int(round(DURATION / DT))
CSV_HEADER = (['t'] + [f'x{i}' for i in range(8)] + [f'xhat{i}' for i in range(8)]
              + [f'y{i}' for i in range(3)] + ['u0', 'u1', 'u_motor0', 'u_motor1',
                                               'u_ext0', 'u_ext1']
              + [f'ref{i}' for i in range(4)] + ['epsilon', 'flag', 'lambda_min', 'dls'])
SUMMARY_KEYS = {
    'scenario', 'settings', 'duration', 'flag_switches', 'convergence_time', 'false_alarms',
    'flag3_before_first_event', 'events', 'rms_tracking_error', 'rms_estimation_error',
    'max_estimation_error_after_convergence', 'dls_fraction', 'lambda_min', 'status',
}
EVENT_KEYS = {
    'kind', 'description', 'start', 'end', 'detected', 'detection_time', 'detection_delay',
    'flag3_duration', 'real_duration',
}


def short_scenario(directory):
    """
    Write a 3 s scenario derived from the nominal one; return its path.

    The start of experiment C (which converges quickly), a short dwell and a
    push on the tip at 2.0-2.5 s give the monitor something to switch on.
    """
    with open(os.path.join(SCENARIO_DIR, 'nominal.yaml'), encoding='utf-8') as stream:
        doc = yaml.safe_load(stream)
    doc.update({
        'name': 'short',
        'duration': DURATION,
        'initial_state': ['pi/8', '-pi/8', 0.01, 0, 'pi/20', 0, 0, 0],
        'monitor': {'dwell': 0.3},
        'events': [{'type': 'collision', 'start': 2.0, 'end': 2.5, 'preset': 'O2e',
                    'force': [-5.0, -5.0]}],
    })
    path = os.path.join(directory, 'short.yaml')
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(doc, stream)
    return path


@pytest.fixture(scope='module')
def run_dir(tmp_path_factory):
    """One run of the short scenario with every output, and one with a CSV."""
    base = tmp_path_factory.mktemp('cli')
    path = short_scenario(str(base))
    rc = main([path, '--summary', str(base / 'sum.json'), '--save', str(base / 'run.npz'),
               '--plot', str(base / 'plots'), '--quiet'])
    assert rc == 0
    rc = main([path, '--save', str(base / 'run.csv'), '--quiet'])
    assert rc == 0
    return base


def test_summary_json(run_dir):
    with open(run_dir / 'sum.json', encoding='utf-8') as stream:
        summary = json.load(stream)
    assert SUMMARY_KEYS <= set(summary)
    assert summary['scenario'] == 'short'
    assert summary['status'] == 'ok'
    assert summary['duration'] == pytest.approx(DURATION)
    assert summary['settings']['integrator'] == 'rk4'
    assert summary['settings']['monitor']['dwell'] == 0.3
    switches = summary['flag_switches']
    assert switches, 'the short scenario should switch the flag'
    for sw in switches:
        assert {'t', 'from', 'to'} <= set(sw)
    # The switches are those of the saved flag series.
    data = np.load(run_dir / 'run.npz')
    expected = flag_switches(data['t'], data['flag'])
    assert [(s['t'], s['from'], s['to']) for s in switches] == \
        [(pytest.approx(s['t']), s['from'], s['to']) for s in expected]
    assert switches[0]['from'] == 1 and switches[0]['to'] == 2
    assert summary['convergence_time'] == pytest.approx(switches[0]['t'])
    (event,) = summary['events']
    assert EVENT_KEYS <= set(event)
    assert event['kind'] == 'collision'
    assert event['description'] == 'collision link 2 at 1.0, F=(-5,-5) N, paper'
    assert event['start'] == 2.0 and event['end'] == 2.5
    if event['detected']:
        assert event['detection_delay'] == pytest.approx(event['detection_time'] - 2.0)
    assert len(summary['rms_estimation_error']) == 8
    assert len(summary['rms_tracking_error']) == 2
    assert 0.0 <= summary['dls_fraction'] <= 1.0


def test_npz_shapes(run_dir):
    data = np.load(run_dir / 'run.npz')
    assert set(data.files) == set(SERIES)
    for key, shape in SERIES.items():
        assert data[key].shape == (N,) + shape, key
    np.testing.assert_allclose(data['t'], np.arange(N) * DT, atol=1e-12)
    assert data['flag'].dtype == np.int8
    assert data['dls'].dtype == np.bool_
    assert set(np.unique(data['flag'])) <= {1, 2, 3}


def test_csv_header_rows_and_values(run_dir):
    with open(run_dir / 'run.csv', newline='', encoding='utf-8') as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == CSV_HEADER
    assert len(rows) == N + 1
    table = np.array(rows[1:], dtype=float)
    data = np.load(run_dir / 'run.npz')
    np.testing.assert_allclose(table[:, 0], data['t'], atol=1e-12)
    np.testing.assert_allclose(table[:, 1:9], data['x'], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(table[:, CSV_HEADER.index('flag')], data['flag'])
    np.testing.assert_array_equal(table[:, CSV_HEADER.index('dls')], data['dls'])
    assert rows[1][CSV_HEADER.index('flag')] in ('1', '2', '3')


@pytest.mark.parametrize('fmt, magic', [('png', b'\x89PNG'), ('svg', b'<?xml')])
def test_plots_written(run_dir, fmt, magic):
    # the residual detector's figure needs its series (monitor.detector residual or both)
    assert not (run_dir / 'plots' / f'short_residual.{fmt}').exists()
    for fig in (f for f in FIGURES if f != 'residual'):
        path = run_dir / 'plots' / f'short_{fig}.{fmt}'
        assert path.is_file(), path
        assert path.stat().st_size > 1000
        assert path.read_bytes()[:len(magic)] == magic


def test_stdout_summary_and_progress(tmp_path, capsys):
    rc = main([short_scenario(str(tmp_path)), '-p', 'duration=1', '-p', 'events=[]'])
    assert rc == 0
    out, err = capsys.readouterr()
    assert out.startswith('scenario short: 1.000 s, 1000 samples')
    assert 'flag switches:' in out
    assert 'events: none' in out
    assert '\r' in err and '100.0 %' in err


def test_bare_name_with_overrides_quiet(tmp_path, capsys):
    path = tmp_path / 'nom.json'
    rc = main(['nominal', '-p', 'duration=0.5', '-p', 'observer.eta=0.01', '--quiet',
               '--integrator', 'euler', '--summary', str(path)])
    assert rc == 0
    out, err = capsys.readouterr()
    assert err == ''
    assert out.startswith('scenario nominal: 0.500 s, 500 samples')
    summary = json.loads(path.read_text())
    assert summary['settings']['integrator'] == 'euler'
    assert summary['settings']['observer']['eta'] == 0.01
    assert summary['settings']['overrides'] == ['duration=0.5', 'observer.eta=0.01']
    assert summary['events'] == []


def test_list(capsys):
    assert main(['--list']) == 0
    out = capsys.readouterr().out
    names = [line.split()[0] for line in out.splitlines()]
    assert {'nominal', 'actuator_fault', 'collisions'} <= set(names)


def test_diverged_run_exit_1_with_partial_outputs(tmp_path, capsys):
    # The paper's closed-loop field with a tiny DLS threshold diverges within 3 s.
    rc = main(['nominal', '-p', 'duration=3', '-p', 'observer.field=closed_loop',
               '-p', 'observer.eta=1e-12', '-p', 'observer.sigma=1e-6', '--quiet',
               '--summary', str(tmp_path / 's.json'), '--save', str(tmp_path / 'r.npz')])
    assert rc == 1
    err = capsys.readouterr().err
    assert err.startswith('flexarm-sim: error: ') and 'non-finite' in err
    assert 'Traceback' not in err
    summary = json.loads((tmp_path / 's.json').read_text())
    assert summary['status'] == 'diverged'
    assert 'non-finite' in summary['error']
    data = np.load(tmp_path / 'r.npz')
    assert 0 < data['t'].shape[0] < 3000
    assert summary['samples'] == data['t'].shape[0]
    assert np.all(np.isfinite(data['x']))


# ----------------------------------------------------------------------------
# Errors: exit 2, one line on stderr

def test_bad_scenario_path(tmp_path, capsys):
    missing = str(tmp_path / 'nope' / 'missing.yaml')
    assert main([missing]) == 2
    err = capsys.readouterr().err
    assert err.startswith('flexarm-sim: error: ')
    assert missing in err
    assert 'Traceback' not in err


def test_unknown_bare_name(capsys):
    assert main(['no_such_scenario']) == 2
    err = capsys.readouterr().err
    assert 'no_such_scenario' in err and 'known scenarios' in err and 'nominal' in err


@pytest.mark.parametrize('item, key', [
    ('observer.eta=-1', 'observer.eta'),
    ('observer.bogus=1', 'observer.bogus'),
    ('duration=0.0005', 'duration'),
    ('events=[1]', 'events[0]'),
    ('no_equals_sign', 'no_equals_sign'),
])
def test_bad_override(item, key, capsys):
    assert main(['nominal', '-p', item]) == 2
    err = capsys.readouterr().err
    assert err.startswith('flexarm-sim: error: ')
    assert key in err
    assert err.count('\n') == 1


def test_invalid_scenario_file(tmp_path, capsys):
    path = tmp_path / 'bad.yaml'
    path.write_text('name: bad\nduration: 1\ninitial_state: [0, 0, 0]\n')
    assert main([str(path)]) == 2
    assert 'initial_state' in capsys.readouterr().err


@pytest.mark.parametrize('argv, text', [
    ([], 'scenario'),
    (['nominal', '--integrator', 'midpoint'], '--integrator'),
    (['nominal', '--save', 'run.txt'], '--save'),
    (['nominal', '--summary', '/no/such/dir/s.json'], '--summary'),
])
def test_bad_arguments(argv, text, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert 'flexarm-sim: error:' in err and text in err


# ----------------------------------------------------------------------------
# Helpers

def test_series_columns_and_csv_of_a_small_dict(tmp_path):
    series = {'t': np.array([0.0, 0.5]), 'u': np.array([[1.0, 2.0], [3.0, 4.0]]),
              'flag': np.array([1, 2], dtype=np.int8), 'dls': np.array([True, False])}
    names, matrix = series_columns(series)
    assert names == ['t', 'u0', 'u1', 'flag', 'dls']
    np.testing.assert_array_equal(matrix, [[0.0, 1.0, 2.0, 1, 1], [0.5, 3.0, 4.0, 2, 0]])
    save_series(series, tmp_path / 's.csv')
    assert (tmp_path / 's.csv').read_text().splitlines() == [
        't,u0,u1,flag,dls', '0,1,2,1,1', '0.5,3,4,2,0']
    with pytest.raises(ValueError, match='npz or .csv'):
        save_series(series, tmp_path / 's.txt')


def test_reduce_points_keeps_extremes():
    t = np.arange(100000) * 1e-3
    v = np.sin(2 * np.pi * 14.0 * t)
    v[54321] = 7.0
    v[12345] = -9.0
    idx = reduce_points(t, v, 4000)
    assert len(idx) <= 4002
    assert idx[0] == 0 and idx[-1] == len(t) - 1
    assert np.all(np.diff(idx) > 0)
    assert 54321 in idx and 12345 in idx
    np.testing.assert_array_equal(reduce_points(t[:10], v[:10], 4000), np.arange(10))


def test_plot_run_on_a_plain_dict(tmp_path):
    # A recording may have only some series: figures without their data are skipped.
    n = 500
    t = np.arange(n) * 0.01
    flag = np.where(t < 1.0, 1, np.where(t < 3.0, 2, 3)).astype(np.int8)
    series = {'t': t, 'epsilon': np.abs(np.sin(t)) + 1e-9, 'flag': flag,
              'y': np.zeros((n, 3)), 'ref': np.zeros((n, 4))}
    paths = plot_run(series, [{'type': 'actuator_fault', 'start': 2.0, 'end': None,
                               'motor': 1, 'mode': 'zero'}],
                     tmp_path / 'figs', 'rec', formats=('png',), threshold=0.05)
    assert [os.path.basename(p) for p in paths] == ['rec_outputs.png', 'rec_monitor.png']
    assert all(os.path.getsize(p) > 1000 for p in paths)
    with pytest.raises(ValueError, match='formats'):
        plot_run(series, [], tmp_path, 'rec', formats=('bmpx',))


# ----------------------------------------------------------------------------
# --record

def test_record_writes_the_bag_and_changes_nothing_else(tmp_path, capsys):
    from flexarm_ros.bag import open_bag
    from flexarm_ros.bag.series import series_from_bag
    path = short_scenario(str(tmp_path))
    args = [path, '-p', 'duration=1', '-p', 'events[0].start=0.5', '-p', 'events[0].end=0.8',
            '--quiet']
    assert main(args + ['--summary', str(tmp_path / 'a.json')]) == 0
    plain = capsys.readouterr()
    bag = tmp_path / 'run.mcap'
    assert main(args + ['--summary', str(tmp_path / 'b.json'), '--save',
                        str(tmp_path / 'b.npz'), '--record', str(bag)]) == 0
    recorded = capsys.readouterr()
    assert recorded.err == '' and recorded.out == plain.out
    a, b = (json.loads((tmp_path / f'{n}.json').read_text()) for n in 'ab')
    a.pop('wall_time')
    b.pop('wall_time')
    assert a == b
    data = np.load(tmp_path / 'b.npz')
    with open_bag(bag) as reader:
        assert reader.topics['/flexarm/encoders'].message_count == 1000
        rec = series_from_bag(reader)
    np.testing.assert_array_equal(rec.series['y'], data['y'])
    np.testing.assert_array_equal(rec.series['flag'], data['flag'])
    assert rec.metadata['integrator'] == 'rk4' and rec.scenario.name == 'short'


@pytest.mark.parametrize('where, text', [
    ('missing_dir/run.mcap', 'does not exist'),
    ('run.bag', 'expected a .mcap file'),
    ('dir.mcap', 'is a directory'),
    ('locked/run.mcap', 'not writable'),
])
def test_record_bad_path_fails_before_the_run(tmp_path, capsys, where, text):
    (tmp_path / 'dir.mcap').mkdir()
    (tmp_path / 'locked').mkdir(mode=0o500)
    if where.startswith('locked') and os.access(tmp_path / 'locked', os.W_OK):
        pytest.skip('running as a user who may write anywhere')
    assert main(['nominal', '--record', str(tmp_path / where)]) == 2
    out, err = capsys.readouterr()
    assert out == '' and '%' not in err  # no summary, no progress: the run did not start
    assert err.startswith('flexarm-sim: error: --record: ') and text in err
    assert err.count('\n') == 1
    assert sorted(p.name for p in tmp_path.rglob('*')) == ['dir.mcap', 'locked']


def test_record_replaces_a_file_only_when_complete(tmp_path, monkeypatch):
    from flexarm_ros.bag import open_bag
    from flexarm_ros.core.simulator import Simulation
    bag = tmp_path / 'run.mcap'
    bag.write_bytes(b'old recording')
    real_run = Simulation.run

    def interrupted(self, progress=None, chunk_seconds=1.0):
        assert (tmp_path / 'run.mcap.partial').exists()  # the bag is open during the run
        raise KeyboardInterrupt
    monkeypatch.setattr(Simulation, 'run', interrupted)
    assert main(['nominal', '-p', 'duration=0.2', '--record', str(bag), '--quiet']) == 130
    assert bag.read_bytes() == b'old recording'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['run.mcap']
    monkeypatch.setattr(Simulation, 'run', real_run)
    assert main(['nominal', '-p', 'duration=0.2', '--record', str(bag), '--quiet']) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ['run.mcap']
    with open_bag(bag) as reader:
        assert reader.topics['/flexarm/encoders'].message_count == 200


def test_record_bad_scenario_creates_no_bag(tmp_path):
    bag = tmp_path / 'run.mcap'
    assert main(['nominal', '-p', 'observer.eta=-1', '--record', str(bag)]) == 2
    assert list(tmp_path.iterdir()) == []


def test_record_of_a_diverged_run(tmp_path, capsys):
    from flexarm_ros.bag.series import series_from_bag
    from flexarm_ros.cli.analyze import main as analyze_main
    bag = tmp_path / 'div.mcap'
    rc = main(['nominal', '-p', 'duration=3', '-p', 'observer.field=closed_loop',
               '-p', 'observer.eta=1e-12', '-p', 'observer.sigma=1e-6', '--quiet',
               '--save', str(tmp_path / 'r.npz'), '--record', str(bag)])
    assert rc == 1
    data = np.load(tmp_path / 'r.npz')
    rec = series_from_bag(bag)
    assert rec.n == data['t'].shape[0] < 3000
    assert any('covers' in note for note in rec.notes)
    np.testing.assert_array_equal(rec.series['xhat'], data['xhat'])
    capsys.readouterr()
    # the re-run diverges too (same kernels, same data): exit 1, partial summary
    out_json = tmp_path / 'a.json'
    assert analyze_main([str(bag), '--summary', str(out_json), '--quiet']) == 1
    err = capsys.readouterr().err
    assert err.startswith('flexarm-analyze: error: ') and 'non-finite' in err
    summary = json.loads(out_json.read_text())
    assert summary['status'] == 'diverged' and summary['samples'] == rec.n
