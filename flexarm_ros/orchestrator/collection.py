"""
Collection: the orchestrator's node that files every sample of the graph by step.

The :class:`Collector` node, in the orchestrator's process, subscribes to the
graph's topics (:data:`COLLECTED`, with the contract's QoS and a deep
history) and files every sample under the step ``k`` recovered from its
stamp; :meth:`Collector.series` turns that into the dict of
:data:`~flexarm_ros.core.simulator.SERIES` the offline simulator returns, so
that :func:`~flexarm_ros.core.metrics.summarize` reads either. It also
follows the plant's and the monitor's ``/diagnostics`` status (completion,
step timeouts, divergence), keeps every ``sim/events`` payload, counts
``/clock``, tells when every node reaches it (:meth:`Collector.ready`) and
holds the client of the plant's ``~/start``.

``epsilon`` and ``flag`` come from ``monitor/stamped``, filed by stamp like
every other sample (the unstamped ``monitor/epsilon`` and ``monitor/flag``
are not needed). What the topics do not carry is derived from what they do,
with the core's functions: ``u_ext`` is the paper-mapped collision torque
at ``x_k`` and ``u_motor`` the applied torque
(``sim/applied_torque``, their sum) minus it; ``lambda_min`` and ``dls`` are
those of the observer step from the collected ``xhat_k`` with ``y_k``, ``u_k``
and ``ref_k`` (the observer publishes them at 1 Hz on ``/diagnostics`` only).
"""

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from flexarm_ros.bag.series import events_from_messages
from flexarm_ros.contract.codec import decode_clock, MessageError
from flexarm_ros.contract.diagnostics import status_name
from flexarm_ros.contract.stamps import index_from_ns
from flexarm_ros.contract.topics import (
    CLOCK_QOS, COMMAND_QOS, DIAGNOSTICS_QOS, EVENTS_QOS, LAYOUTS, NAMESPACE, SENSOR_QOS, Topics)
from flexarm_ros.core.analysis import AnalysisSettings, observer_health
from flexarm_ros.core.perturbations import perturbations_from_events, split_applied_torque
from flexarm_ros.core.simulator import SERIES
from flexarm_ros.nodes.drain import Drained, DrainedSubscriptions, take_all
from flexarm_ros.orchestrator.graph import normalize_namespace

__all__ = ['COLLECTED', 'Collector', 'DRAIN_PERIOD', 'align_unstamped']

#: Topics of the collector: key -> (message type, topic, contract QoS).
COLLECTED = {
    'x': (JointState, Topics.SIM_STATE, SENSOR_QOS),
    'xhat': (JointState, Topics.ESTIMATED_STATE, SENSOR_QOS),
    'enc': (JointState, Topics.ENCODERS, SENSOR_QOS),
    'tip': (JointState, Topics.TIP_DEFLECTION_STAMPED, SENSOR_QOS),
    'u': (JointState, Topics.TORQUE_COMMAND, COMMAND_QOS),
    'ref': (JointState, Topics.REFERENCE, COMMAND_QOS),
    'applied': (JointState, Topics.APPLIED_TORQUE, COMMAND_QOS),
    'monitor': (JointState, Topics.MONITOR_STAMPED, COMMAND_QOS),
}
#: Keys whose publishers the collector waits for before the plant starts.
_READY_KEYS = ('x', 'enc', 'tip', 'applied', 'xhat', 'u', 'ref', 'monitor')
#: The node publishing each collected key.
_PUBLISHER = {'x': 'plant', 'enc': 'plant', 'tip': 'plant', 'applied': 'plant',
              'xhat': 'observer', 'u': 'controller', 'ref': 'controller', 'monitor': 'monitor'}
#: Sampled keys whose every step is expected.
_STAMPED_KEYS = ('x', 'xhat', 'enc', 'tip', 'u', 'ref', 'applied', 'monitor')
#: Period of the collector's batches (:meth:`Collector.drain`) [s].
DRAIN_PERIOD = 0.01
#: The nodes that answer ``~/connected`` (``FlexarmNode.serve_connected``).
CONNECTED_NODES = ('observer', 'controller', 'monitor')
#: Plant status counters copied into the run's facts as integers.
_PLANT_COUNTERS = ('commands_on_time', 'commands_missed', 'rejected_commands',
                   'stale_commands')


