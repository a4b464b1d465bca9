"""
Regression tests of the summary and output-file defects of issue 9.

Missing (NaN) samples in the error window are counted, not a crash of
:func:`format_summary`; the CLIs write their files before they print the
summary and always print the failure; every output file is written whole or
not at all, each independently of the others.
"""

import argparse
import errno
import json
import math
import os

import numpy as np
import pytest

from flexarm_ros.cli import sim as sim_cli
from flexarm_ros.cli.output import OutputError, write_atomic
from flexarm_ros.core.metrics import format_summary, summarize
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import SimulationError


def _series(n=1000, dt=0.01, seed=0):
    """Synthetic run: flag 1 -> 2 at sample 100, small random errors."""
    rng = np.random.default_rng(seed)
    flag = np.ones(n, dtype=np.int8)
    flag[100:] = 2
    x = rng.normal(size=(n, 8))
    return {'t': np.arange(n) * dt, 'flag': flag, 'x': x,
            'xhat': x + 0.01 * rng.normal(size=(n, 8)),
            'y': rng.normal(size=(n, 3)), 'ref': rng.normal(size=(n, 4))}


@pytest.mark.parametrize('key', ['y', 'ref', 'x', 'xhat'])
def test_a_nan_sample_in_the_error_window_is_counted_not_a_crash(key):
    series = _series()
    clean = summarize(series, [], 0.01)
    series[key][500, 0] = math.nan
    summary = summarize(series, [], 0.01)
    what = 'tracking' if key in ('y', 'ref') else 'estimation'
    other = 'estimation' if what == 'tracking' else 'tracking'
    assert summary['error_samples_missing'] == {what: 1, other: 0}
    assert summary['error_samples'][what] == 899
    assert summary['error_samples'][other] == 900
    rms = 'rms_tracking_error' if what == 'tracking' else 'rms_estimation_error'
    assert all(math.isfinite(v) for v in summary[rms])
    assert summary[rms] != clean[rms]  # the sample is left out, not zeroed
    text = format_summary(summary)
    assert f'samples missing, left out: 1 {what}' in text
    assert 'errors over 1.000-10.000 s' in text


def test_a_window_without_a_complete_sample_has_no_errors():
    series = _series()
    series['y'][:, 0] = math.nan
    summary = summarize(series, [], 0.01)
    assert summary['rms_tracking_error'] is None
    assert summary['error_samples_missing']['tracking'] == 900
    assert 'rms tracking error th_c [rad]:  -' in format_summary(summary)


def test_format_summary_prints_non_finite_vector_entries_as_dashes():
    summary = summarize(_series(), [], 0.01)
    summary['rms_estimation_error'][3] = None  # what JSON keeps of a NaN
    assert '[' in format_summary(summary).split('rms estimation error x-xhat:')[1]


def test_a_real_run_with_a_nan_sample_is_summarized():
    scenario = apply_overrides(load_scenario('actuator_fault'), ['duration=6', 'events=[]'])
    run = sim_cli.Simulation.from_scenario(scenario).run()
    run['y'][3000, 0] = math.nan
    summary = summarize(run, [], scenario.dt, scenario.name)
    assert summary['error_samples_missing']['tracking'] == 1
    format_summary(summary)


# ----------------------------------------------------------------------------
# Output files: whole or not at all, each independently (defect 7).

def _args(**kwargs):
    values = {'summary': None, 'save': None, 'plot': None}
    values.update(kwargs)
    return argparse.Namespace(**values)


def _write(args, notes=None):
    scenario = load_scenario('nominal')
    series = _series(50)
    series.update({'u': np.zeros((50, 2)), 'epsilon': np.zeros(50)})
    sim_cli.write_outputs(args, {'a': 1}, series, scenario, [],
                          (notes if notes is not None else []).append)


