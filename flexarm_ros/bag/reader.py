"""
Read rosbag2-compatible MCAP: bare ``.mcap`` files and rosbag2 directories.

Accepted: files by :class:`~flexarm_ros.bag.BagWriter`, by ``ros2 bag record
-s mcap`` (uncompressed chunks with CRC 0, QoS in the Jazzy string or the
Humble/Iron integer form, schemas ``ros2msg``/``ros2idl``/empty, ``SRV:``
schemas on ``/_service_event`` topics) and by ``rosbags``. A directory is read
through its ``metadata.yaml`` (``relative_file_paths``) or, without one, its
sorted ``*.mcap`` files; messages of all files are merged in log-time order.

A file without a valid summary and footer (cut off by SIGKILL, or damaged)
raises :class:`BagError` suggesting ``mcap recover IN -o OUT``; with
``allow_truncated=True`` it is read sequentially up to the cut instead and a
warning is kept in :attr:`BagReader.warnings`.
"""

import bisect
import heapq
import io
import operator
import os
import re
import struct
import zlib

from mcap.reader import SeekingReader
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from rclpy.serialization import deserialize_message
import yaml

from flexarm_ros.bag.definitions import BagError, BagMessage, message_class, TopicInfo
from flexarm_ros.bag.qos import qos_from_yaml
from flexarm_ros.core.yamlsafe import excerpt, safe_load

__all__ = ['BagReader', 'MCAP_MAGIC', 'open_bag']

MCAP_MAGIC = b'\x89MCAP0\r\n'
"""The 8 bytes every MCAP file starts and ends with."""

#: Longest ``metadata.yaml`` of a rosbag2 directory read [characters].
METADATA_MAX_BYTES = 16 << 20

_FOOTER_AND_MAGIC = 1 + 8 + 20 + 8
_U64 = 1 << 64
_CHUNK_OPCODE = 0x06
_MESSAGE_OPCODE = 0x05
_RECORD_HEAD = struct.Struct('<BQ')
_CHUNK_HEAD = struct.Struct('<QQQII')
_MESSAGE_HEAD = struct.Struct('<HIQQ')
_U64_STRUCT = struct.Struct('<Q')
_first = operator.itemgetter(0)


def _decompress(payload, compression, size):
    if compression == '':
        return payload
    if compression == 'zstd':
        import zstandard
        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if compression == 'lz4':
        import lz4.frame
        return lz4.frame.decompress(payload)
    raise ValueError(f'unsupported chunk compression {compression!r}')


def _recover_hint(path):
    root, ext = os.path.splitext(path)
    fixed = f'{root}-recovered{ext or ".mcap"}'
    return (f"read what was flushed with the tools' --allow-truncated option "
            f'(open_bag(..., allow_truncated=True)), or repair it with the `mcap` CLI '
            f'(https://github.com/foxglove/mcap, not installed with flexarm_ros): '
            f'`mcap recover {path} -o {fixed}`')


#: Fields of ``rosbag2_bagfile_information`` that are read, and their types.
_META_FIELDS = (
    ('storage_identifier', str),
    ('compression_mode', str),
    ('compression_format', str),
    ('relative_file_paths', list),
    ('topics_with_message_count', list),
)
#: Fields of a ``topic_metadata`` entry that are read, and their types.
_TOPIC_META_FIELDS = (
    ('name', str),
    ('type', str),
    ('serialization_format', str),
    ('type_description_hash', str),
    ('offered_qos_profiles', (str, list)),
)


def _type_name(types):
    types = types if isinstance(types, tuple) else (types,)
    names = {str: 'a string', list: 'a list', dict: 'a mapping'}
    return ' or '.join(names.get(t, t.__name__) for t in types)


