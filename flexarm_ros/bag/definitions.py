"""
ROS type names, installed message classes and rosbag2 schema text.

The schema text of a type is what rosbag2's ``LocalMessageDefinitionSource``
(Jazzy) stores in an MCAP Schema record: the ``.msg`` file of the type as
installed under ``<prefix>/share/<pkg>/msg/``, followed, for every
non-primitive field type of its closure, by a newline, a line of 80 ``=``,
a line ``MSG: pkg/Type`` and that type's text. The dependencies of one file
are visited in sorted order (rosbag2 keeps them in a ``std::set``),
depth-first, each type once. When a ``.msg`` file of the closure is missing,
the whole definition falls back to the ``.idl`` files (encoding ``ros2idl``),
as rosbag2 does.
"""

import collections
import functools
import importlib
import os
import re
import sys

__all__ = [
    'BagError',
    'BagMessage',
    'PRIMITIVE_TYPES',
    'SEPARATOR',
    'message_class',
    'message_definition',
    'message_definition_with_encoding',
    'msg_dependencies',
    'package_share_directory',
    'split_type_name',
    'TopicInfo',
    'type_name_of',
]

SEPARATOR = '=' * 80
"""The line between two definitions of a closure."""

PRIMITIVE_TYPES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'))
"""The field types rosbag2 does not look up (its ``PRIMITIVE_TYPES``)."""

# rosbag2: (?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+  (no multiline: ^ = start of text)
_MSG_FIELD_TYPE = re.compile(r'(?:\A|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_INCLUDE = re.compile(r'(?:\A|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_ROS_NAME = '[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_2 = re.compile(f'^({_ROS_NAME})/({_ROS_NAME})$')
_TYPE_3 = re.compile(f'^({_ROS_NAME})/({_ROS_NAME})/({_ROS_NAME})$')


TopicInfo = collections.namedtuple(
    'TopicInfo',
    ['name', 'type', 'qos_profiles', 'message_count', 'serialization_format', 'type_hash'])
TopicInfo.__doc__ = """
A topic of a bag.

Fields: ``name`` (str), ``type`` (``pkg/msg/Type``), ``qos_profiles`` (list of
rclpy QoSProfile), ``message_count`` (int), ``serialization_format``
(``'cdr'``), ``type_hash`` (``RIHS01_...`` or ``''``).
"""

BagMessage = collections.namedtuple(
    'BagMessage', ['topic', 'type', 'log_time_ns', 'publish_time_ns', 'data'])
BagMessage.__doc__ = """
One recorded message.

Fields: ``topic``, ``type`` (``pkg/msg/Type``), ``log_time_ns`` (receive time),
``publish_time_ns`` and ``data`` (the CDR bytes).
"""


class BagError(Exception):
    """
    A problem with a bag, its path or a type it needs.

    The message names the path (or type) and the reason, and for truncated or
    corrupt files suggests ``mcap recover IN -o OUT``.
    """


def split_type_name(type_name):
    """
    Split a ROS type name into package, namespace and type.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` or ``pkg/Type`` (namespace ``msg``).

    Returns
    -------
    tuple of str
        ``(package, namespace, type)``.

    Raises
    ------
    BagError
        If the name has neither form.

    """
    match = _TYPE_3.match(type_name or '')
    if match:
        return match.group(1), match.group(2), match.group(3)
    match = _TYPE_2.match(type_name or '')
    if match:
        return match.group(1), 'msg', match.group(2)
    raise BagError(f'invalid ROS type name {type_name!r}: expected pkg/msg/Type')


def type_name_of(msg_or_class):
    """
    Return the ``pkg/msg/Type`` name of a ROS message or message class.

    Parameters
    ----------
    msg_or_class : object or type
        An rclpy message instance or its generated class.

    Returns
    -------
    str
        For example ``'sensor_msgs/msg/JointState'``.

    Raises
    ------
    BagError
        If the object is not a generated ROS interface.

    """
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = getattr(cls, '__module__', '').split('.')
    if len(parts) < 3 or not hasattr(cls, 'get_fields_and_field_types'):
        raise BagError(f'{cls!r} is not a generated ROS message class')
    return f'{parts[0]}/{parts[1]}/{cls.__name__}'


@functools.lru_cache(maxsize=None)
def message_class(type_name):
    """
    Return the installed message class of a ROS type.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` (or ``pkg/Type``); service event types such as
        ``pkg/srv/Name_Event`` work too.

    Returns
    -------
    type
        The generated rclpy class.

    Raises
    ------
    BagError
        If the type name is malformed or the type is not installed.

    """
    package, namespace, name = split_type_name(type_name)
    try:
        module = importlib.import_module(f'{package}.{namespace}')
    except ImportError as exc:
        raise BagError(
            f'message type {type_name!r} is not installed (cannot import '
            f'{package}.{namespace}: {exc})') from None
    cls = getattr(module, name, None)
    if not isinstance(cls, type) or not hasattr(cls, 'get_fields_and_field_types'):
        raise BagError(
            f'message type {type_name!r} is not installed ({package}.{namespace} has no '
            f'message {name!r})')
    return cls


@functools.lru_cache(maxsize=None)
def package_share_directory(package):
    """
    Return the share directory of an installed ROS package.

    Uses ``ament_index_python`` and falls back to ``<sys.prefix>/share/<pkg>``
    (the ROS wheels install there but do not set ``AMENT_PREFIX_PATH``).

    Parameters
    ----------
    package : str
        Package name.

    Returns
    -------
    str
        The directory.

    Raises
    ------
    BagError
        If the package is found in neither place.

    """
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory(package)
    except Exception:  # not installed, no AMENT_PREFIX_PATH, ...
        pass
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix)):
        candidate = os.path.join(prefix, 'share', package)
        if os.path.isdir(candidate):
            return candidate
    raise BagError(
        f'ROS package {package!r} not found (ament index and {sys.prefix}/share)')


