"""
QoS profiles as rosbag2 stores them (``offered_qos_profiles``).

rosbag2 Jazzy (bag metadata version 9) writes a YAML sequence whose policies
are words (``keep_last``, ``reliable``, ...); Humble and Iron (version <= 8)
wrote the rmw enum integers. Both are read here. The Foxy-era "infinite"
durations of the DDS implementations are read as infinite, as rosbag2 does.
"""

from rclpy.duration import Duration, Infinite
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy)
import yaml

from flexarm_ros.bag.definitions import BagError
from flexarm_ros.core.yamlsafe import safe_load

__all__ = ['INFINITE_NS', 'qos_from_yaml', 'qos_to_dicts', 'qos_to_yaml']

INFINITE_NS = 2 ** 63 - 1
"""rclpy's infinite duration in nanoseconds (sec 9223372036, nsec 854775807)."""

_FOXY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF),
                  (INFINITE_NS // 10 ** 9, INFINITE_NS % 10 ** 9)}

_POLICIES = (
    ('history', HistoryPolicy),
    ('reliability', ReliabilityPolicy),
    ('durability', DurabilityPolicy),
    ('liveliness', LivelinessPolicy),
)
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')


def _word(policy):
    return policy.name.lower()


def _sec_nsec(duration):
    if isinstance(duration, Duration):
        ns = duration.nanoseconds
    else:
        ns = int(duration)
    return divmod(ns, 10 ** 9)


def qos_to_dicts(profiles):
    """
    Convert QoS profiles to the version-9 mappings of ``metadata.yaml``.

    Parameters
    ----------
    profiles : iterable of rclpy.qos.QoSProfile
        The offered profiles.

    Returns
    -------
    list of dict
        One mapping per profile, keys in rosbag2's order.

    """
    out = []
    for profile in profiles:
        item = {}
        for key, value in (
                ('history', _word(profile.history)),
                ('depth', int(profile.depth)),
                ('reliability', _word(profile.reliability)),
                ('durability', _word(profile.durability)),
                ('deadline', _sec_nsec(profile.deadline)),
                ('lifespan', _sec_nsec(profile.lifespan)),
                ('liveliness', _word(profile.liveliness)),
                ('liveliness_lease_duration', _sec_nsec(profile.liveliness_lease_duration)),
                ('avoid_ros_namespace_conventions',
                 bool(profile.avoid_ros_namespace_conventions))):
            if isinstance(value, tuple):
                value = {'sec': value[0], 'nsec': value[1]}
            item[key] = value
        out.append(item)
    return out


def qos_to_yaml(profiles):
    """
    Serialize QoS profiles in the Jazzy (version 9) string form.

    Parameters
    ----------
    profiles : iterable of rclpy.qos.QoSProfile
        The offered profiles (an empty iterable gives ``''``).

    Returns
    -------
    str
        The YAML sequence as rosbag2 writes it into the MCAP channel metadata
        (``offered_qos_profiles``), without a trailing newline.

    """
    lines = []
    for item in qos_to_dicts(profiles):
        first = True
        for key, value in item.items():
            prefix = '- ' if first else '  '
            first = False
            if isinstance(value, dict):
                lines.append(f'{prefix}{key}:')
                lines.append(f'    sec: {value["sec"]}')
                lines.append(f'    nsec: {value["nsec"]}')
            elif isinstance(value, bool):
                lines.append(f'{prefix}{key}: {"true" if value else "false"}')
            else:
                lines.append(f'{prefix}{key}: {value}')
    return '\n'.join(lines)


def _policy(enum, value, key):
    if isinstance(value, bool):
        raise BagError(f'QoS {key}: {value!r} is not a policy')
    if isinstance(value, int):
        try:
            return enum(value)
        except ValueError:
            return enum.UNKNOWN
    if isinstance(value, str):
        member = enum.__members__.get(value.strip().upper())
        return member if member is not None else enum.UNKNOWN
    raise BagError(f'QoS {key}: {value!r} is not a policy')


def _duration(value, key):
    if not isinstance(value, dict) or 'sec' not in value or 'nsec' not in value:
        raise BagError(f'QoS {key}: expected a mapping with sec and nsec, got {value!r}')
    try:
        sec, nsec = int(value['sec']), int(value['nsec'])
    except (TypeError, ValueError):
        raise BagError(f'QoS {key}: sec/nsec must be integers, got {value!r}') from None
    if (sec, nsec) in _FOXY_INFINITE:
        return Infinite
    return Duration(nanoseconds=min(sec * 10 ** 9 + nsec, INFINITE_NS))


def qos_from_yaml(text):
    """
    Parse ``offered_qos_profiles`` in the string (Jazzy) or integer form.

    Parameters
    ----------
    text : str or list
        The YAML text (``''`` gives ``[]``), or an already parsed sequence
        (as in a version-9 ``metadata.yaml``).

    Returns
    -------
    list of rclpy.qos.QoSProfile
        One profile per entry; unknown policy values become ``UNKNOWN``.

    Raises
    ------
    BagError
        If the text is not such a YAML sequence.

    """
    if isinstance(text, (bytes, bytearray)):
        text = text.decode('utf-8')
    if isinstance(text, str):
        if not text.strip():
            return []
        try:
            items = safe_load(text, source='offered_qos_profiles')
        except yaml.YAMLError as exc:
            raise BagError(f'offered_qos_profiles is not valid YAML: {exc}') from None
    else:
        items = text
    if items is None:
        return []
    if not isinstance(items, list):
        raise BagError(f'offered_qos_profiles: expected a YAML sequence, got {items!r}')
    profiles = []
    for item in items:
        if not isinstance(item, dict):
            raise BagError(f'offered_qos_profiles: expected mappings, got {item!r}')
        try:
            kwargs = {key: _policy(enum, item[key], key) for key, enum in _POLICIES}
            kwargs.update({key: _duration(item[key], key) for key in _DURATIONS})
            depth = int(item.get('depth', 0))
            avoid = item.get('avoid_ros_namespace_conventions', False)
        except KeyError as exc:
            raise BagError(f'offered_qos_profiles: missing key {exc}') from None
        except (TypeError, ValueError) as exc:
            raise BagError(f'offered_qos_profiles: {exc}') from None
        if isinstance(avoid, str):
            avoid = avoid.strip().lower() == 'true'
        profiles.append(QoSProfile(
            depth=depth, avoid_ros_namespace_conventions=bool(avoid), **kwargs))
    return profiles
