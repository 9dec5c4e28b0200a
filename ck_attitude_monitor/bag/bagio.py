"""
MCAP in the rosbag2 layout: a writer (``metadata.yaml`` + one ``.mcap``) and a fast reader.

Writing uses the ``mcap`` library (profile ``ros2``, schemas ``ros2msg`` with the concatenated
dependency definitions, messages ``cdr``, channel metadata ``offered_qos_profiles``, chunk and
summary indexes, zstd or lz4). Reading scans the file's records itself, chunk by chunk, so that a
truncated file is read up to the damage and fixed-layout messages become numpy arrays without a
Python object per message. A bag is a rosbag2 directory (``metadata.yaml`` + ``.mcap`` files) or a
bare ``.mcap`` file.
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
import struct
import threading
from typing import Iterator, Optional

from mcap.writer import CompressionType, IndexType, Writer
import numpy as np
import yaml

from .. import __version__
from ..core.errors import BagError

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, \
    0x05, 0x06
OP_DATA_END = 0x0F
_DEFINITION_SEPARATOR = '=' * 80
_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
               'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
_INFINITE = {'sec': 2147483647, 'nsec': 4294967295}


def qos_profile(reliability: str = 'reliable', depth: int = 10, durability: str = 'volatile',
                history: str = 'keep_last') -> dict:
    """Return one offered QoS profile in the rosbag2 (version 9) YAML form."""
    return {'history': history, 'depth': depth, 'reliability': reliability,
            'durability': durability, 'deadline': dict(_INFINITE), 'lifespan': dict(_INFINITE),
            'liveliness': 'automatic', 'liveliness_lease_duration': dict(_INFINITE),
            'avoid_ros_namespace_conventions': False}


def _share_file(package: str, relative: str) -> Path:
    from ament_index_python.packages import get_package_share_directory
    path = Path(get_package_share_directory(package)) / relative
    if not path.is_file():
        raise BagError(f'no message definition {path}')
    return path


def message_definition(type_name: str) -> str:
    """
    Return the ``ros2msg`` schema text of ``pkg/msg/Type`` as rosbag2 writes it.

    Its .msg file and every dependency, concatenated with a separator line of 80 '=' and
    ``MSG: pkg/Type``.
    """
    package, _, name = type_name.split('/')
    done, parts = set(), []

    def visit(pkg: str, typ: str, top: bool) -> None:
        if (pkg, typ) in done:
            return
        done.add((pkg, typ))
        text = _share_file(pkg, f'msg/{typ}.msg').read_text()
        parts.append(text if top else f'{_DEFINITION_SEPARATOR}\nMSG: {pkg}/{typ}\n{text}')
        for dep_pkg, dep_typ in _dependencies(text, pkg):
            visit(dep_pkg, dep_typ, False)
    visit(package, name, True)
    return '\n'.join(p.rstrip('\n') for p in parts) + '\n'


def _dependencies(text: str, package: str) -> list:
    """``(package, Type)`` of the non-primitive field types of a .msg text, in order."""
    deps = []
    for raw in text.splitlines():
        tokens = raw.split('#', 1)[0].split()
        if len(tokens) < 2:
            continue
        base = tokens[0].split('[')[0].split('<=')[0]
        if base in _PRIMITIVES:
            continue                      # primitives and constants
        if base == 'Header':
            deps.append(('std_msgs', 'Header'))
        elif '/' in base:
            parts = base.split('/')
            deps.append((parts[0], parts[-1]))
        else:
            deps.append((package, base))
    return deps


def type_hash(type_name: str) -> str:
    """Return the RIHS01 type description hash from the package's generated ``.json``."""
    package, _, name = type_name.split('/')
    try:
        data = json.loads(_share_file(package, f'msg/{name}.json').read_text())
    except BagError:
        return ''
    for entry in data.get('type_hashes', []):
        if entry.get('type_name') == type_name:
            return entry.get('hash_string', '')
    return ''


@dataclass
class _Topic:
    name: str
    type: str  # noqa: A003
    qos: list
    channel_id: int
    count: int = 0


