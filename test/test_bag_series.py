"""
Recordings of offline runs and the series read back from bags.

``flexarm-sim --record`` writes the node graph's messages of a short run with
a collision (:mod:`flexarm_ros.bag.offline`); :func:`series_from_bag` must give
back the simulator's series, the events and the scenario; ``rosbags`` must
open the file. Bags shaped like the node graph's recorder's (no
``monitor/stamped``, no stamped tip, log times that lag, no metadata), bags
with only some topics and bags of other namespaces are read too.
"""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
import yaml

from flexarm_ros.bag import BagError, BagWriter, open_bag
from flexarm_ros.bag.offline import (
    normalize_namespace, scheduled_events, sim_messages, sim_topics, write_sim_bag)
from flexarm_ros.bag.series import events_from_messages, series_from_bag
from flexarm_ros.cli.sim import main as sim_main
from flexarm_ros.contract.codec import MessageError, parse_joint_state
from flexarm_ros.contract.topics import LAYOUTS, STATE_NAMES, VIZ_TOPICS
from flexarm_ros.core.model import clamped_angles
from flexarm_ros.core.scenario import load_scenario, SCENARIO_DIR, scenario_from_dict
from flexarm_ros.core.simulator import SERIES, Simulation
from flexarm_ros.nodes.common import (
    CLOCK_QOS, COMMAND_PUB_QOS, EVENTS_QOS, joint_state, SENSOR_QOS, stamp_from_ns, Topics)

DURATION = 2.5
DT = 1e-3
N = int(round(DURATION / DT))
NS = '/flexarm'
COLLISION = {'type': 'collision', 'start': 1.8, 'end': 2.2, 'preset': 'O1',
             'force': [-2.0, -1.0]}
#: What the bag carries of the simulator's series (lambda_min and dls are not published).
RECORDED_KEYS = [k for k in SERIES if k not in ('lambda_min', 'dls')]


