"""
Replay of a recorded bag onto the ROS graph with its original timing.

A :class:`Replayer` opens a bag (a bare ``.mcap`` file or a rosbag2
directory, through :func:`flexarm_ros.bag.open_bag`), creates one publisher
per replayed topic with the QoS the recording offered
(:func:`publisher_qos`), and republishes the recorded CDR bytes unchanged
(``Publisher.publish`` of ``bytes`` is rclpy's ``publish_raw``).

Timing
------
The message with log time ``L`` is published at wall time
``w0 + (L - L0) / rate`` (``rate=0``: as fast as possible), where ``L0`` is
the bag's first log time plus ``start`` seconds and ``w0`` the wall time the
replay starts. With ``loop`` the bag is replayed again from ``L0`` once it
ends (``w0`` moves to the scheduled time of the last message), so consumers
see their time jump back (the observer and monitor nodes reset on that).

Clock
-----
Unless ``clock=False``, ``/clock`` (``rosgraph_msgs/Clock``) is driven from
the bag: before the messages of each new log time ``L`` the replayer
publishes the clock ``L`` (absolute, the recorded time), and while it waits
for the next log time it publishes intermediate clocks every
``clock_period`` of bag time (default 1 ms; 0 = only at the log times), so
that nodes with ``use_sim_time`` see the recorded times and their sim-time
timers fire. A ``/clock`` topic in the bag is then **not** replayed (the
synthesized clock replaces it; the clock values at the log times are the
same for a bag recorded on sim time). With ``clock=False`` nothing is
synthesized and a recorded ``/clock`` is replayed like any other topic
(useful for a bag whose log times are wall times, e.g. from ``ros2 bag
record`` without ``--use-sim-time``).

QoS and delivery
----------------
Each publisher offers the QoS its recorded publishers offered
(:func:`publisher_qos`; the node graph's contract QoS when the bag has
none); a reliable, volatile one keeps at least :data:`MIN_RELIABLE_DEPTH`
samples, so that a burst is not overwritten before its subscribers
acknowledge it, and at the end the replayer waits (2 s at most) for those
acknowledgements before it destroys its publishers. What the replayer
cannot see is whether a subscriber has discovered it: messages sent before
are lost to that subscriber. :meth:`Replayer.wait_for_subscribers` waits
for the replayer's side of the matching; :meth:`Replayer.wait_for_resume`
(``--start-paused``) waits for a call of ``~/resume`` from a consumer that
knows it is ready.

Topics and namespaces
---------------------
``topics`` selects what is replayed: absolute names as recorded, or names
relative to the recorded namespace (``encoders`` is ``/flexarm/encoders``
for a bag of the ``/flexarm`` arm; the recorded namespace comes from the
bag's ``flexarm`` metadata, else from the topic names). ``namespace``
remaps that prefix (``'/arm2'``, or ``'/flexarm:=/arm2'`` to name the
recorded one); ``/clock`` and ``/diagnostics`` stay global. Topics whose type
is not installed are skipped with one warning each.
"""

import math
import queue
import struct
import sys
import threading
import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy)
from rosgraph_msgs.msg import Clock

from flexarm_ros.bag import message_class, open_bag
from flexarm_ros.contract.topics import (
    CLOCK_QOS, COMMAND_QOS, EVENTS_QOS, ros_namespace, SENSOR_QOS, Topics)

__all__ = [
    'CLOCK_TOPIC',
    'DEFAULT_CLOCK_PERIOD',
    'GLOBAL_TOPICS',
    'MIN_RELIABLE_DEPTH',
    'REPLAY_CLOCK_QOS',
    'ReplayError',
    'ReplayResult',
    'Replayer',
    'clock_bytes',
    'fallback_qos',
    'format_result',
    'lateness_summary',
    'normalize_namespace',
    'parse_namespace',
    'publisher_qos',
    'recorded_namespace',
    'remap_topic',
    'resolve_topics',
]

CLOCK_TOPIC = Topics.CLOCK
#: Intermediate ``/clock`` period while waiting for the next log time [s of bag time].
DEFAULT_CLOCK_PERIOD = 0.001
#: Topics that stay global: never under a namespace, never remapped.
GLOBAL_TOPICS = (Topics.CLOCK, Topics.DIAGNOSTICS, '/rosout', '/parameter_events',
                 '/tf', '/tf_static')
