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
"""

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from flexarm_ros.contract.diagnostics import FLAG_STATUS
from flexarm_ros.core.geometry import FORCE_SCALE
from flexarm_ros.schema import setting

__all__ = ['FORCE_SCALE', 'FRAME_ID', 'MARKERS_RATE', 'MARKER_TYPE', 'marker_array']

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


def _color(rgba):
    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def _points(xy):
    return [Point(x=float(px), y=float(py), z=0.0) for px, py in xy]


def _marker(header, ns, mid, kind, color=None, points=None, scale=(_WIDTH, _WIDTH, _WIDTH),
            position=None, text=''):
    m = Marker(header=header, ns=ns, id=int(mid), type=kind, action=Marker.ADD,
               lifetime=Duration())
    m.pose.orientation.w = 1.0
    if position is not None:
        m.pose.position.x, m.pose.position.y = float(position[0]), float(position[1])
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in scale)
    if color is not None:
        m.color = _color(color)
    if points is not None:
        m.points = _points(points)
    m.text = text
    return m


def _delete(header, ns, mid):
    return Marker(header=header, ns=ns, id=int(mid), action=Marker.DELETE)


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
    out = []
    arm = scene.true
    out.append(_marker(header, 'true', 0, Marker.LINE_STRIP, _LINK1, arm[:2],
                       (1.5 * _WIDTH, 0.0, 0.0)))
    out.append(_marker(header, 'true', 1, Marker.LINE_STRIP, scene.color, arm[1:],
                       (_WIDTH, 0.0, 0.0)))
    out.append(_marker(header, 'true', 2, Marker.SPHERE, scene.color, position=arm[-1],
                       scale=(0.05, 0.05, 0.05)))
    out.append(_marker(header, 'true', 3, Marker.SPHERE, _LINK1, position=arm[1],
                       scale=(0.04, 0.04, 0.04)))
    if scene.estimate is None:
        out += [_delete(header, 'estimate', 0), _delete(header, 'estimate', 1)]
    else:
        out.append(_marker(header, 'estimate', 0, Marker.LINE_STRIP, _ESTIMATE, scene.estimate,
                           (_WIDTH, 0.0, 0.0)))
        out.append(_marker(header, 'estimate', 1, Marker.SPHERE, _ESTIMATE,
                           position=scene.estimate[-1], scale=(0.05, 0.05, 0.05)))
    if scene.reference is None:
        out.append(_delete(header, 'reference', 0))
    else:
        out.append(_marker(header, 'reference', 0, Marker.LINE_STRIP, _REFERENCE,
                           scene.reference, (0.5 * _WIDTH, 0.0, 0.0)))
    active = set()
    for index, point, force in scene.forces:
        active.add(index)
        tail = point - FORCE_SCALE * force
        out.append(_marker(header, 'force', index, Marker.ARROW, _FORCE, (tail, point),
                           (0.015, 0.035, 0.04)))
    out += [_delete(header, 'force', i) for i in force_ids if i not in active]
    label = 'flag ?' if scene.flag is None else \
        f'flag {scene.flag}: {FLAG_STATUS.get(scene.flag, (0, "unknown"))[1]}'
    out.append(_marker(header, 'flag', 0, Marker.TEXT_VIEW_FACING, scene.color,
                       scale=(0.0, 0.0, 0.06), position=(0.0, 1.1),
                       text=f't = {t:.3f} s   {label}'))
    return MarkerArray(markers=out)
