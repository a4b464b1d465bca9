"""
``recorder``: records the topics of its namespace into a rosbag2-compatible MCAP file.

By default every topic under the node's namespace is recorded, plus
``/clock`` and ``/diagnostics``; the graph is searched again every
``discovery_period`` wall seconds, so that publishers that come up later are
recorded too. ``topics`` restricts the recording to a list (relative names
are resolved in the namespace). A topic is subscribed once it has a
publisher, raw (nothing is deserialized), with the reliability and
durability its publishers offer (reliable only if every publisher is,
transient local only if every publisher is: ``sim/events`` keeps its history
for a recorder that joins late) and a deep keep-last history (``depth``), so
that a busy recorder catches up instead of losing messages. The channel's
``offered_qos_profiles`` are the QoS of every publisher seen when the topic
was added.

Data path: batches, not callbacks. The executor does not dispatch the data
subscriptions: at 13 topics of a 1 kHz graph, a listener event, a wake of the
executor thread and a Python callback per message cost several times the raw
take itself. A drain thread (``recorder-drain``) wakes every
``drain_period`` wall seconds and takes every available message of every
data subscription (``take_message`` raw, under the subscription's handle:
the bytes and the message info with the middleware's ``received_timestamp``),
merges the batch by ``received_timestamp`` (a stable sort of the per-topic
runs: the file stays in receive order), stamps each message and hands the
batch to the writer thread (``recorder-writer``), which writes it through
:class:`~flexarm_ros.bag.BagWriter`; neither blocks the executor, and a slow
write (a chunk compressed and flushed) does not delay the takes. Messages
received after the batch began are kept for the next one, so that two
batches do not interleave. The history ``depth`` must cover what arrives in
one ``drain_period`` plus the drain thread's hiccups: the default 1000 is
one second of a 1 kHz topic, against a 10 ms period. The node's services,
parameter services and timers (discovery, status) run on the executor as
before.

How the data subscriptions are kept from the executor: they are created with
``create_subscription`` on this node (so that the graph shows them as the
``recorder``'s, which ``flexarm-run`` checks before the plant steps, and the
node destroys them with itself), and :attr:`RecorderNode.subscriptions`, the
property every rclpy executor enumerates a node's subscriptions through
(SingleThreaded and MultiThreaded ``_wait_for_ready_callbacks``, the
EventsExecutor's entity update), leaves them out, recognized by their
callback (a :class:`_Drained`), which exists at construction, so that no
executor can see a subscription before it is marked. A hidden second node
(``_recorder_data``, never added to an executor) would work as well, but the
subscriptions would be that node's in the graph; a callback group refusing
to execute does not stop the EventsExecutor (it ignores callback groups); a
subscription built from ``rclpy``'s private ``_rclpy`` bindings is private
API. Should an executor dispatch one anyway, its callback hands the message
to the next batch (stamped with its take time), so that nothing is lost. The
same property also hides the ``/clock`` subscription of rclpy's
``TimeSource`` (1000 deserialized messages a second at 1 kHz): the drain
sets the node clock from the recorded ``/clock`` instead (once a batch,
``ROSClock.set_ros_time_override``).

Times: ``log_time`` is the reception time on the recorder's clock. Without
sim time, the message's ``received_timestamp`` (the system time at which the
middleware received it; the take time where the middleware gives none).
With sim time: for a ``/clock`` message its own time; for any other, the time
of the latest ``/clock`` received before it (in the receive order of the
merged batches, across batches): what the node clock read when the message
arrived. Before the first ``/clock``, the message's stamp if it has one,
else 0. ``publish_time`` is the message's stamp when its first field is a
``std_msgs/Header`` or a ``builtin_interfaces/Time`` (read from the CDR
bytes) and non-zero, else ``log_time``. When ``/clock`` is not recorded
(``topics``), a subscription of its own (not recorded) is drained with the
others for the sim time.

More than ``queue_size`` messages waiting for the writer thread are dropped
and counted; the counts (received, written, dropped, queued) go on
``/diagnostics`` once a wall second, WARN while the queue grows or after a
drop, ERROR once a write failed. The status also counts the topics whose
subscription has not matched every publisher of the graph yet
(``unmatched``), and is published at once when that count or the number of
topics changes: a sample published before its writer matched the reader is
not delivered, so ``flexarm-run`` starts the plant once it reads 0. A
message the middleware's history overwrites before the drain takes it
(``depth`` too small for a stall) is lost unseen, as it is for any
subscriber.

``use_sim_time`` defaults to False here (a recorder started on its own may
see no ``/clock``, and would stamp everything 0); ``flexarm-run`` sets it true.
The file gets a ``flexarm`` metadata record (``source: recorder``,
``namespace``, and ``scenario``: the YAML of the ``scenario`` parameter when
given). A path that cannot be written (no directory, no permission, an
existing file without ``overwrite``, a full disk) ends the node at start with
a fatal log line and exit status 1. SIGINT and SIGTERM end the recording: a
last batch takes what the subscriptions hold, the writer writes it, the
subscriptions go, the file is closed with its summary, and the exit status is
0.
"""

