"""Reading latctl drive logs (MCAP, see docs/mcap_log.md): topics as numpy columns, CAN export, recovery.

Top-level records are walked here rather than with ``mcap.reader`` because a drive holds millions of
small messages: the library builds a Python object per message and parses every message-index entry,
which costs tens of seconds per driving hour. This walker slices only the messages of the wanted
channels out of each decompressed chunk (``struct.unpack_from``), tolerates a truncated tail (a
writer killed mid-drive) and delegates everything else (record layouts, chunk decompression and CRC
checks, writing) to the ``mcap`` package.

Errors a user can cause (missing file, not MCAP, truncated where a complete file is needed, unknown
topic or field) raise :class:`LogError` with a one-line message.
"""

from __future__ import annotations

import bisect
import io
import json
import mmap
import operator
import os
import struct
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream
from mcap.writer import CompressionType, IndexType, Writer

from dbc import contract_path
from vehicle_io import log_schema as ls

MAGIC = b"\x89MCAP0\r\n"
_HDR = struct.Struct("<BQ")
_HDR_CID = struct.Struct("<BQH")  # record header + the channel id a message record starts with
_HDR_MSG = struct.Struct("<BQHIQQ")  # record header + message header
_U16 = struct.Struct("<H")
_MSG = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_MSG_HEAD = 22


class LogError(Exception):
    """A problem with a log file or a request on it, worded for the user (one line)."""


class TruncatedLogError(LogError):
    pass


class DamagedLogError(LogError):
    """Unreadable records inside the file cost messages (or may have: a file without summary)."""


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_id: int
    schema_name: str
    schema: dict[str, Any] | None
    """The parsed JSON Schema, or None when the schema is not JSON Schema."""


@dataclass
class RawMessages:
    """Messages in file order: parallel lists."""

    channel_id: list[int] = field(default_factory=list)
    sequence: list[int] = field(default_factory=list)
    log_time_ns: list[int] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)


@dataclass(frozen=True)
class Truncation:
    """Where an incomplete file stops being readable."""

    good_bytes: int
    """Offset just past the last complete record."""
    dropped_bytes: int
    """Bytes after it (a partial chunk, usually)."""
    reason: str


@dataclass(frozen=True)
class Damage:
    """An unreadable region inside the file: the walk skipped it and went on at the next readable chunk."""

    offset: int
    """Byte offset of the first unreadable record."""
    length_bytes: int
    """Bytes skipped: up to the next chunk that decompresses with a good CRC (or the data section's end)."""
    reason: str


@dataclass(frozen=True)
class CountMismatch:
    """A channel of which fewer (or more) messages were read than the file's summary statistics count."""

    topic: str
    expected: int
    read: int


_READ_ERRORS = (McapError, struct.error, ValueError, EOFError, zstandard.ZstdError, IndexError)
_FOOTER_BYTES = 9 + 20  # record header + summary_start, summary_offset_start, summary_crc
# how a chunk record's body starts up to its compression name: start, end, size (u64), crc, name length (u32)
_CHUNK_NAME_AT = 9 + 8 + 8 + 8 + 4
_CHUNK_MARKERS = (b"\x04\x00\x00\x00zstd", b"\x03\x00\x00\x00lz4")


def _parse(cls: Any, body: bytes) -> Any:
    return cls.read(ReadDataStream(io.BytesIO(body)))


def _schema_info(schema: Schema | None) -> tuple[str, dict[str, Any] | None]:
    if schema is None:
        return "", None
    parsed = None
    if schema.encoding == ls.SCHEMA_ENCODING:
        try:
            parsed = json.loads(schema.data)
        except ValueError:
            parsed = None
    return schema.name, parsed


def _rollback(out: RawMessages | None, n: int) -> None:
    if out is not None:
        for lst in (out.channel_id, out.sequence, out.log_time_ns, out.data):
            del lst[n:]


