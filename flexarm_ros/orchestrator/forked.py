"""
Node processes forked from a preloaded server instead of started from scratch.

A node process started as ``python -m flexarm_ros.nodes.<name>`` spends most
of its start importing (rclpy, numpy, numba, scipy through numba) and
initialising numba's compiler target before it loads its kernels: 1.5-2 s of
CPU per node here, the same work in every process. :func:`start_forked`
starts the node instead as a child of Python's forkserver
(:mod:`multiprocessing.forkserver`), which has imported numba and the numeric
core and initialised numba once (:mod:`flexarm_ros.orchestrator.preload`); the
child is then the node's own process (its pid, its DDS participant, its exit
code) from its first instruction on, and ends as one started from scratch
would: its parameters, its environment, its output and its signals are the
same.

In the child, before the node runs (:func:`_node_child`):

- the forkserver's liveness pipe is closed, so that the server ends with the
  orchestrator and the node, through its parent-death signal, with the
  server;
- the process name (``ps -e``, ``pgrep``) is the node's, as a console script's
  is; the command line stays the forkserver's;
- a session of its own, the parent-death signal (SIGTERM) and the niceness,
  as :class:`~flexarm_ros.orchestrator.processes.NodeProcess` gives an
  executed child;
- standard output and error go to the orchestrator's pipe;
- the environment is the one the node would have been executed with.

Exit codes come from the forkserver (negative: the signal), as
:meth:`subprocess.Popen.poll` gives them; :class:`ForkedPopen` offers the
part of :class:`subprocess.Popen` that ``NodeProcess`` uses.
"""

import atexit
import ctypes
import multiprocessing
from multiprocessing import reduction
import multiprocessing.connection
import os
import signal
import subprocess
import sys
import threading

__all__ = ['FORK_ENV', 'ForkedPopen', 'PRELOAD', 'fork_context', 'forkable', 'start_forkserver']

#: Environment variable: ``0`` has the orchestrator execute every node process
#: (``python -m flexarm_ros.nodes.<name>``) instead of forking it.
FORK_ENV = 'FLEXARM_NODE_FORK'

#: Module the forkserver imports before it forks the first node.
PRELOAD = 'flexarm_ros.orchestrator.preload'
_NODE_PACKAGE = 'flexarm_ros.nodes.'
_PR_SET_NAME = 15
#: One lock for the starts and the polls of forked children: multiprocessing's
#: ``Process.start`` polls every child it started, and two threads polling one
#: child could both read its exit status from the forkserver's pipe.
_LOCK = threading.Lock()


def fork_context():
    """Return the forkserver context, its preload set; None where there is no forkserver."""
    if not sys.platform.startswith('linux') or os.environ.get(FORK_ENV, '').strip() == '0':
        return None
    try:
        ctx = multiprocessing.get_context('forkserver')
    except ValueError:
        return None
    # before the server starts; once it runs, this changes nothing
    ctx.set_forkserver_preload([PRELOAD])
    return ctx


def start_forkserver():
    """
    Start the forkserver now, if there is one and it is not running: it preloads meanwhile.

    The first node forked waits for the preload (1-2 s here); started before
    the orchestrator's own setup, the preload runs beside it.
    """
    if fork_context() is not None:
        from multiprocessing import forkserver
        forkserver.ensure_running()


def forkable(command):
    """Whether ``command`` (``python -m flexarm_ros.nodes.<name> ...``) can be forked instead."""
    return (len(command) >= 3 and command[0] == sys.executable and command[1] == '-m'
            and command[2].startswith(_NODE_PACKAGE))


class _ChildFd:
    """A file descriptor handed to the forked child (duplicated through the forkserver)."""

    def __init__(self, fd):
        self.fd = fd

    def __reduce__(self):
        return _rebuild_fd, (reduction.DupFd(self.fd),)


def _rebuild_fd(dup):
    return _ChildFd(dup.detach())


def _close_forkserver_alive_fd():
    # every child holds the write end of the server's liveness pipe (for children that
    # fork through the server in turn): a node would keep the server, and so itself,
    # alive after the orchestrator died
    from multiprocessing import forkserver
    fd = getattr(getattr(forkserver, '_forkserver', None), '_forkserver_alive_fd', None)
    if fd is not None:
        try:
            os.close(fd)
        except OSError:
            pass
        forkserver._forkserver._forkserver_alive_fd = None


def _set_process_name(name):
    # the command line stays the forkserver's; the name (ps -e, top, pgrep) is the node's,
    # as the console script's (ros2 run) is
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _node_child(module, args, env, output, niceness):
    """Run in the forked child: set the process up as an executed node's, then run the node."""
    from flexarm_ros.nodes import entry
    from flexarm_ros.orchestrator.processes import _child_setup
    name = module[len(_NODE_PACKAGE):]
    _close_forkserver_alive_fd()
    _set_process_name(name)
    os.setsid()
    _child_setup(niceness)()
    for target in (1, 2):
        os.dup2(output.fd, target)
    os.close(output.fd)
    for stream in (sys.stdout, sys.stderr):
        stream.reconfigure(line_buffering=True)
    os.environ.clear()
    os.environ.update(env)
    sys.argv = [module, *args]
    try:
        code = entry.run_node(name, sys.argv)
    finally:
        # multiprocessing ends its children with os._exit: atexit would not run
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
    sys.exit(code)


class ForkedPopen:
    """
    A node forked through the forkserver, with the part of ``subprocess.Popen`` used here.

    Parameters
    ----------
    ctx : multiprocessing.context.ForkServerContext
        From :func:`fork_context`.
    command : list of str
        ``python -m flexarm_ros.nodes.<name> ARGS...`` (:func:`forkable`).
    env : dict
        The node's environment.
    output_fd : int
        Write end of the pipe that gets the node's standard output and error;
        the child gets a copy, the caller closes its own.
    niceness : int
        Added to the child's niceness.

    """

    def __init__(self, ctx, command, env, output_fd, niceness=0):
        self._process = ctx.Process(
            target=_node_child, name=command[2],
            args=(command[2], list(command[3:]), dict(env), _ChildFd(output_fd), niceness),
            daemon=True)  # ended by multiprocessing if the orchestrator exits before it
        with _LOCK:
            self._process.start()
        self.pid = self._process.pid
        self.returncode = None

    def poll(self):
        """Return the exit code (negative: the signal), None while the node runs."""
        if self.returncode is None:
            with _LOCK:
                self.returncode = self._process.exitcode
        return self.returncode

    def wait(self, timeout=None):
        """Wait for the exit; raise ``subprocess.TimeoutExpired`` after ``timeout`` s."""
        if self.poll() is None:
            # until the forkserver has written the exit status (read by poll, under the lock)
            multiprocessing.connection.wait([self._process.sentinel], timeout)
        if self.poll() is None:
            raise subprocess.TimeoutExpired(self._process.name, timeout)
        return self.returncode

    def send_signal(self, sig):
        """Send ``sig`` unless the node has exited (its pid may be another's by then)."""
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self):
        """Send SIGKILL."""
        self.send_signal(signal.SIGKILL)
