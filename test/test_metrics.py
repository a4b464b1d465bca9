"""Tests of flexarm_ros.core.metrics on hand-built series with known switch times."""

import json
import math

import numpy as np
import pytest

from flexarm_ros.core import perturbations, scenario
from flexarm_ros.core.metrics import (
    event_record, event_records, flag_switches, format_summary, summarize)

#: No numba kernel runs here, in this process or in the processes it starts: the
#: module does not wait for the session's warm-up (conftest.py).
pytestmark = pytest.mark.no_kernels

DT = 0.01


def flag_series(duration, segments, dt=DT):
    """
    Series with ``t`` and a flag built from ``[(t_switch, value), ...]``.

    The flag is 1 before the first switch; each ``(ts, v)`` sets it to ``v``
    from the first sample with ``t >= ts``.
    """
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    flag = np.ones(n, dtype=np.int8)
    for ts, value in segments:
        flag[int(round(ts / dt)):] = value
    return {'t': t, 'flag': flag}


def fault(start, end=None, motor=1, efficiency=0.1):
    return {'type': 'actuator_fault', 'start': start, 'end': end, 'motor': motor,
            'mode': 'efficiency', 'efficiency': efficiency}


def collision(start, end, link=1):
    return {'type': 'collision', 'start': start, 'end': end, 'link': link, 'position': 1.0,
            'force': [-1.0, -1.0], 'mapping': 'paper'}


# ----------------------------------------------------------------------------
# flag_switches

def test_flag_switches_times_and_values():
    s = flag_series(10.0, [(1.0, 2), (3.0, 3), (3.5, 2), (7.25, 3)])
    assert flag_switches(s['t'], s['flag']) == [
        {'t': pytest.approx(1.0), 'from': 1, 'to': 2},
        {'t': pytest.approx(3.0), 'from': 2, 'to': 3},
        {'t': pytest.approx(3.5), 'from': 3, 'to': 2},
        {'t': pytest.approx(7.25), 'from': 2, 'to': 3},
    ]


@pytest.mark.parametrize('flag', [[], [2], [1, 1, 1]])
def test_flag_switches_none(flag):
    assert flag_switches(np.arange(len(flag)) * DT, np.array(flag, dtype=np.int8)) == []


def test_flag_switches_types_are_python():
    s = flag_series(1.0, [(0.5, 2)])
    (sw,) = flag_switches(s['t'], s['flag'])
    assert type(sw['t']) is float and type(sw['from']) is int and type(sw['to']) is int


def test_flag_switches_length_mismatch():
    with pytest.raises(ValueError, match='flag'):
        flag_switches(np.arange(3.0), np.ones(4))


# ----------------------------------------------------------------------------
# Convergence, detection, flag-3 duration

def test_permanent_fault():
    # converges at 1.0, fault from 2.0 forever, detected at 4.5, never recovers
    s = flag_series(20.0, [(1.0, 2), (4.5, 3)])
    out = summarize(s, [fault(2.0)], DT, 'fault')
    assert out['scenario'] == 'fault'
    assert out['duration'] == pytest.approx(20.0)
    assert out['convergence_time'] == pytest.approx(1.0)
    assert out['false_alarms'] == {'count': 0, 'times': []}
    assert out['flag3_before_first_event'] is False
    (ev,) = out['events']
    assert ev['kind'] == 'actuator_fault'
    assert ev['description'] == 'motor 1 efficiency 0.1'
    assert ev['start'] == 2.0 and ev['end'] is None
    assert ev['detected'] is True
    assert ev['detection_time'] == pytest.approx(4.5)
    assert ev['detection_delay'] == pytest.approx(2.5)
    assert ev['recovery_time'] is None
    assert ev['flag3_duration'] == pytest.approx(20.0 - 4.5)  # to the end of the run
    assert ev['real_duration'] == pytest.approx(18.0)
    json.dumps(out, allow_nan=False)


