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

import io
import json
import operator
import os
import struct
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream
from mcap.writer import CompressionType, IndexType, Writer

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


class _Stop(Exception):
    """Internal: the walk reached an unreadable chunk (recorded as the truncation)."""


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


class DriveLog:
    """One MCAP file opened for reading.

    ``allow_truncated=False`` (the default) refuses a file without footer (writer killed) with a
    :class:`TruncatedLogError` telling the user to run tools/recover.py. A first pass over the file
    collects channels, metadata and attachments; message data is read on request.
    """

    def __init__(self, path: str | os.PathLike[str], *, allow_truncated: bool = False,
                 validate_crcs: bool = False) -> None:
        self.path = Path(path)
        self.validate_crcs = validate_crcs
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
        self.message_count = 0
        self._schemas: dict[int, Schema] = {}
        self._channel_meta: dict[int, dict[str, str]] = {}
        self._scanned = False
        if not self._open_from_summary():
            self._walk(want=set())  # no usable summary: one pass collects channels, metadata, truncation
        self._scanned = True
        if self.truncation is not None and not allow_truncated:
            raise TruncatedLogError(
                f"{self.path}: incomplete MCAP file ({self.truncation.reason}; writer killed?) - "
                f"run tools/recover.py on it first"
            )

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
        return True

    # ------------------------------------------------------------------ properties

    @property
    def complete(self) -> bool:
        return self.truncation is None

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

    def _walk(self, want: set[int] | None, out: RawMessages | None = None) -> None:
        """Walk the file, appending the messages of channels ``want`` (None: all) to ``out``.

        The first walk (from ``__init__``) also collects channels, metadata, attachments and the
        truncation. Later walks for some channels use the message indexes that follow each chunk
        (jump to the wanted messages, skip chunks without them) and scan chunks that have none.
        """
        first = not self._scanned
        indexed = bool(want) and not first
        count = 0
        pending: tuple[bytes, int] | None = None  # chunk waiting for its message indexes
        indexes: dict[int, bytes] = {}

        def run_pending(use_indexes: bool) -> None:
            nonlocal pending, count
            if pending is None:
                return
            body, at = pending
            pending = None
            try:
                chunk = _parse(Chunk, body)
                if use_indexes and indexes:
                    self._indexed_chunk(chunk, indexes, want, out)
                else:
                    count += self._chunk(chunk, want, out)
            except (McapError, struct.error, ValueError, EOFError, zstandard.ZstdError) as exc:
                if not first:  # the opening pass found it sound (or the summary vouched for it)
                    raise LogError(f"{self.path}: corrupt chunk at byte {at}: {exc}") from None
                self.truncation = Truncation(at, self.size_bytes - at, f"bad chunk: {exc}")
                raise _Stop from None

        with open(self.path, "rb") as f:
            f.seek(8)
            pos = 8
            try:
                while True:
                    hdr = f.read(9)
                    if len(hdr) < 9:
                        if first:
                            self.truncation = Truncation(pos, self.size_bytes - pos, "no footer")
                        break
                    op, length = _HDR.unpack(hdr)
                    if pos + 9 + length > self.size_bytes:
                        if first:
                            kind = Opcode(op).name if op in _OPS else f"opcode {op}"
                            self.truncation = Truncation(pos, self.size_bytes - pos, f"{kind} record cut short")
                        break
                    if op == Opcode.MESSAGE_INDEX and pending is not None:
                        body = f.read(length)
                        indexes[_U16.unpack_from(body, 0)[0]] = body
                        pos += 9 + length
                        continue
                    run_pending(use_indexes=True)  # its index group (if any) is complete
                    if op in _SKIP:
                        f.seek(length, io.SEEK_CUR)
                        pos += 9 + length
                        continue
                    body = f.read(length)
                    if op == Opcode.CHUNK:
                        pending, indexes = (body, pos), {}
                        if not indexed:
                            run_pending(use_indexes=False)
                    elif op == Opcode.MESSAGE:
                        count += self._message(body, want, out)
                    elif op == Opcode.SCHEMA:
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
                        if f.read(8) != MAGIC and first:
                            self.truncation = Truncation(pos, self.size_bytes - pos, "footer without magic")
                        break
                    pos += 9 + length
                run_pending(use_indexes=False)  # at a cut-off end its indexes may be incomplete
            except _Stop:
                pass
        if first:
            self.message_count = count

    def _indexed_chunk(self, chunk: Chunk, indexes: dict[int, bytes], want: set[int],
                       out: RawMessages | None) -> None:
        """The wanted messages of one chunk through its message indexes (records: u64 time, u64 offset)."""
        offsets = [np.frombuffer(indexes[c], dtype="<u8", offset=6)[1::2] for c in want if c in indexes]
        if not offsets or out is None:
            return  # none of the wanted channels in this chunk: not even decompressed
        offs = np.sort(np.concatenate(offsets)) if len(offsets) > 1 else offsets[0]
        stream, n = get_chunk_data_stream(chunk, validate_crc=self.validate_crcs)
        data = stream.read(n)
        unpack = _HDR_MSG.unpack_from
        for o in offs.tolist():
            op, length, cid, seq, lt, _ = unpack(data, o)
            if op != Opcode.MESSAGE or o + 9 + length > n:
                raise ValueError(f"message index points at no message (offset {o})")
            out.channel_id.append(cid)
            out.sequence.append(seq)
            out.log_time_ns.append(lt)
            out.data.append(data[o + 9 + _MSG_HEAD : o + 9 + length])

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
        stream, n = get_chunk_data_stream(chunk, validate_crc=self.validate_crcs)
        data = stream.read(n) + b"\0\0"  # padding: the header unpack below peeks 2 bytes past a record
        pos, count = 0, 0
        unpack_hdr, unpack_msg = _HDR_CID.unpack_from, _MSG.unpack_from
        append = out is not None
        while pos < n:
            op, length, cid = unpack_hdr(data, pos)  # cid is only meaningful for messages
            start = pos + 9
            pos = start + length
            if op == 5:  # Opcode.MESSAGE, hot path
                count += 1
                if append and (want is None or cid in want):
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
        return 0.0 if self.first_ns is None else (self.last_ns - self.first_ns) / 1e9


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
        keep = [k for k in c if k not in ("log_time_ns", "sequence")] if fields_by_topic[t] is None \
            else fields_by_topic[t]
        for k in keep:
            v = c[k] if t == base else align_previous(base_t, c["log_time_ns"], c[k])
            out[k if single else f"{t}:{k}"] = v
    return out