def _check_metadata(info, meta_path):
    """Raise :class:`BagError` unless the fields read from ``metadata.yaml`` have their types."""
    where = f'{meta_path}: rosbag2_bagfile_information'
    for name, kind in _META_FIELDS:
        value = info.get(name)
        if value is not None and not isinstance(value, kind):
            raise BagError(f'{where}.{name}: expected {_type_name(kind)}, got '
                           f'{excerpt(value)}')
    for i, rel in enumerate(info.get('relative_file_paths') or []):
        if not isinstance(rel, str) or not rel:
            raise BagError(f'{where}.relative_file_paths[{i}]: expected a file name, got '
                           f'{excerpt(rel)}')
    for i, item in enumerate(info.get('topics_with_message_count') or []):
        key = f'{where}.topics_with_message_count[{i}]'
        if not isinstance(item, dict):
            raise BagError(f'{key}: expected a mapping, got {excerpt(item)}')
        count = item.get('message_count')
        if count is not None and (isinstance(count, bool) or not isinstance(count, int)):
            raise BagError(f'{key}.message_count: expected an integer, got {excerpt(count)}')
        meta = item.get('topic_metadata')
        if meta is None:
            continue
        if not isinstance(meta, dict):
            raise BagError(f'{key}.topic_metadata: expected a mapping, got {excerpt(meta)}')
        for name, kind in _TOPIC_META_FIELDS:
            value = meta.get(name)
            if value is not None and not isinstance(value, kind):
                raise BagError(f'{key}.topic_metadata.{name}: expected {_type_name(kind)}, '
                               f'got {excerpt(value)}')


def _natural_key(name):
    return [int(part) if part.isdigit() else part for part in re.split(r'(\d+)', name)]


def _normalize_topics(topics):
    if topics is None:
        return None
    if isinstance(topics, str):
        return frozenset((topics,))
    return frozenset(topics)


