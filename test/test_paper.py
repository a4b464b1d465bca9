"""End-to-end reproduction of the paper's experiments A, C and D with the default settings."""

import numpy as np
import pytest

from flexarm_ros.core.controller import pd_law
from flexarm_ros.core.metrics import summarize
from flexarm_ros.core.model import clamped_angles
from flexarm_ros.core.monitor import Monitor
from flexarm_ros.core.observer import DriftObserver
from flexarm_ros.core.plant import Plant
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation


@pytest.fixture(scope='module')
def runs():
    """Run the three bundled scenarios once for the whole module."""
    out = {}
    for name in ('nominal', 'actuator_fault', 'collisions'):
        sc = load_scenario(name)
        sim = Simulation.from_scenario(sc)
        series = sim.run()
        out[name] = (sc, series, summarize(series, sim.events, sc.dt, sc.name))
    return out


def test_nominal_converges_by_12s_without_alarm(runs):
    sc, series, summary = runs['nominal']
    assert sc.duration == pytest.approx(40.0)
    assert summary['convergence_time'] is not None
    assert summary['convergence_time'] <= 12.0
    assert not np.any(series['flag'] == 3)
    assert summary['false_alarms']['count'] == 0
    # after convergence the estimate tracks the state: clamped angles within 0.1 rad
    k = int(np.searchsorted(series['t'], summary['convergence_time']))
    thc = np.array([clamped_angles(x, sc.model) for x in series['x'][k::100]])
    thc_hat = np.array([clamped_angles(x, sc.model) for x in series['xhat'][k::100]])
    assert np.max(np.abs(thc[:, :2] - thc_hat[:, :2])) < 0.1


def test_actuator_fault_detected(runs):
    sc, series, summary = runs['actuator_fault']
    (fault,) = summary['events']
    assert fault['start'] == pytest.approx(12.0)
    assert fault['detected']
    # detection needs at least the dwell time; the paper reports about 3 s
    assert sc.monitor.dwell <= fault['detection_delay'] <= 5.0
    assert not summary['flag3_before_first_event']
    assert summary['false_alarms']['count'] == 0
    # the fault really reduces motor 1's torque to 10 % of the command
    k = int(np.searchsorted(series['t'], 20.0))
    np.testing.assert_allclose(series['u_motor'][k, 0], 0.1 * series['u'][k, 0], rtol=1e-12)
    np.testing.assert_allclose(series['u_motor'][k, 1], series['u'][k, 1], rtol=1e-12)


def test_both_collisions_detected(runs):
    sc, series, summary = runs['collisions']
    first, second = summary['events']
    assert (first['start'], first['end']) == pytest.approx((10.0, 12.0))
    assert (second['start'], second['end']) == pytest.approx((25.0, 27.0))
    for ev in (first, second):
        assert ev['detected']
        assert sc.monitor.dwell <= ev['detection_delay'] <= 4.0
    assert not summary['flag3_before_first_event']
    assert summary['false_alarms']['count'] == 0
    # the collision torques act only inside their windows
    t = series['t']
    active = ((t >= 10.0) & (t < 12.0)) | ((t >= 25.0) & (t < 27.0))
    assert np.all(np.abs(series['u_ext'][~active]) == 0.0)
    assert np.all(np.linalg.norm(series['u_ext'][active], axis=1) > 0.0)


@pytest.mark.parametrize('field', ['closed_loop', 'open_loop'])
def test_offline_loop_equals_stepwise_classes(field):
    """The jitted loop and the classes the nodes use give the same numbers."""
    sc = apply_overrides(load_scenario('collisions'), [
        'duration=11.0', 'events[1].start=10.2', 'events[1].end=10.6',
        'events[1].mapping=full', f'observer.field={field}'])
    sim = Simulation.from_scenario(sc)
    series = sim.run()
    plant = Plant(sc.model, sc.x0, sc.dt, perturbations=sim.perturbations)
    obs = DriftObserver(sc.model, sc.observer.field, sc.observer.gamma, sc.observer.eta,
                        sc.observer.sigma, sc.controller.kp, sc.controller.kd, sc.xhat0)
    mon = Monitor(sc.monitor.threshold, sc.monitor.dwell)
    ref_fn = sim.controller.reference
    kp = np.asarray(sc.controller.kp, float)
    kd = np.asarray(sc.controller.kd, float)
    sim.perturbations.reset()
    for k in range(sc.n_steps):
        t = k * sc.dt
        y = plant.measure()
        thc_hat = obs.clamped
        ref = ref_fn(t)
        u = pd_law(thc_hat, ref, kp, kd)
        eps, flag = mon.update(y[:2], thc_hat, t)
        np.testing.assert_array_equal(plant.x, series['x'][k])
        np.testing.assert_array_equal(obs.xhat, series['xhat'][k])
        assert flag == series['flag'][k]
        assert eps == series['epsilon'][k]
        plant.step(u)
        obs.step(y, u, ref, sc.dt)
