"""
A rosbag2-compatible MCAP writer (``ros2`` profile) on the ``mcap`` core writer.

The file follows what rosbag2_storage_mcap (Jazzy) writes: one Schema per type
(``ros2msg`` text with the dependency closure), one Channel per topic
(``cdr``, ``offered_qos_profiles`` and ``topic_type_hash`` metadata), messages
with the rclpy CDR bytes unchanged, and on close a complete ``rosbag2``
Metadata record (BagMetadata version 9) plus the summary and footer. Chunks are
bounded by ``chunk_size`` and written straight to the file descriptor, so after
a SIGKILL every flushed chunk can still be read (``open_bag(path,
allow_truncated=True)`` or ``mcap recover IN -o OUT``).
"""

import atexit
import operator
import os
import shutil
import threading
import weakref

from mcap.writer import CompressionType, IndexType, Writer
import yaml

from flexarm_ros.bag.cdr import serialize
from flexarm_ros.bag.definitions import (
    BagError, message_definition_with_encoding, split_type_name, TopicInfo, type_name_of)
from flexarm_ros.bag.qos import qos_from_yaml, qos_to_dicts, qos_to_yaml
# the chunk compressions (zstd the default) and the chunk size (1 MiB), declared once
# with the recorder's settings
from flexarm_ros.schema.settings import COMPRESSIONS, DEFAULT_CHUNK_SIZE

__all__ = ['BagWriter', 'COMPRESSIONS', 'DEFAULT_CHUNK_SIZE', 'MIN_FREE_CHUNKS']

MIN_FREE_CHUNKS = 4
"""BagWriter refuses to start with less free disk space than this many chunks."""

_U64 = 1 << 64
_CHUNK_OPCODE = 0x06
_OPEN_WRITERS = weakref.WeakSet()


def _close_open_writers():
    for writer in list(_OPEN_WRITERS):
        try:
            writer.close()
        except BagError:
            pass


atexit.register(_close_open_writers)


class _FileSink:
    """Unbuffered file stream for mcap: every record group reaches the OS at once."""

    def __init__(self, raw):
        self._raw = raw
        self.size = 0
        self.chunks = 0

    def write(self, data):
        view = memoryview(data).cast('B')
        total = view.nbytes
        if total and view[0] == _CHUNK_OPCODE:
            self.chunks += 1
        while view.nbytes:
            written = self._raw.write(view)
            view = view[written:]
        self.size += total
        return total

    def tell(self):
        return self.size

    def flush(self):
        pass

    def fileno(self):
        return self._raw.fileno()

    def close(self):
        self._raw.close()


def _check_path(path, overwrite, chunk_size):
    if os.path.isdir(path):
        raise BagError(f'cannot write bag {path}: it is a directory, expected a .mcap file path')
    parent = os.path.dirname(path) or '.'
    if not os.path.exists(parent):
        raise BagError(f'cannot write bag {path}: directory {parent} does not exist')
    if not os.path.isdir(parent):
        raise BagError(f'cannot write bag {path}: {parent} is not a directory')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BagError(f'cannot write bag {path}: directory {parent} is not writable')
    if os.path.lexists(path) and not overwrite:
        raise BagError(f'cannot write bag {path}: the file exists (pass overwrite=True)')
    if os.path.exists(path) and not os.path.isfile(path):
        raise BagError(f'cannot write bag {path}: it exists and is not a regular file')
    try:
        free = shutil.disk_usage(parent).free
    except OSError as exc:
        raise BagError(f'cannot write bag {path}: {exc}') from None
    needed = MIN_FREE_CHUNKS * chunk_size
    if free < needed:
        raise BagError(
            f'cannot write bag {path}: only {free} bytes free on the disk of {parent}, '
            f'need at least {needed} ({MIN_FREE_CHUNKS} chunks of {chunk_size} bytes)')


