"""
Subscriptions taken in batches instead of dispatched per message.

An rclpy executor wakes, calls into Python and takes for every message, which
costs tens of microseconds each; a subscription whose messages are only
needed now and then (the injector's ``/clock``: the latest time, when an event
is fired) or in bulk (the orchestrator's collector) is cheaper taken by the
node itself. :class:`DrainedSubscriptions` is a ``Node`` mixin whose
``subscriptions`` property (what every rclpy executor enumerates) leaves out
the subscriptions created with a :class:`Drained` callback; :func:`take_all`
and :func:`take_latest` take their raw messages. They remain the node's
subscriptions in the graph (matched, listed, destroyed with the node).
"""

from rclpy.exceptions import InvalidHandle
from rclpy.node import Node

__all__ = ['Drained', 'DrainedSubscriptions', 'take_all', 'take_latest']


class Drained:
    """
    Callback marker of a drained subscription.

    Parameters
    ----------
    handler : callable, optional
        Called with the message if an executor dispatched it after all (it
        should not), so that nothing is lost.

    """

    __slots__ = ('handler',)

    def __init__(self, handler=None):
        self.handler = handler

    def __call__(self, data):
        if self.handler is not None:
            self.handler(data)


class DrainedSubscriptions:
    """``Node`` mixin: executors leave out the subscriptions with a :class:`Drained` callback."""

    @property
    def subscriptions(self):
        """The subscriptions an executor dispatches: not the drained ones."""
        for sub in Node.subscriptions.fget(self):
            if not isinstance(sub.callback, Drained):
                yield sub


def take_all(subscription, limit=100_000):
    """
    Take every message a drained (raw) subscription holds, oldest first.

    Returns
    -------
    list of bytes

    """
    out = []
    try:
        handle = subscription.handle
        with handle:
            take = handle.take_message
            cls = subscription.msg_type
            while len(out) < limit:
                msg = take(cls, True)
                if msg is None:
                    break
                out.append(msg[0])
    except InvalidHandle:  # destroyed meanwhile
        pass
    return out


def take_latest(subscription):
    """Take every message a drained (raw) subscription holds; return the newest, or None."""
    messages = take_all(subscription)
    return messages[-1] if messages else None
