"""
Recordings of offline runs: the messages the node graph would have published.

:func:`sim_messages` turns the series of an offline run
(:meth:`Simulation.run <flexarm_ros.core.simulator.Simulation.run>`) into the
messages the node graph publishes for the same run, with the topics, types,
stamps and contents of the nodes, from the same graph contract
(:mod:`flexarm_ros.contract`: the topic table, the byte layouts and the
status builders) and the core's :func:`~flexarm_ros.core.model.clamped_angles`.
:func:`write_sim_bag` writes
them with :class:`~flexarm_ros.bag.BagWriter`, each channel with the QoS its
publishers offer (:data:`SIM_TOPICS`), and the ``flexarm`` metadata record
(scenario, source, namespace), so that a bag of ``flexarm-sim --record`` and
one of the node graph's recorder read back the same way
(:func:`flexarm_ros.bag.series.series_from_bag`).

Per step ``k``, stamped and logged at ``t_k = stamp_ns(k, dt)``, in the order
the lockstep graph publishes: ``/clock``, ``sim/state``, ``encoders``,
``tip_deflection``, ``tip_deflection/stamped`` (plant); ``estimated_encoders``,
``estimated_state`` (observer); ``torque_command``, ``reference``
(controller); ``monitor/epsilon``, ``monitor/flag``, ``monitor/stamped``
(monitor; with the residual detector's series also ``monitor/disturbance``,
``monitor/residual_flag`` and, at the sample of each decision,
``monitor/isolation``); the viewer copies ``viz/state``,
``viz/estimated_state``, ``viz/reference`` and ``viz/flag`` right after their
full topics, for the first sample of each period of :data:`VIZ_RATE` per
second; ``markers`` (the markers node: the arm at ``x_k``, ``xhat_k``,
``ref_k`` and the flag, :mod:`flexarm_ros.contract.markers`, for the first
sample of each period of ``markers_rate`` per second, 30 by default);
``sim/applied_torque`` (plant, after the step). ``/diagnostics``
carries the statuses the nodes publish: plant, observer and controller once
per second of sim time, the monitor once per second and at every flag
change, and the plant's ``run complete`` after the last step. The scenario's
events go first, on ``sim/events`` at time 0, as the plant publishes its
initial events (the injector's format: ``source: scenario``, ``action:
schedule``).

Not reproduced: values that depend on the wall clock (the plant's
``sim_seconds_per_wall_second`` is the offline run's real-time factor when
given, else NaN) and the injector's own status.
"""

import json
import os

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, String, UInt8
import yaml

from flexarm_ros.bag import BagWriter, DEFAULT_CHUNK_SIZE
from flexarm_ros.contract.codec import (
    encode_clock, encode_float64, encode_uint8, JointStateLayout)
from flexarm_ros.contract.diagnostics import (
    controller_status, diagnostic_array, FLAG_STATUS, hardware_id, isolation_status,
    monitor_status, observer_status, plant_status, residual_status, status_name)
from flexarm_ros.contract.markers import marker_array, MARKERS_RATE
from flexarm_ros.contract.messages import joint_state
from flexarm_ros.contract.stamps import ns_from_stamp, stamp_from_ns, stamp_ns
from flexarm_ros.contract.topics import (
    full_topic, JOINTS, LAYOUTS, MONITOR_STAMPED_NAMES, NAMESPACE, normalize_namespace,
    STATE_NAMES, TIP_NAME, TOPICS, Topics)
from flexarm_ros.core.geometry import arm_scene
from flexarm_ros.core.model import clamped_angles
from flexarm_ros.core.names import RESULT_FIELDS
from flexarm_ros.core.sampling import PeriodSampler, sample_due
from flexarm_ros.schema import setting

__all__ = [
    'METADATA_NAME',
    'MONITOR_STAMPED_NAMES',
    'SIM_TOPICS',
    'SOURCE',
    'VIZ_RATE',
    'encoders',
    'normalize_namespace',
    'scheduled_events',
    'sim_messages',
    'sim_topics',
    'status_name',
    'write_sim_bag',
]

