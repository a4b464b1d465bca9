"""
The arm as ``visualization_msgs/MarkerArray`` for Foxglove and RViz.

:func:`marker_array` turns an :class:`~flexarm_ros.core.geometry.ArmScene`
into the message the ``markers`` node publishes and ``flexarm-sim --record``
writes on ``markers``, in the fixed frame :data:`FRAME_ID` (the arm's base,
x to the right, y up, the arm in the plane z = 0; lengths in metres).
Marker namespaces and ids are fixed, so a viewer replaces each marker in place:

``true``       0 link 1 (dark grey line), 1 the deformed forearm (line in
               the flag's colour), 2 the tip (sphere), 3 the elbow (sphere)
``estimate``   0 the estimated arm (translucent blue line), 1 its tip
``reference``  0 the rigid arm at the reference angles (thin orange line)
``force``      one arrow per collision event (id: the event's index), drawn
               while it acts, pointing along the force to its point of
               application (length :data:`FORCE_SCALE` m per N); deleted
               (``DELETE``) otherwise
``flag``       0 a text with the time and the flag

An estimate or reference that is unknown deletes its markers.
:func:`marker_specs` lists the markers of a sample; :func:`marker_array`
builds the message of them and :func:`encode_marker_array` its serialized
bytes (the same bytes, without rclpy messages: what the node publishes).
"""

import collections
import struct

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
import numpy as np
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from flexarm_ros.contract.codec import CDR_HEADER
from flexarm_ros.contract.diagnostics import FLAG_STATUS
from flexarm_ros.core.geometry import FORCE_SCALE
from flexarm_ros.schema import setting

__all__ = ['FORCE_SCALE', 'FRAME_ID', 'MARKERS_RATE', 'MARKER_TYPE', 'MarkerSpec',
           'encode_marker_array', 'marker_array', 'marker_specs']

#: Fixed frame of the markers: the base of the arm (the markers node's ``frame_id``).
FRAME_ID = setting('frame_id').default
#: Default rate of the markers [per second of sim time] (the markers node's ``rate``).
MARKERS_RATE = setting('rate').default
#: Type name of the ``markers`` topic.
MARKER_TYPE = 'visualization_msgs/msg/MarkerArray'

_LINK1 = (0.25, 0.25, 0.25, 1.0)
_ESTIMATE = (0.12, 0.47, 0.71, 0.45)
_REFERENCE = (1.0, 0.5, 0.05, 0.7)
_FORCE = (1.0, 0.55, 0.0, 1.0)
_WIDTH = 0.02
_NO_POINTS = np.zeros((0, 2))

#: One marker to draw: namespace, id, type, action, colour (RGBA or None),
#: points (n x 2), scale, position (x, y) and text.
MarkerSpec = collections.namedtuple(
    'MarkerSpec', 'ns id type action color points scale position text')


def _add(ns, mid, kind, color=None, points=None, scale=(_WIDTH, _WIDTH, _WIDTH),
         position=(0.0, 0.0), text=''):
    xy = _NO_POINTS if points is None else np.asarray(points, dtype=float).reshape(-1, 2)
    return MarkerSpec(ns, int(mid), kind, Marker.ADD, color, xy,
                      tuple(float(v) for v in scale), (float(position[0]), float(position[1])),
                      text)


def _delete(ns, mid):
    return MarkerSpec(ns, int(mid), 0, Marker.DELETE, None, _NO_POINTS, (0.0, 0.0, 0.0),
                      (0.0, 0.0), '')


def marker_specs(scene, t, force_ids=()):
    """
    List the markers of one sample, in the order of the ``MarkerArray``.

    Parameters
    ----------
    scene : flexarm_ros.core.geometry.ArmScene
        What to draw (:func:`~flexarm_ros.core.geometry.arm_scene`).
    t : float
        The sample's time [s], for the text.
    force_ids : iterable of int
        Indices of every collision event of the run: those not in
        ``scene.forces`` get a ``DELETE``.

    Returns
    -------
    list of MarkerSpec

    """
    arm = scene.true
    out = [_add('true', 0, Marker.LINE_STRIP, _LINK1, arm[:2], (1.5 * _WIDTH, 0.0, 0.0)),
           _add('true', 1, Marker.LINE_STRIP, scene.color, arm[1:], (_WIDTH, 0.0, 0.0)),
           _add('true', 2, Marker.SPHERE, scene.color, position=arm[-1],
                scale=(0.05, 0.05, 0.05)),
           _add('true', 3, Marker.SPHERE, _LINK1, position=arm[1], scale=(0.04, 0.04, 0.04))]
    if scene.estimate is None:
        out += [_delete('estimate', 0), _delete('estimate', 1)]
    else:
        out += [_add('estimate', 0, Marker.LINE_STRIP, _ESTIMATE, scene.estimate,
                     (_WIDTH, 0.0, 0.0)),
                _add('estimate', 1, Marker.SPHERE, _ESTIMATE, position=scene.estimate[-1],
                     scale=(0.05, 0.05, 0.05))]
    if scene.reference is None:
        out.append(_delete('reference', 0))
    else:
        out.append(_add('reference', 0, Marker.LINE_STRIP, _REFERENCE, scene.reference,
                        (0.5 * _WIDTH, 0.0, 0.0)))
    active = set()
    for index, point, force in scene.forces:
        active.add(index)
        tail = point - FORCE_SCALE * force
        out.append(_add('force', index, Marker.ARROW, _FORCE, (tail, point),
                        (0.015, 0.035, 0.04)))
    out += [_delete('force', i) for i in force_ids if i not in active]
    label = 'flag ?' if scene.flag is None else \
        f'flag {scene.flag}: {FLAG_STATUS.get(scene.flag, (0, "unknown"))[1]}'
    out.append(_add('flag', 0, Marker.TEXT_VIEW_FACING, scene.color, scale=(0.0, 0.0, 0.06),
                    position=(0.0, 1.1), text=f't = {t:.3f} s   {label}'))
    return out