class _McapFile:
    """One MCAP file: its topics, statistics and a way to iterate its messages."""

    def __init__(self, path, allow_truncated, warnings):
        self.path = path
        self.warnings = warnings
        self.channels = {}
        self.schemas = {}
        self.counts = {}
        self.start_ns = None
        self.end_ns = None
        self.message_count = 0
        self.header = None
        self.indexed = False
        self.sorted = True
        self.truncated = False
        self._metadata = None
        self._open(allow_truncated)

    # -- opening ---------------------------------------------------------------------------

    def _open(self, allow_truncated):
        path = self.path
        try:
            size = os.path.getsize(path)
            with open(path, 'rb') as stream:
                head = stream.read(len(MCAP_MAGIC))
        except OSError as exc:
            raise BagError(f'cannot read bag file {path}: {exc.strerror or exc}') from None
        if size == 0:
            raise BagError(f'{path} is an empty file, not an MCAP bag')
        if head != MCAP_MAGIC:
            if MCAP_MAGIC.startswith(head):
                raise BagError(
                    f'{path} is truncated inside the MCAP magic ({size} bytes) and holds no '
                    f'data')
            raise BagError(f'{path} is not an MCAP file (it does not start with the MCAP magic)')
        problem = self._read_summary(size)
        if problem is None:
            return
        if not allow_truncated:
            raise BagError(
                f'{path} is truncated or corrupt ({problem}), e.g. the recorder was killed; '
                + _recover_hint(path))
        self.truncated = True
        self._scan(tolerant=True)
        self.warnings.append(
            f'{path}: {problem}; read the {self.message_count} messages of its complete chunks '
            f'sequentially ({size} bytes; what followed the last complete chunk is lost)')

    def _read_summary(self, size):
        """Read header, footer and summary; return None, or why the file is not complete."""
        with open(self.path, 'rb') as stream:
            try:
                reader = SeekingReader(stream)
                self.header = reader.get_header()
            except Exception:  # any parse failure means the header is cut
                raise BagError(
                    f'{self.path} is truncated or corrupt inside the MCAP header ({size} bytes) '
                    f'and holds no data') from None
            if size < len(MCAP_MAGIC) + _FOOTER_AND_MAGIC:
                return 'no footer/summary at the end of the file'
            stream.seek(-len(MCAP_MAGIC), io.SEEK_END)
            if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                return 'no footer/summary at the end of the file'
            try:
                summary = reader.get_summary()
            except Exception as exc:
                return f'unreadable summary: {exc or type(exc).__name__}'
        if summary is None or not summary.chunk_indexes or summary.statistics is None:
            # complete, but without the indexes/statistics this reader needs: scan it
            self._scan(tolerant=False)
            return None
        self.indexed = True
        self.chunk_indexes = list(summary.chunk_indexes)
        self.schemas = dict(summary.schemas)
        self.channels = dict(summary.channels)
        stats = summary.statistics
        self.counts = {cid: int(n) for cid, n in stats.channel_message_counts.items()}
        self.message_count = int(stats.message_count)
        if self.message_count:
            self.start_ns = int(stats.message_start_time)
            self.end_ns = int(stats.message_end_time)
        return None

    def _records(self, stream):
        reader = StreamReader(stream, skip_magic=False, emit_chunks=False)
        return reader.records

    def _scan(self, tolerant):
        """Walk the file sequentially: schemas, channels, metadata and message statistics."""
        last = None
        count = 0
        counts = {}
        metadata = []
        start = end = None
        with open(self.path, 'rb') as stream:
            try:
                for record in self._records(stream):
                    if isinstance(record, Message):
                        if record.channel_id not in self.channels:
                            raise BagError(
                                f'{self.path}: message on unknown channel {record.channel_id}')
                        t = record.log_time
                        count += 1
                        counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                        if start is None:
                            start = end = t
                        else:
                            start = min(start, t)
                            end = max(end, t)
                        if last is not None and t < last:
                            self.sorted = False
                        last = t
                    elif isinstance(record, Channel):
                        self.channels[record.id] = record
                    elif isinstance(record, Schema):
                        self.schemas[record.id] = record
                    elif isinstance(record, Metadata):
                        metadata.append(record)
                    elif isinstance(record, Header):
                        self.header = record
                    elif isinstance(record, Footer):
                        break
            except BagError:
                raise
            except Exception as exc:  # the cut can break any record
                if not tolerant:
                    raise BagError(
                        f'{self.path} is corrupt ({exc or type(exc).__name__}); '
                        + _recover_hint(self.path)) from None
        self.message_count = count
        self.counts = counts
        self.start_ns, self.end_ns = start, end
        self._metadata = metadata
        self._scanned_count = count

    # -- contents --------------------------------------------------------------------------

    def topic_of(self, channel_id):
        return self.channels[channel_id].topic

    def type_of(self, channel):
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ''

    def metadata_records(self):
        if self._metadata is None:
            records = []
            with open(self.path, 'rb') as stream:
                try:
                    records = list(SeekingReader(stream).iter_metadata())
                except Exception as exc:
                    raise BagError(
                        f'{self.path}: cannot read metadata records ({exc}); '
                        + _recover_hint(self.path)) from None
            self._metadata = records
        return self._metadata

    def messages(self, topics, start_ns, end_ns, types):
        """Yield BagMessage of this file in log-time order."""
        if self.indexed:
            yield from self._indexed_messages(topics, start_ns, end_ns, types)
        elif self.sorted:
            yield from self._sequential_messages(topics, start_ns, end_ns, types)
        else:
            items = list(self._sequential_messages(topics, start_ns, end_ns, types))
            items.sort(key=lambda m: m.log_time_ns)
            yield from items

    def _indexed_messages(self, topics, start_ns, end_ns, types):
        """
        Yield the messages of an indexed file in log-time order, chunk by chunk.

        Chunks are visited by start time; messages of chunks whose time ranges
        overlap are merged (ties keep file order). Decoding the chunk records
        directly avoids one Python object per message of other topics.
        """
        if topics is None:
            wanted = None
        else:
            wanted = {cid for cid, ch in self.channels.items() if ch.topic in topics}
            if not wanted:
                return
        chunks = sorted(self.chunk_indexes,
                        key=lambda c: (c.message_start_time, c.chunk_start_offset))
        lo = 0 if start_ns is None else start_ns
        hi = _U64 if end_ns is None else end_ns
        pending = []
        with open(self.path, 'rb') as stream:
            for chunk in chunks:
                if chunk.message_end_time < lo or chunk.message_start_time > hi:
                    continue
                if wanted is not None and chunk.message_index_offsets and not any(
                        cid in wanted for cid in chunk.message_index_offsets):
                    continue
                if pending:
                    cut = bisect.bisect_left(pending, chunk.message_start_time, key=_first)
                    for item in pending[:cut]:
                        yield BagMessage(self.channels[item[1]].topic, types[item[1]],
                                         item[0], item[2], item[3])
                    del pending[:cut]
                records = self._chunk_messages(stream, chunk, wanted, lo, hi)
                records.sort(key=_first)
                if pending:
                    pending.extend(records)
                    pending.sort(key=_first)
                else:
                    pending = records
        for item in pending:
            yield BagMessage(self.channels[item[1]].topic, types[item[1]],
                             item[0], item[2], item[3])

    def _chunk_messages(self, stream, index, wanted, lo, hi):
        """Return [(log_time, channel_id, publish_time, data)] of one chunk."""
        try:
            stream.seek(index.chunk_start_offset)
            raw = stream.read(index.chunk_length)
            opcode, _length = _RECORD_HEAD.unpack_from(raw, 0)
            if opcode != _CHUNK_OPCODE:
                raise ValueError(f'expected a chunk record at offset {index.chunk_start_offset}')
            _, _, size, crc, name_len = _CHUNK_HEAD.unpack_from(raw, 9)
            pos = 9 + _CHUNK_HEAD.size
            compression = raw[pos:pos + name_len].decode('utf-8')
            pos += name_len
            (data_len,) = _U64_STRUCT.unpack_from(raw, pos)
            pos += 8
            payload = raw[pos:pos + data_len]
            if len(payload) != data_len:
                raise ValueError('chunk data cut short')
            data = _decompress(payload, compression, size)
            if len(data) != size:
                raise ValueError(f'chunk decompressed to {len(data)} bytes, expected {size}')
            if crc and zlib.crc32(data) != crc:
                raise ValueError(f'chunk CRC mismatch at offset {index.chunk_start_offset}')
        except BagError:
            raise
        except Exception as exc:  # struct, zstd and lz4 errors of a damaged chunk
            raise BagError(
                f'{self.path} is corrupt ({exc or type(exc).__name__}); '
                + _recover_hint(self.path)) from None
        out = []
        append = out.append
        view = memoryview(data)
        pos = 0
        end = len(data)
        unpack_head = _RECORD_HEAD.unpack_from
        unpack_msg = _MESSAGE_HEAD.unpack_from
        while pos < end:
            opcode, length = unpack_head(data, pos)
            body = pos + 9
            pos = body + length
            if opcode != _MESSAGE_OPCODE:
                continue
            channel_id, _seq, log_time, publish_time = unpack_msg(data, body)
            if (wanted is not None and channel_id not in wanted) or not lo <= log_time <= hi:
                continue
            append((log_time, channel_id, publish_time, bytes(view[body + 22:pos])))
        if pos != end:
            raise BagError(f'{self.path} is corrupt (chunk records overrun); '
                           + _recover_hint(self.path))
        return out

    def _sequential_messages(self, topics, start_ns, end_ns, types):
        emitted = 0
        channels = self.channels
        with open(self.path, 'rb') as stream:
            try:
                for record in self._records(stream):
                    if not isinstance(record, Message):
                        if isinstance(record, Footer):
                            return
                        continue
                    emitted += 1
                    if emitted > self._scanned_count:
                        return  # the file grew after opening: stay at what was scanned
                    channel = channels[record.channel_id]
                    t = record.log_time
                    if topics is not None and channel.topic not in topics:
                        continue
                    if start_ns is not None and t < start_ns:
                        continue
                    if end_ns is not None and t > end_ns:
                        continue
                    yield BagMessage(channel.topic, types[channel.id], t,
                                     record.publish_time, record.data)
            except Exception as exc:  # the cut found while scanning
                if not self.truncated:
                    raise BagError(
                        f'{self.path} is corrupt ({exc or type(exc).__name__}); '
                        + _recover_hint(self.path)) from None