class BagWriter:
    """
    Write a rosbag2 directory (``metadata.yaml`` + ``<name>_0.mcap``) or a bare ``.mcap``.

    A context manager: on exit -- also on an exception -- the MCAP is finished and the metadata
    written, so what was written survives. Refuses to overwrite an existing path.
    """

    def __init__(self, path, compression: str = 'zstd', chunk_size: int = 1 << 20,
                 ros_distro: str = 'jazzy') -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'refusing to overwrite {self.path}')
        self.bare = self.path.suffix == '.mcap'
        if self.bare:
            self.mcap_path = self.path
        else:
            self.path.mkdir(parents=True)
            self.mcap_path = self.path / f'{self.path.name}_0.mcap'
        kinds = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                 'none': CompressionType.NONE}
        if compression not in kinds:
            raise BagError(f'compression must be one of {sorted(kinds)}, got {compression!r}')
        self._stream = open(self.mcap_path, 'xb')
        self._writer = Writer(self._stream, chunk_size=chunk_size,
                              compression=kinds[compression], index_types=IndexType.ALL)
        self._writer.start(profile='ros2', library=f'ck_attitude_monitor {__version__}')
        self._topics: dict = {}
        self._schemas: dict = {}
        self._start: Optional[int] = None
        self._end: Optional[int] = None
        self._custom: dict = {}
        self._distro = ros_distro
        self._closed = False

    def add_topic(self, name: str, type_name: str, qos: Optional[list] = None) -> int:
        """Register a topic; return its channel id."""
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding='ros2msg',
                data=message_definition(type_name).encode())
        qos = qos if qos is not None else [qos_profile()]
        cid = self._writer.register_channel(
            topic=name, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata={'offered_qos_profiles': yaml.safe_dump(qos, sort_keys=True).strip()})
        self._topics[name] = _Topic(name, type_name, qos, cid)
        return cid

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Append one serialized message."""
        t = self._topics[topic]
        log_time_ns = int(log_time_ns)
        self._writer.add_message(channel_id=t.channel_id, log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns, sequence=t.count)
        t.count += 1
        self._start = log_time_ns if self._start is None else min(self._start, log_time_ns)
        self._end = log_time_ns if self._end is None else max(self._end, log_time_ns)

    def write_many(self, topic: str, log_times_ns: np.ndarray, rows: np.ndarray) -> None:
        """Append messages given as an ``(N, size)`` uint8 array."""
        for t, row in zip(np.asarray(log_times_ns).tolist(), rows):
            self.write(topic, t, row.tobytes())

    def add_metadata(self, name: str, values: dict) -> None:
        """Add an MCAP metadata record (string values; others are JSON-encoded)."""
        self._writer.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v)
                                         for k, v in values.items()})

    def set_custom_data(self, key: str, value: str) -> None:
        """rosbag2 ``custom_data`` entry of metadata.yaml."""
        self._custom[key] = str(value)

    def _info(self) -> dict:
        start = self._start or 0
        duration = (self._end - self._start) if self._start is not None else 0
        count = sum(t.count for t in self._topics.values())
        return {
            'version': 9, 'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start}, 'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': t.name, 'type': t.type,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': t.qos,
                                    'type_description_hash': type_hash(t.type)},
                 'message_count': t.count} for t in self._topics.values()],
            'compression_format': '', 'compression_mode': '',
            'relative_file_paths': [self.mcap_path.name],
            'files': [{'path': self.mcap_path.name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': count}],
            'custom_data': self._custom or None, 'ros_distro': self._distro,
        }

    def close(self) -> None:
        """Finish the MCAP and write metadata.yaml (idempotent)."""
        if self._closed:
            return
        self._closed = True
        info = self._info()
        try:
            self._writer.add_metadata('rosbag2', {'serialized_metadata': yaml.safe_dump(
                info, sort_keys=False)})
            self._writer.finish()
        finally:
            self._stream.close()
        if not self.bare:
            text = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)
            (self.path / 'metadata.yaml').write_text(text)

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- reading -----------------------------------------------------------------------------------
@dataclass
class Channel:
    """A channel of the bag with its schema name and QoS metadata."""

    id: int  # noqa: A003
    topic: str
    type: str  # noqa: A003
    encoding: str
    metadata: dict = field(default_factory=dict)

    def offered_qos(self) -> list:
        """Return the offered QoS profiles (parsed YAML), or []."""
        return offered_qos(self.metadata)


def offered_qos(channel_metadata: dict) -> list:
    """Parse a channel's ``offered_qos_profiles`` metadata; [] when missing or malformed."""
    text = channel_metadata.get('offered_qos_profiles', '')
    try:
        value = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