def test_two_collisions_with_false_alarms():
    # alarm at 5 before any event, collisions 10-12 and 25-27 detected at 11.8
    # and 26.9 with 5 s in flag 3 each, alarm at 38 beyond 27 + 10 s.
    segments = [(1.0, 2), (5.0, 3), (6.0, 2), (11.8, 3), (16.8, 2), (26.9, 3), (31.9, 2),
                (38.0, 3), (39.0, 2)]
    s = flag_series(45.0, segments)
    events = [collision(25.0, 27.0, link=2), collision(10.0, 12.0, link=1)]  # out of order
    out = summarize(s, events, DT)
    assert out['convergence_time'] == pytest.approx(1.0)
    assert out['flag3_before_first_event'] is True
    assert out['false_alarms']['count'] == 2
    assert out['false_alarms']['times'] == [pytest.approx(5.0), pytest.approx(38.0)]
    first, second = out['events']
    assert first['start'] == 10.0 and second['start'] == 25.0
    assert first['description'] == 'collision link 1 at 1.0, F=(-1,-1) N, paper'
    assert second['description'] == 'collision link 2 at 1.0, F=(-1,-1) N, paper'
    assert first['detection_delay'] == pytest.approx(1.8)
    assert second['detection_delay'] == pytest.approx(1.9)
    assert first['flag3_duration'] == pytest.approx(5.0)
    assert second['flag3_duration'] == pytest.approx(5.0)
    assert first['recovery_time'] == pytest.approx(16.8)
    assert first['real_duration'] == pytest.approx(2.0)
    assert [sw['to'] for sw in out['flag_switches']] == [s for _, s in segments]


@pytest.mark.parametrize('window, attributed', [(10.0, True), (3.0, True), (2.0, False)])
def test_attribution_window(window, attributed):
    # collision 10-12, switch 2->3 at 15
    s = flag_series(30.0, [(1.0, 2), (15.0, 3), (17.0, 2)])
    out = summarize(s, [collision(10.0, 12.0)], DT, attribution_window=window)
    ev = out['events'][0]
    assert ev['detected'] is attributed
    assert out['false_alarms']['count'] == (0 if attributed else 1)
    if attributed:
        assert ev['detection_delay'] == pytest.approx(5.0)
    else:
        assert ev['detection_delay'] is None and ev['flag3_duration'] is None
        assert out['false_alarms']['times'] == [pytest.approx(15.0)]
    assert out['attribution_window'] == window


def test_latest_undetected_event_gets_the_switch():
    # events start at 2 and 3; switches at 4 (-> latest, the one at 3) and 8 (-> the one at 2)
    s = flag_series(20.0, [(1.0, 2), (4.0, 3), (5.0, 2), (8.0, 3), (9.5, 2)])
    out = summarize(s, [fault(2.0, 6.0, motor=1), fault(3.0, 6.0, motor=2)], DT)
    ev1, ev2 = out['events']
    assert ev2['detection_time'] == pytest.approx(4.0)
    assert ev2['flag3_duration'] == pytest.approx(1.0)
    assert ev1['detection_time'] == pytest.approx(8.0)
    assert ev1['detection_delay'] == pytest.approx(6.0)
    assert ev1['flag3_duration'] == pytest.approx(1.5)
    assert out['false_alarms']['count'] == 0


def test_event_never_detected_and_switch_before_start_is_false_alarm():
    s = flag_series(20.0, [(1.0, 2), (3.0, 3), (4.0, 2)])
    out = summarize(s, [fault(10.0)], DT)
    assert out['events'][0]['detected'] is False
    assert out['events'][0]['detection_time'] is None
    assert out['false_alarms']['times'] == [pytest.approx(3.0)]
    assert out['flag3_before_first_event'] is True


def test_second_alarm_of_a_detected_permanent_fault_is_a_redetection():
    # the fault goes on: the flag fell back and rose again for it, not for nothing
    # (the campaigns count false alarms per hour of the time outside the events' windows)
    s = flag_series(30.0, [(1.0, 2), (6.0, 3), (8.0, 2), (12.0, 3)])
    out = summarize(s, [fault(5.0)], DT)
    assert out['events'][0]['detection_time'] == pytest.approx(6.0)
    assert out['events'][0]['flag3_duration'] == pytest.approx(2.0)
    assert out['false_alarms']['count'] == 0
    assert out['redetections']['times'] == [pytest.approx(12.0)]