def msg_dependencies(text, package):
    """
    Return the non-primitive field types of a ``.msg`` text, sorted.

    Parameters
    ----------
    text : str
        The ``.msg`` file text.
    package : str
        The package of the file (bare type names belong to it).

    Returns
    -------
    list of str
        ``pkg/Type`` names in sorted order, without duplicates.

    """
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in PRIMITIVE_TYPES:
            continue
        deps.add(name if '/' in name else f'{package}/{name}')
    return sorted(deps)


def _idl_dependencies(text):
    return sorted(set(_IDL_INCLUDE.findall(text)))


class _NotFound(Exception):
    pass


def _load(type_name, extension):
    package, namespace, name = split_type_name(type_name)
    try:
        share = package_share_directory(package)
    except BagError:
        raise _NotFound(type_name) from None
    path = os.path.join(share, namespace, name + extension)
    try:
        with open(path, 'rb') as stream:
            text = stream.read().decode('utf-8')
    except OSError:
        raise _NotFound(type_name) from None
    if extension == '.idl':
        return text, _idl_dependencies(text)
    return text, msg_dependencies(text, package)


def _closure(root, extension, tag, seen=None):
    seen = set() if seen is None else seen

    def append(type_name, depth):
        if depth <= 0:
            raise BagError(f'recursion too deep resolving the definition of {root!r}')
        text, deps = _load(type_name, extension)
        parts = [text]
        for dep in deps:
            if (tag, dep) not in seen:
                seen.add((tag, dep))
                parts.append(f'\n{SEPARATOR}\n{tag}: {dep}\n')
                parts.append(append(dep, depth - 1))
        return ''.join(parts)

    return append(root, 50)


def _service_definition(package, name):
    # rosbag2 (service recording): 'SRV: pkg/srv/Name' + .srv text + the closure of its fields
    service = f'{package}/srv/{name[:-len("_Event")] if name.endswith("_Event") else name}'
    text, deps = _load(service, '.srv')
    seen = {('SRV', service)}
    parts = [f'{SEPARATOR}\nSRV: {service}\n', text]
    for dep in deps:
        if ('MSG', dep) not in seen:
            seen.add(('MSG', dep))
            parts.append(f'\n{SEPARATOR}\nMSG: {dep}\n')
            parts.append(_closure(dep, '.msg', 'MSG', seen))
    return ''.join(parts)


@functools.lru_cache(maxsize=None)
def message_definition_with_encoding(type_name):
    """
    Return the rosbag2 schema text of a type and its encoding.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``.

    Returns
    -------
    tuple of str
        ``(text, encoding)`` with encoding ``'ros2msg'`` or ``'ros2idl'``.

    Raises
    ------
    BagError
        If the definition files of the type or of its closure are not
        installed.

    """
    package, namespace, name = split_type_name(type_name)
    if namespace == 'srv':
        try:
            return _service_definition(package, name), 'ros2msg'
        except _NotFound as exc:
            raise BagError(
                f'no installed definition for {exc} (needed by {type_name!r}); looked under '
                f'the ament index and {sys.prefix}/share') from None
    try:
        return _closure(type_name, '.msg', 'MSG'), 'ros2msg'
    except _NotFound:
        pass
    try:
        text = _closure(type_name, '.idl', 'IDL')
    except _NotFound as exc:
        raise BagError(
            f'no installed .msg/.idl definition for {exc} (needed by {type_name!r}); '
            f'looked under the ament index and {sys.prefix}/share') from None
    return f'{SEPARATOR}\nIDL: {type_name}\n{text}', 'ros2idl'


def message_definition(type_name):
    """
    Return the rosbag2 schema text of a type with its dependency closure.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``.

    Returns
    -------
    str
        The text rosbag2 stores as Schema data (encoding ``ros2msg``, or
        ``ros2idl`` when a ``.msg`` file of the closure is missing).

    Raises
    ------
    BagError
        If the type's definition is not installed.

    """
    return message_definition_with_encoding(type_name)[0]
