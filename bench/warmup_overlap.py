#!/usr/bin/env python3
"""
Which kernels each warm-up group compiles on an empty cache, and which groups share them.

Each group of :mod:`flexarm_ros.core.warmup` runs in a fresh interpreter on an
empty numba cache of its own (a temporary directory), so that everything it
needs is compiled and recorded (numba's ``numba:compile`` events), except the
loops group, which runs where the groups it waits for (``AFTER``) have filled
the cache, as in the warm-up. Then, for each pair of groups that may run at
once (neither waits for the other), the script prints the kernels both compile
and whether their signatures agree: two groups compiling *different*
signatures of one kernel at once can corrupt numba's cache index (see
``warmup.AFTER``), the same ones only cost the work twice. Prints the CPU
seconds of each group too. Exit status 1 if any pair disagrees.

Usage::

    python bench/warmup_overlap.py
"""

import itertools
import json
import os
import subprocess
import sys
import tempfile

from flexarm_ros.core import warmup

_CHILD = r"""
import json, sys, time
from numba.core import event
from flexarm_ros.core import warmup

compiled = {}

class Listener(event.Listener):
    def on_start(self, ev):
        pass

    def on_end(self, ev):
        func = ev.data['dispatcher'].py_func
        name = func.__module__ + '.' + func.__qualname__
        if name.startswith('flexarm_ros.'):
            compiled.setdefault(name, set()).add(str(ev.data['args']))

groups = json.loads(sys.argv[1])
for group in groups[:-1]:
    warmup.compile_group(group)  # what the last one waits for: into the cache first
event.register('numba:compile', Listener())
start = time.process_time()
warmup.compile_group(groups[-1])
print(json.dumps({'cpu': time.process_time() - start,
                  'compiled': {k: sorted(v) for k, v in compiled.items()}}))
"""


def _needs(name):
    """Return the groups ``name`` waits for, transitively, in an order they can run in."""
    out = []
    for dep in warmup.AFTER[name]:
        out += [g for g in _needs(dep) + [dep] if g not in out]
    return out


def _waits(a, b):
    return a in _needs(b) or b in _needs(a)


def main():
    """Run each group on an empty cache; print the shared kernels; return the exit status."""
    results = {}
    for name in warmup.GROUPS:
        with tempfile.TemporaryDirectory(prefix='warmup-overlap-') as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            order = json.dumps(_needs(name) + [name])
            proc = subprocess.run([sys.executable, '-c', _CHILD, order], env=env,
                                  capture_output=True, text=True, check=True)
        results[name] = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f'{name:10s} {results[name]["cpu"]:6.1f} s CPU, '
              f'{len(results[name]["compiled"])} kernels compiled')
    status = 0
    for a, b in itertools.combinations(warmup.GROUPS, 2):
        if _waits(a, b):
            continue
        ka, kb = results[a]['compiled'], results[b]['compiled']
        shared = sorted(set(ka) & set(kb))
        differ = [k for k in shared if ka[k] != kb[k]]
        print(f'{a} and {b} may run at once: {len(shared)} kernels both compile, '
              f'{len(differ)} with different signatures{": " if differ else ""}'
              + ', '.join(differ))
        status |= bool(differ)
    return status


if __name__ == '__main__':
    sys.exit(main())
