"""
Which topics a replay publishes, and under which names.

``topics`` selects what is replayed: absolute names as recorded, or names
relative to the recorded namespace (``encoders`` is ``/flexarm/encoders``
for a bag of the ``/flexarm`` arm; the recorded namespace comes from the
bag's ``flexarm`` metadata, else from the topic names,
:func:`recorded_namespace`). ``namespace`` remaps that prefix (``'/arm2'``,
or ``'/flexarm:=/arm2'`` to name the recorded one, :func:`parse_namespace`);
``/clock`` and ``/diagnostics`` stay global (:data:`GLOBAL_TOPICS`).
"""

from flexarm_ros.contract.topics import ros_namespace, Topics

__all__ = [
    'CLOCK_TOPIC',
    'GLOBAL_TOPICS',
    'ReplayError',
    'normalize_namespace',
    'parse_namespace',
    'recorded_namespace',
    'remap_topic',
    'resolve_topics',
]

CLOCK_TOPIC = Topics.CLOCK
#: Topics that stay global: never under a namespace, never remapped.
GLOBAL_TOPICS = (Topics.CLOCK, Topics.DIAGNOSTICS, '/rosout', '/parameter_events',
                 '/tf', '/tf_static')


class ReplayError(ValueError):
    """A replay request that cannot be honoured (unknown topic, bad rate, namespace...)."""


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
