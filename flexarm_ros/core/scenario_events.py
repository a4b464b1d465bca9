"""
The ``events`` of a scenario: actuator faults and collisions.

:class:`ActuatorFault` and :class:`Collision` hold a validated event;
:func:`events` checks an ``events`` list with the rules of the injector's
``event.*`` settings in :mod:`flexarm_ros.schema` (motor, mode, efficiency,
bias, preset, link, position, force, mapping), plus what only a list has:
start before the run's end, end after start, no two overlapping faults of one
motor. The kernels' view of them is
:func:`~flexarm_ros.core.perturbations.perturbations_from_events`.
"""

from dataclasses import dataclass
import math
import typing

from flexarm_ros.core import keypath as kp
from flexarm_ros.core.yamlsafe import excerpt
from flexarm_ros.schema import COLLISION_PRESETS, SETTINGS

__all__ = ['ActuatorFault', 'Collision', 'events']


# ----------------------------------------------------------------------------
# Events.

def _end_to_dict(end):
    """``math.inf`` becomes ``None`` (YAML ``null``)."""
    return None if math.isinf(end) else end


@dataclass(frozen=True)
class ActuatorFault:
    """
    A motor that stops delivering the commanded torque.

    Attributes
    ----------
    start, end : float
        Active for ``start <= t < end`` [s]; ``end`` is ``math.inf`` for
        "until the end".
    motor : int
        1 or 2.
    mode : str
        ``'efficiency'``: delivers ``efficiency * u``; ``'stuck'``: keeps the
        torque it delivered at ``start``; ``'zero'``: delivers nothing;
        ``'bias'``: delivers ``u + bias``.
    efficiency : float or None
        In [0, 1], mode ``'efficiency'`` only (else None).
    bias : float or None
        [N m], mode ``'bias'`` only (else None).

    """

    start: float
    end: float
    motor: int
    mode: str
    efficiency: typing.Optional[float] = None
    bias: typing.Optional[float] = None
    type: typing.ClassVar[str] = 'actuator_fault'  # noqa: A003 (the YAML key)

    def active(self, t):
        """Whether the fault acts at time ``t`` [s]."""
        return self.start <= t < self.end

    def to_dict(self):
        """Plain dict of the event entry."""
        out = {'type': self.type, 'start': self.start, 'end': _end_to_dict(self.end),
               'motor': self.motor, 'mode': self.mode}
        if self.mode == 'efficiency':
            out['efficiency'] = self.efficiency
        if self.mode == 'bias':
            out['bias'] = self.bias
        return out


@dataclass(frozen=True)
class Collision:
    """
    A planar force pushing on a point of the arm.

    Attributes
    ----------
    start, end : float
        Active for ``start <= t < end`` [s]; ``end`` may be ``math.inf``.
    link : int
        1 (rigid link) or 2 (flexible forearm).
    position : float
        Fraction of the link length in [0, 1]; 1 on link 1 is the elbow O1,
        1 on link 2 the deformed tip O2e.
    force : tuple of 2 floats
        Force in the world frame [N].
    mapping : str
        ``'paper'``: F mapped to extra joint torques J_P(theta_c)^T F as in the
        paper; ``'full'``: generalized force J_P(q)^T F on all coordinates.

    """

    start: float
    end: float
    link: int
    position: float
    force: tuple
    mapping: str = 'paper'
    type: typing.ClassVar[str] = 'collision'  # noqa: A003 (the YAML key)

    def active(self, t):
        """Whether the force acts at time ``t`` [s]."""
        return self.start <= t < self.end

    def to_dict(self):
        """Plain dict of the event entry."""
        return {'type': self.type, 'start': self.start, 'end': _end_to_dict(self.end),
                'link': self.link, 'position': self.position,
                'force': [float(v) for v in self.force], 'mapping': self.mapping}


