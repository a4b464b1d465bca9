"""
The QoS a replay offers: what the recorded publishers offered, adapted as ``ros2 bag play`` does.

Each publisher offers the QoS its recorded publishers offered
(:func:`publisher_qos`; the node graph's contract QoS when the bag has
none, :func:`fallback_qos`); a reliable, volatile one keeps at least
:data:`MIN_RELIABLE_DEPTH` samples, so that a burst is not overwritten
before its subscribers acknowledge it. The synthesized ``/clock`` offers
:data:`REPLAY_CLOCK_QOS`.
"""

from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy)

from flexarm_ros.contract.topics import (
    CLOCK_QOS, COMMAND_QOS, EVENTS_QOS, ISOLATION_QOS, SENSOR_QOS, Topics)

__all__ = ['MIN_RELIABLE_DEPTH', 'REPLAY_CLOCK_QOS', 'fallback_qos', 'publisher_qos']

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
                  Topics.ESTIMATED_STATE, Topics.ESTIMATED_ENCODERS, Topics.SIM_STATE,
                  Topics.VIZ_STATE, Topics.VIZ_ESTIMATED_STATE)

#: Contract QoS of the other topics that are not reliable, volatile, keep last 10.
_OWN_QOS = {Topics.EVENTS: EVENTS_QOS, Topics.ISOLATION: ISOLATION_QOS}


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
        streams, the events profile for ``sim/events``, the isolation profile
        (transient local: a late joiner gets the latest decisions) for
        ``monitor/isolation``, the clock profile for ``/clock``, reliable keep
        last 10 otherwise.

    """
    if topic == Topics.CLOCK:
        return CLOCK_QOS
    rel = topic
    if namespace is not None and topic.startswith(namespace + '/'):
        rel = topic[len(namespace) + 1:]
    else:
        rel = topic.lstrip('/')
        rel = next((r for r in _SENSOR_TOPICS + tuple(_OWN_QOS) if rel.endswith('/' + r)),
                   rel)
    if rel in _SENSOR_TOPICS:
        return SENSOR_QOS
    return _OWN_QOS.get(rel, COMMAND_QOS)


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