@dataclass
class MessageBatch:
    """Messages of one chunk: channel ids, log times and the raw bytes of each."""

    channel_ids: np.ndarray
    log_times: np.ndarray
    offsets: np.ndarray
    sizes: np.ndarray
    buffer: bytes

    def rows(self, mask: np.ndarray, size: int) -> np.ndarray:
        """Return the selected messages (all of ``size`` bytes) as ``(N, size)`` uint8."""
        buf = np.frombuffer(self.buffer, np.uint8)
        offs = self.offsets[mask]
        if len(offs) == 0:
            return np.empty((0, size), np.uint8)
        if len(offs) > 1 and np.all(np.diff(offs) == offs[1] - offs[0]):
            stride = int(offs[1] - offs[0])
            view = np.lib.stride_tricks.as_strided(buf[offs[0]:], (len(offs), size),
                                                   (stride, 1))
            return view
        return buf[offs[:, None] + np.arange(size)[None, :]]

    def message(self, i: int) -> bytes:
        """Raw bytes of message i."""
        a = int(self.offsets[i])
        return self.buffer[a:a + int(self.sizes[i])]


def resolve_mcap_files(path) -> list:
    """Return the .mcap files of a bag directory (metadata.yaml, else glob) or of a file."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'no such bag: {path}')
    if path.is_file():
        return [path]
    meta = path / 'metadata.yaml'
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
            if info.get('storage_identifier', 'mcap') != 'mcap':
                raise BagError(f'{path}: storage {info.get("storage_identifier")!r} is not mcap')
            files = [path / f for f in info['relative_file_paths']]
        except (yaml.YAMLError, KeyError, TypeError) as exc:
            raise BagError(f'{meta}: not a rosbag2 metadata file ({exc})') from None
    else:
        files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagError(f'{path}: no .mcap files in the bag')
    for f in files:
        if not f.is_file():
            raise BagError(f'{path}: missing bag file {f.name}')
    return files


class McapScanner:
    """
    Sequential record scanner of one MCAP file: channels, metadata, and message batches.

    Reads chunk by chunk (memory bounded by a chunk); stops at the first damaged or missing
    record and reports it in :attr:`damage` instead of raising.
    """

    def __init__(self, path) -> None:
        self.path = Path(path)
        self.channels: dict = {}
        self.schemas: dict = {}
        self.metadata: dict = {}
        self.damage: Optional[str] = None
        self.messages_read = 0
        self.bytes_total = self.path.stat().st_size
        self.bytes_read = 0
        with open(self.path, 'rb') as f:
            head = f.read(len(MAGIC))
        if head != MAGIC:
            raise BagError(f'{self.path}: not an MCAP file (bad magic {head[:8]!r})')

    def batches(self) -> Iterator[MessageBatch]:
        """Yield the messages chunk by chunk (loose messages in batches of their own)."""
        with open(self.path, 'rb') as f:
            f.seek(len(MAGIC))
            self.bytes_read = len(MAGIC)
            while True:
                head = f.read(9)
                if len(head) == 0:
                    self.damage = 'file ends without a footer (truncated)'
                    return
                if len(head) < 9:
                    self.damage = f'truncated record header at byte {f.tell() - len(head)}'
                    return
                op, length = head[0], struct.unpack_from('<Q', head, 1)[0]
                if length > self.bytes_total:
                    self.damage = f'record length {length} beyond the file at byte {f.tell()}'
                    return
                body = f.read(length)
                if len(body) < length:
                    self.damage = (f'truncated record (opcode {op:#x}) at byte '
                                   f'{f.tell() - len(body) - 9}')
                    return
                self.bytes_read = f.tell()
                if op == OP_FOOTER:
                    return
                if op == OP_CHUNK:
                    try:
                        records = _decompress_chunk(body)
                    except BagError as exc:
                        self.damage = f'{exc} at byte {f.tell() - length - 9}'
                        return
                    batch = self._parse_records(records)
                elif op == OP_MESSAGE:
                    batch = self._parse_records(head + body)
                else:
                    self._other_record(op, body)
                    batch = None
                if batch is not None and len(batch.log_times):
                    self.messages_read += len(batch.log_times)
                    yield batch

    def _other_record(self, op: int, body: bytes) -> None:
        if op == OP_SCHEMA:
            sid, = struct.unpack_from('<H', body, 0)
            name, pos = _string(body, 2)
            self.schemas[sid] = name
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from('<HH', body, 0)
            topic, pos = _string(body, 4)
            encoding, pos = _string(body, pos)
            meta, _ = _string_map(body, pos)
            self.channels[cid] = Channel(cid, topic, self.schemas.get(sid, ''), encoding, meta)
        elif op == 0x0C:  # Metadata
            name, pos = _string(body, 0)
            values, _ = _string_map(body, pos)
            self.metadata[name] = values

    def _parse_records(self, records: bytes) -> Optional[MessageBatch]:
        batch = _periodic_messages(records)
        if batch is not None:
            return batch
        cids, times, offsets, sizes = [], [], [], []
        pos, end = 0, len(records)
        unpack = struct.unpack_from
        while pos + 9 <= end:
            op, length = records[pos], unpack('<Q', records, pos + 1)[0]
            start = pos + 9
            if start + length > end:
                self.damage = 'record overruns its chunk'
                break
            if op == OP_MESSAGE:
                cid, _, log_time = unpack('<HIQ', records, start)
                cids.append(cid)
                times.append(log_time)
                offsets.append(pos + _MESSAGE_HEAD)
                sizes.append(start + length - pos - _MESSAGE_HEAD)
            else:
                self._other_record(op, records[start:start + length])
            pos = start + length
        return MessageBatch(np.array(cids, np.int64), np.array(times, np.int64),
                            np.array(offsets, np.int64), np.array(sizes, np.int64), records)


_MAX_PERIOD = 8
_MESSAGE_HEAD = 31   # opcode 1, length 8, channel 2, sequence 4, log and publish time 8 + 8


def _periodic_messages(records: bytes) -> Optional[MessageBatch]:
    """
    Parse a chunk of Message records whose sizes repeat a pattern of 1 to 8 records, or None.

    A single topic gives a pattern of one size; topics interleaved at the same rate (IMU and
    ground truth) a longer one. The pattern is read from the first records, checked on every
    record with array operations, and the chunk may end part-way through it; anything else
    (other records, irregular interleaving) returns None for the record-by-record parser.
    """
    end = len(records)
    sizes, starts, pos = [], [], 0
    while len(sizes) < _MAX_PERIOD and pos + 9 <= end and records[pos] == OP_MESSAGE:
        size = 9 + struct.unpack_from('<Q', records, pos + 1)[0]
        if size < _MESSAGE_HEAD:
            return None
        starts.append(pos)
        sizes.append(size)
        pos += size
        batch = _check_pattern(records, starts, sizes)
        if batch is not None:
            return batch
    return None


def _check_pattern(records: bytes, starts: list, sizes: list) -> Optional[MessageBatch]:
    """Return the batch if the whole chunk follows the pattern ``starts``, ``sizes``, or None."""
    stride, end = starts[-1] + sizes[-1], len(records)
    periods, rest = divmod(end, stride)
    if rest and rest not in starts:
        return None
    tail = starts.index(rest) if rest else 0               # records after the last period
    buf = np.frombuffer(records, np.uint8)
    rows = buf[:periods * stride].reshape(periods, stride)
    tail_bytes = buf[periods * stride:]
    fields = []                                  # per pattern position: cids, times
    for j, (start, size) in enumerate(zip(starts, sizes)):
        head = rows[:, start:start + _MESSAGE_HEAD]
        if j < tail:
            head = np.vstack([head, tail_bytes[None, start:start + _MESSAGE_HEAD]])
        lengths = head[:, 1:9].copy().view('<u8').reshape(-1)
        if not (np.all(head[:, 0] == OP_MESSAGE) and np.all(lengths == size - 9)):
            return None
        fields.append((head[:, 9:11].copy().view('<u2').reshape(-1),
                       head[:, 15:23].copy().view('<u8').reshape(-1)))
    count = periods * len(sizes) + tail
    cids = np.empty((periods + 1, len(sizes)), np.int64)     # (period, position in pattern)
    times = np.empty_like(cids)
    for j, (cid, t) in enumerate(fields):
        cids[:len(cid), j] = cid
        times[:len(t), j] = t
    firsts = (np.arange(periods + 1, dtype=np.int64)[:, None] * stride
              + np.asarray(starts, np.int64)[None, :]).reshape(-1)[:count]
    record_sizes = np.tile(np.asarray(sizes, np.int64), periods + 1)[:count]
    return MessageBatch(cids.reshape(-1)[:count], times.reshape(-1)[:count],
                        firsts + _MESSAGE_HEAD, record_sizes - _MESSAGE_HEAD, records)


def _string(buf: bytes, pos: int) -> tuple:
    n, = struct.unpack_from('<I', buf, pos)
    return buf[pos + 4:pos + 4 + n].decode('utf-8', 'replace'), pos + 4 + n


def _string_map(buf: bytes, pos: int) -> tuple:
    total, = struct.unpack_from('<I', buf, pos)
    pos += 4
    end = pos + total
    out = {}
    while pos < end:
        k, pos = _string(buf, pos)
        v, pos = _string(buf, pos)
        out[k] = v
    return out, pos


_ZSTD = threading.local()


def _zstd_decompressor():
    """Return this thread's zstd decompressor (one context reused for every chunk)."""
    dctx = getattr(_ZSTD, 'dctx', None)
    if dctx is None:
        import zstandard
        dctx = _ZSTD.dctx = zstandard.ZstdDecompressor()
    return dctx


