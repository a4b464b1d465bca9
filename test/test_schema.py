"""Tests of the configuration schema and of what is derived from it (no ROS needed)."""

import math
import os
import subprocess
import sys

import pytest

from flexarm_ros.core.params import MODEL_KEYS
from flexarm_ros.core.perturbations import FAULT_MODES as FAULT_CODES
from flexarm_ros.core.scenario import load_scenario, scenario_from_dict, ScenarioError
from flexarm_ros.core.sensors import PROFILES
from flexarm_ros.schema import (
    FAULT_MODES, node_settings, scenario_parameters, SENSOR_PROFILES, Setting, setting, SETTINGS)
from flexarm_ros.schema.markdown import BEGIN, END, readme_block, tables

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BASE = {'name': 's', 'duration': 1.0, 'initial_state': [0.0] * 8}


def test_readme_tables_are_the_generated_ones():
    with open(os.path.join(REPO, 'README.md'), encoding='utf-8') as stream:
        text = stream.read()
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    start = text.index(BEGIN)
    block = text[start:text.index(END) + len(END)]
    assert block == readme_block(), 'README tables differ: run python -m flexarm_ros.schema ' \
                                    '--markdown and paste its output between the markers'


def test_markdown_command_prints_the_tables():
    env = dict(os.environ, PYTHONPATH=REPO)
    out = subprocess.run([sys.executable, '-m', 'flexarm_ros.schema', '--markdown'],
                         capture_output=True, text=True, env=env, check=True, cwd=REPO)
    assert out.stdout == tables()
    assert '| `observer.eta` | double | `0.05` (flexarm.yaml) | finite, > 0, <= 1000000000 |' \
        in out.stdout


def test_each_setting_once_and_lists_once():
    declared = [(s.name, node) for s in SETTINGS for node in s.nodes]
    assert len(declared) == len(set(declared))
    assert FAULT_MODES == tuple(FAULT_CODES)
    assert setting('event.mode').choices == FAULT_MODES
    assert {k: dict(v) for k, v in SENSOR_PROFILES.items()} == PROFILES
    assert setting('sensors.profile').choices == tuple(sorted(PROFILES))


def test_names_are_scoped_by_node():
    """The recorder's scenario (YAML text) and the injector's (a file or name) are two settings."""
    recorder, injector = setting('scenario', 'recorder'), setting('scenario', 'injector')
    assert recorder.nodes == ('recorder',) and injector.nodes == ('injector',)
    assert 'YAML' in recorder.description and 'file' in injector.description
    with pytest.raises(KeyError, match='declared for injector, recorder; name the node'):
        setting('scenario')
    with pytest.raises(KeyError, match='a parameter of plant'):
        setting('scenario', 'plant')
    assert setting('dt') is setting('dt', 'monitor')  # declared once: the node may be left out
    names = [s.name for s in node_settings('recorder')]
    assert names[:3] == ['path', 'topics', 'compression'] and 'scenario' in names


def test_string_array_setting():
    topics = setting('topics', 'recorder')
    assert topics.kind == 'string_array' and topics.default == ()
    assert topics.check(None) == ()  # declared unset
    assert topics.check(['encoders', '/clock']) == ('encoders', '/clock')
    for bad in ('encoders', ['encoders', 3], [b'x']):
        with pytest.raises(ValueError, match='topics: expected a list of strings'):
            topics.check(bad)


def test_node_settings_resolve_shared_and_profile_defaults():
    config = {'model': dict.fromkeys(MODEL_KEYS, 1.0),
              'controller': {'kp': [7.0, 8.0], 'kd': [1.0, 2.0],
                             'reference': {'type': 'waypoints', 'times': [0.0, 2.0],
                                           'positions': [[0.0, 1.0], [2.0, 3.0]]}},
              'observer': {'field': 'open_loop', 'gamma': [1.0] * 5, 'eta': 0.5,
                           'sigma': 0.25},
              'monitor': {'threshold': 0.125, 'dwell': 0.0}}
    ctrl = {s.name: s.default for s in node_settings('controller', config)}
    assert ctrl['controller.kp'] == (7.0, 8.0)
    assert ctrl['reference.type'] == 'waypoints'
    assert ctrl['reference.positions'] == (0.0, 1.0, 2.0, 3.0)
    assert ctrl['reference.amplitude'] == (2.0, 2.0)  # the paper's where the file is silent
    obs = {s.name: s.default for s in node_settings('observer', config)}
    assert obs['observer.eta'] == 0.5 and obs['model.J1'] == 1.0
    assert 'sensors.seed' not in obs
    plant = {s.name: s.default for s in node_settings('plant', config, profile='realistic')}
    assert plant['sensors.encoder_cpr'] == 16384
    assert plant['sensors.torque_limit'] == (10.0, 5.0)


