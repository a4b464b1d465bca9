"""
``recorder``: records the topics of its namespace into a rosbag2-compatible MCAP file.

By default every topic under the node's namespace is recorded, plus
``/clock`` and ``/diagnostics``; the graph is searched again every
``discovery_period`` wall seconds, so that publishers that come up later are
recorded too. ``topics`` restricts the recording to a list (relative names
are resolved in the namespace). A topic is subscribed once it has a
publisher, raw (the callback gets the CDR bytes, nothing is deserialized),
with the reliability and durability its publishers offer (reliable only if
every publisher is, transient local only if every publisher is: ``sim/events``
keeps its history for a recorder that joins late) and a deep keep-last
history (``depth``), so that a busy recorder catches up instead of losing
messages. The channel's ``offered_qos_profiles`` are the QoS of every
publisher seen when the topic was added.

The callbacks only put ``(topic, bytes, log_time, publish_time)`` on a queue;
a writer thread drains it into :class:`~flexarm_ros.bag.BagWriter`, so that
recording never blocks the executor. ``log_time`` is the node clock's time,
read cheaply (``Clock.now()`` costs tens of microseconds): the system time,
or with sim time the latest ``/clock``. ``publish_time`` is the message's
stamp when its first field is a ``std_msgs/Header`` or a
``builtin_interfaces/Time`` (read from the CDR bytes) and non-zero, else
``log_time``. More than ``queue_size`` waiting messages are dropped and
counted; the counts (received, written, dropped, queued) go on
``/diagnostics`` once a wall second, WARN while the queue grows or after a
drop, ERROR once a write failed.

``use_sim_time`` defaults to False here (a recorder started on its own may
see no ``/clock``, and would stamp everything 0); ``flexarm-run`` sets it true.
The file gets a ``flexarm`` metadata record (``source: recorder``,
``namespace``, and ``scenario``: the YAML of the ``scenario`` parameter when
given). A path that cannot be written (no directory, no permission, an
existing file without ``overwrite``, a full disk) ends the node at start with
a fatal log line and exit status 1. SIGINT and SIGTERM end the recording: the
subscriptions go, the queue is drained, the file is closed with its summary,
and the exit status is 0.
"""

import datetime
import os
import queue
import signal
import struct
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.logging import get_logger
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
import yaml

from flexarm_ros.bag import BagError, BagWriter, COMPRESSIONS, DEFAULT_CHUNK_SIZE, message_class
from flexarm_ros.nodes.common import FlexarmNode, ParamSpec, run, steady_clock, Topics

__all__ = ['RecorderNode', 'default_path', 'main', 'recorder_specs']

#: Topics outside the namespace recorded by default.
GLOBAL_TOPICS = (Topics.CLOCK, Topics.DIAGNOSTICS)
#: Global topics never recorded by default (even in the root namespace).
EXCLUDED_TOPICS = ('/rosout', '/parameter_events')
#: First field types whose stamp is the message's publish time.
_STAMP_FIELDS = ('std_msgs/Header', 'builtin_interfaces/Time')
_LE = struct.Struct('<iI')
_BE = struct.Struct('>iI')
_STATUS_PERIOD = 1.0
_WARN_THROTTLE = 5.0
#: Wall time the writer thread gets to drain the queue at the stop [s].
_DRAIN_TIMEOUT = 120.0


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


def recorder_specs():
    """Return the recorder's parameters but ``topics`` (a string array, declared apart)."""
    return [
        ParamSpec('path', '',
                  "Output .mcap file; '' = flexarm_YYYYmmdd_HHMMSS.mcap in the working "
                  'directory; an existing directory = that name in it', read_only=True),
        ParamSpec('compression', 'zstd', 'Chunk compression', choices=COMPRESSIONS,
                  read_only=True),
        ParamSpec('chunk_size', DEFAULT_CHUNK_SIZE,
                  'Size a chunk reaches before it is written [bytes]: what a kill -9 loses '
                  'at most', lo=1024, hi=1 << 30, read_only=True),
        ParamSpec('overwrite', False, 'Replace an existing file at path', read_only=True),
        ParamSpec('discovery_period', 0.5,
                  'Wall time between two searches of the graph for new topics [s]',
                  lo=0.01, hi=3600.0),
        ParamSpec('depth', 1000,
                  'History depth of the subscriptions (keep last)', lo=1, hi=100_000,
                  read_only=True),
        ParamSpec('queue_size', 100_000,
                  'Messages waiting for the writer thread beyond which new ones are '
                  'dropped (and counted)', lo=1, hi=10_000_000, read_only=True),
        ParamSpec('scenario', '',
                  "YAML of the recorded scenario, stored in the file's flexarm metadata; "
                  "'' = none", read_only=True),
    ]