import bisect
import collections
import datetime
import operator
import os
import queue
import signal
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock_type import ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.logging import get_logger
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rclpy.time_source import TimeSource
from rosgraph_msgs.msg import Clock
import yaml

from flexarm_ros.bag import BagError, BagWriter, message_class
from flexarm_ros.contract.codec import decode_stamp, MessageError
from flexarm_ros.nodes.common import FlexarmNode, node_specs, run, steady_clock, Topics
from flexarm_ros.nodes.drain import Drained, DrainedSubscriptions

__all__ = ['RecorderNode', 'default_path', 'main']

#: Topics outside the namespace recorded by default.
GLOBAL_TOPICS = (Topics.CLOCK, Topics.DIAGNOSTICS)
#: Global topics never recorded by default (even in the root namespace).
EXCLUDED_TOPICS = ('/rosout', '/parameter_events')
#: First field types whose stamp is the message's publish time.
_STAMP_FIELDS = ('std_msgs/Header', 'builtin_interfaces/Time')
_STATUS_PERIOD = 1.0
_WARN_THROTTLE = 5.0
#: Wall time the writer thread gets to drain the queue at the stop [s].
_DRAIN_TIMEOUT = 120.0
_RECEIVED = operator.itemgetter(0)


def default_path(directory=None, now=None):
    """
    Return the default file name ``flexarm_YYYYmmdd_HHMMSS.mcap`` (in ``directory``).

    Parameters
    ----------
    directory : str, optional
        Where the file goes; default the working directory.
    now : datetime.datetime, optional
        The time in the name; default the local time.

    Returns
    -------
    str

    """
    now = now or datetime.datetime.now()
    name = f'flexarm_{now:%Y%m%d_%H%M%S}.mcap'
    return os.path.join(directory, name) if directory else os.path.abspath(name)