def test_scenario_parameters_of_a_scenario():
    scen = load_scenario('actuator_fault')
    per_node = scenario_parameters(scen, clock_mode='realtime', integrator='euler')
    assert set(per_node) == {'plant', 'observer', 'controller', 'monitor'}
    plant, observer = per_node['plant'], per_node['observer']
    assert plant['model.f1'] == scen.model_values['f1']
    assert plant['initial_state'] == list(scen.x0)
    assert plant['clock_mode'] == 'realtime' and plant['integrator'] == 'euler'
    assert '"mode": "efficiency"' in plant['events']
    assert observer['max_lag'] == 2 and observer['republish_after'] == 0.05
    assert observer['initial_estimate'] == list(scen.xhat0)
    assert sorted(per_node['controller']) == [
        'controller.kd', 'controller.kp', 'reference.amplitude', 'reference.offset',
        'reference.omega', 'reference.phase', 'reference.type']
    assert per_node['controller']['reference.omega'] == [0.05 * math.pi, 0.1 * math.pi]
    monitor = {f'monitor.{key}': value for key, value in scen.monitor.to_dict().items()}
    monitor.update({'sensors.encoder_cpr': scen.sensors.encoder_cpr,
                    'sensors.tip_noise_std': scen.sensors.tip_noise_std,
                    'sensors.torque_limit': scen.sensors.torque_limit, 'dt': scen.dt})
    # the residual detector's model: the observer's
    monitor.update({f'model.{key}': value for key, value in scen.model_values.items()})
    assert per_node['monitor'] == {key: list(value) if isinstance(value, tuple) else value
                                   for key, value in monitor.items()}
    way = scenario_from_dict({**BASE, 'controller': {'reference': {
        'type': 'waypoints', 'times': [0, 1], 'positions': [[0, 1], [2, 3]]}}})
    ctrl = scenario_parameters(way)['controller']
    assert ctrl['reference.positions'] == [0.0, 1.0, 2.0, 3.0]
    assert 'reference.amplitude' not in ctrl
    assert scenario_parameters(way)['observer']['max_lag'] == 0


@pytest.mark.parametrize('section, key, value', [
    ('sensors', 'tip_noise_std', 2.0),      # the plant's range: <= 1 rad
    ('sensors', 'command_timeout', 4000.0),
    ('monitor', 'dwell', 4000.0),
    ('observer', 'eta', 2e9),
])
def test_scenario_takes_the_node_ranges(section, key, value):
    """A scenario value the node would refuse is refused by the loader, with its key path."""
    item = setting(f'{section}.{key}')
    with pytest.raises(ValueError):
        item.check(value)
    with pytest.raises(ScenarioError, match=rf'^{section}\.{key}: must be <= '):
        scenario_from_dict({**BASE, section: {key: value}})


def test_event_rules_are_the_injectors():
    fault = {'type': 'actuator_fault', 'start': 0.0, 'motor': 1, 'mode': 'bias', 'bias': 2e3}
    with pytest.raises(ScenarioError, match=r'^events\[0\]\.bias: must be <= 1000, got'):
        scenario_from_dict({**BASE, 'events': [fault]})
    with pytest.raises(ValueError, match=r'^event\.bias: must be <= 1000'):
        setting('event.bias').check(2e3)


def test_setting_checks_and_constraints():
    item = Setting('x.gain', [1.0, 2.0], 'A gain', unit='N', lo=0.0, strict=True, length=2)
    assert item.kind == 'double_array' and item.default == (1.0, 2.0)
    assert item.full_description == 'A gain [N]'
    assert item.constraints == 'exactly 2 finite values, > 0'
    assert item.check([3, 4]) == (3.0, 4.0)
    with pytest.raises(ValueError, match=r'^x\.gain\[1\]: must be > 0, got 0\.0'):
        item.check([1.0, 0.0])
    with pytest.raises(ValueError, match='^x.gain: expected 2 values, got 3'):
        item.check([1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match='must be >= 0'):
        Setting('bad', -1, 'a default outside its own range', lo=0)
