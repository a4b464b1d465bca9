"""
Byte layouts of the graph's messages: CDR encode and decode without rclpy.

The hot paths of the nodes publish and take serialized messages
(``Publisher.publish(bytes)`` and raw subscriptions): building, serializing
and deserializing rclpy messages costs tens of microseconds per message, a
template refilled with :mod:`struct` about one. The bytes are those a DDS
subscriber receives for the same message: plain CDR, a 4-byte encapsulation
header, every primitive aligned to its size relative to the end of that
header, padding zeroed.

A :class:`JointStateLayout` is one shape of ``sensor_msgs/JointState``:
fixed names and array lengths (the graph's encoders, torques, states...).
:meth:`JointStateLayout.decode` takes any valid JointState on the fast path
when it has exactly the layout's bytes around the numbers, and otherwise
parses it in full (either endianness, names in any order or none, other
arrays ignored), so that a user's own publisher is accepted as it was with
rclpy messages. A message that does not fit raises :class:`MessageError`
(a ``ValueError``) whose text names the problem, quoted to a bounded length.
"""

import math
import struct

__all__ = [
    'CDR_HEADER',
    'JointStateLayout',
    'MessageError',
    'decode_clock',
    'decode_float64',
    'decode_stamp',
    'decode_uint8',
    'encode_clock',
    'encode_float64',
    'encode_uint8',
    'parse_joint_state',
]

#: Encapsulation header of little-endian plain CDR.
CDR_HEADER = b'\x00\x01\x00\x00'
_HEADER = 4
_NS_PER_S = 1_000_000_000
_LE_STAMP = struct.Struct('<iI')
_BE_STAMP = struct.Struct('>iI')
_FLOAT64 = struct.Struct('<4sd')
_UINT8 = struct.Struct('<4sB')
_CLOCK = struct.Struct('<4siI')
_FIELDS = ('position', 'velocity', 'effort')
_isfinite = math.isfinite
#: Longest list of joint names or values quoted in an error.
_QUOTE = 8


class MessageError(ValueError):
    """A message that does not have the layout the graph expects."""


def _quote(values):
    values = list(values)
    text = ', '.join(repr(v) for v in values[:_QUOTE])
    return f'[{text}{", ..." if len(values) > _QUOTE else ""}]'


def _check_finite(values):
    for value in values:
        if not _isfinite(value):
            raise MessageError(f'values must be finite, got {_quote(values)}')


def _endian(data):
    if len(data) < _HEADER or data[0] != 0 or data[1] not in (0, 1):
        raise MessageError(f'not a plain CDR message ({len(data)} bytes)')
    return '<' if data[1] == 1 else '>'


def decode_stamp(data):
    """
    Stamp [ns] of a message whose first field is a ``Header`` or a ``Time``.

    Raises
    ------
    MessageError
        If the bytes are too short or not plain CDR.

    """
    end = _endian(data)
    if len(data) < 12:
        raise MessageError(f'too short for a stamp ({len(data)} bytes)')
    sec, nanosec = (_LE_STAMP if end == '<' else _BE_STAMP).unpack_from(data, _HEADER)
    return sec * _NS_PER_S + nanosec


class _Reader:
    """Sequential reader of CDR bytes with bounds checks."""

    __slots__ = ('data', 'end', 'offset')

    def __init__(self, data):
        self.end = _endian(data)
        self.data = data
        self.offset = _HEADER

    def align(self, size):
        rel = self.offset - _HEADER
        self.offset = _HEADER + ((rel + size - 1) & ~(size - 1))

    def unpack(self, fmt, size, align):
        self.align(align)
        if self.offset + size > len(self.data):
            raise MessageError(f'truncated message ({len(self.data)} bytes)')
        value = struct.unpack_from(self.end + fmt, self.data, self.offset)
        self.offset += size
        return value

    def count(self):
        (n,) = self.unpack('I', 4, 4)
        if n > len(self.data):
            raise MessageError(f'sequence length {n} exceeds the message')
        return n

    def string(self):
        n = self.count()
        if n == 0 or self.offset + n > len(self.data):
            raise MessageError('malformed string')
        raw = bytes(self.data[self.offset:self.offset + n - 1])
        self.offset += n
        try:
            return raw.decode('utf-8')
        except UnicodeDecodeError:
            raise MessageError('string is not UTF-8') from None

    def doubles(self):
        n = self.count()
        if not n:
            return ()
        return self.unpack(f'{n}d', 8 * n, 8)


