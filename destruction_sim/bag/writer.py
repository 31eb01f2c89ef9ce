"""BagWriter: serialized CDR messages -> a rosbag2-compatible MCAP bag directory.

Contract
--------
``BagWriter(bag_dir)`` creates ``bag_dir`` (refusing a non-empty one) holding
``<dirname>_0.mcap`` and, after :meth:`BagWriter.close`, ``metadata.yaml`` (v9). The MCAP
file is what rosbag2's MCAP storage plugin writes in Jazzy: profile ``ros2``; one schema per
type (name ``pkg/msg/Type``, encoding ``ros2msg``, text from
:func:`~destruction_sim.bag.rosbag2.message_definition`); one channel per topic (message
encoding ``cdr``, metadata ``offered_qos_profiles`` and ``topic_type_hash``); a ``rosbag2``
metadata record with ``ROS_DISTRO`` at open and ``serialized_metadata`` at close; chunked
(zstd by default, or lz4 / none) with message indexes and chunk CRCs; a summary with
repeated schemas and channels, Statistics, chunk and metadata indexes, summary offsets.

Inputs are the serialized CDR bytes and integer-nanosecond timestamps (``log_time``:
receive time, ``publish_time``: send time, defaulting to ``log_time``).

Crash safety (the flush policy). Records reach the file only as whole chunks, each
handed to the OS with one unbuffered ``write`` as soon as it is closed. A chunk is closed
when it exceeds ``chunk_size`` bytes (default 768 KiB, rosbag2's MCAP default), on
:meth:`flush`, and by :meth:`maybe_flush` (also run on every write) once it is older than
``flush_interval_s`` (default 0.5 s of wall time). The recorder node calls
:meth:`maybe_flush` every ``flush_interval_s / 2``, so there a received message is in the
OS after at most ``1.5 * flush_interval_s`` (0.75 s by default) or when its chunk fills,
whichever comes first; with ``ack`` it also flushes before acknowledging each frame. A
process killed with SIGKILL loses only the open chunk; everything in earlier chunks is
readable by :class:`~destruction_sim.bag.reader.BagReader` (a linear scan of the
unfinished file). ``fsync=True`` also survives power loss, at the cost of an fsync per
chunk. A clean :meth:`close` writes the summary, the footer and metadata.yaml.

Topic names are stored as data only; no file name is ever derived from one.
All errors are :class:`~destruction_sim.bag.rosbag2.BagWriteError` (or
:class:`~destruction_sim.bag.rosbag2.SchemaNotFoundError` from :meth:`add_topic`).
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

from mcap.writer import CompressionType, IndexType, Writer

from . import rosbag2 as r2
from .rosbag2 import BagWriteError

__all__ = ["BagWriter", "TopicStats", "DEFAULT_CHUNK_SIZE", "DEFAULT_FLUSH_INTERVAL_S"]

DEFAULT_CHUNK_SIZE = 768 * 1024
DEFAULT_FLUSH_INTERVAL_S = 0.5
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE}
_LIBRARY = "destruction_sim rosbag2-mcap writer (mcap-python)"


class _DirectStream:
    """Unbuffered file sink for mcap's Writer: every write goes straight to the OS."""

    def __init__(self, path: Path, fsync: bool):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0),
                           0o644)
        self._pos = 0
        self._fsync = fsync

    def write(self, data) -> int:
        view = memoryview(data)
        n = 0
        while n < len(view):
            n += os.write(self._fd, view[n:])
        self._pos += n
        return n

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        if self._fsync:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            try:
                os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = -1


@dataclass
class TopicStats:
    name: str
    type: str
    channel_id: int
    offered_qos_profiles: list = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = r2.MESSAGE_ENCODING
    message_count: int = 0
    bytes: int = 0


