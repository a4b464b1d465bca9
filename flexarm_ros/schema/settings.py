"""
Every setting of the suite, declared once: the table the other layers are derived from.

Scenario files (:mod:`flexarm_ros.core.scenario`), node parameters
(:mod:`flexarm_ros.nodes.params`), the parameter files ``flexarm-run`` writes
(:func:`flexarm_ros.schema.scenario_parameters`) and the README's parameter tables
(``python -m flexarm_ros.schema --markdown``) all read :data:`SETTINGS`.
Adding a parameter means adding one :class:`~flexarm_ros.schema.setting.Setting`
here. Names of choices come from the kernels' code tables (fault modes, force
mappings, observer fields, reference types, integrators), the sensor profiles
and the collision points from :mod:`flexarm_ros.core.names`, so each is listed
once (and the schema loads no numba).
"""

import json
import math
import types

from flexarm_ros.core import names
from flexarm_ros.core.integrators import INTEGRATORS
from flexarm_ros.core.names import DETECTORS, FIELDS, REFERENCE_KINDS
from flexarm_ros.core.params import MODEL_KEYS, NONNEGATIVE_MODEL_KEYS, POSITIVE_MODEL_KEYS
from flexarm_ros.schema.setting import Setting

__all__ = [
    'BIG',
    'CLOCK_MODES',
    'COLLISION_PRESETS',
    'COMPRESSIONS',
    'DEFAULT_CHUNK_SIZE',
    'DEFAULT_DT',
    'DT_RANGE',
    'DETECTORS',
    'EVENT_TYPES',
    'FAULT_MODES',
    'MAPPINGS',
    'MAX_BIAS',
    'MAX_DURATION',
    'MAX_FORCE',
    'NODE_NAMES',
    'PAPER_REFERENCE',
    'REPUBLISH_AFTER',
    'SENSOR_PROFILES',
    'SETTINGS',
]

#: Longest scenario allowed [s]; also the bound of the nodes' durations and timeouts.
MAX_DURATION = 3600.0
#: Range of the integration step [s].
DT_RANGE = (1e-5, 1e-2)
#: Default integration step [s].
DEFAULT_DT = 1e-3
#: Upper bound of the positive settings that have no natural one (ROS ranges need both ends).
BIG = 1e9
#: Bound of an actuator-fault bias [N m] and of each collision-force component [N].
MAX_BIAS = 1e3
MAX_FORCE = 1e3
_INT_MAX = 2 ** 31 - 1
#: Chunk compressions of the recorder's MCAP files (the :class:`~flexarm_ros.bag.BagWriter`'s).
COMPRESSIONS = ('zstd', 'lz4', 'none')
#: Default uncompressed chunk size of a recording [bytes] (1 MiB).
DEFAULT_CHUNK_SIZE = 1 << 20

#: The loop nodes a scenario configures (keys of :func:`flexarm_ros.schema.scenario_parameters`).
NODE_NAMES = ('plant', 'observer', 'controller', 'monitor')
CLOCK_MODES = ('lockstep', 'realtime')

FAULT_MODES = tuple(names.FAULT_MODES)
MAPPINGS = tuple(names.MAPPINGS)
EVENT_TYPES = ('actuator_fault', 'collision')
#: What ``flexarm-run`` sets the observer's ``republish_after`` to [s].
REPUBLISH_AFTER = 0.05

#: The paper's reference, eq. (20): theta_c,des = (2 sin(0.05 pi t), 2 sin(0.1 pi t)).
PAPER_REFERENCE = types.MappingProxyType({
    'type': 'sinusoid',
    'amplitude': (2.0, 2.0),
    'omega': (0.05 * math.pi, 0.1 * math.pi),
    'phase': (0.0, 0.0),
    'offset': (0.0, 0.0),
})

#: Sensor and actuator non-idealities of each profile (0 = off), read-only.
SENSOR_PROFILES = types.MappingProxyType({
    name: types.MappingProxyType(dict(values)) for name, values in names.SENSOR_PROFILES.items()})

#: Named collision points: name -> (link, position as a fraction of the link).
#: ``O1`` is the elbow (end of link 1), ``O2e`` the deformed forearm tip.
COLLISION_PRESETS = types.MappingProxyType(dict(names.COLLISION_PRESETS))