def parse_joint_state(data):
    """
    Parse the CDR bytes of any ``sensor_msgs/JointState``.

    Parameters
    ----------
    data : bytes
        Serialized message (either endianness).

    Returns
    -------
    tuple
        ``(stamp_ns, frame_id, names, position, velocity, effort)``, the
        arrays as tuples of float.

    Raises
    ------
    MessageError
        If the bytes are not a JointState.

    """
    reader = _Reader(data)
    sec, nanosec = reader.unpack('iI', 8, 4)
    frame_id = reader.string()
    names = tuple(reader.string() for _ in range(reader.count()))
    arrays = tuple(reader.doubles() for _ in _FIELDS)
    return (sec * _NS_PER_S + nanosec, frame_id, names) + arrays


class JointStateLayout:
    """
    One shape of ``sensor_msgs/JointState``: fixed names and array lengths.

    Parameters
    ----------
    names : sequence of str
        ``name``.
    position, velocity, effort : int
        Lengths of the three arrays (0: empty, and ignored when decoding).

    Attributes
    ----------
    size : int
        Bytes of an encoded message.
    count : int
        Number of values (position, then velocity, then effort).

    """

    def __init__(self, names, position=0, velocity=0, effort=0):
        self.names = tuple(names)
        self.lengths = (int(position), int(velocity), int(effort))
        buf = bytearray(CDR_HEADER)
        buf += bytes(8)  # stamp
        buf += struct.pack('<I', 1) + b'\x00'  # frame_id ''

        def pad(size):
            buf.extend(bytes((-(len(buf) - _HEADER)) % size))

        pad(4)
        buf += struct.pack('<I', len(self.names))
        for name in self.names:
            pad(4)
            text = name.encode('utf-8') + b'\x00'
            buf += struct.pack('<I', len(text)) + text
        slots = []
        start = 0
        for n in self.lengths:
            pad(4)
            buf += struct.pack('<I', n)
            if n:
                pad(8)
                slots.append((len(buf), struct.Struct(f'<{n}d'), start, start + n))
                buf += bytes(8 * n)
                start += n
        self.count = start
        self.size = len(buf)
        self.template = bytes(buf)
        self._slots = tuple(slots)
        self._buf = bytearray(self.template)
        self._used = tuple(i for i, n in enumerate(self.lengths) if n)
        # the whole message as one struct: stamp, then the fixed bytes (frame_id,
        # names, counts, padding) between the blocks of values, compared on decode
        fmt, pos, fixed, picks = ['<4xiI'], 12, [], []
        index = 2
        for offset, packer, _, _ in slots:
            fmt.append(f'{offset - pos}s')
            fixed.append((index, self.template[pos:offset]))
            n = (packer.size // 8)
            fmt.append(f'{n}d')
            picks.append((index + 1, index + 1 + n))
            index += 1 + n
            pos = offset + packer.size
        fmt.append(f'{self.size - pos}s')
        fixed.append((index, self.template[pos:]))
        self._whole = struct.Struct(''.join(fmt))
        self._fixed_parts = tuple(fixed)
        self._picks = tuple(picks)
        if len(picks) == 1:
            self._lo, self._hi = picks[0]
        else:
            self._lo = None
        # where each used array lies in the decoded values
        self._ranges = {}
        start = 0
        for i, n in enumerate(self.lengths):
            if n:
                self._ranges[_FIELDS[i]] = (start, start + n)
                start += n

    def encode(self, ns, values):
        """
        Return the CDR bytes of the message stamped ``ns`` with ``values``.

        Parameters
        ----------
        ns : int
            ``header.stamp`` [ns], non-negative.
        values : sequence of float
            :attr:`count` numbers: position, then velocity, then effort.

        Returns
        -------
        bytes

        """
        buf = self._buf
        _LE_STAMP.pack_into(buf, _HEADER, ns // _NS_PER_S, ns % _NS_PER_S)
        for offset, packer, lo, hi in self._slots:
            packer.pack_into(buf, offset, *values[lo:hi])
        return bytes(buf)

    def decode(self, data, field=None):
        """
        Stamp and values of a JointState of this shape.

        Parameters
        ----------
        data : bytes
            Serialized message. Names may be in any order (the values are
            reordered to :attr:`names`) or absent (taken in order).
        field : {'position', 'velocity', 'effort'}, optional
            Return (and require) only this array; the others may then have
            any length.

        Returns
        -------
        tuple
            ``(stamp_ns, values)``, values a tuple of :attr:`count` finite floats.

        Raises
        ------
        MessageError
            On other names, wrong array lengths or a non-finite value.

        """
        if len(data) == self.size and data[1] == 1:
            parts = self._whole.unpack_from(data)
            for index, expected in self._fixed_parts:
                if parts[index] != expected:
                    break
            else:
                if self._lo is not None:
                    values = parts[self._lo:self._hi]
                else:
                    values = ()
                    for lo, hi in self._picks:
                        values += parts[lo:hi]
                if field is not None:
                    lo, hi = self._ranges[field]
                    values = values[lo:hi]
                if not _isfinite(sum(values)):
                    _check_finite(values)
                return parts[0] * _NS_PER_S + parts[1], values
        sec, nanosec, values = self._decode_any(data, field)
        _check_finite(values)
        return sec * _NS_PER_S + nanosec, values

    def _decode_any(self, data, field=None):
        ns, _, names, *arrays = parse_joint_state(data)
        expected = self.names
        order = None
        if names and names != expected:
            if len(names) != len(expected) or sorted(names) != sorted(expected):
                raise MessageError(f'name: expected {list(expected)} (any order), got '
                                   f'{_quote(names)}')
            order = [names.index(name) for name in expected]
        values = ()
        for i in self._used if field is None else (_FIELDS.index(field),):
            array = arrays[i]
            if len(array) != self.lengths[i]:
                raise MessageError(f'{_FIELDS[i]}: expected {self.lengths[i]} values, got '
                                   f'{len(array)}')
            if order is not None:
                array = tuple(array[j] for j in order)
            values += tuple(array)
        return ns // _NS_PER_S, ns % _NS_PER_S, values


def encode_float64(value):
    """CDR bytes of ``std_msgs/Float64``."""
    return _FLOAT64.pack(CDR_HEADER, value)


def decode_float64(data):
    """Value of a ``std_msgs/Float64`` (raises :class:`MessageError`)."""
    end = _endian(data)
    if len(data) < 12:
        raise MessageError(f'too short for a Float64 ({len(data)} bytes)')
    return struct.unpack_from(end + 'd', data, _HEADER)[0]


def encode_uint8(value):
    """CDR bytes of ``std_msgs/UInt8``."""
    return _UINT8.pack(CDR_HEADER, value)


def decode_uint8(data):
    """Value of a ``std_msgs/UInt8`` (raises :class:`MessageError`)."""
    _endian(data)
    if len(data) < 5:
        raise MessageError(f'too short for a UInt8 ({len(data)} bytes)')
    return data[_HEADER]


def encode_clock(ns):
    """CDR bytes of ``rosgraph_msgs/Clock`` at ``ns`` [ns]."""
    return _CLOCK.pack(CDR_HEADER, ns // _NS_PER_S, ns % _NS_PER_S)


def decode_clock(data):
    """Time [ns] of a ``rosgraph_msgs/Clock`` (raises :class:`MessageError`)."""
    return decode_stamp(data)
