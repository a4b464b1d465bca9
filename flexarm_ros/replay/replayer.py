"""
The replayer: republish a recorded bag onto the ROS graph with its original timing.

A :class:`Replayer` opens a bag (a bare ``.mcap`` file or a rosbag2
directory, through :func:`flexarm_ros.bag.open_bag`), plans what it replays
and under which names (:mod:`flexarm_ros.replay.topics`), creates one
publisher per replayed topic with the QoS the recording offered
(:mod:`flexarm_ros.replay.qos`), and republishes the recorded CDR bytes
unchanged (``Publisher.publish`` of ``bytes`` is rclpy's ``publish_raw``),
on the schedule and with the clock described in :mod:`flexarm_ros.replay`.
The bag is read ahead in a thread (:class:`~flexarm_ros.replay.prefetch.Prefetcher`).
"""

import math
import sys
import threading
import time

from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from flexarm_ros.bag import message_class, open_bag
from flexarm_ros.contract.codec import encode_clock
from flexarm_ros.replay.prefetch import Prefetcher
from flexarm_ros.replay.qos import publisher_qos, REPLAY_CLOCK_QOS
from flexarm_ros.replay.result import ReplayResult
from flexarm_ros.replay.topics import (
    CLOCK_TOPIC, parse_namespace, recorded_namespace, remap_topic, ReplayError, resolve_topics)

__all__ = ['DEFAULT_CLOCK_PERIOD', 'Replayer']

#: Intermediate ``/clock`` period while waiting for the next log time [s of bag time].
DEFAULT_CLOCK_PERIOD = 0.001
_NS_PER_S = 1_000_000_000
#: Longest single sleep while waiting, so that a stop request is seen quickly [s].
_MAX_SLEEP = 0.05
#: GIL switch interval while replaying [s] (Python's default is 5 ms): the
#: publishing thread gets the GIL back from the reading thread this quickly.
_SWITCH_INTERVAL = 0.0005


class _Stopped(Exception):
    """The stop callback asked the replay to end."""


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
                reader = Prefetcher(
                    lambda: self.reader.messages(topics=topics, start_ns=self.start_ns),
                    self.loop)
                for item in reader.items():
                    if item is Prefetcher.PASS_END:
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
        self.clock_publisher.publish(encode_clock(stamp))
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
