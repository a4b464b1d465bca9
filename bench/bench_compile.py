#!/usr/bin/env python3
"""
Benchmark of the kernels' compilation: what an empty numba cache costs.

Each group of :mod:`flexarm_ros.core.warmup` is compiled in a process of its
own, one after the other, on an empty cache (a temporary ``NUMBA_CACHE_DIR``,
the groups in :data:`~flexarm_ros.core.warmup.AFTER` order, so that a group
loads what an earlier one compiled, as the warm-up does). For each group it
prints the wall time and CPU of the process, and the numba library
implementations that took longest to compile inside the group's kernels
(numba compiles those again in every process that compiles a kernel using
them: they are not cached). The first run of a node, of ``flexarm-sim`` or
of a test session on a fresh machine pays these seconds.

Usage::

    python bench/bench_compile.py [--groups observer plant ...] [--top N]
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

_CHILD = r"""
import collections, json, resource, sys, time
from numba.core import event

stack, names = [], []
library = collections.defaultdict(float)


class Listener(event.Listener):
    def on_start(self, ev):
        func = getattr(ev.data.get('dispatcher'), 'py_func', None)
        stack.append(time.perf_counter())
        names.append(f'{getattr(func, "__module__", "?")}.{getattr(func, "__qualname__", "?")}')

    def on_end(self, ev):
        seconds = time.perf_counter() - stack.pop()
        name = names.pop()
        # numba's own implementations, counted where a kernel of ours asked for them
        if not name.startswith('flexarm_ros') and (not names or names[-1].startswith('flexarm')):
            library[name] += seconds


event.register('numba:compile', Listener())
from flexarm_ros.core import warmup
seconds = warmup.compile_group(sys.argv[1])
print(json.dumps({'seconds': seconds, 'library': library}))
"""


def _order(groups):
    from flexarm_ros.core.warmup import AFTER
    done, order = set(), []
    while len(order) < len(groups):
        for name in groups:
            if name not in done and set(AFTER[name]) & set(groups) <= done:
                order.append(name)
                done.add(name)
    return order


def main(argv=None):
    from flexarm_ros.core import warmup
    GROUPS = warmup.GROUPS
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--groups', nargs='+', choices=sorted(GROUPS), default=list(GROUPS))
    parser.add_argument('--top', type=int, default=4,
                        help='numba library implementations listed per group')
    args = parser.parse_args(argv)
    total_wall = total_cpu = 0.0
    with tempfile.TemporaryDirectory(prefix='flexarm-compile-') as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        print(f'kernel compilation on an empty cache, one group per process ({os.cpu_count()} '
              'cores; numba library implementations inside the kernels of each group):')
        for name in _order(args.groups):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            start = time.perf_counter()
            # run from the cache directory: the package imported is the interpreter's
            proc = subprocess.run([sys.executable, '-c', _CHILD, name], env=env, cwd=cache,
                                  capture_output=True, text=True, check=True)
            wall = time.perf_counter() - start
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
            total_wall += wall
            total_cpu += cpu
            result = json.loads(proc.stdout.strip().splitlines()[-1])
            library = sorted(result['library'].items(), key=lambda kv: -kv[1])
            print(f'  {name:9s} {wall:6.1f} s wall, {cpu:6.1f} s CPU '
                  f'(compile_group {result["seconds"]:.1f} s); numba library '
                  f'{sum(v for _, v in library):.1f} s:')
            for lib, seconds in library[:args.top]:
                print(f'      {seconds:6.2f} s  {lib.replace("<locals>.", "")}')
    print(f'  all groups {total_wall:6.1f} s wall, {total_cpu:6.1f} s CPU  '
          f'({os.path.dirname(os.path.dirname(os.path.abspath(warmup.__file__)))})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
