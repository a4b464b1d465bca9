"""
The four nodes in one process, in lockstep, against the offline simulator.

Every recorded plant state ``x_k``, estimate ``xhat_k``, command ``u_k`` and
monitor flag must equal the series of ``Simulation.from_scenario(sc).run()``
(states to 1e-9). The scenario is derived from ``actuator_fault``, shortened,
with the fault moved inside the run and a shorter dwell so that the flag
switches 1 -> 2 -> 3 within it.

The nodes spin on the executor ``flexarm-run`` gives an in-process graph and
every node process by default, the events executor (the node tests' harness
uses rclpy's SingleThreadedExecutor), each test on a context of its own: a
2 s run takes 1.9 s here, against 5.8 s on the SingleThreadedExecutor (21 s
with three pytest workers busy).
"""

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_helpers import Recorder, RosHarness, wait_for
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, UInt8
import yaml

from flexarm_ros.contract.diagnostics import isolation_result
from flexarm_ros.contract.topics import ISOLATION_QOS, TOPICS, Topics
from flexarm_ros.core.isolation import RESULT_FIELDS
from flexarm_ros.core.params import DEFAULT_CONFIG, load_config
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation
from flexarm_ros.nodes.common import (
    COMMAND_QOS, DIAGNOSTICS_QOS, NODE_NAMES, ns_from_stamp, parse_events, scenario_parameters,
    SENSOR_QOS, stamp_from_ns, stamp_ns, time_from_stamp, write_params_file)
from flexarm_ros.nodes.controller import ControllerNode
from flexarm_ros.nodes.executors import DEFAULT_NODE_EXECUTOR, NODE_EXECUTORS
from flexarm_ros.nodes.monitor import MonitorNode
from flexarm_ros.nodes.observer import ObserverNode
from flexarm_ros.nodes.plant import PlantNode

# `duration=2.0` alone fails validation (the fault starts at 12 s): move it to 1 s.
OVERRIDES = ['duration=2.0', 'events[0].start=1.0', 'monitor.dwell=0.2']
SHORT = ['duration=0.5', 'events[0].start=0.25', 'monitor.dwell=0.1']
ARM2 = ['initial_state=[0.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]', 'monitor.threshold=0.02',
        # model mismatch: the second arm's plant is not its observer's model
        'plant_model={J1: "+5 %", f2: "-4 %"}']


#: Collected JointState keys whose values are the effort.
EFFORT_KEYS = ('u', 'd')


def offline(scenario):
    return Simulation.from_scenario(scenario).run()


@pytest.fixture
def ros():
    """
    Give each test a ROS context of its own on the nodes' default executor.

    Its nodes go with it, as a node process ends (executor, nodes, then the
    context): the events executor was seen to crash (SIGSEGV in its spin
    thread, rclpy issue 1644) when nodes were removed from it while it spun.
    """
    harness = RosHarness(NODE_EXECUTORS[DEFAULT_NODE_EXECUTOR])
    yield harness
    harness.shutdown()


@pytest.fixture
def cleanup(ros):
    """Raise what the test's callbacks raised (its nodes go with its context)."""
    yield
    ros.check()


def _scenario(*extra):
    return apply_overrides(load_scenario('actuator_fault'), list(extra))


