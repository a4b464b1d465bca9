"""What a replay published and how well it kept the schedule: :class:`ReplayResult`."""

import numpy as np

from flexarm_ros.replay.topics import CLOCK_TOPIC

__all__ = ['ReplayResult', 'format_result', 'lateness_summary']


def lateness_summary(lateness):
    """
    Percentiles of the publication lateness.

    Parameters
    ----------
    lateness : sequence of float
        Wall time of each publication minus its scheduled time [s].

    Returns
    -------
    dict or None
        ``{'p50', 'p99', 'max'}`` [s], None for no samples (``rate=0``).

    """
    values = np.asarray(lateness, dtype=float)
    if values.size == 0:
        return None
    p50, p99 = np.percentile(values, [50.0, 99.0])
    return {'p50': float(p50), 'p99': float(p99), 'max': float(values.max())}


class ReplayResult:
    """
    What a replay published and how well it kept the schedule.

    Attributes
    ----------
    counts : dict
        Published topic name -> bag messages published on it.
    clock_messages : int
        Synthesized ``/clock`` messages.
    wall_time : float
        Wall seconds from the first scheduled publication to the end.
    bag_time : float
        Bag (log-time) seconds replayed, summed over the loops.
    loops : int
        Passes through the bag that reached its end.
    rate : float
        The requested rate (0 = as fast as possible).
    lateness : numpy.ndarray
        Per published bag message, wall time of publication minus scheduled
        time [s] (empty at rate 0).
    interrupted : bool
        Whether the replay was stopped before its end.

    """

    def __init__(self, counts, clock_messages, wall_time, bag_time, loops, rate, lateness,
                 interrupted):
        self.counts = dict(counts)
        self.clock_messages = int(clock_messages)
        self.wall_time = float(wall_time)
        self.bag_time = float(bag_time)
        self.loops = int(loops)
        self.rate = float(rate)
        self.lateness = np.asarray(lateness, dtype=float)
        self.interrupted = bool(interrupted)

    @property
    def total(self):
        """Bag messages published (without the synthesized clock)."""
        return sum(self.counts.values())

    @property
    def messages_per_second(self):
        """Bag messages published per wall second (0 when no time passed)."""
        return self.total / self.wall_time if self.wall_time > 0 else 0.0

    @property
    def speed(self):
        """Bag seconds per wall second: the achieved rate."""
        return self.bag_time / self.wall_time if self.wall_time > 0 else 0.0

    def as_dict(self):
        """Return the result as plain values (JSON-ready; lateness as percentiles)."""
        return {
            'counts': dict(self.counts), 'total': self.total,
            'clock_messages': self.clock_messages, 'wall_time': self.wall_time,
            'bag_time': self.bag_time, 'loops': self.loops, 'rate': self.rate,
            'messages_per_second': self.messages_per_second, 'speed': self.speed,
            'lateness': lateness_summary(self.lateness), 'interrupted': self.interrupted,
        }


def format_result(result, path=None):
    """
    Format the summary of a replay: messages per topic, wall time, rate, lateness.

    Parameters
    ----------
    result : ReplayResult
        The replay.
    path : str, optional
        The bag, for the first line.

    Returns
    -------
    str
        Several lines, without a trailing newline.

    """
    head = f'replayed {path}' if path else 'replayed'
    if result.interrupted:
        head += ' (interrupted)'
    lines = [head + ':']
    width = max([len(t) for t in result.counts] + [len(CLOCK_TOPIC) + 14, 5])
    for topic in sorted(result.counts):
        lines.append(f'  {topic:<{width}} {result.counts[topic]:>9d}')
    if result.clock_messages:
        lines.append(f"  {CLOCK_TOPIC + ' (synthesized)':<{width}} "
                     f'{result.clock_messages:>9d}')
    lines.append(f"  {'total':<{width}} {result.total:>9d} messages"
                 + (f' + {result.clock_messages} clock' if result.clock_messages else ''))
    rate = 'as fast as possible' if result.rate == 0 else f'requested {result.rate:g}x'
    loops = f', {result.loops} passes' if result.loops != 1 else ''
    lines.append(f'wall time {result.wall_time:.3f} s for {result.bag_time:.3f} s of bag time'
                 f'{loops}: {result.speed:.3g} x ({rate}), '
                 f'{result.messages_per_second:.0f} messages/s')
    late = lateness_summary(result.lateness)
    if late is None:
        lines.append('lateness vs schedule: n/a (rate 0)')
    else:
        lines.append(f"lateness vs schedule [ms]: p50 {late['p50'] * 1e3:.3f}  "
                     f"p99 {late['p99'] * 1e3:.3f}  max {late['max'] * 1e3:.3f}")
    return '\n'.join(lines)
