"""rosbag2 bag directories with MCAP storage: write, read back, validate, recover.

A bag is a directory ``<bag>/`` holding ``<bag>_0.mcap`` and ``metadata.yaml`` (rosbag2
metadata version 9, ``storage_identifier: mcap``), the layout ``ros2 bag``, rosbags and
Foxglove read. The MCAP file uses profile ``ros2``; each topic has a schema of encoding
``ros2msg`` whose data is the full message definition (the type's ``.msg`` text followed by
every dependency, each after a line of 80 ``=`` and ``MSG: pkg/Type``); message encoding
``cdr``; channel metadata ``offered_qos_profiles`` (YAML, as rosbag2 writes it) and
``topic_type_hash`` (``RIHS01_...`` from the type's ``.json`` type description). Chunks are
zstd compressed and carry the CRC-32 of their uncompressed records.

Timestamps are integers in ns. A message has a log time (when the recorder received it) and a
publish time (equal to the log time when the transport does not give one).

Recovery (:func:`recover`): an MCAP file without summary (its writer was killed) is read
record by record; every complete chunk whose CRC matches is kept, reading stops at the first
truncated or damaged record, and a new indexed file plus ``metadata.yaml`` are written. The
topic list of the preliminary ``metadata.yaml`` the recorder writes at start keeps topics that
never had a message.

No rclpy here: CDR decoding for readers goes through ``rosbags``' type store.
"""

from __future__ import annotations

import json
import os
import re
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import yaml
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

SEPARATOR = '=' * 80
MCAP_MAGIC = b'\x89MCAP0\r\n'
STATE_RECORDING = 'recording'
STATE_COMPLETE = 'complete'
STATE_RECOVERED = 'recovered'

# Known types of the project's topics: used when a configured topic never appears on the
# graph, so that metadata.yaml can still list it (with zero messages).
KNOWN_TYPES: dict[str, str] = {
    '/pmsm/speed': 'sensor_msgs/msg/JointState',
    '/pmsm/voltage_command': 'std_msgs/msg/Float64',
    '/pmsm/speed_reference': 'std_msgs/msg/Float64',
    '/pmsm/load_torque': 'std_msgs/msg/Float64',
    '/pmsm/sim_plant/applied_voltage': 'std_msgs/msg/Float64',
    '/pmsm/fstpid_controller/state': 'std_msgs/msg/Float64MultiArray',
    '/pmsm/sim_plant/status': 'diagnostic_msgs/msg/DiagnosticStatus',
    '/pmsm/daq_bridge/status': 'diagnostic_msgs/msg/DiagnosticStatus',
    # every node's health, the drift watch's verdicts among it (1-2 Hz per node)
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/parameter_events': 'rcl_interfaces/msg/ParameterEvent',
}
# known topics their publishers latch (transient local, depth 1): subscribed that way, so a
# recorder that starts later still gets the last message
LATCHED_TOPICS = frozenset({'/pmsm/sim_plant/status', '/pmsm/daq_bridge/status'})

_PRIMITIVES = {
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring',
}
_INF_DURATION = {'sec': 9223372036, 'nsec': 854775807}


class BagError(Exception):
    """A bag that cannot be read or written; the message is one line naming the problem."""


# --------------------------------------------------------------------------- type support


def share_dir() -> Path:
    """The ``share/`` directory holding the ``<pkg>/msg/*.msg`` files (AMENT_PREFIX_PATH)."""
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix and (Path(prefix) / 'share').is_dir():
            return Path(prefix) / 'share'
    import sys

    return Path(sys.prefix) / 'share'


def _split_type(type_name: str) -> tuple[str, str]:
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f'not a message type name: {type_name!r} (expected pkg/msg/Type)')


def _msg_text(pkg: str, name: str) -> str:
    path = share_dir() / pkg / 'msg' / f'{name}.msg'
    try:
        return path.read_text()
    except OSError:
        raise BagError(f'no message definition for {pkg}/msg/{name} ({path})') from None