class Graph:
    """Observer, controller, monitor and a collector, then the plant, in one namespace."""

    def __init__(self, ros, scenario, params_path, namespace=None, extra=None):
        self.scenario = scenario
        self.per_node = scenario_parameters(scenario)
        # the plant waits 30 s for an answer, not 1 s: with both cores busy (pytest -n 2 or 3)
        # a step was seen answered more than 1 s late, and the held command then parts
        # the run from the offline one (step timeouts have tests of their own)
        self.per_node['plant']['step_timeout'] = 30.0
        write_params_file(params_path, self.per_node, namespace or 'flexarm')
        args = ['--ros-args', '--params-file', str(params_path)]
        if namespace:
            args[1:1] = ['-r', f'__ns:=/{namespace}']
        self.ns = f'/{namespace or "flexarm"}'
        #: The extra topics published by the observer, controller or monitor.
        self.chain_extra = [key for key, (_, topic, _) in (extra or {}).items()
                            if 'plant' not in TOPICS[topic].publishers]
        self.collector = ros.add(Recorder(ros.context, {
            'x': (JointState, 'sim/state', SENSOR_QOS),
            'xhat': (JointState, 'estimated_state', SENSOR_QOS),
            'u': (JointState, 'torque_command', COMMAND_QOS),
            'eps': (Float64, 'monitor/epsilon', COMMAND_QOS),
            'flag': (UInt8, 'monitor/flag', COMMAND_QOS),
            'diag': (DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS),
            **(extra or {}),
        }, name='collector', namespace=self.ns))
        self.observer = ros.add(ObserverNode(context=ros.context, cli_args=args))
        self.controller = ros.add(ControllerNode(context=ros.context, cli_args=args))
        self.monitor = ros.add(MonitorNode(context=ros.context, cli_args=args))
        wait_for(self._chain_matched, 10.0, 'the observer-controller-monitor links')
        self.plant = ros.add(PlantNode(context=ros.context, cli_args=args))
        self.nodes = {'plant': self.plant, 'observer': self.observer,
                      'controller': self.controller, 'monitor': self.monitor}

    def _chain_matched(self):
        obs, ctrl, mon = self.observer, self.controller, self.monitor
        col = self.collector.subscriptions_by_key
        return (obs.estimated_encoders_publisher.get_subscription_count() >= 2
                and obs.estimated_state_publisher.get_subscription_count() >= 1
                and ctrl.torque_publisher.get_subscription_count() >= 2
                and ctrl.reference_publisher.get_subscription_count() >= 1
                and mon.flag_publisher.get_subscription_count() >= 1
                and col['eps'].get_publisher_count() >= 1
                and all(col[key].get_publisher_count() >= 1 for key in self.chain_extra))

    def completed(self):
        return [s for m in self.collector.get('diag') for s in m.status
                if s.name == self.plant.status_name and s.message == 'run complete']

    def wait_done(self, ros, runs=1, timeout=180.0):
        """Wait for the plant's ``run complete`` and for the last messages of the run."""
        n = self.scenario.n_steps

        def done():
            ros.check()
            col = self.collector
            return (len(self.completed()) >= runs and self.observer.steps >= n
                    and all(col.count(key) >= n for key in ('x', 'xhat', 'u', 'eps', 'flag')))
        wait_for(done, timeout, f'the run of {self.ns} to complete')
        return self.completed()

    def series(self, key):
        """Return the recorded ``key`` as an array (n, ...) indexed by sample (stamps)."""
        n, dt = self.scenario.n_steps, self.scenario.dt
        by_stamp = {}
        for msg in self.collector.get(key):
            value = (np.array(msg.effort) if key in EFFORT_KEYS
                     else np.r_[msg.position, msg.velocity])
            by_stamp[ns_from_stamp(msg.header.stamp)] = value
        missing = [k for k in range(n) if stamp_ns(k, dt) not in by_stamp]
        assert not missing, f'{self.ns}: {len(missing)} samples of {key} missing: {missing[:5]}'
        # the observer publishes xhat_n as soon as it has stepped from sample n - 1, and the
        # controller answers it: one sample past the run (the plant has stopped) at most
        extra = set(by_stamp) - {stamp_ns(k, dt) for k in range(n)}
        allowed = {stamp_ns(n, dt)} if key in ('xhat', 'u') else set()
        assert extra <= allowed, f'{self.ns}: {len(by_stamp)} samples of {key}, not {n}'
        return np.array([by_stamp[stamp_ns(k, dt)] for k in range(n)])

    def check_against(self, ref):
        """Compare with the offline series; return the largest state difference."""
        worst = 0.0
        for key in ('x', 'xhat', 'u'):
            diff = np.max(np.abs(self.series(key) - ref[key]))
            assert diff <= 1e-9, f'{self.ns}: max |{key} - offline| = {diff:.3g}'
            worst = max(worst, diff)
        flags = [m.data for m in self.collector.get('flag')]
        assert flags == ref['flag'].tolist(), f'{self.ns}: flag sequence differs'
        eps = np.array([m.data for m in self.collector.get('eps')])
        assert np.max(np.abs(eps - ref['epsilon'])) <= 1e-9
        assert self.plant.timeouts == 0 and self.plant.rejected == 0
        assert self.observer.samples_lost == 0 and self.observer.held_input_steps == 0
        assert self.observer.steps == self.scenario.n_steps
        return worst