def _decompress_chunk(body: bytes) -> bytes:
    """Return the records of a Chunk record body."""
    try:
        _, _, size, _ = struct.unpack_from('<QQQI', body, 0)
        compression, pos = _string(body, 28)
        length, = struct.unpack_from('<Q', body, pos)
        data = memoryview(body)[pos + 8:pos + 8 + length]     # no copy of the payload
    except struct.error:
        raise BagError('damaged chunk record') from None
    if len(data) < length:
        raise BagError('truncated chunk')
    return decompress(compression, data, {
        '': bytes, 'lz4': lz4_decompress,
        'zstd': lambda d: _zstd_decompressor().decompress(d, max_output_size=size)})


def lz4_decompress(data) -> bytes:
    """Decompress an LZ4 frame (lz4 imported when a bag needs it)."""
    import lz4.frame
    return lz4.frame.decompress(data)


def decompress(compression: str, data, decoders: dict) -> bytes:
    """
    Return a chunk's bytes decoded by ``decoders[compression]`` (a function of the data).

    :raises BagError: the compression is not among ``decoders``, or its decoder fails.
    """
    decode = decoders.get(compression)
    if decode is None:
        raise BagError(f'unsupported chunk compression {compression!r}')
    try:
        return decode(data)
    except Exception as exc:
        raise BagError(f'chunk does not decompress ({compression}: {exc})') from None


