"""Tests of the residual detector in campaigns: its grid rows, the scoring, the report."""

import json
import math
import os

import numpy as np
import pytest

from flexarm_ros.campaign.engine import run_campaign
from flexarm_ros.campaign.report import write_report
from flexarm_ros.campaign.residual import _scored, decision_label, PAIR, truth_label
from flexarm_ros.campaign.residual_report import confusion, TRUTHS
from flexarm_ros.campaign.runs import run_one
from flexarm_ros.campaign.spec import expand, spec_from_dict, SpecError
from flexarm_ros.core.metrics import summarize
from flexarm_ros.core.scenario import scenario_from_dict
from flexarm_ros.core.simulator import Simulation

SPEC = {
    'name': 'tinyres', 'base': 'actuator_fault', 'runs': 4, 'seed': 11, 'duration': 6.0,
    # the events after the residual detector's 2 s activation (and its start transient)
    'events': {'kinds': {'none': 1, 'actuator_fault': 1, 'collision': 1},
               'start': [3.5, 4.0],
               'actuator_fault': {'modes': ['bias'], 'bias': [0.4, 0.6]},
               'collision': {'duration': [0.5, 1.0], 'force': [2.0, 3.0]}},
    'detector': {'threshold': [0.05], 'dwell': [1.5]},
    'residual': {'scale': [1.0, 2.0], 'dwell': [0.05, 0.1]},
}


def _spec(**changes):
    data = json.loads(json.dumps(SPEC))
    data.update(changes)
    return spec_from_dict(data)


def test_bad_residual_grid_names_the_key():
    data = json.loads(json.dumps(SPEC))
    data['residual'] = {'scale': [0.0]}
    with pytest.raises(SpecError, match=r'^residual.scale: .*scales must be finite and > 0'):
        spec_from_dict(data, source='s.yaml')
    data['residual'] = {'dwell': [-1.0]}
    with pytest.raises(SpecError, match=r'^residual.dwell:'):
        spec_from_dict(data, source='s.yaml')


def test_residual_rows_equal_the_simulations_residual_detector():
    spec = _spec(events=dict(SPEC['events'], kinds={'actuator_fault': 1}))
    run_id, data, facts = expand(spec, spec.base)[0]
    res = run_one(run_id, data, [0.05], [1.5], spec.attribution_window, facts,
                  residual=([1.0, 2.0], [0.05, 0.1]))
    rows = [g for g in res['grid'] if g['detector'] == 'residual']
    assert [(g['threshold'], g['dwell']) for g in rows] == [
        (1.0, 0.05), (1.0, 0.1), (2.0, 0.05), (2.0, 0.1)]
    assert [g['detector'] for g in res['grid']].count('paper') == 1
    # the run at the scenario's own residual setting, as flexarm-sim runs it
    own = json.loads(json.dumps(data))
    own['monitor'] = dict(own.get('monitor') or {}, detector='both')
    sc = scenario_from_dict(own)
    series = Simulation.from_scenario(sc).run()
    summary = summarize(series, [ev.to_dict() for ev in sc.events], sc.dt)
    ev = summary['residual']['events'][0]
    row = rows[0]
    assert sc.monitor.residual_dwell == 0.05 and row['detected'] == ev['detected']
    assert ev['detected'] and row['detection_delay'] == pytest.approx(ev['detection_delay'],
                                                                      abs=1e-12)
    assert row['detection_delay'] < 0.5  # a 0.4-0.6 N m bias
    # a bias of motor 1 is a torque on joint 1, as a link-1 contact; of motor 2 a fault
    assert row['indistinguishable'] == (facts_motor(row) == 1)
    assert row['where_ok'] == 1.0, (row['truth'], row['decision'])
    assert row.get('hint_ok', 1.0) == 1.0  # a bias does not follow the command
    # the isolated size is the bias, to within what the window's rise leaves
    est = row[f'torque_{facts_motor(row)}_est']
    assert est == pytest.approx(row['bias'], rel=0.35)
    # the noise floor of the run is in its row
    assert math.isfinite(res['run']['residual_stat_max'])
    # doubling the thresholds can only delay or lose the detection
    hi = rows[2]
    assert (not hi['detected']) or hi['detection_delay'] >= row['detection_delay']


def facts_motor(row):
    """Return the row's motor."""
    return int(row['motor'])


def _fact(kind, motor=0, link=0, mode=''):
    return {'kind': kind, 'motor': motor, 'link': link, 'mode': mode, 'event_start': 10.0}


def _decision(cls, motor=0, link=0, follows=0.0):
    return {'class': float(cls), 'motor': float(motor), 'link': float(link), 'time': 10.3,
            'torque_1': 0.1, 'torque_2': 0.0, 'follows': follows}


NAN = math.nan