def _qos_needed(infos):
    """Reliability and durability a subscription needs to match every publisher."""
    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    transient = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                    for i in infos)
    return (ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


class _Topic:
    """A recorded topic: its type, subscription and QoS."""

    def __init__(self, name, type_name, stamped):
        self.name = name
        self.type_name = type_name
        self.stamped = stamped
        self.subscription = None
        self.qos = None
        self.received = 0


class RecorderNode(FlexarmNode):
    """
    Records topics into an MCAP file through a queue and a writer thread.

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
        Messages taken by the callbacks, written to the file, and lost (queue
        full, or after a write failure).

    """

    def __init__(self, standalone=False, **kwargs):
        super().__init__('recorder', 'recorder', **kwargs)
        self.standalone = standalone
        overrides = getattr(self, '_parameter_overrides', {})
        if 'use_sim_time' not in overrides:
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, False)])
        values = self.declare_specs(recorder_specs())
        self.requested = self._declare_topics()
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
        self._records = {}
        self._skipped = set()
        self.received = 0
        self.written = 0
        self.dropped = 0
        self._failed_drops = 0
        self.failure = None
        self._last_dropped = 0
        self._queue = queue.SimpleQueue()
        self._stopped = False
        self._thread = None
        self._sim_ns = 0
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
        self._thread = threading.Thread(target=self._drain, name='recorder-writer',
                                        daemon=True)
        self._thread.start()
        self._wall = steady_clock()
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
                               f'bytes)')
        self.discover()

    # ------------------------------------------------------------------ parameters

    def _declare_topics(self):
        """Declare ``topics`` (string array, unset = all) and return the resolved names."""
        descriptor = ParameterDescriptor(
            name='topics', type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
            description='Topics to record (relative names are resolved in the namespace); '
                        f'unset = every topic of the namespace and {", ".join(GLOBAL_TOPICS)}')
        param = self.declare_parameter('topics', Parameter.Type.STRING_ARRAY, descriptor)
        names = param.value or []
        out = []
        for name in names:
            if not isinstance(name, str) or not name.strip():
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
        """Take a new ``discovery_period`` into use."""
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
        return {name: rec.type_name for name, rec in self._records.items()}

    def discovery_callback(self):
        """Search the graph for new topics (timer)."""
        if not self._stopped:
            self._update_time_mode()
            self.discover()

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
        self._records[name] = rec
        return rec

    def _subscribe(self, rec, qos):
        reliability, durability = qos
        profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.depth,
                             reliability=reliability, durability=durability)
        if rec.subscription is not None:
            self.get_logger().info(f'{rec.name}: a new publisher needs '
                                   f'{reliability.name.lower()}/{durability.name.lower()}; '
                                   f'subscribing again')
            self.destroy_subscription(rec.subscription)
        rec.qos = qos
        rec.subscription = self.create_subscription(
            rec.msg_class, rec.name, self._callback(rec), profile, raw=True)
        self.get_logger().debug(f'recording {rec.name} ({rec.type_name}, '
                                f'{reliability.name.lower()}, {durability.name.lower()})')

    def received_counts(self):
        """``{topic: messages taken}`` of the recorded topics."""
        return {name: rec.received for name, rec in self._records.items()}

    def subscription_counts(self):
        """``{topic: matched publishers}`` of the recorder's subscriptions."""
        return {name: rec.subscription.get_publisher_count()
                for name, rec in self._records.items() if rec.subscription is not None}

    # ------------------------------------------------------------------ recording

    def _update_time_mode(self):
        """
        Follow ``use_sim_time``: the callbacks' clock is ``/clock`` or the system time.

        ``Clock.now()`` costs tens of microseconds; the node clock's time is
        the system time without sim time, and the latest ``/clock`` with it.
        That one comes from the recorded ``/clock``, or, when ``/clock`` is
        not recorded, from a subscription of its own (not recorded).
        """
        active = self.get_clock().ros_time_is_active
        if active and self._clock_tracker is None and Topics.CLOCK not in self._records:
            self._clock_tracker = self.create_subscription(
                Clock, Topics.CLOCK, self._clock_callback,
                QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.BEST_EFFORT), raw=True)
        self._use_sim = active

    def _clock_callback(self, data):
        """Keep the latest ``/clock`` time (``/clock`` not recorded)."""
        if len(data) >= 12:
            sec, nsec = (_LE if data[1] == 1 else _BE).unpack_from(data, 4)
            self._sim_ns = sec * 1_000_000_000 + nsec

    def _callback(self, rec):
        put = self._queue.put
        topic = rec.name
        stamped = rec.stamped
        is_clock = topic == Topics.CLOCK
        limit = self.queue_size

        def callback(data):
            pub_ns = None
            if stamped and len(data) >= 12:
                sec, nsec = (_LE if data[1] == 1 else _BE).unpack_from(data, 4)
                stamp = sec * 1_000_000_000 + nsec
                if is_clock:
                    self._sim_ns = stamp
                if stamp > 0:
                    pub_ns = stamp
            log_ns = self._sim_ns if self._use_sim else time.time_ns()
            if pub_ns is None:
                pub_ns = log_ns
            if self.received - self.written - self._failed_drops >= limit:
                self.dropped += 1
                return
            self.received += 1
            rec.received += 1
            put((topic, data, log_ns, pub_ns))
        return callback

    def _drain(self):
        """Writer thread: write the queued messages until the stop marker."""
        get = self._queue.get
        while True:
            item = get()
            if item is None:
                break
            if self.failure is not None:
                self._failed_drops += 1
                continue
            topic, data, log_ns, pub_ns = item
            try:
                self.writer.write(topic, data, log_ns, pub_ns)
            except (BagError, OSError, ValueError) as exc:
                self.failure = f'writing {self.path} failed: {exc}'
                self._failed_drops += 1
                self.get_logger().error(f'{self.failure}; the following messages are lost')
                continue
            self.written += 1

    @property
    def queued(self):
        """Messages waiting for the writer thread."""
        return max(0, self.received - self.written - self._failed_drops)

    def status_values(self):
        """Key-values of the recorder's status."""
        return {'path': self.path, 'topics': len(self._records), 'received': self.received,
                'written': self.written, 'dropped': self.dropped + self._failed_drops,
                'queued': self.queued}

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
            self.get_logger().warning(f'{queued} messages waiting for the writer',
                                      throttle_duration_sec=_WARN_THROTTLE)
        else:
            level, message = DiagnosticStatus.OK, 'recording'
        self._last_dropped = dropped
        self.publish_status(level, message, values)

    # ------------------------------------------------------------------ stop

    def stop(self):
        """
        End the recording: no more subscriptions, drain the queue, close the file; idempotent.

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
        if self._clock_tracker is not None:
            try:
                self.destroy_subscription(self._clock_tracker)
            except Exception:  # noqa: B902 - best effort at shutdown
                pass
            self._clock_tracker = None
        for rec in self._records.values():
            if rec.subscription is not None:
                try:
                    self.destroy_subscription(rec.subscription)
                except Exception:  # noqa: B902 - best effort at shutdown
                    pass
                rec.subscription = None
        log = self._stop_logger()
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(_DRAIN_TIMEOUT)
            if self._thread.is_alive():
                log.error(f'the writer did not drain the queue within {_DRAIN_TIMEOUT:g} s; '
                          f'{self.queued} messages lost')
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
