"""
:class:`Setting`: one configuration value with its type, unit, range, default and description.

A setting checks the values it is given (:meth:`Setting.check`, as a node
parameter takes them) and states its rules for the other readers of the
schema: the node parameter descriptors (:class:`flexarm_ros.nodes.params.ParamSpec`),
the scenario loader (:meth:`Setting.bounds`) and the README tables
(:attr:`Setting.constraints`). ROS-free.
"""

import dataclasses
import math
import typing

import numpy as np

__all__ = ['KINDS', 'Setting']

#: Value types of a setting (the ROS parameter types they are declared as).
KINDS = ('bool', 'integer', 'double', 'string', 'double_array', 'string_array')


def _fmt(value):
    """Bound as written in messages: ``0`` rather than ``0.0``."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


def _kind_of(default):
    """Kind of a setting inferred from its default."""
    if isinstance(default, bool):
        return 'bool'
    if isinstance(default, (int, np.integer)):
        return 'integer'
    if isinstance(default, (float, np.floating)):
        return 'double'
    if isinstance(default, str):
        return 'string'
    return 'double_array'


def _normalized(kind, default):
    if default is None:
        return None
    if kind == 'integer':
        return int(default)
    if kind == 'double':
        return float(default)
    if kind == 'double_array':
        return tuple(float(v) for v in default)
    if kind == 'string_array':
        return tuple(default)
    return default


@dataclasses.dataclass(frozen=True)
class Setting:
    """
    One setting of the configuration.

    Parameters
    ----------
    name : str
        Parameter name on the nodes (``'observer.eta'``).
    default : bool, int, float, str or sequence of float
        Also fixes the type when ``kind`` is not given (a sequence is a double
        array). ``None`` when the value comes from the shared file
        (``shared``).
    description : str
        What it is, without the unit.
    unit : str
        SI unit (``'s'``, ``'N m'``; ``''`` for none).
    lo, hi : float, optional
        Range of a number (inclusive); for a double array, the bound of every
        element.
    strict : bool
        The lower bound is exclusive (``> lo``).
    length : int, optional
        Exact length of a double array.
    min_length : int, optional
        Least length of a double array.
    pairs : bool
        A double array holding pairs (even length).
    choices : sequence, optional
        Allowed values of a string (or of an integer).
    read_only : bool
        Not settable on a running node.
    kind : str, optional
        One of :data:`KINDS`; default inferred from ``default``.
    nodes : tuple of str
        Nodes that declare it as a parameter.
    scenario : str or callable, optional
        Where a :class:`~flexarm_ros.core.scenario.Scenario` holds its value
        (an attribute path, ``'controller.kp'``, ``'model_values.l1'``), or
        ``f(scenario, run)`` with ``run`` the ``clock_mode`` and
        ``integrator`` of a graph run: the value ``flexarm-run`` writes in
        the parameter files. None: not written.
    shared : str, optional
        Key path of its default in the shared parameter file
        ``config/flexarm.yaml`` (``'observer.eta'``).
    what : str, optional
        Noun of the value in scenario messages (``'fault mode'``).
    variant : str, optional
        The reference type (or event type) the setting belongs to.
    note : str
        Extra text for the README table (e.g. what ``flexarm-run`` sets).

    """

    name: str
    default: typing.Any
    description: str
    unit: str = ''
    lo: typing.Optional[float] = None
    hi: typing.Optional[float] = None
    strict: bool = False
    length: typing.Optional[int] = None
    min_length: typing.Optional[int] = None
    pairs: bool = False
    choices: typing.Optional[tuple] = None
    read_only: bool = False
    kind: typing.Optional[str] = None
    nodes: tuple = ()
    scenario: typing.Any = None
    shared: typing.Optional[str] = None
    what: typing.Optional[str] = None
    variant: typing.Optional[str] = None
    note: str = ''

    def __post_init__(self):
        """Infer the kind, normalize the default and check it."""
        kind = self.kind or _kind_of(self.default)
        if kind not in KINDS:
            raise ValueError(f'{self.name}: unknown kind {kind!r}')
        object.__setattr__(self, 'kind', kind)
        object.__setattr__(self, 'default', _normalized(kind, self.default))
        if self.choices is not None:
            object.__setattr__(self, 'choices', tuple(self.choices))
        if self.default is not None:
            self.check(self.default)

    def with_default(self, default):
        """Copy of the setting with another default (checked)."""
        return dataclasses.replace(self, default=default)

    @property
    def full_description(self):
        """Description with the unit, as the parameter descriptor gives it."""
        return f'{self.description} [{self.unit}]' if self.unit else self.description

    @property
    def constraints(self):
        """Human-readable constraints, the descriptor's ``additional_constraints``."""
        parts = []
        if self.kind == 'double_array':
            if self.length is not None:
                parts.append(f'exactly {self.length} finite values')
            else:
                least = self.min_length or 0
                parts.append(f'at least {least} finite values' if least else 'finite values')
            if self.pairs:
                parts.append('pairs (even length)')
        elif self.kind == 'double':
            parts.append('finite')
        if self.choices is not None and self.kind == 'string':  # integers: their range
            parts.append('one of: ' + ', '.join(repr(c) if c == '' else c for c in self.choices))
        if self.lo is not None:
            parts.append(('> ' if self.strict else '>= ') + _fmt(self.lo))
        if self.hi is not None:
            parts.append('<= ' + _fmt(self.hi))
        return ', '.join(parts)

    def bounds(self):
        """Range as keyword arguments ``gt``/``ge``/``le`` (for the scenario loader)."""
        out = {}
        if self.lo is not None:
            out['gt' if self.strict else 'ge'] = self.lo
        if self.hi is not None:
            out['le'] = self.hi
        return out

    def _check_bounds(self, value, where):
        if self.lo is not None:
            if self.strict and not value > self.lo:
                raise ValueError(f'{where}: must be > {_fmt(self.lo)}, got {value!r}')
            if not value >= self.lo:
                raise ValueError(f'{where}: must be >= {_fmt(self.lo)}, got {value!r}')
        if self.hi is not None and not value <= self.hi:
            raise ValueError(f'{where}: must be <= {_fmt(self.hi)}, got {value!r}')

    def check(self, value):
        """
        Validate a value of the setting.

        Parameters
        ----------
        value : object
            As rclpy gives it (a double array may be a list or an ``array.array``).

        Returns
        -------
        bool, int, float, str or tuple of float
            The normalized value.

        Raises
        ------
        ValueError
            With a message naming the setting and the reason.

        """
        name = self.name
        if self.kind == 'bool':
            if not isinstance(value, bool):
                raise ValueError(f'{name}: expected a bool, got {value!r}')
            return value
        if self.kind == 'string':
            if not isinstance(value, str):
                raise ValueError(f'{name}: expected a string, got {value!r}')
            if self.choices is not None and value not in self.choices:
                raise ValueError(f"{name}: expected one of {', '.join(self.choices)}, "
                                 f'got {value!r}')
            return value
        if self.kind == 'integer':
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f'{name}: expected an integer, got {value!r}')
            value = int(value)
            self._check_bounds(value, name)
            return value
        if self.kind == 'double':
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f'{name}: expected a number, got {value!r}')
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f'{name}: must be finite, got {value!r}')
            self._check_bounds(value, name)
            return value
        if self.kind == 'string_array':
            return self._check_strings(value)
        return self._check_array(value)

    def _check_strings(self, value):
        """Check a string array; ``None`` (declared unset) is the empty one."""
        if value is None:
            return ()
        if isinstance(value, (str, bytes)) or not all(isinstance(v, str) for v in value):
            raise ValueError(f'{self.name}: expected a list of strings, got {value!r}')
        return tuple(value)

    def _check_array(self, value):
        name = self.name
        if isinstance(value, (str, bytes)):
            raise ValueError(f'{name}: expected an array of numbers, got {value!r}')
        try:
            values = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f'{name}: expected an array of numbers, got {value!r}') from None
        if self.length is not None and len(values) != self.length:
            raise ValueError(f'{name}: expected {self.length} values, got {len(values)}')
        if self.min_length is not None and len(values) < self.min_length:
            raise ValueError(f'{name}: expected at least {self.min_length} values, '
                             f'got {len(values)}')
        if self.pairs and len(values) % 2:
            raise ValueError(f'{name}: expected pairs of values (even length), '
                             f'got {len(values)}')
        for i, val in enumerate(values):
            if not math.isfinite(val):
                raise ValueError(f'{name}[{i}]: must be finite, got {val!r}')
            self._check_bounds(val, f'{name}[{i}]')
        return values
