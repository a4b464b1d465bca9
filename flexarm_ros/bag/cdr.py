"""
Exact CDR sizes of rclpy messages, and serialization without trailing bytes.

``rclpy.serialization.serialize_message`` (rmw_fastrtps, Jazzy) can return a
buffer longer than the CDR encoding: a ``sensor_msgs/JointState`` with an empty
``effort`` comes back 8 bytes long with uninitialized trailing bytes, while the
same message received over DDS is exact. ``rosbags`` refuses such data ("CDR
message size mismatch"). :func:`serialize` cuts the buffer to the size that
:func:`cdr_size` computes from the message's fields (plain CDR, little endian:
a 4-byte encapsulation header, every primitive aligned to its size relative to
the end of the header, strings and sequences with a 4-byte length, strings
with their terminating NUL; an empty sequence has no alignment padding after
its length).
"""

from rclpy.serialization import serialize_message

__all__ = ['cdr_size', 'serialize']

_PRIMITIVE = {
    'boolean': 1, 'octet': 1, 'char': 1, 'int8': 1, 'uint8': 1, 'byte': 1,
    'int16': 2, 'uint16': 2,
    'int32': 4, 'uint32': 4, 'float': 4,
    'int64': 8, 'uint64': 8, 'double': 8,
}
_HEADER = 4


class _Unsupported(Exception):
    """A field type whose size is not computed here (e.g. ``wstring``)."""


def _align(offset, size):
    return (offset + size - 1) & ~(size - 1)


def _string(offset, value):
    offset = _align(offset, 4) + 4
    data = value.encode('utf-8') if isinstance(value, str) else bytes(value)
    return offset + len(data) + 1


def _elements(offset, base, values):
    """Size after the elements ``values`` of type ``base`` (no length prefix)."""
    if base in _PRIMITIVE:
        n = len(values)
        if n:
            size = _PRIMITIVE[base]
            offset = _align(offset, size) + size * n
        return offset
    if base == 'string' or base.startswith('string<'):
        for value in values:
            offset = _string(offset, value)
        return offset
    if base.startswith('wstring'):
        raise _Unsupported(base)
    for value in values:
        offset = _message(offset, value)
    return offset


def _field(offset, field_type, value):
    if field_type.startswith('sequence<'):
        base = field_type[len('sequence<'):-1].split(',')[0].strip()
        offset = _align(offset, 4) + 4
        return _elements(offset, base, value)
    if field_type.endswith(']'):
        base = field_type[:field_type.index('[')]
        return _elements(offset, base, value)
    if field_type in _PRIMITIVE:
        size = _PRIMITIVE[field_type]
        return _align(offset, size) + size
    if field_type == 'string' or field_type.startswith('string<'):
        return _string(offset, value)
    if field_type.startswith('wstring'):
        raise _Unsupported(field_type)
    return _message(offset, value)


def _message(offset, msg):
    fields = msg.get_fields_and_field_types()
    if not fields:  # an empty message carries one uint8
        return offset + 1
    for name, field_type in fields.items():
        offset = _field(offset, field_type, getattr(msg, name))
    return offset


def cdr_size(msg):
    """
    Return the exact CDR size in bytes of ``msg``, encapsulation header included.

    Parameters
    ----------
    msg : object
        An rclpy message.

    Returns
    -------
    int or None
        The size, or None for a type with ``wstring`` fields (not computed).

    """
    try:
        return _HEADER + _message(0, msg)
    except _Unsupported:
        return None


def serialize(msg):
    """
    Serialize ``msg`` with rclpy and cut any bytes beyond its CDR encoding.

    Parameters
    ----------
    msg : object
        An rclpy message.

    Returns
    -------
    bytes
        The CDR bytes, as a DDS subscriber would receive them.

    """
    data = serialize_message(msg)
    size = cdr_size(msg)
    if size is not None and size < len(data):
        return data[:size]
    return data
