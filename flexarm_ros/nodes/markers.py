"""
``markers``: the arm drawn for Foxglove and RViz, off the loop's critical path.

Publishes ``markers`` (``visualization_msgs/MarkerArray``,
:mod:`flexarm_ros.contract.markers`) in the fixed frame ``frame_id``
(default ``flexarm_base``): the true arm of ``sim/state``, the estimated arm
of ``estimated_state``, the reference of ``reference``, the colour of
``monitor/flag`` and the arrows of the collisions of ``sim/events`` that act
at the sample's time.

Nothing waits for this node and nothing is dispatched to it per message: its
inputs are drained subscriptions (:mod:`flexarm_ros.nodes.drain`) of depth 1,
best effort (a reliable publisher serves them without acknowledgements), and
a wall timer at twice ``rate`` takes the newest message of each. A sample is
drawn when it is the first one seen of a new period of ``1 / rate`` seconds
of sim time, so the markers come at ``rate`` per second of sim time in
realtime, and at most ``2 rate`` per wall second when the loop runs faster
(each showing the newest sample). The estimate, the reference and the flag
shown are the newest received, possibly a step away from the true state's
sample (stamped on every marker). Time that goes back (a looping replay)
starts the periods again. The array is published as serialized bytes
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
from flexarm_ros.core.geometry import arm_scene, sample_due
from flexarm_ros.nodes.common import (
    check_model, FlexarmNode, node_specs, run, steady_clock)
from flexarm_ros.nodes.drain import Drained, DrainedSubscriptions, take_all, take_latest

__all__ = ['INPUT_QOS', 'MarkersNode', 'main']

#: The inputs: only the newest message matters, best effort.
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT)
_WARN_THROTTLE = 5.0
#: Inputs other than the events: key, type, topic.
_INPUTS = (('x', JointState, Topics.SIM_STATE), ('xhat', JointState, Topics.ESTIMATED_STATE),
           ('ref', JointState, Topics.REFERENCE), ('flag', UInt8, Topics.FLAG))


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
        self.payloads = []
        self.events = []
        self.published = 0
        self.rejected = 0
        self._bucket = None
        self._stamp = None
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
        """Take the newest message of each input; return whether a new true state came."""
        fresh = False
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
            if name == 'x':
                fresh = ns != self._stamp
                self._stamp = ns
        payloads = [deserialize_message(data, String).data
                    for data in take_all(self.events_subscription)]
        if payloads:
            self.payloads += payloads
            notes = []
            self.events = events_from_messages(self.payloads, notes)
            for note in notes:
                self.log_throttled('warning', note, _WARN_THROTTLE)
        return fresh

    def timer_callback(self):
        """Draw the newest sample if it starts a new period of sim time."""
        if not self._take():
            return
        ns = self._stamp
        if self._bucket is not None and ns * self.param_values['rate'] // 1e9 < self._bucket:
            self._bucket = None  # time went back
        due, bucket = sample_due(ns, self._bucket, self.param_values['rate'])
        if not due:
            return
        self._bucket = bucket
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
