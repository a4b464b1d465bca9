"""
``markers``: the arm drawn for Foxglove and RViz, off the loop's critical path.

Publishes ``markers`` (``visualization_msgs/MarkerArray``,
:mod:`flexarm_ros.contract.markers`) in the fixed frame ``frame_id``
(default ``flexarm_base``): the true arm of ``sim/state``, the estimated arm
of ``estimated_state``, the reference of ``reference``, the colour of
``monitor/flag`` and the arrows of the collisions of ``sim/events`` that act
at the sample's time. It reads the viewer copies of the four per-sample
topics (``viz/state``, ``viz/estimated_state``, ``viz/reference``,
``viz/flag``: the first sample of each ``1 / viz_rate`` of sim time, which
their publishers send beside the full topics), so that the 1 kHz streams
are not delivered to this process.

Nothing waits for this node and nothing is dispatched to it per message: its
inputs are drained subscriptions (:mod:`flexarm_ros.nodes.drain`) of depth 1,
best effort (a reliable publisher serves them without acknowledgements), and
a wall timer at twice ``rate`` takes the newest message of each. A true
state is drawn once the estimate and the reference of its stamp are in (or
at the next tick, with the newest ones), when it is the first one seen of a
new period of ``1 / rate`` seconds of sim time: the markers come at ``rate``
(at most ``viz_rate``) per second of sim time in realtime, and at most ``2
rate`` per wall second when the loop runs faster (each showing the newest
sample). The flag shown is the newest received. Time that goes back (a
looping replay) starts the periods again. The array is published as serialized bytes
(:func:`~flexarm_ros.contract.markers.encode_marker_array`, a tenth of the
cost of building the rclpy message).
"""

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String, UInt8
from visualization_msgs.msg import MarkerArray

from flexarm_ros.bag.series import events_from_messages
from flexarm_ros.contract.codec import decode_uint8, MessageError
from flexarm_ros.contract.markers import encode_marker_array
from flexarm_ros.contract.topics import EVENTS_QOS, LAYOUTS, MARKERS_QOS, Topics
from flexarm_ros.core.geometry import arm_scene
from flexarm_ros.core.sampling import PeriodSampler
from flexarm_ros.nodes.common import (
    check_model, FlexarmNode, node_specs, run, steady_clock)
from flexarm_ros.nodes.drain import Drained, DrainedSubscriptions, take_all, take_latest

__all__ = ['INPUT_QOS', 'MarkersNode', 'main']

#: The inputs: only the newest message matters, best effort.
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT)
_WARN_THROTTLE = 5.0
#: Inputs other than the events (the viewer copies): key, type, topic.
_INPUTS = (('x', JointState, Topics.VIZ_STATE), ('xhat', JointState, Topics.VIZ_ESTIMATED_STATE),
           ('ref', JointState, Topics.VIZ_REFERENCE), ('flag', UInt8, Topics.VIZ_FLAG))


class MarkersNode(DrainedSubscriptions, FlexarmNode):
    """
    The arm's markers as a node.

    Parameters
    ----------
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    """

    def __init__(self, **kwargs):
        super().__init__('markers', 'markers', sim_time=False, **kwargs)
        values = self.declare_specs(node_specs('markers'))
        self.model = check_model(values)
        self.markers_publisher = self.create_publisher(MarkerArray, Topics.MARKERS, MARKERS_QOS)
        self.inputs = {
            name: (topic, self.create_subscription(msg_type, topic, Drained(), INPUT_QOS,
                                                   raw=True))
            for name, msg_type, topic in _INPUTS}
        self.events_subscription = self.create_subscription(
            String, Topics.EVENTS, Drained(), EVENTS_QOS, raw=True)
        self.latest = {'x': None, 'xhat': None, 'ref': None, 'flag': None}
        #: Stamp [ns] of the newest true state, estimate and reference taken.
        self.stamps = {'x': None, 'xhat': None, 'ref': None}
        self.payloads = []
        self.events = []
        self.published = 0
        self.rejected = 0
        self._sampler = PeriodSampler()
        self._drawn = None
        self._waited = None
        self.timer = self._make_timer()
        self.enable_parameter_validation()

    def _make_timer(self):
        return self.create_timer(0.5 / self.param_values['rate'], self.timer_callback,
                                 clock=steady_clock())

    def apply_parameters(self, changed):
        """Take a new ``rate`` into use at once (``frame_id``: from the next markers)."""
        if 'rate' in changed:
            self.destroy_timer(self.timer)
            self.timer = self._make_timer()

    def _take(self):
        """Take the newest message of each input (and the events)."""
        for name, (topic, sub) in self.inputs.items():
            data = take_latest(sub)
            if data is None:
                continue
            try:
                if name == 'flag':
                    self.latest[name] = decode_uint8(data)
                    continue
                ns, values = LAYOUTS[topic].decode(data)
            except MessageError as exc:
                self.rejected += 1
                self.log_throttled('warning', f'{sub.topic_name} message rejected: {exc}',
                                   _WARN_THROTTLE)
                continue
            self.latest[name] = values
            self.stamps[name] = ns
        payloads = [deserialize_message(data, String).data
                    for data in take_all(self.events_subscription)]
        if payloads:
            self.payloads += payloads
            notes = []
            self.events = events_from_messages(self.payloads, notes)
            for note in notes:
                self.log_throttled('warning', note, _WARN_THROTTLE)

    def _ready(self):
        """
        Return the stamp of the true state to draw now, or None.

        A true state not drawn yet is ready once the estimate and the
        reference of its stamp (or later ones) are in, or at the tick after
        the one it came at.
        """
        ns = self.stamps['x']
        if ns is None or ns == self._drawn:
            return None
        if self._waited != ns and any(self.stamps[key] is None or self.stamps[key] < ns
                                      for key in ('xhat', 'ref')):
            self._waited = ns
            return None
        self._drawn = ns
        return ns

    def timer_callback(self):
        """Draw the newest true state if it is ready and starts a new period of sim time."""
        self._take()
        ns = self._ready()
        if ns is None or not self._sampler.due(ns, self.param_values['rate']):
            return
        t = ns / 1e9
        scene = arm_scene(t, self.latest['x'], self.model, self.latest['xhat'],
                          self.latest['ref'], self.latest['flag'], self.events)
        force_ids = [i for i, ev in enumerate(self.events) if hasattr(ev, 'link')]
        self.markers_publisher.publish(encode_marker_array(scene, ns, t, force_ids,
                                                           self.param_values['frame_id']))
        self.published += 1


def main(args=None):
    """Run the markers node (``ros2 run flexarm_ros markers``)."""
    return run(MarkersNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