def _resolve_files(path):
    """Return (mcap files, rosbag2 metadata or None) of a file or directory path."""
    if not os.path.exists(path):
        raise BagError(f'bag {path} does not exist')
    if os.path.isfile(path):
        return [path], None
    if not os.path.isdir(path):
        raise BagError(f'bag {path} is neither a file nor a directory')
    try:
        entries = sorted(os.listdir(path), key=_natural_key)
    except OSError as exc:
        raise BagError(f'cannot list bag directory {path}: {exc.strerror or exc}') from None
    if not entries:
        raise BagError(f'bag directory {path} is empty (no metadata.yaml, no .mcap files)')
    meta_path = os.path.join(path, 'metadata.yaml')
    info = None
    if os.path.isfile(meta_path):
        try:
            with open(meta_path, 'r', encoding='utf-8') as stream:
                document = safe_load(stream, source=meta_path, max_bytes=METADATA_MAX_BYTES)
        except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:
            raise BagError(f'cannot read {meta_path}: {exc}') from None
        info = document.get('rosbag2_bagfile_information') if isinstance(
            document, dict) else None
        if not isinstance(info, dict):
            raise BagError(f'{meta_path} has no rosbag2_bagfile_information mapping')
        _check_metadata(info, meta_path)
        storage = info.get('storage_identifier', 'mcap')
        if storage not in ('mcap', '', None):
            raise BagError(
                f'bag {path} uses storage {storage!r}; only MCAP is supported (convert it with '
                f'`ros2 bag convert` or rosbags-convert)')
        if info.get('compression_mode') == 'file':
            raise BagError(
                f'bag {path} is file-compressed ({info.get("compression_format")}); decompress '
                f'its files first (e.g. `zstd -d`) and remove compression_mode from metadata.yaml')
        files = []
        for rel in info.get('relative_file_paths') or []:
            candidate = os.path.join(path, rel)
            if not os.path.isfile(candidate):
                # rosbag2 < v4 stored paths including the bag directory name
                candidate = os.path.join(path, os.path.basename(rel))
            if not os.path.isfile(candidate):
                raise BagError(f'bag {path}: file {rel!r} listed in metadata.yaml is missing')
            files.append(candidate)
        if files:
            return files, info
    files = [os.path.join(path, name) for name in entries
             if name.endswith('.mcap') and os.path.isfile(os.path.join(path, name))]
    if not files:
        raise BagError(f'bag directory {path} contains no .mcap files')
    return files, info


