"""
One bounded YAML loader for every text that comes from outside.

Scenario files, ``-p KEY=VALUE`` values, the plant's ``events`` parameter,
parameter files and the metadata of recorded bags are all read with
:func:`safe_load`. On top of PyYAML's safe loader it refuses what makes a
small text expensive or ambiguous:

- aliases (``*name``): a "billion laughs" alias bomb expands exponentially
  and ``&a [*a]`` is a self-referencing list; the files of this project
  need neither, so every alias is refused;
- nesting deeper than :data:`MAX_DEPTH` levels (``[[[[...`` would otherwise
  end in a ``RecursionError``);
- texts longer than :data:`MAX_BYTES` characters;
- a mapping that repeats a key (PyYAML keeps the last one silently).

Each refusal, and every YAML syntax error, raises :class:`YamlLoadError`,
which is both a ``ValueError`` and a ``yaml.YAMLError`` (so that existing
``except yaml.YAMLError`` handlers keep working); its message names the
source and the key path where it can. :func:`excerpt` gives the bounded
``repr`` that error messages quote.

The module needs PyYAML only.
"""

import reprlib

import yaml

__all__ = ['EXCERPT_LENGTH', 'MAX_BYTES', 'MAX_DEPTH', 'YamlLoadError', 'excerpt',
           'safe_load']

#: Longest text :func:`safe_load` accepts by default [characters] (1 MiB).
MAX_BYTES = 1 << 20
#: Deepest nesting of sequences and mappings :func:`safe_load` accepts.
MAX_DEPTH = 64
#: Longest excerpt of a value quoted in an error message [characters].
EXCERPT_LENGTH = 80

_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxstring = EXCERPT_LENGTH
_REPR.maxother = EXCERPT_LENGTH
_REPR.maxlong = EXCERPT_LENGTH
for _name in ('maxlist', 'maxtuple', 'maxdict', 'maxset', 'maxfrozenset', 'maxdeque',
              'maxarray'):
    setattr(_REPR, _name, 8)


def excerpt(value, limit=EXCERPT_LENGTH):
    """
    Bounded ``repr`` of ``value`` for an error message.

    Parameters
    ----------
    value : object
        Any value; nested containers and long strings are abbreviated
        without walking all of them.
    limit : int, optional
        Longest result [characters]; longer ones end with ``...``.

    Returns
    -------
    str

    """
    try:
        text = _REPR.repr(value)
    except Exception:  # noqa: B902 - a broken __repr__ must not hide the real error
        text = f'<{type(value).__name__}>'
    if len(text) > limit:
        text = text[:max(limit - 3, 1)] + '...'
    return text


class YamlLoadError(yaml.YAMLError, ValueError):
    """
    A text is not acceptable YAML (syntax, alias, depth, size, duplicate key).

    Parameters
    ----------
    message : str
        The full message (it names the source).
    key : str, optional
        Key path of the offending node (``'events[1].start'``), if known.

    """

    def __init__(self, message, key=None):
        """Keep the key path next to the message."""
        super().__init__(message)
        self.key = key


def _join(parent, key):
    return f'{parent}.{key}' if parent else str(key)


def _short(text, limit=40):
    """``text`` cut to ``limit`` characters (with ``...``)."""
    text = str(text)
    return text if len(text) <= limit else text[:limit - 3] + '...'


class _Loader(yaml.SafeLoader):
    """Safe loader that refuses aliases and deep nesting while composing."""

    def __init__(self, stream, source, max_depth):
        super().__init__(stream)
        self._source = source
        self._max_depth = max_depth
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise YamlLoadError(
                f'{self._source}: YAML aliases (*{_short(event.anchor)}) are not '
                f'allowed (line {event.start_mark.line + 1}); write the value out')
        if self.check_event(yaml.SequenceStartEvent, yaml.MappingStartEvent):
            self._depth += 1
            if self._depth > self._max_depth:
                mark = self.peek_event().start_mark
                raise YamlLoadError(f'{self._source}: nested deeper than {self._max_depth} '
                                    f'levels (line {mark.line + 1})')
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1
        return super().compose_node(parent, index)


