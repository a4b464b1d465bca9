"""
Checks of YAML values that name the key path of what they reject, and key paths themselves.

Each check takes the key path of the value it checks (``events[1].force``) and
raises :class:`~flexarm_ros.core.expr.ScenarioError` whose message starts with
it, e.g. ``events[1].force: expected 2 numbers, got 3``. :func:`setting_value`
checks a value against a :class:`~flexarm_ros.schema.Setting` (its type,
length, range and choices). :func:`split_path` and :func:`set_path` read and
apply dotted key paths (``'events[0].start'``) for overrides.
"""

import re

import numpy as np

from flexarm_ros.core.expr import parse_number, ScenarioError
from flexarm_ros.core.yamlsafe import excerpt

__all__ = [
    'bounded', 'check_keys', 'fail', 'format_path', 'integer', 'join', 'mapping', 'number',
    'numbers', 'section', 'sequence', 'set_path', 'setting_value', 'short_key', 'split_path',
    'string',
]

_SEGMENT = re.compile(r'^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$')
#: Keys dropped when the key on the left is overridden.
_DEPENDENT = {
    'type': None,   # everything but start/end (events) or everything (reference)
    'mode': ('efficiency', 'bias'),
    'preset': ('link', 'position'),
}


def join(parent, key):
    """Key path of ``key`` inside ``parent`` (``''`` for the top level)."""
    return f'{parent}.{key}' if parent else str(key)


def fail(key, message):
    """Build the :class:`ScenarioError` for ``key``."""
    return ScenarioError(f'{key}: {message}', key)


def mapping(value, key):
    """Check that ``value`` is a mapping with string keys."""
    if not isinstance(value, dict):
        raise fail(key, f'expected a mapping, got {excerpt(value)}')
    for name in value:
        if not isinstance(name, str):
            raise fail(join(key, excerpt(name, 40)), 'keys must be strings')
    return value


def check_keys(value, key, allowed, required=()):
    """Reject keys outside ``allowed`` and report the first missing required key."""
    mapping(value, key)
    for name in value:
        if name not in allowed:
            raise fail(join(key, short_key(name, 40)),
                       f"unknown key (allowed: {', '.join(allowed)})")
    for name in required:
        if name not in value:
            raise fail(join(key, name), 'missing required key')


def bounded(number, key, gt=None, ge=None, lt=None, le=None):
    """Check the bounds of an already parsed number."""
    if gt is not None and not number > gt:
        raise fail(key, f'must be > {_fmt(gt)}, got {excerpt(number)}')
    if ge is not None and not number >= ge:
        raise fail(key, f'must be >= {_fmt(ge)}, got {excerpt(number)}')
    if lt is not None and not number < lt:
        raise fail(key, f'must be < {_fmt(lt)}, got {excerpt(number)}')
    if le is not None and not number <= le:
        raise fail(key, f'must be <= {_fmt(le)}, got {excerpt(number)}')
    return number


def _fmt(bound):
    """Bound as written in messages: ``0`` rather than ``0.0``."""
    if isinstance(bound, float) and bound.is_integer():
        return str(int(bound))
    return repr(bound)


def number(value, key, **bounds):
    """Parse a finite number, or an expression, and check its bounds."""
    return bounded(parse_number(value, key), key, **bounds)


def sequence(value, key, what):
    """Check that ``value`` is a list (tuple, 1-D array) and return it as a list."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise fail(key, f'expected a list of {what}, got {excerpt(value)}')
    return list(value)


def numbers(value, key, count, **bounds):
    """Parse a list of exactly ``count`` numbers into a tuple of floats."""
    items = sequence(value, key, f'{count} numbers')
    if len(items) != count:
        raise fail(key, f'expected {count} numbers, got {len(items)}')
    return tuple(number(item, f'{key}[{i}]', **bounds) for i, item in enumerate(items))


def integer(value, key, choices=None, ge=None):
    """Check an integer; ``bool`` and floats are rejected."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise fail(key, f'expected an integer, got {excerpt(value)}')
    value = int(value)
    if choices is not None and value not in choices:
        allowed = ' or '.join(str(c) for c in choices)
        raise fail(key, f'must be {allowed}, got {excerpt(value)}')
    if ge is not None:
        bounded(value, key, ge=ge)
    return value