_LOOP = ('plant', 'observer')
_GAINS = ('controller', 'observer')

_MODEL_TEXT = {
    'l1': 'link 1 length',
    'l2': 'forearm length',
    'J1': 'rigid-body inertia term of link 1',
    'J2': 'rigid-body inertia of the forearm about joint 2',
    'h1': 'coupling link-1 motion / mode 1',
    'h2': 'coupling link-1 motion / mode 2',
    'h3': 'rigid coupling link 1 / forearm (m2 d2 l1)',
    'dphi10': 'mode-1 shape slope at the forearm base',
    'dphi20': 'mode-2 shape slope at the forearm base',
    'phi1e': 'mode-1 shape value at the tip',
    'phi2e': 'mode-2 shape value at the tip',
    'f1': 'first bending eigenfrequency',
    'f2': 'second bending eigenfrequency',
    'zeta1': 'modal damping ratio, mode 1',
    'zeta2': 'modal damping ratio, mode 2',
}


def _model(key):
    bounds = {}
    if key in POSITIVE_MODEL_KEYS:
        bounds = {'lo': 0.0, 'hi': BIG, 'strict': True}
    elif key in NONNEGATIVE_MODEL_KEYS:
        bounds = {'lo': 0.0, 'hi': BIG}
    unit = MODEL_KEYS[key]
    return Setting(
        f'model.{key}', None, f'Flexarm model: {_MODEL_TEXT[key]} (De Luca et al., CDC 1990)',
        unit='' if unit == '-' else unit, kind='double', read_only=True,
        nodes=_LOOP + ('markers', 'monitor'), scenario=f'model_values.{key}',
        shared=f'model.{key}',
        **bounds)


def _reference(key, description, unit, variant, **rules):
    return Setting(f'reference.{key}', PAPER_REFERENCE.get(key, rules.pop('fallback', None)),
                   description, unit=unit, nodes=('controller',), variant=variant,
                   scenario=f'controller.reference.{key}', shared=f'controller.reference.{key}',
                   **rules)


_FAULT, _HIT = EVENT_TYPES


def _event(key, default, description, variant, **rules):
    """Declare an ``event.*`` setting of the injector, of event type ``variant``."""
    return Setting(f'event.{key}', default, description, nodes=('injector',), variant=variant,
                   **rules)


def _recorder(name, default, description, **rules):
    """Declare a setting of the recorder."""
    return Setting(name, default, description, nodes=('recorder',), **rules)


def _events_json(scenario, run):
    return json.dumps([ev.to_dict() for ev in scenario.events])