def _check_duplicates(node, path):
    """Raise on the first mapping that repeats a key, naming its key path."""
    # Iterative (depth-first, in document order): the depth is bounded
    # already, but this keeps the stack flat.
    stack = [(node, path)]
    while stack:
        node, path = stack.pop()
        children = []
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for key_node, value_node in node.value:
                if not isinstance(key_node, yaml.ScalarNode):
                    children.append((value_node, path))
                    continue
                if key_node.tag == 'tag:yaml.org,2002:merge':
                    continue
                ident = (key_node.tag, key_node.value)
                where = _join(path, _short(key_node.value))
                line = key_node.start_mark.line + 1
                if ident in seen:
                    raise YamlLoadError(f'{where}: duplicate key (lines {seen[ident]} and '
                                        f'{line})', where)
                seen[ident] = line
                children.append((value_node, where))
        elif isinstance(node, yaml.SequenceNode):
            children = [(item, f'{path}[{i}]') for i, item in enumerate(node.value)]
        stack.extend(reversed(children))


def _read(stream, max_bytes, source):
    """Text of ``stream`` (str, bytes or a file object), at most ``max_bytes`` long."""
    if hasattr(stream, 'read'):
        try:
            text = stream.read(max_bytes + 1)
        except UnicodeDecodeError as exc:
            raise YamlLoadError(f'{source}: not a UTF-8 text file ({exc.reason} at byte '
                                f'{exc.start})') from None
    else:
        text = stream
    if isinstance(text, (bytes, bytearray)):
        try:
            text = bytes(text).decode('utf-8')
        except UnicodeDecodeError as exc:
            raise YamlLoadError(f'{source}: not UTF-8 text ({exc.reason} at byte '
                                f'{exc.start})') from None
    if not isinstance(text, str):
        raise YamlLoadError(f'{source}: expected YAML text, got {type(text).__name__}')
    if len(text) > max_bytes:
        raise YamlLoadError(f'{source}: longer than {max_bytes} characters: refused')
    return text


def safe_load(stream, source=None, max_bytes=MAX_BYTES, max_depth=MAX_DEPTH):
    """
    Parse one YAML document with the bounds of the module docstring.

    Parameters
    ----------
    stream : str, bytes or file object
        The YAML text (a file object is read, at most ``max_bytes + 1``
        characters).
    source : str, optional
        What the text is, for messages: a file path or ``'-p observer.eta'``;
        defaults to the stream's ``name`` or ``'<string>'``.
    max_bytes : int, optional
        Longest text accepted [characters].
    max_depth : int, optional
        Deepest nesting of sequences and mappings accepted.

    Returns
    -------
    object
        The document (``None`` for an empty one), as ``yaml.safe_load``.

    Raises
    ------
    YamlLoadError
        On bad YAML, a text too long, an alias, deeper nesting or a
        duplicate key; the message starts with the key path (duplicates) or
        names the source.

    """
    if source is None:
        source = getattr(stream, 'name', None) or '<string>'
    source = str(source)
    text = _read(stream, max_bytes, source)
    loader = _Loader(text, source, max_depth)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_duplicates(node, '')
        return loader.construct_document(node)
    except YamlLoadError:
        raise
    except yaml.YAMLError as exc:
        detail = ' '.join(str(exc).split())
        raise YamlLoadError(f'{source}: not valid YAML: {detail}') from None
    except (ValueError, TypeError, OverflowError, RecursionError, MemoryError) as exc:
        # e.g. an integer of more than 4300 digits or a date like 2020-13-45.
        raise YamlLoadError(f'{source}: cannot construct a value: '
                            f'{_short(exc, 200)}') from None
    finally:
        loader.dispose()