class BagReader:
    """
    Read a bare ``.mcap`` file or a rosbag2 directory of MCAP files.

    Use :func:`open_bag` to create one.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.mcap`` file or a rosbag2 directory.
    allow_truncated : bool
        Read files without summary/footer sequentially up to the cut instead of
        raising (a warning is kept in :attr:`warnings`).

    Attributes
    ----------
    path : str
        The path given.
    files : list of str
        The MCAP files, in reading order.
    topics : dict
        Topic name -> :class:`TopicInfo`.
    start_ns, end_ns : int or None
        First and last log time (None if there are no messages).
    message_count : int
        Number of messages.
    warnings : list of str
        Problems that did not stop reading.

    """

    def __init__(self, path, allow_truncated=False):
        try:
            self.path = os.fspath(path)
        except TypeError:
            raise BagError(f'invalid bag path {path!r}') from None
        self.warnings = []
        files, info = _resolve_files(self.path)
        self.files = files
        self._info = info
        self._mcaps = [_McapFile(f, allow_truncated, self.warnings) for f in files]
        self._types = []
        self._build_topics()
        self._unknown = None
        self.closed = False

    def _build_topics(self):
        meta_topics = {}
        for item in (self._info or {}).get('topics_with_message_count') or []:
            topic_meta = item.get('topic_metadata') if isinstance(item, dict) else None
            if isinstance(topic_meta, dict) and topic_meta.get('name'):
                meta_topics[topic_meta['name']] = topic_meta
        topics = {}
        self.message_count = 0
        self.start_ns = self.end_ns = None
        for mcap_file in self._mcaps:
            types = {}
            for channel_id, channel in mcap_file.channels.items():
                topic = channel.topic
                type_name = mcap_file.type_of(channel) or meta_topics.get(topic, {}).get(
                    'type', '')
                types[channel_id] = type_name
                count = mcap_file.counts.get(channel_id, 0)
                known = topics.get(topic)
                if known is None:
                    qos = self._channel_qos(mcap_file, channel, meta_topics.get(topic))
                    type_hash = channel.metadata.get('topic_type_hash', '') or meta_topics.get(
                        topic, {}).get('type_description_hash', '') or ''
                    topics[topic] = TopicInfo(
                        topic, type_name, qos, count, channel.message_encoding or 'cdr',
                        type_hash)
                else:
                    if type_name and known.type and type_name != known.type:
                        self.warnings.append(
                            f'{mcap_file.path}: topic {topic} has type {type_name}, '
                            f'elsewhere {known.type}')
                    topics[topic] = known._replace(
                        message_count=known.message_count + count,
                        type=known.type or type_name)
            self._types.append(types)
            self.message_count += mcap_file.message_count
            if mcap_file.start_ns is not None:
                self.start_ns = mcap_file.start_ns if self.start_ns is None else min(
                    self.start_ns, mcap_file.start_ns)
                self.end_ns = mcap_file.end_ns if self.end_ns is None else max(
                    self.end_ns, mcap_file.end_ns)
        self.topics = topics

    def _channel_qos(self, mcap_file, channel, topic_meta):
        text = channel.metadata.get('offered_qos_profiles')
        source = f'{mcap_file.path}: topic {channel.topic}'
        if text is None and topic_meta is not None:
            text = topic_meta.get('offered_qos_profiles', '')
            source = f'metadata.yaml: topic {channel.topic}'
        try:
            return qos_from_yaml(text or '')
        except BagError as exc:
            self.warnings.append(f'{source}: unreadable QoS ignored ({exc})')
            return []

    # -- context manager -------------------------------------------------------------------

    def __enter__(self):
        """
        Return the reader itself.

        Returns
        -------
        BagReader
            This reader.

        """
        return self

    def __exit__(self, exc_type, exc, traceback):
        """
        Close the reader.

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

    def close(self):
        """Close the reader (files are opened per query, so this only marks it closed)."""
        self.closed = True

    # -- queries ---------------------------------------------------------------------------

    def metadata(self, name):
        """
        Return the MCAP metadata records of a name, merged over records and files.

        Parameters
        ----------
        name : str
            Record name, e.g. ``'flexarm'`` or ``'rosbag2'``.

        Returns
        -------
        dict of str to str
            Later records override earlier keys; ``{}`` if there is none.

        """
        merged = {}
        for mcap_file in self._mcaps:
            for record in mcap_file.metadata_records():
                if record.name == name:
                    merged.update(record.metadata)
        return merged

    def messages(self, topics=None, start_ns=None, end_ns=None):
        """
        Iterate over messages in log-time order across all files.

        Parameters
        ----------
        topics : str or iterable of str or None
            Only these topics (default: all).
        start_ns : int or None
            Only messages with ``log_time_ns >= start_ns``.
        end_ns : int or None
            Only messages with ``log_time_ns <= end_ns`` (inclusive).

        Yields
        ------
        BagMessage
            ``(topic, type, log_time_ns, publish_time_ns, data)``.

        Raises
        ------
        BagError
            If the reader is closed or a file turns out to be corrupt.

        """
        if self.closed:
            raise BagError(f'bag {self.path} is closed')
        wanted = _normalize_topics(topics)
        streams = [
            mcap_file.messages(wanted, start_ns, end_ns, types)
            for mcap_file, types in zip(self._mcaps, self._types)]
        if len(streams) == 1:
            return streams[0]
        return heapq.merge(*streams, key=lambda m: m.log_time_ns)

    def decode(self, message):
        """
        Deserialize a message with its installed class.

        Parameters
        ----------
        message : BagMessage
            A message from :meth:`messages`.

        Returns
        -------
        object
            The rclpy message.

        Raises
        ------
        BagError
            If the type is not installed or the bytes do not deserialize.

        """
        cls = message_class(message.type)
        try:
            return deserialize_message(message.data, cls)
        except Exception as exc:  # rclpy raises various errors
            raise BagError(
                f'cannot deserialize a message of {message.topic} as {message.type}: '
                f'{exc}') from None

    def unknown_types(self):
        """
        Return the topics whose types are not installed.

        Returns
        -------
        dict of str to str
            Topic -> type name (callers skip those topics with a warning).

        """
        if self._unknown is None:
            unknown = {}
            for topic, info in self.topics.items():
                try:
                    message_class(info.type)
                except BagError:
                    unknown[topic] = info.type
            self._unknown = unknown
        return dict(self._unknown)

    def __repr__(self):
        """
        Return a short description.

        Returns
        -------
        str
            Path, number of files, topics and messages.

        """
        return (f'BagReader({self.path!r}, {len(self.files)} file(s), {len(self.topics)} '
                f'topics, {self.message_count} messages)')


def open_bag(path, allow_truncated=False):
    """
    Open a bag for reading.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` and its
        ``relative_file_paths``, else the sorted ``*.mcap`` files).
    allow_truncated : bool
        Read files cut off without summary/footer sequentially up to the cut
        (a warning is kept in ``reader.warnings``) instead of raising.

    Returns
    -------
    BagReader
        The open reader.

    Raises
    ------
    BagError
        If the path is missing, is not MCAP, is empty, or is truncated or
        corrupt (with the ``mcap recover`` suggestion).

    """
    return BagReader(path, allow_truncated=allow_truncated)
