#!/usr/bin/env python3
"""
Benchmark of reading a recording into series (``flexarm-analyze``, ``flexarm-plot``).

Writes the offline run of a scenario as the node graph's topics
(:func:`~flexarm_ros.bag.offline.write_sim_bag`, about 13 messages per 1 ms
step) and times :func:`~flexarm_ros.bag.series.series_from_bag` on it: the
process CPU of the best of ``--repeat`` reads, and messages per CPU second.
The package imported is the environment's, so an older checkout is measured
with ``PYTHONPATH=OLD_CHECKOUT python bench/bench_series.py``.

Usage::

    python bench/bench_series.py [--scenario actuator_fault] [--duration 10] [--repeat 3]
"""

import argparse
import os
import sys
import tempfile
import time

from flexarm_ros.bag import open_bag
from flexarm_ros.bag.offline import write_sim_bag
from flexarm_ros.bag.series import series_from_bag
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation


def main(argv=None):
    """Write the bag, read it ``--repeat`` times, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', default='actuator_fault')
    parser.add_argument('--duration', type=float, default=10.0)
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    overrides = [f'duration={args.duration}']
    overrides += [f'events[{i}].start={min(ev.start, args.duration / 2)}'
                  for i, ev in enumerate(scenario.events)]
    scenario = apply_overrides(scenario, overrides)
    series = Simulation.from_scenario(scenario).run()
    with tempfile.TemporaryDirectory(prefix='bench-series-') as tmp:
        path = os.path.join(tmp, 'run.mcap')
        write_sim_bag(path, scenario, series)
        with open_bag(path) as bag:
            count = bag.message_count
        best = float('inf')
        for _ in range(args.repeat):
            start = time.process_time()
            series_from_bag(path)
            best = min(best, time.process_time() - start)
    print(f'bench_series: {args.scenario}, {args.duration:g} s, {count} messages: '
          f'series_from_bag {best:.3f} s CPU (best of {args.repeat}), '
          f'{count / best:.0f} messages per CPU second; load {os.getloadavg()[0]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
