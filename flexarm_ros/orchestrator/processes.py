"""
Process supervision: node processes, their output, their stop.

A :class:`NodeProcess` is one node as a child process in its own session,
its output read by a thread, kept (the last lines, for error reports) and
forwarded prefixed with ``[name]``. On Linux the child gets SIGTERM when the
orchestrator dies (``prctl(PR_SET_PDEATHSIG)``), then its niceness
(:func:`flexarm_ros.forkserver.setup_node_process`, shared with forked
nodes). :func:`stop_processes` stops a group: SIGINT to one process at a
time, each waited for; then SIGTERM, wait; then SIGKILL.
"""

import collections
import functools
import os
import signal
import subprocess
import sys
import threading
import time

from flexarm_ros.forkserver import setup_node_process
from flexarm_ros.orchestrator.forked import forkable, ForkedPopen
from flexarm_ros.orchestrator.graph import OrchestratorError

__all__ = ['NodeProcess', 'describe_exit', 'stop_processes', 'write_prefixed']


def write_prefixed(out, prefix, line):
    """Write ``[prefix] line`` to ``out`` (None: nowhere) and flush; skip a closed ``out``."""
    if out is not None:
        try:
            out.write(f'[{prefix}] {line}\n')
            out.flush()
        except (OSError, ValueError):
            pass


def describe_exit(code):
    """``'exit code C'``, with the signal's name for a negative code; ``'still running'``."""
    if code is None:
        return 'still running'
    if code < 0:
        try:
            return f'exit code {code} ({signal.Signals(-code).name})'
        except ValueError:
            return f'exit code {code}'
    return f'exit code {code}'


class NodeProcess:
    """
    One node as a child process, its output kept (and forwarded, prefixed).

    Parameters
    ----------
    name : str
        Node name (:data:`~flexarm_ros.orchestrator.graph.NODES`).
    command : list of str
        Its command line (:func:`~flexarm_ros.orchestrator.graph.node_command`).
    env : dict
    output : file-like, optional
        Where the child's output lines go as ``[name] line``; None keeps them only.
    tail : int
        Output lines kept for error reports.
    niceness : int
        Added to the child's niceness (after the parent-death signal is set).
    fork : bool
        Fork a node of this package from the preloaded fork server
        (:mod:`~flexarm_ros.orchestrator.forked`) rather than execute
        ``command``, where there is one (Linux) and ``command`` runs this
        interpreter.

    """

    def __init__(self, name, command, env, output=None, tail=40, niceness=0, fork=True):
        self.name = name
        self.fork = fork
        self.niceness = int(niceness)
        self.command = list(command)
        self.env = env
        self.output = output
        self.lines = collections.deque(maxlen=tail)
        self.popen = None
        self.expected_exit = False
        self.starts = 0
        self._reader = None

    def start(self):
        """Start (or restart) the process; returns self."""
        if self.running:
            raise OrchestratorError(f'{self.name}: already running (pid {self.popen.pid})')
        self.expected_exit = False
        stream = self._fork() if self.fork and forkable(self.command) else None
        if stream is None:
            kwargs = {}
            if sys.platform.startswith('linux'):
                kwargs['preexec_fn'] = functools.partial(setup_node_process, self.niceness)
            self.popen = subprocess.Popen(
                self.command, env=self.env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, start_new_session=True, **kwargs)
            stream = self.popen.stdout
        self.starts += 1
        self._reader = threading.Thread(target=self._read, args=(stream,),
                                        name=f'{self.name}-output', daemon=True)
        self._reader.start()
        return self

    def _fork(self):
        """Fork the node from the fork server; return its output stream, None if it failed."""
        read_fd, write_fd = os.pipe()
        try:
            self.popen = ForkedPopen(self.command, self.env, write_fd, self.niceness)
        except OSError as exc:
            os.close(read_fd)
            self._forward(f'{exc}: executing the node instead')
            return None
        finally:
            os.close(write_fd)
        return os.fdopen(read_fd, 'rb')

    def _forward(self, line):
        self.lines.append(line)
        write_prefixed(self.output, self.name, line)

    def _read(self, stream):
        for raw in iter(stream.readline, b''):
            self._forward(raw.decode('utf-8', 'replace').rstrip('\n'))
        stream.close()

    @property
    def pid(self):
        """Process id, or None before the start."""
        return self.popen.pid if self.popen is not None else None

    @property
    def running(self):
        """Whether the process was started and has not exited."""
        return self.popen is not None and self.popen.poll() is None

    @property
    def returncode(self):
        """Exit code (negative: killed by that signal), None while running."""
        return self.popen.poll() if self.popen is not None else None

    @property
    def died(self):
        """Whether the process exited without being asked to."""
        return (self.popen is not None and not self.expected_exit
                and self.popen.poll() is not None)

    def send(self, sig, expected=True):
        """Send ``sig``; ``expected`` marks the exit that follows as asked for."""
        if expected:
            self.expected_exit = True
        if self.running:
            try:
                self.popen.send_signal(sig)
            except ProcessLookupError:
                pass

    def kill(self, sig=signal.SIGKILL, wait=5.0):
        """Kill the process (as a failure would: the exit is expected) and reap it."""
        self.send(sig)
        if self.popen is not None:
            try:
                self.popen.wait(wait)
            except subprocess.TimeoutExpired:
                pass
        return self.returncode

    def wait(self, timeout):
        """Wait at most ``timeout`` s for the exit; returns the exit code or None."""
        if self.popen is None:
            return None
        try:
            return self.popen.wait(max(0.0, timeout))
        except subprocess.TimeoutExpired:
            return None

    def join_output(self, timeout=1.0):
        """Wait for the output reader to see the end of the child's output."""
        if self._reader is not None:
            self._reader.join(timeout)

    def reap(self, timeout=0.5):
        """Take note of an exit (it is no death any more) and wait for its last output."""
        self.expected_exit = True
        self.join_output(timeout)

    def tail(self, lines):
        """Return the last ``lines`` lines of output, joined."""
        return '\n'.join(list(self.lines)[-lines:])

    def describe(self):
        """``'<name> (pid N): exit code C'``."""
        return f'{self.name} (pid {self.pid}): {describe_exit(self.returncode)}'