class DriveLog:
    """One MCAP file opened for reading.

    ``allow_truncated=False`` (the default) refuses a file without footer (writer killed) with a
    :class:`TruncatedLogError`, and a read that lost messages to a damaged region (fewer messages of
    a topic than the summary's statistics count, or any unreadable region of a file without summary)
    with a :class:`DamagedLogError`; both tell the user to run `latctl log recover` (tools/recover.py).
    ``allow_truncated=True`` reports instead of refusing (``truncation``, ``damage``,
    ``mismatches``, ``complete``): a walk skips an unreadable region and goes on at the next chunk
    that decompresses with a good CRC. A first pass over the file collects channels, metadata and
    attachments (from the summary when there is one); message data is read on request.
    """

    def __init__(self, path: str | os.PathLike[str], *, allow_truncated: bool = False,
                 validate_crcs: bool = False) -> None:
        self.path = Path(path)
        self.validate_crcs = validate_crcs
        self.allow_truncated = allow_truncated
        if not self.path.exists():
            raise LogError(f"{self.path}: no such file")
        if not self.path.is_file():
            raise LogError(f"{self.path}: not a regular file")
        self.size_bytes = self.path.stat().st_size
        with open(self.path, "rb") as f:
            head = f.read(8)
        if not head:
            raise LogError(f"{self.path}: empty file (writer killed before its first write?)")
        if head != MAGIC:
            raise LogError(f"{self.path}: not an MCAP file (bad magic)")
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: list[Attachment] = []
        self.truncation: Truncation | None = None
        self._damage: dict[int, Damage] = {}
        self._mismatches: dict[str, CountMismatch] = {}
        self.message_count = 0
        self.expected_counts: dict[int, int] | None = None
        """Messages per channel id by the summary's statistics (None: no usable summary)."""
        self.read_counts: dict[int, int] | None = None
        """Messages per channel id read by a walk over all channels (None: none yet)."""
        self._schemas: dict[int, Schema] = {}
        self._channel_meta: dict[int, dict[str, str]] = {}
        self._chunk_starts: list[int] = []
        self._chunk_channels: dict[int, frozenset[int]] = {}
        self._data_end = self._read_footer()
        self._scanned = False
        if not self._open_from_summary():
            self._walk(want=set())  # no usable summary: one pass collects channels, metadata, truncation
        self._scanned = True
        if self.truncation is not None and not allow_truncated:
            raise TruncatedLogError(
                f"{self.path}: incomplete MCAP file ({self.truncation.reason}; writer killed?) - "
                f"run `latctl log recover` (tools/recover.py) on it first"
            )
        if self._damage and not allow_truncated:  # without a summary nothing tells what the region held
            raise DamagedLogError(f"{self.path}: damaged MCAP file ({self.damage[0].reason}) - "
                                  f"run `latctl log recover` (tools/recover.py) on it first")

    def _read_footer(self) -> int | None:
        """Where the data section ends by the footer (its DataEnd record), or None without footer."""
        if self.size_bytes < 8 + _FOOTER_BYTES + 8:
            return None
        with open(self.path, "rb") as f:
            f.seek(self.size_bytes - _FOOTER_BYTES - 8)
            tail = f.read(_FOOTER_BYTES + 8)
            op, length, summary_start = struct.unpack_from("<BQQ", tail)
            if tail[-8:] != MAGIC or op != Opcode.FOOTER or length != 20:
                return None
            footer_at = self.size_bytes - _FOOTER_BYTES - 8
            if not 8 <= summary_start <= footer_at:
                return footer_at
            f.seek(max(summary_start - 13, 0))
            op, length = _HDR.unpack(f.read(9))
            return summary_start - 13 if op == Opcode.DATA_END and length == 4 else summary_start

    def _open_from_summary(self) -> bool:
        """Channels, metadata and attachments of a complete file, from its summary (no data pass)."""
        from mcap.reader import SeekingReader

        try:
            with open(self.path, "rb") as f:
                f.seek(-8, io.SEEK_END)
                if f.read(8) != MAGIC:
                    return False
                f.seek(0)
                reader = SeekingReader(f)
                summary = reader.get_summary()
                if summary is None or summary.statistics is None or (
                        summary.statistics.channel_count and not summary.channels):
                    return False
                metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                attachments = list(reader.iter_attachments())
        except (McapError, struct.error, ValueError, EOFError, OSError):
            return False
        for sc in summary.schemas.values():
            self._add_schema(sc)
        for c in summary.channels.values():
            self._add_channel(c)
        self.metadata = metadata
        self.attachments = attachments
        self.message_count = summary.statistics.message_count
        self.expected_counts = dict(summary.statistics.channel_message_counts)
        self._chunk_starts = sorted(ci.chunk_start_offset for ci in summary.chunk_indexes)
        self._chunk_channels = {ci.chunk_start_offset: frozenset(ci.message_index_offsets)
                                for ci in summary.chunk_indexes}
        return True

    # ------------------------------------------------------------------ properties

    @property
    def complete(self) -> bool:
        """Footer present, no unreadable region found and, after a walk, every count as the summary's."""
        return self.truncation is None and not self._damage and not self._mismatches

    @property
    def damage(self) -> list[Damage]:
        """Unreadable regions found so far (a full walk, e.g. :func:`channel_stats`, finds all)."""
        return [self._damage[k] for k in sorted(self._damage)]

    @property
    def mismatches(self) -> list[CountMismatch]:
        """Channels read with another message count than the summary's statistics."""
        return list(self._mismatches.values())

    def problem(self) -> str | None:
        """One line on what is wrong with the file (None: nothing found)."""
        parts = []
        if self.truncation is not None:
            parts.append(f"incomplete: {self.truncation.reason}, {self.truncation.dropped_bytes} trailing bytes "
                         f"unreadable")
        if self._damage:
            d = self.damage
            parts.append(f"damaged: {len(d)} unreadable region(s), {sum(x.length_bytes for x in d)} bytes "
                         f"(first: {d[0].reason})")
        if self._mismatches:
            m = self.mismatches
            exp, got = sum(x.expected for x in m), sum(x.read for x in m)
            parts.append(f"messages read differ from the summary's counts on {len(m)} topic(s): {got} of {exp} ("
                         + ", ".join(f"{x.topic} {x.read} of {x.expected}" for x in m[:3])
                         + (", ..." if len(m) > 3 else "") + ")")
        return "; ".join(parts) or None

    def verify(self) -> bool:
        """Walk every message (headers only) once; afterwards ``complete`` covers the whole file.
        Never raises for damage: it is what this answers."""
        if self.read_counts is None:
            self._walk(None, _HeadersOnly(RawMessages()), refuse=False)
        return self.complete

    @property
    def topics(self) -> list[str]:
        return [c.topic for c in self.channels.values()]

    def channel(self, topic: str) -> ChannelInfo:
        for c in self.channels.values():
            if c.topic == topic:
                return c
        raise LogError(f"{self.path}: no topic {topic!r} (topics: {', '.join(sorted(self.topics))})")

    def run_info(self) -> dict[str, str]:
        return dict(self.metadata.get(ls.METADATA_RUN, {}))

    def attachment(self, name: str) -> bytes | None:
        for a in self.attachments:
            if a.name == name:
                return a.data
        return None

    def dbc_text(self) -> str | None:
        """The DBC attached by the logger, if any."""
        for a in self.attachments:
            if a.media_type == ls.DBC_MEDIA_TYPE:
                return a.data.decode()
        return None

    # ------------------------------------------------------------------ the walker

    def _walk(self, want: set[int] | None, out: RawMessages | None = None, refuse: bool | None = None) -> None:
        """Walk the file, appending the messages of channels ``want`` (None: all) to ``out``.

        The first walk (from ``__init__``, only without a usable summary) also collects channels,
        metadata, attachments and the truncation. Later walks for some channels use the message
        indexes that follow each chunk (jump to the wanted messages, skip chunks without them) when
        the summary's chunk index agrees with them, else they scan the chunk. An unreadable record
        is recorded as damage and skipped up to the next readable chunk (:meth:`_resync`); after a
        walk the counts read are compared with the summary's (:meth:`_check_counts`; ``refuse``:
        raise on lost messages, default unless ``allow_truncated``).
        """
        first = not self._scanned
        indexed = bool(want) and not first and self.expected_counts is not None
        n_before = len(out.channel_id) if out is not None else 0
        damage_before = len(self._damage)
        size, count, pos = self.size_bytes, 0, 8
        with open(self.path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            size = min(size, len(mm))
            while True:
                if pos + 9 > size:
                    self._unreadable_tail(pos, "no footer", first)
                    break
                op, length = _HDR.unpack_from(mm, pos)
                end = pos + 9 + length
                if op not in _OPS:
                    reason = f"unknown record (opcode {op}) at byte {pos}"
                elif end > size:
                    reason = f"{Opcode(op).name} record cut short at byte {pos}"
                else:
                    try:
                        end, n = self._record(mm, op, pos, end, size, want, out, indexed, first)
                        count += n
                        if end < 0:  # the footer
                            break
                        pos = end
                        continue
                    except _READ_ERRORS as exc:
                        what = "corrupt chunk" if op == Opcode.CHUNK else f"bad {Opcode(op).name} record"
                        reason = f"{what} at byte {pos}: {exc}"
                nxt = self._resync(mm, pos + 1, size)
                if nxt is None:
                    self._unreadable_tail(pos, reason, first)
                    break
                self._damage.setdefault(pos, Damage(pos, nxt - pos, reason))
                pos = nxt
        if first:
            self.message_count = count
        elif out is not None:
            self._check_counts(want, out.channel_id[n_before:], len(self._damage) > damage_before,
                               not self.allow_truncated if refuse is None else refuse)

    def _record(self, mm: mmap.mmap, op: int, pos: int, end: int, size: int, want: set[int] | None,
                out: RawMessages | None, indexed: bool, first: bool) -> tuple[int, int]:
        """One top-level record at ``pos``: (where the next one starts or -1 after the footer, messages)."""
        if op == Opcode.CHUNK:
            body_end = end
            idx: dict[int, bytes] = {}
            if indexed:  # the message indexes that follow the chunk
                while end + 9 <= size and mm[end] == Opcode.MESSAGE_INDEX:
                    _, n = _HDR.unpack_from(mm, end)
                    if end + 9 + n > size or n < 2:
                        break
                    idx[_U16.unpack_from(mm, end + 9)[0]] = mm[end + 9 : end + 9 + n]
                    end += 9 + n
            chunk = _parse(Chunk, mm[pos + 9 : body_end])
            expect = self._chunk_channels.get(pos)
            if idx and want is not None and (expect is None or idx.keys() == expect):  # idx implies want
                try:
                    self._indexed_chunk(chunk, idx, want, out)
                    return end, 0
                except _READ_ERRORS:
                    pass  # a damaged index: the scan below reads the chunk itself
            return end, self._chunk(chunk, want, out)
        if op in _SKIP:
            return end, 0
        body = mm[pos + 9 : end]
        if op == Opcode.MESSAGE:
            return end, self._message(body, want, out)
        if op == Opcode.SCHEMA:
            self._add_schema(_parse(Schema, body))
        elif op == Opcode.CHANNEL:
            self._add_channel(_parse(Channel, body))
        elif op == Opcode.METADATA and first:
            m = _parse(Metadata, body)
            self.metadata[m.name] = dict(m.metadata)
        elif op == Opcode.ATTACHMENT and first:
            self.attachments.append(_parse(Attachment, body))
        elif op == Opcode.FOOTER:
            _parse(Footer, body)
            if mm[end : end + 8] != MAGIC and first:
                self.truncation = Truncation(pos, self.size_bytes - pos, "footer without magic")
            return -1, 0
        return end, 0

    def _unreadable_tail(self, pos: int, reason: str, first: bool) -> None:
        """Nothing readable from ``pos`` to the end: the truncation (first pass) or, past a file's
        known truncation, nothing new; else damage up to the end."""
        if first:
            self.truncation = Truncation(pos, self.size_bytes - pos, reason)
        elif self.truncation is None or pos < self.truncation.good_bytes:
            self._damage.setdefault(pos, Damage(pos, self.size_bytes - pos, reason))

    def _resync(self, mm: mmap.mmap, start: int, size: int) -> int | None:
        """The first place at or after ``start`` where reading can go on: a chunk (by the summary's
        chunk index or found by its header's compression name) that decompresses with a good CRC,
        or the data section's end named by the footer. None: nothing readable follows."""
        known = self._chunk_starts[bisect.bisect_left(self._chunk_starts, start):]
        scanned = self._scan_chunk(mm, start, size)
        data_end = self._data_end if self._data_end is not None and self._data_end >= start else None
        k = 0
        while True:
            options = [c for c in (known[k] if k < len(known) else None, scanned, data_end) if c is not None]
            if not options:
                return None
            c = min(options)
            if c == data_end or self._chunk_readable(mm, c, size, need_crc=c != (known[k] if k < len(known) else None)):
                return c
            if k < len(known) and known[k] == c:
                k += 1
            if scanned == c:
                scanned = self._scan_chunk(mm, c + 1, size)

    @staticmethod
    def _scan_chunk(mm: mmap.mmap, start: int, size: int) -> int | None:
        """Offset of the next record at or after ``start`` that looks like a zstd or lz4 chunk."""
        best = None
        for marker in _CHUNK_MARKERS:
            p = mm.find(marker, start + _CHUNK_NAME_AT, size)
            while p != -1 and mm[p - _CHUNK_NAME_AT] != Opcode.CHUNK:
                p = mm.find(marker, p + 1, size)
            if p != -1 and (best is None or p - _CHUNK_NAME_AT < best):
                best = p - _CHUNK_NAME_AT
        return best

    @staticmethod
    def _chunk_readable(mm: mmap.mmap, at: int, size: int, need_crc: bool) -> bool:
        """A chunk record at ``at`` that decompresses with a good CRC (``need_crc=False``: or none)."""
        if at + 9 > size:
            return False
        op, length = _HDR.unpack_from(mm, at)
        if op != Opcode.CHUNK or at + 9 + length > size:
            return False
        try:
            chunk = _parse(Chunk, mm[at + 9 : at + 9 + length])
            if need_crc and chunk.uncompressed_crc == 0:
                return False  # a chance match of the compression name: nothing to prove it a chunk
            get_chunk_data_stream(chunk, validate_crc=True)
            return True
        except _READ_ERRORS:
            return False

    def _check_counts(self, want: set[int] | None, read_ids: list[int], damaged: bool, refuse: bool) -> None:
        """Messages read per channel against the summary's statistics: a mismatch is recorded and,
        with ``refuse``, a :class:`DamagedLogError`. Without a summary any damage this walk met is
        one (nothing says what it held)."""
        got = np.bincount(np.asarray(read_ids, dtype=np.int64), minlength=1) if read_ids else np.zeros(1, np.int64)
        read = {cid: int(got[cid]) if cid < got.size else 0 for cid in self.channels}
        if want is None:
            self.read_counts = read
        lost = []
        if self.expected_counts is not None:
            for cid in sorted(self.channels if want is None else want):
                exp = int(self.expected_counts.get(cid, 0))
                if read.get(cid, 0) != exp:
                    topic = self.channels[cid].topic
                    lost.append(self._mismatches.setdefault(topic, CountMismatch(topic, exp, read.get(cid, 0))))
        if not refuse or not (lost or (damaged and self.expected_counts is None)):
            return
        what = self.damage[0].reason if self._damage else "no unreadable record found"
        counts = ", ".join(f"{m.topic} {m.read} of {m.expected}" for m in lost[:3])
        raise DamagedLogError(f"{self.path}: damaged MCAP file ({what}"
                              + (f"; messages read/in the summary: {counts}" if counts else "")
                              + ") - run `latctl log recover` (tools/recover.py) on it first")

    def _indexed_chunk(self, chunk: Chunk, indexes: dict[int, bytes], want: set[int],
                       out: RawMessages | None) -> None:
        """The wanted messages of one chunk through its message indexes (records: u64 time, u64 offset).
        Appends nothing when an index does not point at messages of its channel."""
        wanted = [c for c in want if c in indexes]
        if not wanted or out is None:
            return  # none of the wanted channels in this chunk: not even decompressed
        offsets = [np.frombuffer(indexes[c], dtype="<u8", offset=6)[1::2] for c in wanted]
        owner = np.concatenate([np.full(o.size, c, dtype=np.int64) for c, o in zip(wanted, offsets, strict=True)])
        offs = np.concatenate(offsets)
        order = np.argsort(offs, kind="stable")
        offs, owner = offs[order], owner[order]
        if offs.size > 1 and not np.all(offs[1:] > offs[:-1]):
            raise ValueError("message indexes point twice at one offset")
        stream, n = get_chunk_data_stream(chunk, validate_crc=self.validate_crcs)
        data = stream.read(n)
        unpack = _HDR_MSG.unpack_from
        rows = []
        for o, c in zip(offs.tolist(), owner.tolist(), strict=True):
            if o + _HDR_MSG.size > n:
                raise ValueError(f"message index points past the chunk (offset {o})")
            op, length, cid, seq, lt, _ = unpack(data, o)
            if op != Opcode.MESSAGE or o + 9 + length > n or cid != c:
                raise ValueError(f"message index of channel {c} points at no message of it (offset {o})")
            rows.append((cid, seq, lt, data[o + 9 + _MSG_HEAD : o + 9 + length]))
        for cid, seq, lt, d in rows:
            out.channel_id.append(cid)
            out.sequence.append(seq)
            out.log_time_ns.append(lt)
            out.data.append(d)

    def _add_schema(self, s: Schema) -> None:
        self._schemas[s.id] = s

    def _add_channel(self, c: Channel) -> None:
        if c.id in self.channels:
            return
        name, parsed = _schema_info(self._schemas.get(c.schema_id))
        self.channels[c.id] = ChannelInfo(c.id, c.topic, c.message_encoding, c.schema_id, name, parsed)
        self._channel_meta[c.id] = dict(c.metadata)

    def _message(self, body: bytes, want: set[int] | None, out: RawMessages | None) -> int:
        cid, seq, lt, _ = _MSG.unpack_from(body, 0)
        if out is not None and (want is None or cid in want):
            out.channel_id.append(cid)
            out.sequence.append(seq)
            out.log_time_ns.append(lt)
            out.data.append(body[_MSG_HEAD:])
        return 1

    def _chunk(self, chunk: Chunk, want: set[int] | None, out: RawMessages | None) -> int:
        """Scan one chunk's records; a chunk that does not parse appends nothing (rolled back)."""
        n_before = len(out.channel_id) if out is not None else 0
        try:
            return self._scan(chunk, want, out)
        except _READ_ERRORS:
            _rollback(out, n_before)
            raise

    def _scan(self, chunk: Chunk, want: set[int] | None, out: RawMessages | None) -> int:
        stream, n = get_chunk_data_stream(chunk, validate_crc=self.validate_crcs)
        data = stream.read(n) + b"\0\0"  # padding: the header unpack below peeks 2 bytes past a record
        pos, count = 0, 0
        unpack_hdr, unpack_msg = _HDR_CID.unpack_from, _MSG.unpack_from
        while pos < n:
            op, length, cid = unpack_hdr(data, pos)  # cid is only meaningful for messages
            start = pos + 9
            pos = start + length
            if op == 5:  # Opcode.MESSAGE, hot path
                count += 1
                if out is not None and (want is None or cid in want):
                    cid, seq, lt, _ = unpack_msg(data, start)
                    out.channel_id.append(cid)
                    out.sequence.append(seq)
                    out.log_time_ns.append(lt)
                    out.data.append(data[start + _MSG_HEAD : pos])
            elif op == Opcode.SCHEMA:
                self._add_schema(_parse(Schema, data[start:pos]))
            elif op == Opcode.CHANNEL:
                self._add_channel(_parse(Channel, data[start:pos]))
        if pos != n:
            raise ValueError("chunk records overrun the chunk")
        return count

    def raw(self, topics: Iterable[str] | None = None) -> RawMessages:
        """Messages of ``topics`` (all when None) in file order, data undecoded."""
        want = None if topics is None else {self.channel(t).id for t in topics}
        out = RawMessages()
        self._walk(want, out)
        return out

    # ------------------------------------------------------------------ JSON topics

    def messages(self, topic: str) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """(log_time_ns (M,), sequence (M,), decoded JSON dicts), sorted by log time."""
        raw = self.raw([topic])
        t = np.asarray(raw.log_time_ns, dtype=np.int64)
        seq = np.asarray(raw.sequence, dtype=np.int64)
        rows = _loads_many(raw.data, topic)
        order = np.argsort(t, kind="stable")
        if np.any(order[1:] < order[:-1]):
            rows = [rows[i] for i in order]
            t, seq = t[order], seq[order]
        return t, seq, rows

    def columns(self, topic: str, fields: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """A JSON topic as numpy columns sorted by log time: ``log_time_ns``, ``sequence`` and the
        message fields (nested objects flattened with dots, e.g. ``pose.position.x``).

        Numbers -> float64 (null -> NaN), integers -> int64 (float64 if any null), booleans -> bool,
        anything else -> object. ``fields`` restricts and orders the fields (unknown -> LogError).
        """
        info = self.channel(topic)
        t, seq, rows = self.messages(topic)
        cols = rows_to_columns(rows, ls.schema_field_types(info.schema), fields, topic)
        return {"log_time_ns": t, "sequence": seq, **cols}


_OPS = {int(o) for o in Opcode}
_SKIP = {Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
         Opcode.STATISTICS, Opcode.SUMMARY_OFFSET, Opcode.DATA_END, Opcode.HEADER}


def _loads_many(datas: list[bytes], topic: str) -> list[dict[str, Any]]:
    if not datas:
        return []
    try:
        return json.loads(b"[" + b",".join(datas) + b"]")  # one C call instead of one per message
    except ValueError as exc:
        raise LogError(f"topic {topic}: messages are not JSON ({exc})") from None


def _flatten(d: dict[str, Any], prefix: str, out: dict[str, Any]) -> None:
    for k, v in d.items():
        if isinstance(v, dict):
            _flatten(v, f"{prefix}{k}.", out)
        else:
            out[prefix + k] = v


def _column(values: list[Any], kind: str | None) -> np.ndarray:
    """One column: the schema's ``kind`` if the values agree with it, else inferred, else objects."""
    types = set(map(type, values))
    has_none = type(None) in types
    types.discard(type(None))
    if kind is None:  # not in the schema: infer
        kind = ("boolean" if types == {bool} else "integer" if types == {int}
                else "number" if types and types <= {int, float} else "other")
    if kind == "integer" and types == {int} and not has_none:
        return np.array(values, dtype=np.int64)
    if kind in ("integer", "number") and types <= {int, float}:
        return np.array(values, dtype=float)  # None -> nan
    if kind == "boolean" and types == {bool} and not has_none:
        return np.array(values, dtype=bool)
    out = np.empty(len(values), dtype=object)
    out[:] = values
    return out


def rows_to_columns(rows: list[dict[str, Any]], types: dict[str, str], fields: Sequence[str] | None,
                    topic: str = "") -> dict[str, np.ndarray]:
    if rows and any(isinstance(v, dict) for v in rows[0].values()):
        flat = []
        for r in rows:
            o: dict[str, Any] = {}
            _flatten(r, "", o)
            flat.append(o)
        rows = flat
    names = list(dict.fromkeys(k for r in rows[:1] for k in r)) if rows else list(types)
    extra = set().union(*rows) - set(names) if rows else set()
    names += sorted(extra)
    if fields is not None:
        missing = [f for f in fields if f not in names]
        if missing:
            raise LogError(f"topic {topic}: no field {', '.join(missing)} (fields: {', '.join(names)})")
        names = list(fields)
    if not names:
        return {}
    try:  # every row has every field (the usual case): transpose at C speed
        get = operator.itemgetter(*names)
        values = list(zip(*map(get, rows), strict=True)) if len(names) > 1 else [list(map(get, rows))]
    except KeyError:
        values = [[r.get(n) for r in rows] for n in names]
    if not rows:
        values = [[] for _ in names]
    return {n: _column(list(v), types.get(n)) for n, v in zip(names, values, strict=True)}


# ---------------------------------------------------------------------- summaries


@dataclass(frozen=True)
class ChannelStats:
    topic: str
    schema_name: str
    count: int
    first_ns: int | None
    last_ns: int | None
    rate_hz: float
    """(count - 1) / duration."""
    median_period_s: float
    max_gap_s: float
    gaps: int
    """Intervals longer than 3 median periods (and longer than 50 ms)."""
    dropped: int
    """Messages dropped: the logger's closing count, else the gaps in the sequence numbers."""

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_ns is None or self.last_ns is None else (self.last_ns - self.first_ns) / 1e9


def channel_stats(log: DriveLog) -> list[ChannelStats]:
    raw = RawMessages()
    log._walk(None, _HeadersOnly(raw))
    try:
        closing = json.loads(log.metadata.get(ls.METADATA_LOG_STATS, {}).get("dropped_by_topic", "{}"))
    except ValueError:
        closing = {}
    cid = np.asarray(raw.channel_id, dtype=np.int64)
    seq = np.asarray(raw.sequence, dtype=np.int64)
    t = np.asarray(raw.log_time_ns, dtype=np.int64)
    out = []
    for c in log.channels.values():
        m = cid == c.id
        n = int(m.sum())
        if n == 0:
            out.append(ChannelStats(c.topic, c.schema_name, 0, None, None, 0.0, 0.0, 0.0, 0,
                                    int(closing.get(c.topic, 0))))
            continue
        tc = np.sort(t[m])
        sc = np.unique(seq[m])
        dt = np.diff(tc) / 1e9
        med = float(np.median(dt)) if dt.size else 0.0
        dur = (tc[-1] - tc[0]) / 1e9
        gaps = int(np.sum(dt > max(3 * med, 0.05))) if dt.size else 0
        out.append(ChannelStats(
            c.topic, c.schema_name, n, int(tc[0]), int(tc[-1]),
            float((n - 1) / dur) if dur > 0 else 0.0, med, float(dt.max()) if dt.size else 0.0, gaps,
            # the logger's closing count also covers drops at the start and end, which leave no gap
            max(int(sc[-1] - sc[0] + 1 - sc.size), int(closing.get(c.topic, 0))),
        ))
    return out


class _HeadersOnly(RawMessages):
    """A RawMessages sink whose ``data`` list discards payloads (summaries need headers only)."""

    def __init__(self, target: RawMessages) -> None:
        self.channel_id = target.channel_id
        self.sequence = target.sequence
        self.log_time_ns = target.log_time_ns
        self.data = _NullList()


class _NullList(list):
    def append(self, _: object) -> None:
        pass


# ---------------------------------------------------------------------- alignment and tables


def align_previous(base_t_ns: np.ndarray, t_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Sample ``values`` (at sorted ``t_ns``) at ``base_t_ns``: latest sample at or before each base
    time; before the first sample -> NaN (floats), False (bools -> promoted to object None), None."""
    idx = np.searchsorted(t_ns, base_t_ns, side="right") - 1
    ok = idx >= 0
    safe = np.where(ok, idx, 0)
    if values.size == 0:
        out = np.empty(base_t_ns.shape, dtype=object)
        out[:] = None
        return out
    picked = values[safe]
    if ok.all():
        return picked
    if picked.dtype.kind == "f":
        picked = picked.copy()
        picked[~ok] = np.nan
        return picked
    if picked.dtype.kind in "iu":
        picked = picked.astype(float)
        picked[~ok] = np.nan
        return picked
    picked = picked.astype(object)
    picked[~ok] = None
    return picked


def parse_field_spec(topics: Sequence[str], spec: Sequence[str]) -> dict[str, list[str] | None]:
    """``--fields`` entries: ``TOPIC:FIELD`` or a bare ``FIELD`` of the first topic."""
    out: dict[str, list[str] | None] = {t: None for t in topics}
    for item in spec:
        topic, sep, name = item.rpartition(":")
        topic = topic if sep else topics[0]
        if topic not in out:
            raise LogError(f"--fields {item!r}: topic {topic} is not among --topic {', '.join(topics)}")
        out[topic] = (out[topic] or []) + [name]
    return out


def aligned_table(log: DriveLog, fields_by_topic: dict[str, list[str] | None],
                  align: str | None = None) -> dict[str, np.ndarray]:
    """One table of several topics: rows at the messages of ``align`` (default the first topic), the
    other topics sampled nearest-previous. Columns ``log_time_ns``, then ``field`` (single topic) or
    ``topic:field``."""
    topics = list(fields_by_topic)
    base = align or topics[0]
    cols = {t: log.columns(t, f) for t, f in fields_by_topic.items()}
    if base not in cols:
        cols[base] = log.columns(base, [])
    base_t = cols[base]["log_time_ns"]
    out: dict[str, np.ndarray] = {"log_time_ns": base_t}
    single = len(topics) == 1
    for t in topics:
        c = cols[t]
        fields = fields_by_topic[t]
        keep = [k for k in c if k not in ("log_time_ns", "sequence")] if fields is None else fields
        for k in keep:
            v = c[k] if t == base else align_previous(base_t, c["log_time_ns"], c[k])
            out[k if single else f"{t}:{k}"] = v
    return out


def write_csv(table: dict[str, np.ndarray], out: TextIO | str | os.PathLike[str]) -> None:
    """CSV with a header; floats as ``repr`` (exact round trip), NaN and None as empty cells,
    lists and dicts as JSON. Cells are formatted a column at a time (C-level ``map``)."""
    cols = [_cell_strings(v) for v in table.values()]
    header = ",".join(_quote(str(k)) for k in table)
    body = "\n".join(map(",".join, zip(*cols, strict=True)))
    text = header + "\n" + (body + "\n" if body else "")
    if isinstance(out, (str, os.PathLike)):
        with open(out, "w", newline="") as f:
            f.write(text)
    else:
        out.write(text)


def _quote(s: str) -> str:
    return '"' + s.replace('"', '""') + '"' if any(c in s for c in ',"\r\n') else s


def _cell_strings(v: np.ndarray) -> list[str]:
    if v.dtype == object:
        return ["" if x is None else _quote(json.dumps(x) if isinstance(x, (list, dict)) else str(x)) for x in v]
    cells = list(map(repr if v.dtype.kind == "f" else str, v.tolist()))
    if v.dtype.kind == "f":
        for i in np.flatnonzero(np.isnan(v)).tolist():
            cells[i] = ""
    return cells


def write_parquet(table: dict[str, np.ndarray], path: str | os.PathLike[str]) -> None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise LogError("Parquet output needs pyarrow, which is not installed (pip install pyarrow)") from None
    arrays = {}
    for k, v in table.items():
        arrays[k] = pa.array([None if x is None else (json.dumps(x) if isinstance(x, (list, dict)) else x)
                              for x in v]) if v.dtype == object else pa.array(v)
    pq.write_table(pa.table(arrays), str(path))


# ---------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class ReferencePath:
    latitude_deg: np.ndarray
    longitude_deg: np.ndarray
    enu_origin: tuple[float, float, float] | None
    """(lat_deg, lon_deg, alt_m) of the local frame of /pose, when the logger knew it."""


def reference_path(log: DriveLog) -> ReferencePath | None:
    """The first LineString of the last ``/path/reference`` GeoJSON message, or None."""
    if ls.TOPIC_REFERENCE_PATH not in log.topics:
        return None
    _, _, rows = log.messages(ls.TOPIC_REFERENCE_PATH)
    for row in reversed(rows):
        try:
            doc = json.loads(row["geojson"])
        except (KeyError, TypeError, ValueError):
            continue
        feats = doc.get("features", [doc]) if doc.get("type") == "FeatureCollection" else [doc]
        for f in feats:
            geom = f.get("geometry", f)
            if geom.get("type") == "LineString" and len(geom.get("coordinates", [])) >= 2:
                xy = np.asarray(geom["coordinates"], dtype=float)
                o = (f.get("properties") or {}).get("enu_origin")
                origin = (o["latitude"], o["longitude"], o["altitude"]) if o else None
                return ReferencePath(xy[:, 1], xy[:, 0], origin)
    return None


def driven_track_enu(log: DriveLog, origin: tuple[float, float, float] | None
                     ) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float] | None]:
    """Driven track (x_m, y_m) in ENU: ``/pose`` if logged, else ``/gnss/fix`` projected on
    ``origin`` (default: the first fix). Returns the origin used for the projection (None: /pose)."""
    topics = log.topics
    if ls.TOPIC_POSE in topics:
        c = log.columns(ls.TOPIC_POSE)
        if c["log_time_ns"].size:
            return c["pose.position.x"], c["pose.position.y"], None
    if ls.TOPIC_FIX in topics:
        x, y, origin = fixes_enu(log, origin)
        if x.size:
            return x, y, origin
    return np.zeros(0), np.zeros(0), None


def fixes_enu(log: DriveLog, origin: tuple[float, float, float] | None = None
              ) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float] | None]:
    """``/gnss/fix`` in ENU (x_m, y_m) at ``origin`` (default: the first fix; None when there is none)."""
    import pymap3d

    c = log.columns(ls.TOPIC_FIX, ["latitude", "longitude", "altitude"])
    if not c["latitude"].size:
        return np.zeros(0), np.zeros(0), None
    if origin is None:
        origin = (float(c["latitude"][0]), float(c["longitude"][0]), float(c["altitude"][0]))
    x, y, _ = pymap3d.geodetic2enu(c["latitude"], c["longitude"], c["altitude"], *origin)
    return np.asarray(x), np.asarray(y), origin


# ---------------------------------------------------------------------- CAN


@dataclass(frozen=True)
class CanFrames:
    """Raw CAN frames of ``/can/raw`` sorted by time (parallel arrays)."""

    t_ns: np.ndarray
    bus: np.ndarray
    id: np.ndarray
    is_extended: np.ndarray
    direction: np.ndarray
    dlc: np.ndarray
    data: list[bytes]
    is_remote: np.ndarray
    is_error: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def select(self, mask: np.ndarray) -> CanFrames:
        idx = np.flatnonzero(mask)
        return CanFrames(self.t_ns[idx], self.bus[idx], self.id[idx], self.is_extended[idx],
                         self.direction[idx], self.dlc[idx], [self.data[i] for i in idx],
                         self.is_remote[idx], self.is_error[idx])


def can_frames(log: DriveLog) -> CanFrames:
    c = log.columns(ls.TOPIC_CAN_RAW)
    n = c["log_time_ns"].size

    def _flag(name: str) -> np.ndarray:
        v = c.get(name)
        return np.zeros(n, dtype=bool) if v is None else np.array([x is True for x in v], dtype=bool)

    data = [bytes.fromhex(h) for h in c["data"]] if n else []
    return CanFrames(c["timestamp_ns"] if n else np.zeros(0, np.int64), c.get("bus", np.empty(0, object)),
                     c["id"] if n else np.zeros(0, np.int64),
                     c["is_extended"] if n else np.zeros(0, bool), c.get("direction", np.empty(0, object)),
                     c["dlc"] if n else np.zeros(0, np.int64), data, _flag("is_remote_frame"),
                     _flag("is_error_frame"))


def iter_can_messages(frames: CanFrames) -> Iterator[Any]:
    """python-can Messages (timestamp in s) of the frames."""
    import can

    for i in range(len(frames)):
        yield can.Message(
            timestamp=int(frames.t_ns[i]) / 1e9,
            arbitration_id=int(frames.id[i]),
            is_extended_id=bool(frames.is_extended[i]),
            is_remote_frame=bool(frames.is_remote[i]),
            is_error_frame=bool(frames.is_error[i]),
            dlc=int(frames.dlc[i]),
            data=frames.data[i],
            channel=str(frames.bus[i]),
            is_rx=frames.direction[i] != "tx",
            check=False,
        )


CAN_EXPORT_SUFFIXES = (".log", ".asc", ".blf")


def export_can(frames: CanFrames, path: str | os.PathLike[str] | TextIO) -> int:
    """Write frames as candump ``.log``, Vector ``.asc`` or ``.blf`` (by suffix) with python-can; a
    text stream (e.g. ``sys.stdout``) gets candump ``.log`` lines."""
    import can

    if isinstance(path, (str, os.PathLike)):
        suffix = Path(path).suffix.lower()
        if suffix not in CAN_EXPORT_SUFFIXES:
            raise LogError(f"{path}: unsupported CAN log format {suffix or '(none)'}; "
                           f"use one of {', '.join(CAN_EXPORT_SUFFIXES)}")
        writer = can.Logger(str(path))
    else:
        writer = can.CanutilsLogWriter(path)
    try:
        for msg in iter_can_messages(frames):
            writer.on_message_received(msg)
    finally:
        writer.stop()
    return len(frames)


DEFAULT_DBC = contract_path()  # dbc/latctl.dbc, in the checkout or as installed package data


def load_dbc(path: str | os.PathLike[str] | None = None, log: DriveLog | None = None) -> Any:
    """The DBC at ``path`` (default dbc/latctl.dbc), or with ``log`` and no path the one attached to it."""
    import cantools

    try:
        if path is None and log is not None:
            text = log.dbc_text()
            if text is None:
                raise LogError(f"{log.path}: no DBC attached")
            return cantools.database.load_string(text, database_format="dbc")
        path = DEFAULT_DBC if path is None else path
        return cantools.database.load_file(str(path))
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise LogError(f"cannot load DBC {path}: {str(exc).splitlines()[0]}") from None


def decode_frames(frames: CanFrames, db: Any, message: str | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Frames decoded with the DBC: message name -> columns t_ns, direction and one per signal.

    Frames whose id is not in the DBC, remote/error frames and frames that do not decode are skipped.
    """
    by_key = {(m.frame_id, bool(m.is_extended_frame)): m for m in db.messages}
    if message is not None and message not in {m.name for m in db.messages}:
        raise LogError(f"DBC has no message {message!r}")
    rows: dict[str, tuple[list[int], list[str], list[dict[str, Any]]]] = {}
    for i in range(len(frames)):
        if frames.is_remote[i] or frames.is_error[i]:
            continue
        m = by_key.get((int(frames.id[i]), bool(frames.is_extended[i])))
        if m is None or (message is not None and m.name != message):
            continue
        try:
            sig = m.decode(frames.data[i], decode_choices=False)
        except Exception:  # noqa: BLE001  (cantools raises several types for malformed payloads)
            continue
        r = rows.setdefault(m.name, ([], [], []))
        r[0].append(int(frames.t_ns[i]))
        r[1].append(str(frames.direction[i]))
        r[2].append(sig)
    out = {}
    for name, (t, d, sigs) in rows.items():
        cols = rows_to_columns(sigs, {}, None, name)
        out[name] = {"t_ns": np.asarray(t, dtype=np.int64), "direction": np.asarray(d, dtype=object), **cols}
    return out


# ---------------------------------------------------------------------- recovery


@dataclass(frozen=True)
class RecoveryReport:
    source_complete: bool
    messages: int
    messages_by_topic: dict[str, int]
    last_log_time_ns: int | None
    """Log time of the last message kept."""
    dropped_bytes: int
    """Unreadable trailing bytes (the truncation)."""
    reason: str
    """Why the tail is unreadable ('' for a file with footer)."""
    damage: list[Damage] = field(default_factory=list)
    """Unreadable regions inside the file, skipped (each up to the next readable chunk)."""
    lost_by_topic: dict[str, int] = field(default_factory=dict)
    """Messages lost per topic: the summary's count minus those kept when the source has a summary
    (``lost_exact``), else the missing sequence numbers between the first and last kept (a lower
    bound: losses at either end leave no gap; it includes what the logger itself dropped)."""
    lost_exact: bool = False
    orphaned: int = 0
    """Messages read from intact chunks whose channel's definition stood in a lost region of a file
    without summary (a writer records a channel once, where it is first used): their topic and
    schema are unknown, so they cannot be rewritten."""


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> RecoveryReport:
    """Rewrite a truncated or damaged log into a complete, indexed file with every readable record.

    Chunks are read with their CRCs checked; a chunk that does not decompress or fails its CRC, and
    any unreadable record, is skipped and the walk goes on at the next readable chunk, so one bad
    chunk costs its own messages only."""
    if Path(src).resolve() == Path(dst).resolve():
        raise LogError("recover: the output must be a different file than the input")
    log = DriveLog(src, allow_truncated=True, validate_crcs=True)
    raw = log.raw()
    counts: dict[str, int] = {}
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        w.start(profile=ls.PROFILE, library="latctl recover")
        schema_ids: dict[int, int] = {}
        chan_ids: dict[int, int] = {}
        for cid, c in log.channels.items():
            s = log._schemas.get(c.schema_id)
            sid = 0
            if s is not None:
                if s.id not in schema_ids:
                    schema_ids[s.id] = w.register_schema(s.name, s.encoding, s.data)
                sid = schema_ids[s.id]
            chan_ids[cid] = w.register_channel(c.topic, c.message_encoding, sid, log._channel_meta[cid])
        for name, md in log.metadata.items():
            w.add_metadata(name, md)
        for a in log.attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        orphaned = 0
        for cid, seq, t, d in zip(raw.channel_id, raw.sequence, raw.log_time_ns, raw.data, strict=True):
            if cid not in chan_ids:
                orphaned += 1
                continue
            w.add_message(chan_ids[cid], t, d, t, seq)
            topic = log.channels[cid].topic
            counts[topic] = counts.get(topic, 0) + 1
        w.finish()
    tr = log.truncation
    return RecoveryReport(
        source_complete=log.complete,
        messages=len(raw.data) - orphaned,
        messages_by_topic=counts,
        last_log_time_ns=max(raw.log_time_ns) if raw.log_time_ns else None,
        dropped_bytes=0 if tr is None else tr.dropped_bytes,
        reason="" if tr is None else tr.reason,
        damage=log.damage,
        lost_by_topic=_lost_by_topic(log, raw),
        lost_exact=log.expected_counts is not None,
        orphaned=orphaned,
    )


def _lost_by_topic(log: DriveLog, raw: RawMessages) -> dict[str, int]:
    """Topics with lost messages (see RecoveryReport.lost_by_topic)."""
    if log.expected_counts is not None:
        return {m.topic: m.expected - m.read for m in log.mismatches if m.expected > m.read}
    cid = np.asarray(raw.channel_id, dtype=np.int64)
    seq = np.asarray(raw.sequence, dtype=np.int64)
    out = {}
    for c in log.channels.values():
        s = np.unique(seq[cid == c.id])
        if s.size and (gap := int(s[-1] - s[0] + 1 - s.size)):
            out[c.topic] = gap
    return out
