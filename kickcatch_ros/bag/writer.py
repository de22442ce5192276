"""rosbag2 bag writer: a bag directory of chunked MCAP splits plus metadata.yaml (no rclpy).

Layout, as rosbag2 lays it out::

    <bag>/metadata.yaml          written on close (version 9)
    <bag>/<bag>_0.mcap           split 0, 1, ... (profile 'ros2')

Each split is a complete MCAP file once closed: schemas (``ros2msg``, the
complete definition exactly as rosbag2 Jazzy's recorder writes it, see
:mod:`~kickcatch_ros.bag.schemas`), channels (``offered_qos_profiles`` YAML and
``topic_type_hash`` in the channel metadata, as rosbag2's MCAP plugin
writes them: rosbag2_storage_mcap/src/mcap_storage.cpp ``create_topic``),
chunked messages (zstd or lz4) with message indexes, a ``rosbag2`` metadata
record (``serialized_metadata``), and the summary. Messages carry
``log_time = publish_time`` = the record time in ns and sequence 0 (rosbag2
Jazzy does the same). A split ends when it reaches ``max_bytes`` or spans
``max_duration_ns`` of record time. Until close only whole chunks are on disk (see
:mod:`~kickcatch_ros.bag.mcapfile`); call :meth:`BagWriter.flush` to end the
current chunk early (the recorder does so periodically).
"""
from __future__ import annotations

import json
from pathlib import Path

from mcap.writer import CompressionType, Writer

from kickcatch_ros.bag import metadata as bagmeta
from kickcatch_ros.bag import qos as bagqos
from kickcatch_ros.bag.mcapfile import DirectSink
from kickcatch_ros.bag.schemas import SCHEMA_ENCODING, TypeRegistry, normalize

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE}
LIBRARY = "kickcatch_ros bag writer (mcap-python)"


class BagWriteError(RuntimeError):
    """The bag cannot be created or written."""


class Topic:
    """A topic being written, with its counters (received by the node, written here)."""

    __slots__ = ("name", "type", "type_hash", "definition", "offered_qos",
                 "serialization_format", "received", "written", "channel")

    def __init__(self, name, type_name, type_hash, definition, offered_qos, fmt):
        self.name = name
        self.type = type_name
        self.type_hash = type_hash
        self.definition = definition
        self.offered_qos = list(offered_qos)
        self.serialization_format = fmt
        self.received = 0
        self.written = 0
        self.channel: int | None = None   # channel id in the open split

    def info(self, count: int) -> bagmeta.TopicInfo:
        return bagmeta.TopicInfo(self.name, self.type, self.type_hash, self.offered_qos,
                                 self.serialization_format, count)


class _Split:
    """One open MCAP file of the bag."""

    def __init__(self, path: Path, chunk_size: int, compression: CompressionType):
        self.path = path
        self.sink = DirectSink(path)
        self.mcap = Writer(self.sink, chunk_size=chunk_size, compression=compression)
        self.mcap.start(profile="ros2", library=LIBRARY)
        self.schemas: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns = 0

    def info(self) -> bagmeta.FileInfo:
        start = self.start_ns or 0
        return bagmeta.FileInfo(self.path.name, start, max(0, self.end_ns - start),
                                sum(self.counts.values()))