def string(value, key, choices=None, what='value'):
    """Check a string, optionally one of ``choices``."""
    if not isinstance(value, str):
        raise fail(key, f'expected a string, got {excerpt(value)}')
    if choices is not None and value not in choices:
        raise fail(key, f'unknown {what} {excerpt(value)} '
                        f"(expected one of {', '.join(choices)})")
    return value


def section(data, key, allowed, defaults):
    """Merge a scenario section over the known keys of the shared defaults."""
    given = mapping(data.get(key, {}), key)
    check_keys(given, key, allowed)
    base = defaults.get(key) if isinstance(defaults, dict) else None
    merged = {k: v for k, v in (base or {}).items() if k in allowed} \
        if isinstance(base, dict) else {}
    merged.update(given)
    for name in allowed:
        if name not in merged:
            raise fail(join(key, name),
                       'no value in the scenario nor in the shared parameter file')
    return merged


def setting_value(item, value, key):
    """
    Check a YAML value against the rules of a schema setting.

    Parameters
    ----------
    item : flexarm_ros.schema.Setting
        Gives the kind, length, range and choices.
    value : object
        As read from YAML (numbers may be expressions, see :func:`expr.parse_number`).
    key : str
        Key path of the value, for messages.

    Returns
    -------
    float, int, str or tuple of float

    """
    bounds = item.bounds()
    if item.kind == 'double':
        return number(value, key, **bounds)
    if item.kind == 'double_array':
        return numbers(value, key, item.length, **bounds)
    if item.kind == 'integer':
        if item.choices is not None:
            return integer(value, key, choices=item.choices)
        return bounded(integer(value, key, ge=bounds.get('ge')), key, le=bounds.get('le'))
    return string(value, key, item.choices, what=item.what or 'value')


def short_key(text, limit=80):
    """Shorten a key path for a message to at most ``limit`` characters (quoted if odd)."""
    if not text.isprintable():
        return excerpt(text, limit)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def split_path(dotted):
    """Split ``'events[1].force[0]'`` into ``['events', 1, 'force', 0]``."""
    if not isinstance(dotted, str) or not dotted:
        raise ScenarioError(f'{excerpt(dotted)}: expected a dotted key path', str(dotted))
    parts = []
    for segment in dotted.split('.'):
        match = _SEGMENT.match(segment.strip())
        if match is None:
            raise ScenarioError(f'{short_key(dotted)}: malformed key path', dotted)
        parts.append(match.group(1))
        parts += [int(i) for i in re.findall(r'\[(\d+)\]', match.group(2))]
    return parts


def set_path(data, dotted, value):
    """Set ``value`` at the key path ``dotted`` inside nested dicts and lists."""
    parts = split_path(dotted)
    node = data
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = format_path(parts[:depth + 1])
        if isinstance(part, int):
            if not isinstance(node, list):
                raise ScenarioError(f'{where}: cannot index a non-list', where)
            if part >= len(node):
                raise ScenarioError(f'{where}: index out of range (length {len(node)})', where)
        elif not isinstance(node, dict):
            raise ScenarioError(f'{where}: parent is not a mapping', where)
        if last:
            if not isinstance(part, int) and part in _DEPENDENT and isinstance(node, dict) \
                    and node.get(part) != value:
                dropped = _DEPENDENT[part]
                if dropped is None:
                    keep = ('start', 'end') if where.startswith('events') else ()
                    dropped = [k for k in node if k not in keep]
                for name in dropped:
                    node.pop(name, None)
            node[part] = value
            return
        if not isinstance(part, int) and part not in node:
            node[part] = {}
        node = node[part]


def format_path(parts):
    """Inverse of :func:`_split_path`."""
    out = ''
    for part in parts:
        out = f'{out}[{part}]' if isinstance(part, int) else join(out, part)
    return out
