"""
``controller``: the PD trajectory controller node around :func:`pd_law`.

On every ``estimated_encoders`` message (stamped ``t_k``) it evaluates the
reference at ``t_k`` and the PD law (17) on the estimated clamped angles and
rates, and publishes ``torque_command`` then ``reference`` (and its viewer
copy ``viz/reference``), stamped ``t_k``, as CDR bytes
(:mod:`flexarm_ros.contract`; the estimate is taken raw). An estimate not
newer than the last one answered (a duplicate, or one overtaken by a newer
one) is counted stale and not answered; time going back by more than 1 s is a
restarted stream and is answered. Gains and reference can be retuned live.
Time comes from the stamps: the node needs no ``/clock`` (``use_sim_time``
defaults to False).
"""

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
from sensor_msgs.msg import JointState

from flexarm_ros.contract.codec import MessageError
from flexarm_ros.contract.diagnostics import controller_status
from flexarm_ros.contract.topics import COMMAND_PUB_QOS, LAYOUTS, SENSOR_QOS, Topics
from flexarm_ros.core.controller import pd_law, PDController, Reference
from flexarm_ros.nodes.common import FlexarmNode, node_specs, run, ViewerCopy

__all__ = ['ControllerNode', 'build_reference', 'main']

_WARN_THROTTLE = 1.0
#: An estimate this much older than the last one answered is a restarted stream [ns].
_JUMP_BACK_NS = 1_000_000_000


def build_reference(values):
    """
    Build the core :class:`Reference` from ``reference.*`` parameter values.

    Raises
    ------
    ValueError
        If the waypoints are inconsistent (one position pair per time,
        strictly increasing times).

    """
    kind = values['reference.type']
    if kind == 'sinusoid':
        return Reference.sinusoid(values['reference.amplitude'], values['reference.omega'],
                                  values['reference.phase'], values['reference.offset'])
    if kind == 'setpoint':
        return Reference.setpoint(values['reference.value'])
    times = values['reference.times']
    positions = np.asarray(values['reference.positions'], dtype=float).reshape(-1, 2)
    if positions.shape[0] != len(times):
        raise ValueError(f'reference.positions: expected {len(times)} pairs (one per time), '
                         f'got {positions.shape[0]}')
    return Reference.waypoints(times, positions)


class ControllerNode(FlexarmNode):
    """
    The PD controller (17) on the estimated clamped angles.

    Parameters
    ----------
    **kwargs
        Passed to :class:`~flexarm_ros.nodes.common.FlexarmNode`.

    """

    def __init__(self, **kwargs):
        super().__init__('controller', 'controller', sim_time=False, **kwargs)
        self.declare_specs(node_specs('controller'))
        self.controller = self._build_controller(self.param_values)
        self._warm_up()
        self.torque_publisher = self.create_publisher(
            JointState, Topics.TORQUE_COMMAND, COMMAND_PUB_QOS)
        self.reference_publisher = self.create_publisher(
            JointState, Topics.REFERENCE, COMMAND_PUB_QOS)
        self.reference_viz = ViewerCopy(self, JointState, Topics.REFERENCE, COMMAND_PUB_QOS)
        self.create_subscription(JointState, Topics.ESTIMATED_ENCODERS,
                                 self.estimated_encoders_callback, SENSOR_QOS, raw=True)
        self._estimate_layout = LAYOUTS[Topics.ESTIMATED_ENCODERS]
        self._torque_layout = LAYOUTS[Topics.TORQUE_COMMAND]
        self._reference_layout = LAYOUTS[Topics.REFERENCE]
        self._thc = np.zeros(4)
        self.commands = 0
        self.rejected = 0
        self.stale = 0
        self._last_ns = None
        self._last_second = -1
        self._rejected_reported = 0
        self.enable_parameter_validation()
        self.serve_connected()  # flexarm-run starts the plant once its links match

    @staticmethod
    def _build_controller(values):
        return PDController(values['controller.kp'], values['controller.kd'],
                            build_reference(values))

    def _warm_up(self):
        """Compile the kernels before the first sample."""
        ctrl = self.controller
        return pd_law(np.zeros(4), ctrl.reference(0.0), ctrl.kp, ctrl.kd)

    def validate_parameters(self, values, changed):
        """Refuse gains and references the core does not accept."""
        self._build_controller(values)

    def apply_parameters(self, changed):
        """Use the new gains and reference from the next sample on."""
        self.controller = self._build_controller(self.param_values)

    def estimated_encoders_callback(self, data):
        """Step 3: ``u_k = pd_law(th_c_hat_k, ref(t_k))``; publish command, then reference."""
        try:
            ns, thc_hat = self._estimate_layout.decode(data)
        except MessageError as exc:
            self.rejected += 1
            self.log_throttled('warning', f'estimated_encoders message rejected: {exc}',
                               _WARN_THROTTLE)
            return
        last = self._last_ns
        if last is not None and last - _JUMP_BACK_NS <= ns <= last:
            self.stale += 1
            return
        self._last_ns = ns
        thc = self._thc
        thc[:] = thc_hat
        ctrl = self.controller
        ref = ctrl.reference(ns / 1e9)
        u = pd_law(thc, ref, ctrl.kp, ctrl.kd)
        self.torque_publisher.publish(self._torque_layout.encode(ns, u))
        reference = self._reference_layout.encode(ns, ref)
        self.reference_publisher.publish(reference)
        self.reference_viz.publish(ns, reference)
        self.commands += 1
        second = ns // 1_000_000_000
        if second != self._last_second:
            self._last_second = second
            self._report(ns)

    def _report(self, stamp):
        """Publish the controller status on ``/diagnostics`` (1 Hz of sim time)."""
        if self.rejected > self._rejected_reported:
            level, message = DiagnosticStatus.WARN, 'invalid estimates rejected'
        else:
            level, message = DiagnosticStatus.OK, 'tracking'
        self._rejected_reported = self.rejected
        self.publish_status(level, message, controller_status(
            self.commands, self.rejected, self.param_values['reference.type'],
            self.controller.kp, self.controller.kd, self.stale), stamp)


def main(args=None):
    """Run the controller node (``ros2 run flexarm_ros controller``)."""
    return run(ControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