class BagWriter:
    """Write a rosbag2 bag (MCAP storage, metadata version 9).

    ``max_bytes`` / ``max_duration_ns``: split limits (0 = none); a size split
    happens at a chunk boundary, so keep ``chunk_size`` well below
    ``max_bytes``. ``compression``: 'zstd', 'lz4' or 'none' (per chunk).
    """

    def __init__(self, path: str | Path, *, max_bytes: int = 0, max_duration_ns: int = 0,
                 chunk_size: int = 256 * 1024, compression: str = "zstd",
                 registry: TypeRegistry | None = None,
                 custom_data: dict[str, str] | None = None):
        self.path = Path(path)
        if self.path.exists():
            raise BagWriteError(f"{self.path} exists already; a bag is never overwritten")
        if compression not in COMPRESSION:
            raise BagWriteError(f"compression must be one of {sorted(COMPRESSION)}, "
                                f"got {compression!r}")
        self.max_bytes = int(max_bytes)
        self.max_duration_ns = int(max_duration_ns)
        self.chunk_size = int(chunk_size)
        self.compression = COMPRESSION[compression]
        self.registry = registry or TypeRegistry()
        self.custom_data = dict(custom_data or {})
        self.topics: dict[str, Topic] = {}
        self.files: list[bagmeta.FileInfo] = []
        self._file_counts: list[dict[str, int]] = []
        self._split: _Split | None = None
        self._split_due = False
        self.closed = False
        self.path.mkdir(parents=True)

    # ------------------------------------------------------------- topics
    def add_topic(self, name: str, type_name: str, offered_qos: list[dict] = (),
                  type_hash: str | None = None, serialization_format: str = "cdr") -> Topic:
        """Declare a topic (once); its channel is written with its first message."""
        if name in self.topics:
            return self.topics[name]
        t = normalize(type_name)
        topic = Topic(name, t, type_hash or self.registry.type_hash(t),
                      self.registry.definition(t), offered_qos, serialization_format)
        self.topics[name] = topic
        return topic

    def _channel(self, topic: Topic) -> int:
        sp = self._split
        sid = sp.schemas.get(topic.type)
        if sid is None:
            sid = sp.mcap.register_schema(topic.type, SCHEMA_ENCODING,
                                          topic.definition.encode())
            sp.schemas[topic.type] = sid
        topic.channel = sp.mcap.register_channel(
            topic.name, topic.serialization_format, sid,
            {"offered_qos_profiles": bagqos.to_yaml(topic.offered_qos),
             "topic_type_hash": topic.type_hash})
        return topic.channel

    # ------------------------------------------------------------- writing
    def _check_size(self) -> None:
        """Split before the next message once the open split's file reached ``max_bytes``
        (bytes reach the file when a chunk ends: full, or flushed)."""
        if self.max_bytes and self._split is not None and \
                self._split.sink.tell() >= self.max_bytes:
            self._split_due = True

    def write(self, topic: Topic, data: bytes, log_time_ns: int) -> None:
        """Write one serialized message of ``topic`` recorded at ``log_time_ns``."""
        sp = self._split
        if sp is None or self._split_due or (
                self.max_duration_ns and sp.start_ns is not None
                and log_time_ns - sp.start_ns >= self.max_duration_ns):
            sp = self._next_split()
        cid = topic.channel if topic.channel is not None else self._channel(topic)
        # sequence 0, as rosbag2's MCAP plugin writes every message (rosbag2_storage_mcap/
        # src/mcap_storage.cpp, write_lock_free)
        sp.mcap.add_message(cid, log_time_ns, data, log_time_ns, 0)
        topic.written += 1
        sp.counts[topic.name] = sp.counts.get(topic.name, 0) + 1
        if sp.start_ns is None:
            sp.start_ns = log_time_ns
        sp.start_ns = min(sp.start_ns, log_time_ns)
        sp.end_ns = max(sp.end_ns, log_time_ns)
        self._check_size()

    def flush(self) -> None:
        """End the current chunk now, so it survives a crash. A flushed chunk counts
        towards the size limit too: without this check a split grew by a chunk past it."""
        if self._split is not None:
            self._split.mcap.flush()
            self._check_size()

    def _next_split(self) -> _Split:
        if self._split is not None:
            self._close_split()
        name = f"{self.path.name}_{len(self.files)}.mcap"
        self._split = _Split(self.path / name, self.chunk_size, self.compression)
        self._split_due = False
        for topic in self.topics.values():
            topic.channel = None
        return self._split

    def _close_split(self) -> None:
        sp, self._split = self._split, None
        info = sp.info()
        doc = bagmeta.build([info], [t.info(sp.counts.get(n, 0)) for n, t in self.topics.items()
                                     if t.channel is not None])
        # rosbag2 Jazzy's record holds 'serialized_metadata' only (ros_distro is inside it;
        # the separate 'ROS_DISTRO' key of Iron is read, not written: mcap_storage.cpp
        # update_metadata / read_metadata)
        sp.mcap.add_metadata("rosbag2", {
            "serialized_metadata": bagmeta.dump(doc["rosbag2_bagfile_information"])})
        sp.mcap.finish()
        sp.sink.fsync()
        sp.sink.close()
        self.files.append(info)
        self._file_counts.append(dict(sp.counts))

    # ------------------------------------------------------------- closing
    def counters(self) -> dict[str, dict[str, int]]:
        """Per topic: messages received (as the node counted them) and written."""
        return {n: {"received": t.received, "written": t.written} for n, t in self.topics.items()}

    def close(self) -> dict:
        """Close the open split, write metadata.yaml; return a summary (counts, files)."""
        if self.closed:
            return self.summary()
        if self._split is not None:
            self._close_split()
        self.custom_data["kickcatch_ros.counters"] = json.dumps(self.counters(), sort_keys=True)
        topics = [t.info(t.written) for t in self.topics.values()]
        bagmeta.write(self.path, bagmeta.build(self.files, topics, self.custom_data))
        self.closed = True
        return self.summary()

    def summary(self) -> dict:
        return {"bag": str(self.path), "files": [f.path for f in self.files],
                "message_count": sum(t.written for t in self.topics.values()),
                "topics": self.counters()}

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