def write_csv(table: dict[str, np.ndarray], out: io.TextIOBase | str | os.PathLike[str]) -> None:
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
    import pymap3d

    topics = log.topics
    if ls.TOPIC_POSE in topics:
        c = log.columns(ls.TOPIC_POSE)
        if c["log_time_ns"].size:
            return c["pose.position.x"], c["pose.position.y"], None
    if ls.TOPIC_FIX in topics:
        c = log.columns(ls.TOPIC_FIX, ["latitude", "longitude", "altitude"])
        if c["latitude"].size:
            if origin is None:
                origin = (float(c["latitude"][0]), float(c["longitude"][0]), float(c["altitude"][0]))
            x, y, _ = pymap3d.geodetic2enu(c["latitude"], c["longitude"], c["altitude"], *origin)
            return np.asarray(x), np.asarray(y), origin
    return np.zeros(0), np.zeros(0), None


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


def export_can(frames: CanFrames, path: str | os.PathLike[str]) -> int:
    """Write frames as candump ``.log``, Vector ``.asc`` or ``.blf`` (by suffix) with python-can."""
    import can

    suffix = Path(path).suffix.lower()
    if suffix not in CAN_EXPORT_SUFFIXES:
        raise LogError(f"{path}: unsupported CAN log format {suffix or '(none)'}; "
                       f"use one of {', '.join(CAN_EXPORT_SUFFIXES)}")
    writer = can.Logger(str(path))
    try:
        for msg in iter_can_messages(frames):
            writer.on_message_received(msg)
    finally:
        writer.stop()
    return len(frames)


DEFAULT_DBC = Path(__file__).resolve().parent.parent / "dbc" / "latctl.dbc"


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
    reason: str


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> RecoveryReport:
    """Rewrite a (possibly truncated) log into a complete, indexed file with every complete record."""
    if Path(src).resolve() == Path(dst).resolve():
        raise LogError("recover: the output must be a different file than the input")
    log = DriveLog(src, allow_truncated=True)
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
        for cid, seq, t, d in zip(raw.channel_id, raw.sequence, raw.log_time_ns, raw.data, strict=True):
            w.add_message(chan_ids[cid], t, d, t, seq)
            topic = log.channels[cid].topic
            counts[topic] = counts.get(topic, 0) + 1
        w.finish()
    tr = log.truncation
    return RecoveryReport(
        source_complete=tr is None,
        messages=len(raw.data),
        messages_by_topic=counts,
        last_log_time_ns=max(raw.log_time_ns) if raw.log_time_ns else None,
        dropped_bytes=0 if tr is None else tr.dropped_bytes,
        reason="" if tr is None else tr.reason,
    )
