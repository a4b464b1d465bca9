"""
Regression tests of the YAML and bag-metadata defects of issue 9.

Alias bombs, self-referencing aliases and deep nesting in scenario files,
``-p`` values and the plant's ``events`` parameter; bounded excerpts of
values in error messages; binary files and directories given as scenarios;
malformed ``metadata.yaml`` of rosbag2 directories.
"""

import pytest
import yaml

from flexarm_ros.core import yamlsafe
from flexarm_ros.core.params import load_config, ParameterError
from flexarm_ros.core.scenario import (
    apply_overrides, load_scenario, scenario_from_dict, ScenarioError)
from flexarm_ros.core.yamlsafe import excerpt, safe_load, YamlLoadError

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

BOMB = '\n'.join(
    ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    + [f'{c}: &{c} [' + ','.join([f'*{p}'] * 9) + ']'
       for p, c in zip('abcdefgh', 'bcdefghi')]) + '\n'


def test_safe_load_refuses_an_alias_bomb_without_expanding_it():
    with pytest.raises(YamlLoadError, match=r'aliases \(\*a\) are not allowed \(line 2\)'):
        safe_load(BOMB, source='bomb.yaml')


def test_safe_load_refuses_a_self_referencing_alias():
    with pytest.raises(YamlLoadError, match='aliases'):
        safe_load('&a [*a]')


def test_safe_load_bounds_the_nesting_depth():
    with pytest.raises(YamlLoadError, match='nested deeper than 64 levels'):
        safe_load('[' * 100000)
    assert safe_load('[' * 64 + ']' * 64) is not None


def test_safe_load_bounds_the_size():
    with pytest.raises(YamlLoadError, match='longer than 10 characters'):
        safe_load('a: 12345678', max_bytes=10)


def test_safe_load_refuses_duplicate_keys_with_their_path():
    with pytest.raises(YamlLoadError, match=r'^a\.b: duplicate key \(lines 2 and 3\)') as exc:
        safe_load('a:\n  b: 1\n  b: 2\n')
    assert exc.value.key == 'a.b'


def test_yaml_load_error_is_a_value_error_and_a_yaml_error():
    with pytest.raises(ValueError):
        safe_load('a: [1')
    with pytest.raises(yaml.YAMLError):
        safe_load('a: [1')


def test_safe_load_turns_constructor_failures_into_its_error():
    # More digits than int() converts, and an impossible date.
    with pytest.raises(YamlLoadError, match='cannot construct'):
        safe_load('a: ' + '1' * 5000)
    with pytest.raises(YamlLoadError):
        safe_load('a: 2020-13-45')


def test_excerpt_is_bounded():
    text = excerpt('x' * 10 ** 6)
    assert len(text) <= yamlsafe.EXCERPT_LENGTH
    nested = [[list(range(1000))] * 1000] * 1000
    assert len(excerpt(nested)) <= yamlsafe.EXCERPT_LENGTH
    assert excerpt(0.25) == '0.25'


def test_scenario_files_with_aliases_or_deep_nesting_are_refused(tmp_path):
    bomb = tmp_path / 'bomb.yaml'
    bomb.write_text(BOMB)
    with pytest.raises(ScenarioError, match='bomb.yaml: YAML aliases'):
        load_scenario(str(bomb))
    rec = tmp_path / 'rec.yaml'
    rec.write_text('name: &a [*a]\n')
    with pytest.raises(ScenarioError, match='aliases'):
        load_scenario(str(rec))
    deep = tmp_path / 'deep.yaml'
    deep.write_text('name: x\nduration: ' + '[' * 100000 + '\n')
    with pytest.raises(ScenarioError, match='deep.yaml: nested deeper'):
        load_scenario(str(deep))


def test_duplicate_key_in_a_file_keeps_its_path_and_file(tmp_path):
    path = tmp_path / 'dup.yaml'
    path.write_text('name: a\nduration: 1\nduration: 2\ninitial_state: [0,0,0,0,0,0,0,0]\n')
    with pytest.raises(ScenarioError, match=r'^duration: duplicate key .*dup\.yaml'):
        load_scenario(str(path))


@pytest.mark.parametrize('value', ['&a [*a]', '[' * 100000, '&x 1'])
def test_overrides_with_aliases_or_deep_nesting_are_refused(value):
    scenario = load_scenario('nominal')
    if value == '&x 1':  # an anchor without an alias is harmless
        assert apply_overrides(scenario, [f'duration={value}']).duration == 1.0
        return
    with pytest.raises(ScenarioError, match='^duration: cannot parse value') as exc:
        apply_overrides(scenario, [f'duration={value}'])
    assert len(str(exc.value)) < 400


