"""
Node processes forked from a preloaded server instead of started from scratch.

A node process started as ``python -m flexarm_ros.nodes.<name>`` spends most
of its start importing numpy, numba and scipy (numba imports it) and setting
up numba's compiler target before it loads its kernels: 1.5-2 s of CPU per
node here, the same work in every process. The orchestrator therefore starts
one **fork server** (``python -m flexarm_ros.forkserver FD``), which does
that work once (:func:`flexarm_ros.forkserver.preload`), and has it
fork each node. The child is then the node's own process from its first
instruction on, and ends as one started from scratch would.

The protocol, over a ``SOCK_SEQPACKET`` socket pair (one JSON message per
packet): the orchestrator sends ``{"module", "args", "env", "niceness"}``
with the write end of the node's output pipe attached (``SCM_RIGHTS``); the
server forks, answers ``{"pid"}`` (or ``{"error"}``), and sends ``{"exit":
pid, "code"}`` when the child ends (negative: the signal, as
:meth:`subprocess.Popen.poll` gives it). The server ends when the socket
closes (the orchestrator ended) or on SIGTERM (the orchestrator died: its
parent-death signal); its children get SIGTERM when it ends (theirs).

In the child, before the node runs (:func:`_child_main`): a session of its
own, the parent-death signal, the niceness, the process name (``ps -e``,
``pgrep``: the node's, as a console script's; the command line stays the
server's), standard output and error into the pipe, standard input from
``/dev/null``, the environment the node would have been executed with, and
the signal dispositions of a fresh process. Nothing of the orchestrator's
process is inherited: the server is a process of its own, its ``__main__``
this module.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from flexarm_ros.forkserver import NODE_PACKAGE, PACKET, send, SERVER_ENV_PREFIXES

__all__ = ['FORK_ENV', 'ForkedPopen', 'forkable', 'forking_enabled', 'pid_ended',
           'start_forkserver']

#: Environment variable: ``0`` has the orchestrator execute every node process
#: (``python -m flexarm_ros.nodes.<name>``) instead of forking it.
FORK_ENV = 'FLEXARM_NODE_FORK'


def forking_enabled():
    """Whether nodes are forked at all here: on Linux, unless ``FLEXARM_NODE_FORK=0``."""
    return sys.platform.startswith('linux') and os.environ.get(FORK_ENV, '').strip() != '0'


def forkable(command):
    """Whether ``command`` (``python -m flexarm_ros.nodes.<name> ...``) can be forked instead."""
    return (forking_enabled() and len(command) >= 3 and command[0] == sys.executable
            and command[1] == '-m' and command[2].startswith(NODE_PACKAGE))


class _Server:
    """The orchestrator's end of its fork server: requests, answers and exit codes."""

    def __init__(self):
        self.sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        #: The environment the server starts with (what its children get of it).
        self.environ = dict(os.environ)
        try:
            # its own session (a Ctrl-C at the terminal is the orchestrator's to act on);
            # it ends when its end of the socket closes: when this process ends, however
            self.process = subprocess.Popen(
                [sys.executable, '-m', 'flexarm_ros.forkserver', str(theirs.fileno())],
                pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, start_new_session=True, env=self.environ)
        finally:
            theirs.close()
        self.lock = threading.Lock()  # one request at a time
        self.changed = threading.Condition()
        self.serial = 0
        self.answers = {}  # {serial: answer} of the requests waited for
        self.abandoned = set()  # serials whose request stopped waiting (timeout, interrupt)
        self.live = {}  # {pid: record} of the children running (a pid may be reused later)
        self.closed = False
        self.reader = threading.Thread(target=self._read, name='flexarm-forkserver',
                                       daemon=True)
        self.reader.start()

    def _read(self):
        try:
            while True:
                data = self.sock.recv(PACKET)
                if not data:
                    return
                self._take(json.loads(data))
        except (OSError, ValueError):
            pass
        finally:
            with self.changed:
                self.closed = True
                self.changed.notify_all()

    def _take(self, message):
        with self.changed:
            if 'exit' in message:
                # a pid's exit always comes before the answer that could reuse the pid
                record = self.live.pop(message['exit'], None)
                if record is not None:
                    record['code'] = message['code']
            else:
                serial = message.get('serial')
                if 'pid' in message:
                    message['code'] = None
                    self.live[message['pid']] = message
                if serial in self.abandoned:  # nobody waits for this node: end it
                    self.abandoned.discard(serial)
                    if 'pid' in message:
                        _kill(message['pid'], signal.SIGTERM)
                else:
                    self.answers[serial] = message
            self.changed.notify_all()

    @property
    def alive(self):
        return not self.closed and self.process.poll() is None

    def close(self):
        """Close the socket: the server ends, and its children get their parent-death signal."""
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()

    def fork(self, module, args, env, output_fd, niceness, timeout=60.0):
        """Have the server fork the node; return its record (``pid``, ``code``)."""
        differ = sorted(k for k in set(env) | set(self.environ)
                        if k.startswith(SERVER_ENV_PREFIXES) and k != 'PYTHONUNBUFFERED'
                        and env.get(k) != self.environ.get(k))
        if differ:
            raise OSError('the environment differs from the fork server in '
                          + ', '.join(differ))
        with self.lock:
            self.serial += 1
            serial = self.serial
            request = {'serial': serial, 'module': module, 'args': list(args),
                       'env': dict(env), 'niceness': int(niceness)}
            send(self.sock, request, [output_fd])
            answer = None
            try:
                with self.changed:
                    self.changed.wait_for(lambda: serial in self.answers or self.closed,
                                          timeout)
                    answer = self.answers.pop(serial, None)
            finally:
                if answer is None:  # a timeout, the server's end or an interrupt
                    with self.changed:
                        late = self.answers.pop(serial, None)
                        if late is None:
                            self.abandoned.add(serial)  # the reader ends it when it comes
                        elif 'pid' in late:
                            _kill(late['pid'], signal.SIGTERM)
        if answer is None:
            raise OSError('the fork server ended' if self.closed else
                          f'the fork server did not answer within {timeout} s')
        if 'error' in answer:
            raise OSError(f'the fork server could not start {module}: {answer["error"]}')
        return answer

    def wait(self, record, timeout):
        """Wait up to ``timeout`` s (None: for ever) for the child's exit code; None if not yet."""
        with self.changed:
            self.changed.wait_for(lambda: record['code'] is not None or self.closed, timeout)
            if record['code'] is not None or not self.closed:
                return record['code']
        # the server died: the child ends by its parent-death signal, and nobody reports it
        deadline = None if timeout is None else time.monotonic() + timeout
        while not pid_ended(record['pid']):
            if deadline is not None and time.monotonic() >= deadline:
                return None
            time.sleep(0.05)
        record['code'] = -signal.SIGTERM
        return record['code']


