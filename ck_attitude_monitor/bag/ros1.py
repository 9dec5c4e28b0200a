"""
ROS 1 bags (format 2.0): a sequential chunk scanner and the vectorised fixed-layout messages.

The scanner reads the file record by record in file order (chunks decompressed one at a time:
none, bz2, lz4), so it needs no index: a bag whose recorder died (``index_pos`` 0) or whose
index was cut off is read up to the last intact record and the damage is reported in
:attr:`Ros1Scanner.damage`, like :class:`~.bagio.McapScanner`. When the index is intact its
connection and chunk-info records give the topics and counts up front.

ROS 1 serialization of ``sensor_msgs/Imu`` and ``geometry_msgs/QuaternionStamped``: a header
``uint32 seq, uint32 sec, uint32 nsec, uint32 len, char[len] frame_id`` (no NUL, no alignment)
followed by float64 fields, so for one frame_id the messages have one size and many of them are
one numpy array (see :func:`decode_stamped`). :func:`to_cdr_rows` turns them into the ROS 2 CDR
rows of :mod:`.cdr` (the ROS 2 header has no ``seq``).
"""

import bz2
from pathlib import Path
import struct
from typing import Iterator, Optional

import numpy as np

from . import cdr
from .bagio import Channel, decompress, lz4_decompress, MessageBatch
from ..core.errors import BagError

MAGIC = b'#ROSBAG V2.0\n'
OP_MSG_DATA, OP_BAG_HEADER, OP_INDEX_DATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, \
    6, 7
#: ROS 2 type name -> number of float64 after the header (the types decoded as arrays)
FIXED_LAYOUT = {'sensor_msgs/msg/Imu': cdr.IMU_DOUBLES,
                'geometry_msgs/msg/QuaternionStamped': cdr.QUAT_STAMPED_DOUBLES}
_HEADER = 16              # seq, sec, nsec, frame_id length


def ros2_type(ros1_type: str) -> str:
    """Return the ROS 2 name of a ROS 1 type: ``pkg/Type`` -> ``pkg/msg/Type``."""
    parts = ros1_type.split('/')
    return f'{parts[0]}/msg/{parts[-1]}' if len(parts) == 2 else ros1_type


def header_fields(raw: bytes) -> dict:
    """Parse a ROS 1 record header (``len name=value`` fields) into ``{name: bytes}``."""
    out, pos, end = {}, 0, len(raw)
    while pos + 4 <= end:
        n, = struct.unpack_from('<I', raw, pos)
        pos += 4
        if pos + n > end:
            raise BagError(f'header field of {n} bytes overruns its header')
        name, sep, value = raw[pos:pos + n].partition(b'=')
        if not sep:
            raise BagError('header field without "="')
        out[name.decode('utf-8', 'replace')] = value
        pos += n
    return out


def _u32(fields: dict, name: str) -> int:
    try:
        return struct.unpack('<I', fields[name])[0]
    except (KeyError, struct.error):
        raise BagError(f'record header without a valid {name!r} field') from None


def _u64(fields: dict, name: str) -> int:
    try:
        return struct.unpack('<Q', fields[name])[0]
    except (KeyError, struct.error):
        raise BagError(f'record header without a valid {name!r} field') from None


def _connection(fields: dict, data: bytes) -> Channel:
    """Return the Channel of a connection record (its data: a header of topic, type, ...)."""
    cid = _u32(fields, 'conn')
    info = header_fields(data)
    topic = fields.get('topic', info.get('topic', b'')).decode('utf-8', 'replace')
    meta = {k: info[k].decode('utf-8', 'replace')
            for k in ('md5sum', 'message_definition', 'callerid', 'latching') if k in info}
    ros1_type = info.get('type', b'').decode('utf-8', 'replace')
    meta['ros1_type'] = ros1_type
    return Channel(cid, topic, ros2_type(ros1_type), 'ros1', meta)


#: the chunk compressions of ROS 1 bags
_DECODERS = {'none': lambda data: data, 'bz2': bz2.decompress, 'lz4': lz4_decompress}