def test_error_messages_quote_a_bounded_excerpt_of_the_value():
    data = {'name': 'x', 'duration': 1.0, 'initial_state': [0.0] * 8,
            'events': [{'type': 'collision', 'start': 0.5, 'preset': 'O1',
                        'force': ['1' * 300, 0]}]}
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data)
    assert str(exc.value).startswith('events[0].force[0]: cannot parse')
    assert len(str(exc.value)) < 200
    data = {'name': ['x' * 100] * 10 ** 5, 'duration': 1.0, 'initial_state': [0.0] * 8}
    with pytest.raises(ScenarioError, match='^name: expected a string') as exc:
        scenario_from_dict(data)
    assert len(str(exc.value)) < 200


def test_parse_events_refuses_an_alias_bomb_quickly():
    common = pytest.importorskip('flexarm_ros.nodes.common')
    text = BOMB.replace('\n', ', ').join('{}').replace(', }', '}')
    assert len(text) < 400
    with pytest.raises(ValueError, match='aliases') as exc:
        common.parse_events(text)
    assert len(str(exc.value)) < 400


def test_binary_scenario_file_error_names_the_file(tmp_path):
    path = tmp_path / 'binary.yaml'
    path.write_bytes(b'\x89PNG\r\n\x1a\n\x9d\xff\xfe')
    with pytest.raises(ScenarioError, match=r'binary\.yaml: not a UTF-8 text file'):
        load_scenario(str(path))


def test_a_directory_given_as_scenario_is_named_a_directory(tmp_path, monkeypatch):
    (tmp_path / 'somedir').mkdir()
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError, match='somedir: is a directory'):
        load_scenario('somedir')


def test_parameter_files_refuse_aliases(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**:\n  ros__parameters: &a {x: *a}\n')
    with pytest.raises(ParameterError, match='aliases'):
        load_config(str(path))


def test_parameter_files_are_read_again_when_they_change(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**:\n  ros__parameters: {monitor: {dwell: 1.5}}\n')
    first = load_config(str(path))
    first['monitor']['dwell'] = -1.0  # the caller's copy: the next read does not see it
    assert load_config(str(path))['monitor']['dwell'] == 1.5
    path.write_text('/**:\n  ros__parameters: {monitor: {dwell: 0.25, eta: 1}}\n')
    assert load_config(str(path))['monitor'] == {'dwell': 0.25, 'eta': 1}
    path.write_text('/**: [\n')
    with pytest.raises(ParameterError, match='not valid YAML'):
        load_config(str(path))
    path.unlink()
    with pytest.raises(ParameterError, match='cannot read'):
        load_config(str(path))


# ----------------------------------------------------------------------------
# rosbag2 metadata.yaml with fields of the wrong type (defect 9).

def _bag_dir(tmp_path, info):
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'metadata.yaml').write_text(
        yaml.safe_dump({'rosbag2_bagfile_information': info}))
    (bag / 'x.mcap').write_bytes(b'')
    return bag


@pytest.mark.parametrize('info, where', [
    ({'storage_identifier': 'mcap', 'relative_file_paths': [1]}, r'relative_file_paths\[0\]'),
    ({'relative_file_paths': 'x.mcap'}, 'relative_file_paths: expected a list'),
    ({'storage_identifier': ['mcap']}, 'storage_identifier: expected a string'),
    ({'topics_with_message_count': [3]}, r'topics_with_message_count\[0\]: expected a mapping'),
    ({'topics_with_message_count': [{'topic_metadata': {'name': 5}}]},
     r'topic_metadata\.name: expected a string'),
    ({'topics_with_message_count': [{'message_count': 'many'}]}, 'message_count'),
])
def test_bag_metadata_of_the_wrong_shape_is_a_bag_error(tmp_path, info, where):
    bag_mod = pytest.importorskip('flexarm_ros.bag')
    bag = _bag_dir(tmp_path, info)
    with pytest.raises(bag_mod.BagError, match=where):
        bag_mod.open_bag(str(bag))


def test_cli_tools_exit_2_on_bad_bag_metadata(tmp_path, capsys):
    pytest.importorskip('flexarm_ros.bag')
    from flexarm_ros.cli.analyze import main as analyze_main
    from flexarm_ros.cli.plot import main as plot_main
    bag = _bag_dir(tmp_path, {'relative_file_paths': [1]})
    for main in (analyze_main, plot_main):
        assert main([str(bag), '--quiet'] if main is analyze_main
                    else [str(bag), '--out', str(tmp_path / 'figs')]) == 2
        err = capsys.readouterr().err
        assert 'relative_file_paths[0]: expected a file name, got 1' in err
        assert 'Traceback' not in err


def test_recover_hint_names_allow_truncated_first(tmp_path):
    reader = pytest.importorskip('flexarm_ros.bag.reader')
    hint = reader._recover_hint('x.mcap')
    assert hint.index('--allow-truncated') < hint.index('mcap recover')
    assert 'github.com/foxglove/mcap' in hint
