"""
A pytest plugin that accounts for the suite's CPU: per test file, and the idle cores.

Each test's own CPU and that of the child processes it reaped (node processes,
``flexarm-run``, ``flexarm-replay`` and theirs) are measured around the test
(``resource.getrusage``) in whichever xdist worker runs it; the controller
samples ``/proc/stat`` once a second and counts the core-seconds left idle.
At the end it prints the files by CPU and the idle core-seconds. Usage::

    PYTHONPATH=bench python -m pytest -q -n 3 --dist loadfile -p pytest_cpu test

The figures of a file include its module fixtures (counted in its first and
last tests) and the warm-up wait of its first test.
"""

import collections
import json
import os
import resource
import tempfile
import threading

_ENV = 'FLEXARM_CPU_ACCOUNT'
_started = {}


def _cpu():
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime)


def _idle_and_total():
    with open('/proc/stat', encoding='ascii') as stream:
        fields = [int(v) for v in stream.readline().split()[1:]]
    return fields[3] + fields[4], sum(fields[:8])


def _sample(config, stop):
    idle0, total0 = _idle_and_total()
    while not stop.wait(1.0):
        pass
    idle1, total1 = _idle_and_total()
    cores = os.cpu_count() or 1
    ticks = os.sysconf('SC_CLK_TCK')
    config.flexarm_idle = ((idle1 - idle0) / ticks, (total1 - total0) / ticks / cores)


def pytest_configure(config):
    """Give the session one account file; start the idle sampler in the controller."""
    if _ENV not in os.environ:
        fd, path = tempfile.mkstemp(prefix='flexarm-cpu-', suffix='.jsonl')
        os.close(fd)
        os.environ[_ENV] = path
        stop = threading.Event()
        config.flexarm_sampler = (stop, threading.Thread(target=_sample, args=(config, stop),
                                                         daemon=True))
        config.flexarm_sampler[1].start()


def pytest_runtest_setup(item):
    """Note the CPU at the start of a test."""
    _started[item.nodeid] = _cpu()


def pytest_runtest_logfinish(nodeid, location):
    """Append the test's own and its children's CPU to the session's account."""
    if nodeid not in _started:
        return
    own0, children0 = _started.pop(nodeid)
    own1, children1 = _cpu()
    with open(os.environ[_ENV], 'a', encoding='utf-8') as stream:
        stream.write(json.dumps({'id': nodeid, 'own': own1 - own0,
                                 'children': children1 - children0}) + '\n')


def pytest_terminal_summary(terminalreporter, config):
    """Print the files by CPU and the idle core-seconds (in the controller)."""
    sampler = getattr(config, 'flexarm_sampler', None)
    if sampler is None:
        return
    sampler[0].set()
    sampler[1].join()
    files = collections.defaultdict(lambda: [0.0, 0.0])
    with open(os.environ[_ENV], encoding='utf-8') as stream:
        for line in stream:
            row = json.loads(line)
            files[row['id'].split('::')[0]][0] += row['own']
            files[row['id'].split('::')[0]][1] += row['children']
    write = terminalreporter.write_line
    write('CPU by test file (own + children) [s]:')
    for name, (own, children) in sorted(files.items(), key=lambda kv: -sum(kv[1]))[:15]:
        write(f'  {own + children:7.1f}  ({own:6.1f} + {children:6.1f})  {name}')
    total = sum(sum(v) for v in files.values())
    idle, wall = config.flexarm_idle
    write(f'  {total:7.1f}  all tests; idle {idle:.1f} core-seconds in {wall:.1f} s')
    os.unlink(os.environ[_ENV])
