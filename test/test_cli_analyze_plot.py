"""
``flexarm-analyze`` and ``flexarm-plot`` on recordings, and the offline re-run behind them.

The recording is ``flexarm-sim actuator_fault --record`` shortened to 5 s with
the fault at 2.5 s (the flag converges at 1.96 s and detects the fault at
4.82 s), so that the re-run must reproduce ``flexarm-sim``'s summary.
"""

import json
import shutil

import numpy as np
import pytest

from flexarm_ros.bag import BagWriter
from flexarm_ros.bag.offline import sim_messages
from flexarm_ros.cli.analyze import main as analyze_main
from flexarm_ros.cli.plot import main as plot_main
from flexarm_ros.cli.sim import main as sim_main
from flexarm_ros.core.analysis import AnalysisSettings, rerun
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import SERIES, Simulation, SimulationError
from flexarm_ros.plotting import FIGURES

OVERRIDES = ['-p', 'duration=5', '-p', 'events[0].start=2.5']
PNG = b'\x89PNG\r\n\x1a\n'
#: Summary entries that depend on the data and the settings only (not on the source).
SAME = ('duration', 'samples', 'final_flag', 'flag_switches', 'convergence_time',
        'false_alarms', 'flag3_before_first_event', 'events', 'error_window',
        'rms_tracking_error', 'rms_estimation_error',
        'max_estimation_error_after_convergence', 'dls_fraction', 'lambda_min')


@pytest.fixture(scope='module')
def fault(tmp_path_factory):
    """Run the shortened actuator fault: bag, summary and series of flexarm-sim."""
    base = tmp_path_factory.mktemp('fault')
    bag = base / 'fault.mcap'
    rc = sim_main(['actuator_fault', *OVERRIDES, '--record', str(bag), '--quiet',
                   '--summary', str(base / 'sim.json'), '--save', str(base / 'sim.npz')])
    assert rc == 0
    return {'dir': base, 'bag': bag, 'summary': json.loads((base / 'sim.json').read_text()),
            'series': dict(np.load(base / 'sim.npz'))}


@pytest.fixture(scope='module')
def analyzed(fault):
    out = fault['dir'] / 'analyze.json'
    rc = analyze_main([str(fault['bag']), '--summary', str(out), '--save',
                       str(fault['dir'] / 'rerun.npz'), '--quiet'])
    assert rc == 0
    return json.loads(out.read_text())


def test_analyze_reproduces_the_sim_summary(fault, analyzed):
    sim = fault['summary']
    for key in SAME:
        assert analyzed[key] == sim[key], key
    (event,) = analyzed['events']
    assert event['kind'] == 'actuator_fault' and event['start'] == 2.5
    assert event['detected'] and event['detection_delay'] == pytest.approx(4.824 - 2.5)
    assert [(s['from'], s['to']) for s in analyzed['flag_switches']] == [(1, 2), (2, 3)]
    assert analyzed['status'] == 'ok'
    assert analyzed['settings']['observer'] == sim['settings']['observer']
    assert analyzed['settings']['integrator'] == 'rk4'
    assert analyzed['recording']['events_from'] == 'sim/events'
    assert analyzed['recording']['source'] == 'flexarm-sim'
    rec = analyzed['recorded_detector']
    assert rec['flag_switches_equal'] and rec['flag_mismatches'] == 0
    assert rec['max_abs_epsilon_diff'] == 0.0


def test_analyze_series_equal_the_simulation(fault, analyzed):
    rerun_data = np.load(fault['dir'] / 'rerun.npz')
    sim = fault['series']
    assert set(rerun_data.files) == set(SERIES)
    for key in SERIES:
        if key == 'u_motor':
            np.testing.assert_allclose(rerun_data[key], sim[key], rtol=0, atol=1e-12)
        else:
            np.testing.assert_array_equal(rerun_data[key], sim[key], err_msg=key)


def test_analyze_stdout(fault, capsys):
    assert analyze_main([str(fault['bag'])]) == 0
    out, err = capsys.readouterr()
    assert out.startswith('scenario actuator_fault: 5.000 s, 5000 samples')
    assert 'flag switches: 1->2 at 1.956 s, 2->3 at 4.824 s (final flag 3)' in out
    assert 'recorded detector vs re-run over 5000 samples: flag switches equal (2), ' \
           '0 flag samples differ, max |d eps| = 0 rad^2' in out
    assert err == ''


