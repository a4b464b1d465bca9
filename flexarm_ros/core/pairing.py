"""
Pairing of stamped input streams, and telling a restarted stream from a stray message.

:class:`StampBuffer` files the samples of several streams by stamp (integer
nanoseconds) and says which stamps are complete; the observer node pairs
``encoders``, ``tip_deflection/stamped``, ``torque_command`` and
``reference`` with it, the monitor node ``encoders`` with
``estimated_encoders``.

:class:`StreamGuard` decides whether a sample belongs to the stream that is
running. A sample within ``jump`` of the newest accepted stamp is accepted.
One further away (time went back: a restarted plant or a looping replay;
or far ahead) is held as a candidate, and the stream is taken to have
restarted only when ``confirm`` such samples in a row follow the candidate's
own time base with nothing from the running stream in between. A lone
message with a wild stamp, from any process on the domain, is so counted and
dropped instead of resetting estimation.
"""

__all__ = ['ACCEPT', 'HOLD', 'RESTART', 'StampBuffer', 'StreamGuard']

#: Verdicts of :meth:`StreamGuard.check`.
ACCEPT, HOLD, RESTART = 'accept', 'hold', 'restart'


class StampBuffer:
    """
    Samples of several named streams filed by stamp.

    Parameters
    ----------
    streams : sequence of str
        Stream names.
    max_pending : int
        Samples kept per stream; beyond it the oldest is dropped.

    """

    def __init__(self, streams, max_pending=1000):
        self.streams = tuple(streams)
        self.max_pending = int(max_pending)
        self._buffers = {name: {} for name in self.streams}

    def put(self, stream, ns, value):
        """File ``value`` of ``stream`` at stamp ``ns`` (a repeated stamp replaces it)."""
        buf = self._buffers[stream]
        buf[ns] = value
        if len(buf) > self.max_pending:
            del buf[min(buf)]

    def get(self, stream, ns, default=None):
        """Return the value of ``stream`` at ``ns``, or ``default``."""
        return self._buffers[stream].get(ns, default)

    def has(self, stream, ns):
        """Whether ``stream`` has a sample at ``ns``."""
        return ns in self._buffers[stream]

    def pop(self, stream, ns, default=None):
        """Remove and return the value of ``stream`` at ``ns``."""
        return self._buffers[stream].pop(ns, default)

    def complete(self, streams):
        """Stamps at which every one of ``streams`` has a sample, in order."""
        first, *rest = (self._buffers[name] for name in streams)
        return sorted(ns for ns in first if all(ns in buf for buf in rest))

    def newest_complete(self, streams):
        """Return the latest stamp complete in ``streams``, or None."""
        stamps = self.complete(streams)
        return stamps[-1] if stamps else None

    def drop_before(self, ns, streams=None):
        """Forget the samples stamped before ``ns`` (of ``streams``, default all)."""
        for name in self.streams if streams is None else streams:
            buf = self._buffers[name]
            if buf and min(buf) < ns:
                for key in [s for s in buf if s < ns]:
                    del buf[key]

    def clear(self, streams=None):
        """Forget every sample (of ``streams``, default all)."""
        for name in self.streams if streams is None else streams:
            self._buffers[name].clear()

    def __len__(self):
        return sum(len(buf) for buf in self._buffers.values())


class StreamGuard:
    """
    Accept the samples of the running stream; confirm a restart before taking it.

    Parameters
    ----------
    jump : int
        Largest distance [ns] from the newest accepted stamp that is still the
        running stream (default 1 s).
    confirm : int
        Samples of a candidate stream in a row that make it the running one.

    Attributes
    ----------
    newest : int or None
        Newest accepted stamp [ns].
    held : int
        Samples held as candidates so far (dropped unless confirmed).
    unconfirmed : int
        Candidates given up because the running stream went on.
    restarts : int
        Confirmed restarts.

    """

    def __init__(self, jump=1_000_000_000, confirm=20):
        if int(confirm) < 1:
            raise ValueError(f'confirm: must be >= 1, got {confirm!r}')
        self.jump = int(jump)
        self.confirm = int(confirm)
        self.held = 0
        self.unconfirmed = 0
        self.restarts = 0
        self.reset()

    def reset(self):
        """Forget the running stream: the next sample starts one."""
        self.newest = None
        self._candidate = None

    def check(self, ns):
        """
        Classify a sample.

        Parameters
        ----------
        ns : int
            Its stamp [ns].

        Returns
        -------
        str
            :data:`ACCEPT` (the running stream; the caller still decides
            whether the stamp is stale), :data:`HOLD` (a candidate, not to be
            used) or :data:`RESTART` (a confirmed new stream, back or ahead of
            the old one: the caller takes this sample as the first of it).

        """
        if self.newest is None:
            self.newest = ns
            return ACCEPT
        if abs(ns - self.newest) <= self.jump:
            if self._candidate is not None:
                self.unconfirmed += 1
                self._candidate = None
            if ns > self.newest:
                self.newest = ns
            return ACCEPT
        cand = self._candidate
        if cand is not None and abs(ns - cand[0]) <= self.jump:
            count = cand[1] + 1
        else:
            if cand is not None:
                self.unconfirmed += 1
            count = 1
        if count >= self.confirm:
            self.restarts += 1
            self._candidate = None
            self.newest = ns
            return RESTART
        self.held += 1
        self._candidate = (ns if cand is None or count == 1 else max(ns, cand[0]), count)
        return HOLD