class BagReader:
    """A bag (rosbag2 directory or bare .mcap): topics, metadata, batches of messages."""

    def __init__(self, path) -> None:
        self.path = Path(path)
        self.files = resolve_mcap_files(self.path)
        self.scanners = [McapScanner(f) for f in self.files]
        self._info = self._read_summary()

    def _read_summary(self) -> dict:
        """Topics and counts from the MCAP summaries (none for a truncated file)."""
        from mcap.reader import make_reader
        topics, metadata = {}, {}
        for path in self.files:
            try:
                with open(path, 'rb') as f:
                    reader = make_reader(f)
                    summary = reader.get_summary()
                    if summary is None:
                        continue
                    counts = summary.statistics.channel_message_counts \
                        if summary.statistics else {}
                    for cid, ch in summary.channels.items():
                        schema = summary.schemas.get(ch.schema_id)
                        entry = topics.setdefault(ch.topic, {
                            'type': schema.name if schema else '', 'count': 0,
                            'metadata': dict(ch.metadata)})
                        entry['count'] += counts.get(cid, 0)
                    for m in reader.iter_metadata():
                        metadata[m.name] = dict(m.metadata)
            except Exception:      # a damaged summary: the scan below still reads the data
                continue
        return {'topics': topics, 'metadata': metadata}

    @property
    def topics(self) -> dict:
        """Topic -> {'type', 'count', 'metadata'} from the summaries (may be empty)."""
        return self._info['topics']

    @property
    def metadata(self) -> dict:
        """MCAP metadata records by name."""
        return self._info['metadata']

    def batches(self) -> Iterator[tuple]:
        """Yield ``(scanner, batch)`` for every chunk of every file, in file order."""
        for scanner in self.scanners:
            for batch in scanner.batches():
                yield scanner, batch

    @property
    def damage(self) -> Optional[str]:
        """Return the first damage found by the last scan, or None."""
        for s in self.scanners:
            if s.damage:
                return f'{s.path.name}: {s.damage}'
        return None

    @property
    def messages_read(self) -> int:
        """Messages read by the last scan."""
        return sum(s.messages_read for s in self.scanners)

    def progress(self) -> float:
        """Fraction of the bytes scanned."""
        total = sum(s.bytes_total for s in self.scanners)
        return sum(s.bytes_read for s in self.scanners) / total if total else 1.0


def check_writable(path) -> Path:
    """Refuse to overwrite: the path must not exist (its parent must)."""
    path = Path(path)
    if path.exists():
        raise BagError(f'refusing to overwrite {path}')
    if not path.parent.exists():
        raise BagError(f'no such directory {path.parent}')
    return path
