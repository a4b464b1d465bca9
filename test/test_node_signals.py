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
#: Delays after the package's first code runs [s]: imports, rclpy.init, warm-up, spinning.
DELAYS = (0.0, 0.02, 0.1, 0.25, 0.5, 0.8, 1.2, 2.0, 4.0)

isolate_dds()


def _start(command):
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get('PYTHONPATH', ''))
    return subprocess.Popen(command, cwd=REPO, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _module(name):
    return [sys.executable, '-m', f'flexarm_ros.nodes.{name}', '--ros-args', '-r',
            f'__ns:=/signal_test_{os.getpid()}']


def _entry(name):
    """Return the console script (what ``ros2 run`` starts), beside the interpreter."""
    script = os.path.join(os.path.dirname(sys.executable), name)
    if not os.path.isfile(script):
        pytest.skip(f'no {name} console script beside {sys.executable}')
    return [script, '--ros-args', '-r', f'__ns:=/signal_test_{os.getpid()}']


def _handler_installed(pid):
    """Whether the process catches SIGTERM (``SigCgt`` of /proc): the package's handler is in."""
    try:
        with open(f'/proc/{pid}/status', encoding='ascii') as stream:
            for line in stream:
                if line.startswith('SigCgt:'):
                    return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))
    except OSError:
        pass
    return False


def _run_batch(command, sig):
    """
    Start one process per delay, signal each at its delay; return the outcomes.

    A delay counts from the moment the process catches SIGTERM, i.e. runs the
    package's first code (Python itself does not catch SIGTERM): before that
    it is the interpreter's own startup, which ends by the signal.
    """
    procs = [(delay, _start(command)) for delay in DELAYS]
    ready = {}
    deadline = time.monotonic() + 30.0
    while len(ready) < len(procs) and time.monotonic() < deadline:
        for delay, proc in procs:
            if proc not in ready and (_handler_installed(proc.pid) or proc.poll() is not None):
                ready[proc] = time.monotonic()
        time.sleep(0.002)
    for delay, proc in sorted(procs, key=lambda item: item[0]):
        wait = ready.get(proc, time.monotonic()) + delay - time.monotonic()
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


@pytest.mark.parametrize('filename, function', [
    ('/site-packages/llvmlite/binding/executionengine.py', '_raw_object_cache_notify'),
    ('/site-packages/llvmlite/binding/executionengine.py', '_raw_object_cache_getbuffer'),
    ('<frozen importlib._bootstrap>', 'cb'),
    ('/usr/lib/python3.11/weakref.py', 'remove'),
    ('/site-packages/somewhere/module.py', '__del__'),
])
def test_a_signal_inside_a_callback_python_drops_is_recorded_not_raised(
        monkeypatch, filename, function):
    """
    An exception raised in such a callback is printed and dropped: the signal waits for ``run``.

    numba compiles or loads a kernel through llvmlite's object-cache callbacks;
    the import system frees a module's lock in a weakref callback (a SIGINT
    landed there once, in a monitor still loading its kernels). A signal that
    lands in one is recorded (``run`` then skips the spin and ends with status
    0), while one anywhere else raises ``Interrupted``.
    """
    from flexarm_ros.nodes import signals
    monkeypatch.setattr(signals, '_state', {'phase': 'starting', 'received': None})
    namespace = {'handler': signals._handler, 'sys': sys}
    code = compile(f'def {function}():\n'
                   '    handler(2, sys._getframe())\n', filename, 'exec')
    exec(code, namespace)
    namespace[function]()
    assert signals.received() == 2 and signals.phase() == 'starting'
    with pytest.raises(signals.Interrupted):
        signals._handler(15, sys._getframe())
    assert signals.received() == 2 and signals.phase() == 'stopping'
