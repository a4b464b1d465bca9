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

* ``starting`` (imports, ``rclpy.init``, the node's constructor and its
  kernel warm-up): raise :class:`Interrupted`, a ``BaseException`` that is not
  ``KeyboardInterrupt``; :func:`flexarm_ros.nodes.common.run` catches it,
  cleans up and returns 0;
* ``spinning``: only record the signal; rclpy's own handler (installed by
  ``rclpy.init``, which chains to this one) shuts the context down and wakes
  the executor, so the spin loop ends between callbacks, never inside one;
* ``stopping``: only record it.

The node executables (``plant``, ``observer``... console scripts, through
:mod:`flexarm_ros.nodes.entry`, and ``python -m flexarm_ros.nodes.<name>``,
through the package's ``__init__``) install it before importing the node
module. Exit status after SIGINT or SIGTERM: 0.
"""

import signal
import threading

__all__ = ['Interrupted', 'install', 'phase', 'received', 'set_phase']


class Interrupted(BaseException):
    """SIGINT or SIGTERM during a node's startup."""

    def __init__(self, signum):
        super().__init__(f'signal {signum}')
        self.signum = signum


_state = {'phase': None, 'received': None}


def _handler(signum, frame):
    if _state['received'] is None:
        _state['received'] = signum
    if _state['phase'] == 'starting':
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
    if threading.current_thread() is not threading.main_thread():
        return False
    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    _state['phase'] = 'starting'
    return True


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
