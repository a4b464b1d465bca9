"""
The fork server of the node processes: preloaded once, it forks each node.

``python -m flexarm_ros.forkserver FD`` is started by the orchestrator
(:mod:`flexarm_ros.orchestrator.forked`, where the protocol is described)
on one end of a ``SOCK_SEQPACKET`` socket pair. It first does what every
node process started from scratch does before it loads its kernels
(:func:`preload`), then forks a node for each request and reports its exit.
It ends when the socket closes or on SIGTERM.

It lives outside :mod:`flexarm_ros.orchestrator` and imports no rclpy:
loading rclpy's libraries starts the LTTng tracing library's listener
threads (``ust_listener_thread``), and a process that forks with threads
running hands its children whatever locks they held. The only threads
here are the BLAS pools of numpy and scipy (OpenBLAS, which handles a fork:
``pthread_atfork``); each forked node imports rclpy itself and loads its
kernels from numba's cache.
"""

import atexit
import ctypes
import importlib
import json
import os
import pkgutil
import selectors
import signal
import socket
import sys
import threading

from flexarm_ros.nodes import signals

__all__ = ['NODE_PACKAGE', 'PACKET', 'SERVER_ENV_PREFIXES', 'preload', 'send', 'serve',
           'setup_node_process']

#: Environment variables read when the interpreter starts or the server preloads
#: (``PYTHONPATH``, ``LD_PRELOAD``, ``NUMBA_CACHE_DIR``, BLAS thread counts...): a
#: forked node has the server's, so a node whose environment differs in one of them
#: is executed instead (``PYTHONUNBUFFERED`` excepted: the child sets line buffering).
SERVER_ENV_PREFIXES = ('PYTHON', 'LD_', 'NUMBA_', 'OPENBLAS_', 'OMP_', 'MKL_')

#: Package whose modules the server forks (``flexarm_ros.nodes.<name>``).
NODE_PACKAGE = 'flexarm_ros.nodes.'
#: Largest message [bytes] received (a request carries the node's environment). An
#: AF_UNIX SEQPACKET message is limited by the socket's send buffer (about 208 kB
#: here): a larger request fails to send, and the node is executed instead.
PACKET = 1 << 18
#: Held from before a fork until the child has installed the node's handler.
_HELD = {signal.SIGINT, signal.SIGTERM}
_PR_SET_NAME = 15
_PR_SET_PDEATHSIG = 1


def _prctl(option, value):
    try:
        ctypes.CDLL(None, use_errno=True).prctl(option, value, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def setup_node_process(niceness=0):
    """
    In a node's process: SIGTERM when its parent dies (Linux), then ``niceness`` added.

    The ``preexec_fn`` of an executed node (through
    :class:`~flexarm_ros.orchestrator.processes.NodeProcess`) and the first step
    of a forked one; a no-op elsewhere than Linux.
    """
    _prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if niceness:
        try:
            os.nice(niceness)
        except OSError:
            pass


def preload():
    """
    Import numpy, numba and the numeric core, and set up numba's compiler target.

    numba imports scipy.linalg while it sets its target up. No rclpy (see the
    module's notes), no kernel: each node loads its own from the cache.
    """
    from numba.core.registry import cpu_target

    import flexarm_ros.core
    for module in pkgutil.iter_modules(flexarm_ros.core.__path__):
        importlib.import_module(f'flexarm_ros.core.{module.name}')
    cpu_target.target_context.refresh()
    cpu_target.typing_context.refresh()


def _child_main(request, output_fd, server_pid):
    """In the forked child: set the process up as an executed node's, run the node, exit."""
    code = 1
    try:
        from flexarm_ros.nodes import entry
        name = request['module'][len(NODE_PACKAGE):]
        os.setsid()
        setup_node_process(request.get('niceness', 0))
        if os.getppid() != server_pid:  # the server ended before the signal was set
            os._exit(0)
        _prctl(_PR_SET_NAME, name.encode()[:15])
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.close(devnull)
        os.dup2(output_fd, 1)
        os.dup2(output_fd, 2)
        os.close(output_fd)
        for stream in (sys.stdout, sys.stderr):
            stream.reconfigure(line_buffering=True)
        os.environ.clear()
        os.environ.update(request['env'])
        sys.argv = [request['module'], *request['args']]
        code = entry.run_node(name, sys.argv)
        # as the interpreter's exit does: the threads that are not daemons, then atexit
        shutdown = getattr(threading, '_shutdown', None)
        if shutdown is not None:
            shutdown()
        atexit._run_exitfuncs()
    except SystemExit as exc:
        code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: B902 -- reported, and the child must not return to the loop
        import traceback
        traceback.print_exc()
    finally:
        try:
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):
                    pass
            ctypes.CDLL(None).fflush(None)  # C stdio too (rcutils may log to a buffered stdout)
        finally:
            os._exit(code if isinstance(code, int) else 1)