class Ros1Scanner:
    """
    Sequential record scanner of one ROS 1 bag: channels and message batches (raw ROS 1 bytes).

    Stops at the first damaged or missing record and reports it in :attr:`damage`; a bag without
    a usable index is read to its end and reported too (its completeness cannot be checked).
    """

    def __init__(self, path) -> None:
        self.path = Path(path)
        self.channels: dict = {}
        self.damage: Optional[str] = None
        self.messages_read = 0
        self.bytes_total = self.path.stat().st_size
        self.bytes_read = 0
        with open(self.path, 'rb') as f:
            head = f.read(len(MAGIC))
            if head != MAGIC:
                if head.startswith(b'#ROSBAG V'):
                    version = head[9:].split(b'\n')[0].decode('ascii', 'replace')
                    raise BagError(f'{self.path}: ROS 1 bag version {version} is not supported '
                                   '(only 2.0)')
                raise BagError(f'{self.path}: not a ROS 1 bag (bad magic {head[:13]!r})')
            try:
                fields, _, _ = self._record(f)
            except BagError as exc:
                raise BagError(f'{self.path}: ROS 1 bag header unreadable ({exc})') from None
            if fields.get('op') != bytes([OP_BAG_HEADER]):
                raise BagError(f'{self.path}: ROS 1 bag without a bag header record')
            if fields.get('encryptor'):
                raise BagError(f'{self.path}: encrypted ROS 1 bag '
                               f'({fields["encryptor"].decode("utf-8", "replace")}) is not '
                               'supported')
            self.index_pos = _u64(fields, 'index_pos')
            self.conn_count = _u32(fields, 'conn_count')
            self.chunk_count = _u32(fields, 'chunk_count')
            self.data_start = f.tell()
        self.index = self._read_index()

    def _record(self, f, partial: bool = False) -> tuple:
        """
        Read one record at the file position: ``(header fields, data, complete)``.

        :param partial: return the data up to the end of the file instead of raising when
            the record is cut off there.
        """
        start = f.tell()
        raw = f.read(4)
        if len(raw) < 4:
            raise BagError(f'truncated record at byte {start}' if raw else 'end of file')
        hlen, = struct.unpack('<I', raw)
        if hlen > self.bytes_total:
            raise BagError(f'record header length {hlen} beyond the file at byte {start} '
                           '(corrupt)')
        header = f.read(hlen)
        raw = f.read(4)
        if len(header) < hlen or len(raw) < 4:
            raise BagError(f'truncated record at byte {start}')
        fields = header_fields(header)
        dlen, = struct.unpack('<I', raw)
        data = f.read(dlen)
        if len(data) < dlen:
            if partial:
                return fields, data, False
            raise BagError(f'truncated record at byte {start} ({len(data)} of its {dlen} data '
                           'bytes in the file)')
        return fields, data, True

    def _read_index(self) -> Optional[dict]:
        """Topics ``{name: {'type', 'count', 'metadata'}}`` from the index, or None."""
        if self.index_pos == 0 or self.index_pos >= self.bytes_total:
            return None
        channels, counts = {}, {}
        try:
            with open(self.path, 'rb') as f:
                f.seek(self.index_pos)
                for _ in range(self.conn_count):
                    fields, data, _ = self._record(f)
                    if fields.get('op') != bytes([OP_CONNECTION]):
                        return None
                    ch = _connection(fields, data)
                    channels[ch.id] = ch
                for _ in range(self.chunk_count):
                    fields, data, _ = self._record(f)
                    if fields.get('op') != bytes([OP_CHUNK_INFO]):
                        return None
                    for j in range(_u32(fields, 'count')):
                        cid, n = struct.unpack_from('<II', data, 8 * j)
                        counts[cid] = counts.get(cid, 0) + n
        except (BagError, struct.error):
            return None
        self.channels.update(channels)         # also when a chunk lacks its connection records
        topics = {}
        for cid, ch in channels.items():
            entry = topics.setdefault(ch.topic, {'type': ch.type, 'count': 0,
                                                 'metadata': dict(ch.metadata)})
            entry['count'] += counts.get(cid, 0)
        return topics

    def batches(self) -> Iterator[MessageBatch]:
        """Yield the messages chunk by chunk, in file order."""
        self.damage, self.messages_read = None, 0
        try:
            yield from self._scan()
        finally:
            self._note_index()

    def _scan(self) -> Iterator[MessageBatch]:
        end = self.index_pos if self.index is not None else self.bytes_total
        with open(self.path, 'rb') as f:
            f.seek(self.data_start)
            self.bytes_read = self.data_start
            while f.tell() < end:
                start = f.tell()
                try:
                    fields, data, complete = self._record(f, partial=True)
                except BagError as exc:
                    self.damage = str(exc)
                    return
                self.bytes_read = f.tell()
                op = fields.get('op', b'\x00')[0]
                batch = None
                try:
                    if op == OP_CHUNK:
                        compression = fields.get('compression', b'none').decode()
                        if not complete:
                            batch = self._cut_chunk(compression, data, start)
                        else:
                            records = decompress(compression, data, _DECODERS)
                            batch = self._parse_records(records)
                    elif not complete:
                        self.damage = f'truncated record at byte {start}'
                        return
                    elif op == OP_CONNECTION:
                        ch = _connection(fields, data)
                        self.channels[ch.id] = ch
                    elif op == OP_MSG_DATA:
                        batch = self._parse_records(_serialize(fields, data))
                    elif op == OP_CHUNK_INFO:
                        break                      # the index section: no data after it
                except BagError as exc:
                    self.damage = f'{exc} in the record at byte {start}'
                    return
                if batch is not None and len(batch.log_times):
                    self.messages_read += len(batch.log_times)
                    yield batch
                if not complete or self.damage:
                    return

    def _note_index(self) -> None:
        """Add to :attr:`damage` that the bag had no usable index (so completeness is unknown)."""
        if self.index is not None:
            return
        why = ('index_pos is 0: the recorder did not close the bag' if self.index_pos == 0
               else f'the index at byte {self.index_pos} is missing or damaged')
        note = (f'no usable index ({why}); read by a sequential scan up to byte '
                f'{self.bytes_read} of {self.bytes_total}')
        self.damage = f'{self.damage}; {note}' if self.damage else note

    def _cut_chunk(self, compression: str, data: bytes, start: int) -> Optional[MessageBatch]:
        """Return the complete records of a chunk cut off by the end of the file (uncompressed)."""
        if compression != 'none':
            self.damage = (f'truncated {compression} chunk at byte {start}: its messages are '
                           'lost')
            return None
        batch = self._parse_records(data, partial=True)
        self.damage = self.damage or (f'truncated chunk at byte {start}: read its '
                                      f'{len(batch.log_times)} complete message records')
        return batch

    def _parse_records(self, records: bytes, partial: bool = False) -> MessageBatch:
        """
        Message records of a chunk as a batch; connection records update the channels.

        A damaged chunk keeps the records before the damage (:attr:`damage` says where).
        """
        try:
            starts, hlens, dlens = _record_bounds(records, partial)
        except BagError as exc:
            starts, hlens, dlens = _record_bounds(records, partial=True)
            self.damage = f'{exc} (corrupt); kept the {len(starts)} records before it'
        if partial or self.damage:
            bad = self._first_bad_header(records, starts, hlens)
            if bad is not None:
                self.damage = (f'unreadable record header at byte {int(starts[bad])} of its '
                               f'chunk (corrupt); kept the {bad} records before it')
                starts, hlens, dlens = starts[:bad], hlens[:bad], dlens[:bad]
        cids = np.full(len(starts), -1, np.int64)
        times = np.zeros(len(starts), np.int64)
        buf = np.frombuffer(records, np.uint8)
        for hlen in np.unique(hlens).tolist():
            same = np.flatnonzero(hlens == hlen)
            template = next((j for j in same[:_MAX_TEMPLATE_TRIES].tolist() if _message_layout(
                records[int(starts[j]) + 4:int(starts[j]) + 4 + hlen]) is not None), None)
            if template is None:               # connection (or other) records: one by one
                rest = same
            else:
                conn_at, time_at = _message_layout(
                    records[int(starts[template]) + 4:int(starts[template]) + 4 + hlen])
                heads = buf[starts[same, None] + 4 + np.arange(hlen)[None, :]]
                fixed = np.ones(hlen, bool)           # every header byte but conn and time
                fixed[conn_at:conn_at + 4] = fixed[time_at:time_at + 8] = False
                is_msg = np.all(heads[:, fixed] == buf[int(starts[template]) + 4:][:hlen][fixed],
                                axis=1)
                sel, heads, rest = same[is_msg], heads[is_msg], same[~is_msg]
                cids[sel] = heads[:, conn_at:conn_at + 4].copy().view('<u4').reshape(-1)
                stamp = heads[:, time_at:time_at + 8].copy().view('<u4').reshape(-1, 2)
                times[sel] = stamp[:, 0].astype(np.int64) * 1_000_000_000 + stamp[:, 1]
            for i in rest.tolist():
                message = self._other_record(records, int(starts[i]), int(hlens[i]),
                                             int(dlens[i]))
                if message is not None:
                    cids[i], times[i] = message
        keep = cids >= 0
        offsets = starts + 8 + hlens
        return MessageBatch(cids[keep], times[keep], offsets[keep], dlens[keep], records)

    @staticmethod
    def _first_bad_header(records: bytes, starts: np.ndarray, hlens: np.ndarray):
        """Index of the first record whose header does not parse, or None (one check per size)."""
        checked = {}
        for i, (start, hlen) in enumerate(zip(starts.tolist(), hlens.tolist())):
            head = records[start + 4:start + 4 + hlen]
            if checked.get(hlen) == head[:12]:
                continue
            try:
                header_fields(head)
            except BagError:
                return i
            checked[hlen] = head[:12]
        return None

    def _other_record(self, records: bytes, start: int, hlen: int, dlen: int):
        """Register a connection record; return ``(conn, time)`` of a message record, or None."""
        fields = header_fields(records[start + 4:start + 4 + hlen])
        if fields.get('op') == bytes([OP_MSG_DATA]):
            stamp = fields.get('time', b'')
            if len(stamp) != 8:
                raise BagError('message record without a valid time field')
            sec, nsec = struct.unpack('<II', stamp)
            return _u32(fields, 'conn'), sec * 1_000_000_000 + nsec
        if fields.get('op') == bytes([OP_CONNECTION]):
            data = records[start + 8 + hlen:start + 8 + hlen + dlen]
            ch = _connection(fields, data)
            self.channels[ch.id] = ch


