"""Tests of the scenario loader and of the expression parser."""

import copy
import dataclasses
import math
import os
import pathlib
import pickle
import re

import numpy as np
import pytest
import yaml

from flexarm_ros.core import params
from flexarm_ros.core.controller import Reference
from flexarm_ros.core.expr import parse_number
from flexarm_ros.core.perturbations import apply_faults, perturbations_from_events
from flexarm_ros.core.scenario import (
    ActuatorFault, apply_overrides, Collision, list_scenarios, load_scenario,
    SCENARIO_DIR, scenario_from_dict, ScenarioError, SensorConfig, SetpointReference,
    SinusoidReference, WaypointsReference)

PI = math.pi
X0_C = [PI / 8, -PI / 8, 0.01, 0.0, PI / 20, 0.0, 0.0, 0.0]


def starts_with(key):
    """Regex: the message starts with the key path ``key``."""
    return '^' + re.escape(key) + ': '


# ----------------------------------------------------------------------------
# The shipped scenarios.

EXPECTED = {
    'nominal': {
        'x0': [PI / 2, PI / 2, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01],
        'events': [],
    },
    'actuator_fault': {
        'x0': X0_C,
        'events': [ActuatorFault(start=12.0, end=math.inf, motor=1, mode='efficiency',
                                 efficiency=0.1)],
    },
    'collisions': {
        'x0': X0_C,
        'events': [
            Collision(start=10.0, end=12.0, link=1, position=1.0, force=(-1.0, -1.0),
                      mapping='paper'),
            Collision(start=25.0, end=27.0, link=2, position=1.0, force=(-1.0, -1.0),
                      mapping='paper'),
        ],
    },
}


def test_list_scenarios():
    assert set(EXPECTED) <= set(list_scenarios())


@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_shipped_scenario_values(name):
    scen = load_scenario(name)
    exp = EXPECTED[name]
    assert scen.name == name
    assert scen.description.startswith('Experiment ')
    assert 'paper reports' in scen.description
    assert scen.duration == 40.0
    assert scen.dt == 0.001
    assert scen.n_steps == 40000
    np.testing.assert_array_equal(scen.x0, np.array(exp['x0']))
    np.testing.assert_array_equal(scen.xhat0, np.zeros(8))
    assert list(scen.events) == exp['events']
    # Settings not restated by the scenario come from the shared file.
    shared = params.load_config()
    assert scen.controller.kp == tuple(shared['controller']['kp'])
    assert scen.controller.kd == tuple(shared['controller']['kd'])
    assert scen.observer.field == shared['observer']['field']
    assert scen.observer.gamma == tuple(shared['observer']['gamma'])
    assert scen.observer.eta == shared['observer']['eta']
    assert scen.observer.sigma == shared['observer']['sigma']
    assert scen.monitor.threshold == shared['monitor']['threshold']
    assert scen.monitor.dwell == shared['monitor']['dwell']
    assert scen.model == params.model_params()
    assert dict(scen.model_values) == {k: float(v) for k, v in shared['model'].items()}
    assert scen.sensors == SensorConfig()
    ref = scen.controller.reference
    assert ref == SinusoidReference(amplitude=(2.0, 2.0), omega=(0.05 * PI, 0.1 * PI))


def test_shipped_scenario_files_restate_no_settings():
    for name in EXPECTED:
        with open(os.path.join(SCENARIO_DIR, f'{name}.yaml'), encoding='utf-8') as f:
            doc = yaml.safe_load(f)
        assert not {'controller', 'observer', 'monitor', 'model'} & set(doc), name


def test_load_by_path_equals_by_name():
    path = os.path.join(SCENARIO_DIR, 'nominal.yaml')
    assert load_scenario(path) == load_scenario('nominal')
    assert load_scenario(pathlib.Path(path)) == load_scenario('nominal.yaml')
    assert load_scenario(path).source == path


