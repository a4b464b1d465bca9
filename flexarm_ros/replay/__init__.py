"""
Replay of a recorded bag onto the ROS graph with its original timing.

A :class:`Replayer` opens a bag (a bare ``.mcap`` file or a rosbag2
directory, through :func:`flexarm_ros.bag.open_bag`), creates one publisher
per replayed topic with the QoS the recording offered
(:func:`publisher_qos`), and republishes the recorded CDR bytes unchanged
(``Publisher.publish`` of ``bytes`` is rclpy's ``publish_raw``).

The parts: :mod:`~flexarm_ros.replay.topics` (what is replayed, under which
names), :mod:`~flexarm_ros.replay.qos` (what each publisher offers),
:mod:`~flexarm_ros.replay.prefetch` (reading ahead in a thread),
:mod:`~flexarm_ros.replay.replayer` (the schedule, the clock, the
publishing) and :mod:`~flexarm_ros.replay.result` (its counts and summary).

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

from flexarm_ros.replay.qos import (
    fallback_qos, MIN_RELIABLE_DEPTH, publisher_qos, REPLAY_CLOCK_QOS)
from flexarm_ros.replay.replayer import DEFAULT_CLOCK_PERIOD, Replayer
from flexarm_ros.replay.result import format_result, lateness_summary, ReplayResult
from flexarm_ros.replay.topics import (
    CLOCK_TOPIC, GLOBAL_TOPICS, normalize_namespace, parse_namespace, recorded_namespace,
    remap_topic, ReplayError, resolve_topics)

__all__ = [
    'CLOCK_TOPIC',
    'DEFAULT_CLOCK_PERIOD',
    'GLOBAL_TOPICS',
    'MIN_RELIABLE_DEPTH',
    'REPLAY_CLOCK_QOS',
    'ReplayError',
    'ReplayResult',
    'Replayer',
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
