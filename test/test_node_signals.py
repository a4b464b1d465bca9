"""
SIGINT and SIGTERM at any moment of a node's life end it cleanly with status 0.

The signals are sent at many moments of the startup (imports, ``rclpy.init``,
the constructor and its kernel warm-up, the first spin) and while spinning,
to the ``python -m flexarm_ros.nodes.<name>`` form (what ``flexarm-run``
starts) and to the console script's entry point (what ``ros2 run`` starts).
"""

import os
import signal
import subprocess
import sys
import time

import pytest

from ros_helpers import isolate_dds

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Delays after the start [s]: from the interpreter's first imports to spinning.
DELAYS = (0.05, 0.15, 0.3, 0.5, 0.8, 1.2, 2.0, 4.0)

isolate_dds()


def _start(command):
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get('PYTHONPATH', ''))
    return subprocess.Popen(command, cwd=REPO, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _module(name):
    return [sys.executable, '-m', f'flexarm_ros.nodes.{name}', '--ros-args', '-r',
            f'__ns:=/signal_test_{os.getpid()}']


def _entry(name):
    code = f'import sys; from flexarm_ros.nodes.entry import {name}; sys.exit({name}())'
    return [sys.executable, '-c', code, '--ros-args', '-r', f'__ns:=/signal_test_{os.getpid()}']


def _run_batch(command, sig):
    """Start one process per delay, signal each at its delay; return the outcomes."""
    procs = []
    t0 = time.monotonic()
    for delay in DELAYS:
        procs.append((delay, _start(command)))
    pending = sorted(procs, key=lambda item: item[0])
    for delay, proc in pending:
        wait = t0 + delay - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        proc.send_signal(sig)
    out = []
    for delay, proc in procs:
        try:
            _, err = proc.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
            out.append((delay, 'hung', err))
            continue
        out.append((delay, proc.returncode, err))
    return out


@pytest.mark.slow
@pytest.mark.parametrize('name, form, sig', [
    ('monitor', 'module', signal.SIGINT),
    ('monitor', 'module', signal.SIGTERM),
    ('observer', 'entry', signal.SIGINT),
    ('plant', 'entry', signal.SIGTERM),
])
def test_signal_at_any_moment_of_startup_exits_0(name, form, sig):
    command = _module(name) if form == 'module' else _entry(name)
    outcomes = _run_batch(command, sig)
    bad = [(delay, code, err[-600:]) for delay, code, err in outcomes
           if code != 0 or 'Traceback' in err or '[FATAL]' in err]
    assert not bad, bad
