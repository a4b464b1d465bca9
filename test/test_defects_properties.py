"""
Property-based tests of the scenario loader (issue 9).

Random scenario dicts, YAML texts and ``-p KEY=VALUE`` overrides (keys from
the real schema and some that are not, values NaN, infinite, huge,
negative, of the wrong type, strings, nested lists and mappings) go through
:func:`load_scenario`, :func:`scenario_from_dict` and
:func:`apply_overrides`. What must hold: the result is a valid
:class:`Scenario` or a :class:`ScenarioError` (a ``ValueError``) whose
message names its key path; no other exception escapes, and a rejected
override leaves the input scenario as it was.
"""

import copy
import math

from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import pytest
import yaml

from flexarm_ros.core.scenario import (
    apply_overrides, load_scenario, Scenario, scenario_from_dict, ScenarioError)

SETTINGS = settings(max_examples=200, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
#: For the tests whose examples are larger (whole scenarios).
SETTINGS_LARGE = settings(SETTINGS, max_examples=100)

BASE = load_scenario('actuator_fault')
COLLISIONS = load_scenario('collisions')


def _paths(value, prefix=''):
    """Every key path of a nested dict/list, leaves and inner nodes."""
    out = [prefix] if prefix else []
    if isinstance(value, dict):
        for key, item in value.items():
            out += _paths(item, f'{prefix}.{key}' if prefix else key)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            out += _paths(item, f'{prefix}[{i}]')
    return out


SCHEMA_KEYS = sorted(set(_paths(BASE.to_dict()) + _paths(COLLISIONS.to_dict()) + [
    'events[0].mode', 'events[0].type', 'events[0].preset', 'events[0].bias',
    'events[1].start', 'controller.reference.type', 'controller.reference.value',
    'controller.reference.times', 'controller.reference.points', 'sensors.profile',
    'sensors.seed', 'sensors.encoder_cpr', 'model.m1', 'nonsense', 'observer.nonsense',
    'events[7].start', 'initial_state[9]', 'name.sub', 'dt[0]']))

SCALARS = st.one_of(
    st.none(), st.booleans(),
    st.integers(), st.integers(min_value=-10 ** 400, max_value=10 ** 400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0.0, -0.0,
                     -1.0, 1e-5, 1e-2, 0.5, 2, 12, 40, 3600, 3601]),
    st.text(max_size=30),
    st.sampled_from(['pi', 'pi/8', '-pi/8', '1/0', 'pi**pi**pi**pi', '1e999', '(' * 300,
                     'efficiency', 'bias', 'zero', 'stuck', 'collision', 'actuator_fault',
                     'O1', 'O2e', 'paper', 'full', 'open_loop', 'closed_loop', 'sinusoid',
                     'setpoint', 'waypoints', 'ideal', 'realistic', '']),
)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=9),
    st.dictionaries(st.sampled_from(['type', 'start', 'end', 'motor', 'mode', 'x', 'value',
                                     'efficiency', 'preset', 'force']), inner, max_size=5)),
    max_leaves=10)


def _yaml_text(value):
    """One-line YAML of ``value`` (as a user would write it after ``KEY=``)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10 ** 6)
    return text[:-4].strip() if text.endswith('...\n') else text.strip()


OVERRIDE_TEXTS = st.one_of(VALUES.map(_yaml_text), st.text(max_size=40),
                           st.sampled_from(['&a [*a]', '[' * 200, '{a: 1, a: 2}', '!!binary x',
                                            '!!python/object:os.system', '2020-13-45',
                                            '1' * 5000, '*x', '- a\n- b', ': :']))


def _check_error(exc):
    """Check the loader's clear error: a ValueError whose message names its key path."""
    assert isinstance(exc, ScenarioError) and isinstance(exc, ValueError)
    message = str(exc)
    assert message and '\n' not in message.strip() or 'YAML' in message
    assert exc.key, message
    key = str(exc.key)
    assert key[:30] in message or repr(key)[1:30] in message, message
    assert len(message) < 2000, message


def _snapshot(scenario):
    return repr(scenario.to_dict()), scenario.source


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(SCHEMA_KEYS), OVERRIDE_TEXTS), min_size=1,
                max_size=3),
       st.sampled_from([BASE, COLLISIONS]))
def test_overrides_give_a_scenario_or_a_clear_error(items, base):
    before = _snapshot(base)
    try:
        result = apply_overrides(base, [f'{key}={text}' for key, text in items])
    except ScenarioError as exc:
        _check_error(exc)
    else:
        assert isinstance(result, Scenario)
        assert scenario_from_dict(result.to_dict(), defaults=result.to_dict()) == result
    assert _snapshot(base) == before


@SETTINGS
@given(st.text(max_size=30), st.text(max_size=30))
def test_overrides_with_random_keys_give_a_clear_error(key, text):
    before = _snapshot(BASE)
    try:
        apply_overrides(BASE, [f'{key}={text}'])
    except ScenarioError as exc:
        _check_error(exc)
    assert _snapshot(BASE) == before


def _set(data, path, value):
    """Set ``value`` at a key path like ``events[0].force[1]`` if the path exists."""
    import re
    parts = []
    for segment in path.split('.'):
        name, *indexes = re.split(r'\[(\d+)\]', segment)
        parts.append(name)
        parts += [int(i) for i in indexes if i]
    node = data
    for part in parts[:-1]:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            return
    try:
        node[parts[-1]] = value
    except (IndexError, TypeError):
        pass


@SETTINGS_LARGE
@given(st.lists(st.tuples(st.sampled_from(SCHEMA_KEYS), VALUES), min_size=1, max_size=4),
       st.sampled_from([BASE, COLLISIONS]))
def test_scenario_dicts_give_a_scenario_or_a_clear_error(changes, base):
    data = base.to_dict()
    for path, value in changes:
        _set(data, path, value)
    given_data = repr(data)
    try:
        result = scenario_from_dict(data)
    except ScenarioError as exc:
        _check_error(exc)
    else:
        assert isinstance(result, Scenario)
    assert repr(data) == given_data  # the input is not modified


@pytest.fixture(scope='module')
def scenario_dir(tmp_path_factory):
    return tmp_path_factory.mktemp('scenarios')


@SETTINGS_LARGE
@given(text=st.one_of(
    st.lists(st.tuples(st.sampled_from(SCHEMA_KEYS), VALUES), max_size=4).map(
        lambda changes: _mutated_yaml(changes)),
    st.text(max_size=200),
    st.binary(max_size=100).map(lambda b: b.decode('latin-1'))))
def test_scenario_files_give_a_scenario_or_a_clear_error(scenario_dir, text):
    path = scenario_dir / 'random.yaml'
    path.write_text(text, encoding='utf-8', errors='surrogateescape')
    try:
        result = load_scenario(str(path))
    except ScenarioError as exc:
        _check_error(exc)
    else:
        assert isinstance(result, Scenario)


def _mutated_yaml(changes):
    data = copy.deepcopy(BASE.to_dict())
    for path, value in changes:
        _set(data, path, value)
    return yaml.safe_dump(data)