class BagWriter:
    """
    Write a rosbag2-compatible ``.mcap`` file.

    The file is created at construction; problems with the path, the
    compression or the free disk space raise :class:`BagError` before anything
    is written. All methods may be called from any thread (one lock guards the
    mcap writer); do not call :meth:`close` from a signal handler that can
    interrupt :meth:`write` on the same thread (set a flag instead).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.mcap`` file to create; its directory must exist.
    compression : str
        ``'zstd'`` (default), ``'lz4'`` or ``'none'``.
    chunk_size : int
        Uncompressed chunk size in bytes; a chunk is written to the file as
        soon as it is larger (default 1 MiB).
    overwrite : bool
        Replace an existing file instead of raising.
    library : str
        The MCAP header's library field.

    Attributes
    ----------
    path : str
        Absolute path of the file.
    message_count : int
        Messages written so far.
    closed : bool
        Whether :meth:`close` has run.

    """

    def __init__(self, path, compression='zstd', chunk_size=DEFAULT_CHUNK_SIZE,
                 overwrite=False, library='flexarm_ros'):
        try:
            path = os.path.abspath(os.fspath(path))
        except TypeError:
            raise BagError(f'invalid bag path {path!r}') from None
        if compression not in COMPRESSIONS:
            raise BagError(
                f'unknown compression {compression!r}: choose one of {", ".join(COMPRESSIONS)}')
        if (isinstance(chunk_size, bool) or not isinstance(chunk_size, int)
                or chunk_size <= 0):
            raise BagError(f'chunk_size must be a positive integer, got {chunk_size!r}')
        mcap_compression = {
            'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
            'none': CompressionType.NONE}[compression]
        _check_path(path, overwrite, chunk_size)
        try:
            raw = open(path, 'wb' if overwrite else 'xb', buffering=0)
        except OSError as exc:
            raise BagError(f'cannot write bag {path}: {exc.strerror or exc}') from None
        self._sink = _FileSink(raw)
        try:
            self._writer = Writer(
                self._sink, chunk_size=chunk_size, compression=mcap_compression,
                index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                use_chunking=True, use_statistics=True, use_summary_offsets=True,
                enable_crcs=True)
            self._writer.start(profile='ros2', library=str(library))
        except Exception as exc:
            raw.close()
            os.unlink(path)
            raise BagError(f'cannot write bag {path}: {exc}') from None
        self.path = path
        self.compression = compression
        self.chunk_size = chunk_size
        self.message_count = 0
        self.closed = False
        self._lock = threading.Lock()
        self._schema_ids = {}
        self._channel_ids = {}
        self._channel_topics = {}
        self._types = {}
        self._classes = {}
        self._qos = {}
        self._hashes = {}
        self._counts = {}
        self._start_ns = None
        self._end_ns = None
        _OPEN_WRITERS.add(self)

    # -- context manager -------------------------------------------------------------------

    def __enter__(self):
        """
        Return the writer itself.

        Returns
        -------
        BagWriter
            This writer.

        """
        return self

    def __exit__(self, exc_type, exc, traceback):
        """
        Close the writer (also when the block raised).

        Parameters
        ----------
        exc_type : type or None
            Exception type of the block.
        exc : BaseException or None
            Exception of the block.
        traceback : traceback or None
            Its traceback.

        """
        self.close()

    # -- topics ----------------------------------------------------------------------------

    @property
    def topics(self):
        """
        Return the topics written so far.

        Returns
        -------
        dict
            Topic name -> :class:`TopicInfo` with the current message count.

        """
        with self._lock:
            return {
                topic: TopicInfo(topic, self._types[topic], list(self._qos[topic]),
                                 self._counts[channel_id], 'cdr', self._hashes[topic])
                for topic, channel_id in self._channel_ids.items()}

    @property
    def chunk_count(self):
        """
        Return how many chunks have been written to the file.

        Returns
        -------
        int
            Chunks that reached the operating system (they survive a SIGKILL).

        """
        return self._sink.chunks

    @property
    def bytes_written(self):
        """
        Return how many bytes have been written to the file.

        Returns
        -------
        int
            File size so far.

        """
        return self._sink.size

    def add_topic(self, topic, type_name, qos_profiles=(), type_hash=''):
        """
        Register a topic (an MCAP Channel, and a Schema for a new type).

        Parameters
        ----------
        topic : str
            Topic name, e.g. ``'/flexarm/joint_states'``.
        type_name : str
            ``pkg/msg/Type`` (``pkg/Type`` is normalized).
        qos_profiles : iterable of rclpy.qos.QoSProfile or str
            The offered QoS profiles, or their YAML text.
        type_hash : str
            ``RIHS01_...`` type hash, or ``''``.

        Returns
        -------
        int
            The channel id. Calling again with the same topic and type returns
            the same id.

        Raises
        ------
        BagError
            If the topic is known with another type, the type's definition is
            not installed, or the writer is closed.

        """
        if not isinstance(topic, str) or not topic:
            raise BagError(f'invalid topic name {topic!r}')
        package, namespace, name = split_type_name(type_name)
        type_name = f'{package}/{namespace}/{name}'
        if isinstance(qos_profiles, (str, bytes)):
            profiles = qos_from_yaml(qos_profiles)
        else:
            profiles = list(qos_profiles or ())
        if not isinstance(type_hash, str):
            raise BagError(f'type_hash must be a string, got {type_hash!r}')
        with self._lock:
            self._check_open()
            known = self._types.get(topic)
            if known is not None:
                if known != type_name:
                    raise BagError(
                        f'topic {topic!r} is already in {self.path} with type {known}, '
                        f'cannot add it with type {type_name}')
                return self._channel_ids[topic]
            schema_id = self._schema_ids.get(type_name)
            if schema_id is None:
                text, encoding = message_definition_with_encoding(type_name)
                schema_id = self._writer.register_schema(
                    name=type_name, encoding=encoding, data=text.encode('utf-8'))
                self._schema_ids[type_name] = schema_id
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=schema_id,
                metadata={'offered_qos_profiles': qos_to_yaml(profiles),
                          'topic_type_hash': type_hash})
            self._channel_ids[topic] = channel_id
            self._channel_topics[channel_id] = topic
            self._types[topic] = type_name
            self._qos[topic] = profiles
            self._hashes[topic] = type_hash
            self._counts[channel_id] = 0
            return channel_id

    # -- messages --------------------------------------------------------------------------

    def write(self, topic, data, log_time_ns, publish_time_ns=None):
        """
        Write one serialized message.

        Parameters
        ----------
        topic : str
            A topic added with :meth:`add_topic`.
        data : bytes
            The CDR bytes (``rclpy.serialization.serialize_message``).
        log_time_ns : int
            Receive time in nanoseconds (the recorder's clock).
        publish_time_ns : int or None
            Source time in nanoseconds; ``None`` uses ``log_time_ns``.

        Raises
        ------
        BagError
            If the topic is unknown, a time is not a non-negative integer, the
            writer is closed or the file cannot be written.

        """
        channel_id = self._channel_ids.get(topic)
        if channel_id is None:
            raise BagError(f'topic {topic!r} was not added to {self.path} (call add_topic)')
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        if (type(log_time_ns) is not int or type(publish_time_ns) is not int
                or not 0 <= log_time_ns < _U64 or not 0 <= publish_time_ns < _U64
                or type(data) is not bytes):
            log_time_ns, publish_time_ns = self._check_message(
                data, log_time_ns, publish_time_ns)
        with self._lock:
            if self.closed:
                raise BagError(f'bag {self.path} is closed')
            try:
                self._writer.add_message(channel_id, log_time_ns, data, publish_time_ns, 0)
            except OSError as exc:
                raise BagError(f'cannot write to bag {self.path}: {exc}') from None
            self._counts[channel_id] += 1
            self.message_count += 1
            if self._start_ns is None:
                self._start_ns = self._end_ns = log_time_ns
            elif log_time_ns > self._end_ns:
                self._end_ns = log_time_ns
            elif log_time_ns < self._start_ns:
                self._start_ns = log_time_ns

    @staticmethod
    def _check_message(data, log_time_ns, publish_time_ns):
        try:
            log_time = operator.index(log_time_ns)
            publish_time = operator.index(publish_time_ns)
        except TypeError:
            raise BagError(
                f'message times must be integers (ns), got {log_time_ns!r}, '
                f'{publish_time_ns!r}') from None
        if not (0 <= log_time < _U64 and 0 <= publish_time < _U64):
            raise BagError(
                f'message times must be in [0, 2**64) ns, got {log_time}, {publish_time}')
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise BagError(f'message data must be bytes, got {type(data).__name__}')
        return log_time, publish_time

    def write_message(self, topic, msg, log_time_ns, publish_time_ns=None, qos_profiles=None,
                      type_hash=''):
        """
        Serialize and write a ROS message, adding its topic on first use.

        Parameters
        ----------
        topic : str
            Topic name.
        msg : object
            An rclpy message.
        log_time_ns : int
            Receive time in nanoseconds.
        publish_time_ns : int or None
            Source time in nanoseconds; ``None`` uses ``log_time_ns``.
        qos_profiles : iterable of rclpy.qos.QoSProfile or str or None
            Offered QoS used when the topic is added (default: none).
        type_hash : str
            Type hash used when the topic is added.

        Raises
        ------
        BagError
            As :meth:`write` and :meth:`add_topic`, or if the message's type
            differs from the topic's.

        """
        cls = type(msg)
        if self._classes.get(topic) is not cls:
            type_name = type_name_of(msg)
            self.add_topic(topic, type_name, qos_profiles or (), type_hash)
            if self._types.get(topic) != type_name:  # pragma: no cover - add_topic raises
                raise BagError(f'topic {topic!r} has type {self._types.get(topic)}')
            self._classes[topic] = cls
        self.write(topic, serialize(msg), log_time_ns, publish_time_ns)

    def add_metadata(self, name, data):
        """
        Write an MCAP Metadata record.

        Parameters
        ----------
        name : str
            Record name, e.g. ``'flexarm'``.
        data : dict of str to str
            Key-value pairs.

        Raises
        ------
        BagError
            If keys or values are not strings, the name is ``'rosbag2'``
            (written by :meth:`close`) or the writer is closed.

        """
        if not isinstance(name, str) or not name:
            raise BagError(f'metadata name must be a non-empty string, got {name!r}')
        if name == 'rosbag2':
            raise BagError("metadata name 'rosbag2' is reserved (written on close)")
        if not isinstance(data, dict) or not all(
                isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise BagError(f'metadata {name!r} must be a dict of str to str')
        with self._lock:
            self._check_open()
            try:
                self._writer.add_metadata(name, dict(data))
            except OSError as exc:
                raise BagError(f'cannot write to bag {self.path}: {exc}') from None

    def flush(self, fsync=False):
        """
        Write the chunk in progress to the file now.

        Parameters
        ----------
        fsync : bool
            Also ``os.fsync`` the file (survives power loss, not only SIGKILL).

        Raises
        ------
        BagError
            If the writer is closed or the file cannot be written.

        """
        with self._lock:
            self._check_open()
            try:
                self._writer.flush()
                if fsync:
                    os.fsync(self._sink.fileno())
            except OSError as exc:
                raise BagError(f'cannot write to bag {self.path}: {exc}') from None

    # -- closing ---------------------------------------------------------------------------

    def rosbag2_metadata(self):
        """
        Return the rosbag2 BagMetadata (version 9) of what was written so far.

        Returns
        -------
        dict
            The mapping stored, as YAML, under ``serialized_metadata`` in the
            ``rosbag2`` Metadata record (keys in rosbag2's order).

        """
        with self._lock:
            return self._rosbag2_metadata()

    def _rosbag2_metadata(self):
        start = self._start_ns or 0
        duration = 0 if self._start_ns is None else self._end_ns - self._start_ns
        name = os.path.basename(self.path)
        topics = [
            {'topic_metadata': {
                'name': topic,
                'type': self._types[topic],
                'serialization_format': 'cdr',
                'offered_qos_profiles': qos_to_dicts(self._qos[topic]),
                'type_description_hash': self._hashes[topic]},
             'message_count': self._counts[channel_id]}
            for topic, channel_id in self._channel_ids.items()]
        return {
            'version': 9,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count,
            'topics_with_message_count': topics,
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [name],
            'files': [{
                'path': name,
                'starting_time': {'nanoseconds_since_epoch': start},
                'duration': {'nanoseconds': duration},
                'message_count': self.message_count}],
            'custom_data': None,
            'ros_distro': 'jazzy',
        }

    def close(self):
        """
        Finish the file: ``rosbag2`` metadata record, summary and footer.

        Idempotent; also called at interpreter exit for writers still open.

        Raises
        ------
        BagError
            If the file could not be completed (it is closed anyway).

        """
        with self._lock:
            if self.closed:
                return
            self.closed = True
            _OPEN_WRITERS.discard(self)
            try:
                text = yaml.safe_dump(
                    self._rosbag2_metadata(), sort_keys=False, default_flow_style=False)
                self._writer.add_metadata('rosbag2', {'serialized_metadata': text.rstrip('\n')})
                self._writer.finish()
            except OSError as exc:
                raise BagError(f'cannot finish bag {self.path}: {exc}') from None
            finally:
                self._sink.close()

    def _check_open(self):
        if self.closed:
            raise BagError(f'bag {self.path} is closed')

    def __repr__(self):
        """
        Return a short description.

        Returns
        -------
        str
            Path, message count and state.

        """
        state = 'closed' if self.closed else 'open'
        return f'BagWriter({self.path!r}, {self.message_count} messages, {state})'