def _qos_needed(infos):
    """Reliability and durability a subscription needs to match every publisher."""
    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    transient = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                    for i in infos)
    return (ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


class _Topic:
    """A drained topic: its type, subscription, QoS and whether it is written."""

    def __init__(self, name, type_name, stamped, recorded=True):
        self.name = name
        self.type_name = type_name
        self.stamped = stamped
        self.recorded = recorded
        self.is_clock = name == Topics.CLOCK
        self.subscription = None
        self.msg_class = None
        self.qos = None
        self.received = 0


class _Drained(Drained):
    """
    The callback of a drained subscription (:class:`~flexarm_ros.nodes.drain.Drained`).

    Called only if an executor dispatched the subscription after all: the
    message joins the next batch, stamped with the time of the call.
    """

    __slots__ = ('rec', 'node')

    def __init__(self, rec, node):
        super().__init__()
        self.rec = rec
        self.node = node

    def __call__(self, data):
        self.node.dispatched += 1
        self.node._stray.append((time.time_ns(), data, self.rec))


class RecorderNode(DrainedSubscriptions, FlexarmNode):
    """
    Records topics into an MCAP file: batches drained from the subscriptions, a writer thread.

    Parameters
    ----------
    standalone : bool
        The node of its own process (``main()``): once stopping, later SIGINT
        and SIGTERM are ignored, so that the drain and the close finish.
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    Attributes
    ----------
    path : str
        The file written.
    writer : flexarm_ros.bag.BagWriter
    topics : dict
        ``{topic: type name}`` of the recorded topics.
    received, written, dropped : int
        Messages taken from the subscriptions, written to the file, and lost
        (queue full, or after a write failure).
    batches : int
        Batches taken by the drain thread.
    dispatched : int
        Messages an executor dispatched to a drained subscription after all
        (0 with rclpy's executors; they are recorded all the same).

    """

    def __init__(self, standalone=False, **kwargs):
        self._drained = []
        self._stray = collections.deque()
        self._take_lock = threading.Lock()
        super().__init__('recorder', 'recorder', **kwargs)
        self.standalone = standalone
        overrides = getattr(self, '_parameter_overrides', {})
        if 'use_sim_time' not in overrides:
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, False)])
        values = self.declare_specs(node_specs('recorder'))
        self.requested = self._resolve_topics(values['topics'])
        scenario = values['scenario']
        if scenario.strip():
            try:
                yaml.safe_load(scenario)
            except yaml.YAMLError as exc:
                detail = ' '.join(str(exc).split())
                raise ValueError(f'scenario: not valid YAML: {detail}') from None
        self.namespace = self.get_namespace()
        self.depth = values['depth']
        self.queue_size = values['queue_size']
        self.path = self._resolve_path(values['path'])
        #: ``{topic: record}``; the discovery timer adds to it while the orchestrator's
        #: thread (an in-process run) reads it: other readers iterate :meth:`_snapshot`.
        self._records = {}
        self._records_lock = threading.Lock()
        self._skipped = set()
        self.received = 0
        self.written = 0
        self.dropped = 0
        self.batches = 0
        self.dispatched = 0
        self._failed_drops = 0
        self.failure = None
        self._last_dropped = 0
        self._queue = queue.SimpleQueue()
        self._carry = []
        self._stopped = False
        self._stop_event = threading.Event()
        self._thread = None
        self._drain_thread = None
        self._sim_ns = 0
        self._clock_set_ns = 0
        self._use_sim = False
        self._clock_tracker = None
        try:
            self.writer = BagWriter(self.path, compression=values['compression'],
                                    chunk_size=values['chunk_size'],
                                    overwrite=values['overwrite'])
        except BagError as exc:
            raise ValueError(f'cannot record: {exc}') from None
        metadata = {'source': 'recorder', 'namespace': self.namespace}
        if scenario.strip():
            metadata['scenario'] = scenario
        self.writer.add_metadata('flexarm', metadata)
        self._thread = threading.Thread(target=self._write_loop, name='recorder-writer',
                                        daemon=True)
        self._thread.start()
        self._wall = steady_clock()
        #: ``(topics, unmatched)`` last reported by :meth:`discovery_callback`.
        self._matched_state = None
        self.discovery_timer = self.create_timer(values['discovery_period'],
                                                 self.discovery_callback, clock=self._wall)
        self.status_timer = self.create_timer(_STATUS_PERIOD, self.status_callback,
                                              clock=self._wall)
        self.enable_parameter_validation()
        self._update_time_mode()
        what = ', '.join(self.requested) if self.requested else \
            f'all topics of {self.namespace}, ' + ', '.join(GLOBAL_TOPICS)
        self.get_logger().info(f'recording {what} to {self.path} '
                               f"({values['compression']}, chunks of {values['chunk_size']} "
                               f"bytes, drained every {values['drain_period']:g} s)")
        self.discover()
        self._drain_thread = threading.Thread(target=self._drain_loop, name='recorder-drain',
                                              daemon=True)
        self._drain_thread.start()

    # ------------------------------------------------------------------ executor

    @property
    def subscriptions(self):
        """
        The subscriptions an executor dispatches: not the drained ones.

        Every rclpy executor enumerates a node's subscriptions through this
        property; the drained ones (:class:`~flexarm_ros.nodes.drain.DrainedSubscriptions`)
        and the ``/clock`` subscription of rclpy's ``TimeSource`` (the drain
        sets the node clock) are left out. All of them are still the node's:
        ``destroy_subscription`` and ``destroy_node`` destroy them.
        """
        for sub in DrainedSubscriptions.subscriptions.fget(self):
            callback = getattr(sub.callback, '__wrapped__', sub.callback)  # FlexarmNode's wrap
            if not isinstance(getattr(callback, '__self__', None), TimeSource):
                yield sub

    # ------------------------------------------------------------------ parameters

    def _resolve_topics(self, names):
        """Return the resolved names of the ``topics`` parameter (empty: unset, every topic)."""
        out = []
        for name in names:  # strings: the schema's check
            if not name.strip():
                raise ValueError(f'topics: expected topic names, got {name!r}')
            try:
                resolved = self.resolve_topic_name(name.strip())
            except Exception:  # noqa: B902 - rclpy raises several kinds for a bad name
                raise ValueError(f'topics: {name!r} is not a valid topic name') from None
            if resolved not in out:
                out.append(resolved)
        return out

    def _resolve_path(self, path):
        if not path:
            return default_path()
        path = os.path.abspath(os.path.expanduser(path))
        if os.path.isdir(path):
            return default_path(path)
        return path

    def apply_parameters(self, changed):
        """Take a new ``discovery_period`` into use (``drain_period``: at the next batch)."""
        if 'discovery_period' in changed:
            self.destroy_timer(self.discovery_timer)
            self.discovery_timer = self.create_timer(
                self.param_values['discovery_period'], self.discovery_callback,
                clock=self._wall)

    # ------------------------------------------------------------------ discovery

    def wanted(self, topic):
        """Whether ``topic`` (fully qualified) is to be recorded."""
        if self.requested:
            return topic in self.requested
        if topic in GLOBAL_TOPICS:
            return True
        if topic in EXCLUDED_TOPICS:
            return False
        prefix = self.namespace.rstrip('/') + '/'
        return topic.startswith(prefix)

    @property
    def topics(self):
        """``{topic: type name}`` of the subscribed topics."""
        return {name: rec.type_name for name, rec in self._snapshot()}

    def _snapshot(self):
        with self._records_lock:
            return tuple(self._records.items())

    def discovery_callback(self):
        """Search the graph for new topics (timer); report the matching as soon as it changes."""
        if not self._stopped:
            self._update_time_mode()
            self.discover()
            state = (len(self._records), len(self.unmatched_topics()))
            if state != self._matched_state:
                self._matched_state = state
                self.status_callback()

    def discover(self):
        """
        Subscribe to the wanted topics that have publishers; adapt the QoS to new publishers.

        Returns
        -------
        list of str
            The topics subscribed by this call.

        """
        added = []
        for name, _ in self.get_topic_names_and_types():
            if name in self._skipped or not self.wanted(name):
                continue
            infos = self.get_publishers_info_by_topic(name)
            if not infos:
                continue
            rec = self._records.get(name)
            if rec is None:
                rec = self._add_topic(name, infos)
                if rec is None:
                    continue
                added.append(name)
            needed = _qos_needed(infos)
            if rec.qos != needed and self._weaker(needed, rec.qos):
                self._subscribe(rec, needed)
        if Topics.CLOCK in self._records and self._clock_tracker is not None:
            self._drop_clock_tracker()  # the recorded /clock gives the sim time now
        return added

    @staticmethod
    def _weaker(needed, current):
        """Whether a subscription with ``current`` misses a publisher that ``needed`` matches."""
        if current is None:
            return True
        return ((current[0] == ReliabilityPolicy.RELIABLE
                 and needed[0] == ReliabilityPolicy.BEST_EFFORT)
                or (current[1] == DurabilityPolicy.TRANSIENT_LOCAL
                    and needed[1] == DurabilityPolicy.VOLATILE))

    def _add_topic(self, name, infos):
        types = sorted({i.topic_type for i in infos})
        log = self.get_logger()
        if len(types) != 1:
            log.warning(f'{name}: publishers of several types {types}; not recorded')
            self._skipped.add(name)
            return None
        type_name = types[0]
        try:
            cls = message_class(type_name)
        except BagError as exc:
            log.warning(f'{name}: {exc}; not recorded')
            self._skipped.add(name)
            return None
        fields = cls.get_fields_and_field_types()
        first = next(iter(fields.values()), '')
        type_hash = str(infos[0].topic_type_hash or '')
        if not type_hash.startswith('RIHS'):
            type_hash = ''
        try:
            self.writer.add_topic(name, type_name, [i.qos_profile for i in infos], type_hash)
        except BagError as exc:
            log.warning(f'{name}: {exc}; not recorded')
            self._skipped.add(name)
            return None
        rec = _Topic(name, type_name, first in _STAMP_FIELDS)
        rec.msg_class = cls
        with self._records_lock:
            self._records[name] = rec
        return rec

    def _subscribe(self, rec, qos):
        reliability, durability = qos
        profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.depth,
                             reliability=reliability, durability=durability)
        with self._take_lock:  # the drain thread is between two batches
            old = rec.subscription
            if old is not None:
                self.get_logger().info(f'{rec.name}: a new publisher needs '
                                       f'{reliability.name.lower()}/{durability.name.lower()}; '
                                       f'subscribing again')
                self._take(rec, self._carry)  # what the old one holds goes in the next batch
                rec.subscription = None
                self.destroy_subscription(old)
            else:
                self._drained.append(rec)
            rec.qos = qos
            rec.subscription = self.create_subscription(
                rec.msg_class, rec.name, _Drained(rec, self), profile, raw=True)
        self.get_logger().debug(f'recording {rec.name} ({rec.type_name}, '
                                f'{reliability.name.lower()}, {durability.name.lower()})')

    def received_counts(self):
        """``{topic: messages taken}`` of the recorded topics."""
        return {name: rec.received for name, rec in self._snapshot()}

    def subscription_counts(self):
        """``{topic: matched publishers}`` of the recorder's subscriptions."""
        return {name: rec.subscription.get_publisher_count()
                for name, rec in self._snapshot() if rec.subscription is not None}

    # ------------------------------------------------------------------ sim time

    def _update_time_mode(self):
        """
        Follow ``use_sim_time``: stamp with ``/clock`` or with the system time.

        With sim time, the time comes from the recorded ``/clock``, or, when
        ``/clock`` is not recorded, from a drained subscription of its own
        (not recorded).
        """
        active = self.get_clock().ros_time_is_active
        if active and self._clock_tracker is None and Topics.CLOCK not in self._records:
            rec = _Topic(Topics.CLOCK, 'rosgraph_msgs/msg/Clock', True, recorded=False)
            rec.msg_class = Clock
            profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.depth,
                                 reliability=ReliabilityPolicy.BEST_EFFORT)
            with self._take_lock:
                rec.subscription = self.create_subscription(
                    Clock, Topics.CLOCK, _Drained(rec, self), profile, raw=True)
                self._drained.append(rec)
            self._clock_tracker = rec
        self._use_sim = active

    def _drop_clock_tracker(self):
        rec = self._clock_tracker
        with self._take_lock:
            self._take(rec, self._carry)
            self._drained.remove(rec)
            sub, rec.subscription = rec.subscription, None
        self._clock_tracker = None
        try:
            self.destroy_subscription(sub)
        except Exception:  # noqa: B902 - best effort at shutdown
            pass

    # ------------------------------------------------------------------ drain

    @staticmethod
    def _take(rec, out):
        """Append ``(received_timestamp, bytes, rec)`` of each message ``rec`` holds to ``out``."""
        sub = rec.subscription
        if sub is None:
            return
        handle = sub.handle
        cls = rec.msg_class
        append = out.append
        try:
            with handle:
                take = handle.take_message
                while True:
                    msg = take(cls, True)
                    if msg is None:
                        break
                    append((msg[1]['received_timestamp'], msg[0], rec))
        except InvalidHandle:  # destroyed meanwhile
            pass

    def _drain_loop(self):
        """Drain thread: a batch every ``drain_period``; at the stop, a last one."""
        wait = self._stop_event.wait
        log = self.get_logger()
        while True:
            final = wait(self.param_values['drain_period'])
            try:
                self.drain(final)
            except Exception as exc:  # noqa: B902 - the drain goes on; the reason is logged
                log.error(f'drain failed: {type(exc).__name__}: {exc}',
                          throttle_duration_sec=_WARN_THROTTLE)
            if final:
                break
        self._queue.put(None)

    def drain(self, final=False):
        """
        Take one batch from every drained subscription, stamp it, queue it for the writer.

        Parameters
        ----------
        final : bool
            The last batch: what was received after its start is not kept back.

        Returns
        -------
        int
            Messages queued.

        """
        start = time.time_ns()
        with self._take_lock:
            items = self._carry
            self._carry = []
            for rec in self._drained:
                self._take(rec, items)
        stray = self._stray
        while stray:
            items.append(stray.popleft())
        if not items:
            return 0
        items.sort(key=_RECEIVED)  # stable: each topic's run stays in its order
        if not final:
            cut = bisect.bisect_right(items, start, key=_RECEIVED)
            if cut < len(items):
                with self._take_lock:  # _subscribe may have put some there meanwhile
                    self._carry.extend(items[cut:])
                del items[cut:]
        use_sim = self._use_sim
        sim_ns = self._sim_ns
        room = self.queue_size - self.queued
        batch = []
        append = batch.append
        dropped = 0
        for received_ns, data, rec in items:
            pub_ns = None
            if rec.stamped and len(data) >= 12:
                try:
                    stamp = decode_stamp(data)
                except MessageError:  # not plain CDR: no stamp to read
                    stamp = 0
                if rec.is_clock:
                    sim_ns = stamp
                if stamp > 0:
                    pub_ns = stamp
            if not rec.recorded:
                continue
            if use_sim:
                log_ns = sim_ns if sim_ns or pub_ns is None else pub_ns
            else:
                log_ns = received_ns or start
            if len(batch) >= room:
                dropped += 1
                continue
            append((rec.name, data, log_ns, log_ns if pub_ns is None else pub_ns))
            rec.received += 1
        self._sim_ns = sim_ns
        if use_sim and sim_ns != self._clock_set_ns:
            self._clock_set_ns = sim_ns
            self.get_clock().set_ros_time_override(Time(nanoseconds=sim_ns,
                                                        clock_type=ClockType.ROS_TIME))
        self.dropped += dropped
        self.batches += 1
        if batch:
            self.received += len(batch)
            self._queue.put(batch)
        return len(batch)

    def _write_loop(self):
        """Writer thread: write the queued batches until the stop marker."""
        get = self._queue.get
        write = self.writer.write
        while True:
            batch = get()
            if batch is None:
                break
            if self.failure is not None:
                self._failed_drops += len(batch)
                continue
            done = 0
            try:
                for topic, data, log_ns, pub_ns in batch:
                    write(topic, data, log_ns, pub_ns)
                    done += 1
            except (BagError, OSError, ValueError) as exc:
                self.failure = f'writing {self.path} failed: {exc}'
                self._failed_drops += len(batch) - done
                self.get_logger().error(f'{self.failure}; the following messages are lost')
            self.written += done

    @property
    def queued(self):
        """Messages waiting for the writer thread."""
        return max(0, self.received - self.written - self._failed_drops)

    def unmatched_topics(self):
        """
        Return the recorded topics whose subscription has not matched every publisher yet.

        A sample published before its writer matched the recorder's reader is
        not delivered to it: whoever starts the data (``flexarm-run`` starts
        the plant) waits until this is empty, as the status reports it.
        """
        out = []
        for name, rec in self._snapshot():
            if rec.subscription is None or not rec.recorded:
                continue
            if rec.subscription.get_publisher_count() < max(1, self.count_publishers(name)):
                out.append(name)
        return out

    def status_values(self):
        """Key-values of the recorder's status."""
        return {'path': self.path, 'topics': len(self._records), 'received': self.received,
                'written': self.written, 'dropped': self.dropped + self._failed_drops,
                'queued': self.queued, 'unmatched': len(self.unmatched_topics())}

    def status_callback(self):
        """Publish the counts on ``/diagnostics`` (1 Hz wall)."""
        if self._stopped:
            return
        values = self.status_values()
        queued = values['queued']
        dropped = values['dropped']
        if self.failure is not None:
            level, message = DiagnosticStatus.ERROR, self.failure
        elif dropped > self._last_dropped:
            level, message = DiagnosticStatus.WARN, 'messages dropped: the writer is behind'
        elif queued > max(1000, self.queue_size // 10):
            level, message = DiagnosticStatus.WARN, 'queue growing: the writer is behind'
            self.log_throttled('warning', f'{queued} messages waiting for the writer',
                               _WARN_THROTTLE)
        else:
            level, message = DiagnosticStatus.OK, 'recording'
        self._last_dropped = dropped
        self.publish_status(level, message, values)

    # ------------------------------------------------------------------ stop

    def stop(self):
        """
        End the recording: a last batch, the queue written, no more subscriptions, the file closed.

        Idempotent.

        Returns
        -------
        int
            Messages written.

        """
        if self._stopped:
            return self.written
        self._stopped = True
        if self.standalone:
            _ignore_signals()
        log = self._stop_logger()
        self._stop_event.set()
        if self._drain_thread is not None:
            self._drain_thread.join(_DRAIN_TIMEOUT)
        elif self._thread is not None:
            self._queue.put(None)  # __init__ failed before the drain started
        if self._thread is not None:
            self._thread.join(_DRAIN_TIMEOUT)
            if self._thread.is_alive():
                log.error(f'the writer did not drain the queue within {_DRAIN_TIMEOUT:g} s; '
                          f'{self.queued} messages lost')
        with self._take_lock:
            drained, self._drained = self._drained, []
        for rec in drained:
            sub, rec.subscription = rec.subscription, None
            if sub is not None:
                try:
                    self.destroy_subscription(sub)
                except Exception:  # noqa: B902 - best effort at shutdown
                    pass
        self._clock_tracker = None
        try:
            self.writer.close()
        except (BagError, OSError, ValueError) as exc:
            self.failure = f'closing {self.path} failed: {exc}'
            log.error(self.failure)
        lost = self.dropped + self._failed_drops
        log.info(f'recorded {self.written} messages on {len(self._records)} topics to '
                 f'{self.path}' + (f' ({lost} dropped)' if lost else ''))
        return self.written

    def _stop_logger(self):
        """Return the node's logger, or a plain one once the context is shut down."""
        if self.context.ok():
            return self.get_logger()
        return get_logger(self.get_logger().name + '.bag')

    def destroy_node(self):
        """Stop the recording (see :meth:`stop`), then destroy the node."""
        if hasattr(self, 'writer'):
            self.stop()
        super().destroy_node()


def _ignore_signals():
    """Ignore further SIGINT/SIGTERM (main thread only): the drain must not be cut short."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except (ValueError, OSError):
            pass


def main(args=None):
    """Run the recorder node (``ros2 run flexarm_ros recorder``)."""
    def recorder():
        return RecorderNode(standalone=True)
    recorder.__name__ = RecorderNode.__name__
    return run(recorder, args)


if __name__ == '__main__':
    raise SystemExit(main())