def _disk_full_after(written, real):
    """Wrap ``real``: write half of what it writes, then fail with ENOSPC."""
    def writer(path, *args, **kwargs):
        real(path, *args, **kwargs)
        target = path if isinstance(path, str) else path.name
        with open(target, 'rb') as stream:
            data = stream.read()
        with open(target, 'wb') as stream:
            stream.write(data[:len(data) // 2])
        written.append(target)
        raise OSError(errno.ENOSPC, 'No space left on device')
    return writer


def _leftovers(directory):
    return sorted(n for n in os.listdir(directory) if 'partial' in n)


@pytest.mark.parametrize('suffix, name', [('.csv', 'savetxt'), ('.npz', 'savez_compressed')])
def test_save_cut_midway_leaves_no_partial_file(tmp_path, monkeypatch, suffix, name):
    target = tmp_path / f's{suffix}'
    target.write_text('old content')
    written = []
    monkeypatch.setattr(np, name, _disk_full_after(written, getattr(np, name)))
    summary = tmp_path / 's.json'
    with pytest.raises(OutputError, match='No space left on device') as exc:
        _write(_args(save=str(target), summary=str(summary)))
    assert [what for what, _ in exc.value.failures] == [f'--save {target}']
    assert written and os.path.dirname(written[0]) == str(tmp_path)
    assert target.read_text() == 'old content'   # untouched, not cut
    assert json.loads(summary.read_text()) == {'a': 1}
    assert _leftovers(tmp_path) == []


def test_an_unwritable_summary_does_not_stop_save_or_plot(tmp_path, monkeypatch):
    import flexarm_ros.plotting as plotting
    monkeypatch.setattr(plotting, 'plot_run', lambda series, events, out, name, **kw: [
        _touch(os.path.join(out, f'{name}_flag.png'))])
    save = tmp_path / 's.csv'
    notes = []
    with pytest.raises(OutputError) as exc:
        _write(_args(summary=str(tmp_path / 'missing' / 's.json'), save=str(save),
                     plot=str(tmp_path / 'figs')), notes)
    assert [what for what, _ in exc.value.failures] == [
        f"--summary {tmp_path / 'missing' / 's.json'}"]
    assert save.read_text().startswith('t,flag,x0,')
    assert os.listdir(tmp_path / 'figs') == ['nominal_flag.png']
    assert notes == [f'wrote {save}', f"wrote 1 figures to {tmp_path / 'figs'}"]


def _touch(path):
    with open(path, 'w') as stream:
        stream.write('png')
    return path


def test_plots_failing_midway_leave_no_file(tmp_path, monkeypatch):
    import flexarm_ros.plotting as plotting

    def plot_run(series, events, out, name, **kwargs):
        _touch(os.path.join(out, f'{name}_flag.png'))
        raise OSError(errno.ENOSPC, 'No space left on device')
    monkeypatch.setattr(plotting, 'plot_run', plot_run)
    figs = tmp_path / 'figs'
    save = tmp_path / 's.npz'
    with pytest.raises(OutputError, match='--plot'):
        _write(_args(plot=str(figs), save=str(save)))
    assert os.listdir(figs) == []
    assert sorted(np.load(save).files) == ['epsilon', 'flag', 'ref', 't', 'u', 'x', 'xhat', 'y']


def test_write_atomic_keeps_the_mode_of_a_normal_file(tmp_path):
    path = tmp_path / 'a.json'
    write_atomic(str(path), lambda tmp: open(tmp, 'w').close())
    mask = os.umask(0)
    os.umask(mask)
    assert (os.stat(path).st_mode & 0o777) == (0o666 & ~mask)


def test_flexarm_sim_writes_files_then_summary_then_failure(tmp_path, monkeypatch, capsys):
    scenario = apply_overrides(load_scenario('actuator_fault'), ['duration=6', 'events=[]'])
    good = sim_cli.Simulation.from_scenario(scenario).run()
    for key in ('x', 'xhat'):
        good[key][3000:] = math.nan

    def diverge(self, progress=None):
        exc = SimulationError('the plant diverged at t = 0.500 s')
        exc.series = good
        raise exc
    monkeypatch.setattr(sim_cli.Simulation, 'run', diverge)
    save = tmp_path / 'run.csv'
    summary = tmp_path / 'missing-dir-later' / 's.json'
    (tmp_path / 'missing-dir-later').mkdir()
    real = sim_cli.write_atomic

    def fail_json(path, write):
        if str(path).endswith('.json'):
            raise OSError(errno.ENOSPC, 'No space left on device')
        return real(path, write)
    monkeypatch.setattr(sim_cli, 'write_atomic', fail_json)
    status = sim_cli.main(['actuator_fault', '-p', 'duration=6', '-p', 'events=[]', '--quiet',
                           '--save', str(save), '--summary', str(summary)])
    out, err = capsys.readouterr()
    assert status == 1
    assert save.exists() and not summary.exists()
    assert 'scenario actuator_fault' in out and 'samples missing, left out' in out
    assert 'cannot write output: --summary' in err
    assert err.rstrip().endswith('flexarm-sim: error: the plant diverged at t = 0.500 s')
