#!/usr/bin/env python3
"""
Offline: the flags after a killed observer is restarted, by the sim time of its restart.

The schedule of ``test_orchestrator``'s killed-nodes recovery, on the core's
step objects (the nodes' own): the ``actuator_fault`` scenario without events,
5 s, dwell 0.5 s; the controller dead over ``[1.0, 1.04)`` s (the plant and
the observer hold its last command), the observer dead from 1.4 s (no
estimate, no command: the plant holds the last one), then restarted from
``initial_estimate`` with the monitor reset, at each restart time given.

Prints the monitor's flag changes and the final angle error per restart time,
and whether the monitor, once reset, went only 1 -> 2 (what the test expects).

Usage::

    python bench/observer_restart.py [RESTART_S ...]   # default 1.42 ... 2.10 s
"""

import sys

import numpy as np

from flexarm_ros.core.controller import pd_law
from flexarm_ros.core.monitor import Monitor
from flexarm_ros.core.observer import DriftObserver
from flexarm_ros.core.plant import Plant
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation

OVERRIDES = ['duration=5', 'events=[]', 'monitor.dwell=0.5']
CONTROLLER_DEAD = (1.0, 1.04)
OBSERVER_KILLED = 1.4


def run(sim, scenario, k_restart):
    """Return the flag changes ``[(t, flag)]`` and the final |angle error| (2,)."""
    dt = sim.dt
    ctl = sim.controller
    plant = Plant(sim.plant_params, sim.x0, dt, sim.sensors, sim.perturbations)
    obs = DriftObserver(sim.p, **sim.observer, kp=ctl.kp, kd=ctl.kd, xhat0=sim.xhat0)
    mon = Monitor(scenario.monitor.threshold, scenario.monitor.dwell)
    c0, c1 = (round(t / dt) for t in CONTROLLER_DEAD)
    k_killed = round(OBSERVER_KILLED / dt)
    u = np.zeros(2)
    changes = []
    for k in range(sim.n_steps):
        t = k * dt
        y = plant.measure()
        ref = ctl.reference(t)
        if k == k_restart:
            obs.reset(sim.xhat0)
            mon.reset()
        observer_up = not k_killed <= k < k_restart
        if observer_up:
            thc = obs.clamped
            if not c0 <= k < c1:
                u = pd_law(thc, ref, ctl.kp, ctl.kd)
            _, flag = mon.update(y[:2], thc[:2], t)
            if not changes or changes[-1][1] != flag:
                changes.append((round(t, 3), flag))
        plant.step(u)
        if observer_up:
            obs.step(y, u, ref, dt)
    return changes, np.abs(plant.x[:2] - obs.xhat[:2])


def main(argv):
    scenario = apply_overrides(load_scenario('actuator_fault'), OVERRIDES)
    sim = Simulation.from_scenario(scenario)
    times = [float(a) for a in argv] or [1.42 + 0.04 * i for i in range(18)]
    print(f'actuator_fault {" ".join(OVERRIDES)}; controller dead {CONTROLLER_DEAD} s, '
          f'observer killed at {OBSERVER_KILLED} s')
    print(f'{"restart [s]":>11}  {"after the reset":<15}  {"|error| [rad]":<16}  '
          f'flag changes (t, flag)')
    for t_restart in times:
        k_restart = round(t_restart / sim.dt)
        changes, err = run(sim, scenario, k_restart)
        after = [f for t, f in changes if t >= k_restart * sim.dt - 1e-9]
        verdict = '1 -> 2' if after == [1, 2] else ' -> '.join(map(str, after))
        err = np.array2string(err, precision=3)
        print(f'{k_restart * sim.dt:11.2f}  {verdict:<15}  {err:<16}  {changes}')


if __name__ == '__main__':
    main(sys.argv[1:])