class BagWriter:
    """Write a rosbag2 MCAP bag directory (see module docstring).

    :param bag_dir: output directory; created; must not exist or be empty.
    :param compression: ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    :param chunk_size: chunk byte threshold.
    :param flush_interval_s: wall-time bound on the age of the open chunk (0: no bound).
    :param msg_dirs: extra directories to search for .msg files.
    :param ros_distro: stored in metadata; default ``$ROS_DISTRO`` or ``jazzy``.
    :param custom_data: string map stored in metadata.yaml ``custom_data``.
    :param fsync: fsync after every chunk.
    """

    def __init__(self, bag_dir: str | os.PathLike, *, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
                 msg_dirs: Sequence[str | os.PathLike] = (), ros_distro: str | None = None,
                 custom_data: Mapping[str, str] | None = None, fsync: bool = False):
        if compression not in _COMPRESSION:
            raise BagWriteError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        if not isinstance(chunk_size, int) or chunk_size < 1:
            raise BagWriteError(f"chunk_size must be a positive integer, got {chunk_size!r}")
        if not (flush_interval_s >= 0):
            raise BagWriteError(f"flush_interval_s must be >= 0, got {flush_interval_s!r}")
        if custom_data is not None and not all(isinstance(k, str) and isinstance(v, str)
                                               for k, v in custom_data.items()):
            raise BagWriteError("custom_data must map str to str")
        self.bag_dir = Path(bag_dir)
        self._lock = threading.RLock()
        self._closed = False
        self._msg_dirs = tuple(msg_dirs)
        self._flush_interval = float(flush_interval_s)
        self._ros_distro = ros_distro or os.environ.get("ROS_DISTRO") or r2.DEFAULT_ROS_DISTRO
        self._custom_data = dict(custom_data or {})
        self._compression = compression or "none"
        try:
            if self.bag_dir.exists():
                if not self.bag_dir.is_dir():
                    raise BagWriteError("output path exists and is not a directory",
                                        path=self.bag_dir)
                if any(self.bag_dir.iterdir()):
                    raise BagWriteError("output directory exists and is not empty",
                                        path=self.bag_dir)
            self.bag_dir.mkdir(parents=True, exist_ok=True)
            self.file_name = r2.safe_file_name(self.bag_dir.resolve().name, "_0.mcap")
            self.mcap_path = self.bag_dir / self.file_name
            self._stream = _DirectStream(self.mcap_path, fsync)
        except BagWriteError:
            raise
        except OSError as exc:
            raise BagWriteError(f"cannot create the bag: {exc.strerror or exc}",
                                path=self.bag_dir) from None
        self._writer = Writer(self._stream, chunk_size=chunk_size,
                              compression=_COMPRESSION[self._compression],
                              index_types=IndexType.ALL, repeat_channels=True,
                              repeat_schemas=True, use_chunking=True, use_statistics=True,
                              use_summary_offsets=True, enable_crcs=True)
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, TopicStats] = {}
        self._by_channel: dict[int, TopicStats] = {}
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self._last_flush = time.monotonic()
        self._pending = 0            # messages written since the last explicit/timed flush
        self._io(lambda: self._writer.start(profile=r2.PROFILE, library=_LIBRARY))
        self._io(lambda: self._writer.add_metadata("rosbag2", {"ROS_DISTRO": self._ros_distro}))

    def add_metadata(self, name: str, data: dict) -> None:
        """An MCAP metadata record (string map), e.g. the scene a run was recorded from.
        ``rosbag2`` is this writer's own."""
        if name == "rosbag2":
            raise BagWriteError("metadata record name 'rosbag2' is reserved for rosbag2's own record")
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise BagWriteError(f"metadata {name!r}: keys and values must be strings")
        self._io(lambda: self._writer.add_metadata(name, dict(data)))

    # ------------------------------------------------------------------ helpers
    def _io(self, fn):
        try:
            return fn()
        except OSError as exc:
            raise BagWriteError(f"write failed: {exc.strerror or exc}",
                                path=self.mcap_path) from None

    def _check_open(self):
        if self._closed:
            raise BagWriteError("the writer is closed", path=self.bag_dir)

    # ------------------------------------------------------------------ API
    def add_topic(self, name: str, type_name: str, *, offered_qos_profiles: Sequence = (),
                  type_hash: str = "", schema_text: str | None = None,
                  schema_encoding: str = r2.SCHEMA_ENCODING,
                  serialization_format: str = r2.MESSAGE_ENCODING) -> int:
        """Register a topic (idempotent for the same name and type); return its channel id.

        ``offered_qos_profiles``: v9 dicts or rclpy QoS profiles. ``type_hash``: RIHS01
        string; '' looks it up in the type's installed ``.json``. ``schema_text``: None
        builds the rosbag2 text for ``type_name``.
        """
        with self._lock:
            self._check_open()
            if not isinstance(name, str) or not name or any(ord(c) < 32 for c in name):
                raise BagWriteError(f"bad topic name {name!r}", path=self.bag_dir)
            try:
                type_name = r2.normalize_type_name(type_name)
            except ValueError as exc:
                raise BagWriteError(str(exc), path=self.bag_dir, topic=name) from None
            if name in self.topics:
                t = self.topics[name]
                if t.type != type_name:
                    raise BagWriteError(f"topic already recorded with type {t.type}, not "
                                        f"{type_name}", path=self.bag_dir, topic=name)
                return t.channel_id
            try:
                qos = [q if isinstance(q, Mapping) else r2.qos_to_dict(q)
                       for q in offered_qos_profiles]
                qos = [r2.normalize_qos_dict(q) for q in qos]
            except (ValueError, AttributeError, TypeError) as exc:
                raise BagWriteError(f"bad QoS profile: {exc}", path=self.bag_dir,
                                    topic=name) from None
            if not type_hash:
                type_hash = r2.type_hash_from_share(type_name, self._msg_dirs)
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                if schema_text is None:
                    try:
                        schema_text = r2.message_definition(type_name, self._msg_dirs)
                    except r2.SchemaNotFoundError as exc:
                        raise r2.SchemaNotFoundError(exc.detail, path=self.bag_dir,
                                                     topic=name) from None
                schema_id = self._io(lambda: self._writer.register_schema(
                    name=type_name, encoding=schema_encoding,
                    data=schema_text.encode("utf-8")))
                self._schemas[type_name] = schema_id
            metadata = {"offered_qos_profiles": r2.qos_profiles_to_yaml(qos),
                        "topic_type_hash": str(type_hash)}
            cid = self._io(lambda: self._writer.register_channel(
                topic=name, message_encoding=serialization_format, schema_id=schema_id,
                metadata=metadata))
            t = TopicStats(name, type_name, cid, qos, str(type_hash), serialization_format)
            self.topics[name] = t
            self._by_channel[cid] = t
            return cid

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append one serialized message to a registered topic."""
        with self._lock:
            self._check_open()
            t = self.topics.get(topic)
            if t is None:
                raise BagWriteError("write to a topic that was not added", path=self.bag_dir,
                                    topic=topic)
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise BagWriteError(f"data must be bytes, got {type(data).__name__}",
                                    topic=topic)
            if publish_time_ns is None:
                publish_time_ns = log_time_ns
            for v in (log_time_ns, publish_time_ns):
                if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**64:
                    raise BagWriteError(f"timestamps must be integer nanoseconds in "
                                        f"[0, 2**64), got {v!r}", topic=topic)
            data = bytes(data)
            self._io(lambda: self._writer.add_message(
                channel_id=t.channel_id, log_time=log_time_ns, data=data,
                publish_time=publish_time_ns, sequence=int(sequence) & 0xFFFFFFFF))
            t.message_count += 1
            t.bytes += len(data)
            self.message_count += 1
            self._pending += 1
            if self.start_ns is None or log_time_ns < self.start_ns:
                self.start_ns = log_time_ns
            if self.end_ns is None or log_time_ns > self.end_ns:
                self.end_ns = log_time_ns
            self.maybe_flush()

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS (what a SIGKILL cannot take away)."""
        with self._lock:
            if self._closed:
                return
            self._io(self._writer.flush)
            self._last_flush = time.monotonic()
            self._pending = 0

    def maybe_flush(self) -> bool:
        """Flush when the open chunk is older than ``flush_interval_s``; True if flushed."""
        with self._lock:
            if self._closed or not self._pending or self._flush_interval <= 0:
                return False
            if time.monotonic() - self._last_flush >= self._flush_interval:
                self.flush()
                return True
            return False

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {n: t.message_count for n, t in self.topics.items()}

    def info(self) -> dict:
        """The rosbag2_bagfile_information mapping for what was written so far."""
        start = self.start_ns or 0
        end = self.end_ns or 0
        files = [{"path": self.file_name, "starting_time_ns": start,
                  "duration_ns": end - start, "message_count": self.message_count}]
        topics = [{"name": t.name, "type": t.type,
                   "serialization_format": t.serialization_format,
                   "offered_qos_profiles": t.offered_qos_profiles,
                   "type_description_hash": t.type_description_hash,
                   "message_count": t.message_count} for t in self.topics.values()]
        return r2.bag_metadata(files=files, topics=topics, ros_distro=self._ros_distro,
                               custom_data=self._custom_data)

    def close(self) -> None:
        """Finalize: last chunk, rosbag2 metadata record, summary, footer, metadata.yaml."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            info = self.info()
            try:
                self._writer.flush()
                self._writer.add_metadata("rosbag2", {
                    "serialized_metadata": r2.dump_yaml(info),
                    "ROS_DISTRO": self._ros_distro})
                self._writer.finish()
                self._stream.close()
            except OSError as exc:
                try:
                    self._stream.close()
                except OSError:
                    pass
                raise BagWriteError(f"could not finalize the bag: {exc.strerror or exc}; what "
                                    "was flushed before stays readable",
                                    path=self.mcap_path) from None
            try:
                r2.write_metadata(self.bag_dir, info)
            except OSError as exc:
                raise BagWriteError(f"could not write metadata.yaml: {exc.strerror or exc}",
                                    path=self.bag_dir) from None

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