def test_an_alarm_after_the_attribution_window_is_a_false_alarm():
    s = flag_series(30.0, [(1.0, 2), (6.0, 3), (8.0, 2), (10.0, 3), (11.0, 2), (20.0, 3)])
    out = summarize(s, [fault(5.0, end=7.0)], DT, attribution_window=5.0)
    assert out['redetections']['times'] == [pytest.approx(10.0)]  # 3 s after the end: within
    assert out['false_alarms']['times'] == [pytest.approx(20.0)]


def test_no_events_flag3_anywhere_counts():
    s = flag_series(10.0, [(1.0, 2), (6.0, 3)])
    out = summarize(s, [], DT)
    assert out['events'] == []
    assert out['flag3_before_first_event'] is True
    assert out['false_alarms']['count'] == 1


def test_never_converged():
    s = flag_series(10.0, [])
    s['x'] = np.ones((len(s['t']), 8))
    s['xhat'] = np.zeros((len(s['t']), 8))
    out = summarize(s, [fault(5.0)], DT)
    assert out['convergence_time'] is None
    assert out['error_window'] is None
    assert out['rms_estimation_error'] is None
    assert out['rms_tracking_error'] is None
    assert out['max_estimation_error_after_convergence'] is None
    assert out['final_flag'] == 1


# ----------------------------------------------------------------------------
# Errors and observer statistics

def test_rms_over_convergence_to_first_event():
    dt = 1e-3
    s = flag_series(15.0, [(1.0, 2), (12.0, 3)], dt=dt)
    t = s['t']
    n = len(t)
    amp = 0.3
    inside = (t >= 1.0) & (t < 11.0)   # 10 whole periods of a 1 Hz sinusoid
    err = np.where(inside, amp * np.sin(2 * np.pi * t), 100.0)
    ref = np.zeros((n, 4))
    ref[:, 0] = np.sin(0.1 * t)
    y = np.zeros((n, 3))
    y[:, 0] = ref[:, 0] + err
    y[:, 1] = ref[:, 1] + 2.0 * err
    x = np.zeros((n, 8))
    xhat = np.zeros((n, 8))
    x[:, 3] = err
    xhat[:, 5] = np.where(inside, 0.25, 50.0)
    s.update(y=y, ref=ref, x=x, xhat=xhat)
    out = summarize(s, [collision(11.0, 12.0)], dt)
    assert out['error_window'] == [pytest.approx(1.0), 11.0]
    np.testing.assert_allclose(out['rms_tracking_error'],
                               [amp / math.sqrt(2), 2 * amp / math.sqrt(2)], rtol=1e-9)
    expected = np.zeros(8)
    expected[3] = amp / math.sqrt(2)
    expected[5] = 0.25
    np.testing.assert_allclose(out['rms_estimation_error'], expected, rtol=1e-9, atol=1e-15)
    peak = np.zeros(8)
    peak[3] = amp
    peak[5] = 0.25
    np.testing.assert_allclose(out['max_estimation_error_after_convergence'], peak, rtol=1e-6)


def test_rms_window_runs_to_the_end_without_events():
    s = flag_series(4.0, [(2.0, 2)])
    n = len(s['t'])
    s['x'] = np.zeros((n, 8))
    s['xhat'] = np.where(s['t'][:, None] >= 2.0, 0.5, 9.0) * np.ones((n, 8))
    out = summarize(s, [], DT)
    assert out['error_window'] == [pytest.approx(2.0), pytest.approx(4.0)]
    np.testing.assert_allclose(out['rms_estimation_error'], np.full(8, 0.5))
    assert out['rms_tracking_error'] is None  # no y / ref in the series


def test_dls_fraction_and_lambda_min():
    s = flag_series(1.0, [])
    n = len(s['t'])
    s['dls'] = np.arange(n) < n // 4
    lam = np.linspace(1.0, 3.0, n)
    lam[7] = np.nan
    s['lambda_min'] = lam
    out = summarize(s, [], DT)
    assert out['dls_fraction'] == pytest.approx(0.25)
    assert out['lambda_min']['min'] == pytest.approx(1.0)
    assert out['lambda_min']['median'] == pytest.approx(np.median(np.delete(lam, 7)))


