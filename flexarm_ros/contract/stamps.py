"""
Stamps of the graph: integer nanoseconds of simulated time.

Sample ``k`` of a run with step ``dt`` is stamped ``round(k dt 1e9)`` ns
(:func:`stamp_ns`); every node recovers its time from the stamps of its
inputs (:func:`time_from_stamp`), so that none of the loop nodes needs
``/clock``.
"""

from builtin_interfaces.msg import Time

__all__ = ['NS_PER_S', 'index_from_ns', 'ns_from_stamp', 'stamp_from_ns', 'stamp_ns',
           'time_from_ns', 'time_from_stamp']

NS_PER_S = 1_000_000_000


def stamp_ns(k, dt):
    """Integer nanoseconds of sample ``k`` for the step ``dt`` [s]: ``round(k dt 1e9)``."""
    return int(round(k * dt * 1e9))


def stamp_from_ns(ns):
    """Return the ``builtin_interfaces/Time`` of ``ns`` integer nanoseconds."""
    ns = int(ns)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def ns_from_stamp(stamp):
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def time_from_ns(ns):
    """Time [s] of integer nanoseconds (the nearest float)."""
    return ns / 1e9


def time_from_stamp(stamp):
    """Time [s] of a ``builtin_interfaces/Time`` (the nearest float to its nanoseconds)."""
    return time_from_ns(ns_from_stamp(stamp))


def index_from_ns(ns, dt):
    """Sample index ``k`` whose stamp is nearest to ``ns`` for the step ``dt`` [s]."""
    return int(round(ns / (dt * 1e9)))