@pytest.mark.parametrize('override, check', [
    ('monitor.threshold=0.5', lambda s: s['events'][0]['detected'] is False),
    ('monitor.dwell=0.2', lambda s: s['convergence_time'] < 1.9),
    ('observer.eta=0.01', lambda s: s['events'][0]['detection_time'] > 4.9
     and s['dls_fraction'] < 0.9),
])
def test_override_changes_the_result(fault, analyzed, tmp_path, capsys, override, check):
    out = tmp_path / 'o.json'
    assert analyze_main([str(fault['bag']), '-p', override, '--summary', str(out)]) == 0
    summary = json.loads(out.read_text())
    assert check(summary), summary
    key, value = override.split('=')
    section, name = key.split('.')
    assert summary['settings'][section][name] == float(value)
    assert summary['settings']['overrides'] == [override]
    assert summary['flag_switches'] != analyzed['flag_switches']
    assert summary['recorded_detector']['flag_switches_equal'] is False
    assert 'flag switches differ' in capsys.readouterr().out


def test_analyze_a_rosbag2_directory(fault, analyzed, tmp_path):
    bag_dir = tmp_path / 'fault_bag'
    bag_dir.mkdir()
    shutil.copy(fault['bag'], bag_dir / 'fault_bag_0.mcap')
    out = tmp_path / 'd.json'
    assert analyze_main([str(bag_dir), '--summary', str(out), '--quiet']) == 0
    summary = json.loads(out.read_text())
    assert {key: summary[key] for key in SAME} == {key: analyzed[key] for key in SAME}


def test_analyze_with_a_scenario_file(fault, tmp_path):
    out = tmp_path / 's.json'
    rc = analyze_main([str(fault['bag']), '--scenario', 'nominal', '-p', 'duration=5',
                       '--summary', str(out), '--quiet'])
    assert rc == 0
    summary = json.loads(out.read_text())
    assert summary['scenario'] == 'nominal'
    assert len(summary['events']) == 1  # the recorded events, not the scenario's


@pytest.fixture(scope='module')
def residual_fault(tmp_path_factory):
    """Run the shortened fault with both detectors: bag, summary and series of flexarm-sim."""
    base = tmp_path_factory.mktemp('residual')
    bag = base / 'fault.mcap'
    # the residual detector active before the fault at 2.5 s: a shorter activation
    rc = sim_main(['actuator_fault', *OVERRIDES, '-p', 'monitor.detector=both', '-p',
                   'monitor.residual_activation=0.5', '--record',
                   str(bag), '--quiet', '--summary', str(base / 'sim.json'), '--save',
                   str(base / 'sim.npz')])
    assert rc == 0
    return {'dir': base, 'bag': bag, 'summary': json.loads((base / 'sim.json').read_text()),
            'series': dict(np.load(base / 'sim.npz'))}


RESIDUAL_KEYS = ('disturbance', 'residual_stat', 'residual_flag')


def test_analyze_reruns_the_residual_detector(residual_fault, capsys):
    out = residual_fault['dir'] / 'analyze.json'
    save = residual_fault['dir'] / 'rerun.npz'
    assert analyze_main([str(residual_fault['bag']), '--summary', str(out), '--save',
                         str(save)]) == 0
    stdout = capsys.readouterr().out
    summary = json.loads(out.read_text())
    sim = residual_fault['summary']
    assert [(s['from'], s['to']) for s in sim['residual']['flag_switches']] == [(1, 2), (2, 3)]
    assert summary['residual'] == sim['residual']
    assert len(summary['residual']['isolation']) == 1
    rec = summary['recorded_residual_detector']
    assert rec['samples'] == 5000 and rec['flag_switches_equal'] and rec['flag_mismatches'] == 0
    assert rec['max_abs_disturbance_diff'] == 0.0
    assert 'recorded residual detector vs re-run over 5000 samples: flag switches equal (2), ' \
           '0 flag samples differ, max |d d_hat| = 0 N m' in stdout
    assert 'isolation at ' in stdout
    data = np.load(save)
    for key in RESIDUAL_KEYS:
        np.testing.assert_array_equal(data[key], residual_fault['series'][key], err_msg=key)


def test_analyze_residual_detector_on_a_paper_bag(fault, residual_fault, tmp_path):
    """The inputs do not depend on the detector: the re-run equals the run with both."""
    out = tmp_path / 'r.json'
    assert analyze_main([str(fault['bag']), '-p', 'monitor.detector=residual', '-p',
                         'monitor.residual_activation=0.5', '--summary', str(out),
                         '--quiet']) == 0
    summary = json.loads(out.read_text())
    assert summary['residual'] == residual_fault['summary']['residual']
    assert 'recorded_residual_detector' not in summary
    # without the override, a paper bag gets no residual part
    out = tmp_path / 'p.json'
    assert analyze_main([str(fault['bag']), '--summary', str(out), '--quiet']) == 0
    assert 'residual' not in json.loads(out.read_text())


