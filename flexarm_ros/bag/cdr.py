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


# A plan is a tuple of (attribute, kind, argument) per field of a message class,
# compiled once per class: the field type strings are parsed only once.
_PRIM, _STR, _SEQ_PRIM, _SEQ_STR, _SEQ_MSG, _ARR_PRIM, _ARR_STR, _ARR_MSG, _MSG = range(9)
_PLANS = {}


def _is_string(base):
    return base == 'string' or base.startswith('string<')


def _element_kind(base, prim, string, msg):
    if base in _PRIMITIVE:
        return prim, _PRIMITIVE[base]
    if _is_string(base):
        return string, None
    if base.startswith('wstring'):
        raise _Unsupported(base)
    return msg, None  # a nested message: its plan is compiled from the value's class


def _plan(cls):
    plan = _PLANS.get(cls)
    if plan is None:
        ops = []
        for name, field_type in cls.get_fields_and_field_types().items():
            if field_type.startswith('sequence<'):
                base = field_type[len('sequence<'):-1].split(',')[0].strip()
                kind, arg = _element_kind(base, _SEQ_PRIM, _SEQ_STR, _SEQ_MSG)
            elif field_type.endswith(']'):
                base = field_type[:field_type.index('[')]
                kind, arg = _element_kind(base, _ARR_PRIM, _ARR_STR, _ARR_MSG)
            else:
                kind, arg = _element_kind(field_type, _PRIM, _STR, _MSG)
            ops.append((name, kind, arg))
        plan = _PLANS[cls] = tuple(ops)
    return plan


def _align(offset, size):
    return (offset + size - 1) & ~(size - 1)


def _string(offset, value):
    offset = ((offset + 3) & ~3) + 4
    if isinstance(value, str):
        if value.isascii():
            return offset + len(value) + 1
        value = value.encode('utf-8')
    return offset + len(bytes(value)) + 1


def _message(offset, msg):
    plan = _plan(type(msg))
    if not plan:  # an empty message carries one uint8
        return offset + 1
    for name, kind, arg in plan:
        value = getattr(msg, name)
        if kind == _PRIM:
            offset = ((offset + arg - 1) & ~(arg - 1)) + arg
        elif kind == _SEQ_PRIM:
            offset = ((offset + 3) & ~3) + 4
            n = len(value)
            if n:
                offset = ((offset + arg - 1) & ~(arg - 1)) + arg * n
        elif kind == _STR:
            offset = _string(offset, value)
        elif kind == _MSG:
            offset = _message(offset, value)
        else:
            if kind in (_SEQ_STR, _SEQ_MSG):
                offset = ((offset + 3) & ~3) + 4
            if kind == _ARR_PRIM:
                if len(value):
                    offset = _align(offset, arg) + arg * len(value)
            elif kind in (_SEQ_STR, _ARR_STR):
                for item in value:
                    offset = _string(offset, item)
            else:
                for item in value:
                    offset = _message(offset, item)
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
