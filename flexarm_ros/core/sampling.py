"""
Thinning a stream of samples to a rate of sim time: the first sample of each period.

The markers (the node, ``flexarm-sim --record``) and the viewer copies of the
loop's topics (``viz/*``, :data:`~flexarm_ros.contract.topics.VIZ_TOPICS`)
keep, of a stream stamped on the grid of ``dt``, the first sample of each
period of ``1 / rate`` seconds of sim time: the sample stamped ``ns`` is in
the period ``floor(ns rate / 1e9)`` (:func:`sample_due`). Every stream
thinned at the same rate keeps the same stamps.
"""

__all__ = ['PeriodSampler', 'sample_due']


def sample_due(ns, last_bucket, rate):
    """
    Whether a sample stamped ``ns`` starts a new period of ``rate`` per second of sim time.

    Parameters
    ----------
    ns : int
        Stamp of the sample [ns].
    last_bucket : int or None
        The period of the last sample kept (None: none yet).
    rate : float
        Samples kept per second of sim time (> 0).

    Returns
    -------
    tuple
        ``(due, bucket)``: whether to keep it, and its period
        ``floor(ns rate / 1e9)``.

    """
    bucket = int(ns) * float(rate) // 1e9
    bucket = int(bucket)
    return last_bucket is None or bucket > last_bucket, bucket


class PeriodSampler:
    """
    The first sample of each period of ``1 / rate`` of sim time, of one stream.

    Time that goes back (a restarted or looping stream) starts the periods
    again: its first sample is kept.
    """

    def __init__(self):
        self.bucket = None

    def due(self, ns, rate):
        """
        Return whether the sample stamped ``ns`` is kept (and file it when it is).

        Parameters
        ----------
        ns : int
            Stamp of the sample [ns].
        rate : float
            Samples kept per second of sim time; 0 (or less) keeps none.

        Returns
        -------
        bool
            True for the first sample of a period (later than the last one kept,
            or earlier: time went back).

        """
        if rate <= 0:
            return False
        due, bucket = sample_due(ns, self.bucket, rate)
        if due or bucket < self.bucket:
            self.bucket = bucket
            return True
        return False