def test_analyze_residual_override_differs_from_the_recording(residual_fault, tmp_path):
    out = tmp_path / 'o.json'
    assert analyze_main([str(residual_fault['bag']), '-p', 'monitor.residual_dwell=1',
                         '--summary', str(out), '--quiet']) == 0
    summary = json.loads(out.read_text())
    switches = summary['residual']['flag_switches']
    recorded = residual_fault['summary']['residual']['flag_switches']
    # the first 1 -> 2 needs max(dwell, activation): 1 s instead of the recording's 0.5 s
    assert switches[0]['t'] == pytest.approx(recorded[0]['t'] + 1.0 - 0.5, abs=0.05)
    rec = summary['recorded_residual_detector']
    assert rec['flag_switches_equal'] is False and rec['flag_mismatches'] > 0
    assert rec['max_abs_disturbance_diff'] == 0.0  # the dwell does not change d_hat


def test_plot_draws_the_residual_detector(residual_fault, tmp_path, capsys):
    out = tmp_path / 'figs'
    assert plot_main([str(residual_fault['bag']), '--out', str(out), '--formats', 'png',
                      '--quiet']) == 0
    written = capsys.readouterr().out.split()
    assert written == [str(out / f'actuator_fault_{fig}.png') for fig in FIGURES]
    data = (out / 'actuator_fault_residual.png').read_bytes()
    assert data.startswith(PNG) and len(data) > 5000