def test_settings_pass_through_and_json():
    s = flag_series(2.0, [(1.0, 2)])
    settings = {'observer': {'eta': 1e-3, 'gamma': (6.0, 11.0)}, 'dt': np.float64(DT),
                'inf': math.inf}
    out = summarize(s, [], DT, 'x', settings)
    assert out['settings'] == {'observer': {'eta': 1e-3, 'gamma': [6.0, 11.0]}, 'dt': DT,
                               'inf': None}
    text = json.dumps(out, allow_nan=False)
    assert json.loads(text) == out


def test_bad_arguments():
    s = flag_series(1.0, [])
    with pytest.raises(ValueError, match='dt'):
        summarize(s, [], 0.0)
    with pytest.raises(ValueError, match='attribution_window'):
        summarize(s, [], DT, attribution_window=-1.0)


# ----------------------------------------------------------------------------
# Event descriptions from every accepted form

@pytest.mark.parametrize('event, kind, description, end', [
    (scenario.ActuatorFault(start=12.0, end=math.inf, motor=1, mode='efficiency',
                            efficiency=0.1),
     'actuator_fault', 'motor 1 efficiency 0.1', math.inf),
    (perturbations.Fault(2, 'bias', 1.0, 3.0, bias=0.5),
     'actuator_fault', 'motor 2 bias 0.5 N m', 3.0),
    (perturbations.Fault(1, 'efficiency', 1.0, efficiency=0.25),
     'actuator_fault', 'motor 1 efficiency 0.25', math.inf),
    (perturbations.Fault(1, 'stuck', 1.0), 'actuator_fault', 'motor 1 stuck', math.inf),
    (scenario.Collision(start=1.0, end=2.0, link=2, position=1.0, force=(-1.0, -1.0)),
     'collision', 'collision link 2 at 1.0, F=(-1,-1) N, paper', 2.0),
    (perturbations.Collision(1, 0.5, (2.0, -0.5), 1.0, 2.0, 'full'),
     'collision', 'collision link 1 at 0.5, F=(2,-0.5) N, full', 2.0),
    (fault(3.0), 'actuator_fault', 'motor 1 efficiency 0.1', math.inf),
])
def test_event_record(event, kind, description, end):
    rec = event_record(event)
    assert rec['kind'] == kind
    assert rec['description'] == description
    assert rec['end'] == end


def test_event_record_rejects_unknown():
    with pytest.raises(ValueError, match='event'):
        event_record({'type': 'earthquake', 'start': 1.0})


def test_event_records_sorted():
    recs = event_records([collision(5.0, 6.0), fault(1.0), collision(3.0, 4.0)])
    assert [r['start'] for r in recs] == [1.0, 3.0, 5.0]


# ----------------------------------------------------------------------------
# Text

def test_format_summary_table():
    s = flag_series(45.0, [(1.0, 2), (11.8, 3), (16.8, 2), (26.9, 3), (31.9, 2)])
    out = summarize(s, [collision(10.0, 12.0), collision(25.0, 27.0, link=2)], DT,
                    'collisions', {'observer': {'field': 'open_loop', 'eta': 1e-3,
                                                'sigma': 1e-2}})
    text = format_summary(out)
    lines = text.splitlines()
    assert lines[0].startswith('scenario collisions: 45.000 s')
    assert 'observer open_loop eta=0.001 sigma=0.01' in text
    assert 'convergence (first 1->2): 1.000 s' in text
    assert 'false alarms: 0' in text
    rows = [ln for ln in lines if 'collision link' in ln]
    assert len(rows) == 2
    # detection time, delay, flag-3 duration and real duration per row
    assert rows[0].split()[-4:] == ['11.800', '1.800', '5.000', '2.000']
    assert rows[1].split()[-4:] == ['26.900', '1.900', '5.000', '2.000']
    assert not text.endswith('\n')


def test_format_summary_undetected_and_infinite():
    s = flag_series(10.0, [(1.0, 2)])
    text = format_summary(summarize(s, [fault(5.0)], DT))
    row = next(ln for ln in text.splitlines() if 'motor 1 efficiency' in ln)
    assert row.split()[-6:] == ['5.000', 'inf', 'no', '-', '-', '5.000']
    assert 'events: none' in format_summary(summarize(s, [], DT))
