"""Model mismatch: the plant's own model, the observer and controller on the nominal one."""

import numpy as np
import pytest

from flexarm_ros.core.perturbations import PerturbationSet
from flexarm_ros.core.plant import Plant
from flexarm_ros.core.scenario import load_scenario, scenario_from_dict, ScenarioError
from flexarm_ros.core.sensors import SensorModel
from flexarm_ros.core.simulator import Simulation


def _base(**changes):
    # experiment C's start (the estimate converges in about 2.5 s), without its fault
    data = load_scenario('actuator_fault').to_dict()
    data.update(duration=5.0, events=[], **changes)
    return data


def test_relative_and_absolute_plant_model():
    sc = scenario_from_dict(_base(plant_model={'J1': '+5 %', 'f1': '-3%', 'l2': 0.71}))
    nominal = dict(sc.model_values)
    plant = dict(sc.plant_model_values)
    assert plant['J1'] == pytest.approx(nominal['J1'] * 1.05, rel=1e-15)
    assert plant['f1'] == pytest.approx(nominal['f1'] * 0.97, rel=1e-15)
    assert plant['l2'] == 0.71
    assert {k for k in plant if plant[k] != nominal[k]} == {'J1', 'f1', 'l2'}
    assert sc.plant_model.J1 == plant['J1'] and sc.model.J1 == nominal['J1']
    again = scenario_from_dict(sc.to_dict())
    assert again == sc and dict(again.plant_model_values) == plant
    assert scenario_from_dict(_base()).plant_model_values is None
    assert scenario_from_dict(_base()) != sc


@pytest.mark.parametrize('section, match', [
    ({'J9': 1.0}, r'^plant_model\.J9: unknown key'),
    ({'J1': 'five %'}, r'^plant_model\.J1: expected a number or a relative change'),
    ({'J1': '-100 %'}, r'^plant_model\.J1: relative change must be finite and > -100 %'),
    ({'J1': -1.0}, r'^plant_model\.J1'),
    ([1, 2], r'^plant_model: expected a mapping'),
])
def test_bad_plant_model_names_the_key(section, match):
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict(_base(plant_model=section))


def test_same_plant_model_gives_the_same_run_number_for_number():
    plain = Simulation.from_scenario(scenario_from_dict(_base())).run()
    same = Simulation.from_scenario(scenario_from_dict(_base(plant_model={'J1': '+0 %'}))).run()
    for key in plain:
        np.testing.assert_array_equal(plain[key], same[key])


def test_mismatched_plant_steps_with_its_own_model():
    sc = scenario_from_dict(_base(plant_model={'J1': '+5 %', 'J2': '-5 %', 'f2': '+5 %'}))
    series = Simulation.from_scenario(sc).run()
    nominal = Simulation.from_scenario(scenario_from_dict(_base())).run()
    assert not np.allclose(series['x'], nominal['x'])
    # the plant's states are those of the core Plant of the mismatched model under the
    # logged commands (an independent stepping of the same kernels)
    plant = Plant(sc.plant_model, sc.x0, sc.dt, SensorModel(), PerturbationSet())
    for k in range(len(series['t']) - 1):
        np.testing.assert_array_equal(plant.x, series['x'][k])
        plant.step(series['u'][k])
    # the observer runs on the nominal model: its estimate does not match the plant exactly
    err = np.abs(series['x'][-1000:, :2] - series['xhat'][-1000:, :2]).max()
    exact = np.abs(nominal['x'][-1000:, :2] - nominal['xhat'][-1000:, :2]).max()
    assert exact < err < 0.2  # converged, but not as close as on the exact model
