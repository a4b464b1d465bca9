"""
Node processes of the orchestrator: forked from the preloaded fork server, or executed.

:class:`~flexarm_ros.orchestrator.processes.NodeProcess` forks a node of the
package from the fork server (:mod:`flexarm_ros.forkserver`, which has
imported numba and the numeric core) unless told not to (``fork=False``,
``FLEXARM_NODE_FORK=0``, another interpreter). Either way the node is a
process of its own: its session, its environment, its output in the
orchestrator's pipe, its exit code (negative for a signal), and it ends
when the orchestrator dies.
"""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from ros_helpers import isolate_dds, wait_for

from flexarm_ros.orchestrator import forked
from flexarm_ros.orchestrator.processes import describe_exit, NodeProcess, stop_processes

isolate_dds()
LINUX_FORK = sys.platform.startswith('linux') and os.environ.get(forked.FORK_ENV) != '0'
LINUX = pytest.mark.skipif(not LINUX_FORK, reason='forking the nodes is Linux only, and '
                           f'{forked.FORK_ENV}=0 turns it off')


def _command(name, *ros_args):
    return [sys.executable, '-m', f'flexarm_ros.nodes.{name}', '--ros-args',
            '-r', f'__ns:=/proc_test_{os.getpid()}', *ros_args]


def _env(**extra):
    return dict(os.environ, PYTHONUNBUFFERED='1', **extra)


def test_what_is_forked():
    assert forked.forkable(_command('plant'))
    assert not forked.forkable(['/other/python', *_command('plant')[1:]])
    assert not forked.forkable([sys.executable, '-m', 'some.other.module'])
    assert not forked.forkable([sys.executable, 'script.py'])


def test_fork_can_be_turned_off(monkeypatch):
    monkeypatch.setenv(forked.FORK_ENV, '0')
    assert not forked.forking_enabled() and not forked.forkable(_command('plant'))
    proc = NodeProcess('monitor', _command('monitor'), _env())
    assert proc.fork  # asked for, but turned off: executed


@LINUX
def test_a_forked_node_is_a_process_of_its_own():
    # the environment given is the node's: rcutils reads its output format at rclpy.init.
    # On rclpy's SingleThreadedExecutor: the EventsExecutor (the default) was seen to abort
    # once at its destruction after SIGINT ("Destroying callback manager with callbacks
    # remaining", the family of rclpy issue 1644), which is not what this test is about
    proc = NodeProcess('injector', _command('injector'),
                       _env(RCUTILS_CONSOLE_OUTPUT_FORMAT='forked-env {name}: {message}',
                            FLEXARM_EXECUTOR='single'))
    proc.start()
    try:
        assert isinstance(proc.popen, forked.ForkedPopen)
        wait_for(lambda: any('injector ready' in line for line in proc.lines) or not proc.running,
                 60.0, 'the injector to come up')
        assert proc.running, proc.tail(20)
        ready = [line for line in proc.lines if 'injector ready' in line]
        assert ready[0].startswith('forked-env '), ready
        with open(f'/proc/{proc.pid}/comm', encoding='utf-8') as stream:
            assert stream.read().strip() == 'injector'
        assert os.getsid(proc.pid) == proc.pid  # a session of its own, as an executed one
        proc.send(signal.SIGINT)
        assert proc.wait(30.0) == 0, proc.tail(20)
    finally:
        proc.kill()
    proc.join_output(5.0)
    assert not proc.died and proc.returncode == 0


@pytest.mark.parametrize('fork', [True, False], ids=['forked', 'executed'])
def test_a_node_that_fails_exits_1_and_says_why(fork):
    proc = NodeProcess('monitor', _command('monitor', '-p', 'monitor.dwell:=-1.0'), _env(),
                       fork=fork).start()
    try:
        assert isinstance(proc.popen, forked.ForkedPopen) == (fork and LINUX_FORK)
        assert proc.wait(90.0) == 1
        assert proc.died  # not asked for
    finally:
        if proc.running:
            proc.kill()
    proc.join_output(5.0)
    assert 'monitor.dwell' in proc.tail(40), proc.tail(40)
    assert proc.describe().endswith('exit code 1')


@LINUX
def test_a_killed_forked_node_reports_the_signal():
    proc = NodeProcess('injector', _command('injector'), _env()).start()
    try:
        wait_for(lambda: proc.lines or not proc.running, 60.0, 'output of the injector')
        assert proc.kill() == -signal.SIGKILL
    finally:
        proc.kill()
    assert describe_exit(proc.returncode) == 'exit code -9 (SIGKILL)'
    assert not proc.died  # kill() is asked for