_MAX_PERIOD = 8
_MAX_TEMPLATE_TRIES = 16       # records of one header size examined for a message layout


def _u32_at(buf: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    return buf[offsets[:, None] + np.arange(4)[None, :]].copy().view('<u4').reshape(-1)


def _record_bounds(records: bytes, partial: bool = False) -> tuple:
    """
    Return the start, header length and data length of every record of a chunk.

    Walks the records one by one; once the last records repeat a pattern of 1 to 8 sizes
    (one topic, or topics interleaved at one rate), the rest of the pattern is predicted and
    checked with array operations, and the walk resumes at the first record that breaks it.

    :param partial: stop at a record that overruns the data (a cut-off chunk) instead of
        raising.
    :raises BagError: a record overruns the chunk.
    """
    buf = np.frombuffer(records, np.uint8)
    starts, hlens, dlens = [], [], []
    pos, end, retry = 0, len(records), 16
    unpack = struct.unpack_from
    while pos + 8 <= end:
        if len(starts) >= retry:
            pos, retry = _extend_pattern(buf, pos, starts, hlens, dlens)
            if pos + 8 > end:
                break
        hlen, = unpack('<I', records, pos)
        dlen = unpack('<I', records, pos + 4 + hlen)[0] if pos + 8 + hlen <= end else end
        if pos + 8 + hlen + dlen > end:
            if partial:
                return _arrays(starts, hlens, dlens)
            raise BagError(f'record at byte {pos} of its chunk overruns the chunk')
        starts.append(pos)
        hlens.append(hlen)
        dlens.append(dlen)
        pos += 8 + hlen + dlen
    if pos != end and not partial:
        raise BagError('chunk ends inside a record')
    return _arrays(starts, hlens, dlens)


def _arrays(*lists) -> tuple:
    return tuple(np.array(x, np.int64) for x in lists)


def _extend_pattern(buf: np.ndarray, pos: int, starts: list, hlens: list, dlens: list) -> tuple:
    """Append the records that continue the last records' size pattern; ``(pos, retry)``."""
    retry = len(starts) + 16
    sizes = list(zip(hlens[-2 * _MAX_PERIOD:], dlens[-2 * _MAX_PERIOD:]))
    period = next((p for p in range(1, _MAX_PERIOD + 1)
                   if len(sizes) >= 2 * p and sizes[-p:] == sizes[-2 * p:-p]), None)
    if period is None:
        return pos, retry
    h = np.array(hlens[-period:], np.int64)
    d = np.array(dlens[-period:], np.int64)
    stride = int((8 + h + d).sum())
    periods = (len(buf) - pos) // stride
    if periods < 1:
        return pos, retry
    rel = np.concatenate([[0], np.cumsum(8 + h + d)[:-1]])
    cand = (pos + np.arange(periods, dtype=np.int64)[:, None] * stride + rel[None, :]).ravel()
    hh, dd = np.tile(h, periods), np.tile(d, periods)
    ok = _u32_at(buf, cand) == hh
    ok[ok] &= _u32_at(buf, cand[ok] + 4 + hh[ok]) == dd[ok]
    good = len(ok) if ok.all() else int(np.argmin(ok))
    starts.extend(cand[:good].tolist())
    hlens.extend(hh[:good].tolist())
    dlens.extend(dd[:good].tolist())
    if good:
        pos = int(cand[good - 1] + 8 + hh[good - 1] + dd[good - 1])
    return pos, len(starts) + 16


def _message_layout(header: bytes) -> Optional[tuple]:
    """Byte offsets of the conn and time values in a message-data header, or None."""
    try:
        fields = header_fields(header)
    except BagError:
        return None
    if fields.get('op') != bytes([OP_MSG_DATA]) or len(fields.get('conn', b'')) != 4 or \
            len(fields.get('time', b'')) != 8:
        return None
    offsets, pos = {}, 0
    while pos < len(header):
        n, = struct.unpack_from('<I', header, pos)
        name = header[pos + 4:pos + 4 + n].partition(b'=')[0]
        offsets[name] = pos + 4 + len(name) + 1
        pos += 4 + n
    return offsets[b'conn'], offsets[b'time']


def _serialize(fields: dict, data: bytes) -> bytes:
    """One record's bytes again (for a message record outside a chunk)."""
    header = b''.join(struct.pack('<I', len(k) + 1 + len(v)) + k.encode() + b'=' + v
                      for k, v in fields.items())
    return struct.pack('<I', len(header)) + header + struct.pack('<I', len(data)) + data


# -- the fixed-layout messages -----------------------------------------------------------------
def message_size(frame_id: str, doubles: int) -> int:
    """Return the ROS 1 size of a header + ``doubles`` float64 message."""
    return _HEADER + len(frame_id.encode()) + 8 * doubles


def encode_stamped(stamps_ns: np.ndarray, frame_id: str, values: np.ndarray,
                   seq: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Serialize N header + float64-block messages in ROS 1 form: ``(N, size)`` uint8.

    :param values: ``(N, doubles)`` float64 in field order; ``seq`` defaults to 0, 1, 2, ...
    """
    fid = frame_id.encode()
    stamps_ns = np.asarray(stamps_ns, np.int64)
    values = np.ascontiguousarray(values, '<f8')
    n, doubles = values.shape
    sec, nsec = np.divmod(stamps_ns, 1_000_000_000)
    if np.any(sec < 0) or np.any(sec > np.iinfo(np.uint32).max):
        raise BagError('stamp does not fit ROS 1 time (uint32 seconds)')
    body = _HEADER + len(fid)
    out = np.empty((n, body + 8 * doubles), np.uint8)
    head = np.empty((n, 4), '<u4')
    head[:, 0] = np.arange(n) if seq is None else seq
    head[:, 1] = sec
    head[:, 2] = nsec
    head[:, 3] = len(fid)
    out[:, :_HEADER] = head.view(np.uint8).reshape(n, _HEADER)
    out[:, _HEADER:body] = np.frombuffer(fid, np.uint8)[None, :]
    out[:, body:] = values.view(np.uint8).reshape(n, 8 * doubles)
    return out


def decode_stamped(data: np.ndarray, doubles: int, columns: slice = None) -> tuple:
    """
    Decode an ``(N, size)`` uint8 array of same-size ROS 1 header + float64 messages.

    :returns: ``(stamps_ns int64 (N,), frame_id str, values float64 (N, columns))``.
    :raises BagError: when the bytes do not have that layout or the frame_ids differ.
    """
    data = np.asarray(data, np.uint8)
    n, size = data.shape
    first, stop, _ = (columns or slice(0, doubles)).indices(doubles)
    if n == 0:
        return np.empty(0, np.int64), '', np.empty((0, stop - first))
    if size < _HEADER:
        raise BagError(f'ROS 1 message of {size} bytes is shorter than its header')
    lengths = data[:, 12:16].copy().view('<u4').reshape(-1)
    length = int(lengths[0])
    if _HEADER + length + 8 * doubles != size or np.any(lengths != length):
        raise BagError(f'ROS 1 message of {size} bytes does not match a header with a '
                       f'{length}-byte frame_id and {doubles} float64 fields')
    frame = data[:, _HEADER:_HEADER + length]
    if n > 1 and np.any(frame != frame[:1]):
        raise BagError('messages of one batch have different frame_ids')
    frame_id = bytes(frame[0]).decode('utf-8', 'replace')
    stamp = data[:, 4:12].copy().view('<u4').reshape(n, 2).astype(np.int64)
    body = _HEADER + length
    values = data[:, body + 8 * first:body + 8 * stop].copy().view('<f8').reshape(n, stop - first)
    return stamp[:, 0] * 1_000_000_000 + stamp[:, 1], frame_id, values


def to_cdr_rows(data: np.ndarray, doubles: int) -> np.ndarray:
    """Convert ``(N, size)`` same-layout ROS 1 rows into the ROS 2 CDR rows of :mod:`.cdr`."""
    stamps, frame_id, values = decode_stamped(data, doubles)
    return cdr.encode_stamped(stamps, frame_id, values)


def batch_to_cdr(batch: MessageBatch, channels: dict) -> MessageBatch:
    """
    Return the batch's fixed-layout messages (see :data:`FIXED_LAYOUT`) as ROS 2 CDR.

    Messages of other types are left out (the array readers do not need them); the kept ones
    stay in order. Each group of one type and size is converted at once (a group with mixed
    frame_ids one message at a time) into one block of the new buffer: within a group the
    offsets have a constant stride, so :meth:`MessageBatch.rows` returns a view.
    """
    ids, inverse = np.unique(batch.channel_ids, return_inverse=True)
    per_id = np.array([FIXED_LAYOUT.get(getattr(channels.get(int(c)), 'type', ''), 0)
                       for c in ids], np.int64)
    doubles = per_id[inverse.reshape(-1)] if len(ids) else np.empty(0, np.int64)
    keep = np.flatnonzero(doubles > 0)
    doubles, in_sizes = doubles[keep], batch.sizes[keep]
    offsets, sizes = np.empty(len(keep), np.int64), np.empty(len(keep), np.int64)
    blocks, used = [], 0
    key = doubles * (1 << 32) + in_sizes
    for k in np.unique(key).tolist():
        d, size = divmod(k, 1 << 32)
        pos = np.flatnonzero(key == k)
        mask = np.zeros(len(batch.sizes), bool)
        mask[keep[pos]] = True
        try:
            rows = to_cdr_rows(batch.rows(mask, size), d)
        except BagError:
            rows = np.vstack([to_cdr_rows(np.frombuffer(batch.message(int(i)), np.uint8)[None],
                                          d) for i in keep[pos]])
        width = rows.shape[1]
        offsets[pos] = used + width * np.arange(len(pos), dtype=np.int64)
        sizes[pos] = width
        blocks.append(rows.tobytes())
        used += rows.size
    return MessageBatch(batch.channel_ids[keep], batch.log_times[keep], offsets, sizes,
                        b''.join(blocks))


class Ros1BagReader:
    """
    A ROS 1 bag with the interface of :class:`~.bagio.BagReader` for the array readers.

    Batches carry the fixed-layout types converted to ROS 2 CDR (their channels say ``cdr``),
    so the analysis sees the same arrays as from a rosbag2 bag.
    """

    def __init__(self, path) -> None:
        self.path = Path(path)
        self.scanners = [_CdrView(Ros1Scanner(self.path))]

    @property
    def topics(self) -> dict:
        """Topic -> {'type', 'count', 'metadata'} from the index ({} without one)."""
        return self.scanners[0].scanner.index or {}

    @property
    def metadata(self) -> dict:
        """ROS 1 bags have no metadata records: {}."""
        return {}

    def batches(self) -> Iterator[tuple]:
        """Yield ``(scanner view, CDR batch)`` chunk by chunk."""
        view = self.scanners[0]
        for batch in view.scanner.batches():
            yield view, batch_to_cdr(batch, view.scanner.channels)

    @property
    def damage(self) -> Optional[str]:
        """Return the damage found by the last scan, or None."""
        s = self.scanners[0].scanner
        return f'{s.path.name}: {s.damage}' if s.damage else None

    @property
    def messages_read(self) -> int:
        """Messages read by the last scan (all topics)."""
        return self.scanners[0].scanner.messages_read

    def progress(self) -> float:
        """Fraction of the bytes scanned."""
        s = self.scanners[0].scanner
        return s.bytes_read / s.bytes_total if s.bytes_total else 1.0


class _CdrView:
    """The scanner as the analysis sees it: fixed-layout channels with encoding ``cdr``."""

    def __init__(self, scanner: Ros1Scanner) -> None:
        self.scanner = scanner
        self.path = scanner.path

    @property
    def channels(self) -> dict:
        return {cid: Channel(ch.id, ch.topic, ch.type,
                             'cdr' if ch.type in FIXED_LAYOUT else ch.encoding, ch.metadata)
                for cid, ch in self.scanner.channels.items()}