#: Least history depth of a reliable, volatile replay publisher. The depth is
#: the writer's own resource (not part of QoS matching): a reliable writer
#: keeps a sample only while it is among the last ``depth``, so a burst (rate
#: 0, catching up after a stall) deeper than the recorded depth would be
#: overwritten before slower subscribers acknowledge it.
MIN_RELIABLE_DEPTH = 1000
#: QoS of the synthesized ``/clock``: reliable (serves the best-effort clock
#: subscription of rclpy's TimeSource too), keep last 1000 so that a reliable
#: reader that falls behind still gets every tick.
REPLAY_CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=MIN_RELIABLE_DEPTH,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)

#: Contract QoS of the node graph's topics (relative names), for bags without QoS.
_SENSOR_TOPICS = (Topics.ENCODERS, Topics.TIP_DEFLECTION, Topics.TIP_DEFLECTION_STAMPED,
                  Topics.ESTIMATED_STATE, Topics.ESTIMATED_ENCODERS, Topics.SIM_STATE)
_NS_PER_S = 1_000_000_000
#: Longest single sleep while waiting, so that a stop request is seen quickly [s].
_MAX_SLEEP = 0.05
#: Messages per batch handed from the reading thread to the publishing loop.
_BATCH = 256
#: Batches the reading thread may be ahead of the publishing loop.
_QUEUE_BATCHES = 64
#: GIL switch interval while replaying [s] (Python's default is 5 ms): the
#: publishing thread gets the GIL back from the reading thread this quickly.
_SWITCH_INTERVAL = 0.0005
#: CDR encapsulation header (little endian) of a serialized message.
_CDR_LE = b'\x00\x01\x00\x00'
_CLOCK_STRUCT = struct.Struct('<iI')


class ReplayError(ValueError):
    """A replay request that cannot be honoured (unknown topic, bad rate, namespace...)."""


class _Stopped(Exception):
    """The stop callback asked the replay to end."""


# ----------------------------------------------------------------------------
# Pure helpers.

