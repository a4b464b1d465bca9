"""
The graph's ``/diagnostics`` statuses: names, levels, key-values, builders.

One builder per node's status content (:func:`plant_status`,
:func:`observer_status`, :func:`controller_status`, :func:`monitor_status`),
used by the nodes and by ``flexarm-sim --record`` alike, and
:func:`diagnostic_array`, the ``DiagnosticArray`` of one status; and the
residual detector's isolation decisions on ``monitor/isolation``
(:func:`isolation_status`, read back by :func:`isolation_result`); the
answer of the loop nodes' ``~/connected`` (:func:`connected_message`, read
back by :func:`connected_counts`), and how the plant's ``~/start`` refuses
a complete run (:data:`START_COMPLETE`).
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np

from flexarm_ros.contract.stamps import stamp_from_ns
from flexarm_ros.contract.topics import NAMESPACE, normalize_namespace
from flexarm_ros.core.names import describe, RESULT_FIELDS

__all__ = [
    'COMPONENTS',
    'FLAG_STATUS',
    'START_COMPLETE',
    'connected_counts',
    'connected_message',
    'controller_status',
    'diagnostic_array',
    'format_value',
    'hardware_id',
    'isolation_result',
    'isolation_status',
    'monitor_status',
    'observer_status',
    'plant_status',
    'residual_status',
    'status_name',
]

#: Component of each node's status name (``'<ns>/<node>: <component>'``).
COMPONENTS = {'plant': 'plant', 'observer': 'observer', 'controller': 'controller',
              'monitor': 'anomaly monitor', 'injector': 'injector', 'recorder': 'recorder'}
#: Diagnostic level and message of each flag value (1 not active, 2 active, 3 anomaly).
FLAG_STATUS = {
    1: (DiagnosticStatus.WARN, 'monitor not active'),
    2: (DiagnosticStatus.OK, 'normal operation'),
    3: (DiagnosticStatus.ERROR, 'anomaly detected'),
}


def status_name(namespace, node):
    """Name of a node's diagnostic status: ``'<ns>/<node>: <component>'``."""
    return f'{normalize_namespace(namespace)}/{node}: {COMPONENTS.get(node, node)}'


def hardware_id(namespace):
    """``hardware_id`` of the statuses of an arm: its namespace without slashes."""
    return normalize_namespace(namespace).strip('/') or NAMESPACE


def format_value(value):
    """Text of a key-value: ``true``/``false``, floats with 6 significant digits."""
    if isinstance(value, (bool, np.bool_)):
        return 'true' if value else 'false'
    if isinstance(value, (float, np.floating)):
        return f'{float(value):.6g}'
    return str(value)


