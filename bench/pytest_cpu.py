"""
A pytest plugin that accounts for the suite's CPU: per test file, and the idle cores.

Each test's own CPU and that of the child processes it reaped (node processes,
``flexarm-run``, ``flexarm-replay`` and theirs) are measured around the test
(``resource.getrusage``) in whichever xdist worker runs it; the controller
reads the machine's idle time (``/proc/stat``) at the start and at the end and
counts the core-seconds left idle between.
At the end it prints the files and the 25 costliest tests by CPU, and the
idle core-seconds. Usage::

    PYTHONPATH=bench python -m pytest -q -n 3 --dist loadfile -p pytest_cpu test

The figures of a file include its module fixtures (counted in its first and
last tests) and the warm-up wait of its first test. Node processes that
``flexarm-run`` forks from its fork server (:mod:`flexarm_ros.forkserver`)
are the server's children, not the test's: their CPU is not counted here
(the idle core-seconds still account for the machine as a whole; run with
``FLEXARM_NODE_FORK=0`` to count every node).
"""

import collections
import json
import os
import resource
import tempfile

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


def pytest_configure(config):
    """Give the session one account file; note the idle time in the controller."""
    if _ENV not in os.environ:
        fd, path = tempfile.mkstemp(prefix='flexarm-cpu-', suffix='.jsonl')
        os.close(fd)
        os.environ[_ENV] = path
        config.flexarm_idle_start = _idle_and_total()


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
    start = getattr(config, 'flexarm_idle_start', None)
    if start is None:
        return
    idle, total_ticks = (end - begin for end, begin in zip(_idle_and_total(), start))
    ticks = os.sysconf('SC_CLK_TCK')
    idle, wall = idle / ticks, total_ticks / ticks / (os.cpu_count() or 1)
    files = collections.defaultdict(lambda: [0.0, 0.0])
    tests = {}
    with open(os.environ[_ENV], encoding='utf-8') as stream:
        for line in stream:
            row = json.loads(line)
            files[row['id'].split('::')[0]][0] += row['own']
            files[row['id'].split('::')[0]][1] += row['children']
            tests[row['id']] = row['own'] + row['children']
    write = terminalreporter.write_line
    write('CPU by test file (own + children) [s]:')
    for name, (own, children) in sorted(files.items(), key=lambda kv: -sum(kv[1]))[:15]:
        write(f'  {own + children:7.1f}  ({own:6.1f} + {children:6.1f})  {name}')
    write('CPU by test (own + children) [s]:')
    for name, cpu in sorted(tests.items(), key=lambda kv: -kv[1])[:25]:
        write(f'  {cpu:7.1f}  {name}')
    total = sum(sum(v) for v in files.values())
    write(f'  {total:7.1f}  all tests; idle {idle:.1f} core-seconds in {wall:.1f} s')
    os.unlink(os.environ[_ENV])