_EVENT = {s.name.split('.', 1)[1]: s for s in SETTINGS if s.name.startswith('event.')}
#: Keys of an event by its type.
_EVENT_KEYS = {kind: ('type', 'start', 'end') + tuple(
    name for name, item in _EVENT.items() if item.variant == kind)
    for kind in _EVENT['type'].choices}


def _event(value, key, duration):
    """Validate one entry of ``events``."""
    kp.mapping(value, key)
    if 'type' not in value:
        raise kp.fail(kp.join(key, 'type'), 'missing required key')
    kind = kp.setting_value(_EVENT['type'], value['type'], kp.join(key, 'type'))
    kp.check_keys(value, key, _EVENT_KEYS[kind], required=('start',))
    start = kp.number(value['start'], kp.join(key, 'start'), ge=0.0)
    if not start < duration:
        raise kp.fail(kp.join(key, 'start'),
                      f'must be < duration = {excerpt(duration)}, got {excerpt(start)}')
    end = value.get('end')
    if end is None:
        end = math.inf
    else:
        end = kp.number(end, kp.join(key, 'end'))
        if not end > start:
            raise kp.fail(kp.join(key, 'end'),
                          f'must be > start = {excerpt(start)}, got {excerpt(end)}')
    if kind == 'actuator_fault':
        kp.check_keys(value, key, _EVENT_KEYS[kind], required=('motor', 'mode'))
        motor = kp.setting_value(_EVENT['motor'], value['motor'], kp.join(key, 'motor'))
        mode = kp.setting_value(_EVENT['mode'], value['mode'], kp.join(key, 'mode'))
        extra = {}
        for name in ('efficiency', 'bias'):
            if mode == name and name not in value:
                raise kp.fail(kp.join(key, name), f'required for mode {excerpt(mode)}')
            if mode != name and name in value:
                raise kp.fail(kp.join(key, name), f'not allowed for mode {excerpt(mode)}')
        if mode == 'efficiency':
            extra['efficiency'] = kp.setting_value(_EVENT['efficiency'], value['efficiency'],
                                                   kp.join(key, 'efficiency'))
        if mode == 'bias':
            extra['bias'] = kp.setting_value(_EVENT['bias'], value['bias'], kp.join(key, 'bias'))
        return ActuatorFault(start=start, end=end, motor=motor, mode=mode, **extra)
    kp.check_keys(value, key, _EVENT_KEYS[kind], required=('force',))
    if 'preset' in value:
        preset = kp.string(value['preset'], kp.join(key, 'preset'), tuple(COLLISION_PRESETS),
                           what=_EVENT['preset'].what)
        for name in ('link', 'position'):
            if name in value:
                raise kp.fail(kp.join(key, name), "not allowed together with 'preset'")
        link, position = COLLISION_PRESETS[preset]
    else:
        for name in ('link', 'position'):
            if name not in value:
                raise kp.fail(kp.join(key, name), "missing required key (or give 'preset')")
        link = kp.setting_value(_EVENT['link'], value['link'], kp.join(key, 'link'))
        position = kp.setting_value(_EVENT['position'], value['position'],
                                    kp.join(key, 'position'))
    force = kp.setting_value(_EVENT['force'], value['force'], kp.join(key, 'force'))
    mapping = kp.setting_value(_EVENT['mapping'], value.get('mapping', _EVENT['mapping'].default),
                               kp.join(key, 'mapping'))
    return Collision(start=start, end=end, link=link, position=position, force=force,
                     mapping=mapping)


def events(value, duration):
    """Validate the ``events`` list."""
    items = kp.sequence(value, 'events', 'events')
    out = tuple(_event(item, f'events[{i}]', duration) for i, item in enumerate(items))
    for i, ev in enumerate(out):
        for j in range(i):
            other = out[j]
            if isinstance(ev, ActuatorFault) and isinstance(other, ActuatorFault) \
                    and ev.motor == other.motor and ev.start < other.end \
                    and other.start < ev.end:
                raise kp.fail(f'events[{i}]', f'overlaps events[{j}], a fault of the same '
                                              f'motor {ev.motor}')
    return out