def test_stamps_round_trip():
    for dt in (1e-3, 1e-4, 1e-5, 2.5e-3, 1e-2):
        for k in (0, 1, 7, 999, 1000, 123_457, 3_600_000):
            stamp = stamp_from_ns(stamp_ns(k, dt))
            assert abs(time_from_stamp(stamp) - k * dt) < 1e-9
            assert ns_from_stamp(stamp) == stamp_ns(k, dt)


def test_params_file_of_a_scenario(tmp_path):
    sc = _scenario(*OVERRIDES)
    per_node = scenario_parameters(sc)
    assert set(per_node) == set(NODE_NAMES)
    path = write_params_file(tmp_path / 'p.yaml', per_node, '/arm2')
    doc = yaml.safe_load(open(path, encoding='utf-8'))
    assert set(doc) == {f'/arm2/{n}' for n in NODE_NAMES}
    params = doc['/arm2/plant']['ros__parameters']
    assert params['model']['l1'] == 0.3 and params['sensors']['profile'] == 'ideal'
    assert '&' not in open(path, encoding='utf-8').read()  # no YAML anchors
    faults = parse_events(per_node['plant']['events']).faults
    assert len(faults) == 1 and faults[0].start == 1.0 and math.isinf(faults[0].end)
    assert per_node['observer']['observer.field'] == sc.observer.field
    assert per_node['controller']['reference.type'] == 'sinusoid'


@pytest.mark.parametrize('node_class', [PlantNode, ObserverNode, ControllerNode, MonitorNode])
def test_shared_parameter_file_loads(ros, cleanup, tmp_path, node_class):
    """``--params-file config/flexarm.yaml`` (the ``/**`` entry) sets the shared values."""
    cfg = load_config()
    cfg['model']['l2'] = 0.75
    cfg['controller']['kp'] = [2.5, 1.5]
    cfg['observer']['eta'] = 0.125
    cfg['monitor']['threshold'] = 0.075
    path = tmp_path / 'shared.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': cfg}}), encoding='utf-8')
    node = ros.add(node_class(context=ros.context, namespace='/shared_file',
                              cli_args=['--ros-args', '--params-file', str(path)]))
    expected = {'model.l2': 0.75, 'controller.kp': [2.5, 1.5], 'observer.eta': 0.125,
                'monitor.threshold': 0.075}
    declared = {k: v for k, v in expected.items() if node.has_parameter(k)}
    assert declared, 'the node declares none of the shared parameters'
    for key, value in declared.items():
        assert node.get_parameter(key).value == value, key
    default = ros.add(node_class(context=ros.context, namespace='/default_file',
                                 cli_args=['--ros-args', '--params-file', DEFAULT_CONFIG]))
    defaults = load_config()
    for key in declared:
        section, name = key.split('.')
        assert default.get_parameter(key).value == defaults[section][name], key