def clock_bytes(ns):
    """
    Serialize a ``rosgraph_msgs/Clock`` of ``ns`` nanoseconds to CDR.

    Parameters
    ----------
    ns : int
        The clock time [ns], >= 0.

    Returns
    -------
    bytes
        The same bytes as ``rclpy.serialization.serialize_message`` of the
        message (little-endian CDR: header, ``int32 sec``, ``uint32 nanosec``).

    """
    ns = int(ns)
    return _CDR_LE + _CLOCK_STRUCT.pack(ns // _NS_PER_S, ns % _NS_PER_S)


def normalize_namespace(namespace, what='--namespace'):
    """
    Return ``'/a/b'`` for ``'a/b'``, ``'/a/b'`` or ``'/a/b/'``.

    Parameters
    ----------
    namespace : str
        The namespace.
    what : str
        How to name it in an error.

    Raises
    ------
    ReplayError
        If it is empty or not a valid ROS namespace.

    """
    return ros_namespace(namespace, what, ReplayError)


def parse_namespace(text):
    """
    Read a ``--namespace`` value: ``NEW`` or ``OLD:=NEW``.

    Parameters
    ----------
    text : str
        The option value.

    Returns
    -------
    tuple
        ``(old, new)``: normalized namespaces, ``old`` None when not given
        (the recorded namespace is then used).

    Raises
    ------
    ReplayError
        On an invalid namespace.

    """
    if ':=' in text:
        old, new = text.split(':=', 1)
        return normalize_namespace(old), normalize_namespace(new)
    return None, normalize_namespace(text)


def recorded_namespace(topics, metadata=None):
    """
    Find the namespace a bag was recorded in.

    Parameters
    ----------
    topics : iterable of str
        The bag's topic names.
    metadata : dict, optional
        The bag's ``flexarm`` metadata record; its ``namespace`` wins.

    Returns
    -------
    str or None
        ``'/flexarm'``-like, or None when the metadata does not say and the
        non-global topics do not share one first name component.

    """
    given = (metadata or {}).get('namespace')
    if given:
        try:
            return normalize_namespace(given, 'namespace metadata')
        except ReplayError:
            pass
    heads = set()
    for topic in topics:
        if topic in GLOBAL_TOPICS:
            continue
        parts = topic.strip('/').split('/')
        if len(parts) < 2:
            return None
        heads.add(parts[0])
    if len(heads) == 1:
        return '/' + heads.pop()
    return None


def remap_topic(topic, old, new):
    """
    Move ``topic`` from namespace ``old`` to ``new``.

    Parameters
    ----------
    topic : str
        Absolute topic name.
    old, new : str or None
        Normalized namespaces; nothing is remapped when either is None.

    Returns
    -------
    str
        ``new + rest`` for a topic ``old + rest`` (``rest`` empty or starting
        with ``/``), else ``topic`` unchanged (global topics and those of other
        namespaces).

    """
    if old is None or new is None or topic in GLOBAL_TOPICS:
        return topic
    if topic == old or topic.startswith(old + '/'):
        return new + topic[len(old):]
    return topic


def resolve_topics(requested, available, namespace=None):
    """
    Turn ``--topics`` names into recorded topic names.

    Parameters
    ----------
    requested : sequence of str
        Absolute names (``/flexarm/encoders``) or names relative to the
        recorded namespace (``encoders``, ``tip_deflection/stamped``, ``clock``).
    available : iterable of str
        The bag's topics.
    namespace : str, optional
        The recorded namespace; without it a relative name matches the one
        topic that ends with it.

    Returns
    -------
    list of str
        Recorded names, in the order requested, without repetitions.

    Raises
    ------
    ReplayError
        For a name with no topic in the bag, or a relative name that matches
        several.

    """
    available = sorted(available)
    out = []
    for name in requested:
        name = name.strip()
        if not name:
            raise ReplayError('--topics: empty topic name')
        if name.startswith('/'):
            found = name.rstrip('/') if name.rstrip('/') in available else None
            candidates = [found] if found else []
        else:
            rel = name.strip('/')
            candidates = []
            if namespace is not None and f'{namespace}/{rel}' in available:
                candidates = [f'{namespace}/{rel}']
            elif '/' + rel in available:
                candidates = ['/' + rel]
            elif namespace is None:
                candidates = [t for t in available if t.endswith('/' + rel)]
        if not candidates:
            raise ReplayError(f'--topics: no topic {name!r} in the bag (topics: '
                              f"{', '.join(available) or 'none'})")
        if len(candidates) > 1:
            raise ReplayError(f'--topics: {name!r} is ambiguous ({", ".join(candidates)}); '
                              f'give the absolute name')
        if candidates[0] not in out:
            out.append(candidates[0])
    return out


def fallback_qos(topic, namespace=None):
    """
    Choose the QoS of a topic recorded without its offered QoS: the node graph's contract.

    Parameters
    ----------
    topic : str
        Absolute recorded name.
    namespace : str, optional
        The recorded namespace, to find the relative name.

    Returns
    -------
    rclpy.qos.QoSProfile
        Sensor data (best effort, keep last 5) for the sensor and estimate
        streams, the events profile for ``sim/events``, the clock profile for
        ``/clock``, reliable keep last 10 otherwise.

    """
    if topic == Topics.CLOCK:
        return CLOCK_QOS
    rel = topic
    if namespace is not None and topic.startswith(namespace + '/'):
        rel = topic[len(namespace) + 1:]
    else:
        rel = topic.lstrip('/')
        rel = next((r for r in _SENSOR_TOPICS + (Topics.EVENTS,) if rel.endswith('/' + r)),
                   rel)
    if rel in _SENSOR_TOPICS:
        return SENSOR_QOS
    if rel == Topics.EVENTS:
        return EVENTS_QOS
    return COMMAND_QOS


def publisher_qos(profiles, topic, namespace=None):
    """
    Choose the QoS to replay a topic with, from what its recorded publishers offered.

    Parameters
    ----------
    profiles : sequence of rclpy.qos.QoSProfile
        ``TopicInfo.qos_profiles`` (one per recorded publisher; may be empty).
    topic : str
        Absolute recorded name (for :func:`fallback_qos`).
    namespace : str, optional
        The recorded namespace.

    Returns
    -------
    rclpy.qos.QoSProfile
        One offer compatible with every recorded one, as ``ros2 bag play``
        adapts them: reliable unless one publisher was best effort, transient
        local only if all were, keep all if one was, else keep last with the
        largest depth; deadline and lifespan of the first offer; liveliness
        automatic (the replayer cannot assert a manual liveliness). A
        reliable, volatile keep-last history is at least
        :data:`MIN_RELIABLE_DEPTH` deep (the contract's fallback too); a
        transient-local one keeps its depth (what late joiners get).

    """
    qos = _adapted_qos(profiles, topic, namespace)
    if (qos.history == HistoryPolicy.KEEP_LAST and qos.depth < MIN_RELIABLE_DEPTH
            and qos.reliability == ReliabilityPolicy.RELIABLE
            and qos.durability == DurabilityPolicy.VOLATILE):
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=MIN_RELIABLE_DEPTH,
                         reliability=qos.reliability, durability=qos.durability,
                         deadline=qos.deadline, lifespan=qos.lifespan, liveliness=qos.liveliness,
                         liveliness_lease_duration=qos.liveliness_lease_duration)
    return qos