def _dependencies(pkg: str, text: str) -> list[tuple[str, str]]:
    deps = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        field_type = line.split()[0]
        if '=' in line.split(None, 1)[-1] and len(line.split()) >= 2 and '=' in line:
            # a constant: "int8 FOO=1" (only primitives can be constants)
            if field_type.split('[')[0] in _PRIMITIVES:
                continue
        base = re.split(r'[\[<]', field_type)[0]
        if base in _PRIMITIVES:
            continue
        if '/' in base:
            dpkg, dname = base.split('/')[0], base.split('/')[-1]
        else:
            dpkg, dname = pkg, base
        deps.append((dpkg, dname))
    return deps


def message_definition(type_name: str) -> str:
    """The full ``ros2msg`` definition of ``type_name`` in rosbag2's concatenated format.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``.

    Returns
    -------
    str
        The type's ``.msg`` text, then each dependency (depth first, once each) after
        ``'=' * 80`` and ``MSG: pkg/Type``.
    """
    pkg, name = _split_type(type_name)
    root = _msg_text(pkg, name)
    out = [root.rstrip('\n')]
    seen = {(pkg, name)}
    stack = list(reversed(_dependencies(pkg, root)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_text(*dep)
        out.append(f'{SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{text.rstrip(chr(10))}')
        stack.extend(reversed(_dependencies(dep[0], text)))
    return '\n'.join(out) + '\n'


def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type hash from the type's ``.json`` description ('' if absent)."""
    pkg, name = _split_type(type_name)
    path = share_dir() / pkg / 'msg' / f'{name}.json'
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return ''
    full = f'{pkg}/msg/{name}'
    for entry in data.get('type_hashes', []):
        if entry.get('type_name') == full:
            return str(entry.get('hash_string', ''))
    return ''


def qos_profile(reliability: str = 'reliable', durability: str = 'volatile',
                history: str = 'keep_last', depth: int = 10) -> dict[str, Any]:
    """One offered QoS profile as rosbag2 (metadata v9) serializes it."""
    return {
        'history': history, 'depth': int(depth), 'reliability': reliability,
        'durability': durability, 'deadline': dict(_INF_DURATION),
        'lifespan': dict(_INF_DURATION), 'liveliness': 'automatic',
        'liveliness_lease_duration': dict(_INF_DURATION),
        'avoid_ros_namespace_conventions': False,
    }


def _dump(obj: Any) -> str:
    return yaml.safe_dump(obj, default_flow_style=False, sort_keys=False)


# --------------------------------------------------------------------------- metadata


@dataclass
class TopicInfo:
    """A topic of a bag: name, type, QoS profiles, type hash and message count."""

    name: str
    type: str
    qos: list[dict[str, Any]] = field(default_factory=lambda: [qos_profile()])
    type_hash: str = ''
    count: int = 0


def metadata_dict(topics: list[TopicInfo], file_name: str, start_ns: int, end_ns: int,
                  state: str) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of ``metadata.yaml`` (version 9)."""
    count = sum(t.count for t in topics)
    start = int(start_ns) if count else 0
    duration = max(0, int(end_ns) - int(start_ns)) if count else 0
    return {'rosbag2_bagfile_information': {
        'version': 9,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {
                'name': t.name, 'type': t.type, 'serialization_format': 'cdr',
                'offered_qos_profiles': t.qos, 'type_description_hash': t.type_hash},
             'message_count': t.count}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name,
                   'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration},
                   'message_count': count}],
        'custom_data': {'pmsm.recorder_state': state},
        'ros_distro': 'jazzy',
    }}


def write_metadata(directory: Path, meta: dict[str, Any]) -> None:
    """Write ``metadata.yaml`` atomically (temporary file, then rename)."""
    tmp = Path(directory) / '.metadata.yaml.tmp'
    tmp.write_text(_dump(meta))
    tmp.replace(Path(directory) / 'metadata.yaml')


def read_metadata(directory: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a bag directory."""
    path = Path(directory) / 'metadata.yaml'
    try:
        data = yaml.safe_load(path.read_text())
        info = data['rosbag2_bagfile_information']
        if not isinstance(info, dict):
            raise TypeError
    except FileNotFoundError:
        raise BagError(f'{directory}: no metadata.yaml (not a rosbag2 bag directory)') from None
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        raise BagError(f'{path}: malformed metadata.yaml') from None
    return info


def _topics_from_metadata(info: dict[str, Any]) -> list[TopicInfo]:
    out = []
    for entry in info.get('topics_with_message_count') or []:
        md = entry.get('topic_metadata', {})
        qos = md.get('offered_qos_profiles') or [qos_profile()]
        if isinstance(qos, str):
            qos = yaml.safe_load(qos) or [qos_profile()]
        out.append(TopicInfo(md['name'], md['type'], qos, md.get('type_description_hash', '')))
    return out


# --------------------------------------------------------------------------- writer


class BagWriter:
    """Write one rosbag2 directory with MCAP storage (not thread-safe: one writer thread).

    Parameters
    ----------
    directory : path
        The bag directory; created, must not exist or be empty.
    chunk_size : int > 0 [bytes]
        Uncompressed size at which a chunk is closed (it is also closed by :meth:`flush`).
    stream : binary file, optional
        Write the MCAP data here instead of ``<directory>/<name>_0.mcap`` (tests).
    """

    def __init__(self, directory: os.PathLike | str, chunk_size: int = 1 << 20,
                 stream: BinaryIO | None = None) -> None:
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            if any(p.suffix == '.mcap' for p in self.directory.iterdir()):
                raise BagError(f'{self.directory}: already holds a bag')
            self.file_name = f'{self.directory.name}_0.mcap'
            self._file = stream or open(self.directory / self.file_name, 'wb')  # noqa: SIM115
        except OSError as exc:
            raise BagError(f'cannot write bag {self.directory}: {exc.strerror or exc}') from None
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=CompressionType.ZSTD, enable_crcs=True,
                              enable_data_crcs=True)
        self._writer.start(profile='ros2', library='pmsm_bags')
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, TopicInfo] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns = 0
        self.closed = False
        self.write_preliminary_metadata()

    def add_topic(self, name: str, type_name: str, qos: list[dict] | None = None,
                  with_channel: bool = True) -> None:
        """Declare a topic; ``with_channel=False`` lists it only (no channel until used)."""
        if name in self.topics:
            if with_channel and name not in self._channels:
                self._register(self.topics[name])
            return
        info = TopicInfo(name, type_name, qos or [qos_profile()], type_hash(type_name))
        self.topics[name] = info
        if with_channel:
            self._register(info)
        self.write_preliminary_metadata()

    def _register(self, info: TopicInfo) -> None:
        if info.type not in self._schemas:
            self._schemas[info.type] = self._writer.register_schema(
                info.type, 'ros2msg', message_definition(info.type).encode())
        meta = {'offered_qos_profiles': _dump(info.qos).strip(),
                'topic_type_hash': info.type_hash}
        self._channels[info.name] = self._writer.register_channel(
            info.name, 'cdr', self._schemas[info.type], meta)
        self._seq[info.name] = 0

    def write(self, topic: str, data: bytes, log_ns: int, publish_ns: int | None = None) -> None:
        """Append one CDR-serialized message of a declared topic."""
        if topic not in self._channels:
            self.add_topic(topic, self.topics[topic].type)
        self._writer.add_message(self._channels[topic], int(log_ns), bytes(data),
                                 int(publish_ns if publish_ns is not None else log_ns),
                                 self._seq[topic])
        self._seq[topic] += 1
        self.topics[topic].count += 1
        if self.start_ns is None or log_ns < self.start_ns:
            self.start_ns = int(log_ns)
        self.end_ns = max(self.end_ns, int(log_ns))

    def flush(self) -> None:
        """Close the open chunk and hand everything written so far to the OS."""
        self._writer.flush()

    def _meta(self, state: str) -> dict[str, Any]:
        return metadata_dict(list(self.topics.values()), self.file_name, self.start_ns or 0,
                             self.end_ns, state)

    def write_preliminary_metadata(self) -> None:
        """metadata.yaml of a bag being recorded (zero counts; lists the topics)."""
        try:
            write_metadata(self.directory, self._meta(STATE_RECORDING))
        except OSError as exc:
            raise BagError(f'cannot write {self.directory}/metadata.yaml: '
                           f'{exc.strerror or exc}') from None

    def close(self) -> None:
        """Write the summary (indexes, statistics) and the final metadata.yaml."""
        if self.closed:
            return
        self.closed = True
        self._writer.finish()
        self._file.close()
        write_metadata(self.directory, self._meta(STATE_COMPLETE))