@pytest.mark.slow
def test_one_graph_matches_the_offline_run(ros, cleanup, tmp_path, record_property):
    sc = _scenario(*OVERRIDES)
    ref = offline(sc)
    assert set(ref['flag'].tolist()) == {1, 2, 3}
    graph = Graph(ros, sc, tmp_path / 'graph.yaml')
    for name, params in graph.per_node.items():
        node = graph.nodes[name]
        assert node.get_namespace() == '/flexarm'
        # time comes from the stamps of the inputs: no /clock subscription in the loop
        assert node.get_parameter('use_sim_time').value is False
        for key, value in params.items():
            got = node.get_parameter(key).value
            assert got == value or list(got) == value, (name, key)
    done = graph.wait_done(ros)
    assert done[0].level == DiagnosticStatus.OK
    worst = graph.check_against(ref)
    record_property('max_state_difference', worst)
    record_property('sim_seconds_per_wall_second', graph.plant.throughput)
    print(f'lockstep: {graph.plant.throughput:.3f} sim s per wall s, max |x - offline| = '
          f'{worst:.3g}')
    # after the run the plant stays alive and answers requests
    assert graph.plant.complete and graph.plant.plant.k == sc.n_steps
    assert graph.plant.get_parameter('duration').value == 2.0


def test_residual_detector_matches_the_offline_run(ros, cleanup, tmp_path):
    """The monitor's d_hat, residual flag and isolation equal the offline series."""
    # a short activation: the flag reaches 2 before the fault at 1 s
    sc = _scenario(*OVERRIDES, 'monitor.detector=both', 'monitor.residual_activation=0.2')
    ref = offline(sc)
    assert set(ref['residual_flag'].tolist()) == {1, 2, 3} and len(ref['isolation'])
    graph = Graph(ros, sc, tmp_path / 'graph.yaml', extra={
        'd': (JointState, 'monitor/disturbance', COMMAND_QOS),
        'rflag': (UInt8, 'monitor/residual_flag', COMMAND_QOS),
        'iso': (DiagnosticStatus, 'monitor/isolation', ISOLATION_QOS)})
    graph.wait_done(ros)
    n = sc.n_steps
    wait_for(lambda: graph.collector.count('d') >= n and graph.collector.count('rflag') >= n,
             30.0, 'the residual detector to answer every sample')
    graph.check_against(ref)
    diff = np.max(np.abs(graph.series('d') - ref['disturbance']))
    assert diff <= 1e-9, f'max |d_hat - offline| = {diff:.3g}'
    assert [m.data for m in graph.collector.get('rflag')] == ref['residual_flag'].tolist()
    decisions = [isolation_result(m) for m in graph.collector.get('iso')]
    # the node's times are the stamps / 1e9, the offline ones k dt: equal to rounding
    got = np.array([[r[k] for k in RESULT_FIELDS] for r in decisions])
    assert got.shape == ref['isolation'].shape
    assert np.array_equal(np.isnan(got), np.isnan(ref['isolation']))
    assert np.nanmax(np.abs(got - ref['isolation'])) <= 1e-9
    assert graph.monitor.rejected == 0 and graph.monitor.decisions == len(ref['isolation'])


