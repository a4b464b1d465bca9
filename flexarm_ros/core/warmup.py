"""
Compile the numba kernels of the nodes and the simulator ahead of their first use.

The kernels are cached on disk (:mod:`flexarm_ros.core._jit`); the first
process that needs one compiles it, which takes tens of seconds for the
offline loop. ``python -m flexarm_ros.core.warmup`` fills the cache before a
run, a test session or a container image is used, with the work split over
processes (:data:`AFTER`): at once the observer's kernels in one and those of
the plant, the controller and the monitor in another; once the plant's are in
the cache, the residual detector's and the isolation's (the monitor node's and
the offline series'); once the observer's and the plant's are, the offline
loops (:func:`~flexarm_ros.core.simulator.run_loop`,
:func:`~flexarm_ros.core.analysis.analysis_loop`), whose callees are then
loaded instead of compiled. Each group calls the kernels exactly as the
nodes and :meth:`Simulation.run <flexarm_ros.core.simulator.Simulation.run>`
do, so that the types compiled are theirs.
"""

import argparse
import subprocess
import sys
import time

import numpy as np

__all__ = ['AFTER', 'GROUPS', 'compile_group', 'main']


def _observer():
    from flexarm_ros.core.observer import DriftObserver
    from flexarm_ros.core.params import model_params
    scratch = DriftObserver(model_params())
    scratch.step(np.zeros(3), np.zeros(2), np.zeros(4), 1e-3)


def _plant_controller_monitor():
    from flexarm_ros.core.controller import pd_law, PDController
    from flexarm_ros.core.monitor import Monitor
    from flexarm_ros.core.params import model_params
    from flexarm_ros.core.plant import Plant
    plant = Plant(model_params(), np.zeros(8))
    plant.measure()
    plant.step(np.zeros(2))
    ctrl = PDController()
    pd_law(np.zeros(4), ctrl.reference(0.0), ctrl.kp, ctrl.kd)
    Monitor().update(np.zeros(3), np.zeros(4), 0.0)


def _residual():
    """
    Compile the residual detector and the isolation (``monitor.detector`` residual or both).

    Those of the monitor node, stepped one sample at a time, and the offline
    series that :meth:`Simulation.run <flexarm_ros.core.simulator.Simulation.run>`
    computes after its loop (:func:`~flexarm_ros.core.residual.residual_detection`,
    called as the simulator calls it, on a few samples).
    """
    from flexarm_ros.core.isolation import Isolator
    from flexarm_ros.core.params import model_params, params_scalar
    from flexarm_ros.core.residual import prime, residual_detection, ResidualDetector
    from flexarm_ros.core.scenario import apply_overrides, load_scenario
    p = params_scalar(model_params())
    detector = ResidualDetector(p, (0.01, 0.01), 0.1, (1e-6, 1e-6, 1e-6), 1e-3, 1e-2, 0.05,
                                0.5, (0.0, 0.0), (0.01, 0.0))
    prime(detector, Isolator(p, (0.01, 0.01), 0.5), 1e-3)
    scenario = apply_overrides(load_scenario('nominal'), ['monitor.detector=both'])
    n = 4
    residual_detection(np.arange(n) * scenario.dt, np.zeros((n, 3)), np.zeros((n, 2)),
                       scenario.dt, p, scenario.monitor, scenario.sensors)


def _offline_loops():
    """Compile the simulator's and the analysis' loops (the residual series are ``residual``'s)."""
    from flexarm_ros.core.analysis import AnalysisSettings, observer_health, rerun
    from flexarm_ros.core.scenario import apply_overrides, load_scenario
    from flexarm_ros.core.simulator import Simulation
    scenario = apply_overrides(load_scenario('nominal'), ['duration=0.01'])
    series = Simulation.from_scenario(scenario).run()
    settings = AnalysisSettings.from_scenario(scenario)
    rerun(series['y'], series['u'], series['ref'], scenario.dt, settings)
    # flexarm-run's account of the observer steps (lambda_min, DLS) from collected rows
    observer_health(series['xhat'][:2], series['y'][:2], series['u'][:2], series['ref'][:2],
                    scenario.dt, settings)


def _markers():
    """
    Compile the markers' scene (the markers node, flexarm-sim's recorded markers, the videos).

    :func:`~flexarm_ros.core.geometry.arm_scene` is called as the markers node
    calls it: the model as :class:`~flexarm_ros.core.params.FlexarmParams` (not
    the loops' record), an estimate, a reference and a collision that acts.
    """
    from flexarm_ros.core.geometry import arm_scene
    from flexarm_ros.core.params import model_params
    from flexarm_ros.core.scenario import load_scenario
    events = load_scenario('collisions').events
    arm_scene(events[0].start, np.zeros(8), model_params(), np.zeros(8), np.zeros(4), 2, events)


#: The groups, by name, in the order :func:`main` starts them.
GROUPS = {
    'observer': _observer,
    'plant': _plant_controller_monitor,
    'residual': _residual,
    'loops': _offline_loops,
    'markers': _markers,
}
#: The groups each waits for. numba's cache index is read, extended and written
#: back without a lock, and a new entry's file takes the first number the index
#: read had free:
#: two processes saving different signatures of one kernel at once can lose one,
#: or leave one pointing at the other's code. No two groups that may run at once
#: compile different signatures of a kernel (``bench/warmup_overlap.py`` lists
#: the kernels each compiles on an empty cache, and which groups share them); those
#: that compile the same ones (the model's, in the plant's group and the residual
#: detector's) wait for each other, so that they are compiled once. The loops
#: call the observer's and the plant's kernels, which they then load from the cache.
AFTER = {
    'observer': (),
    'plant': (),
    'residual': ('plant',),
    'loops': ('observer', 'plant'),
    # other signatures (the named tuple) of the model's kernels that the plant, the
    # observer and the residual detector's groups compile for the record
    'markers': ('observer', 'plant', 'residual'),
}


def compile_group(name):
    """Compile (or load from the cache) the kernels of group ``name``; return the seconds."""
    start = time.perf_counter()
    GROUPS[name]()
    return time.perf_counter() - start


def main(argv=None):
    """Run the groups, each in a process of its own; return the exit status."""
    parser = argparse.ArgumentParser(
        prog='python -m flexarm_ros.core.warmup',
        description='Compile the numba kernels of the nodes and the simulator into the cache.')
    parser.add_argument('--group', choices=sorted(GROUPS),
                        help='compile one group in this process (what the others run)')
    parser.add_argument('--skip', action='append', default=[], choices=sorted(GROUPS),
                        help='leave a group out (repeatable); its kernels compile on first use')
    args = parser.parse_args(argv)
    if args.group:
        print(f'warmup: {args.group} in {compile_group(args.group):.1f} s', flush=True)
        return 0
    command = [sys.executable, '-m', 'flexarm_ros.core.warmup', '--group']
    start = time.perf_counter()
    running, done = {}, set(args.skip)
    while len(done) < len(GROUPS):
        for name in GROUPS:
            if name not in running and name not in done and set(AFTER[name]) <= done:
                running[name] = subprocess.Popen(command + [name])
        for name, proc in list(running.items()):
            code = proc.poll()
            if code is None:
                continue
            del running[name]
            if code:
                for other in running.values():
                    other.wait()
                return 1
            done.add(name)
        time.sleep(0.05)
    print(f'warmup: done in {time.perf_counter() - start:.1f} s', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