# --------------------------------------------------------------------------- reader


@dataclass
class BagMessage:
    """One raw message: topic, log time [ns], publish time [ns], CDR bytes."""

    topic: str
    log_ns: int
    publish_ns: int
    data: bytes


def find_mcap(path: os.PathLike | str) -> tuple[Path, Path]:
    """``(bag_directory, mcap_file)`` of a bag directory or an ``.mcap`` file path."""
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such bag')
    if p.is_file():
        return p.parent, p
    files = sorted(p.glob('*.mcap'))
    if not files:
        raise BagError(f'{p}: no .mcap file in the bag directory')
    if (p / 'metadata.yaml').exists():
        info = read_metadata(p)
        rel = info.get('relative_file_paths') or []
        if rel and (p / rel[0]).is_file():
            return p, p / rel[0]
    return p, files[0]


def _check_complete(f: BinaryIO, path: Path) -> None:
    f.seek(0, os.SEEK_END)
    size = f.tell()
    f.seek(0)
    head = f.read(8)
    if head != MCAP_MAGIC:
        raise BagError(f'{path}: not an MCAP file (bad magic)')
    if size < 8 + 8 + 29:
        raise BagError(f'{path}: truncated MCAP file ({size} bytes)')
    f.seek(size - 8)
    if f.read(8) != MCAP_MAGIC:
        raise BagError(f'{path}: truncated MCAP file (no footer: the recorder was killed? '
                       'run `pmsm bag-recover DIR`)')
    f.seek(0)


