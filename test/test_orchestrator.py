"""
The orchestrator (``flexarm-run``): the whole graph against the offline simulator.

The node graph runs through :func:`flexarm_ros.orchestrator.run_graph` in
lockstep, as separate processes and in one process, on shortened versions of
the paper's scenarios; the collected series must equal
``Simulation.from_scenario(sc).run()`` (states to 1e-9) and the monitor must
detect the events within the bounds of ``test_paper.py``. Killed node
processes, a node that dies, bad input and Ctrl-C are checked through the
API and through the command line. The ``FAULT`` run of each mode is run
once, recorded, and shared by the tests of its series and of its recording
(``fault_runs``): the run's bag holds every topic of the graph from step 0 on,
its ``sim/state`` equal to the collected and the offline series. Command
lines record into ``tmp_path`` or not at all (``--no-record``), never into the
working directory. DDS is isolated: a domain of the test run's own, localhost
discovery (``ros_helpers.isolate_dds``). The graphs of the killed, dead and
failing nodes leave out the markers node, which plays no part there (a node
process less to start); the ``FAULT`` runs and the Ctrl-C test start it, as
``flexarm-run`` does by default.
"""

import datetime
import io
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import types

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from ros_helpers import isolate_dds, wait_for
import yaml

from flexarm_ros.bag import BagError, open_bag
from flexarm_ros.cli.run import default_record_path
from flexarm_ros.core.metrics import summarize
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import SERIES, Simulation
from flexarm_ros.nodes.common import index_from_ns, ns_from_stamp, Topics
from flexarm_ros.orchestrator import (
    align_unstamped, check_record_path, EXECUTORS, graph_node_names, GraphRun, node_command,
    normalize_namespace, ros_environment, run_graph, RunOptions)
from flexarm_ros.orchestrator.forked import pid_ended

DOMAIN = isolate_dds()

# actuator_fault with a 0.2 s dwell (as test_graph_lockstep.py) converges (flag 1 -> 2)
# at 0.66 s: the fault moved from 12 s to 1 s is detected at 1.80 s offline, so a
# 2 s run shows 1 -> 2 -> 3.
FAULT = ['duration=2', 'events[0].start=1', 'monitor.dwell=0.2']
# collisions with O1 at 1-1.5 s and O2e at 3.5-4.5 s, dwell 0.2 s: detected at 1.56 s
# and 4.12 s offline, the flag back to 2 at 2.81 s in between (1 -> 2 -> 3 -> 2 -> 3).
COLLISIONS = ['duration=5', 'monitor.dwell=0.2', 'events[0].start=1', 'events[0].end=1.5',
              'events[1].start=3.5', 'events[1].end=4.5']
TOL = 1e-9
#: Share of the samples of a best-effort stream (sim/state, estimated_state, the
#: sensors) the collector or the recorder may lose on a loaded machine (2.3 %
#: seen at load 6-9 on 2 cores, none on a quiet one); the loop itself loses none
#: (no step timeout), and the reliable streams must be complete.
BEST_EFFORT_LOSS = 0.05


#: The lockstep plant of the runs compared with the offline ones waits 30 s for an
#: answer instead of 1 s: with both cores busy (pytest -n 2 or 3 on two), a node process
#: was seen to answer a step more than 1 s late, and the held command then parts
#: the run from the offline one (step timeouts have tests of their own).
PATIENT = {'plant': {'step_timeout': 30.0}}


def _scenario(name, overrides):
    return apply_overrides(load_scenario(name), overrides)


@pytest.fixture(scope='module')
def offline():
    """Offline runs of the scenarios, computed once."""
    cache = {}

    def get(name, overrides):
        key = (name, tuple(overrides))
        if key not in cache:
            sc = _scenario(name, overrides)
            sim = Simulation.from_scenario(sc)
            cache[key] = (sc, sim, sim.run())
        return cache[key]
    return get