def _adapted_qos(profiles, topic, namespace):
    profiles = [p for p in (profiles or ()) if p is not None]
    if not profiles:
        return fallback_qos(topic, namespace)
    best_effort = any(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in profiles)
    transient = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    keep_all = any(p.history == HistoryPolicy.KEEP_ALL for p in profiles)
    depth = max(int(p.depth) for p in profiles)
    first = profiles[0]
    kwargs = {
        'reliability': (ReliabilityPolicy.BEST_EFFORT if best_effort
                        else ReliabilityPolicy.RELIABLE),
        'durability': (DurabilityPolicy.TRANSIENT_LOCAL if transient
                       else DurabilityPolicy.VOLATILE),
        'liveliness': LivelinessPolicy.AUTOMATIC,
        'deadline': first.deadline,
        'lifespan': first.lifespan,
    }
    if keep_all:
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, **kwargs)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth if depth > 0 else 10,
                      **kwargs)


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


# ----------------------------------------------------------------------------
# Reading ahead.

class _Prefetcher:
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


# ----------------------------------------------------------------------------
# The result.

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


# ----------------------------------------------------------------------------
# The replayer.

class Replayer:
    """
    Republish a bag with its original timing (see the module documentation).

    Parameters
    ----------
    bag : str, os.PathLike or flexarm_ros.bag.BagReader
        A ``.mcap`` file or rosbag2 directory (opened here and closed by
        :meth:`close`), or an open reader (left open).
    context : rclpy.context.Context, optional
        An initialized context for the replayer's node; default rclpy's.
    rate : float
        Bag seconds per wall second (> 0), or 0 for as fast as possible.
    start : float
        Bag seconds to skip from the first log time (>= 0).
    topics : sequence of str, optional
        Topics to replay (absolute or relative to the recorded namespace);
        default all.
    loop : bool
        Replay again from the start whenever the bag ends.
    namespace : str, optional
        Target namespace, ``'NEW'`` or ``'OLD:=NEW'`` (:func:`parse_namespace`).
    clock : bool
        Synthesize ``/clock`` from the log times (a recorded ``/clock`` is
        then not replayed).
    clock_period : float
        Bag seconds between intermediate clocks while waiting (0 = only at
        log times).
    node_name : str
        Name of the replayer's node.
    warn : callable, optional
        Called with the text of each warning (also kept in :attr:`warnings`).

    Raises
    ------
    flexarm_ros.bag.BagError
        When the bag cannot be read.
    ReplayError
        On bad arguments or when nothing is left to replay.

    Attributes
    ----------
    reader : flexarm_ros.bag.BagReader
    node : rclpy.node.Node
    plan : dict
        Recorded topic -> published topic.
    publishers : dict
        Published topic -> ``rclpy.publisher.Publisher``.
    qos : dict
        Published topic -> the ``QoSProfile`` of its publisher.
    warnings : list of str

    """

    def __init__(self, bag, context=None, rate=1.0, start=0.0, topics=None, loop=False,
                 namespace=None, clock=True, clock_period=DEFAULT_CLOCK_PERIOD,
                 node_name='flexarm_replay', warn=None):
        rate, start, clock_period = self._check_numbers(rate, start, clock_period)
        old, new = parse_namespace(namespace) if namespace else (None, None)
        self.rate = rate
        self.loop = bool(loop)
        self.clock = bool(clock)
        self.clock_period_ns = int(round(clock_period * _NS_PER_S))
        self.warnings = []
        self._warn = warn
        self.node = None
        self._owns_reader = not hasattr(bag, 'messages')
        self.reader = open_bag(bag) if self._owns_reader else bag
        try:
            self._plan(start, topics, old, new)
            self._create_node(context, node_name)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _check_numbers(rate, start, clock_period):
        values = []
        for name, value in (('rate', rate), ('start', start), ('clock_period', clock_period)):
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ReplayError(f'{name}: expected a number, got {value!r}') from None
            if not math.isfinite(value) or value < 0:
                raise ReplayError(f'{name}: expected a finite number >= 0, got {value!r}')
            values.append(value)
        return values

    def warning(self, text):
        """Keep a warning and pass it to the ``warn`` callback."""
        self.warnings.append(text)
        if self._warn is not None:
            self._warn(text)

    def _plan(self, start, topics, old, new):
        reader = self.reader
        for text in getattr(reader, 'warnings', ()):
            self.warning(text)
        infos = reader.topics
        meta = reader.metadata('flexarm') if hasattr(reader, 'metadata') else {}
        self.namespace = recorded_namespace(infos, meta)
        if new is not None and old is None:
            if self.namespace is None:
                raise ReplayError('--namespace: the recorded namespace is unknown (no flexarm '
                                  'metadata and no common prefix); give it as OLD:=NEW')
            old = self.namespace
        self.remap = (old, new)
        selected = (resolve_topics(topics, infos, self.namespace) if topics
                    else sorted(infos))
        unknown = reader.unknown_types()
        plan = {}
        for topic in selected:
            if self.clock and topic == CLOCK_TOPIC:
                continue  # replaced by the synthesized clock
            if topic in unknown:
                self.warning(f'skipping {topic}: message type {unknown[topic]} is not '
                             f'installed')
                continue
            plan[topic] = remap_topic(topic, old, new)
        if reader.start_ns is None or reader.message_count == 0:
            raise ReplayError('the bag holds no messages')
        if not plan and not (self.clock and CLOCK_TOPIC in selected and topics):
            raise ReplayError('no topic left to replay')
        self.plan = plan
        self.start_ns = reader.start_ns + int(round(start * _NS_PER_S))
        if self.start_ns > reader.end_ns:
            raise ReplayError(f'start: {start:g} s is past the end of the bag '
                              f'({(reader.end_ns - reader.start_ns) / 1e9:g} s long)')
        self.end_ns = reader.end_ns
        self.skipped_clock = (self.clock and CLOCK_TOPIC in infos
                              and (not topics or CLOCK_TOPIC in selected))

    def _create_node(self, context, node_name):
        self.node = Node(node_name, context=context, namespace='/',
                         start_parameter_services=False)
        self.publishers = {}
        self.qos = {}
        self.clock_publisher = None
        if self.clock:
            self.qos[CLOCK_TOPIC] = REPLAY_CLOCK_QOS
            self.clock_publisher = self.node.create_publisher(Clock, CLOCK_TOPIC,
                                                              REPLAY_CLOCK_QOS)
        for topic, out in self.plan.items():
            info = self.reader.topics[topic]
            qos = publisher_qos(info.qos_profiles, topic, self.namespace)
            self.qos[out] = qos
            self.publishers[out] = self.node.create_publisher(
                message_class(info.type), out, qos)

    def subscribers_matched(self, minimum=1):
        """
        Whether every publisher has at least ``minimum`` matched subscriptions.

        Parameters
        ----------
        minimum : int
            Matched subscriptions each topic needs (the clock is not counted).

        Returns
        -------
        bool

        """
        return all(pub.get_subscription_count() >= minimum
                   for pub in self.publishers.values())

    def wait_for_resume(self, stop=None):
        """
        Serve ``~/resume`` (``std_srvs/srv/Trigger``) and wait until it is called.

        Like ``ros2 bag play --start-paused``: start the replay, let the
        consumers discover its publishers (their side of the matching, which
        the replayer cannot see), then resume it, e.g.
        ``ros2 service call /flexarm_replay/resume std_srvs/srv/Trigger``.

        Parameters
        ----------
        stop : callable, optional
            Returns True to give up.

        Returns
        -------
        bool
            True once resumed, False on stop.

        """
        from rclpy.executors import SingleThreadedExecutor
        from std_srvs.srv import Trigger
        resumed = threading.Event()

        def resume_callback(request, response):
            resumed.set()
            response.success = True
            response.message = 'replay resumed'
            return response
        service = self.node.create_service(Trigger, '~/resume', resume_callback)
        executor = SingleThreadedExecutor(context=self.node.context)
        executor.add_node(self.node)
        try:
            while not resumed.is_set():
                if stop is not None and stop():
                    return False
                executor.spin_once(timeout_sec=0.05)
            return True
        finally:
            executor.remove_node(self.node)
            executor.shutdown(timeout_sec=1.0)
            self.node.destroy_service(service)

    def wait_for_subscribers(self, minimum=1, timeout=None, stop=None):
        """
        Wait until every replayed topic has ``minimum`` matched subscriptions.

        Parameters
        ----------
        minimum : int
            Subscriptions per topic.
        timeout : float, optional
            Wall seconds; None waits until ``stop``.
        stop : callable, optional
            Returns True to give up.

        Returns
        -------
        bool
            True once matched, False on timeout or stop.

        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.subscribers_matched(minimum):
            if stop is not None and stop():
                return False
            if deadline is not None and time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def _wait_until(self, target, stop):
        while True:
            remaining = target - time.perf_counter()
            if remaining <= 0.0:
                return
            if stop is not None and stop():
                raise _Stopped()
            time.sleep(min(remaining, _MAX_SLEEP))

    def wait_for_acknowledgements(self, timeout=2.0):
        """
        Wait until the subscribers of the reliable topics acknowledged everything sent.

        A reliable writer repairs losses only while it exists: destroyed right
        after a burst (``rate=0``, the end of a bag), it would leave its
        subscribers without what they had not acknowledged yet.

        Parameters
        ----------
        timeout : float
            Wall seconds for all publishers together.

        Returns
        -------
        list of str
            Topics whose messages were not all acknowledged in time (a warning
            names them).

        """
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout
        pending = []
        publishers = dict(self.publishers)
        if self.clock_publisher is not None:
            publishers[CLOCK_TOPIC] = self.clock_publisher
        for topic, pub in publishers.items():
            if self.qos[topic].reliability != ReliabilityPolicy.RELIABLE:
                continue
            left = max(deadline - time.monotonic(), 0.0)
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                pending.append(topic)
        if pending:
            self.warning(f'not all messages acknowledged within {timeout:g} s by the '
                         f"subscribers of {', '.join(pending)}")
        return pending

    def run(self, stop=None, on_message=None, ack_timeout=2.0):
        """
        Replay the bag (once, or until ``stop`` with ``loop``).

        Parameters
        ----------
        stop : callable, optional
            Polled while waiting and between messages; True ends the replay
            (the result is marked interrupted). KeyboardInterrupt and other
            exceptions raised in the waits also end it, after the counts are
            kept in :attr:`last_result`, and propagate.
        on_message : callable, optional
            Called as ``on_message(published_topic, bag_message)`` after each
            publication (tests, progress).
        ack_timeout : float
            At the end (or stop), wall seconds to wait for the subscribers of
            reliable topics to acknowledge everything
            (:meth:`wait_for_acknowledgements`; not counted in the wall time);
            0 skips the wait.

        Returns
        -------
        ReplayResult

        Raises
        ------
        flexarm_ros.bag.BagError
            When the bag turns out to be corrupt while reading it.

        Notes
        -----
        The bag is read ahead in a thread; while the replay runs, the
        interpreter's GIL switch interval is lowered to 0.5 ms (restored on
        return) so that the publishing loop gets the GIL back quickly.

        """
        run = {'counts': dict.fromkeys(self.publishers, 0), 'lateness': [], 'clock': 0,
               'bag_ns': 0, 'last_ns': None, 'loops': 0, 'wall0': None, 'origin': None}
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, _SWITCH_INTERVAL))
        reader = None
        try:
            if not self.plan:
                while True:
                    self._clock_only(stop, run)
                    self._end_pass(run)
                    if not self.loop:
                        break
            else:
                topics = list(self.plan)
                reader = _Prefetcher(
                    lambda: self.reader.messages(topics=topics, start_ns=self.start_ns),
                    self.loop)
                for item in reader.items():
                    if item is _Prefetcher.PASS_END:
                        if self._end_pass(run) is None:
                            break  # nothing in the bag from start_ns: no loop
                        continue
                    self._begin(run)
                    self._publish_batch(item, stop, on_message, run)
        except _Stopped:
            self.last_result = self._result(run, True)
        except BaseException:
            self.last_result = self._result(run, True)
            raise
        else:
            self.last_result = self._result(run, False)
        finally:
            if reader is not None:
                reader.close()
            sys.setswitchinterval(switch)
        if ack_timeout > 0:
            self.wait_for_acknowledgements(ack_timeout)
        return self.last_result

    def _begin(self, run):
        """Start the wall clock of the replay (once, when the first batch is in)."""
        if run['wall0'] is None:
            run['wall0'] = run['origin'] = time.perf_counter()

    def _end_pass(self, run):
        """Account for a finished pass and move the schedule's origin for the next one."""
        last = run['last_ns']
        run['last_ns'] = None
        run['loops'] += 1
        if last is not None:
            run['bag_ns'] += last - self.start_ns
            if self.rate > 0:
                run['origin'] += (last - self.start_ns) / (self.rate * _NS_PER_S)
        return last

    def _schedule(self, run, stamp):
        """Wall time (``perf_counter``) of bag time ``stamp``; None at rate 0."""
        if self.rate > 0:
            return run['origin'] + (stamp - self.start_ns) / (self.rate * _NS_PER_S)
        return None

    def _publish_clock(self, stamp, stop, run):
        sched = self._schedule(run, stamp)
        if sched is not None:
            self._wait_until(sched, stop)
        self.clock_publisher.publish(clock_bytes(stamp))
        run['clock'] += 1

    def _publish_batch(self, batch, stop, on_message, run):
        """Publish a batch of messages on schedule, the clock before each new log time."""
        clock = self.clock_publisher is not None
        period = self.clock_period_ns
        counts, lateness, publishers, plan = (run['counts'], run['lateness'], self.publishers,
                                              self.plan)
        for msg in batch:
            if stop is not None and stop():
                raise _Stopped()
            stamp = msg.log_time_ns
            last = run['last_ns']
            sched = self._schedule(run, stamp)
            if stamp != last:
                if clock:
                    if period > 0:
                        tick = (self.start_ns if last is None else last) + period
                        while tick < stamp:
                            self._publish_clock(tick, stop, run)
                            tick += period
                    self._publish_clock(stamp, stop, run)
                elif sched is not None:
                    self._wait_until(sched, stop)
                run['last_ns'] = stamp
            out = plan[msg.topic]
            data = msg.data if isinstance(msg.data, bytes) else bytes(msg.data)
            if sched is not None:
                lateness.append(time.perf_counter() - sched)
            publishers[out].publish(data)
            counts[out] += 1
            if on_message is not None:
                on_message(out, msg)

    def _clock_only(self, stop, run):
        """Publish only the clock, from the start to the end of the bag."""
        self._begin(run)
        period = self.clock_period_ns or max(self.end_ns - self.start_ns, 1)
        tick = self.start_ns
        while True:
            tick = min(tick, self.end_ns)
            self._publish_clock(tick, stop, run)
            run['last_ns'] = tick
            if tick >= self.end_ns:
                return
            tick += period

    def _result(self, run, interrupted):
        bag_ns = run['bag_ns']
        if run['last_ns'] is not None:  # a pass cut short
            bag_ns += run['last_ns'] - self.start_ns
        wall = time.perf_counter() - run['wall0'] if run['wall0'] is not None else 0.0
        return ReplayResult(run['counts'], run['clock'], wall,
                            bag_ns / _NS_PER_S, run['loops'], self.rate, run['lateness'],
                            interrupted)

    def close(self):
        """Destroy the node and close the bag if the replayer opened it; idempotent."""
        if self.node is not None:
            self.node.destroy_node()
            self.node = None
        if self._owns_reader and self.reader is not None:
            self.reader.close()
            self.reader = None

    def __enter__(self):
        """Return the replayer."""
        return self

    def __exit__(self, *exc):
        """Close the replayer."""
        self.close()