def scenario_file(directory, name='rec', duration=DURATION, events=(COLLISION,)):
    """Write a short scenario (the start of experiment D, a short dwell); return its path."""
    with open(os.path.join(SCENARIO_DIR, 'collisions.yaml'), encoding='utf-8') as stream:
        doc = yaml.safe_load(stream)
    doc.update({'name': name, 'duration': duration, 'monitor': {'dwell': 0.3},
                'events': list(events)})
    path = os.path.join(directory, f'{name}.yaml')
    with open(path, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(doc, stream)
    return path


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    """``flexarm-sim --record`` of the short scenario, with its npz and its summary."""
    base = tmp_path_factory.mktemp('rec')
    path = scenario_file(str(base))
    bag = base / 'run.mcap'
    rc = sim_main([path, '--record', str(bag), '--save', str(base / 'run.npz'),
                   '--summary', str(base / 'run.json'), '--quiet'])
    assert rc == 0
    scenario = load_scenario(path)
    data = np.load(base / 'run.npz')
    series = {key: data[key] for key in data.files}
    return {'dir': base, 'bag': bag, 'scenario': scenario, 'series': series,
            'summary': json.loads((base / 'run.json').read_text())}


@pytest.fixture(scope='module')
def recorded(run):
    with open_bag(run['bag']) as reader:
        return series_from_bag(reader)


def test_series_from_bag_equals_the_simulation(run, recorded):
    sim = run['series']
    assert list(recorded.series) == RECORDED_KEYS
    for key in RECORDED_KEYS:
        got = recorded.series[key]
        assert got.shape == sim[key].shape, key
        if key == 'u_motor':  # applied torque minus the collision torque: rounding only
            np.testing.assert_allclose(got, sim[key], rtol=0, atol=1e-12)
        else:
            np.testing.assert_array_equal(got, sim[key], err_msg=key)
    assert recorded.series['flag'].dtype == np.int8
    assert np.any(sim['u_ext'] != 0.0), 'the collision should act in the run'
    assert recorded.dt == DT and recorded.k0 == 0 and recorded.n == N
    assert recorded.namespace == NS
    assert recorded.notes == []
    assert recorded.present == {key: N for key in RECORDED_KEYS if key != 't'}


def test_events_scenario_and_metadata(run, recorded):
    scenario = run['scenario']
    assert recorded.scenario == scenario
    assert recorded.events_source == 'sim/events'
    assert recorded.events == list(scenario.events)
    (event,) = recorded.events
    assert (event.start, event.end, event.link, event.position) == (1.8, 2.2, 1, 1.0)
    meta = recorded.metadata
    assert meta['source'] == 'flexarm-sim'
    assert meta['namespace'] == NS
    assert meta['integrator'] == 'rk4'
    assert scenario_from_dict(yaml.safe_load(meta['scenario'])) == scenario


def test_topics_types_qos_and_counts(run):
    expected = sim_topics(NS)
    with open_bag(run['bag']) as reader:
        topics = reader.topics
    assert set(topics) == set(expected)
    for topic, (type_name, qos) in expected.items():
        info = topics[topic]
        assert info.type == type_name, topic
        assert [(q.history, q.depth, q.reliability, q.durability) for q in info.qos_profiles] \
            == [(q.history, q.depth, q.reliability, q.durability) for q in qos], topic
    assert topics[f'{NS}/encoders'].qos_profiles[0].reliability == SENSOR_QOS.reliability
    assert topics[f'{NS}/torque_command'].qos_profiles[0].depth == COMMAND_PUB_QOS.depth
    assert topics['/clock'].qos_profiles[0].depth == CLOCK_QOS.depth
    assert topics[f'{NS}/sim/events'].qos_profiles[0].durability == EVENTS_QOS.durability
    assert len(topics['/diagnostics'].qos_profiles) == 4
    viz = [f'{NS}/{topic}' for topic in VIZ_TOPICS.values()]
    per_step = [t for t in expected
                if t not in ('/diagnostics', f'{NS}/sim/events', f'{NS}/markers', *viz)]
    for topic in per_step:
        assert topics[topic].message_count == N, topic
    assert topics[f'{NS}/sim/events'].message_count == 1
    for topic in (f'{NS}/markers', *viz):  # 30 per second of sim time
        assert topics[topic].message_count == 30 * DURATION, topic


def test_messages_are_the_nodes_messages(run):
    sim = run['series']
    scenario = run['scenario']
    k = 1234
    stamp_ns = k * 1_000_000
    found = {}
    statuses = []
    with open_bag(run['bag']) as reader:
        for msg in reader.messages():
            if msg.topic == '/diagnostics':
                decoded = reader.decode(msg)
                statuses.append((msg.log_time_ns, decoded.header.stamp, decoded.status[0]))
            elif msg.log_time_ns == stamp_ns:
                found[msg.topic] = reader.decode(msg)
            elif msg.topic == f'{NS}/sim/events':
                found['events'] = (msg.log_time_ns, reader.decode(msg))
    enc = found[f'{NS}/encoders']
    assert (enc.header.stamp.sec, enc.header.stamp.nanosec) == (1, 234_000_000)
    assert list(enc.name) == ['joint1', 'joint2']
    assert list(enc.position) == list(sim['y'][k, :2])
    assert len(enc.velocity) == 0 and len(enc.effort) == 0
    est = found[f'{NS}/estimated_encoders']
    thc = clamped_angles(sim['xhat'][k], scenario.model)
    assert list(est.position) + list(est.velocity) == list(thc)
    assert found[f'{NS}/tip_deflection'].data == sim['y'][k, 2]
    assert found[f'{NS}/monitor/flag'].data == sim['flag'][k]
    mon = found[f'{NS}/monitor/stamped']
    assert list(mon.name) == ['epsilon', 'flag']
    assert list(mon.position) == [sim['epsilon'][k], float(sim['flag'][k])]
    applied = found[f'{NS}/sim/applied_torque']
    assert list(applied.effort) == list(sim['u_motor'][k] + sim['u_ext'][k])
    assert found['/clock'].clock.sec == 1
    log_ns, events = found['events']
    assert log_ns == 0
    assert json.loads(events.data) == dict(scenario.events[0].to_dict(), source='scenario',
                                           action='schedule', time=0.0)
    # /diagnostics: the plant, observer and controller once per second, the monitor also at
    # each flag change, the plant's 'run complete' last
    names = {}
    for _, _, status in statuses:
        names.setdefault(status.name, []).append(status)
    assert len(names[f'{NS}/plant: plant']) == 3 + 1
    assert len(names[f'{NS}/observer: observer']) == 3
    assert len(names[f'{NS}/controller: controller']) == 3
    changes = set(np.flatnonzero(np.diff(sim['flag'])) + 1)
    assert changes
    monitor = names[f'{NS}/monitor: anomaly monitor']
    assert len(monitor) == len(changes | {0, 1000, 2000})
    assert [int({kv.key: kv.value for kv in s.values}['flag']) for s in monitor] == \
        [int(sim['flag'][k]) for k in sorted(changes | {0, 1000, 2000})]
    assert statuses[-1][2].message == 'run complete'
    values = {kv.key: kv.value for kv in statuses[-1][2].values}
    assert values['k'] == str(N) and values['t'] == '2.5'
    first = {kv.key: kv.value for kv in names[f'{NS}/observer: observer'][1].values}
    assert first['steps'] == '1000'
    assert first['lambda_min'] == f"{sim['lambda_min'][999]:.6g}"
    assert [s.hardware_id for s in monitor] == ['flexarm'] * len(monitor)


def test_the_bag_opens_in_rosbags(run):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    sim = run['series']
    store = get_typestore(Stores.ROS2_JAZZY)
    values = {}
    with AnyReader([Path(run['bag'])], default_typestore=store) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == set(sim_topics(NS))
        assert conns[f'{NS}/encoders'].msgtype == 'sensor_msgs/msg/JointState'
        assert conns[f'{NS}/encoders'].msgcount == N
        for conn, _, raw in reader.messages():  # every message deserializes
            values.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    assert {topic: len(msgs) for topic, msgs in values.items()} == \
        {topic: conns[topic].msgcount for topic in conns}
    np.testing.assert_array_equal([m.position for m in values[f'{NS}/encoders']],
                                  sim['y'][:, :2])
    np.testing.assert_array_equal([m.data for m in values[f'{NS}/tip_deflection']],
                                  sim['y'][:, 2])
    np.testing.assert_array_equal(
        [np.concatenate([m.position, m.velocity]) for m in values[f'{NS}/sim/state']], sim['x'])
    np.testing.assert_array_equal([m.position for m in values[f'{NS}/monitor/stamped']],
                                  np.column_stack([sim['epsilon'], sim['flag']]))
    assert [m.header.stamp.nanosec for m in values[f'{NS}/torque_command'][:3]] == \
        [0, 1_000_000, 2_000_000]


# ----------------------------------------------------------------------------
# Bags of other shapes

@pytest.fixture(scope='module')
def small(tmp_path_factory):
    """Run 0.4 s with a push from 0.1 to 0.3 s: scenario and series."""
    base = tmp_path_factory.mktemp('small')
    event = dict(COLLISION, start=0.1, end=0.3)
    scenario = load_scenario(scenario_file(str(base), 'small', 0.4, (event,)))
    return scenario, Simulation.from_scenario(scenario).run()


def _write(path, items, metadata=None):
    """Write (topic, msg, log_ns) items with a bare BagWriter."""
    with BagWriter(path) as writer:
        if metadata is not None:
            writer.add_metadata('flexarm', metadata)
        for topic, msg, log_ns in items:
            writer.write_message(topic, msg, log_ns)
    return path


def _recorder_like(scenario, series, drop, lag_ns=0, offset_ns=0):
    """Yield the sim messages but ``drop``; epsilon/flag logged ``lag_ns`` late, all shifted."""
    for topic, msg, log_ns in sim_messages(scenario, series, NS):
        rel = topic[len(NS) + 1:] if topic.startswith(NS + '/') else topic
        if rel in drop:
            continue
        if rel in (Topics.EPSILON, Topics.FLAG):
            log_ns += lag_ns
        yield topic, msg, log_ns + offset_ns


@pytest.mark.parametrize('drop, how', [
    ((Topics.MONITOR_STAMPED, Topics.TIP_DEFLECTION_STAMPED), 'matched'),
    ((Topics.MONITOR_STAMPED, Topics.TIP_DEFLECTION_STAMPED, Topics.ESTIMATED_ENCODERS,
      Topics.ESTIMATED_STATE), 'log time'),
])
def test_recorder_like_bag_unstamped_monitor(small, tmp_path, drop, how):
    scenario, sim = small
    lag = 1_000_000 if how == 'matched' else 0  # epsilon k logged with the clock of k + 1
    path = _write(tmp_path / 'node.mcap',
                  _recorder_like(scenario, sim, drop, lag, offset_ns=1_700_000_000 * 10**9))
    rec = series_from_bag(path)  # a path works too
    assert rec.scenario is None and rec.dt == DT and rec.k0 == 0
    np.testing.assert_array_equal(rec.series['epsilon'], sim['epsilon'])
    np.testing.assert_array_equal(rec.series['flag'], sim['flag'])
    np.testing.assert_array_equal(rec.series['y'], sim['y'])
    np.testing.assert_allclose(rec.series['u_motor'], sim['u_motor'], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rec.series['u_ext'], sim['u_ext'])
    assert rec.events == list(scenario.events)
    text = ' '.join(rec.notes)
    assert ('matched to the recomputed epsilon' in text) == (how == 'matched')
    assert 'tip_deflection filed by log time' in text
    assert 'default model' in text


def test_sensor_only_bag(small, tmp_path):
    scenario, sim = small
    keep = (f'{NS}/encoders', f'{NS}/tip_deflection/stamped')
    path = _write(tmp_path / 'sensors.mcap',
                  (item for item in sim_messages(scenario, sim, NS) if item[0] in keep))
    rec = series_from_bag(path)
    assert list(rec.series) == ['t', 'y']
    np.testing.assert_array_equal(rec.series['y'], sim['y'])
    assert rec.events == [] and rec.events_source == 'none'
    assert any(note.startswith('not in the bag: /flexarm/sim/state') for note in rec.notes)


def test_missing_samples_are_nan_and_the_flag_is_held(small, tmp_path):
    scenario, sim = small
    gone = set(range(100, 140))

    def items():
        for topic, msg, log_ns in sim_messages(scenario, sim, NS):
            k = log_ns // 1_000_000
            if k in gone and topic in (f'{NS}/sim/state', f'{NS}/monitor/stamped'):
                continue
            yield topic, msg, log_ns
    rec = series_from_bag(_write(tmp_path / 'gaps.mcap', items(),
                                 {'scenario': yaml.safe_dump(scenario.to_dict())}))
    idx = sorted(gone)
    assert np.all(np.isnan(rec.series['x'][idx])) and np.all(np.isnan(rec.series['epsilon'][idx]))
    assert np.all(rec.series['flag'][idx] == sim['flag'][99])
    keep = np.setdiff1d(np.arange(len(sim['t'])), idx)
    np.testing.assert_array_equal(rec.series['x'][keep], sim['x'][keep])
    assert rec.present['x'] == len(keep)
    assert any('x: 40 of 400 samples missing' in note for note in rec.notes)


def test_late_start_and_namespaces(small, tmp_path):
    scenario, sim = small
    late = {key: val[50:] for key, val in sim.items()}
    items = [item for item in sim_messages(scenario, sim, '/arm2') if item[2] >= 50_000_000]
    path = _write(tmp_path / 'arm2.mcap', items)
    rec = series_from_bag(path)
    assert rec.namespace == '/arm2' and rec.k0 == 50
    np.testing.assert_array_equal(rec.series['t'], late['t'])
    np.testing.assert_array_equal(rec.series['xhat'], late['xhat'])
    with pytest.raises(BagError, match='no topics of the namespace'):
        series_from_bag(path, namespace='/nope')
    both = _write(tmp_path / 'two.mcap',
                  list(sim_messages(scenario, sim, '/arm1'))
                  + list(sim_messages(scenario, sim, '/arm2')))
    with pytest.raises(BagError, match='several arms'):
        series_from_bag(both)
    assert series_from_bag(both, namespace='arm1').namespace == '/arm1'


def test_bags_without_arm_data(tmp_path):
    path = _write(tmp_path / 'other.mcap', [('/chatter', JointState(), 5)])
    with pytest.raises(BagError, match='no arm topics'):
        series_from_bag(path)
    enc = [joint_state(stamp_from_ns(ns), ('joint1', 'joint2'), (0.0, 0.0))
           for ns in (0, 1_000_000, 1_700_000_000 * 10**9)]
    mixed = _write(tmp_path / 'mixed.mcap', [(f'{NS}/encoders', m, 5) for m in enc])
    with pytest.raises(BagError, match='mixed time bases'):
        series_from_bag(mixed)
    with pytest.raises(BagError):
        series_from_bag(tmp_path / 'missing.mcap')


def test_write_sim_bag_checks(small, tmp_path):
    scenario, sim = small
    path = tmp_path / 'a.mcap'
    assert write_sim_bag(path, scenario, sim, namespace='arm') == str(path)
    with pytest.raises(BagError, match='exists'):
        write_sim_bag(path, scenario, sim)
    write_sim_bag(path, scenario, sim, compression='lz4', overwrite=True)
    with pytest.raises(ValueError, match='namespace'):
        write_sim_bag(tmp_path / 'b.mcap', scenario, sim, namespace='1bad')
    with pytest.raises(ValueError, match='missing u_ext'):
        write_sim_bag(tmp_path / 'c.mcap', scenario,
                      {k: v for k, v in sim.items() if k != 'u_ext'})
    assert not os.path.exists(tmp_path / 'b.mcap') and not os.path.exists(tmp_path / 'c.mcap')


@pytest.mark.parametrize('given, expected', [
    ('flexarm', '/flexarm'), ('/flexarm/', '/flexarm'), ('/a/b', '/a/b'), ('', ''), ('/', ''),
])
def test_normalize_namespace(given, expected):
    assert normalize_namespace(given) == expected


# ----------------------------------------------------------------------------
# Helpers

def test_events_from_messages():
    fault = {'type': 'actuator_fault', 'start': 2.0, 'end': None, 'motor': 1,
             'mode': 'zero'}
    push = {'type': 'collision', 'start': 3.0, 'end': 5.0, 'link': 2, 'position': 1.0,
            'force': [-1.0, 0.0], 'mapping': 'paper'}
    later = dict(push, start=9.0, end=None)
    texts = [
        json.dumps(dict(push, source='scenario', action='schedule', time=0.0)),
        json.dumps(dict(push, source='scenario', action='schedule', time=0.0)),  # repeated
        json.dumps(dict(fault, source='injector', action='fire', time=1.5)),
        'not json',
        json.dumps(dict(later, source='injector', action='fire', time=4.0, preset='O2e')),
        json.dumps(dict(fault, end=6.0, source='injector', action='clear', time=6.0)),
        json.dumps(dict(later, end=9.0, source='injector', action='clear', time=6.0,
                        cancelled=True)),
    ]
    notes = []
    events = events_from_messages(texts, notes)
    assert [(type(e).__name__, e.start, e.end) for e in events] == [
        ('ActuatorFault', 2.0, 6.0), ('Collision', 3.0, 5.0)]
    assert len(notes) == 1 and 'not JSON' in notes[0]
    payloads = scheduled_events(load_scenario('collisions'))
    assert [e.start for e in events_from_messages([json.dumps(p) for p in payloads])] == \
        [10.0, 25.0]
    assert events_from_messages([json.dumps(dict(fault, end=math.inf))], notes) == []


def test_the_series_read_each_topic_with_its_contract_layout():
    # the columns each stamped series takes are its topic's layout's values
    from flexarm_ros.bag import series
    widths = {key: LAYOUTS[topic].count for key, topic in series._STAMPED.items()}
    assert widths == {'x': 8, 'xhat': 8, 'enc': 2, 'tip': 1, 'thc_hat': 4, 'u': 2, 'ref': 4,
                      'applied': 2, 'monitor': 2, 'disturbance': 2}
    assert LAYOUTS[series._STAMPED['x']].names == tuple(STATE_NAMES)
    assert LAYOUTS[series._STAMPED['monitor']].lengths == (2, 0, 0)
    assert LAYOUTS[series._STAMPED['u']].lengths == (0, 0, 2)


@pytest.mark.parametrize('frame_id, names, arrays', [
    ('', ('joint1', 'joint2'), ([0.5, -1.0], [], [])),
    ('base', ('joint1', 'joint2', 'mode1', 'mode2'), ([1.0, 2.0, 3.0, 4.0], [5.0] * 4, [])),
    ('odd_len', ('tip',), ([1e-3], [], [])),
    ('x', (), ([], [], [])),
    ('ünï', ('a', 'bb', 'ccc'), ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0])),
    ('', ('joint1', 'joint2'), ([], [], [0.25, 0.5])),
])
def test_parse_joint_state_matches_rclpy(frame_id, names, arrays):
    # the contract's CDR parser, which the layouts fall back to (bags read without rclpy)
    msg = joint_state(stamp_from_ns(3_000_000_123), names, *[a or None for a in arrays])
    msg.header.frame_id = frame_id
    stamp, got_frame, got_names, *got = parse_joint_state(serialize_message(msg))
    assert stamp == 3_000_000_123 and got_frame == frame_id
    assert list(got_names) == list(names)
    assert [list(a) for a in got] == [list(a) for a in arrays]
    with pytest.raises(MessageError):
        parse_joint_state(serialize_message(msg)[:14])


def test_encoded_messages_decode_to_the_messages(run):
    """The rclpy-free encoding of write_sim_bag gives the messages sim_messages builds."""
    from rclpy.serialization import deserialize_message

    from flexarm_ros.bag import cdr_size

    n = 1500  # past the first flag change and two diagnostics seconds
    series = {key: value[:n] for key, value in run['series'].items()}
    built = list(sim_messages(run['scenario'], series))
    encoded = list(sim_messages(run['scenario'], series, encoded=True))
    assert len(built) == len(encoded)
    kinds = set()
    for (topic, msg, log_ns), (topic_e, data, log_ns_e) in zip(built, encoded):
        assert (topic, log_ns) == (topic_e, log_ns_e)
        if isinstance(data, bytes):
            kinds.add(type(msg).__name__)
            assert len(data) == cdr_size(msg)
            assert deserialize_message(data, type(msg)) == msg, topic
        else:
            assert data == msg
    assert kinds == {'JointState', 'Float64', 'UInt8', 'Clock'}
