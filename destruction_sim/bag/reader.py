"""BagReader: read rosbag2 MCAP bags, including damaged ones, as far as they are readable.

Contract
--------
``BagReader(path)`` opens a bag directory (metadata.yaml + .mcap files) or a single .mcap
file. :meth:`BagReader.messages` yields :class:`BagMessage` ``(topic, type, data, log_time)``
with ``data`` the serialized CDR bytes and ``log_time`` integer nanoseconds, in file order.
:meth:`BagReader.info` gives topics, types, counts, start, end and duration like
``ros2 bag info`` (:func:`format_info` prints it that way).

How a file is read:

1. Summary-indexed: when the footer is intact, the summary's CRC matches and it has chunk
   indexes, each chunk is read at its indexed offset. A chunk that is damaged (length or
   opcode contradicting the index, undecompressable, CRC mismatch, fields contradicting
   its length) is reported with its offset and the topics the index says it held, and
   skipped: the chunks after it still play.
2. Linear: otherwise (no footer: writer killed or copy cut short; summary damaged or
   absent) the file is scanned record by record from the start, without seeking. A
   damaged chunk, or a record with an unknown opcode, whose length still leads to a
   plausible next record is reported and skipped; the scan stops at the first record
   whose framing cannot be trusted (truncated, length past the end) and reports that
   offset. A top-level Message record in a chunked file is treated as damage, since
   writers put messages in chunks (a flipped Message Index opcode would otherwise be
   read as a message).

Problems never raise by default: every message that can be read is yielded, and each
problem is appended to :attr:`BagReader.problems` (and logged) as a
:class:`~destruction_sim.bag.rosbag2.BagError` subclass naming the file and the offset
and/or topic: :class:`BagEmptyError` (0-byte file), :class:`BagFormatError` (not MCAP),
:class:`BagTruncatedError`, :class:`BagCorruptError`, :class:`UnknownSchemaError`
(channel without a usable schema or with a non-cdr encoding: its messages are skipped and
counted), :class:`MetadataError` (metadata.yaml missing, invalid or disagreeing with the
file). With ``strict=True`` the first problem is raised instead, after everything before
it was yielded. Chunk CRCs are checked when the writer stored them (ours always does;
rosbag2's default does not).
"""
from __future__ import annotations

import logging
import os
import struct
import zlib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

from . import rosbag2 as r2
from .rosbag2 import (BagCorruptError, BagEmptyError, BagError, BagFormatError,
                      BagNotFoundError, BagTruncatedError, MetadataError, UnknownSchemaError)

try:
    import zstandard
except ImportError:  # pragma: no cover
    zstandard = None
try:
    import lz4.frame as lz4frame
except ImportError:  # pragma: no cover
    lz4frame = None

__all__ = ["BagReader", "BagMessage", "BagInfo", "TopicInfo", "format_info", "BagError"]

log = logging.getLogger("destruction_sim.bag")

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 11, 12, 13, 14, 15
KNOWN_OPCODES = frozenset(range(1, 16))
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4           # opcode, length, summary_start, offset_start, crc
MAX_RECORD = 1 << 32                      # larger lengths are damage, not data
MAX_UNCOMPRESSED = 1 << 31


class BagMessage(NamedTuple):
    topic: str
    type: str
    data: bytes
    log_time: int


@dataclass
class TopicInfo:
    name: str
    type: str
    message_count: int = 0
    serialization_format: str = r2.MESSAGE_ENCODING
    offered_qos_profiles: list = field(default_factory=list)
    type_hash: str = ""
    schema_encoding: str = r2.SCHEMA_ENCODING
    schema_text: str = ""


@dataclass
class BagInfo:
    path: str
    files: list
    size_bytes: int
    message_count: int
    start_ns: int
    end_ns: int
    topics: list
    storage_identifier: str = r2.STORAGE_ID
    ros_distro: str = ""
    finalized: bool = True
    problems: list = field(default_factory=list)

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns if self.message_count else 0

    def counts(self) -> dict:
        return {t.name: t.message_count for t in self.topics}

    def format(self) -> str:
        """``ros2 bag info``-style text (:func:`format_info`)."""
        return format_info(self)