def _message(header, spec):
    if spec.action == Marker.DELETE:
        return Marker(header=header, ns=spec.ns, id=spec.id, action=Marker.DELETE)
    m = Marker(header=header, ns=spec.ns, id=spec.id, type=spec.type, action=spec.action,
               lifetime=Duration(), text=spec.text)
    m.pose.orientation.w = 1.0
    m.pose.position.x, m.pose.position.y = spec.position
    m.scale.x, m.scale.y, m.scale.z = spec.scale
    if spec.color is not None:
        r, g, b, a = (float(v) for v in spec.color)
        m.color = ColorRGBA(r=r, g=g, b=b, a=a)
    m.points = [Point(x=float(px), y=float(py), z=0.0) for px, py in spec.points]
    return m


def marker_array(scene, stamp, t, force_ids=(), frame_id=FRAME_ID):
    """
    Build the ``MarkerArray`` of one sample.

    Parameters
    ----------
    scene : flexarm_ros.core.geometry.ArmScene
        What to draw (:func:`~flexarm_ros.core.geometry.arm_scene`).
    stamp : builtin_interfaces.msg.Time
        The sample's stamp (every marker's ``header.stamp``).
    t : float
        The sample's time [s], for the text.
    force_ids : iterable of int
        Indices of every collision event of the run: those not in
        ``scene.forces`` get a ``DELETE``.
    frame_id : str
        The fixed frame.

    Returns
    -------
    visualization_msgs.msg.MarkerArray

    """
    header = Header(stamp=stamp, frame_id=frame_id)
    return MarkerArray(markers=[_message(header, spec)
                                for spec in marker_specs(scene, t, force_ids)])


class _Writer:
    """Plain little-endian CDR, aligned relative to the end of the encapsulation header."""

    __slots__ = ('parts', 'size')

    def __init__(self):
        self.parts = [CDR_HEADER]
        self.size = 0

    def put(self, data, align=1):
        pad = -self.size % align
        self.parts.append(b'\x00' * pad + data if pad else data)
        self.size += pad + len(data)

    def string(self, text):
        raw = text.encode('utf-8') + b'\x00'
        self.put(_UINT32.pack(len(raw)) + raw, 4)


def _empty_strings(n):
    """``n`` empty strings in a row, the first at an offset that is a multiple of 4."""
    return b'\x00\x00\x00'.join([b'\x01\x00\x00\x00\x00'] * n)


_UINT32 = struct.Struct('<I')
_INTS = struct.Struct('<iii')
_STAMP = struct.Struct('<iI')
#: pose, scale, colour, lifetime, frame_locked, padding, the number of points
_BODY = struct.Struct('<10d4fiI?3xI')
#: after the points: colors, texture_resource, texture (header, format, data), uv_coordinates
_AFTER_POINTS = (_UINT32.pack(0) + _empty_strings(1) + b'\x00\x00\x00' + bytes(8)
                 + _empty_strings(2) + b'\x00\x00\x00' + bytes(8))
#: after the text: mesh_resource, mesh_file (filename, data), mesh_use_embedded_materials
_AFTER_TEXT = _empty_strings(2) + b'\x00\x00\x00' + bytes(5)


def encode_marker_array(scene, stamp_ns, t, force_ids=(), frame_id=FRAME_ID):
    """
    Serialize the ``MarkerArray`` of one sample without building rclpy messages.

    The bytes are those of ``serialize_message(marker_array(...))`` (the
    same arguments, the stamp in ns), built about ten times faster: what the
    ``markers`` node publishes (``Publisher.publish(bytes)``).

    Parameters
    ----------
    scene : flexarm_ros.core.geometry.ArmScene
        What to draw.
    stamp_ns : int
        The sample's stamp [ns] (every marker's ``header.stamp``).
    t : float
        The sample's time [s], for the text.
    force_ids : iterable of int
        Indices of every collision event of the run (see :func:`marker_array`).
    frame_id : str
        The fixed frame.

    Returns
    -------
    bytes

    """
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    specs = marker_specs(scene, t, force_ids)
    w = _Writer()
    w.put(_UINT32.pack(len(specs)), 4)
    head = _STAMP.pack(sec, nanosec)
    frame = frame_id.encode('utf-8') + b'\x00'
    head += _UINT32.pack(len(frame)) + frame
    for spec in specs:
        w.put(head, 4)
        w.string(spec.ns)
        w.put(_INTS.pack(spec.id, spec.type, spec.action), 4)
        color = spec.color if spec.color is not None else (0.0, 0.0, 0.0, 0.0)
        w.put(_BODY.pack(*spec.position, 0.0, 0.0, 0.0, 0.0, 1.0, *spec.scale,
                         *(float(v) for v in color), 0, 0, False, len(spec.points)), 8)
        if len(spec.points):
            xyz = np.zeros((len(spec.points), 3), dtype='<f8')
            xyz[:, :2] = spec.points
            w.put(xyz.tobytes())
        w.put(_AFTER_POINTS)
        w.string(spec.text)
        w.put(_AFTER_TEXT, 4)
    return b''.join(w.parts)