@LINUX
def test_forked_nodes_end_with_the_orchestrator(tmp_path):
    """SIGKILL the orchestrator: its fork server ends, and the node with it (parent death)."""
    script = textwrap.dedent(f"""
        import os, signal, sys, time
        from flexarm_ros.orchestrator.processes import NodeProcess
        proc = NodeProcess('injector', {_command('injector')!r}, dict(os.environ)).start()
        print(proc.pid, flush=True)
        deadline = time.monotonic() + 60
        while not any('injector ready' in line for line in proc.lines):
            assert proc.running and time.monotonic() < deadline, proc.tail(20)
            time.sleep(0.01)
        print('ready', flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    # into files, not pipes: a fork server that outlived the orchestrator would hold them open
    out, err = tmp_path / 'stdout', tmp_path / 'stderr'
    with open(out, 'w', encoding='utf-8') as stdout, open(err, 'w', encoding='utf-8') as stderr:
        code = subprocess.run([sys.executable, '-c', script], stdout=stdout, stderr=stderr,
                              timeout=120, env=_env()).returncode
    assert code == -signal.SIGKILL, err.read_text()
    pid, ready = out.read_text().split()
    assert ready == 'ready', out.read_text()
    try:
        wait_for(lambda: forked.pid_ended(int(pid)), 20.0, 'the node to end with its orchestrator')
    finally:
        if not forked.pid_ended(int(pid)):
            os.kill(int(pid), signal.SIGKILL)


def _executed_monitor_that_fails(env):
    """Start a monitor with an invalid dwell in ``env``; assert it was executed and exited 1."""
    proc = NodeProcess('monitor', _command('monitor', '-p', 'monitor.dwell:=-1.0'), env)
    proc.start()
    try:
        assert isinstance(proc.popen, subprocess.Popen)
        assert proc.wait(90.0) == 1
    finally:
        if proc.running:
            proc.kill()
    proc.join_output(5.0)
    return proc


@LINUX
def test_a_fork_that_fails_executes_the_node(monkeypatch):
    """A fork server that cannot fork (it died, say): the node is executed, and that is said."""
    def refuse(self, *args, **kwargs):
        raise OSError('the fork server ended')
    monkeypatch.setattr(forked.ForkedPopen, '__init__', refuse)
    proc = _executed_monitor_that_fails(_env())
    assert proc.lines[0] == 'the fork server ended: executing the node instead'
    assert 'monitor.dwell' in proc.tail(40)


@LINUX
def test_a_signal_sent_as_soon_as_the_node_is_forked_ends_it_with_0():
    """SIGINT and SIGTERM are held across the fork until the node's handler is in."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
        proc = NodeProcess('injector', _command('injector'), _env()).start()
        try:
            assert isinstance(proc.popen, forked.ForkedPopen)
            proc.send(sig)
            assert proc.wait(30.0) == 0, proc.tail(20)
        finally:
            if proc.running:
                proc.kill()
        proc.join_output(5.0)
        assert 'Traceback' not in proc.tail(40), proc.tail(40)


@LINUX
def test_a_node_whose_interpreter_settings_differ_is_executed():
    """What the interpreter or the preload read at start (PYTHONPATH, NUMBA_*) is the server's."""
    proc = _executed_monitor_that_fails(
        _env(NUMBA_CACHE_DIR=os.environ.get('NUMBA_CACHE_DIR', '') + '-other'))
    assert proc.lines[0] == ('the environment differs from the fork server in NUMBA_CACHE_DIR: '
                             'executing the node instead')


# ----------------------------------------------------------------------------
# The stop of a group: SIGINT one process at a time, then SIGTERM, then SIGKILL.

_CHILD = textwrap.dedent("""
    import os, signal, sys, time
    log, mode, teardown = sys.argv[1], sys.argv[2], float(sys.argv[3])
    def note(what):
        with open(log, 'a') as out:
            out.write(f'{what} {time.monotonic():.6f}\\n')
    def on_int(signum, frame):
        if mode in ('ignore-int', 'ignore-all'):
            note('int-ignored')
            return
        note('int')
        if mode == 'await-all':  # a teardown until every child of the group has its SIGINT
            logs = [os.path.join(os.path.dirname(log), name)
                    for name in os.listdir(os.path.dirname(log)) if name.endswith('.log')]
            end = time.monotonic() + teardown
            while time.monotonic() < end and not all(
                    'int' in open(path).read().split() for path in logs):
                time.sleep(0.01)
        else:
            time.sleep(teardown)  # a teardown that takes a while
        note('exit')
        os._exit(0)
    def on_term(signum, frame):
        note('term')
        if mode != 'ignore-all':
            os._exit(3)
    signal.signal(signal.SIGINT, on_int)
    signal.signal(signal.SIGTERM, on_term)
    note('ready')
    while True:
        time.sleep(0.05)
""")


def _children(tmp_path, modes, teardown=0.2):
    procs = []
    for i, mode in enumerate(modes):
        log = tmp_path / f'child{i}.log'
        proc = NodeProcess(f'child{i}', [sys.executable, '-c', _CHILD, str(log), mode,
                                         str(teardown)], _env())
        procs.append((proc.start(), log))
    for proc, log in procs:
        wait_for(lambda log=log: log.exists() and 'ready' in log.read_text(), 30.0,
                 f'{proc.name} to be ready')
    return procs


def _events(log):
    return [(word, float(t)) for word, t in (line.split() for line in log.read_text().split('\n')
                                             if line)]


def test_a_group_gets_its_sigints_one_at_a_time(tmp_path):
    procs = _children(tmp_path, ['normal'] * 3)
    codes = stop_processes([p for p, _ in procs], timeout=10.0)
    assert {k: codes[k] for k in ('child0', 'child1', 'child2')} == {
        'child0': 0, 'child1': 0, 'child2': 0}
    assert codes['_phase'] == {'child0': 'SIGINT', 'child1': 'SIGINT', 'child2': 'SIGINT'}
    assert all(0.2 <= codes['_seconds'][name] < 10.0 for name in codes['_phase'])
    times = [dict(_events(log)) for _, log in procs]
    # each child's teardown began after the one before it had ended, in the order given
    for before, after in zip(times, times[1:]):
        assert after['int'] >= before['exit'], (before, after)


def test_all_at_once_overlaps_the_teardowns(tmp_path):
    # each child's teardown lasts until all three have had their SIGINT (at most 8 s): the
    # teardowns overlap however late a busy machine lets a child handle its signal, if the
    # SIGINTs went out together; one at a time, each would wait its 8 s alone
    procs = _children(tmp_path, ['await-all'] * 3, teardown=8.0)
    codes = stop_processes([p for p, _ in procs], timeout=10.0, one_at_a_time=False)
    assert set(codes['_phase'].values()) == {'SIGINT'}
    times = [dict(_events(log)) for _, log in procs]
    assert max(t['int'] for t in times) < min(t['exit'] for t in times)


def test_a_process_that_ignores_sigint_gets_sigterm_then_sigkill(tmp_path):
    procs = _children(tmp_path, ['ignore-int', 'normal', 'ignore-all'])
    began = time.monotonic()  # CLOCK_MONOTONIC: the children's clock too
    # 2 s for each phase: a child that handles a signal must be done within it
    codes = stop_processes([p for p, _ in procs], timeout=2.0)
    assert codes['_phase'] == {'child0': 'SIGTERM', 'child1': 'SIGINT', 'child2': 'SIGKILL'}
    assert (codes['child0'], codes['child1'], codes['child2']) == (3, 0, -signal.SIGKILL)
    words = [[w for w, _ in _events(log)] for _, log in procs]
    assert words == [['ready', 'int-ignored', 'term'], ['ready', 'int', 'exit'],
                     ['ready', 'int-ignored', 'term']]
    # the one that ignored its SIGINT held the next back by its timeout, counted from the
    # parent's sending (child0 may note its SIGINT late on a busy machine), and by no more
    t0, t1 = dict(_events(procs[0][1])), dict(_events(procs[1][1]))
    assert t1['int'] - began >= 2.0
    assert t1['int'] - t0['int-ignored'] < 6.0
    assert codes['_seconds']['child2'] >= 2.0 + 2.0  # its SIGINT's timeout, then SIGTERM's


def test_processes_that_had_exited_are_reported_as_such(tmp_path):
    done = NodeProcess('done', [sys.executable, '-c', 'pass'], _env()).start()
    assert done.wait(30.0) == 0
    never = NodeProcess('never', [sys.executable, '-c', 'pass'], _env())
    codes = stop_processes([done, never], timeout=1.0)
    assert codes == {'done': 0, '_phase': {'done': 'exited'}, '_seconds': {'done': None}}