# ---------------------------------------------------------------------------- parsing
class _Bad(Exception):
    """A record body that does not parse (internal; becomes BagCorruptError)."""


class _Cursor:
    __slots__ = ("b", "i")

    def __init__(self, b: memoryview):
        self.b = b
        self.i = 0

    def take(self, n: int) -> memoryview:
        if n < 0 or self.i + n > len(self.b):
            raise _Bad(f"field of {n} bytes runs past the record end")
        v = self.b[self.i:self.i + n]
        self.i += n
        return v

    def u8(self):
        return self.take(1)[0]

    def u16(self):
        return struct.unpack_from("<H", self.take(2))[0]

    def u32(self):
        return struct.unpack_from("<I", self.take(4))[0]

    def u64(self):
        return struct.unpack_from("<Q", self.take(8))[0]

    def string(self) -> str:
        try:
            return str(self.take(self.u32()), "utf-8")
        except UnicodeDecodeError as exc:
            raise _Bad(f"string is not UTF-8: {exc}") from None

    def smap(self) -> dict:
        n = self.u32()
        end = self.i + n
        if end > len(self.b):
            raise _Bad("map runs past the record end")
        out = {}
        while self.i < end:
            k = self.string()
            out[k] = self.string()
        if self.i != end:
            raise _Bad("map length does not match its entries")
        return out

    def done(self):
        if self.i != len(self.b):
            raise _Bad(f"{len(self.b) - self.i} unexplained bytes at the record end")


@dataclass
class _Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class _Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict


@dataclass
class _ChunkHead:
    start: int
    end: int
    usize: int
    crc: int
    compression: str
    data: memoryview


def _schema(b) -> _Schema:
    c = _Cursor(b)
    s = _Schema(c.u16(), c.string(), c.string(), bytes(c.take(c.u32())))
    c.done()
    if s.id == 0:
        raise _Bad("schema id 0 is reserved")
    return s


def _channel(b) -> _Channel:
    c = _Cursor(b)
    ch = _Channel(c.u16(), c.u16(), c.string(), c.string(), c.smap())
    c.done()
    return ch


def _chunk_head(b) -> _ChunkHead:
    c = _Cursor(b)
    h = _ChunkHead(c.u64(), c.u64(), c.u64(), c.u32(), c.string(), memoryview(b""))
    h.data = c.take(c.u64())
    c.done()
    return h


def _metadata(b) -> tuple[str, dict]:
    c = _Cursor(b)
    out = (c.string(), c.smap())
    c.done()
    return out


def _decompress(h: _ChunkHead) -> bytes:
    if h.usize > MAX_UNCOMPRESSED:
        raise _Bad(f"implausible uncompressed size {h.usize}")
    try:
        if h.compression == "zstd":
            if zstandard is None:
                raise _Bad("zstd chunk but the zstandard module is missing")
            out = zstandard.ZstdDecompressor().decompress(h.data, max_output_size=h.usize)
        elif h.compression == "lz4":
            if lz4frame is None:
                raise _Bad("lz4 chunk but the lz4 module is missing")
            out = lz4frame.decompress(h.data)
        elif h.compression == "":
            out = bytes(h.data)
        else:
            raise _Bad(f"unknown chunk compression {h.compression!r}")
    except _Bad:
        raise
    except Exception as exc:  # zstd.ZstdError, RuntimeError from lz4, MemoryError
        raise _Bad(f"chunk does not decompress ({h.compression}): {exc}") from None
    if len(out) != h.usize:
        raise _Bad(f"chunk decompressed to {len(out)} bytes, header says {h.usize}")
    if h.crc and zlib.crc32(out) != h.crc:
        raise _Bad("chunk CRC mismatch")
    return out


def _iter_records(buf: memoryview) -> Iterator[tuple[int, int, memoryview]]:
    """(offset, opcode, body) of each record in a byte buffer; _Bad on framing damage."""
    i, n = 0, len(buf)
    while i < n:
        if i + 9 > n:
            raise _Bad(f"record header at {i} runs past the end")
        op = buf[i]
        (length,) = struct.unpack_from("<Q", buf, i + 1)
        if i + 9 + length > n:
            raise _Bad(f"record at {i} of length {length} runs past the end")
        yield i, op, buf[i + 9:i + 9 + length]
        i += 9 + length