@pytest.mark.parametrize('make, text', [
    (lambda d: d / 'missing.mcap', 'missing.mcap'),
    (lambda d: _file(d / 'junk.mcap', b'this is not an mcap file' * 10), 'junk.mcap'),
    (lambda d: d, 'metadata.yaml'),
])
def test_bad_bag_exit_2(tmp_path, capsys, make, text):
    path = make(tmp_path)
    assert analyze_main([str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith('flexarm-analyze: error: ') and text in err
    assert err.count('\n') == 1 and 'Traceback' not in err
    assert plot_main([str(path), '--out', str(tmp_path / 'figs')]) == 2
    assert capsys.readouterr().err.startswith('flexarm-plot: error: ')
    assert not (tmp_path / 'figs').exists()


@pytest.mark.parametrize('args, text', [
    (['-p', 'observer.eta=-1'], 'observer.eta'),
    (['-p', 'observer.bogus=1'], 'observer.bogus'),
    (['--scenario', 'no_such_scenario'], 'no_such_scenario'),
    (['--namespace', '/arm9'], '/arm9'),
    (['--save', 'x.txt'], '--save'),
])
def test_bad_arguments_exit_2(fault, capsys, args, text):
    assert analyze_main([str(fault['bag']), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith('flexarm-analyze: error: ') and text in err
    assert err.count('\n') == 1


@pytest.mark.parametrize('args, text', [
    (['-p', 'observer.bogus=1'], 'observer.bogus'),
    (['--scenario', 'nominal', '-p', 'monitor.dwell=-1'], 'monitor.dwell'),
])
def test_bad_settings_are_refused_before_the_series_are_read(
        fault, capsys, monkeypatch, args, text):
    from flexarm_ros.bag import series

    def unread(*_args, **_kwargs):
        raise AssertionError('the series were read')
    monkeypatch.setattr(series, 'series_from_bag', unread)
    assert analyze_main([str(fault['bag']), *args]) == 2
    assert text in capsys.readouterr().err


def _file(path, data):
    path.write_bytes(data)
    return path


@pytest.fixture(scope='module')
def sensors_bag(tmp_path_factory):
    """Write a bag with only the sensor topics of a 1 s run (no monitor, estimate, events)."""
    base = tmp_path_factory.mktemp('sensors')
    scenario = apply_overrides(load_scenario('actuator_fault'),
                               ['duration=1', 'events[0].start=0.5'])
    series = Simulation.from_scenario(scenario).run()
    keep = ('/flexarm/encoders', '/flexarm/tip_deflection', '/flexarm/tip_deflection/stamped')
    path = base / 'sensors.mcap'
    with BagWriter(path) as writer:
        for topic, msg, log_ns in sim_messages(scenario, series):
            if topic in keep:
                writer.write_message(topic, msg, log_ns)
    return path


def test_analyze_needs_the_inputs_of_the_observer(sensors_bag, capsys):
    assert analyze_main([str(sensors_bag)]) == 2
    err = capsys.readouterr().err
    assert 'no /flexarm/reference: the closed_loop observer needs it' in err
    assert analyze_main([str(sensors_bag), '-p', 'observer.field=open_loop']) == 2
    assert 'no /flexarm/torque_command' in capsys.readouterr().err


def test_plot_writes_every_figure(fault, tmp_path, capsys):
    out = tmp_path / 'figs'
    assert plot_main([str(fault['bag']), '--out', str(out), '--quiet']) == 0
    written = capsys.readouterr().out.split()
    # the paper's detector only: no residual figure
    expected = [str(out / f'actuator_fault_{fig}.{fmt}') for fig in FIGURES if fig != 'residual'
                for fmt in ('png', 'svg')]
    assert written == expected
    for path in expected:
        data = open(path, 'rb').read()
        assert len(data) > 5000, path
        if path.endswith('.png'):
            assert data.startswith(PNG)
        else:
            assert data.startswith(b'<?xml') and b'</svg>' in data[-100:]


def test_plot_name_formats_and_sensor_only_bag(sensors_bag, tmp_path, capsys):
    out = tmp_path / 'figs'
    assert plot_main([str(sensors_bag), '--out', str(out), '--name', 'enc',
                      '--formats', 'png']) == 0
    captured = capsys.readouterr()
    assert captured.out.split() == [str(out / 'enc_outputs.png')]
    assert (out / 'enc_outputs.png').read_bytes().startswith(PNG)
    for fig in ('states', 'monitor', 'torques', 'residual'):
        assert f'{fig} figure skipped' in captured.err
    assert sorted(p.name for p in out.iterdir()) == ['enc_outputs.png']


@pytest.mark.parametrize('args, text', [
    (['--formats', 'bmpx'], 'bmpx'),
    (['--formats', ','], '--formats'),
    (['--name', ''], '--name'),
])
def test_plot_bad_arguments(sensors_bag, tmp_path, capsys, args, text):
    out = tmp_path / 'figs'
    assert plot_main([str(sensors_bag), '--out', str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith('flexarm-plot: error: ') and text in err
    assert not out.exists()


# ----------------------------------------------------------------------------
# The re-run kernel

@pytest.mark.parametrize('field', ['closed_loop', 'open_loop'])
def test_rerun_reproduces_the_simulator(field):
    scenario = apply_overrides(load_scenario('collisions'), [
        'duration=2.5', f'observer.field={field}', 'monitor.dwell=0.2',
        'events=[{type: collision, start: 1.5, end: 2.0, preset: O2e, force: [-4, -4]}]'])
    sim = Simulation.from_scenario(scenario).run()
    result = rerun(sim['y'], sim['u'], sim['ref'], scenario.dt,
                   AnalysisSettings.from_scenario(scenario))
    assert result.steps == len(sim['t']) and not result.diverged
    assert result.held == {'y': 0, 'u': 0, 'ref': 0}
    for key, value in result.series().items():
        np.testing.assert_array_equal(value, sim[key], err_msg=key)
    assert set(sim['flag'].tolist()) == {1, 2, 3}


def test_rerun_missing_samples_and_divergence():
    scenario = apply_overrides(load_scenario('nominal'), ['duration=0.5', 'monitor.dwell=0'])
    sim = Simulation.from_scenario(scenario).run()
    y = sim['y'].copy()
    y[100:110] = np.nan
    u = sim['u'].copy()
    u[200] = np.nan
    settings = AnalysisSettings.from_scenario(scenario)
    result = rerun(y, u, sim['ref'], scenario.dt, settings)
    assert result.held == {'y': 10, 'u': 1, 'ref': 0}
    assert np.all(np.isnan(result.epsilon[100:110]))
    assert np.all(result.flag[100:110] == result.flag[99])
    np.testing.assert_array_equal(result.xhat[:101], sim['xhat'][:101])
    assert not np.array_equal(result.xhat[111], sim['xhat'][111])
    # the paper's field with a tiny DLS threshold diverges (flexarm-sim's test): the re-run
    # over the partial run diverges at the same step
    bad = apply_overrides(scenario, ['duration=3', 'observer.field=closed_loop',
                                     'observer.eta=1e-12', 'observer.sigma=1e-6'])
    with pytest.raises(SimulationError) as info:
        Simulation.from_scenario(bad).run()
    part = info.value.series
    result = rerun(part['y'], part['u'], part['ref'], bad.dt, AnalysisSettings.from_scenario(bad))
    assert result.diverged and result.steps == len(part['t']) < 3000
    np.testing.assert_array_equal(result.xhat, part['xhat'])
    with pytest.raises(ValueError, match='observer.eta'):
        AnalysisSettings(scenario.model, 'closed_loop', (1, 1, 1, 1, 1), 0.0, 1.0,
                         (1, 1), (1, 1), 0.05, 1.5)
    with pytest.raises(ValueError, match=r'u: expected shape \(500, 2\)'):
        rerun(sim['y'], sim['u'][:10], sim['ref'], scenario.dt, settings)
