"""
SIGINT and SIGTERM in the node executables: a clean end at any moment, status 0.

Python's default SIGINT handler raises ``KeyboardInterrupt`` wherever the
main thread happens to be. During a node's startup that may be inside an
import or inside the ``exec`` that a lazily imported library runs (numba's
first compile imports scipy, whose ``array_api_compat`` executes ``from numpy
import *``); a ``KeyboardInterrupt`` raised through it sets CPython's
unhandled-interrupt flag, and the interpreter then kills itself with SIGINT
at exit although ``main()`` returned 0. SIGTERM, by default, ends the process
with no cleanup at all.

:func:`install` replaces both handlers, before the heavy imports, with one
that depends on the phase of the process:

* ``importing`` (the node module's imports, outside any function that could
  catch an exception): only record the signal; :func:`begin` acts on it;
* ``starting`` (from :func:`begin`: ``rclpy.init``, the node's constructor
  and its kernel warm-up): raise :class:`Interrupted`, a ``BaseException``
  that is not ``KeyboardInterrupt``; :func:`flexarm_ros.nodes.common.run`
  catches it, cleans up and returns 0. Inside a callback whose exception
  Python would print and drop (one of llvmlite's ctypes callbacks while numba
  compiles or loads a kernel, the import system's weakref callback that frees
  a module lock, a ``__del__``), only record the signal: the constructor goes
  on, and ``run`` sees the signal before it spins and ends as cleanly;
* ``spinning``: only record the signal; rclpy's own handler (installed by
  ``rclpy.init``, which chains to this one) shuts the context down and wakes
  the executor, so the spin loop ends between callbacks, never inside one;
* ``stopping``: only record it.

The node executables (``plant``, ``observer``... console scripts, and
``python -m flexarm_ros.nodes.<name>``) install it from the package's
``__init__``, the first code of ``flexarm_ros`` that runs. Exit status after
SIGINT or SIGTERM: 0. A signal during the interpreter's own startup, before
that (the first few tens of milliseconds, before any node code runs), gets
Python's default: the process ends by the signal (a shell shows 130 or 143).
"""

# the C module: ``signal`` imports enum and re, a window in which Python's
# default handler would still raise KeyboardInterrupt
import _signal

__all__ = ['Interrupted', 'begin', 'install', 'phase', 'received', 'reset', 'set_phase']


class Interrupted(BaseException):
    """SIGINT or SIGTERM during a node's startup."""

    def __init__(self, signum):
        super().__init__(f'signal {signum}')
        self.signum = signum


_state = {'phase': None, 'received': None}


#: Functions that Python calls where an exception raised is printed and lost
#: ("Exception ignored in ..."), as (part of the file name, function name):
#: llvmlite's ctypes callbacks (numba's object cache, while a kernel compiles or
#: loads), the import system's weakref callback that drops a module's import lock
#: (a SIGINT landed there in a monitor still loading its kernels), and the weakref
#: callbacks of the standard library's weak containers; and any ``__del__``.
_CALLBACKS = frozenset({
    ('llvmlite', '_raw_object_cache_notify'),
    ('llvmlite', '_raw_object_cache_getbuffer'),
    ('importlib._bootstrap', 'cb'),
    ('weakref', 'remove'),
    ('_weakrefset', '_remove'),
})


def _in_callback(frame):
    """Whether ``frame`` runs in a callback whose exceptions Python drops (:data:`_CALLBACKS`)."""
    while frame is not None:
        code = frame.f_code
        if code.co_name == '__del__' or any(
                name == code.co_name and part in code.co_filename for part, name in _CALLBACKS):
            return True
        frame = frame.f_back
    return False


def _handler(signum, frame):
    if _state['received'] is None:
        _state['received'] = signum
    if _state['phase'] == 'starting' and not _in_callback(frame):
        _state['phase'] = 'stopping'
        raise Interrupted(signum)


def install():
    """
    Install the handler for SIGINT and SIGTERM (once, from the main thread).

    Returns
    -------
    bool
        Whether it is installed (False outside the main thread).

    """
    if _state['phase'] is not None:
        return True
    try:
        _signal.signal(_signal.SIGINT, _handler)
        _signal.signal(_signal.SIGTERM, _handler)
    except ValueError:  # not the main thread
        return False
    _state['phase'] = 'importing'
    return True


def reset():
    """
    Forget the phase and any signal received: the state of a process that has just started.

    For a process forked from one that imported this module (the fork
    server's nodes, :mod:`flexarm_ros.forkserver`); call :func:`install` next.
    The dispositions of SIGINT and SIGTERM are the caller's to set.
    """
    _state.update(phase=None, received=None)


def begin():
    """
    Enter ``starting``: from here a signal raises :class:`Interrupted`.

    Raises
    ------
    Interrupted
        At once, when a signal came while importing.

    """
    if _state['phase'] in (None, 'importing'):
        install()
        _state['phase'] = 'starting'
        if _state['received'] is not None:
            _state['phase'] = 'stopping'
            raise Interrupted(_state['received'])


def phase():
    """``None`` (not installed), ``'starting'``, ``'spinning'`` or ``'stopping'``."""
    return _state['phase']


def set_phase(name):
    """Enter ``'spinning'`` or ``'stopping'`` (no-op when the handler is not installed)."""
    if _state['phase'] is not None:
        _state['phase'] = name


def received():
    """Return the number of the first signal received, or None."""
    return _state['received']