def stop_processes(processes, timeout=5.0, one_at_a_time=True):
    """
    Stop node processes: SIGINT one at a time, each waited for; SIGTERM, wait; SIGKILL.

    By default the SIGINTs go one at a time: each process, in the order
    given, gets its SIGINT once the one before has exited (or has had
    ``timeout`` to do so). So no two nodes tear down their DDS participants
    at once: in Fast DDS 2.14 (Jazzy's), a node deleting its participant
    while it learns that another node's writers are gone was seen to
    deadlock (``DomainParticipant::set_listener`` waiting for a discovery
    callback that never returns, the GIL held, so neither SIGINT nor SIGTERM
    ends it): about one graph stop in a hundred here when all the nodes got
    their SIGINT together. SIGTERM and SIGKILL, for the processes still
    running after that, go to all of them at once.

    Parameters
    ----------
    processes : iterable of NodeProcess
        The processes to stop, in that order (those never started are skipped).
    timeout : float
        Wall time each process has after its SIGINT, and all the processes
        after the SIGTERM [s]. With ``one_at_a_time`` false, the SIGINT phase
        also waits ``timeout`` for all of them together.
    one_at_a_time : bool
        Send SIGINT to one process at a time, as above; all at once if false.

    Returns
    -------
    dict
        ``{name: exit code}``; also records which phase ended each one in
        ``'_phase'`` of the result (``{name: 'SIGINT' | 'SIGTERM' | 'SIGKILL'
        | 'exited'}``) and how long each took after its first signal in
        ``'_seconds'`` (``{name: s}``, None for one that had exited).

    """
    procs = [p for p in processes if p.popen is not None]
    phase = {}
    seconds = {}
    sent = {}
    for proc in procs:
        if not proc.running:
            phase[proc.name] = 'exited'
            seconds[proc.name] = None

    def ended(proc, sig):
        phase[proc.name] = sig.name
        seconds[proc.name] = round(time.monotonic() - sent[proc.name], 4)

    def send(proc, sig):
        sent.setdefault(proc.name, time.monotonic())
        proc.send(sig)

    if one_at_a_time:
        for proc in [p for p in procs if p.running]:
            send(proc, signal.SIGINT)
            if proc.wait(timeout) is not None:
                ended(proc, signal.SIGINT)
    signals = (signal.SIGTERM, signal.SIGKILL) if one_at_a_time else (
        signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
    for sig in signals:
        alive = [p for p in procs if p.running]
        if not alive:
            break
        for proc in alive:
            send(proc, sig)
        deadline = time.monotonic() + (timeout if sig != signal.SIGKILL else 5.0)
        for proc in alive:
            if proc.wait(deadline - time.monotonic()) is not None:
                ended(proc, sig)
    for proc in procs:
        proc.join_output()
    codes = {p.name: p.returncode for p in procs}
    codes['_phase'] = phase
    codes['_seconds'] = seconds
    return codes