#: Name of the MCAP metadata record with the scenario.
METADATA_NAME = 'flexarm'
#: ``source`` of the metadata record of a bag of this module.
SOURCE = 'flexarm-sim'

#: Topic (relative to the namespace unless absolute) -> (type name, QoS offered by
#: each publisher, publishing nodes) of an offline recording: the graph's
#: topics (:data:`~flexarm_ros.contract.topics.TOPICS`), with the publishers
#: of an offline run (the plant publishes the initial events; four nodes
#: publish diagnostics).
SIM_TOPICS = {
    name: (spec.type, (spec.qos,) * len(publishers), publishers)
    for name, spec in TOPICS.items()
    for publishers in [{Topics.EVENTS: ('plant',),
                        Topics.DIAGNOSTICS: ('plant', 'observer', 'controller', 'monitor')
                        }.get(name, spec.publishers)]
}
_NS_PER_S = 1_000_000_000
#: Samples per second of sim time of the viewer copies (``viz/*``): the nodes'
#: default ``viz_rate``.
VIZ_RATE = setting('viz_rate').default


#: The residual detector's topics (in a recording of a run with its series only).
RESIDUAL_TOPICS = (Topics.DISTURBANCE, Topics.RESIDUAL_FLAG, Topics.ISOLATION)


def sim_topics(namespace=NAMESPACE, residual=False):
    """
    Topics of an offline recording with their types and offered QoS.

    Parameters
    ----------
    namespace : str
        Namespace of the arm.
    residual : bool
        Include :data:`RESIDUAL_TOPICS` (a run with the residual detector).

    Returns
    -------
    dict
        Full topic name -> ``(type name, list of QoSProfile)``.

    """
    ns = normalize_namespace(namespace)
    return {full_topic(topic, ns): (type_name, list(qos))
            for topic, (type_name, qos, _) in SIM_TOPICS.items()
            if residual or topic not in RESIDUAL_TOPICS}


def _status(namespace, node, level, message, values, stamp):
    """Build the ``DiagnosticArray`` that the node's ``publish_status`` publishes."""
    return diagnostic_array(status_name(namespace, node), hardware_id(namespace), level,
                            message, values, stamp)


def _plant_values(k, dt, throughput):
    """Return the plant's status values of a lockstep run without timeouts at step k."""
    return plant_status('lockstep', k, dt, {}, throughput)


def _check_series(series, n=None):
    needed = ('x', 'xhat', 'y', 'u', 'u_motor', 'u_ext', 'ref', 'epsilon', 'flag',
              'lambda_min', 'dls')
    missing = [key for key in needed if key not in series]
    if missing:
        raise ValueError(f"series: missing {', '.join(missing)} (expected the dict of "
                         f'Simulation.run)')
    n = len(series['flag']) if n is None else n
    for key in needed:
        if len(series[key]) != n:
            raise ValueError(f'series: {key} has {len(series[key])} samples, flag has {n}')
    return n


def _check_rate(rate):
    if not isinstance(rate, (int, float)) or not 0.0 < rate < float('inf'):
        raise ValueError(f'markers_rate: expected a finite rate > 0 [1/s], got {rate!r}')


def scheduled_events(scenario):
    """Return the ``sim/events`` payloads (dicts) of a scenario's events (a schedule at 0)."""
    return [dict(ev.to_dict(), source='scenario', action='schedule', time=0.0)
            for ev in scenario.events]