def test_faults_and_collisions_properties():
    scen = load_scenario('collisions')
    assert scen.actuator_faults == ()
    assert len(scen.collisions) == 2
    assert scen.collisions[0].active(10.0)
    assert not scen.collisions[0].active(12.0)
    fault = load_scenario('actuator_fault').actuator_faults[0]
    assert fault.active(39.999)
    assert not fault.active(11.999)
    # the plant's fault kernel: motor 1 delivers efficiency 0.1 x the command once active
    rows = perturbations_from_events([fault]).fault_rows
    delivered = apply_faults(np.array([2.0, 2.0]), 12.0, rows)
    assert delivered[fault.motor - 1] == pytest.approx(0.2)
    assert delivered[2 - fault.motor] == 2.0


# ----------------------------------------------------------------------------
# Immutability and round trips.

def test_scenario_is_frozen():
    scen = load_scenario('nominal')
    with pytest.raises(dataclasses.FrozenInstanceError):
        scen.dt = 0.01
    with pytest.raises(ValueError):
        scen.x0[0] = 1.0
    with pytest.raises(TypeError):
        scen.model_values['J1'] = 1.0


@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_pickle_and_deepcopy(name):
    scen = load_scenario(name)
    for other in (pickle.loads(pickle.dumps(scen)), copy.deepcopy(scen)):
        assert other == scen
        assert other.source == scen.source
        assert other.model == scen.model
        assert not other.x0.flags.writeable


def test_x0_is_a_copy():
    init = [0.0] * 8
    scen = scenario_from_dict({'name': 'c', 'duration': 1.0, 'initial_state': init})
    init[0] = 5.0
    assert scen.x0[0] == 0.0


FULL = {
    'name': 'everything',
    'description': 'all features',
    'duration': 5.0,
    'dt': 0.0005,
    'initial_state': ['pi/4', 0, 0, 0, 0, 0, 0, 0],
    'observer_initial_state': [0.1, 0, 0, 0, 0, 0, 0, 0],
    'model': {'J1': 0.5, 'zeta2': '0.01*3'},
    'controller': {
        'kp': [2, 1],
        'reference': {'type': 'waypoints', 'times': [0, 1, 3],
                      'positions': [[0, 0], ['pi/2', 1], [0, -1]]},
    },
    'observer': {'field': 'closed_loop', 'eta': 0.01},
    'monitor': {'dwell': 0},
    'sensors': {'profile': 'realistic', 'seed': 7, 'torque_limit': [1, 2]},
    'events': [
        {'type': 'actuator_fault', 'start': 1, 'end': 2, 'motor': 2, 'mode': 'bias',
         'bias': -0.5},
        {'type': 'actuator_fault', 'start': 2, 'motor': 2, 'mode': 'stuck'},
        {'type': 'actuator_fault', 'start': 0, 'motor': 1, 'mode': 'zero'},
        {'type': 'collision', 'start': 3, 'link': 2, 'position': 0.5, 'force': [1, 0],
         'mapping': 'full'},
    ],
}


@pytest.mark.parametrize('name', sorted(EXPECTED) + ['<full>'])
def test_round_trip(name, tmp_path):
    scen = scenario_from_dict(FULL) if name == '<full>' else load_scenario(name)
    data = scen.to_dict()
    assert scenario_from_dict(data) == scen
    # Plain YAML, and the dict does not depend on the shared file.
    text = yaml.safe_dump(data)
    assert scenario_from_dict(yaml.safe_load(text), defaults={}) == scen
    path = tmp_path / 'rt.yaml'
    path.write_text(text)
    assert load_scenario(str(path)) == scen


def test_full_feature_values():
    scen = scenario_from_dict(FULL)
    assert scen.n_steps == 10000
    assert scen.model.J1 == 0.5
    assert scen.model_values['zeta2'] == pytest.approx(0.03)
    assert scen.controller.kp == (2.0, 1.0)
    assert scen.controller.kd == (1.5, 1.0)   # from the shared file
    assert scen.observer.gamma == (6.0, 11.0, 6.0, 3.0, 2.0)
    assert scen.observer.field == 'closed_loop'
    assert scen.monitor == dataclasses.replace(scen.monitor, threshold=0.05, dwell=0.0)
    assert scen.sensors == SensorConfig(profile='realistic', encoder_cpr=16384,
                                        tip_noise_std=1e-4, torque_limit=(1.0, 2.0),
                                        command_timeout=0.05, seed=7)
    assert scen.sensors.to_dict() == {'profile': 'realistic', 'seed': 7,
                                      'torque_limit': [1.0, 2.0]}
    assert scen.sensors.encoder_resolution == pytest.approx(2 * PI / 16384)
    assert scen.events[0] == ActuatorFault(1.0, 2.0, 2, 'bias', bias=-0.5)
    assert scen.events[1] == ActuatorFault(2.0, math.inf, 2, 'stuck')
    assert scen.events[1].to_dict()['end'] is None
    assert scen.events[3] == Collision(3.0, math.inf, 2, 0.5, (1.0, 0.0), 'full')