@pytest.mark.parametrize('facts, decision, pair, class_ok, where_ok, hint_ok', [
    (_fact('actuator_fault', motor=1, mode='efficiency'), _decision(3, 1, 1, 1.0), True, NAN,
     1, 1),
    (_fact('actuator_fault', motor=1, mode='efficiency'), _decision(3, 1, 1, 0.0), True, NAN,
     1, 0),
    (_fact('actuator_fault', motor=1, mode='bias'), _decision(3, 1, 1, 0.0), True, NAN, 1, 1),
    (_fact('actuator_fault', motor=1, mode='bias'), _decision(2, link=2), True, NAN, 0, NAN),
    (_fact('collision', link=1), _decision(3, 1, 1, 0.0), True, NAN, 1, 1),
    (_fact('collision', link=1), _decision(3, 1, 1, 1.0), True, NAN, 1, 0),
    (_fact('actuator_fault', motor=2, mode='zero'), _decision(1, motor=2, follows=1.0), False,
     1, 1, NAN),
    (_fact('actuator_fault', motor=2, mode='zero'), _decision(2, link=2), False, 0, 0, NAN),
    (_fact('collision', link=2), _decision(2, link=2), False, 1, 1, NAN),
    (_fact('collision', link=2), _decision(1, motor=2), False, 0, 0, NAN),
])
def test_scoring_of_a_decision(facts, decision, pair, class_ok, where_ok, hint_ok):
    out = _scored(facts, decision)
    assert out['indistinguishable'] is pair

    def same(a, b):
        return (math.isnan(a) and math.isnan(b)) or a == b

    assert same(out['class_ok'], class_ok) and same(out['where_ok'], where_ok)
    assert same(out.get('hint_ok', NAN), hint_ok)
    assert out['isolation_delay'] == pytest.approx(0.3)
    assert decision_label(None) == 'none' and truth_label(_fact('none')) == 'none'
    assert math.isnan(_scored(facts, None)['where_ok'])


def test_a_link_2_contact_through_a_joint_is_degenerate():
    facts = _fact('collision', link=2)
    out = _scored(facts, _decision(1, motor=2), true=np.array([0.004, -0.3]))
    assert out['degenerate'] and out['degenerate_ok'] == 1.0 and math.isnan(out['where_ok'])
    out = _scored(facts, _decision(1, motor=2), true=np.array([0.2, -0.3]))
    assert not out['degenerate'] and out['where_ok'] == 0.0
    assert out['torque_1_true'] == 0.2 and out['torque_2_true'] == -0.3


def test_confusion_counts_and_accuracies():
    base = {'detector': 'residual', 'threshold': 1.0, 'dwell': 0.05, 'converged': True,
            'convergence_time': 0.5, 'event_start': 10.0, 'isolation_delay': 0.3}
    rows = []
    for facts, decision in [(_fact('actuator_fault', motor=1, mode='zero'),
                             _decision(3, 1, 1, 1.0)),
                            (_fact('actuator_fault', motor=2, mode='zero'), _decision(1, 2)),
                            (_fact('collision', link=2), _decision(1, 2)),
                            (_fact('collision', link=1), _decision(3, 1, 1, 1.0)),
                            (_fact('actuator_fault', motor=1, mode='bias'), None)]:
        rows.append(dict(base, **facts, **_scored(facts, decision)))
    rows.append(dict(rows[0], detector='paper'))  # another detector's row is not counted
    conf = confusion(rows, (1.0, 0.05))
    assert set(conf['matrix']) == set(TRUTHS)
    assert conf['matrix']['collision link 2']['fault motor 2'] == 1
    assert conf['matrix']['collision link 1'][PAIR] == 1
    assert conf['matrix']['fault motor 1'][PAIR] == 1
    assert conf['matrix']['fault motor 1 bias']['none'] == 1
    assert (conf['class']['correct'], conf['class']['scored']) == (1, 2)
    assert (conf['where']['correct'], conf['where']['scored']) == (1, 2)
    assert (conf['pair']['correct'], conf['pair']['scored']) == (2, 2)
    assert (conf['hint']['correct'], conf['hint']['scored']) == (1, 2)  # the contact follows
    assert conf['not_isolated'] == {'distinguishable': 0, 'pair': 1}


def test_campaign_with_the_residual_detector_reports_both(tmp_path):
    spec = _spec()
    out = tmp_path / 'c'
    result = run_campaign(spec, expand(spec, spec.base), str(out), workers=1, stream=None)
    assert (result.done, result.failed) == (4, [])
    rep, figures = write_report(str(out))
    text = open(os.path.join(rep, 'report.md'), encoding='utf-8').read()
    assert '## The residual detector' in text and '| 1 **(default)** | 0.05 |' in text
    assert '### Isolation: confusion matrix' in text
    assert '| 0.05 **(paper)** | 1.5 |' in text
    names = {os.path.basename(f) for f in figures}
    assert {'confusion.png', 'delays_compare.png', 'delays_residual.png'} <= names
    assert all(os.path.getsize(f) > 1000 for f in figures)
    with open(os.path.join(rep, 'roc.json'), encoding='utf-8') as fh:
        roc = json.load(fh)
    assert roc['residual']['setting'] == [1.0, 0.05]
    assert len(roc['residual']['points']) == 4


def test_a_campaign_without_events_reports_its_floor(tmp_path):
    spec = _spec(runs=2, events=dict(SPEC['events'], kinds={'none': 1}))
    out = tmp_path / 'c'
    run_campaign(spec, expand(spec, spec.base), str(out), workers=1, stream=None)
    rep, _ = write_report(str(out))
    text = open(os.path.join(rep, 'report.md'), encoding='utf-8').read()
    assert '### Noise floor (runs without an event)' in text and '2 runs:' in text
