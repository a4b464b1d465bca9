"""
Benchmark of ``flexarm-plot --animate``: seconds to animate a window of a bag.

Records experiment D (collisions) with ``flexarm-sim --record`` unless a bag
is given, reads it back, and times :func:`flexarm_ros.animation.animate_run`
over ``--start`` to ``--end`` at ``--fps`` (the target: 10 s at 25 fps in at
most 30 s), as a GIF and, with imageio-ffmpeg, an MP4.

Example::

    python bench/bench_animate.py --bag run.mcap --start 8 --end 18 --fps 25
"""

import argparse
import json
import os
import sys
import tempfile
import time

from flexarm_ros.animation import animate_run, mp4_available
from flexarm_ros.bag import open_bag
from flexarm_ros.bag.series import series_from_bag
from flexarm_ros.cli.sim import main as sim_main


def main(argv=None):
    """Run the benchmark; print a JSON line per format."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--bag', help='a bag to animate (default: record experiment D)')
    parser.add_argument('--start', type=float, default=8.0)
    parser.add_argument('--end', type=float, default=18.0)
    parser.add_argument('--fps', type=float, default=25.0)
    parser.add_argument('--speed', type=float, default=1.0)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='bench-animate-') as tmp:
        bag = args.bag
        if bag is None:
            bag = os.path.join(tmp, 'collisions.mcap')
            if sim_main(['collisions', '--record', bag, '--quiet']) != 0:
                return 1
        begin = time.perf_counter()
        with open_bag(bag) as reader:
            rec = series_from_bag(reader)
        read = time.perf_counter() - begin
        sc = rec.scenario
        formats = ['.gif'] + (['.mp4'] if mp4_available() else [])
        for suffix in formats:
            out = os.path.join(tmp, 'anim' + suffix)
            begin = time.perf_counter()
            cpu = time.process_time()
            frames = animate_run(rec.series, rec.events, out, sc.model, sc.monitor.threshold,
                                 args.fps, args.speed, args.start, args.end)
            wall = time.perf_counter() - begin
            print(json.dumps({'format': suffix[1:], 'window_s': args.end - args.start,
                              'fps': args.fps, 'frames': frames, 'read_bag_s': round(read, 2),
                              'animate_wall_s': round(wall, 2),
                              'animate_cpu_s': round(time.process_time() - cpu, 2),
                              'bytes': os.path.getsize(out)}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