def sim_messages(scenario, series, namespace=NAMESPACE, wall_time=None, encoded=False,
                 markers_rate=MARKERS_RATE):
    """
    Yield the messages of the node graph for an offline run, in time order.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
        The run's scenario (dt, model, settings, events).
    series : dict of numpy.ndarray
        The run's series (:data:`~flexarm_ros.core.simulator.SERIES`), possibly
        shorter than the scenario when the run diverged.
    namespace : str
        Namespace of the arm's topics.
    wall_time : float, optional
        Wall time of the offline run [s], for the plant's
        ``sim_seconds_per_wall_second``; NaN when not given.
    encoded : bool
        Yield the per-sample messages (JointState, Float64, UInt8, Clock) as
        their CDR bytes, encoded without rclpy (:func:`encoders`), the others
        as messages: what :func:`write_sim_bag` writes.
    markers_rate : float
        ``markers`` per second of sim time (> 0).

    Yields
    ------
    topic : str
        Full topic name.
    msg : object or bytes
        The ROS message (or its CDR bytes, see ``encoded``).
    log_time_ns : int
        Sim time of the sample [ns].

    Raises
    ------
    ValueError
        On a bad namespace or a series without the simulator's keys.

    """
    ns = normalize_namespace(namespace)
    n = _check_series(series)
    _check_rate(markers_rate)
    dt = float(scenario.dt)
    p = scenario.model
    topic = {name: full_topic(name, ns) for name in SIM_TOPICS}
    throughput = float('nan')
    if wall_time is not None and wall_time > 0.0:
        throughput = n * dt / float(wall_time)
    x = np.asarray(series['x'], dtype=float)
    xhat = np.asarray(series['xhat'], dtype=float)
    y = np.asarray(series['y'], dtype=float)
    u = np.asarray(series['u'], dtype=float)
    applied = np.asarray(series['u_motor'], dtype=float) + np.asarray(series['u_ext'], float)
    ref = np.asarray(series['ref'], dtype=float)
    eps = np.asarray(series['epsilon'], dtype=float)
    flags = np.asarray(series['flag']).astype(int)
    lam = np.asarray(series['lambda_min'], dtype=float)
    dls = np.asarray(series['dls']).astype(bool)
    ref_type = scenario.controller.reference.type
    kp = [float(v) for v in scenario.controller.kp]
    kd = [float(v) for v in scenario.controller.kd]
    threshold = float(scenario.monitor.threshold)
    dwell = float(scenario.monitor.dwell)
    field = scenario.observer.field
    js, clock, float64, uint8 = joint_state, _clock, Float64, UInt8
    if encoded:
        js, clock, float64, uint8 = encoders()

    for event in scheduled_events(scenario):
        yield topic[Topics.EVENTS], String(data=json.dumps(event)), 0

    residual = None
    decided, time_col = 0, RESULT_FIELDS.index('time')
    t_steps = np.asarray(series['t'], dtype=float)
    if 'residual_flag' in series:
        residual = (np.asarray(series['disturbance'], dtype=float),
                    np.asarray(series['residual_stat'], dtype=float),
                    np.asarray(series['residual_flag']).astype(int),
                    [[float(v) for v in row] for row in series.get('isolation', ())])
    events = list(scenario.events)
    force_ids = [i for i, ev in enumerate(events) if hasattr(ev, 'link')]
    last_flag = last_bucket = None
    viz_sampler = PeriodSampler()
    for k in range(n):
        ns_k = stamp_ns(k, dt)
        stamp = stamp_from_ns(ns_k)
        new_second = k == 0 or ns_k // _NS_PER_S != stamp_ns(k - 1, dt) // _NS_PER_S
        # plant: the sample
        yield topic[Topics.CLOCK], clock(stamp), ns_k
        viz = viz_sampler.due(ns_k, VIZ_RATE)
        state = js(stamp, STATE_NAMES, x[k, :4], x[k, 4:])
        yield topic[Topics.SIM_STATE], state, ns_k
        if viz:
            yield topic[Topics.VIZ_STATE], state, ns_k
        yield topic[Topics.ENCODERS], js(stamp, JOINTS, y[k, :2]), ns_k
        yield topic[Topics.TIP_DEFLECTION], float64(data=float(y[k, 2])), ns_k
        yield topic[Topics.TIP_DEFLECTION_STAMPED], js(stamp, (TIP_NAME,), y[k, 2:3]), ns_k
        if new_second:
            yield topic[Topics.DIAGNOSTICS], _status(
                ns, 'plant', DiagnosticStatus.OK, 'running',
                _plant_values(k, dt, throughput if k else 0.0), stamp), ns_k
        # observer: the estimate of the sample (its step k-1 -> k done)
        thc = clamped_angles(xhat[k], p)
        yield topic[Topics.ESTIMATED_ENCODERS], js(stamp, JOINTS, thc[:2], thc[2:]), ns_k
        estimate = js(stamp, STATE_NAMES, xhat[k, :4], xhat[k, 4:])
        yield topic[Topics.ESTIMATED_STATE], estimate, ns_k
        if viz:
            yield topic[Topics.VIZ_ESTIMATED_STATE], estimate, ns_k
        if new_second:
            yield topic[Topics.DIAGNOSTICS], _status(
                ns, 'observer', DiagnosticStatus.OK, 'estimating', observer_status(
                    float(lam[k - 1]) if k else float('nan'), bool(dls[k - 1]) if k else False,
                    k, field, {}), stamp), ns_k
        # controller
        yield topic[Topics.TORQUE_COMMAND], js(stamp, JOINTS, effort=u[k]), ns_k
        reference = js(stamp, JOINTS, ref[k, :2], ref[k, 2:])
        yield topic[Topics.REFERENCE], reference, ns_k
        if viz:
            yield topic[Topics.VIZ_REFERENCE], reference, ns_k
        if new_second:
            yield topic[Topics.DIAGNOSTICS], _status(
                ns, 'controller', DiagnosticStatus.OK, 'tracking',
                controller_status(k + 1, 0, ref_type, kp, kd), stamp), ns_k
        # monitor
        flag = int(flags[k])
        yield topic[Topics.EPSILON], float64(data=float(eps[k])), ns_k
        flag_message = uint8(data=flag)
        yield topic[Topics.FLAG], flag_message, ns_k
        if viz:
            yield topic[Topics.VIZ_FLAG], flag_message, ns_k
        yield (topic[Topics.MONITOR_STAMPED],
               js(stamp, MONITOR_STAMPED_NAMES, (eps[k], float(flag))), ns_k)
        counters = None
        if residual is not None:
            res_d, res_stat, res_flag, rows = residual
            r_flag = int(res_flag[k])
            yield topic[Topics.DISTURBANCE], js(stamp, JOINTS, effort=res_d[k]), ns_k
            yield topic[Topics.RESIDUAL_FLAG], uint8(data=r_flag), ns_k
            while decided < len(rows) and rows[decided][time_col] <= t_steps[k] + 0.5 * dt:
                yield (topic[Topics.ISOLATION],
                       isolation_status(ns, dict(zip(RESULT_FIELDS, rows[decided]))), ns_k)
                decided += 1
            counters = residual_status(r_flag, res_d[k], res_stat[k],
                                       scenario.monitor.residual_threshold,
                                       scenario.monitor.residual_dwell, decided)
        if flag != last_flag or new_second:
            last_flag = flag
            level, message = FLAG_STATUS[flag]
            yield topic[Topics.DIAGNOSTICS], _status(
                ns, 'monitor', level, message, monitor_status(
                    flag, float(eps[k]), threshold, dwell, k + 1, 0, counters), stamp), ns_k
        # markers: the first sample of each of their periods
        due, bucket = sample_due(ns_k, last_bucket, markers_rate)
        if due:
            last_bucket = bucket
            t_k = ns_k / _NS_PER_S
            scene = arm_scene(t_k, x[k], p, xhat[k], ref[k], flag, events)
            yield topic[Topics.MARKERS], marker_array(scene, stamp, t_k, force_ids), ns_k
        # plant: the step k -> k+1 under u_k
        yield topic[Topics.APPLIED_TORQUE], js(stamp, JOINTS, effort=applied[k]), ns_k
    if n and n >= scenario.n_steps:
        ns_k = stamp_ns(n - 1, dt)
        yield topic[Topics.DIAGNOSTICS], _status(
            ns, 'plant', DiagnosticStatus.OK, 'run complete',
            _plant_values(n, dt, throughput), stamp_from_ns(ns_k)), ns_k