@pytest.mark.parametrize('profile, expected', [
    ('ideal', SensorConfig('ideal', 0, 0.0, (0.0, 0.0), 0.0, 0)),
    ('realistic', SensorConfig('realistic', 16384, 1e-4, (10.0, 5.0), 0.05, 0)),
])
def test_sensor_profiles(profile, expected):
    scen = scenario_from_dict({'name': 's', 'duration': 1, 'initial_state': [0] * 8,
                               'sensors': {'profile': profile}})
    assert scen.sensors == expected
    assert scen.sensors.to_dict() == {'profile': profile}


# ----------------------------------------------------------------------------
# References.

def test_default_reference_is_the_papers():
    ref = load_scenario('nominal').controller.reference
    kernel = Reference.sinusoid(ref.amplitude, ref.omega, ref.phase, ref.offset)
    for t in (0.0, 3.7, 25.0):
        pos, vel = np.split(kernel(t), 2)  # the controller's reference kernel
        np.testing.assert_allclose(pos, [2 * math.sin(0.05 * PI * t),
                                         2 * math.sin(0.1 * PI * t)], atol=1e-15)
        np.testing.assert_allclose(vel, [0.1 * PI * math.cos(0.05 * PI * t),
                                         0.2 * PI * math.cos(0.1 * PI * t)], atol=1e-15)


def test_waypoints_reference():
    ref = WaypointsReference(times=(1.0, 3.0, 4.0),
                             positions=((0.0, 1.0), (2.0, 1.0), (2.0, -1.0)))
    # at t = times[0] the kernel holds (rate 0: test_controller's rule); the removed
    # WaypointsReference.evaluate gave the first segment's slope there
    cases = [(0.0, [0, 1], [0, 0]), (1.0, [0, 1], [0, 0]), (2.0, [1, 1], [1, 0]),
             (3.5, [2, 0], [0, -2]), (4.0, [2, -1], [0, 0]), (9.0, [2, -1], [0, 0])]
    kernel = Reference.waypoints(ref.times, ref.positions)  # the controller's kernel
    for t, pos, vel in cases:
        p, v = np.split(kernel(t), 2)
        np.testing.assert_allclose(p, pos)
        np.testing.assert_allclose(v, vel)


def test_setpoint_and_partial_sinusoid():
    base = {'name': 'r', 'duration': 1, 'initial_state': [0] * 8}
    scen = scenario_from_dict({**base, 'controller': {
        'reference': {'type': 'setpoint', 'value': ['pi/4', 0]}}})
    assert scen.controller.reference == SetpointReference((PI / 4, 0.0))
    assert scen.controller.reference.type == 'setpoint'
    scen = scenario_from_dict({**base, 'controller': {'reference': {'amplitude': [1, 1]}}})
    assert scen.controller.reference == SinusoidReference((1.0, 1.0), (0.05 * PI, 0.1 * PI))


# ----------------------------------------------------------------------------
# Rejected files: each case is (replacement lines, key path that starts the message).

BASE = {
    'name': 'name: bad',
    'duration': 'duration: 10.0',
    'initial_state': 'initial_state: [0, 0, 0, 0, 0, 0, 0, 0]',
}
FAULT = ('events:\n  - {type: actuator_fault, start: 1.0, motor: 1, mode: efficiency, '
         'efficiency: 0.5}')
BIAS = 'events:\n  - {type: actuator_fault, start: 1.0, motor: 1, mode: bias, bias: 0.1}'
HIT = 'events:\n  - {type: collision, start: 1.0, end: 2.0, preset: O1, force: [1, 1]}'
HIT_LP = 'events:\n  - {type: collision, start: 1.0, link: 1, position: 1.0, force: [1, 1]}'
WAYPOINTS = ('controller:\n  reference:\n    type: waypoints\n    times: {times}\n'
             '    positions: [[0, 0], [1, 1], [2, 2]]')