def _kill(pid, sig):
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def pid_ended(pid):
    """Whether ``pid`` has ended (a zombie nobody reaps counts as ended)."""
    try:
        with open(f'/proc/{pid}/stat', encoding='utf-8') as stream:
            return stream.read().rsplit(')', 1)[1].split()[0] in 'ZX'
    except (OSError, IndexError):
        return True


_SERVER = {'server': None}
_SERVER_LOCK = threading.Lock()


def _server():
    with _SERVER_LOCK:
        server = _SERVER['server']
        if server is None or not server.alive:
            if server is not None:
                server.close()
            server = _SERVER['server'] = _Server()
        return server


def start_forkserver():
    """
    Start the fork server now, unless it runs or forking is off: it preloads meanwhile.

    The first node forked waits for the preload (1-2 s here); started before
    the orchestrator's own setup, the preload runs beside it.
    """
    if forking_enabled():
        _server()


class ForkedPopen:
    """
    A node forked by the fork server, with the part of ``subprocess.Popen`` used here.

    Parameters
    ----------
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

    def __init__(self, command, env, output_fd, niceness=0):
        self._server = _server()
        self._record = self._server.fork(command[2], command[3:], env, output_fd, niceness)
        self.pid = self._record['pid']
        self.args = list(command)

    @property
    def returncode(self):
        """The exit code once known (negative: the signal), else None."""
        return self._record['code']

    def poll(self):
        """Return the exit code (negative: the signal), None while the node runs."""
        return self._server.wait(self._record, 0)

    def wait(self, timeout=None):
        """Wait for the exit; raise ``subprocess.TimeoutExpired`` after ``timeout`` s."""
        code = self._server.wait(self._record, timeout)
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout)
        return code

    def send_signal(self, sig):
        """Send ``sig`` unless the node has exited (its pid may be another's by then)."""
        if self.poll() is None:
            _kill(self.pid, sig)

    def kill(self):
        """Send SIGKILL."""
        self.send_signal(signal.SIGKILL)
