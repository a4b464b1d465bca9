"""Reading a bag ahead of the publishing loop, in a thread (:class:`Prefetcher`)."""

import queue
import threading

__all__ = ['Prefetcher']

#: Messages per batch handed from the reading thread to the publishing loop.
_BATCH = 256
#: Batches the reading thread may be ahead of the publishing loop.
_QUEUE_BATCHES = 64


class Prefetcher:
    """
    Read the passes through a bag in a thread, handing batches to the consumer.

    Parsing an MCAP chunk takes the ``mcap`` library tens to hundreds of
    milliseconds; read in the publishing loop it would stall the schedule at
    every chunk (and at the start of every loop). The thread reads ahead by
    at most ``_QUEUE_BATCHES`` batches. Exceptions of the reading (a corrupt
    chunk) are re-raised in the consumer, in order.

    Parameters
    ----------
    open_pass : callable
        Returns a new iterator of the messages of one pass.
    loop : bool
        Read passes until closed, else one.

    """

    #: Item that ends a pass.
    PASS_END = object()

    def __init__(self, open_pass, loop):
        self._open_pass = open_pass
        self._loop = loop
        self._queue = queue.Queue(_QUEUE_BATCHES)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name='flexarm-replay-read',
                                        daemon=True)
        self._thread.start()

    def _put(self, item):
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _read(self):
        try:
            while True:
                batch = []
                iterator = self._open_pass()
                try:
                    for msg in iterator:
                        batch.append(msg)
                        if len(batch) >= _BATCH:
                            if not self._put(batch):
                                return
                            batch = []
                finally:
                    close = getattr(iterator, 'close', None)
                    if close is not None:
                        close()
                if (batch and not self._put(batch)) or not self._put(self.PASS_END):
                    return
                if not self._loop:
                    return
        except BaseException as exc:  # noqa: B902 - handed to the consumer
            self._put(exc)

    def items(self):
        """Yield batches (lists of messages) and :attr:`PASS_END`; re-raise a reading error."""
        while True:
            item = self._queue.get()
            if isinstance(item, BaseException):
                raise item
            yield item
            if item is self.PASS_END and not self._loop:
                return

    def close(self):
        """Stop the reading thread and wait for it."""
        self._stop.set()
        self._thread.join(timeout=5.0)