def _clock(stamp):
    return Clock(clock=stamp)


def encoders():
    """
    Return the byte encoders ``sim_messages(..., encoded=True)`` uses.

    Returns
    -------
    tuple of callable
        ``joint_state(stamp, names, position, velocity, effort)`` (as
        :func:`~flexarm_ros.contract.messages.joint_state`), ``clock(stamp)``,
        ``float64(data=...)`` and ``uint8(data=...)``, each giving CDR bytes
        (the contract's layouts, :mod:`flexarm_ros.contract.codec`).

    """
    cache = {layout.names + layout.lengths: layout for layout in LAYOUTS.values()}

    def joint_state_bytes(stamp, names, position=None, velocity=None, effort=None):
        arrays = [() if a is None else a for a in (position, velocity, effort)]
        key = tuple(names) + tuple(len(a) for a in arrays)
        layout = cache.get(key)
        if layout is None:
            layout = cache[key] = JointStateLayout(names, *key[len(names):])
        values = [float(v) for a in arrays for v in a]
        return layout.encode(ns_from_stamp(stamp), values)

    def clock_bytes(stamp):
        return encode_clock(ns_from_stamp(stamp))

    def float64_bytes(data):
        return encode_float64(data)

    def uint8_bytes(data):
        return encode_uint8(data)

    return joint_state_bytes, clock_bytes, float64_bytes, uint8_bytes