#: Every setting, in the order of the README tables.
SETTINGS = (
    # the model (plant, observer; defaults from config/flexarm.yaml)
    *(_model(key) for key in MODEL_KEYS),
    # the run
    Setting('initial_state', [0.0] * 8,
            'Initial state (theta1, theta2, delta1, delta2 and their rates)',
            unit='rad, rad, -, -, rad/s, rad/s, 1/s, 1/s', length=8, nodes=('plant',),
            scenario='x0'),
    Setting('initial_estimate', [0.0] * 8,
            'Initial estimate xhat_0, same layout as the plant state', length=8,
            nodes=('observer',), scenario='xhat0'),
    Setting('dt', DEFAULT_DT, 'Physics and sensor sampling step', unit='s',
            lo=DT_RANGE[0], hi=DT_RANGE[1], nodes=_LOOP + ('monitor',), scenario='dt'),
    Setting('duration', 0.0, 'Run length, an integer multiple of dt; 0 = forever', unit='s',
            lo=0.0, hi=1e6, nodes=('plant',), scenario='duration'),
    Setting('clock_mode', 'lockstep',
            'lockstep: step when the command for the sample arrives; realtime: step on a '
            'wall-clock timer at 1/dt with the latest command', choices=CLOCK_MODES,
            nodes=('plant',), scenario=lambda scenario, run: run['clock_mode']),
    Setting('integrator', 'rk4', 'Fixed-step integrator of the plant',
            choices=sorted(INTEGRATORS), nodes=('plant',),
            scenario=lambda scenario, run: run['integrator']),
    Setting('events', '[]',
            'Faults and collisions: a YAML or JSON list of events with the schema of the '
            "scenario files' events section; may be set while running (acts from the next "
            'step)', nodes=('plant',), scenario=_events_json),
    # the plant's stepping
    Setting('step_timeout', 1.0,
            'Lockstep: wall time to wait for the command of a sample before stepping with '
            'the held command', unit='s', lo=0.0, hi=MAX_DURATION, strict=True,
            nodes=('plant',)),
    Setting('start_delay', 5.0,
            'Wall time after which stepping starts (autostart), or ~/start is accepted, even '
            'if the loop is not connected (torque_command without a publisher, encoders '
            'without a subscriber, a known endpoint unmatched)', unit='s',
            lo=0.0, hi=MAX_DURATION, nodes=('plant',)),
    Setting('autostart', True,
            'Start stepping by itself once the loop is connected (or after start_delay); '
            'false: publish /clock 0 and take no step until the ~/start service '
            '(std_srvs/srv/Trigger) is called', nodes=('plant',)),
    Setting('publish_clock', True, 'Publish the simulated time on /clock', nodes=('plant',)),
    Setting('max_command_ahead', 100,
            'Torque commands stamped more than this many samples after the current one are '
            'refused (counted future_commands)', lo=1, hi=1_000_000, nodes=('plant',)),
    # sensors and actuators (plant; defaults from sensors.profile)
    Setting('sensors.profile', 'ideal',
            'Sensor/actuator profile; sets the defaults of the other sensors.* parameters',
            choices=sorted(SENSOR_PROFILES), nodes=('plant',), scenario='sensors.profile',
            what='sensor profile'),
    Setting('sensors.encoder_cpr', SENSOR_PROFILES['ideal']['encoder_cpr'],
            'Encoder counts per revolution after quadrature decoding; 0 = exact',
            lo=0, hi=_INT_MAX, nodes=('plant', 'monitor'), scenario='sensors.encoder_cpr'),
    Setting('sensors.tip_noise_std', SENSOR_PROFILES['ideal']['tip_noise_std'],
            'Standard deviation of the tip-sensor noise; 0 = none', unit='rad',
            lo=0.0, hi=1.0, nodes=('plant', 'monitor'), scenario='sensors.tip_noise_std'),
    Setting('sensors.torque_limit', SENSOR_PROFILES['ideal']['torque_limit'],
            'Motor torque saturation per motor; 0 = none', unit='N m', lo=0.0, length=2,
            nodes=('plant', 'monitor'), scenario='sensors.torque_limit'),
    Setting('sensors.command_timeout', SENSOR_PROFILES['ideal']['command_timeout'],
            'Realtime: zero the motor torques when no command arrived for this long; '
            '0 = never', unit='s', lo=0.0, hi=MAX_DURATION, nodes=('plant',),
            scenario='sensors.command_timeout'),
    Setting('sensors.seed', SENSOR_PROFILES['ideal']['seed'], 'Seed of the tip-noise generator',
            lo=0, hi=_INT_MAX, nodes=('plant',), scenario='sensors.seed'),
    # the controller (controller, observer) and its reference (controller)
    Setting('controller.kp', None, 'PD proportional gains KP of eq. (17), joints 1 and 2',
            unit='N m/rad', kind='double_array', lo=0.0, length=2, nodes=_GAINS,
            scenario='controller.kp', shared='controller.kp'),
    Setting('controller.kd', None, 'PD derivative gains KD of eq. (17), joints 1 and 2',
            unit='N m s/rad', kind='double_array', lo=0.0, length=2, nodes=_GAINS,
            scenario='controller.kd', shared='controller.kd'),
    _reference('type', 'Reference of the clamped angles: sinusoid (offset + amplitude '
               'sin(omega t + phase)), setpoint (value) or waypoints (piecewise linear '
               'through positions at times)', '', None, choices=sorted(REFERENCE_KINDS),
               what='reference type'),
    _reference('amplitude', 'sinusoid: amplitude per joint', 'rad', 'sinusoid', length=2),
    _reference('omega', 'sinusoid: angular frequency per joint', 'rad/s', 'sinusoid',
               length=2),
    _reference('phase', 'sinusoid: phase per joint', 'rad', 'sinusoid', length=2),
    _reference('offset', 'sinusoid: offset per joint', 'rad', 'sinusoid', length=2),
    _reference('value', 'setpoint: desired clamped angles', 'rad', 'setpoint', length=2,
               fallback=(0.0, 0.0)),
    _reference('times', 'waypoints: strictly increasing times', 's', 'waypoints',
               min_length=2, lo=0.0, fallback=(0.0, 1.0)),
    _reference('positions', 'waypoints: positions (theta_c1, theta_c2) per time, flattened',
               'rad', 'waypoints', min_length=4, pairs=True, fallback=(0.0,) * 4),
    # the observer
    Setting('observer.field', None,
            'Vector field of the observability map: closed_loop (the paper, f + g u(x) with '
            'the PD law and the reference) or open_loop (f + g u, u the command)',
            kind='string', choices=sorted(FIELDS), nodes=('observer',),
            scenario='observer.field', shared='observer.field', what='observer field'),
    Setting('observer.gamma', None,
            'Observer gains (gamma1, gamma2, gamma3) of the clamped-angle chains and (gamma4, '
            'gamma5) of the tip chain, eq. (19), (22)', kind='double_array', lo=0.0,
            strict=True, length=5, nodes=('observer',), scenario='observer.gamma',
            shared='observer.gamma'),
    Setting('observer.eta', None, 'Algorithm 1: DLS switching threshold on min eig(J^T J)',
            kind='double', lo=0.0, hi=BIG, strict=True, nodes=('observer',),
            scenario='observer.eta', shared='observer.eta'),
    Setting('observer.sigma', None, 'Algorithm 1: damping of the damped least-squares inverse',
            kind='double', lo=0.0, hi=BIG, strict=True, nodes=('observer',),
            scenario='observer.sigma', shared='observer.sigma'),
    Setting('input_timeout', 0.5,
            'Wall time to wait for the command/reference of a sample once a later sample is '
            'complete, before stepping with the held inputs', unit='s',
            lo=0.0, hi=MAX_DURATION, strict=True, nodes=('observer',)),
    Setting('republish_after', 0.0,
            'Wall time after which an estimate whose inputs have not come is published once '
            'more (estimated_encoders is best effort: a lost one leaves the controller '
            f'nothing to answer); 0 = never (flexarm-run sets {REPUBLISH_AFTER})', unit='s',
            lo=0.0, hi=MAX_DURATION, nodes=('observer',),
            scenario=lambda scenario, run: REPUBLISH_AFTER),
    Setting('max_lag', 0,
            'Realtime overload: when the newest complete sample is more than this many '
            'samples ahead of the estimate, integrate up to it with the held inputs and '
            'publish only the newest estimate; 0 = never (every sample answered, as a replay '
            'or re-diagnosis needs; flexarm-run sets 2 in realtime)', lo=0, hi=1_000_000,
            nodes=('observer',),
            scenario=lambda scenario, run: 2 if run['clock_mode'] == 'realtime' else 0),
    # the monitor
    Setting('monitor.threshold', None,
            'Anomaly threshold epsilon bar on |th_c - th_c_hat|^2, eq. (23)', unit='rad^2',
            kind='double', lo=0.0, hi=BIG, strict=True, nodes=('monitor',),
            scenario='monitor.threshold', shared='monitor.threshold'),
    Setting('monitor.dwell', None,
            'Dwell time t_d the condition must hold before the flag switches', unit='s',
            kind='double', lo=0.0, hi=MAX_DURATION, nodes=('monitor',),
            scenario='monitor.dwell', shared='monitor.dwell'),
    Setting('monitor.detector', None,
            'Detectors the monitor runs: paper (eq. (23) on epsilon), residual (the '
            'disturbance estimated with the state, and isolation) or both', kind='string',
            choices=DETECTORS, nodes=('monitor',), scenario='monitor.detector',
            shared='monitor.detector', what='detector'),
    Setting('monitor.residual_threshold', None,
            'Residual detector: thresholds on the estimated disturbance torques |d_1|, |d_2| '
            '(designed from the nominal noise floor: campaign residual_floor)', unit='N m',
            kind='double_array', lo=0.0, strict=True, length=2, nodes=('monitor',),
            scenario='monitor.residual_threshold', shared='monitor.residual_threshold'),
    Setting('monitor.residual_relative', None,
            'Residual detector: growth of each bound with the low-passed magnitude of its '
            "motor's command (the model's relative error: the bound is threshold + "
            'relative x |u| low-passed)', kind='double', lo=0.0, hi=BIG, nodes=('monitor',),
            scenario='monitor.residual_relative', shared='monitor.residual_relative'),
    Setting('monitor.residual_elastic', None,
            'Residual detector: growth of the bounds on |d_1|, |d_2| with the low-passed '
            'magnitude of the estimated modal elastic forces |k_1 delta_1| + |k_2 delta_2| '
            "(the modal frequencies' error, which the filter puts partly into d; campaign "
            'residual_design)', kind='double_array', lo=0.0, hi=BIG, length=2,
            nodes=('monitor',), scenario='monitor.residual_elastic',
            shared='monitor.residual_elastic'),
    Setting('monitor.residual_dwell', None,
            'Residual detector: dwell time of its flag switches', unit='s', kind='double',
            lo=0.0, hi=MAX_DURATION, nodes=('monitor',), scenario='monitor.residual_dwell',
            shared='monitor.residual_dwell'),
    Setting('monitor.residual_activation', None,
            'Residual detector: least time below the bounds before its first 1 -> 2 switch '
            "(the filter's own transient from unknown rates)", unit='s', kind='double',
            lo=0.0, hi=MAX_DURATION, nodes=('monitor',), scenario='monitor.residual_activation',
            shared='monitor.residual_activation'),
    Setting('monitor.residual_window', None,
            'Isolation: length of the window, from the start of the exceedance, that the '
            'class, motor or link and size are decided on', unit='s', kind='double', lo=0.0,
            hi=MAX_DURATION, strict=True, nodes=('monitor',),
            scenario='monitor.residual_window', shared='monitor.residual_window'),
    Setting('monitor.residual_velocity_noise', None,
            'Residual detector: intensity of the white accelerations of the filter (model '
            'error)', unit='rad^2/s^3', kind='double', lo=0.0, hi=BIG, strict=True,
            nodes=('monitor',), scenario='monitor.residual_velocity_noise',
            shared='monitor.residual_velocity_noise'),
    Setting('monitor.residual_disturbance_noise', None,
            'Residual detector: intensity of the random walk of the disturbance (its '
            'bandwidth)', unit='N^2 m^2/s', kind='double', lo=0.0, hi=BIG, strict=True,
            nodes=('monitor',), scenario='monitor.residual_disturbance_noise',
            shared='monitor.residual_disturbance_noise'),
    Setting('restart_confirm', 20,
            'Samples in a row from a new estimate writer, or more than 1 s from the running '
            'stamps, that confirm a restarted stream (reset to flag 1)', lo=1, hi=100_000,
            nodes=('monitor',)),
    # the viewer copies of the loop's topics (viz/*), which the markers node draws
    Setting('viz_rate', 30.0, 'Samples per second of sim time of the viewer copies viz/state, '
            'viz/estimated_state, viz/reference and viz/flag (the first sample of each '
            '1/viz_rate); 0 = none', unit='1/s', lo=0.0, hi=1000.0,
            nodes=('plant', 'observer', 'controller', 'monitor')),
    # the markers node (the arm for Foxglove and RViz; its model.* are the plant's)
    Setting('rate', 30.0, 'Markers per second of sim time (at most twice that per '
            'wall second; at most viz_rate)', unit='1/s', lo=0.1, hi=1000.0, nodes=('markers',)),
    Setting('frame_id', 'flexarm_base', 'Fixed frame of the markers (the arm base)', kind='string',
            nodes=('markers',)),
    # events: the injector's event.* (their rules are also those of a scenario's events)
    _event('type', 'actuator_fault', 'Kind of the event ~/fire sends', None,
           choices=EVENT_TYPES, what='event type'),
    _event('motor', 1, 'actuator_fault: the faulty motor', _FAULT, lo=1, hi=2, choices=(1, 2)),
    _event('mode', 'efficiency',
           'actuator_fault: efficiency (delivers event.efficiency x the command), stuck (keeps '
           'the torque of its first step), zero (no torque) or bias (the command + '
           'event.bias)', _FAULT, choices=FAULT_MODES, what='fault mode'),
    _event('efficiency', 0.1,
           'actuator_fault, mode efficiency: fraction of the commanded torque the motor '
           'delivers (the paper: 0.1)', _FAULT, lo=0.0, hi=1.0),
    _event('bias', 0.0, 'actuator_fault, mode bias: torque added to the command', _FAULT,
           unit='N m', lo=-MAX_BIAS, hi=MAX_BIAS),
    _event('preset', '',
           "collision: the paper's contact point, O1 (elbow: link 1 at 1.0) or O2e (deformed "
           "forearm tip: link 2 at 1.0); '' = event.link and event.position. Not allowed for "
           'an actuator_fault', _HIT, choices=('',) + tuple(COLLISION_PRESETS),
           what='collision preset'),
    _event('link', 1, 'collision without preset: the link pushed, 1 or 2', _HIT, lo=1, hi=2,
           choices=(1, 2)),
    _event('position', 1.0,
           'collision without preset: contact point as a fraction of the link length', _HIT,
           lo=0.0, hi=1.0),
    _event('force', [-1.0, -1.0], 'collision: planar force (Fx, Fy) in the world frame', _HIT,
           unit='N', lo=-MAX_FORCE, hi=MAX_FORCE, length=2),
    _event('mapping', 'paper',
           'collision: paper (extra joint torques J_P(theta_c)^T F) or full (generalized '
           'force J_P(q)^T F of the deformed point)', _HIT, choices=MAPPINGS,
           what='force mapping'),
    _event('start', -1.0,
           "Sim time the event begins; negative or already past = now (the plant's latest "
           '/clock)', None, unit='s', lo=-MAX_DURATION, hi=MAX_DURATION),
    _event('duration', 0.0, 'How long the event lasts; 0 = until ~/clear', None, unit='s',
           lo=0.0, hi=MAX_DURATION),
    Setting('scenario', '',
            'Scenario file or bundled name (nominal, actuator_fault, collisions) whose events '
            "are sent to the plant once it is up; '' = none", read_only=True,
            nodes=('injector',)),
    Setting('plant_timeout', 5.0,
            "Wall time a request waits for the plant's parameter services, for each of their "
            'answers and behind earlier requests', unit='s', lo=0.0, hi=MAX_DURATION,
            strict=True, nodes=('injector',)),
    # the recorder
    _recorder('path', '',
              "Output .mcap file; '' = flexarm_YYYYmmdd_HHMMSS.mcap in the working "
              'directory; an existing directory = that name in it', read_only=True),
    _recorder('topics', (), 'Topics to record (relative names are resolved in the '
              'namespace); unset = every topic of the namespace, /clock and /diagnostics',
              kind='string_array', read_only=True),
    _recorder('compression', 'zstd', 'Chunk compression', choices=COMPRESSIONS,
              read_only=True),
    _recorder('chunk_size', DEFAULT_CHUNK_SIZE,
              'Size a chunk reaches before it is written: what a kill -9 loses at most',
              unit='bytes', lo=1024, hi=1 << 30, read_only=True),
    _recorder('overwrite', False, 'Replace an existing file at path', read_only=True),
    _recorder('discovery_period', 0.5,
              'Wall time between two searches of the graph for new topics', unit='s',
              lo=0.01, hi=3600.0),
    _recorder('drain_period', 0.01,
              'Wall time between two batches taken from the subscriptions; depth must '
              'cover what a topic receives meanwhile', unit='s', lo=0.0005, hi=1.0),
    _recorder('depth', 1000, 'History depth of the subscriptions (keep last)', lo=1,
              hi=100_000, read_only=True),
    _recorder('queue_size', 100_000,
              'Messages waiting for the writer thread beyond which new ones are dropped '
              '(and counted)', lo=1, hi=10_000_000, read_only=True),
    _recorder('scenario', '',
              "YAML of the recorded scenario, stored in the file's flexarm metadata; "
              "'' = none", read_only=True),
)