def _sub(text, old, new):
    assert old in text, (old, text)
    return text.replace(old, new)


BAD = [
    # unknown keys
    ('unknown top-level key', {'speed': 'speed: 1'}, 'speed'),
    ('unknown nested key', {'controller': 'controller:\n  reference:\n    typo: 1'},
     'controller.reference.typo'),
    ('unknown observer key', {'observer': 'observer: {gain: 1}'}, 'observer.gain'),
    ('unknown sensors key', {'sensors': 'sensors: {noise: 1}'}, 'sensors.noise'),
    ('unknown fault key', {'events': _sub(FAULT, 'motor: 1', 'motor: 1, typo: 2')},
     'events[0].typo'),
    ('missing name', {'name': None}, 'name'),
    ('missing initial_state', {'initial_state': None}, 'initial_state'),
    # wrong types
    ('name not a string', {'name': 'name: 5'}, 'name'),
    ('description not a string', {'description': 'description: [a]'}, 'description'),
    ('duration is a list', {'duration': 'duration: [10]'}, 'duration'),
    ('kp is a number', {'controller': 'controller: {kp: 3}'}, 'controller.kp'),
    ('observer not a mapping', {'observer': 'observer: [1, 2]'}, 'observer'),
    ('events not a list', {'events': 'events: {type: collision}'}, 'events'),
    ('event not a mapping', {'events': 'events: [3]'}, 'events[0]'),
    ('bool as a number', {'dt': 'dt: true'}, 'dt'),
    ('encoder_cpr not an int', {'sensors': 'sensors: {encoder_cpr: 1.5}'},
     'sensors.encoder_cpr'),
    ('seed negative', {'sensors': 'sensors: {seed: -1}'}, 'sensors.seed'),
    ('tip noise negative', {'sensors': 'sensors: {tip_noise_std: -1.0e-4}'},
     'sensors.tip_noise_std'),
    ('unknown sensor profile', {'sensors': 'sensors: {profile: noisy}'}, 'sensors.profile'),
    ('unknown observer field', {'observer': 'observer: {field: open}'}, 'observer.field'),
    # wrong lengths
    ('initial_state of 7', {'initial_state': 'initial_state: [0, 0, 0, 0, 0, 0, 0]'},
     'initial_state'),
    ('observer_initial_state of 9', {'observer_initial_state':
                                     'observer_initial_state: [0, 0, 0, 0, 0, 0, 0, 0, 0]'},
     'observer_initial_state'),
    ('force of 3', {'events': _sub(HIT, '[1, 1]', '[1, 1, 1]')}, 'events[0].force'),
    ('gamma of 4', {'observer': 'observer: {gamma: [1, 2, 3, 4]}'}, 'observer.gamma'),
    ('torque_limit of 1', {'sensors': 'sensors: {torque_limit: [1]}'},
     'sensors.torque_limit'),
    # non-finite and out of range
    ('NaN eta', {'observer': 'observer: {eta: .nan}'}, 'observer.eta'),
    ('NaN in x0', {'initial_state': 'initial_state: [0, 0, 0, .nan, 0, 0, 0, 0]'},
     'initial_state[3]'),
    ('inf duration', {'duration': 'duration: .inf'}, 'duration'),
    ('-inf force', {'events': _sub(HIT, '[1, 1]', '[1, -.inf]')}, 'events[0].force[1]'),
    ('negative eta', {'observer': 'observer: {eta: -1.0}'}, 'observer.eta'),
    ('zero sigma', {'observer': 'observer: {sigma: 0}'}, 'observer.sigma'),
    ('negative gamma', {'observer': 'observer: {gamma: [6, 11, -6, 3, 2]}'},
     'observer.gamma[2]'),
    ('negative kd', {'controller': 'controller: {kd: [1, -1]}'}, 'controller.kd[1]'),
    ('zero threshold', {'monitor': 'monitor: {threshold: 0}'}, 'monitor.threshold'),
    ('negative dwell', {'monitor': 'monitor: {dwell: -0.5}'}, 'monitor.dwell'),
    ('negative dt', {'dt': 'dt: -0.001'}, 'dt'),
    ('dt too large', {'dt': 'dt: 0.1'}, 'dt'),
    ('dt too small', {'dt': 'dt: 1.0e-6'}, 'dt'),
    ('zero duration', {'duration': 'duration: 0'}, 'duration'),
    ('duration over an hour', {'duration': 'duration: 3601'}, 'duration'),
    ('duration not a multiple of dt', {'duration': 'duration: 10.0005'}, 'duration'),
    ('event start beyond duration', {'events': _sub(FAULT, 'start: 1.0', 'start: 10.0')},
     'events[0].start'),
    ('event start negative', {'events': _sub(FAULT, 'start: 1.0', 'start: -1')},
     'events[0].start'),
    ('end equal to start', {'events': _sub(HIT, 'end: 2.0', 'end: 1.0')}, 'events[0].end'),
    ('end before start', {'events': _sub(HIT, 'end: 2.0', 'end: 0.5')}, 'events[0].end'),
    ('efficiency above 1', {'events': _sub(FAULT, 'efficiency: 0.5', 'efficiency: 1.5')},
     'events[0].efficiency'),
    ('efficiency below 0', {'events': _sub(FAULT, 'efficiency: 0.5', 'efficiency: -0.1')},
     'events[0].efficiency'),
    ('efficiency missing', {'events': _sub(FAULT, ', efficiency: 0.5', '')},
     'events[0].efficiency'),
    ('efficiency on a bias fault', {'events': _sub(BIAS, 'bias: 0.1', 'efficiency: 0.5')},
     'events[0].efficiency'),
    ('bias on an efficiency fault', {'events': _sub(FAULT, 'motor: 1', 'motor: 1, bias: 1')},
     'events[0].bias'),
    ('bias missing', {'events': _sub(BIAS, ', bias: 0.1', '')}, 'events[0].bias'),
    ('unknown fault mode', {'events': _sub(BIAS, 'mode: bias, bias: 0.1', 'mode: broken')},
     'events[0].mode'),
    ('motor 3', {'events': _sub(FAULT, 'motor: 1', 'motor: 3')}, 'events[0].motor'),
    ('motor 1.0', {'events': _sub(FAULT, 'motor: 1', 'motor: 1.0')}, 'events[0].motor'),
    ('overlapping faults on a motor',
     {'events': FAULT + '\n  - {type: actuator_fault, start: 5, motor: 1, mode: zero}'},
     'events[1]'),
    ('link 0', {'events': _sub(HIT_LP, 'link: 1', 'link: 0')}, 'events[0].link'),
    ('position 1.5', {'events': _sub(HIT_LP, 'position: 1.0', 'position: 1.5')},
     'events[0].position'),
    ('position missing', {'events': _sub(HIT_LP, ', position: 1.0', '')},
     'events[0].position'),
    ('preset and link', {'events': _sub(HIT, 'preset: O1', 'preset: O1, link: 1')},
     'events[0].link'),
    ('unknown preset', {'events': _sub(HIT, 'preset: O1', 'preset: O3')}, 'events[0].preset'),
    ('unknown mapping', {'events': _sub(HIT, 'force:', 'mapping: rigid, force:')},
     'events[0].mapping'),
    ('unknown event type', {'events': 'events:\n  - {type: earthquake, start: 1}'},
     'events[0].type'),
    ('missing event type', {'events': 'events:\n  - {start: 1}'}, 'events[0].type'),
    ('missing force', {'events': _sub(HIT, ', force: [1, 1]', '')}, 'events[0].force'),
    ('unknown reference type',
     {'controller': 'controller:\n  reference: {type: square}'}, 'controller.reference.type'),
    ('sinusoid key on setpoint', {'controller': 'controller:\n  reference: '
                                                '{type: setpoint, value: [0, 0], omega: [1, 1]}'},
     'controller.reference.omega'),
    ('setpoint without value', {'controller': 'controller:\n  reference: {type: setpoint}'},
     'controller.reference.value'),
    ('non-increasing waypoint times', {'controller': WAYPOINTS.format(times='[0, 2, 2]')},
     'controller.reference.times[2]'),
    ('decreasing waypoint times', {'controller': WAYPOINTS.format(times='[0, 2, 1]')},
     'controller.reference.times[2]'),
    ('negative waypoint time', {'controller': WAYPOINTS.format(times='[-1, 2, 3]')},
     'controller.reference.times[0]'),
    ('waypoint count mismatch', {'controller': WAYPOINTS.format(times='[0, 1]')},
     'controller.reference.positions'),
    ('waypoint position of 3', {'controller': _sub(WAYPOINTS.format(times='[0, 1, 2]'),
                                                   '[1, 1]', '[1, 1, 1]')},
     'controller.reference.positions[1]'),
    ('single waypoint', {'controller': 'controller:\n  reference:\n    type: waypoints\n'
                                       '    times: [0]\n    positions: [[0, 0]]'},
     'controller.reference.times'),
    # expressions
    ('bad expression pi/', {'initial_state': "initial_state: ['pi/', 0, 0, 0, 0, 0, 0, 0]"},
     'initial_state[0]'),
    ('import expression', {'initial_state':
                           """initial_state: [0, '__import__("os")', 0, 0, 0, 0, 0, 0]"""},
     'initial_state[1]'),
    ('unknown name', {'initial_state': 'initial_state: [0, 0, foo, 0, 0, 0, 0, 0]'},
     'initial_state[2]'),
    ('division by zero', {'duration': "duration: '1/0'"}, 'duration'),
    # model overrides
    ('model unknown key', {'model': 'model: {J3: 1.0}'}, 'model.J3'),
    ('model J1 zero', {'model': 'model: {J1: 0}'}, 'model.J1'),
    ('model J1 negative', {'model': 'model: {J1: -0.447}'}, 'model.J1'),
    ('model zeta negative', {'model': 'model: {zeta1: -0.01}'}, 'model.zeta1'),
    ('model NaN', {'model': 'model: {h1: .nan}'}, 'model.h1'),
    ('model not a mapping', {'model': 'model: [1]'}, 'model'),
]