@pytest.fixture(scope='module')
def fault_runs(offline, tmp_path_factory):
    """
    Run the recorded ``FAULT`` graph once per mode, for the tests that share it.

    ``get(mode)`` returns ``(result, log, path, namespace)``: the run's result,
    its nodes' output (``processes``) and the path of its recording.
    """
    cache = {}

    def get(mode):
        if mode not in cache:
            sc, _, _ = offline('actuator_fault', FAULT)
            ns = 'rec_' + mode.replace('-', '_')
            path = tmp_path_factory.mktemp(ns) / 'run.mcap'
            out = io.StringIO()
            result = run_graph(sc, RunOptions(mode=mode, namespace=ns, record=str(path),
                                              output=out, node_params=PATIENT))
            cache[mode] = (result, out.getvalue(), path, ns)
        return cache[mode]
    return get


def _check_series(result, ref):
    """Compare the collected series with the offline ones; return the largest state difference."""
    series = result.series
    assert set(series) == set(SERIES)
    n = len(ref['t'])
    assert all(len(v) == n for v in series.values())
    worst = 0.0
    for key in ('x', 'xhat', 'y', 'u', 'ref', 'u_motor', 'u_ext', 'epsilon'):
        got = np.asarray(series[key], dtype=float).reshape(n, -1)
        want = np.asarray(ref[key], dtype=float).reshape(n, -1)
        # a row is missing if any of its columns is (y joins encoders and tip, two topics)
        missing = np.flatnonzero(np.isnan(got).any(axis=1))
        if key in ('u', 'ref'):  # reliable, and the plant starts once all are connected
            assert missing.size == 0, (key, missing[:10])
        else:  # best effort (for epsilon: the monitor's inputs) may lose a few samples
            assert missing.size <= BEST_EFFORT_LOSS * n, (
                f'{key}: {missing.size} samples missing: {missing[:20]}', result.graph)
        ok = ~np.isnan(got).any(axis=1)
        diff = np.max(np.abs(got[ok] - want[ok]))
        assert diff <= TOL, f'max |{key} - offline| = {diff:.3g}'
        if key in ('x', 'xhat'):
            worst = max(worst, diff)
    # the monitor's answers filed by their stamps (monitor/stamped), from step 0 on
    answered = ~np.isnan(series['epsilon'])
    assert answered[0]
    np.testing.assert_array_equal(series['flag'][answered], ref['flag'][answered])
    np.testing.assert_array_equal(series['t'], ref['t'])
    have = ~np.isnan(series['lambda_min'])
    np.testing.assert_array_equal(series['dls'][have], ref['dls'][have])
    # lambda_min comes out of a bisection: agreement to its tolerance, not to the bit
    np.testing.assert_allclose(series['lambda_min'][have], ref['lambda_min'][have],
                               rtol=1e-3, atol=1e-5)
    return worst


def _check_detected(series, sim, sc):
    """Every event detected with the bounds of test_paper.py; no alarm before."""
    summary = summarize(series, sim.events, sc.dt, sc.name)
    for event in summary['events']:
        bound = 5.0 if event['kind'] == 'actuator_fault' else 4.0
        assert event['detected'], summary['flag_switches']
        assert sc.monitor.dwell <= event['detection_delay'] <= bound, event
    assert not summary['flag3_before_first_event']
    assert summary['false_alarms']['count'] == 0
    return summary


# ----------------------------------------------------------------------------
# Pieces.

def test_start_order_and_commands(tmp_path):
    names = graph_node_names({'plant': {}, 'observer': {}, 'controller': {}, 'monitor': {}})
    assert names[0] == 'plant' and names[-1] == 'controller'
    assert set(names) >= {'plant', 'observer', 'controller', 'monitor'}
    cmd = node_command('observer', tmp_path / 'p.yaml', '/arm2', python='py')
    assert cmd == ['py', '-m', 'flexarm_ros.nodes.observer', '--ros-args', '--params-file',
                   str(tmp_path / 'p.yaml'), '-r', '__ns:=/arm2']


@pytest.mark.parametrize('given, expected', [
    ('flexarm', '/flexarm'), ('/arm2/', '/arm2'), ('robots/arm_1', '/robots/arm_1')])
def test_namespace(given, expected):
    assert normalize_namespace(given) == expected


@pytest.mark.parametrize('bad', ['', '/', '9arm', 'arm-2', 'a//b'])
def test_bad_namespace(bad):
    with pytest.raises(ValueError, match='namespace'):
        normalize_namespace(bad)