def align_unstamped(values, expected, start=0, window=5000, rtol=1e-9, atol=1e-15):
    """
    File unstamped samples under the steps whose recomputed value they equal.

    The monitor publishes ``monitor/epsilon`` without a stamp, one message
    per step it sees, in step order. Walking the messages in arrival order,
    each goes to the first step at or after the previous match (within
    ``window`` steps) whose ``expected`` value (recomputed from stamped data)
    it equals; a step whose expected value is unknown (NaN) takes the
    message when no known step within the window matches.

    Parameters
    ----------
    values : sequence of float
        The messages, in arrival order.
    expected : numpy.ndarray, shape (n,)
        The recomputed value of each step, NaN where unknown.
    start : int
        First candidate step.
    window : int
        Steps searched past the previous match.
    rtol, atol : float
        Tolerance of the comparison.

    Returns
    -------
    numpy.ndarray of int, shape (len(values),)
        The step of each message, -1 for none.

    """
    expected = np.asarray(expected, dtype=float)
    n = expected.shape[0]
    out = np.full(len(values), -1, dtype=np.int64)
    ptr = start
    for j, val in enumerate(values):
        if ptr >= n:
            break
        stop = min(n, ptr + window)
        seg = expected[ptr:stop]
        close = np.abs(seg - val) <= atol + rtol * abs(val)
        hits = np.flatnonzero(close)
        if hits.size:
            k = ptr + int(hits[0])
        elif np.isnan(seg[0]):
            k = ptr
        else:
            continue
        out[j] = k
        ptr = k + 1
    return out