class BagReader:
    """Read a complete bag, validating chunk CRCs; every problem raises :class:`BagError`.

    Attributes
    ----------
    topics : dict
        topic -> :class:`TopicInfo` (type and message count), metadata topics included.
    """

    def __init__(self, path: os.PathLike | str) -> None:
        self.directory, self.path = find_mcap(path)
        try:
            self._f = open(self.path, 'rb')  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise BagError(f'{self.path}: cannot open: {exc.strerror}') from None
        _check_complete(self._f, self.path)
        self.topics: dict[str, TopicInfo] = {}
        if (self.directory / 'metadata.yaml').exists():
            for t in _topics_from_metadata(read_metadata(self.directory)):
                self.topics[t.name] = t
        try:
            reader = make_reader(self._f, validate_crcs=True)
            summary = reader.get_summary()
        except (McapError, struct.error, ValueError, EOFError) as exc:
            raise BagError(f'{self.path}: damaged MCAP file ({exc})') from None
        if summary is None:
            raise BagError(f'{self.path}: MCAP file without summary')
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for cid, ch in summary.channels.items():
            sc = summary.schemas.get(ch.schema_id)
            t = self.topics.get(ch.topic) or TopicInfo(ch.topic, sc.name if sc else '')
            if sc is not None:
                t.type = sc.name
            t.count = int(counts.get(cid, 0))
            self.topics[ch.topic] = t
        self._reader = reader

    def messages(self, topics: list[str] | None = None) -> Iterator[BagMessage]:
        """Raw messages in log-time order (file order for equal times)."""
        try:
            for _sc, ch, msg in self._reader.iter_messages(topics=topics, log_time_order=True):
                yield BagMessage(ch.topic, msg.log_time, msg.publish_time, msg.data)
        except (McapError, struct.error, ValueError, EOFError, zlib.error) as exc:
            text = str(exc) or type(exc).__name__
            if 'crc' in text.lower():
                raise BagError(f'{self.path}: corrupted chunk (CRC mismatch)') from None
            raise BagError(f'{self.path}: damaged MCAP data ({text})') from None
        except Exception as exc:  # noqa: BLE001 - zstd and friends raise their own types
            raise BagError(f'{self.path}: damaged MCAP data ({type(exc).__name__}: '
                           f'{exc})') from None

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_TYPESTORE = None


def _typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def _deserialize(type_name: str, data: bytes) -> tuple[Any, int]:
    store = _typestore()
    if len(data) < 4 or bytes(data[:2]) not in (b'\x00\x00', b'\x00\x01'):
        raise ValueError('bad CDR encapsulation header')
    msgdef = store.get_msgdef(type_name)
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    msg, pos = func(bytes(data[4:]), 0, msgdef.cls, store)
    return msg, pos + 4


