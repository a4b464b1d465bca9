#!/usr/bin/env python3
"""Benchmark of the offline core: real-time factor and per-step costs.

Prints, measured in this run on this machine:

* the real-time factor of the whole offline loop on the 40 s nominal scenario
  at 1 ms (plant, sensors, observer, controller, monitor), median of repeats;
* the median cost of one observer step and one plant step (RK4), inside a
  compiled loop over the states of that run;
* the same steps called one at a time from Python through the classes the
  nodes use (``DriftObserver.step``, ``Plant.step``);
* the same kernels run as plain Python/numpy (``NUMBA_DISABLE_JIT=1``, in a
  subprocess), the figure that decided for numba.

Usage::

    python bench/bench_core.py [--repeats N] [--json FILE]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np

from flexarm_ros.core.observer import DriftObserver, FIELDS, observer_step
from flexarm_ros.core.plant import Plant, plant_step
from flexarm_ros.core.scenario import load_scenario
from flexarm_ros.core.simulator import Simulation

_PURE_SNIPPET = r"""
import json, sys, time
import numpy as np
from flexarm_ros.core.observer import observer_step, FIELDS
from flexarm_ros.core.plant import plant_step
from flexarm_ros.core.params import model_params
p = model_params()
data = np.load(sys.argv[1])
xs, xh, ys, us, refs = data['x'], data['xhat'], data['y'], data['u'], data['ref']
g = np.array([6.0, 11.0, 6.0, 3.0, 2.0]); kp = np.array([3.0, 1.0]); kd = np.array([1.5, 1.0])
n = len(xs)
t0 = time.perf_counter()
for i in range(n):
    observer_step(xh[i], ys[i], us[i], refs[i], 1e-3, FIELDS['open_loop'], g, 1e-3, 1e-2,
                  kp, kd, p)
t_obs = (time.perf_counter() - t0) / n
t0 = time.perf_counter()
for i in range(n):
    plant_step(xs[i], us[i], 0.0, 1e-3, np.zeros((0, 6)), np.zeros((0, 7)), np.zeros(2), 0, p)
t_plant = (time.perf_counter() - t0) / n
print(json.dumps({'observer_step_s': t_obs, 'plant_step_s': t_plant}))
"""


def _median_loop(fn, *args, repeats=5):
    fn(*args)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None):
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--pure-steps', type=int, default=300,
                        help='steps timed in the pure-Python run')
    parser.add_argument('--json', help='also write the figures to this file')
    args = parser.parse_args(argv)

    sc = load_scenario('nominal')
    sim = Simulation.from_scenario(sc)
    t0 = time.perf_counter()
    series = sim.run()
    first = time.perf_counter() - t0
    walls = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        sim.run()
        walls.append(time.perf_counter() - t0)
    wall = statistics.median(walls)
    figures = {
        'scenario': sc.name, 'simulated_s': sc.duration, 'dt_s': sc.dt,
        'observer_field': sc.observer.field,
        'first_run_s_incl_jit_load': first,
        'loop_wall_s_median': wall, 'real_time_factor': sc.duration / wall,
    }

    from flexarm_ros.core._jit import njit
    p = sc.model
    obs = sc.observer
    gamma = np.asarray(obs.gamma, float)
    kp = np.asarray(sc.controller.kp, float)
    kd = np.asarray(sc.controller.kd, float)
    field = FIELDS[obs.field]

    @njit
    def observer_loop(xh, y, u, ref, dt, field, gamma, eta, sigma, kp, kd, p):
        acc = 0.0
        for i in range(xh.shape[0]):
            xn, lam, _ = observer_step(xh[i], y[i], u[i], ref[i], dt, field, gamma, eta,
                                       sigma, kp, kd, p)
            acc += xn[0]
        return acc

    @njit
    def plant_loop(x, u, dt, p):
        acc = 0.0
        ft = np.zeros((0, 6))
        ct = np.zeros((0, 7))
        lim = np.zeros(2)
        for i in range(x.shape[0]):
            xn, _, _ = plant_step(x[i], u[i], i * dt, dt, ft, ct, lim, 0, p)
            acc += xn[0]
        return acc

    n = len(series['t'])
    t_obs = _median_loop(observer_loop, series['xhat'], series['y'], series['u'],
                         series['ref'], sc.dt, field, gamma, obs.eta, obs.sigma, kp, kd, p,
                         repeats=args.repeats) / n
    t_plant = _median_loop(plant_loop, series['x'], series['u'], sc.dt, p,
                           repeats=args.repeats) / n
    figures['observer_step_us_compiled'] = t_obs * 1e6
    figures['plant_step_us_compiled'] = t_plant * 1e6

    m = 4000
    dobs = DriftObserver(p, obs.field, obs.gamma, obs.eta, obs.sigma, kp, kd)
    t0 = time.perf_counter()
    for i in range(m):
        dobs.xhat = series['xhat'][i]
        dobs.step(series['y'][i], series['u'][i], series['ref'][i], sc.dt)
    figures['observer_step_us_from_python'] = (time.perf_counter() - t0) / m * 1e6
    plant = Plant(p, sc.x0, sc.dt)
    t0 = time.perf_counter()
    for i in range(m):
        plant.step(series['u'][i])
    figures['plant_step_us_from_python'] = (time.perf_counter() - t0) / m * 1e6

    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, 'states.npz')
        k = args.pure_steps
        np.savez(path, x=series['x'][:k], xhat=series['xhat'][:k], y=series['y'][:k],
                 u=series['u'][:k], ref=series['ref'][:k])
        env = dict(os.environ, NUMBA_DISABLE_JIT='1')
        out = subprocess.run([sys.executable, '-c', _PURE_SNIPPET, path], env=env,
                             capture_output=True, text=True, check=True)
        pure = json.loads(out.stdout.strip().splitlines()[-1])
    figures['observer_step_us_pure_python'] = pure['observer_step_s'] * 1e6
    figures['plant_step_us_pure_python'] = pure['plant_step_s'] * 1e6
    per_step_pure = pure['observer_step_s'] + pure['plant_step_s']
    figures['real_time_factor_pure_python_estimate'] = sc.dt / per_step_pure

    print(f'offline loop, {sc.name} {sc.duration:g} s at {sc.dt * 1e3:g} ms '
          f'(observer {obs.field}):')
    print(f'  wall time (median of {args.repeats}) {wall:.3f} s  ->  real-time factor '
          f"{figures['real_time_factor']:.0f}x   (first run incl. JIT cache load {first:.2f} s)")
    print('  per step [us]          compiled loop   from Python   pure Python/numpy')
    print(f'  observer step (RK4)    {t_obs * 1e6:13.2f}   '
          f"{figures['observer_step_us_from_python']:11.2f}   "
          f"{figures['observer_step_us_pure_python']:17.1f}")
    print(f'  plant step (RK4)       {t_plant * 1e6:13.2f}   '
          f"{figures['plant_step_us_from_python']:11.2f}   "
          f"{figures['plant_step_us_pure_python']:17.1f}")
    print(f'  pure Python/numpy loop would run at about '
          f"{figures['real_time_factor_pure_python_estimate']:.2f}x real time")
    if args.json:
        with open(args.json, 'w') as stream:
            json.dump(figures, stream, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
