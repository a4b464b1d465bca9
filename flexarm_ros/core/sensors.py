"""
Sensor and actuator models of the emulated hardware interface.

The ``ideal`` profile reproduces the paper (exact outputs, unlimited torque); the
``realistic`` profile quantizes the encoders, adds Gaussian noise to the tip
sensor, saturates the motor torques and, in the nodes, zeroes the torques when
commands stop arriving. Noise samples are drawn from ``numpy.random.Generator``
with the profile's seed, one per sample, so the offline simulator and the plant
node produce the same sequence.
"""

import math

import numpy as np

from ._jit import njit
from .model import _outputs_into
from .names import SENSOR_PROFILES

__all__ = ['PROFILES', 'SensorModel', 'quantize', 'saturate', 'sense']

#: Defaults of the two profiles (:data:`~flexarm_ros.core.names.SENSOR_PROFILES`).
PROFILES = SENSOR_PROFILES


@njit
def quantize(angle, cpr):
    """Quantize ``angle`` [rad] to an encoder of ``cpr`` counts per revolution (0: exact)."""
    if cpr <= 0:
        return angle
    step = 2.0 * math.pi / cpr
    return math.floor(angle / step + 0.5) * step


@njit
def saturate(u, limit):
    """Clip each motor torque to ``[-limit_i, limit_i]`` (a zero limit means none)."""
    out = u.copy()
    _saturate_inplace(out, limit)
    return out


@njit
def _saturate_inplace(out, limit):
    """:func:`saturate` applied to ``out`` (2,) in place."""
    for i in range(2):
        if limit[i] > 0.0:
            out[i] = min(max(out[i], -limit[i]), limit[i])


@njit
def sense(x, tip_noise, cpr, p):
    """Sample the outputs ``(th_c1, th_c2, y_tip)`` of the state ``x`` with the sensor model."""
    y = np.empty(3)
    _sense_into(x, tip_noise, cpr, p, y)
    return y


@njit
def _sense_into(x, tip_noise, cpr, p, y):
    """:func:`sense` written into ``y`` (3,)."""
    _outputs_into(x, p, y)
    y[0] = quantize(y[0], cpr)
    y[1] = quantize(y[1], cpr)
    y[2] = y[2] + tip_noise


class SensorModel:
    """
    A sensor/actuator profile with its noise generator.

    Parameters
    ----------
    profile : {'ideal', 'realistic'}
    **overrides
        Any key of :data:`PROFILES`.

    """

    def __init__(self, profile='ideal', **overrides):
        if profile not in PROFILES:
            raise ValueError(f'sensors.profile: expected one of {sorted(PROFILES)}, '
                             f'got {profile!r}')
        cfg = dict(PROFILES[profile])
        unknown = sorted(set(overrides) - set(cfg))
        if unknown:
            raise ValueError(f'sensors.{unknown[0]}: unknown key')
        cfg.update(overrides)
        self.profile = profile
        self.encoder_cpr = int(cfg['encoder_cpr'])
        self.tip_noise_std = float(cfg['tip_noise_std'])
        self.torque_limit = np.asarray(cfg['torque_limit'], dtype=float).reshape(2)
        self.command_timeout = float(cfg['command_timeout'])
        self.seed = int(cfg['seed'])
        if self.encoder_cpr < 0 or self.tip_noise_std < 0.0 or np.any(self.torque_limit < 0.0) \
                or self.command_timeout < 0.0:
            raise ValueError('sensors: encoder_cpr, tip_noise_std, torque_limit and '
                             'command_timeout must be >= 0')
        self.reset()

    def reset(self):
        """Restart the noise sequence from the seed."""
        self.rng = np.random.default_rng(self.seed)

    def noise(self, n):
        """Return the next ``n`` tip-sensor noise samples [rad]."""
        if self.tip_noise_std == 0.0:
            return np.zeros(n)
        return self.rng.normal(0.0, self.tip_noise_std, size=n)
