"""
rclpy message builders and readers for the graph's message shapes.

Off the hot paths (tests, tools, user code) messages are rclpy objects:
:func:`joint_state` builds one, :func:`joint_values` reads one array with the
checks of :meth:`JointStateLayout.decode <flexarm_ros.contract.codec.JointStateLayout.decode>`,
and :class:`JointStateMessage` keeps one message to refill.
"""

import array
import math

import numpy as np
from sensor_msgs.msg import JointState

from flexarm_ros.contract.stamps import NS_PER_S
from flexarm_ros.contract.topics import JOINTS

__all__ = ['JointStateMessage', 'joint_state', 'joint_values']

_isfinite = math.isfinite


def joint_state(stamp, names, position=None, velocity=None, effort=None):
    """
    Build a ``sensor_msgs/JointState``.

    Parameters
    ----------
    stamp : builtin_interfaces.msg.Time
        ``header.stamp``.
    names : sequence of str
        ``name``.
    position, velocity, effort : sequence of float, optional
        The arrays; left empty when None.

    Returns
    -------
    sensor_msgs.msg.JointState

    """
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    if position is not None:
        msg.position = array.array('d', [float(v) for v in position])
    if velocity is not None:
        msg.velocity = array.array('d', [float(v) for v in velocity])
    if effort is not None:
        msg.effort = array.array('d', [float(v) for v in effort])
    return msg


def joint_values(msg, field, names=JOINTS):
    """
    Read one array of a ``JointState`` in the order of ``names``.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        The message.
    field : {'position', 'velocity', 'effort'}
        The array to read.
    names : sequence of str
        Expected joint names. The message may list them in any order, or give
        no names at all (then the values are taken in the order of ``names``).

    Returns
    -------
    numpy.ndarray, shape (len(names),)

    Raises
    ------
    ValueError
        On wrong or repeated names, a wrong number of values or a non-finite value.

    """
    values = getattr(msg, field)
    count = len(names)
    if len(values) != count:
        raise ValueError(f'{field}: expected {count} values, got {len(values)}')
    given = msg.name
    if given and tuple(given) != tuple(names):
        given = list(given)
        if len(given) != count or sorted(given) != sorted(names):
            raise ValueError(f'name: expected {list(names)} (any order), got {given[:8]}')
        values = [values[given.index(name)] for name in names]
    for value in values:
        if not _isfinite(value):
            raise ValueError(f'{field}: values must be finite, got '
                             f'{np.array(values, dtype=float).tolist()}')
    return np.array(values, dtype=float)


class JointStateMessage:
    """
    One ``sensor_msgs/JointState`` kept and refilled for every sample.

    Parameters
    ----------
    names : sequence of str
        ``name``, fixed.
    position, velocity, effort : int
        Lengths of the arrays (0 leaves one empty).

    """

    __slots__ = ('msg', '_stamp', '_position', '_velocity', '_effort')

    def __init__(self, names, position=0, velocity=0, effort=0):
        msg = JointState()
        msg.name = list(names)
        msg.position = array.array('d', bytes(8 * position))
        msg.velocity = array.array('d', bytes(8 * velocity))
        msg.effort = array.array('d', bytes(8 * effort))
        self.msg = msg
        self._stamp = msg.header.stamp
        self._position = msg.position
        self._velocity = msg.velocity
        self._effort = msg.effort

    def fill(self, ns, position=(), velocity=(), effort=()):
        """Set the stamp [ns] and the values; return the message."""
        stamp = self._stamp
        stamp.sec = ns // NS_PER_S
        stamp.nanosec = ns % NS_PER_S
        for out, values in ((self._position, position), (self._velocity, velocity),
                            (self._effort, effort)):
            for i, value in enumerate(values):
                out[i] = value
        return self.msg