def _write(tmp_path, replacements):
    lines = dict(BASE)
    lines.update(replacements)
    path = tmp_path / 'bad.yaml'
    path.write_text('\n'.join(v for v in lines.values() if v is not None) + '\n')
    return path


@pytest.mark.parametrize('replacements, key', [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_file_rejected(tmp_path, replacements, key):
    path = _write(tmp_path, replacements)
    with pytest.raises(ScenarioError, match=starts_with(key)) as info:
        load_scenario(str(path))
    assert str(path) in str(info.value)
    assert info.value.key == key
    assert isinstance(info.value, params.ParameterError)
    assert isinstance(info.value, ValueError)


def test_bad_file_base_is_valid(tmp_path):
    assert load_scenario(str(_write(tmp_path, {}))).n_steps == 10000


RAW_BAD = [
    ('duplicate top-level key', 'name: a\nname: b\nduration: 1\n', 'name'),
    ('duplicate nested key', 'observer:\n  eta: 1.0\n  eta: 2.0\n', 'observer.eta'),
    ('duplicate key in an event',
     'events:\n  - {type: collision, start: 1, start: 2}\n', 'events[0].start'),
]


@pytest.mark.parametrize('text, key', [c[1:] for c in RAW_BAD], ids=[c[0] for c in RAW_BAD])
def test_duplicate_keys_rejected(tmp_path, text, key):
    path = tmp_path / 'dup.yaml'
    path.write_text(text)
    with pytest.raises(ScenarioError, match=starts_with(key) + 'duplicate key'):
        load_scenario(str(path))


@pytest.mark.parametrize('text, message', [
    ('', 'scenario file is empty'),
    ('# only a comment\n', 'scenario file is empty'),
    ('- a\n- b\n', 'expected a mapping'),
    ('just text\n', 'expected a mapping'),
    ('name: [unclosed\n', 'not valid YAML'),
    ('name: a\n---\nname: b\n', 'not valid YAML'),
])
def test_bad_document_rejected(tmp_path, text, message):
    path = tmp_path / 'doc.yaml'
    path.write_text(text)
    with pytest.raises(ScenarioError, match='^' + re.escape(str(path)) + ': ' + message):
        load_scenario(str(path))


def test_missing_file(tmp_path):
    path = str(tmp_path / 'nope.yaml')
    with pytest.raises(ScenarioError, match=re.escape(path) + ': scenario file not found'):
        load_scenario(path)


def test_unknown_scenario_name_lists_the_known_ones():
    with pytest.raises(ScenarioError, match='no_such_scenario.yaml.*nominal'):
        load_scenario('no_such_scenario')


def test_dict_not_a_mapping():
    with pytest.raises(ScenarioError, match='^scenario: expected a mapping'):
        scenario_from_dict([1, 2])


def test_dict_error_names_the_source():
    with pytest.raises(ScenarioError, match=r'^dt: .*\(in here\)$'):
        scenario_from_dict({'name': 'x', 'duration': 1, 'initial_state': [0] * 8,
                            'dt': 0}, source='here')


# ----------------------------------------------------------------------------
# Overrides.

@pytest.mark.parametrize('name, items, check', [
    ('nominal', ['observer.eta=0.01'], lambda s: s.observer.eta == 0.01),
    ('nominal', ['observer.eta = 1.0e-2'], lambda s: s.observer.eta == 0.01),
    ('nominal', ['observer.field=open_loop'], lambda s: s.observer.field == 'open_loop'),
    ('nominal', ['observer.gamma=[1, 2, 3, 4, 5]'],
     lambda s: s.observer.gamma == (1.0, 2.0, 3.0, 4.0, 5.0)),
    ('nominal', ['initial_state[0]=pi/4'], lambda s: s.x0[0] == PI / 4),
    ('nominal', ['duration=20', 'dt=0.002'], lambda s: s.n_steps == 10000),
    ('nominal', ['model.J1=0.5'], lambda s: s.model.J1 == 0.5),
    ('nominal', ['monitor.threshold=0.1', 'monitor.threshold=0.2'],
     lambda s: s.monitor.threshold == 0.2),
    ('nominal', ['sensors.profile=realistic'], lambda s: s.sensors.encoder_cpr == 16384),
    ('nominal', ['sensors.profile=realistic', 'sensors.seed=3'],
     lambda s: s.sensors.seed == 3 and s.sensors.tip_noise_std == 1e-4),
    ('nominal', ['controller.reference.type=setpoint', 'controller.reference.value=[0, 1]'],
     lambda s: s.controller.reference == SetpointReference((0.0, 1.0))),
    ('nominal', ['controller.reference.value=[0, 1]', 'controller.reference.type=setpoint'],
     lambda s: s.controller.reference == SetpointReference((0.0, 1.0))),
    ('nominal', ['controller.reference.omega[1]=pi'],
     lambda s: s.controller.reference.omega == (0.05 * PI, PI)),
    ('actuator_fault', ['events=[]'], lambda s: s.events == ()),
    ('actuator_fault', ['events[0].efficiency=0.5'], lambda s: s.events[0].efficiency == 0.5),
    ('actuator_fault', ['events[0].end=20'], lambda s: s.events[0].end == 20.0),
    ('actuator_fault', ['events[0].mode=bias', 'events[0].bias=0.2'],
     lambda s: s.events[0] == ActuatorFault(12.0, math.inf, 1, 'bias', bias=0.2)),
    ('actuator_fault', ['events[0].mode=zero'],
     lambda s: s.events[0] == ActuatorFault(12.0, math.inf, 1, 'zero')),
    ('collisions', ['events[0].preset=O2e'],
     lambda s: s.events[0].link == 2 and s.events[0].start == 10.0),
    ('collisions', ['events[1].mapping=full', 'events[1].force=[0, -2]'],
     lambda s: s.events[1].mapping == 'full' and s.events[1].force == (0.0, -2.0)),
])
def test_overrides_apply(name, items, check):
    scen = load_scenario(name)
    new = apply_overrides(scen, items)
    assert check(new)
    assert new != scen
    assert scen == load_scenario(name)   # the original is untouched
    assert scenario_from_dict(new.to_dict()) == new


def test_with_overrides_mapping_and_kwargs():
    scen = load_scenario('nominal')
    assert scen.with_overrides({'observer.eta': 0.02}).observer.eta == 0.02
    assert scen.with_overrides(observer__sigma=0.5).observer.sigma == 0.5
    assert scen.with_overrides(duration=10).n_steps == 10000
    assert scen.with_overrides() == scen
    assert scen.with_overrides(name='other').name == 'other'


@pytest.mark.parametrize('items, key', [
    (['observer.eta=-1'], 'observer.eta'),
    (['observer.eta=.nan'], 'observer.eta'),
    (['observer.eta='], 'observer.eta'),
    (['observer.typo=1'], 'observer.typo'),
    (['typo=1'], 'typo'),
    (['controller.kp=[1]'], 'controller.kp'),
    (['controller.kp.x=1'], 'controller.kp.x'),
    (['initial_state[8]=0'], 'initial_state[8]'),
    (['events[0].start=1'], 'events[0]'),
    (['dt=0.0007'], 'duration'),
    (['observer.eta=[1, '], 'observer.eta'),
    (['observer.eta={a: 1, a: 2}'], 'observer.eta'),
    (['model.J1=0'], 'model.J1'),
    (['sensors.profile=noisy'], 'sensors.profile'),
])
def test_overrides_rejected(items, key):
    with pytest.raises(ScenarioError, match=starts_with(key)):
        apply_overrides(load_scenario('nominal'), items)


@pytest.mark.parametrize('item', ['noequals', '=1', 'a..b=1', 'a[x]=1'])
def test_malformed_override_items(item):
    with pytest.raises(ScenarioError):
        apply_overrides(load_scenario('nominal'), [item])


# ----------------------------------------------------------------------------
# Expression parser.

@pytest.mark.parametrize('value, expected', [
    ('pi/8', PI / 8),
    ('-pi/8', -PI / 8),
    ('0.05*pi', 0.05 * PI),
    ('pi/20', PI / 20),
    ('+pi', PI),
    ('-(-2)', 2.0),
    ('(1 + 2) * 3', 9.0),
    ('2**3', 8.0),
    ('pi**2 / 4', PI ** 2 / 4),
    ('1e-3', 1e-3),
    ('  3  ', 3.0),
    ('7 - 2 - 1', 4.0),
    (5, 5.0),
    (2.5, 2.5),
    (-0.0, 0.0),
    (np.float64(1.5), 1.5),
    (np.int64(4), 4.0),
])
def test_parse_number_accepts(value, expected):
    result = parse_number(value, 'k')
    assert isinstance(result, float)
    assert result == expected


@pytest.mark.parametrize('value', [
    'foo', 'pi/', '__import__("os")', 'abs(1)', 'math.pi', 'pi.real', '[1]', '"a"',
    '1 if 1 else 2', 'lambda: 1', '1; 2', 'x = 1', '2 < 3', 'pi % 2', '7 // 2', '1 << 2',
    '~1', 'not 1', 'True', 'None', 'e', 'nan', 'inf', '1j', '', '   ', '1' * 300,
    '(' * 150 + '1' + ')' * 150,
])
def test_parse_number_rejects_expressions(value):
    with pytest.raises(ScenarioError, match=r'^initial_state\[2\]: cannot parse'):
        parse_number(value, 'initial_state[2]')


@pytest.mark.parametrize('value, message', [
    (True, 'expected a number'),
    (None, 'expected a number'),
    ([1.0], 'expected a number'),
    ({'a': 1}, 'expected a number'),
    (float('nan'), 'must be finite'),
    (float('inf'), 'must be finite'),
    (10 ** 400, 'must be finite'),
    ('1e400', 'must be finite'),
    ('1/0', 'cannot evaluate'),
    ('10.0**400', 'cannot evaluate'),
    ('(-8)**0.5', 'cannot parse'),
])
def test_parse_number_rejects_values(value, message):
    with pytest.raises(ScenarioError, match='^x.y: ' + message) as info:
        parse_number(value, 'x.y')
    assert info.value.key == 'x.y'


def test_parse_number_message_format():
    with pytest.raises(ScenarioError) as info:
        parse_number('foo', 'initial_state[2]')
    assert str(info.value) == "initial_state[2]: cannot parse 'foo' as a number"