def _period_starts(n, rate):
    """Return the k < n of the first samples (dt = 1 ms) of each period of 1 / rate (integer)."""
    return [k for k in range(n) if k == 0 or (k * rate) // 1000 != ((k - 1) * rate) // 1000]


def test_viewer_copies_carry_the_first_sample_of_each_period(ros, cleanup, tmp_path):
    """Check that ``viz/*`` carry exactly the samples that start a period of 1 / viz_rate."""
    sc = _scenario(*SHORT)
    assert sc.dt == 1e-3
    ref = offline(sc)
    graph = Graph(ros, sc, tmp_path / 'viz.yaml', 'viz', extra={
        'vx': (JointState, Topics.VIZ_STATE, SENSOR_QOS),
        'vxhat': (JointState, Topics.VIZ_ESTIMATED_STATE, SENSOR_QOS),
        'vref': (JointState, Topics.VIZ_REFERENCE, COMMAND_QOS),
        'vflag': (UInt8, Topics.VIZ_FLAG, COMMAND_QOS),
        'ref': (JointState, Topics.REFERENCE, COMMAND_QOS)})
    rate = graph.plant.param_values['viz_rate']
    assert rate == 30.0 and all(node.param_values['viz_rate'] == rate
                                for node in graph.nodes.values())
    graph.wait_done(ros)
    n = sc.n_steps
    starts = _period_starts(n, 30)
    assert starts[:4] == [0, 34, 67, 100] and len(starts) == 15
    # the observer's estimate and the controller's reference of sample n (one past the
    # run) start a period too (n * 30 / 1000 = 15): published, as their full topics are
    after = _period_starts(n + 1, 30)[len(starts):]
    col = graph.collector
    wait_for(lambda: all(col.count(key) >= len(starts) for key in ('vx', 'vflag'))
             and all(col.count(key) >= len(starts) + len(after) for key in ('vxhat', 'vref')),
             30.0, 'the viewer copies')
    full = {key: {ns_from_stamp(m.header.stamp): m for m in col.get(key)}
            for key in ('x', 'xhat', 'ref')}
    for key, viz, extra in (('x', 'vx', []), ('xhat', 'vxhat', after), ('ref', 'vref', after)):
        msgs = col.get(viz)
        stamps = [ns_from_stamp(m.header.stamp) for m in msgs]
        assert stamps == [stamp_ns(k, sc.dt) for k in starts + extra], key
        for m, stamp in zip(msgs, stamps):
            same = full[key][stamp]
            assert (list(m.name), list(m.position), list(m.velocity)) == \
                (list(same.name), list(same.position), list(same.velocity)), (key, stamp)
    vx = np.array([np.r_[m.position, m.velocity] for m in col.get('vx')])
    assert np.max(np.abs(vx - ref['x'][starts])) <= 1e-9
    assert [m.data for m in col.get('vflag')] == ref['flag'][starts].tolist()


@pytest.mark.slow
def test_two_namespaced_graphs_do_not_cross_talk(ros, cleanup, tmp_path, record_property):
    scenarios = {'arm1': _scenario(*SHORT), 'arm2': _scenario(*SHORT, *ARM2)}
    refs = {ns: offline(sc) for ns, sc in scenarios.items()}
    assert not np.array_equal(refs['arm1']['x'], refs['arm2']['x'])
    graphs = {ns: Graph(ros, sc, tmp_path / f'{ns}.yaml', ns) for ns, sc in scenarios.items()}
    for ns, graph in graphs.items():
        assert graph.plant.get_namespace() == f'/{ns}'
        assert graph.plant.get_parameter('initial_state').value == list(scenarios[ns].x0)
        sc = scenarios[ns]
        plant_j1 = sc.plant_model_values['J1'] if sc.plant_model_values else sc.model.J1
        assert graph.plant.get_parameter('model.J1').value == plant_j1
        assert graph.nodes['observer'].get_parameter('model.J1').value == sc.model.J1
    for graph in graphs.values():
        graph.wait_done(ros)
    for ns, graph in graphs.items():
        graph.check_against(refs[ns])
        record_property(f'{ns}_sim_seconds_per_wall_second', graph.plant.throughput)


def test_plant_resumes_from_where_it_stopped(ros, cleanup, tmp_path):
    """A live ``duration`` increase continues the same run (no restart of k)."""
    graph = Graph(ros, _scenario('duration=0.05', 'events[0].start=0.02'),
                  tmp_path / 'resume.yaml', 'resume')
    graph.wait_done(ros, timeout=60.0)
    client = ros.parameter_client(graph.collector, graph.plant)
    result = ros.result(client.set_parameters([Parameter('duration', value=0.1)]))
    assert result.results[0].successful, result.results[0].reason
    graph.scenario = _scenario('duration=0.1', 'events[0].start=0.02')
    graph.wait_done(ros, runs=2, timeout=60.0)
    graph.check_against(offline(graph.scenario))
