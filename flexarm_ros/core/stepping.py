"""
The plant's stepping logic: which torque command acts over each step.

:class:`CommandGate` holds the torque commands the plant has received, filed
by stamp, and answers, for the step from sample ``k`` (stamp ``t_k``), which
command acts over ``[t_k, t_{k+1})``: the one stamped ``t_k`` when it came
in time (*on time*), else the command held from the previous step (*missed*),
or zero torque once the held command is older than the command timeout. A
command stamped before the current sample is *stale* (it came too late); one
stamped more than ``max_ahead`` samples after it is *future* and refused, so
that a stray message with a wild stamp cannot latch a torque. Both are
counted, never applied.

:class:`LatencyMeter` measures the sensor-to-command latency the plant sees:
the receive time of the command stamped ``t_{k+1}`` (the first computed from
``y_k``) minus the send time of ``y_k``. A latency over ``dt`` is a command
that missed its step in realtime.

:func:`carry_stuck_torques` keeps the torque a ``stuck`` fault recorded when
the plant's event list is replaced by one that still holds that fault.

The plant node and the offline loop take the same decisions: in lockstep the
node steps only once :meth:`CommandGate.ready` holds (or after its step
timeout, with :meth:`CommandGate.take` on a missing command).
"""

import math

import numpy as np

__all__ = ['CommandGate', 'LatencyMeter', 'carry_stuck_torques']

#: Counters of :class:`CommandGate`, in the order of the plant's diagnostics.
COUNTERS = ('commands_on_time', 'commands_missed', 'stale_commands', 'future_commands',
            'command_timeouts')


class CommandGate:
    """
    Torque commands filed by stamp, and the command of each step.

    Parameters
    ----------
    dt : float
        Step [s]; stamps are integer nanoseconds ``round(k dt 1e9)``.
    max_ahead : int
        Commands stamped more than this many samples after the current one
        are refused (counted ``future_commands``).
    command_timeout : float
        Zero torque once the held command's stamp is more than this many
        seconds before the current sample; 0 holds it forever.

    Attributes
    ----------
    held : numpy.ndarray, shape (2,)
        The command acting now (zero-order hold).
    held_ns : int or None
        Stamp of :attr:`held` (None before the first command).
    timed_out : bool
        Whether the motors are at zero torque for lack of commands.
    counts : dict
        :data:`COUNTERS` -> int.

    """

    def __init__(self, dt, max_ahead=100, command_timeout=0.0):
        if not dt > 0.0:
            raise ValueError(f'dt: must be > 0, got {dt!r}')
        if int(max_ahead) < 1:
            raise ValueError(f'max_ahead: must be >= 1 sample, got {max_ahead!r}')
        self.dt = float(dt)
        self.max_ahead = int(max_ahead)
        self.command_timeout = float(command_timeout)
        self.held = np.zeros(2)
        self.held_ns = None
        self.timed_out = False
        self.counts = dict.fromkeys(COUNTERS, 0)
        self._pending = {}
        self._current = 0
        self._start = None

    def _stamp(self, k):
        return int(round(k * self.dt * 1e9))

    @property
    def current(self):
        """Stamp [ns] of the sample whose command is awaited."""
        return self._current

    def advance_to(self, k):
        """Await the command of sample ``k`` next; drop what is older."""
        self._current = self._stamp(k)
        if self._start is None:
            self._start = self._current
        for ns in [s for s in self._pending if s < self._current]:
            del self._pending[ns]

    def offer(self, ns, u):
        """
        File a valid command stamped ``ns`` [ns].

        Returns
        -------
        str
            ``'accepted'``, ``'stale'`` (older than the awaited sample) or
            ``'future'`` (more than ``max_ahead`` samples ahead); only an
            accepted command can act.

        """
        current = self._current
        if ns < current:
            self.counts['stale_commands'] += 1
            return 'stale'
        if ns > current + self._stamp(self.max_ahead):
            self.counts['future_commands'] += 1
            return 'future'
        if len(self._pending) >= 4 * self.max_ahead:
            del self._pending[max(self._pending)]
        self._pending[ns] = np.array(u, dtype=float)
        return 'accepted'

    def ready(self):
        """Whether the command of the awaited sample has come in."""
        return self._current in self._pending

    def take(self):
        """
        Return the command acting over the step from the awaited sample.

        Returns
        -------
        tuple
            ``(u, on_time)``: the command (2,) and whether it is the one
            stamped for this sample. A missing one is replaced by the held
            command, or by zero torque once that is older than
            ``command_timeout``.

        """
        current = self._current
        u = self._pending.pop(current, None)
        if u is not None:
            self.counts['commands_on_time'] += 1
            self.held = u
            self.held_ns = current
            self.timed_out = False
            return u, True
        self.counts['commands_missed'] += 1
        limit = self.command_timeout
        since = self.held_ns if self.held_ns is not None else self._start
        if limit > 0.0 and since is not None and current - since > limit * 1e9:
            if not self.timed_out:
                self.counts['command_timeouts'] += 1
            self.timed_out = True
            return np.zeros(2), False
        return self.held, False