def _serial(data):
    try:
        return json.loads(data).get('serial')
    except (ValueError, AttributeError):
        return None


def send(sock, message, fds=()):
    """Send ``message`` as one JSON packet on ``sock``, with the file descriptors ``fds``."""
    data = json.dumps(message).encode()
    if fds:
        socket.send_fds(sock, [data], list(fds))
    else:
        sock.send(data)


def serve(sock):
    """Run the fork server on ``sock`` until it closes or SIGTERM; return 0."""
    preload()
    wake_r, wake_w = os.pipe()
    for fd in (wake_r, wake_w):
        os.set_blocking(fd, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes the selector
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the orchestrator stops its nodes itself
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    server_pid = os.getpid()
    children = set()
    with selectors.DefaultSelector() as selector:
        selector.register(sock, selectors.EVENT_READ)
        selector.register(wake_r, selectors.EVENT_READ)
        while True:
            for key, _ in selector.select():
                if key.fileobj is wake_r:
                    while True:
                        try:
                            if not os.read(wake_r, 4096):
                                break
                        except BlockingIOError:
                            break
                    _reap(sock, children)
                    continue
                data, fds, _, _ = socket.recv_fds(sock, PACKET, 1)
                if not data:
                    return 0  # the orchestrator closed its end
                try:
                    request = json.loads(data)
                    if len(fds) != 1 or not str(request.get('module', '')).startswith(
                            NODE_PACKAGE):
                        raise ValueError('a node module and one output file descriptor')
                    # SIGINT and SIGTERM held from before the fork until the child has the
                    # node's handler (flexarm_ros.nodes.signals): a signal sent as soon as
                    # the pid is known is pending, not ignored nor taken by the server's
                    signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
                    try:
                        pid = os.fork()
                    except OSError:
                        signal.pthread_sigmask(signal.SIG_UNBLOCK, _HELD)
                        raise
                    if pid:
                        signal.pthread_sigmask(signal.SIG_UNBLOCK, _HELD)
                except (OSError, ValueError) as exc:
                    for fd in fds:
                        os.close(fd)
                    send(sock, {'serial': _serial(data), 'error': str(exc)})
                    continue
                if pid == 0:
                    try:  # never back into the loop: _child_main ends with os._exit
                        signal.set_wakeup_fd(-1)
                        selector.close()
                        for fd in (sock.detach(), wake_r, wake_w):
                            os.close(fd)
                        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
                        signals.reset()  # a fresh start's
                        signals.install()
                        signal.pthread_sigmask(signal.SIG_UNBLOCK, _HELD)
                        _child_main(request, fds[0], server_pid)
                    finally:
                        os._exit(1)
                os.close(fds[0])
                children.add(pid)
                send(sock, {'serial': request.get('serial'), 'pid': pid})


def _reap(sock, children):
    for pid in list(children):
        try:
            done, status = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            done, status = pid, 255 << 8
        if done:
            children.discard(pid)
            send(sock, {'exit': pid, 'code': os.waitstatus_to_exitcode(status)})


if __name__ == '__main__':
    sys.exit(serve(socket.socket(fileno=int(sys.argv[1]))))