def diagnostic_array(name, hardware, level, message, values, stamp):
    """
    Build the ``DiagnosticArray`` of one status.

    Parameters
    ----------
    name : str
        Status name (:func:`status_name`).
    hardware : str
        ``hardware_id``.
    level : bytes
        ``DiagnosticStatus.OK``, ``WARN`` or ``ERROR``.
    message : str
        The status message.
    values : dict
        Key-values (formatted with :func:`format_value`).
    stamp : int or builtin_interfaces.msg.Time
        Sim time of the sample the status describes ([ns] or a Time).

    Returns
    -------
    diagnostic_msgs.msg.DiagnosticArray

    """
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware)
    status.values = [KeyValue(key=str(k), value=format_value(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = stamp_from_ns(stamp) if isinstance(stamp, int) else stamp
    msg.status = [status]
    return msg


def plant_status(clock_mode, k, dt, counters, throughput):
    """
    Key-values of the plant's status.

    Parameters
    ----------
    clock_mode : str
        ``'lockstep'`` or ``'realtime'``.
    k : int
        Current step.
    dt : float
        Step [s].
    counters : dict
        The command counters of :class:`~flexarm_ros.core.stepping.CommandGate`
        (``step_timeouts``, ``rejected_commands``, ``stale_commands``,
        ``future_commands``, ``commands_on_time``, ``commands_missed``,
        ``command_timeout_active``); missing ones are 0. The sensor-to-command
        latency figures of :class:`~flexarm_ros.core.stepping.LatencyMeter`
        (``latency_samples``, ``latency_late``, ``latency_p50_ms``,
        ``latency_p99_ms``, ``latency_max_ms``) are passed on where present.
    throughput : float
        Simulated seconds per wall second.

    """
    values = {'clock_mode': clock_mode, 'k': k, 't': k * dt}
    for key in ('step_timeouts', 'rejected_commands', 'stale_commands', 'future_commands',
                'commands_on_time', 'commands_missed', 'overruns'):
        values[key] = counters.get(key, 0)
    values['command_timeout_active'] = bool(counters.get('command_timeout_active', False))
    for key in ('latency_samples', 'latency_late', 'latency_p50_ms', 'latency_p99_ms',
                'latency_max_ms'):
        if key in counters:
            values[key] = counters[key]
    values['sim_seconds_per_wall_second'] = throughput
    return values


def observer_status(lambda_min, dls_used, steps, field, counters):
    """Key-values of the observer's status (``counters`` of the input pairing)."""
    values = {'lambda_min': lambda_min, 'dls_used': dls_used, 'steps': steps, 'field': field}
    for key in ('samples_lost', 'held_input_steps', 'rejected_messages', 'stale_messages',
                'failed_steps', 'off_grid_stamps', 'time_resets', 'unconfirmed_jumps',
                'skipped_estimates', 'republished_estimates'):
        values[key] = counters.get(key, 0)
    return values


def controller_status(commands, rejected, reference_type, kp, kd, stale=0):
    """Key-values of the controller's status."""
    return {'commands': commands, 'rejected_estimates': rejected, 'stale_estimates': stale,
            'reference_type': reference_type, 'kp': [float(v) for v in kp],
            'kd': [float(v) for v in kd]}


def monitor_status(flag, epsilon, threshold, dwell, samples, resets, counters=None):
    """Key-values of the monitor's status."""
    values = {'flag': int(flag), 'epsilon': epsilon, 'threshold': threshold, 'dwell': dwell,
              'samples': samples, 'resets': resets}
    for key, value in (counters or {}).items():
        values[key] = value
    return values


def residual_status(flag, disturbance, stat, thresholds, dwell, decisions):
    """Key-values the residual detector adds to the monitor's status."""
    return {'residual_flag': int(flag), 'residual_d1': float(disturbance[0]),
            'residual_d2': float(disturbance[1]), 'residual_stat': float(stat),
            'residual_threshold_1': float(thresholds[0]),
            'residual_threshold_2': float(thresholds[1]), 'residual_dwell': float(dwell),
            'isolation_decisions': int(decisions)}


def isolation_status(namespace, result):
    """
    Build the ``monitor/isolation`` status of one isolation decision.

    Parameters
    ----------
    namespace : str
        Namespace of the arm (name and ``hardware_id`` as the monitor's status).
    result : dict
        The decision (:attr:`~flexarm_ros.core.isolation.Isolator.result`).

    Returns
    -------
    diagnostic_msgs.msg.DiagnosticStatus
        Level WARN, message :func:`~flexarm_ros.core.names.describe`,
        values the :data:`~flexarm_ros.core.names.RESULT_FIELDS` (``repr``
        of the floats: exact).

    """
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name=status_name(namespace, 'monitor'),
                              message=describe(result), hardware_id=hardware_id(namespace))
    status.values = [KeyValue(key=k, value=repr(float(result[k]))) for k in RESULT_FIELDS]
    return status


def isolation_result(status):
    """Return the decision (dict of the RESULT_FIELDS) carried by an isolation status."""
    values = {kv.key: kv.value for kv in status.values}
    return {k: float(values.get(k, 'nan')) for k in RESULT_FIELDS}


#: The start of the plant's ``~/start`` answer when its run is complete; the
#: orchestrator accepts it after an answer that was lost (the run it started ended).
START_COMPLETE = 'refused: the run is complete'


def connected_message(matched, missing):
    """
    Return the message of a ``~/connected`` answer.

    ``connected: <topic>=<n>, ...`` with the matched subscriptions of each of
    the node's publishers (``matched``, a dict) when nothing is ``missing``;
    else ``not matched yet: <what>, ...``.
    """
    if missing:
        return 'not matched yet: ' + ', '.join(missing)
    return 'connected: ' + ', '.join(f'{topic}={count}' for topic, count in matched.items())


def connected_counts(message):
    """Return ``{topic: matched subscriptions}`` of a successful ``~/connected`` message."""
    items = message.partition(': ')[2].split(', ')
    return {topic: int(count) for topic, _, count in
            (item.rpartition('=') for item in items if '=' in item)}