class LatencyMeter:
    """
    Sensor-to-command latency per sample, in a histogram (constant cost per sample).

    :meth:`sent` notes the wall time at which the sensors of sample ``k``
    went out; :meth:`answered` takes the first command stamped ``t_{k+1}``
    and files its receive time minus that. Later copies of the same answer,
    and answers to samples no longer remembered (more than ``window``
    samples back), are not counted.

    Parameters
    ----------
    dt : float
        Step [s]; stamps are integer nanoseconds ``round(k dt 1e9)``.
    bin_s : float
        Histogram resolution [s]: percentiles are upper bin edges.
    max_s : float
        Latencies from this long on fall in one overflow bin (the largest
        one seen is kept apart).
    window : int
        Samples whose send time is remembered.

    Attributes
    ----------
    samples : int
        Latencies filed.
    late : int
        Of those, longer than ``dt``.
    max_latency : float
        Largest latency filed [s] (0 before any).

    """

    def __init__(self, dt, bin_s=1e-5, max_s=0.1, window=4096):
        if not dt > 0.0:
            raise ValueError(f'dt: must be > 0, got {dt!r}')
        if not (bin_s > 0.0 and max_s > bin_s):
            raise ValueError(f'bin_s, max_s: need 0 < bin_s < max_s, got {bin_s!r}, {max_s!r}')
        self.dt = float(dt)
        self.bin_s = float(bin_s)
        self._nbins = int(math.ceil(max_s / bin_s))
        self._counts = np.zeros(self._nbins + 1, dtype=np.int64)
        self._window = max(1, int(window))
        self._sent = {}
        self.samples = 0
        self.late = 0
        self.max_latency = 0.0

    def sent(self, k, wall):
        """Note that the sensors of sample ``k`` went out at ``wall`` [s]."""
        sent = self._sent
        sent[k] = wall
        if len(sent) > self._window:
            del sent[next(iter(sent))]

    def answered(self, ns, wall):
        """
        File the command stamped ``ns`` [ns], received at ``wall`` [s].

        Returns the latency [s] it filed, or None (not the first answer to a
        remembered sample).
        """
        k = int(round(ns * 1e-9 / self.dt)) - 1
        start = self._sent.pop(k, None)
        if start is None:
            return None
        latency = max(0.0, wall - start)
        i = int(latency / self.bin_s)
        self._counts[i if i < self._nbins else self._nbins] += 1
        self.samples += 1
        if latency > self.dt:
            self.late += 1
        if latency > self.max_latency:
            self.max_latency = latency
        return latency

    def percentile(self, q, cumulative=None):
        """
        Return the ``q``-th percentile of the latencies filed [s] (NaN before any).

        The upper edge of the bin holding it; in the overflow bin, the
        largest latency seen. ``cumulative`` may pass the running sums of
        the bins, computed once for several percentiles.
        """
        if not 0.0 <= q <= 100.0:
            raise ValueError(f'q: expected 0..100, got {q!r}')
        if self.samples == 0:
            return float('nan')
        cum = cumulative if cumulative is not None else np.cumsum(self._counts)
        i = int(np.searchsorted(cum, max(1, int(math.ceil(q / 100.0 * self.samples)))))
        if i >= self._nbins:
            return self.max_latency
        return min((i + 1) * self.bin_s, self.max_latency)

    def summary(self):
        """Return the figures for the plant's diagnostics (``latency_*``, ms)."""
        cum = np.cumsum(self._counts) if self.samples else None
        return {'latency_samples': self.samples, 'latency_late': self.late,
                'latency_p50_ms': 1e3 * self.percentile(50, cum),
                'latency_p99_ms': 1e3 * self.percentile(99, cum),
                'latency_max_ms': 1e3 * self.max_latency}


def carry_stuck_torques(old_rows, new_rows):
    """
    Keep the torques recorded by ``stuck`` faults across a change of the fault table.

    A fault of ``new_rows`` that is the same fault as one of ``old_rows``
    (same start, motor, mode and value; its end may differ) and whose old
    row has recorded its torque (column 5 not NaN) takes that torque, in place.

    Parameters
    ----------
    old_rows, new_rows : numpy.ndarray, shape (n, 6)
        Fault tables (:func:`~flexarm_ros.core.perturbations.fault_table`).

    Returns
    -------
    numpy.ndarray
        ``new_rows``.

    """
    for row in new_rows:
        for prev in old_rows:
            if np.array_equal(prev[[0, 2, 3, 4]], row[[0, 2, 3, 4]]) and not np.isnan(prev[5]):
                row[5] = prev[5]
    return new_rows