# ---------------------------------------------------------------------------- one file
class _McapFile:
    """State and problems of one .mcap file (internal)."""

    def __init__(self, path: Path, report):
        self.path = path
        self.report = report
        self.size = path.stat().st_size
        self.schemas: dict[int, _Schema] = {}
        self.channels: dict[int, _Channel] = {}
        self.metadata: list[tuple[str, dict]] = []
        self.statistics: dict | None = None
        self.chunk_indexes: list[dict] = []
        self.has_summary = False
        self.finalized = False
        self.profile = ""
        self.unknown: dict[int, int] = {}       # channel id -> messages skipped
        self._reported_channels: set[int] = set()
        self.ok = self._open()

    # -- problems
    def problem(self, cls, msg, offset=None, topic=None):
        self.report(cls(msg, path=self.path, offset=offset, topic=topic))

    def _open(self) -> bool:
        if self.size == 0:
            self.problem(BagEmptyError, "empty file (0 bytes)")
            return False
        with open(self.path, "rb") as f:
            head = f.read(8 + 9)
            if len(head) < 8 or head[:8] != MAGIC:
                if len(head) < 8 and MAGIC.startswith(head):
                    self.problem(BagTruncatedError, "file ends inside the MCAP magic", 0)
                else:
                    self.problem(BagFormatError, "not an MCAP file (bad magic)", 0)
                return False
            if self.size >= 8 + FOOTER_SIZE + 8:
                f.seek(self.size - 8 - FOOTER_SIZE)
                tail = f.read(FOOTER_SIZE + 8)
                if tail[-8:] == MAGIC and tail[0] == OP_FOOTER:
                    self.finalized = True
                    self._read_summary(f, tail)
        return True

    def _read_summary(self, f, tail: bytes) -> None:
        foot_off = self.size - 8 - FOOTER_SIZE
        length, s_start, so_start, crc = struct.unpack_from("<QQQI", tail, 1)
        if length != 20:
            self.problem(BagCorruptError, "footer has a bad length", foot_off)
            return
        if s_start == 0:
            return                      # finalized without a summary: linear read
        if not 8 <= s_start <= foot_off:
            self.problem(BagCorruptError, "footer points outside the file", foot_off)
            return
        f.seek(s_start)
        summary = f.read(foot_off - s_start)
        if crc:
            calc = zlib.crc32(summary)
            calc = zlib.crc32(tail[:1 + 8 + 8 + 8], calc)
            if calc != crc:
                self.problem(BagCorruptError, "summary CRC mismatch; reading linearly", s_start)
                return
        schemas, channels, stats, chunks = {}, {}, None, []
        try:
            for off, op, body in _iter_records(memoryview(summary)):
                if op == OP_SCHEMA:
                    s = _schema(body)
                    schemas[s.id] = s
                elif op == OP_CHANNEL:
                    ch = _channel(body)
                    channels[ch.id] = ch
                elif op == OP_STATISTICS:
                    c = _Cursor(body)
                    stats = {"message_count": c.u64(), "schema_count": c.u16(),
                             "channel_count": c.u32(), "attachment_count": c.u32(),
                             "metadata_count": c.u32(), "chunk_count": c.u32(),
                             "start": c.u64(), "end": c.u64()}
                    n = c.u32()
                    if n % 10:
                        raise _Bad("statistics channel counts length not a multiple of 10")
                    stats["channel_counts"] = {}
                    for _ in range(n // 10):
                        cid = c.u16()
                        stats["channel_counts"][cid] = c.u64()
                    c.done()
                elif op == OP_CHUNK_INDEX:
                    c = _Cursor(body)
                    ci = {"start": c.u64(), "end": c.u64(), "offset": c.u64(),
                          "length": c.u64()}
                    n = c.u32()
                    if n % 10:
                        raise _Bad("chunk index offsets length not a multiple of 10")
                    ci["channels"] = [(c.u16(), c.u64())[0] for _ in range(n // 10)]
                    c.u64()                      # message index length
                    c.string()                   # compression
                    c.u64(), c.u64()             # compressed / uncompressed size
                    c.done()
                    chunks.append(ci)
                elif op == OP_METADATA_INDEX:
                    c = _Cursor(body)
                    off_, len_, name = c.u64(), c.u64(), c.string()
                    if name == "rosbag2" and 8 <= off_ and off_ + len_ <= s_start:
                        f.seek(off_)
                        rec = f.read(len_)
                        if len(rec) == len_ and rec[0] == OP_METADATA:
                            try:
                                self.metadata.append(_metadata(memoryview(rec)[9:]))
                            except _Bad:
                                self.problem(BagCorruptError, "rosbag2 metadata record "
                                             "does not parse", off_)
        except _Bad as exc:
            self.problem(BagCorruptError, f"summary does not parse ({exc}); reading linearly",
                         s_start)
            return
        self.schemas.update(schemas)
        self.channels.update(channels)
        self.statistics = stats
        self.chunk_indexes = sorted(chunks, key=lambda c: c["offset"])
        self.has_summary = True

    # -- channels
    def _resolve(self, cid: int, offset: int):
        """(topic, type) for a channel, or None after reporting why it is unusable."""
        ch = self.channels.get(cid)
        if ch is None:
            if cid not in self._reported_channels:
                self._reported_channels.add(cid)
                self.problem(BagCorruptError, f"message on undefined channel {cid}", offset)
            return None
        sc = self.schemas.get(ch.schema_id)
        bad = None
        if sc is None:
            bad = f"channel {cid} has no schema (schema id {ch.schema_id} not defined)"
        elif sc.encoding not in ("ros2msg", "ros2idl"):
            bad = f"schema {sc.name!r} has encoding {sc.encoding!r}, not ros2msg"
        elif ch.message_encoding != r2.MESSAGE_ENCODING:
            bad = f"message encoding {ch.message_encoding!r} is not cdr"
        else:
            try:
                return ch.topic, r2.normalize_type_name(sc.name)
            except ValueError:
                bad = f"schema name {sc.name!r} is not a ROS type name"
        self.unknown[cid] = self.unknown.get(cid, 0) + 1
        if cid not in self._reported_channels:
            self._reported_channels.add(cid)
            self.problem(UnknownSchemaError, bad + "; its messages are skipped", offset, ch.topic)
        return None

    def _chunk_records(self, h: _ChunkHead, offset: int, want, start, end):
        data = _decompress(h)
        out = []
        try:
            for off, op, body in _iter_records(memoryview(data)):
                if op == OP_MESSAGE:
                    if len(body) < 22:
                        raise _Bad("message record too short")
                    cid, _seq, t, _pt = struct.unpack_from("<HIQQ", body)
                    if (start is not None and t < start) or (end is not None and t >= end):
                        continue
                    ch = self.channels.get(cid)
                    if want is not None and ch is not None and ch.topic not in want:
                        continue
                    tt = self._resolve(cid, offset)
                    if tt is not None:
                        out.append(BagMessage(tt[0], tt[1], bytes(body[22:]), t))
                elif op == OP_SCHEMA:
                    s = _schema(body)
                    self.schemas.setdefault(s.id, s)
                elif op == OP_CHANNEL:
                    ch = _channel(body)
                    self.channels.setdefault(ch.id, ch)
        except _Bad as exc:
            yield from out
            raise _Bad(f"inside the chunk: {exc}") from None
        yield from out

    def _topics_of(self, cids) -> str:
        names = sorted({self.channels[c].topic for c in cids if c in self.channels})
        return ", ".join(names) if names else None

    # -- reading
    def messages(self, want, start, end) -> Iterator[BagMessage]:
        if not self.ok:
            return
        self.unknown = {}
        if self.has_summary and self.chunk_indexes:
            yield from self._indexed(want, start, end)
        else:
            yield from self._linear(want, start, end)
        for cid, n in self.unknown.items():
            ch = self.channels.get(cid)
            log.debug("%s: skipped %d messages of channel %d (%s)", self.path, n, cid,
                      ch.topic if ch else "?")

    def _indexed(self, want, start, end):
        want_ids = None if want is None else {c.id for c in self.channels.values()
                                             if c.topic in want}
        with open(self.path, "rb") as f:
            for ci in self.chunk_indexes:
                if start is not None and ci["end"] < start:
                    continue
                if end is not None and ci["start"] >= end:
                    continue
                if want_ids is not None and ci["channels"] and not (set(ci["channels"]) & want_ids):
                    continue
                off = ci["offset"]
                topics = self._topics_of(ci["channels"])
                try:
                    if ci["length"] < 9 or off + ci["length"] > self.size:
                        raise _Bad("indexed chunk lies outside the file")
                    f.seek(off)
                    rec = f.read(ci["length"])
                    (length,) = struct.unpack_from("<Q", rec, 1)
                    if rec[0] != OP_CHUNK or length != ci["length"] - 9:
                        raise _Bad("record at the indexed offset is not the indexed chunk")
                    h = _chunk_head(memoryview(rec)[9:])
                    yield from self._chunk_records(h, off, want, start, end)
                except _Bad as exc:
                    self.problem(BagCorruptError, f"damaged chunk skipped: {exc}", off, topics)

    def _linear(self, want, start, end):
        seen_chunk = False
        bad_chunk = None            # (offset, reason, channel ids) awaiting its message indexes
        with open(self.path, "rb") as f:
            pos = 8
            f.seek(pos)
            while True:
                head = f.read(9)
                if not head:
                    if bad_chunk:
                        self._report_bad_chunk(bad_chunk)
                        bad_chunk = None
                    self.problem(BagTruncatedError, "file ends without a footer (writer "
                                 "stopped before finalizing); read up to here", pos)
                    return
                if len(head) < 9:
                    if bad_chunk:
                        self._report_bad_chunk(bad_chunk)
                        bad_chunk = None
                    self.problem(BagTruncatedError, "file ends inside a record header", pos)
                    return
                op = head[0]
                (length,) = struct.unpack_from("<Q", head, 1)
                if bad_chunk and op != OP_MESSAGE_INDEX:
                    self._report_bad_chunk(bad_chunk)
                    bad_chunk = None
                if length > MAX_RECORD or pos + 9 + length > self.size:
                    if op in KNOWN_OPCODES or op >= 0x80:
                        self.problem(BagTruncatedError, f"record of {length} bytes runs past "
                                     "the end of the file; read up to here", pos)
                    else:
                        self.problem(BagCorruptError, f"unknown opcode 0x{op:02x} and a bad "
                                     "length: framing lost, stopping here", pos)
                    return
                if op not in KNOWN_OPCODES and op < 0x80:
                    # A damaged opcode with an intact length: skip the record if what follows
                    # it looks like a record again, else framing is lost.
                    nxt = pos + 9 + length
                    f.seek(nxt)
                    peek = f.read(9)
                    if nxt == self.size or (len(peek) >= 1 and peek[0] in KNOWN_OPCODES):
                        self.problem(BagCorruptError, f"record with unknown opcode 0x{op:02x} "
                                     "skipped", pos)
                        pos = nxt
                        f.seek(pos)
                        continue
                    self.problem(BagCorruptError, f"unknown opcode 0x{op:02x}: framing lost, "
                                 "stopping here", pos)
                    return
                if op == OP_FOOTER:
                    return
                if op == OP_DATA_END:
                    if not self.finalized:
                        self.problem(BagTruncatedError, "file ends after its data section, "
                                     "without summary or footer; no data is missing", pos)
                    return              # what follows is the summary (not trusted here)
                body = memoryview(f.read(length))
                rec_off = pos
                pos += 9 + length
                try:
                    if op == OP_CHUNK:
                        seen_chunk = True
                        h = _chunk_head(body)
                        if end is not None and h.start >= end or \
                                start is not None and h.end < start:
                            continue
                        try:
                            yield from self._chunk_records(h, rec_off, want, start, end)
                        except _Bad as exc:
                            bad_chunk = (rec_off, str(exc), [])
                    elif op == OP_MESSAGE_INDEX:
                        if bad_chunk and len(body) >= 2:
                            bad_chunk[2].append(struct.unpack_from("<H", body)[0])
                    elif op == OP_SCHEMA:
                        s = _schema(body)
                        self.schemas.setdefault(s.id, s)
                    elif op == OP_CHANNEL:
                        ch = _channel(body)
                        self.channels.setdefault(ch.id, ch)
                    elif op == OP_METADATA:
                        name, m = _metadata(body)
                        if name == "rosbag2":
                            self.metadata.append((name, m))
                    elif op == OP_HEADER:
                        c = _Cursor(body)
                        self.profile = c.string()
                    elif op == OP_MESSAGE:
                        if seen_chunk:
                            raise _Bad("message record outside the chunks of a chunked file")
                        if len(body) < 22:
                            raise _Bad("message record too short")
                        cid, _seq, t, _pt = struct.unpack_from("<HIQQ", body)
                        if (start is not None and t < start) or (end is not None and t >= end):
                            continue
                        ch = self.channels.get(cid)
                        if want is not None and ch is not None and ch.topic not in want:
                            continue
                        tt = self._resolve(cid, rec_off)
                        if tt is not None:
                            yield BagMessage(tt[0], tt[1], bytes(body[22:]), t)
                except _Bad as exc:
                    if op == OP_CHUNK:
                        bad_chunk = (rec_off, str(exc), [])
                    else:
                        self.problem(BagCorruptError, f"damaged record skipped: {exc}", rec_off)

    def _report_bad_chunk(self, bad):
        off, why, cids = bad
        self.problem(BagCorruptError, f"damaged chunk skipped: {why}", off, self._topics_of(cids))


# ---------------------------------------------------------------------------- the bag
class BagReader:
    """Read a bag directory or one .mcap file (see module docstring)."""

    def __init__(self, path: str | os.PathLike, *, strict: bool = False):
        self.path = Path(path)
        self.strict = strict
        self.problems: list[BagError] = []
        self._seen: set[str] = set()
        self.metadata: dict | None = None
        if not self.path.exists():
            raise BagNotFoundError("bag not found", path=self.path)
        if self.path.is_dir():
            self.files = self._files_of_dir()
        else:
            self.files = [self.path]
        self._mcaps: list[_McapFile] | None = None

    # -- problems
    def _report(self, err: BagError) -> None:
        key = str(err)
        if key in self._seen:
            return
        self._seen.add(key)
        self.problems.append(err)
        log.info("%s", err)
        if self.strict:
            raise err

    def _files_of_dir(self) -> list[Path]:
        d = self.path
        try:
            self.metadata = r2.read_metadata(d)
        except MetadataError as exc:
            self._report(exc)
        files: list[Path] = []
        if self.metadata is not None:
            for name in self.metadata["relative_file_paths"]:
                p = d / name
                if p.is_file():
                    files.append(p)
                else:
                    self._report(BagNotFoundError(f"file {name!r} listed in metadata.yaml is "
                                                  "missing", path=d))
        if not files:
            files = sorted(p for p in d.iterdir() if p.suffix == ".mcap" and p.is_file()
                           and not p.is_symlink())
        if not files:
            raise BagNotFoundError("no .mcap file in the bag directory", path=d)
        return files

    def _open(self) -> list[_McapFile]:
        if self._mcaps is None:
            self._mcaps = [_McapFile(p, self._report) for p in self.files]
        return self._mcaps

    # -- API
    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """Yield readable messages (optionally of ``topics``, with start <= log_time < end)."""
        want = None if topics is None else set(topics)
        for m in self._open():
            yield from m.messages(want, start_ns, end_ns)

    __iter__ = messages

    def topics(self) -> dict[str, TopicInfo]:
        """Topics known from the files' channels (and schemas), with counts from info()."""
        return {t.name: t for t in self.info().topics}

    def info(self) -> BagInfo:
        """Counts, times and topics; from the summary when intact, else by scanning."""
        mcaps = self._open()
        counts: dict[str, int] = {}
        start, end, total, finalized = None, None, 0, True
        for m in mcaps:
            if not m.ok:
                finalized = False
                continue
            if m.has_summary and m.statistics is not None:
                st = m.statistics
                for cid, n in st["channel_counts"].items():
                    ch = m.channels.get(cid)
                    if ch is not None:
                        counts[ch.topic] = counts.get(ch.topic, 0) + n
                if st["message_count"]:
                    total += st["message_count"]
                    start = st["start"] if start is None else min(start, st["start"])
                    end = st["end"] if end is None else max(end, st["end"])
            else:
                finalized = False
                for msg in m.messages(None, None, None):
                    counts[msg.topic] = counts.get(msg.topic, 0) + 1
                    total += 1
                    start = msg.log_time if start is None else min(start, msg.log_time)
                    end = msg.log_time if end is None else max(end, msg.log_time)
                for cid, n in m.unknown.items():
                    ch = m.channels.get(cid)
                    if ch is not None:
                        counts[ch.topic] = counts.get(ch.topic, 0) + n
                        total += n
        topics: dict[str, TopicInfo] = {}
        for m in mcaps:
            for ch in m.channels.values():
                if ch.topic in topics:
                    continue
                sc = m.schemas.get(ch.schema_id)
                try:
                    qos = r2.qos_profiles_from_yaml(ch.metadata.get("offered_qos_profiles", ""))
                except ValueError as exc:
                    self._report(BagCorruptError(f"bad offered_qos_profiles: {exc}",
                                                 path=m.path, topic=ch.topic))
                    qos = []
                topics[ch.topic] = TopicInfo(
                    name=ch.topic, type=sc.name if sc else "",
                    message_count=counts.get(ch.topic, 0),
                    serialization_format=ch.message_encoding, offered_qos_profiles=qos,
                    type_hash=ch.metadata.get("topic_type_hash", ""),
                    schema_encoding=sc.encoding if sc else "",
                    schema_text=sc.data.decode("utf-8", "replace") if sc else "")
        distro = ""
        for m in mcaps:
            for _name, md in m.metadata:
                distro = md.get("ROS_DISTRO", distro)
        if self.metadata is not None:
            distro = distro or str(self.metadata.get("ros_distro", ""))
            self._check_metadata(topics, total)
        return BagInfo(path=str(self.path), files=[m.path.name for m in mcaps],
                       size_bytes=sum(m.size for m in mcaps), message_count=total,
                       start_ns=start or 0, end_ns=end or 0, topics=list(topics.values()),
                       ros_distro=distro, finalized=finalized and all(m.finalized for m in mcaps),
                       problems=list(self.problems))

    def _check_metadata(self, topics: dict, total: int) -> None:
        md = self.metadata
        if md["message_count"] != total:
            self._report(MetadataError(f"metadata.yaml says {md['message_count']} messages, "
                                       f"the files hold {total}", path=self.path))
        for t in md["topics_with_message_count"]:
            have = topics.get(t["name"])
            n = have.message_count if have else 0
            if n != t["message_count"]:
                self._report(MetadataError(f"metadata.yaml says {t['message_count']} "
                                           f"messages, the files hold {n}", path=self.path,
                                           topic=t["name"]))

    def close(self) -> None:
        self._mcaps = None

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _fmt_time(ns: int) -> str:
    dt = datetime.fromtimestamp(ns // 10**9, tz=timezone.utc)
    sec, frac = ns // 10**9, ns % 10**9
    return f"{dt.strftime('%b %d %Y %H:%M:%S')}.{frac:09d} ({sec}.{frac:09d})"


def _fmt_size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"


def format_info(info: BagInfo) -> str:
    """``ros2 bag info``-style text."""
    lines = [
        f"Files:             {', '.join(info.files)}",
        f"Bag size:          {_fmt_size(info.size_bytes)}",
        f"Storage id:        {info.storage_identifier}",
        f"ROS Distro:        {info.ros_distro or 'unknown'}",
        f"Duration:          {info.duration_ns // 10**9}.{info.duration_ns % 10**9:09d}s",
        f"Start:             {_fmt_time(info.start_ns)}",
        f"End:               {_fmt_time(info.end_ns)}",
        f"Messages:          {info.message_count}",
    ]
    pad = " " * 19
    for i, t in enumerate(info.topics):
        head = "Topic information: " if i == 0 else pad
        lines.append(f"{head}Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | "
                     f"Serialization Format: {t.serialization_format}")
    if not info.topics:
        lines.append("Topic information: ")
    if not info.finalized:
        lines.append("Finalized:         no (read by scanning; see problems)")
    for p in info.problems:
        lines.append(f"Problem:           {type(p).__name__}: {p}")
    return "\n".join(lines)
