"""
The PD law (17) and its references (``flexarm_ros.core.controller``), by hand.

The paper's reference (20) is ``th_c1,d = 2 sin(0.05 pi t)``,
``th_c2,d = 2 sin(0.1 pi t)``; its rates are written out analytically here.
"""

import math

import numpy as np
import pytest

from flexarm_ros.core.controller import (pd_law, PDController, Reference, reference_eval,
                                         REFERENCE_KINDS)

PI = math.pi
TIMES = [0.0, 0.3, 1.0, 5.0, 10.0, 12.345, 20.0, 37.5, 100.0, 1000.0]


def paper_reference(t):
    return np.array([
        2.0 * math.sin(0.05 * PI * t),
        2.0 * math.sin(0.1 * PI * t),
        2.0 * 0.05 * PI * math.cos(0.05 * PI * t),
        2.0 * 0.1 * PI * math.cos(0.1 * PI * t),
    ])


@pytest.mark.parametrize('t', TIMES)
def test_sinusoid_default_is_paper_eq_20(t):
    ref = Reference.sinusoid()
    np.testing.assert_allclose(ref(t), paper_reference(t), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(PDController().reference(t), paper_reference(t),
                               rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize('t', TIMES[:8])
def test_sinusoid_rate_is_derivative(t):
    ref = Reference.sinusoid(amplitude=(0.7, -1.2), omega=(0.9, 2.5), phase=(0.3, -1.0),
                             offset=(0.1, -0.4))
    h = 1e-6
    fd = (ref(t + h)[:2] - ref(t - h)[:2]) / (2 * h)
    np.testing.assert_allclose(ref(t)[2:], fd, rtol=1e-7, atol=1e-8)
    expected = [0.7 * math.sin(0.9 * t + 0.3) + 0.1, -1.2 * math.sin(2.5 * t - 1.0) - 0.4]
    np.testing.assert_allclose(ref(t)[:2], expected, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(ref(t)[2:], [0.7 * 0.9 * math.cos(0.9 * t + 0.3),
                                            -1.2 * 2.5 * math.cos(2.5 * t - 1.0)],
                               rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize('value', [(0.0, 0.0), (0.5, -1.25), (PI, -PI / 3)])
@pytest.mark.parametrize('t', [0.0, 2.0, 1e4])
def test_setpoint(value, t):
    ref = Reference.setpoint(value)
    np.testing.assert_array_equal(ref(t), [value[0], value[1], 0.0, 0.0])


WP_TIMES = [1.0, 3.0, 4.0, 10.0]
WP_POS = [(0.0, 1.0), (1.0, -1.0), (1.5, -1.0), (-0.5, 2.0)]


def waypoint_expected(t):
    """Linear interpolation by hand, held outside [t_0, t_m); rate = segment slope."""
    if t <= WP_TIMES[0]:
        return np.r_[WP_POS[0], 0.0, 0.0]
    if t >= WP_TIMES[-1]:
        return np.r_[WP_POS[-1], 0.0, 0.0]
    for k in range(len(WP_TIMES) - 1):
        t0, t1 = WP_TIMES[k], WP_TIMES[k + 1]
        if t0 <= t < t1:
            p0, p1 = np.array(WP_POS[k]), np.array(WP_POS[k + 1])
            slope = (p1 - p0) / (t1 - t0)
            return np.r_[p0 + slope * (t - t0), slope]
    raise AssertionError(t)


@pytest.mark.parametrize('t', [-5.0, 0.0, 0.999, 1.0, 1.5, 2.0, 2.9999, 3.5, 3.99, 6.0, 9.9,
                               10.0, 10.5, 1e3])
def test_waypoints_interpolation(t):
    ref = Reference.waypoints(WP_TIMES, WP_POS)
    np.testing.assert_allclose(ref(t), waypoint_expected(t), rtol=1e-13, atol=1e-13)


def test_waypoints_held_and_slopes():
    ref = Reference.waypoints(WP_TIMES, WP_POS)
    # held before the first and after the last waypoint, with zero rate
    np.testing.assert_array_equal(ref(-1.0), [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(ref(WP_TIMES[0]), [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(ref(WP_TIMES[-1]), [-0.5, 2.0, 0.0, 0.0])
    np.testing.assert_array_equal(ref(50.0), [-0.5, 2.0, 0.0, 0.0])
    # passes through the interior waypoints; there the rate is the next segment's slope
    np.testing.assert_allclose(ref(3.0), [1.0, -1.0, 0.5, 0.0], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(ref(4.0), [1.5, -1.0, -2.0 / 6.0, 3.0 / 6.0], rtol=1e-14)
    # the rate is the finite difference of the position inside a segment
    for t in (1.7, 3.4, 7.0):
        h = 1e-4
        fd = (ref(t + h)[:2] - ref(t - h)[:2]) / (2 * h)
        np.testing.assert_allclose(ref(t)[2:], fd, rtol=1e-9, atol=1e-9)


def test_waypoints_two_points():
    ref = Reference.waypoints([0.0, 2.0], [(0.0, 0.0), (1.0, -2.0)])
    np.testing.assert_allclose(ref(0.5), [0.25, -0.5, 0.5, -1.0], rtol=1e-15)


@pytest.mark.parametrize('times, positions, match', [
    ([1.0], [(0.0, 0.0)], r'^reference\.waypoints: need m >= 2'),
    ([1.0, 2.0], [(0.0, 0.0)], r'^reference\.waypoints: need m >= 2'),
    ([1.0, 2.0], [(0.0, 0.0, 0.0), (1.0, 1.0, 1.0)], r'^reference\.waypoints'),
    ([[1.0, 2.0]], [(0.0, 0.0), (1.0, 1.0)], r'^reference\.waypoints'),
    ([1.0, 1.0], [(0.0, 0.0), (1.0, 1.0)], r'^reference\.times: must be strictly increasing'),
    ([2.0, 1.0], [(0.0, 0.0), (1.0, 1.0)], r'^reference\.times: must be strictly increasing'),
])
def test_waypoints_validation(times, positions, match):
    with pytest.raises(ValueError, match=match):
        Reference.waypoints(times, positions)


def test_reference_kind_validation():
    with pytest.raises(ValueError, match=r'^reference\.type: expected one of'):
        Reference('ramp', np.zeros((4, 2)))


def test_kernel_args():
    assert REFERENCE_KINDS == {'sinusoid': 0, 'setpoint': 1, 'waypoints': 2}
    ref = Reference.waypoints(WP_TIMES, WP_POS)
    kind, coef, times, points = ref.kernel_args
    assert kind == 2
    np.testing.assert_array_equal(times, WP_TIMES)
    np.testing.assert_array_equal(points, WP_POS)
    np.testing.assert_array_equal(reference_eval(2.0, kind, coef, times, points), ref(2.0))


# ----------------------------------------------------------------------------
# PD law

PD_CASES = [
    ((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (3.0, 1.0), (1.5, 1.0)),
    ((0.1, -0.2, 0.3, 0.05), (0.5, 0.4, -0.1, 0.2), (3.0, 1.0), (1.5, 1.0)),
    ((1.0, 2.0, 3.0, 4.0), (-1.0, 0.5, 0.0, -2.0), (10.0, 0.0), (0.0, 7.0)),
]


@pytest.mark.parametrize('thc, ref, kp, kd', PD_CASES)
def test_pd_law_by_hand(thc, ref, kp, kd):
    expected = [
        kp[0] * (ref[0] - thc[0]) + kd[0] * (ref[2] - thc[2]),
        kp[1] * (ref[1] - thc[1]) + kd[1] * (ref[3] - thc[3]),
    ]
    got = pd_law(np.asarray(thc, float), np.asarray(ref, float), np.asarray(kp, float),
                 np.asarray(kd, float))
    np.testing.assert_allclose(got, expected, rtol=1e-15, atol=1e-15)


def test_pd_law_paper_gains_numbers():
    # KP = diag(3, 1), KD = diag(1.5, 1): errors (0.1, -0.2) and rates (0.4, 0.6)
    u = pd_law(np.array([0.0, 0.3, 0.0, -0.1]), np.array([0.1, 0.1, 0.4, 0.5]),
               np.array([3.0, 1.0]), np.array([1.5, 1.0]))
    np.testing.assert_allclose(u, [3.0 * 0.1 + 1.5 * 0.4, -0.2 + 0.6], rtol=1e-14)


@pytest.mark.parametrize('t', [0.0, 2.5, 13.0])
def test_pd_controller_command(t):
    ctrl = PDController()
    np.testing.assert_array_equal(ctrl.kp, [3.0, 1.0])
    np.testing.assert_array_equal(ctrl.kd, [1.5, 1.0])
    thc = np.array([0.2, -0.1, 0.05, 0.3])
    u, ref = ctrl.command(t, thc)
    r = paper_reference(t)
    np.testing.assert_allclose(ref, r, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(u, [3.0 * (r[0] - 0.2) + 1.5 * (r[2] - 0.05),
                                   1.0 * (r[1] + 0.1) + 1.0 * (r[3] - 0.3)],
                               rtol=1e-12, atol=1e-13)


def test_pd_controller_custom_reference():
    ctrl = PDController(kp=(2.0, 4.0), kd=(0.5, 0.25), reference=Reference.setpoint((1.0, -1.0)))
    u, ref = ctrl.command(3.0, [0.5, 0.0, 0.2, -0.4])
    np.testing.assert_array_equal(ref, [1.0, -1.0, 0.0, 0.0])
    np.testing.assert_allclose(u, [2.0 * 0.5 - 0.5 * 0.2, -4.0 + 0.25 * 0.4], rtol=1e-15)