def test_environment_of_the_nodes():
    env = ros_environment(17, {'PATH': '/bin'})
    assert env['ROS_DOMAIN_ID'] == '17' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    kept = ros_environment(None, {'ROS_DOMAIN_ID': '5', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
    assert kept['ROS_DOMAIN_ID'] == '5' and kept['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    with pytest.raises(ValueError, match='domain-id'):
        ros_environment(300, {})


def test_options_are_checked():
    for kwargs, match in (({'mode': 'threads'}, 'mode'), ({'executor': 'x'}, 'executor'),
                          ({'clock_mode': 'fast'}, 'clock_mode'), ({'timeout': -1.0}, 'timeout')):
        with pytest.raises(ValueError, match=match):
            RunOptions(**kwargs).check()


def test_record_path_is_checked(tmp_path):
    path = tmp_path / 'run.mcap'
    assert check_record_path(path) == str(path)
    for bad, match in ((tmp_path / 'run.bag', 'expected a .mcap file'),
                       (tmp_path / 'no_dir' / 'run.mcap', 'does not exist'),
                       (tmp_path, 'expected a .mcap file')):
        with pytest.raises(ValueError, match=match):
            check_record_path(bad)
    (tmp_path / 'dir.mcap').mkdir()
    with pytest.raises(ValueError, match='is a directory'):
        check_record_path(tmp_path / 'dir.mcap')
    path.write_bytes(b'old')
    with pytest.raises(ValueError, match='exists'):
        RunOptions(record=str(path)).check()
    RunOptions(record=str(path), record_overwrite=True).check()
    assert path.read_bytes() == b'old'  # checked, not touched
    when = datetime.datetime(2024, 5, 6, 7, 8, 9)
    assert default_record_path('my fault/1', str(tmp_path), when) == str(
        tmp_path / 'flexarm_my_fault_1_20240506_070809.mcap')


class _GraphView:
    """The collector's graph view and recorder status, as :class:`Recording` asks them."""

    def __init__(self, ns, topics, recorder_status):
        self.topics = topics
        self.recorder_status = recorder_status
        self.ns = ns

    def get_topic_names_and_types(self):
        return [(name, ['t']) for name in self.topics]

    def get_publishers_info_by_topic(self, name):
        return [types.SimpleNamespace(node_name=node, node_namespace=self.ns)
                for node in self.topics[name]]


def test_a_recorder_process_counts_once_its_status_reports_every_topic_matched(tmp_path):
    """The plant starts after the recorder process says its subscriptions matched the graph."""
    from flexarm_ros.orchestrator.recording import Recording
    ns = '/match'
    rec = Recording(load_scenario('nominal'), RunOptions(record=str(tmp_path / 'r.mcap')),
                    str(tmp_path), ns)
    rec.recorder = object()  # a process: the graph view cannot tell its matches
    topics = {f'{ns}/{Topics.TORQUE_COMMAND}': ['controller'], '/clock': ['plant'],
              '/diagnostics': ['plant', 'recorder'], f'{ns}/rec_only': ['recorder'],
              '/elsewhere': ['plant']}
    assert sorted(rec.graph_topics(_GraphView(ns, topics, {}))) == [
        '/clock', '/diagnostics', f'{ns}/{Topics.TORQUE_COMMAND}']
    for status, lacks in (({}, 'no status'),
                          ({'topics': '3', 'unmatched': '1'}, '1 of its 3 topics not matched'),
                          ({'topics': '2', 'unmatched': '0'}, '3 in the graph'),
                          ({'topics': 'x', 'unmatched': '0'}, 'no status')):
        missing = rec.unmatched_topics(_GraphView(ns, topics, status))
        assert len(missing) == 1 and lacks in missing[0], (status, missing)
    assert rec.unmatched_topics(_GraphView(ns, topics, {'topics': '3', 'unmatched': '0'})) == []


def test_unstamped_samples_are_filed_by_value():
    expected = np.array([0.5, 0.4, np.nan, 0.3, 0.2, 0.1, 0.05])
    # step 1 lost by the monitor, step 2 unknown to the collector, step 6 not yet in
    steps = align_unstamped([0.5, 0.3000000000001, 0.2, 0.1], expected)
    np.testing.assert_array_equal(steps, [0, 3, 4, 5])
    steps = align_unstamped([0.5, 0.77, 0.4], expected)  # a value matching nothing
    np.testing.assert_array_equal(steps, [0, -1, 1])
    np.testing.assert_array_equal(align_unstamped([0.4, 0.9], expected), [1, 2])


# ----------------------------------------------------------------------------
# The graph against the offline simulator.

@pytest.mark.slow
def test_separate_processes_match_the_offline_run(offline, fault_runs, record_property):
    sc, sim, ref = offline('actuator_fault', FAULT)
    result, log, _, _ = fault_runs('processes')
    assert result.status == 'ok', result.error
    # the plant waited for ~/start, called once every node was connected; no subscriber
    # with an incompatible QoS (the former start gate) on the plant's topics
    assert '[flexarm-run] plant: started (lockstep, k = 0)' in log
    assert 'incompatible' not in log.lower(), [ln for ln in log.splitlines()
                                               if 'incompatible' in ln.lower()]
    # the stop is clean: no node logs a FATAL line (the observer's watchdog timer did,
    # when Python's SIGINT handler raised KeyboardInterrupt inside the callback)
    assert '[FATAL]' not in log, [ln for ln in log.splitlines() if '[FATAL]' in ln]
    graph = result.graph
    assert graph['nodes'][-1] == 'controller' and graph['mode'] == 'processes'
    assert graph['step_timeouts'] == 0, (graph, [ln for ln in log.splitlines()
                                                 if 'torque command' in ln or 'WARN' in ln])
    worst = _check_series(result, ref)
    _check_detected(result.series, sim, sc)
    # a clean shutdown: every node ended on SIGINT with status 0, one after the other,
    # the last started first
    assert result.died == []
    stop = graph['stop']
    assert list(stop) == graph['nodes'][::-1], stop
    assert {v['ended_by'] for v in stop.values()} == {'SIGINT'}, stop
    failed = {name: code for name, code in result.exit_codes.items() if code != 0}
    assert not failed, (failed, [ln for ln in log.splitlines()
                                 if any(ln.startswith(f'[{name}]') for name in failed)][-40:])
    speed = graph.get('sim_seconds_per_wall_second')
    record_property('processes_sim_seconds_per_wall_second', speed)
    print(f'processes: {speed} sim s per wall s, max |x - offline| = {worst:.3g}, '
          f'missing at the collector: {graph.get("missing_samples")}')


@pytest.mark.slow
def test_one_process_matches_the_offline_run(offline, fault_runs, record_property):
    sc, sim, ref = offline('actuator_fault', FAULT)
    result = fault_runs('in-process')[0]
    assert result.status == 'ok', result.error
    _check_series(result, ref)
    assert result.graph['step_timeouts'] == 0
    _check_detected(result.series, sim, sc)
    assert result.exit_codes == {}
    record_property('in_process_sim_seconds_per_wall_second',
                    result.graph.get('sim_seconds_per_wall_second'))


@pytest.mark.slow
def test_collisions_detected_in_one_process(offline):
    sc, sim, ref = offline('collisions', COLLISIONS)
    result = run_graph(sc, RunOptions(mode='in-process', namespace='collide',
                                      node_params=PATIENT))
    assert result.status == 'ok', result.error
    _check_series(result, ref)
    summary = _check_detected(result.series, sim, sc)
    assert [e['kind'] for e in summary['events']] == ['collision', 'collision']


#: Topics of the graph, relative to its namespace (the recording tests).
GRAPH_TOPICS = (Topics.ENCODERS, Topics.TIP_DEFLECTION, Topics.TIP_DEFLECTION_STAMPED,
                Topics.TORQUE_COMMAND, Topics.REFERENCE, Topics.ESTIMATED_STATE,
                Topics.ESTIMATED_ENCODERS, Topics.EPSILON, Topics.FLAG, Topics.SIM_STATE,
                Topics.APPLIED_TORQUE, Topics.EVENTS, Topics.MARKERS, Topics.VIZ_STATE,
                Topics.VIZ_ESTIMATED_STATE, Topics.VIZ_REFERENCE, Topics.VIZ_FLAG)


def _stamped(bag, topic):
    """``(message, decoded)`` pairs of a stamped topic."""
    return [(m, bag.decode(m)) for m in bag.messages(topics=[topic])]


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['processes', 'in-process'])
def test_the_recording_holds_every_topic_and_the_series(offline, fault_runs, mode):
    sc, sim, ref = offline('actuator_fault', FAULT)
    result, _, path, ns = fault_runs(mode)
    assert result.status == 'ok', result.error
    recording = result.graph['recording']
    assert recording['complete'] and recording['error'] is None, recording
    n, dt_ns = sc.n_steps, round(sc.dt * 1e9)
    with open_bag(path) as bag:
        assert (recording['messages'], recording['topics']) == (bag.message_count,
                                                                len(bag.topics))
        expected = {f'/{ns}/{topic}' for topic in GRAPH_TOPICS} | {'/clock', '/diagnostics'}
        assert expected <= set(bag.topics), expected - set(bag.topics)
        meta = bag.metadata('flexarm')
        assert meta['source'] == 'recorder' and meta['namespace'] == f'/{ns}'
        assert yaml.safe_load(meta['scenario']) == yaml.safe_load(yaml.safe_dump(sc.to_dict()))
        # sim/state: every recorded sample is the collector's and the offline one
        x = np.full((n, 8), np.nan)
        for m, msg in _stamped(bag, f'/{ns}/{Topics.SIM_STATE}'):
            stamp = ns_from_stamp(msg.header.stamp)
            assert m.publish_time_ns == stamp and m.log_time_ns <= n * dt_ns  # sim time
            x[index_from_ns(stamp, sc.dt)] = list(msg.position) + list(msg.velocity)
        have = ~np.isnan(x[:, 0])
        assert have[0] and np.count_nonzero(have) >= (1 - BEST_EFFORT_LOSS) * n
        assert np.max(np.abs(x[have] - ref['x'][have])) <= TOL
        both = have & ~np.isnan(result.series['x'][:, 0])
        assert np.max(np.abs(x[both] - result.series['x'][both])) <= TOL
        # step 0 of the sensors, the estimate and the command are in
        for topic in (Topics.ENCODERS, Topics.TIP_DEFLECTION_STAMPED, Topics.ESTIMATED_STATE,
                      Topics.TORQUE_COMMAND):
            stamps = [ns_from_stamp(msg.header.stamp)
                      for _, msg in _stamped(bag, f'/{ns}/{topic}')]
            assert stamps and min(stamps) == 0, topic
        clocks = [ns_from_stamp(msg.clock) for _, msg in _stamped(bag, '/clock')]
        assert clocks[0] == 0 and max(clocks) >= (n - 1) * dt_ns
        names = {status.name for _, msg in _stamped(bag, '/diagnostics')
                 for status in msg.status}
        assert {f'/{ns}/plant: plant', f'/{ns}/recorder: recorder'} <= names
        events = [json.loads(msg.data) for _, msg in _stamped(bag, f'/{ns}/{Topics.EVENTS}')]
        assert [(e['type'], e['start']) for e in events] == [
            (ev.type, ev.start) for ev in sc.events]
        qos = bag.topics[f'/{ns}/{Topics.EVENTS}'].qos_profiles
        assert qos and all(q.durability.name == 'TRANSIENT_LOCAL' for q in qos)
    if mode == 'processes':
        assert result.exit_codes['recorder'] == 0


# ----------------------------------------------------------------------------
# Failures.

def _flag_changes(collector, start=0):
    flags = collector.flags[start:]
    return [f for i, f in enumerate(flags) if i == 0 or f != flags[i - 1]]


def _set_plant(run, **values):
    """Set the plant's parameters live, through the collector's node; assert they were taken."""
    client = AsyncParameterClient(run.collector, f"{run.namespace.rstrip('/')}/plant")
    wait_for(lambda: run.check() and client.services_are_ready(), 30.0,
             "the plant's parameter services")
    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    wait_for(lambda: run.check() and future.done(), 30.0, 'the plant to set parameters')
    assert all(r.successful for r in future.result().results), future.result()


@pytest.mark.slow
def test_killed_nodes_leave_the_plant_running_and_the_graph_recovers(record_property):
    """SIGKILL the controller, then the observer; restart each; the loop closes again."""
    # the flag reaches 2 at 0.96 s with a 0.5 s dwell; offline (bench/observer_restart.py),
    # an observer restarted from initial_estimate at 1.42-1.86 s has converged again by
    # 2.8-3.3 s (a monitor that is not reset would go 2 -> 3 -> 2), one restarted at 1.90 s
    # or later re-arms, then flags a false anomaly at 4.3 s. Each kill is made at a fixed
    # sim time: the plant's ``duration`` holds it there (``run complete``), a larger one
    # resumes it, so the restart's sim time does not depend on how far the collector
    # lags the plant (0.5 s of sim time seen under load, the two CI failures: restarts at
    # about 1.98 s). The plant steps on without the dead node.
    sc = _scenario('actuator_fault', ['duration=5', 'events=[]', 'monitor.dwell=0.5'])
    opts = RunOptions(mode='processes', namespace='kill', markers=False,
                      node_params={'plant': {'step_timeout': 0.1, 'duration': 1.0}})
    with GraphRun(sc, opts) as run:
        col = run.collector
        dead = {}
        for n, (victim, at, until) in enumerate((('controller', 1.0, 1.4),
                                                 ('observer', 1.4, sc.duration))):
            wait_for(lambda: run.check() and col.completions > n, 120.0,
                     f'the plant held at {at} s')
            assert int(col.plant_status['k']) == round(at / sc.dt), col.plant_status
            if n == 0:  # converged before the first kill (the niced monitor may lag)
                wait_for(lambda: run.check() and 2 in col.flags, 60.0, 'flag 2 (converged)')
            run.kill(victim)
            clock0, timeouts0 = col.clock_ns, col.step_timeouts
            _set_plant(run, duration=until)
            # the plant keeps stepping (with the held command) and counting timeouts
            wait_for(lambda: run.check() and col.step_timeouts >= timeouts0 + 5,
                     30.0, f'step timeouts with the {victim} dead')
            assert col.clock_ns > clock0 and run.processes['plant'].running
            flags_before = len(col.flags)
            run.restart(victim)
            # the loop closes again: the plant reaches its next hold answered on time for
            # all but the samples the dead node missed (its own count, in its status)
            wait_for(lambda: run.check() and col.completions > n + 1, 120.0,
                     f'the plant to reach {until} s after the {victim} restart')
            dead[victim] = col.step_timeouts - timeouts0
            assert 5 <= dead[victim] < round((until - at) / sc.dt) - 100, (victim, dead)
        record_property('samples_without_answer', dead)
        # the restarted observer's first estimate answers sample 1400 + dead samples
        assert 1.4 + dead['observer'] * sc.dt < 1.8, dead
        # the plant completed three times (held twice): the run ends with its last sample
        assert run.wait(lambda: col.completions >= 3 and run.finished()) == 'ok', run.error
        # the restarted observer starts from initial_estimate: the monitor sees a new
        # estimated_encoders publisher, resets to flag 1 and re-arms
        changes = _flag_changes(col, flags_before)
        # the monitor's own account: its /diagnostics status at every flag change
        stamped = [(round(ns * 1e-9, 3), f) for i, (ns, f) in enumerate(col.monitor_flags)
                   if i == 0 or f != col.monitor_flags[i - 1][1]]
        record_property('flags_after_observer_restart', changes)
        record_property('monitor_flag_changes', stamped)
        print(f'flag after the observer restart: {changes}; monitor flag changes (t, flag): '
              f'{stamped}; {col.step_timeouts} step timeouts in all')
        assert 1 in changes, changes
        first = changes.index(1)  # the answers filed before the reset keep the old flag
        assert changes[:first] in ([], [2]) and changes[first:] == [1, 2], changes
        # (the monitor resets when it has both the new writer and its estimates: a
        # monitor starved of CPU (niced) was seen to do so at 2.92 s)
        restarted = [f for ns, f in col.monitor_flags if ns * 1e-9 > 1.4]
        assert 1 in restarted and restarted[-1] == 2, stamped
        assert col.monitor_status['resets'] == '1', col.monitor_status
        assert col.step_timeouts >= 10
        # and the estimate is back near the state (how near depends on the sim time at
        # which the restarted observer came up: offline 0.025 rad at 1.42 s, 0.074 rad
        # at 1.78 s; the monitor's epsilon < 0.05 rad^2 above is the paper's own test)
        x, xhat = col.data['x'], col.data['xhat']
        err = np.abs(x[-1, :2] - xhat[-1, :2])
        assert np.all(err < 0.1), err
    assert run.died == []


@pytest.mark.slow
def test_a_node_that_fails_to_start_fails_the_run():
    sc = _scenario('actuator_fault', ['duration=1', 'events[0].start=0.5'])
    opts = RunOptions(mode='processes', namespace='bad', markers=False,
                      node_params={'monitor': {'monitor.dwell': -1.0}}, start_timeout=60.0)
    result = run_graph(sc, opts)
    assert result.status == 'failed'
    assert 'node monitor died (exit code 1)' in result.error
    assert result.died == [('monitor', 1)]
    assert 'monitor.dwell' in result.error  # the tail of its output names the parameter


# ----------------------------------------------------------------------------
# The command line.

def _cli(*args, **kwargs):
    return subprocess.run([sys.executable, '-m', 'flexarm_ros.cli.run', *args],
                          capture_output=True, text=True, timeout=120, **kwargs)


def test_unwritable_record_path_exits_2_before_any_node(tmp_path):
    for path, match in ((tmp_path / 'no_dir' / 'run.mcap', 'does not exist'),
                        (tmp_path / 'run.txt', 'expected a .mcap file')):
        proc = _cli('nominal', '-p', 'duration=1', '--record', str(path))
        assert proc.returncode == 2, proc.stderr
        assert '--record' in proc.stderr and match in proc.stderr and proc.stdout == ''
        assert 'started' not in proc.stderr and not os.path.exists(path)


def test_bad_scenario_exits_2_naming_the_key():
    proc = _cli('actuator_fault', '-p', 'observer.etaa=0.1')
    assert proc.returncode == 2
    assert 'observer.etaa' in proc.stderr and proc.stdout == ''
    proc = _cli('no_such_scenario_file.yaml')
    assert proc.returncode == 2 and 'no_such_scenario' in proc.stderr
    proc = _cli('actuator_fault', '--namespace', '1bad')
    assert proc.returncode == 2 and 'namespace' in proc.stderr


class _Cli:
    """``flexarm-run`` in the background, its stderr read line by line."""

    def __init__(self, *args):
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'flexarm_ros.cli.run', *args], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        self.lines = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append(line)

    def pids(self):
        return {m.group(1): int(m.group(2)) for line in list(self.lines)
                for m in [re.search(r'started (\w+) \(pid (\d+)\)', line)] if m}

    def seen(self, text):
        return any(text in line for line in list(self.lines))

    def finish(self, timeout=60.0):
        out = self.proc.stdout.read()
        self.proc.wait(timeout)
        self._thread.join(5.0)
        return self.proc.returncode, out, ''.join(self.lines)


@pytest.mark.slow
def test_cli_dead_node_exits_nonzero_naming_it():
    cli = _Cli('actuator_fault', '-p', 'duration=30', '-p', 'monitor.dwell=0.5',
               '--namespace', 'die', '--no-record', '--no-markers')
    try:
        # samples went round the loop (the monitor converged at 0.96 s of sim time): a
        # kill at the plant's start could come before the collector had any sample, and
        # a run without samples has no summary (seen once under load)
        wait_for(lambda: cli.seen('flag 1 -> 2'), 90.0, 'the monitor to converge')
        pids = cli.pids()
        os.kill(pids['monitor'], signal.SIGKILL)
        code, out, err = cli.finish()
    finally:
        if cli.proc.poll() is None:
            cli.proc.kill()
    assert code == 1
    assert 'node monitor died (exit code -9 (SIGKILL))' in err
    assert 'scenario actuator_fault' in out  # the partial summary
    wait_for(lambda: all(pid_ended(pid) for pid in pids.values()), 10.0, 'the other nodes to exit')


@pytest.mark.slow
def test_cli_a_dead_recorder_is_reported_the_run_goes_on(tmp_path):
    bag_path = tmp_path / 'cut.mcap'
    cli = _Cli('nominal', '-p', 'duration=1.5', '--namespace', 'cut', '--record', str(bag_path),
               '--no-markers')
    try:
        wait_for(lambda: 'recorder' in cli.pids(), 90.0, 'the recorder to start')
        wait_for(lambda: bag_path.exists(), 90.0, 'the recording to begin')
        os.kill(cli.pids()['recorder'], signal.SIGKILL)
        code, out, err = cli.finish(120.0)
    finally:
        if cli.proc.poll() is None:
            cli.proc.kill()
    assert code == 1, err[-2000:]
    assert 'scenario nominal' in out  # the run completed: the full summary
    assert f'recording: {bag_path} (' in out and 'incomplete: recorder died' in out
    assert 'recorder died (exit code -9 (SIGKILL))' in err
    with pytest.raises(BagError):
        open_bag(bag_path)


@pytest.mark.slow
def test_cli_ctrl_c_shuts_the_graph_down(tmp_path):
    bag_path = tmp_path / 'interrupted.mcap'
    cli = _Cli('actuator_fault', '-p', 'duration=30', '-p', 'monitor.dwell=0.5',
               '--namespace', 'intr', '--record', str(bag_path))
    try:
        # samples went round the loop (the monitor converged at 0.96 s of sim time): the
        # plant logs its start before it publishes sample 0, and a SIGINT at once could
        # stop the recorder before the first /clock reached it (seen once under load)
        wait_for(lambda: cli.seen('flag 1 -> 2'), 90.0, 'the monitor to converge')
        pids = cli.pids()
        t0 = time.monotonic()
        cli.proc.send_signal(signal.SIGINT)
        code, out, err = cli.finish()
    finally:
        if cli.proc.poll() is None:
            cli.proc.kill()
    assert code == 130, err[-2000:]
    assert 'interrupted by SIGINT' in err
    assert time.monotonic() - t0 < 30.0
    assert set(pids) >= {'plant', 'observer', 'controller', 'monitor', 'recorder'}
    wait_for(lambda: all(pid_ended(pid) for pid in pids.values()), 10.0, 'the nodes to exit')
    # the recorder was stopped with the graph: a complete file (it opens without
    # allow_truncated), named in the summary.
    with open_bag(bag_path) as bag:
        assert '/intr/sim/state' in bag.topics
        assert bag.topics['/clock'].message_count > 0
        assert f'recording: {bag_path} ({bag.message_count} messages' in out


def test_executors_listed():
    assert {'single', 'multi'} <= set(EXECUTORS)


def test_injected_events_reach_the_series_and_the_summary():
    """The collector reads sim/events: events fired at run time are in the summary."""
    import rclpy
    from rclpy.context import Context

    from flexarm_ros.orchestrator import Collector

    sc = _scenario('nominal', ['duration=3'])
    run = Simulation.from_scenario(apply_overrides(sc, [
        'events=[{type: collision, start: 1.0, end: 2.0, preset: O1, force: [-1, -1]}]'])).run()
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    try:
        col = Collector(sc, 'injected', context=context)
        try:
            n = sc.n_steps
            col.data['x'][:] = run['x'][:n]
            col.data['applied'][:] = run['u_motor'][:n] + run['u_ext'][:n]
            fired = {'type': 'collision', 'start': 1.0, 'end': 2.0, 'link': 1,
                     'position': 1.0, 'force': [-1.0, -1.0], 'mapping': 'paper',
                     'source': 'injector', 'action': 'fire', 'time': 1.0, 'preset': 'O1'}
            col.event_payloads.append(json.dumps(fired))
            events = col.events()
            assert len(events) == 1 and events[0].start == 1.0 and events[0].end == 2.0
            series = col.series()
            np.testing.assert_allclose(series['u_ext'], run['u_ext'][:n], atol=1e-12)
            assert np.any(series['u_ext'] != 0.0)
            summary = summarize(series, events, sc.dt, sc.name)
            assert len(summary['events']) == 1
        finally:
            col.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
