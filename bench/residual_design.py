#!/usr/bin/env python3
"""
Why the residual detector estimates the disturbance with the state, not from x_hat.

The issue's suggestion is a generalized-momentum residual computed on the
paper observer's estimate x_hat and the commands (De Luca's residual,
``r = K_I (p_hat(t) - p_hat(0) - int (G u + C^T qdot - K q - D qdot + r))``
with ``p = B(q) qdot``, all at x_hat). This script runs the same events
offline (realistic sensors, a +-5 % plant model) and prints, for that
residual projected on the motor torques (``G^+ r``) and for the detector
the suite ships (:mod:`flexarm_ros.core.residual`), how long each takes to
reach half of the true disturbance on the joint it acts on, and the angle
between the estimated and the true disturbance 0.5 s after the onset.

Run: ``python bench/residual_design.py`` (about a minute).
"""

import argparse
import math
import time

import numpy as np

from flexarm_ros.core.model import coriolis, mass_matrix, mass_matrix_derivative
from flexarm_ros.core.params import model_params, params_scalar
from flexarm_ros.core.residual import residual_detection
from flexarm_ros.core.scenario import load_scenario, scenario_from_dict
from flexarm_ros.core.simulator import Simulation

#: The events compared (each starts at 12 s), and the plant's mismatch.
CASES = {
    'motor 1, efficiency 0.1': {'type': 'actuator_fault', 'motor': 1, 'mode': 'efficiency',
                                'efficiency': 0.1},
    'motor 2, efficiency 0.1': {'type': 'actuator_fault', 'motor': 2, 'mode': 'efficiency',
                                'efficiency': 0.1},
    'motor 1, bias 0.2 N m': {'type': 'actuator_fault', 'motor': 1, 'mode': 'bias',
                              'bias': 0.2},
    'motor 2, bias 0.2 N m': {'type': 'actuator_fault', 'motor': 2, 'mode': 'bias',
                              'bias': 0.2},
    'O1, F = -(1, 1) N': {'type': 'collision', 'end': 14.0, 'link': 1, 'position': 1.0,
                          'force': [-1.0, -1.0]},
    'O2e, F = -(1, 1) N': {'type': 'collision', 'end': 14.0, 'link': 2, 'position': 1.0,
                           'force': [-1.0, -1.0]},
    'link 2 at 0.5, F = (0.5, -0.3) N': {'type': 'collision', 'end': 14.0, 'link': 2,
                                         'position': 0.5, 'force': [0.5, -0.3]},
}
MISMATCH = {'J1': '+5 %', 'J2': '-5 %', 'h3': '+5 %', 'f1': '-4 %', 'f2': '+5 %'}
START = 12.0


def momentum_residual(xh, u, dt, p, gain):
    """De Luca's momentum residual on the estimate ``xh`` (n, 8), projected on G: (n, 2)."""
    n = xh.shape[0]
    g = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, p.dphi10], [0.0, p.dphi20]])
    g_pinv = np.linalg.pinv(g)
    k = np.array([0.0, 0.0, p.k1, p.k2])
    d = np.array([0.0, 0.0, p.d1, p.d2])
    r = np.zeros(4)
    integral = np.zeros(4)
    out = np.zeros((n, 2))
    p0 = mass_matrix(xh[0, :4], p) @ xh[0, 4:]
    for i in range(n - 1):
        q, qd = xh[i, :4], xh[i, 4:]
        bdot = np.einsum('kij,k->ij', mass_matrix_derivative(q, p), qd)
        integral += dt * (g @ u[i] + bdot @ qd - coriolis(q, qd, p) - k * q - d * qd + r)
        r = gain * (mass_matrix(xh[i + 1, :4], p) @ xh[i + 1, 4:] - p0 - integral)
        out[i + 1] = g_pinv @ r
    return out


def _half_time(est, true, k0, joint):
    target = 0.5 * abs(true[k0:k0 + 300, joint]).mean()
    hit = np.nonzero(np.abs(est[k0:, joint]) >= target)[0]
    return math.nan if not hit.size else hit[0] * 1e-3


def _angle(a, b):
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na == 0 or nb == 0:
        return math.nan
    return math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b) / (na * nb)))))


def main():
    """Run the comparison and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--gain', type=float, default=20.0,
                        help='momentum residual gain K_I [1/s] (default 20)')
    args = parser.parse_args()
    base = load_scenario('actuator_fault').to_dict()
    print(f'plant mismatch {MISMATCH}; realistic sensors; events at {START:g} s; '
          f'momentum residual gain {args.gain:g} 1/s')
    print(f"{'event':34s} {'t_50% [s]: x_hat residual':>27s} {'ours':>7s}   "
          f"{'angle at +0.5 s [deg]: x_hat':>29s} {'ours':>6s}")
    start = time.perf_counter()
    for name, event in CASES.items():
        data = dict(base, duration=16.0, sensors={'profile': 'realistic'},
                    plant_model=MISMATCH, events=[dict(event, start=START)])
        sc = scenario_from_dict(data)
        sim = Simulation.from_scenario(sc)
        s = sim.run()
        p = model_params(sc.to_dict()['model'])
        true = s['u_motor'] + s['u_ext'] - s['u']
        mom = momentum_residual(s['xhat'], s['u'], sc.dt, p, args.gain)
        ours = residual_detection(s['t'], s['y'], s['u'], sc.dt, params_scalar(p), sc.monitor,
                                  sc.sensors)['disturbance']
        k0 = int(round(START / sc.dt)) + 1
        joint = int(np.argmax(np.abs(true[k0:k0 + 300]).mean(0)))
        k5 = k0 + 500
        print(f'{name:34s} {_half_time(mom, true, k0, joint):27.3f} '
              f'{_half_time(ours, true, k0, joint):7.3f}   '
              f'{_angle(mom[k5], true[k5]):29.1f} {_angle(ours[k5], true[k5]):6.1f}')
    print(f'({time.perf_counter() - start:.0f} s)')


if __name__ == '__main__':
    main()