class Collector(DrainedSubscriptions, Node):
    """
    Records the graph's samples by step, and the plant's and monitor's statuses.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
        The run (``n_steps``, ``dt``; the model and events for the derived series).
    namespace : str
        Namespace of the graph.
    context : rclpy.context.Context, optional
    collect : bool
        Subscribe to the series' topics; False listens to ``/diagnostics`` and
        ``/clock`` only.
    depth : int, optional
        History depth of the collector's subscriptions (reliability and
        durability are the contract's): deep, so that a collector that falls
        behind catches up instead of losing samples. Default ``n_steps + 100``
        within 100..10000 (much deeper histories make the matching slow).
    name : str
        Node name.

    Notes
    -----
    ``eps`` and ``flags`` hold the ``monitor/stamped`` answers in arrival
    order; the series files them by stamp. :attr:`start_client` calls the
    plant's ``~/start``.

    """

    def __init__(self, scenario, namespace=NAMESPACE, context=None, collect=True,
                 depth=None, name='collector'):
        super().__init__(name, namespace=normalize_namespace(namespace), context=context,
                         start_parameter_services=False)
        self.scenario = scenario
        self.n = int(scenario.n_steps)
        self.dt = float(scenario.dt)
        self.collect = collect
        self.lock = threading.Lock()
        ns = self.get_namespace().rstrip('/')
        self.plant_status_name = status_name(ns, 'plant')
        self.monitor_status_name = status_name(ns, 'monitor')
        self.recorder_status_name = status_name(ns, 'recorder')
        #: The recorder's latest status values (a recorder process reports its matching).
        self.recorder_status = {}
        #: ``sim/events`` payloads (JSON texts) in arrival order: the scenario's
        #: initial events and every event the injector added.
        self.event_payloads = []
        n = self.n
        self.data = {
            'x': np.full((n, 8), np.nan), 'xhat': np.full((n, 8), np.nan),
            'enc': np.full((n, 2), np.nan), 'tip': np.full((n, 1), np.nan),
            'u': np.full((n, 2), np.nan), 'ref': np.full((n, 4), np.nan),
            'applied': np.full((n, 2), np.nan), 'monitor': np.full((n, 2), np.nan),
        }
        self.counts = dict.fromkeys(COLLECTED, 0)
        self.out_of_range = 0
        self.unfiled = 0
        self.eps = []
        self.flags = []
        self.last_k = {key: -1 for key in _STAMPED_KEYS}
        self.first_sample_wall = None
        self.last_sample_wall = None
        self.plant_status = {}
        self.plant_level = None
        self.plant_message = None
        self.complete_wall = None
        self.completions = 0
        self.failure = None
        self.step_timeout_reports = 0
        self.monitor_flags = []
        self.monitor_status = {}
        self.clock_count = 0
        self.clock_ns = None
        self.subs = {}
        if depth is None:
            depth = min(max(n + 100, 100), 10_000)
        self.depth = int(depth)
        if collect:
            for key, (msg_type, topic, contract) in COLLECTED.items():
                qos = QoSProfile(history=contract.history, depth=self.depth,
                                 reliability=contract.reliability,
                                 durability=contract.durability)
                self.subs[key] = self.create_subscription(
                    msg_type, topic, Drained(self._callback(key)), qos, raw=True)
            self.subs['events'] = self.create_subscription(
                String, Topics.EVENTS, self.events_callback, EVENTS_QOS)
        self.subs['diag'] = self.create_subscription(
            DiagnosticArray, Topics.DIAGNOSTICS, self.diagnostics_callback,
            QoSProfile(history=DIAGNOSTICS_QOS.history, depth=1000,
                       reliability=DIAGNOSTICS_QOS.reliability,
                       durability=DIAGNOSTICS_QOS.durability))
        self.subs['clock'] = self.create_subscription(
            Clock, Topics.CLOCK, Drained(self.clock_callback), CLOCK_QOS, raw=True)
        self.start_client = self.create_client(Trigger, 'plant/start')
        #: ``~/connected`` of the loop nodes (their links matched), asked before the start.
        self.connected_clients = {name: self.create_client(Trigger, f'{name}/connected')
                                  for name in CONNECTED_NODES}

    # ------------------------------------------------------------------ callbacks

    def _callback(self, key):
        """Raw callback of a collected topic: decode with the contract's layout, file by step."""
        layout = LAYOUTS[COLLECTED[key][1]]
        arr = self.data[key]
        n, dt = self.n, self.dt
        counts, last = self.counts, self.last_k
        monitor = key == 'monitor'

        def callback(data):
            counts[key] += 1
            now = time.monotonic()
            if self.first_sample_wall is None:
                self.first_sample_wall = now
            self.last_sample_wall = now
            try:
                ns, values = layout.decode(data)
            except MessageError:  # leave the sample missing
                if monitor:
                    self.unfiled += 1
                return
            k = index_from_ns(ns, dt)
            if monitor:
                self.eps.append(float(values[0]))
                self.flags.append(int(values[1]))
            if not 0 <= k < n:
                self.out_of_range += 1
                if monitor:
                    self.unfiled += 1
                return
            arr[k] = values
            if k > last[key]:
                last[key] = k
        return callback

    def drain(self):
        """
        Take and file every message the sample and ``/clock`` subscriptions hold.

        Those subscriptions are not dispatched per message by the executor
        (:mod:`flexarm_ros.nodes.drain`: at 1 kHz that costs more CPU than the
        loop's nodes); the orchestrator's spin thread calls this every
        :data:`DRAIN_PERIOD`, and once more before the series are read.

        Returns
        -------
        int
            Messages taken.

        """
        count = 0
        for sub in self.subs.values():
            callback = sub.callback
            if isinstance(callback, Drained):
                for data in take_all(sub):
                    callback(data)
                    count += 1
        return count

    def events_callback(self, msg):
        """Keep every ``sim/events`` payload: the ground truth of the run's events."""
        self.event_payloads.append(msg.data)

    def events(self, notes=None):
        """Return the run's faults and collisions from ``sim/events`` (scenario and injected)."""
        return events_from_messages(self.event_payloads, notes)

    def clock_callback(self, data):
        """Count ``/clock`` and keep the latest time."""
        self.clock_count += 1
        try:
            self.clock_ns = decode_clock(data)
        except MessageError:
            pass

    def diagnostics_callback(self, msg):
        """Follow the plant's status (completion, timeouts), the recorder's and the monitor's."""
        for status in msg.status:
            if status.name == self.plant_status_name:
                values = {kv.key: kv.value for kv in status.values}
                with self.lock:
                    self.plant_status = values
                    self.plant_level = status.level
                    self.plant_message = status.message
                if status.message == 'run complete':
                    self.completions += 1
                    self.complete_wall = time.monotonic()
                elif status.message.startswith('plant diverged'):
                    self.failure = status.message
                elif status.message == 'step timeout':
                    self.step_timeout_reports += 1
            elif status.name == self.recorder_status_name:
                self.recorder_status = {kv.key: kv.value for kv in status.values}
            elif status.name == self.monitor_status_name:
                values = {kv.key: kv.value for kv in status.values}
                self.monitor_status = values
                stamp = msg.header.stamp
                try:
                    self.monitor_flags.append(
                        (stamp.sec * 1_000_000_000 + stamp.nanosec, int(values['flag'])))
                except (KeyError, ValueError):
                    pass

    # ------------------------------------------------------------------ state

    def ready(self, last=None):
        """
        Whether every node but ``last`` reaches the collector.

        The publishers of the nodes but ``last`` on the collected topics are
        matched (without collection: known in the graph), and the graph knows
        the subscriptions of the observer, the controller and the monitor.
        """
        ns = self.get_namespace().rstrip('/')
        keys = [key for key in _READY_KEYS if _PUBLISHER[key] != last]
        if self.collect:
            if not all(self.subs[key].get_publisher_count() >= 1 for key in keys):
                return False
        elif not all(self.count_publishers(f'{ns}/{COLLECTED[key][1]}') >= 1 for key in keys):
            return False
        enc = int(self.collect) + int(last != 'observer') + int(last != 'monitor')
        est = int(last != 'controller') + int(last != 'monitor')
        return (self.count_subscribers(f'{ns}/{Topics.ENCODERS}') >= enc
                and self.count_subscribers(f'{ns}/{Topics.ESTIMATED_ENCODERS}') >= est)

    @property
    def plant_steps(self):
        """The plant's ``k`` in its last status, or -1."""
        try:
            return int(self.plant_status.get('k', -1))
        except ValueError:
            return -1

    @property
    def step_timeouts(self):
        """Lockstep step timeouts counted by the plant (its last status), or None."""
        try:
            return int(self.plant_status['step_timeouts'])
        except (KeyError, ValueError):
            return None

    def missing(self):
        """Missing samples per stamped key (``monitor``: the epsilon/flag answers)."""
        return {key: int(np.count_nonzero(np.isnan(arr[:, 0]))) for key, arr in self.data.items()}

    def all_in(self):
        """Whether every step of every collected topic is in."""
        if not self.collect:
            return False
        return all(self.last_k[key] == self.n - 1
                   and not np.isnan(self.data[key][:, 0]).any() for key in _STAMPED_KEYS)

    def samples_done(self):
        """Count the leading steps the run covers (1 + the last step of ``sim/state``)."""
        return self.last_k['x'] + 1

    def facts(self):
        """
        Return what the collector saw, for the run's summary.

        Returns
        -------
        dict
            ``step_timeouts`` and the plant's command counters (from its last
            status), the plant's and the collector's sim seconds per wall
            second, the wall time of the stepping, the missing samples per
            key (with collection), the monitor's sample count and the samples
            whose stamp was out of the run.

        """
        status = dict(self.plant_status)
        facts = {'step_timeouts': self.step_timeouts}
        for key in _PLANT_COUNTERS:
            if key in status:
                try:
                    facts[key] = int(status[key])
                except ValueError:
                    facts[key] = status[key]
        if 'sim_seconds_per_wall_second' in status:
            try:
                facts['plant_sim_seconds_per_wall_second'] = float(
                    status['sim_seconds_per_wall_second'])
            except ValueError:
                pass
        done = self.samples_done()
        if self.first_sample_wall is not None and self.last_sample_wall is not None:
            wall = self.last_sample_wall - self.first_sample_wall
            facts['stepping_wall_time'] = round(wall, 3)
            if wall > 0 and done > 1:
                facts['sim_seconds_per_wall_second'] = round((done - 1) * self.dt / wall, 4)
        if self.collect:
            facts['missing_samples'] = {k: v for k, v in self.missing().items() if v}
        if 'samples' in self.monitor_status:
            facts['monitor_samples'] = int(self.monitor_status['samples'])
        facts['out_of_range_samples'] = self.out_of_range
        return facts

    def run_events(self):
        """Return the run's events: those ``sim/events`` announced, else the scenario's."""
        return self.events() if self.event_payloads else list(self.scenario.events)

    # ------------------------------------------------------------------ series

    def series(self, n=None):
        """
        Assemble the series of the first ``n`` steps (default all) as the simulator does.

        Returns
        -------
        dict of numpy.ndarray
            Keyed as :data:`SERIES`; missing samples are NaN (``flag`` holds
            the last known value, ``dls`` False).

        """
        try:
            self.drain()  # what came since the spin thread's last batch
        except Exception:  # noqa: B902 - the context may be gone after the stop
            pass
        n = self.n if n is None else int(n)
        sc = self.scenario
        d = {key: arr[:n].copy() for key, arr in self.data.items()}
        out = {'t': np.arange(n) * self.dt}
        out['x'] = d['x']
        out['xhat'] = d['xhat']
        out['y'] = np.hstack([d['enc'], d['tip']])
        out['u'] = d['u']
        out['ref'] = d['ref']
        rows = perturbations_from_events(self.run_events()).collision_rows
        out['u_motor'], out['u_ext'], _ = split_applied_torque(d['applied'], d['x'], out['t'],
                                                               rows, sc.model)
        # epsilon and flag: monitor/stamped, filed by stamp
        eps = d['monitor'][:, 0]
        known = ~np.isnan(d['monitor'][:, 1])
        flag = np.zeros(n, dtype=np.int8)
        last = 1
        for k in range(n):  # a step without an answer keeps the last flag
            if known[k]:
                last = int(d['monitor'][k, 1])
            flag[k] = last
        out['epsilon'] = eps
        out['flag'] = flag
        out['lambda_min'], out['dls'] = self._observer_health(d)
        return {key: out[key] for key in SERIES}

    def _observer_health(self, d):
        """``lambda_min`` and ``dls`` of the observer steps from the collected estimates."""
        y = np.hstack([d['enc'], d['tip']])
        return observer_health(d['xhat'], y, d['u'], d['ref'], self.dt,
                               AnalysisSettings.from_scenario(self.scenario))