def write_sim_bag(path, scenario, series, namespace=NAMESPACE, compression='zstd',
                  chunk_size=DEFAULT_CHUNK_SIZE, overwrite=False, metadata=None,
                  wall_time=None, markers_rate=MARKERS_RATE):
    """
    Write the node graph's messages of an offline run to an MCAP bag.

    Parameters
    ----------
    path : str, os.PathLike or BagWriter
        The ``.mcap`` file to create, or a :class:`~flexarm_ros.bag.BagWriter`
        opened on it beforehand (so that a bad path fails before the run);
        it is closed on return.
    scenario : flexarm_ros.core.scenario.Scenario
        The run's scenario.
    series : dict of numpy.ndarray
        The run's series (:meth:`Simulation.run`).
    namespace : str
        Namespace of the arm's topics.
    compression : {'zstd', 'lz4', 'none'}
        Chunk compression (ignored for an open writer).
    chunk_size : int
        Chunk size [bytes] (ignored for an open writer).
    overwrite : bool
        Replace an existing file (ignored for an open writer).
    metadata : dict of str, optional
        More entries of the ``flexarm`` metadata record (e.g. ``integrator``).
    wall_time : float, optional
        Wall time of the run [s] (see :func:`sim_messages`).
    markers_rate : float
        ``markers`` per second of sim time (see :func:`sim_messages`).

    Returns
    -------
    str
        The path written.

    Raises
    ------
    BagError
        If the file cannot be created or written.
    ValueError
        On a bad namespace or series.

    """
    ns = normalize_namespace(namespace)
    _check_series(series)
    _check_rate(markers_rate)
    if isinstance(path, BagWriter):
        writer = path
    else:
        writer = BagWriter(os.fspath(path), compression=compression, chunk_size=chunk_size,
                           overwrite=overwrite)
    try:
        record = {'scenario': yaml.safe_dump(scenario.to_dict(), sort_keys=False),
                  'source': SOURCE, 'namespace': ns or '/'}
        record.update({str(k): str(v) for k, v in (metadata or {}).items()})
        writer.add_metadata(METADATA_NAME, record)
        for topic, (type_name, qos) in sim_topics(ns, 'residual_flag' in series).items():
            writer.add_topic(topic, type_name, qos)
        for topic, msg, log_ns in sim_messages(scenario, series, ns, wall_time, encoded=True,
                                               markers_rate=markers_rate):
            if isinstance(msg, bytes):
                writer.write(topic, msg, log_ns)
            else:
                writer.write_message(topic, msg, log_ns)
    finally:
        writer.close()
    return writer.path