def decode(type_name: str, data: bytes) -> Any:
    """Deserialize CDR bytes of ``type_name`` (rosbags' Jazzy type store).

    Trailing bytes after the message are ignored, as rclpy does.
    """
    try:
        return _deserialize(type_name, data)[0]
    except Exception as exc:  # noqa: BLE001 - any decoding failure is a bad bag
        raise BagError(f'cannot decode a {type_name} message ({type(exc).__name__})') from None


def trim_cdr(type_name: str, data: bytes) -> bytes:
    """CDR bytes cut to the end of the message (rclpy's serialize_message can append
    up to 8 bytes of buffer padding, which strict readers such as rosbags reject)."""
    _, end = _deserialize(type_name, data)
    end = (end + 3) // 4 * 4
    return bytes(data[:max(end, 4)])


# --------------------------------------------------------------------------- recovery


@dataclass
class RecoverResult:
    """What :func:`recover` kept: messages, chunks, and why reading stopped."""

    path: Path
    messages: int
    chunks: int
    stopped: str


def recover(path: os.PathLike | str, output: os.PathLike | str | None = None) -> RecoverResult:
    """Rebuild an indexed bag from an MCAP file whose writer died (no summary).

    Parameters
    ----------
    path : path
        Bag directory (or its ``.mcap`` file).
    output : path, optional
        Directory of the rebuilt bag; default: the bag itself, the damaged file being kept as
        ``<file>.damaged``.

    Returns
    -------
    RecoverResult
    """
    directory, src = find_mcap(path)
    listed: list[TopicInfo] = []
    if (directory / 'metadata.yaml').exists():
        try:
            listed = _topics_from_metadata(read_metadata(directory))
        except BagError:
            listed = []
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    kept: list[tuple[int, Message]] = []
    chunks = 0
    stopped = 'end of file'
    try:
        f = open(src, 'rb')  # noqa: SIM115
    except OSError as exc:
        raise BagError(f'{src}: cannot open: {exc.strerror}') from None
    with f:
        if f.read(8) != MCAP_MAGIC:
            raise BagError(f'{src}: not an MCAP file (bad magic)')
        f.seek(0)
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - truncation/corruption ends the scan
                stopped = f'{type(exc).__name__} at byte {f.tell()}'
                break
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Chunk):
                try:
                    inner = _chunk_records(rec)
                except Exception as exc:  # noqa: BLE001
                    stopped = f'damaged chunk ({type(exc).__name__})'
                    break
                chunks += 1
                for r in inner:
                    if isinstance(r, Schema):
                        schemas[r.id] = r
                    elif isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        kept.append((r.channel_id, r))
            elif isinstance(rec, Message):
                kept.append((rec.channel_id, rec))
            elif isinstance(rec, Footer):
                break
    if output is None:
        src.replace(src.with_name(src.name + '.damaged'))
    writer = _RecoverWriter(Path(output) if output is not None else directory)
    by_topic = {ch.topic: ch for ch in channels.values()}
    for t in listed:
        writer.add_topic(t.name, t.type, t.qos, with_channel=False)
    for ch in channels.values():
        sc = schemas.get(ch.schema_id)
        qos = None
        if 'offered_qos_profiles' in ch.metadata:
            try:
                qos = yaml.safe_load(ch.metadata['offered_qos_profiles'])
            except yaml.YAMLError:
                qos = None
        writer.add_topic(ch.topic, sc.name if sc else KNOWN_TYPES.get(ch.topic, ''), qos)
    kept.sort(key=lambda cm: cm[1].log_time)
    for cid, m in kept:
        ch = channels.get(cid)
        if ch is None or ch.topic not in by_topic:
            continue
        writer.write(ch.topic, m.data, m.log_time, m.publish_time)
    writer.close()
    writer.mark(STATE_RECOVERED)
    return RecoverResult(writer.directory, len(kept), chunks, stopped)


class _RecoverWriter(BagWriter):
    def mark(self, state: str) -> None:
        write_metadata(self.directory, self._meta(state))


def _chunk_records(chunk: Chunk) -> list:
    import io

    if chunk.compression == 'zstd':
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == '':
        data = chunk.data
    else:
        raise BagError(f'unsupported chunk compression {chunk.compression!r}')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise BagError('chunk CRC mismatch')
    out = []
    try:
        for rec in StreamReader(io.BytesIO(data), skip_magic=True).records:
            out.append(rec)
    except EndOfFile:   # a chunk's records end without a footer
        pass
    return out
