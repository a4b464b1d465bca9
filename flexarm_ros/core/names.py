"""
The name tables of the numeric core, without its kernels.

The kernels take names as integer codes (the observer's field, a fault's
mode, a collision's mapping, the reference's kind) and report the isolation's
decision as a row of floats. The tables that map one to the other are
declared here, once, in a module that does not import numba: the schema, the
graph contract and the processes that run no kernel (the recorder, the
injector, ``flexarm-replay``) import them without loading the compiler, which
cost each such process 1.0-1.3 s of CPU at its start here. The kernel
modules import and re-export them (``flexarm_ros.core.observer.FIELDS`` is
this module's ``FIELDS``).
"""

import math

__all__ = ['CLASSES', 'COLLISION_PRESETS', 'DETECTORS', 'FAULT_MODES', 'FIELDS', 'MAPPINGS',
           'REFERENCE_KINDS', 'RESIDUAL_DETECTORS', 'RESULT_FIELDS', 'SENSOR_PROFILES',
           'describe']

#: Observer field names and their codes in the kernels.
FIELDS = {'open_loop': 0, 'closed_loop': 1}
#: Reference kinds of the controller and their codes.
REFERENCE_KINDS = {'sinusoid': 0, 'setpoint': 1, 'waypoints': 2}
#: Actuator fault modes and their codes (:mod:`~flexarm_ros.core.perturbations`).
FAULT_MODES = {'efficiency': 0, 'stuck': 1, 'zero': 2, 'bias': 3}
#: Collision force mappings and their codes.
MAPPINGS = {'paper': 0, 'full': 1}
#: Named points of contact: (link, position along it).
COLLISION_PRESETS = {'O1': (1, 1.0), 'O2e': (2, 1.0)}
#: The choices of ``monitor.detector``, and those that run the residual detector.
DETECTORS = ('paper', 'residual', 'both')
RESIDUAL_DETECTORS = ('residual', 'both')
#: Defaults of the two sensor profiles (:mod:`~flexarm_ros.core.sensors`); a
#: scenario may override any key.
SENSOR_PROFILES = {
    'ideal': {'encoder_cpr': 0, 'tip_noise_std': 0.0, 'torque_limit': (0.0, 0.0),
              'command_timeout': 0.0, 'seed': 0},
    'realistic': {'encoder_cpr': 16384, 'tip_noise_std': 1e-4, 'torque_limit': (10.0, 5.0),
                  'command_timeout': 0.05, 'seed': 0},
}
#: Isolation decision codes (:mod:`~flexarm_ros.core.isolation`): 0 none yet, then the classes.
CLASSES = {0: 'none', 1: 'actuator fault', 2: 'collision', 3: 'joint 1: motor 1 or link 1'}
#: Fields of an isolation result row.
RESULT_FIELDS = ('decided', 'class', 'motor', 'link', 'torque_1', 'torque_2', 'efficiency',
                 'force_x', 'force_y', 'time', 'window_start', 'follows')


def describe(result):
    """One line for an isolation decision (a dict of :data:`RESULT_FIELDS`): class, where, size."""
    if not result.get('decided'):
        return 'no decision'
    cls = int(result['class'])
    if cls == 1:
        motor = int(result['motor'])
        change = result[f'torque_{motor}']
        text = f'actuator fault on motor {motor}: torque change {change:+.3f} N m'
        if math.isfinite(result['efficiency']):
            text += f', efficiency {result["efficiency"]:.2f}'
        return text
    if cls == 2:
        return (f'collision on link {int(result["link"])}: force at the tip equivalent '
                f'({result["force_x"]:+.2f}, {result["force_y"]:+.2f}) N')
    text = (f'torque on joint 1 (motor 1 or link 1, one direction): '
            f'{result["torque_1"]:+.3f} N m; ')
    if result.get('follows') == 1.0:
        eff = result['efficiency']
        return text + 'its course follows the command (' + (
            f'as a loss: efficiency {eff:.2f}' if math.isfinite(eff) else 'as a stuck motor') + ')'
    return text + 'its course does not follow the command'
