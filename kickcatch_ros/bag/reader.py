"""Read rosbag2 MCAP bags, check them, and recover what a crash left behind (no rclpy).

:class:`Bag` opens a bag directory (or one ``.mcap`` file). Without
``recover`` it insists on an intact bag: metadata.yaml present and
consistent, every split closed and readable; otherwise it raises
:class:`BagError` naming the file and what is wrong, and how much
``recover=True`` can still offer. With ``recover`` it reads every complete
record of every split in the directory (the open split of a killed recorder,
a truncated or partly corrupt file) and reports the problems instead; a
metadata.yaml that is corrupt (not UTF-8 YAML, a field of the wrong type) is
then treated like a missing one: topics and counts come from the splits alone.
:func:`rebuild` then writes a complete copy of each damaged split
(``<split>.recovered.mcap``, the original is kept) and a new metadata.yaml
(the old one is kept as ``metadata.yaml.bak``, a corrupt one as
``metadata.yaml.corrupt``), so rosbag2 and this package open the bag
normally again.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from mcap.writer import CompressionType, Writer

from kickcatch_ros.bag import metadata as bagmeta
from kickcatch_ros.bag import qos as bagqos
from kickcatch_ros.bag.mcapfile import DirectSink, FileScan, scan
from kickcatch_ros.bag.schemas import TypeRegistry

_SPLIT = re.compile(r"_(\d+)(\.recovered)?\.mcap$")


class BagError(RuntimeError):
    """A bag cannot be read as asked; the message names the file and the problem."""


class BagMetadataError(BagError):
    """metadata.yaml is not valid rosbag2 metadata (not YAML, a field of the wrong type)."""


@dataclass
class BagMessage:
    """One recorded message: serialized CDR bytes and the record time (ns)."""

    topic: str
    type: str
    log_time_ns: int
    data: bytes
    file: str


def _split_key(p: Path) -> tuple:
    m = _SPLIT.search(p.name)
    return (int(m.group(1)) if m else 1 << 30, p.name)


def split_files(bag_dir: Path) -> list[Path]:
    """Every split in ``bag_dir`` in order; a ``.recovered`` copy replaces its original."""
    files = sorted(bag_dir.glob("*.mcap"), key=_split_key)
    recovered = {p.name.replace(".recovered.mcap", ".mcap") for p in files
                 if p.name.endswith(".recovered.mcap")}
    return [p for p in files if p.name not in recovered]


class Bag:
    """A bag opened for reading; see the module docstring for ``recover``."""

    def __init__(self, path: str | Path, recover: bool = False):
        self.path = Path(path)
        self.recover = recover
        self.problems: list[str] = []
        self.meta: dict | None = None
        self.meta_error: str | None = None     # why metadata.yaml was not usable (recover)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag directory or file")
        if self.path.is_file():
            self.dir, files = self.path.parent, [self.path]
        else:
            self.dir, files = self.path, self._files()
        self.scans: list[FileScan] = [scan(f) for f in files]
        for s in self.scans:
            if not s.ok:
                self.problems.append(f"{s.path}: {s.describe()}")
        if not recover:
            self._check()
        self.registry = TypeRegistry()
        for s in self.scans:
            for schema in s.schemas.values():
                if schema.data:
                    self.registry.add_definition(schema.name, schema.data.decode())

    # ----------------------------------------------------------- opening
    def _files(self) -> list[Path]:
        try:
            self.meta = bagmeta.read(self.path)
        except FileNotFoundError:
            if not self.recover:
                found = [p.name for p in split_files(self.path)]
                raise BagError(
                    f"{self.path / bagmeta.FILE_NAME}: missing (the recorder did not close the "
                    f"bag, e.g. it was killed); splits present: {found or 'none'}; "
                    "--recover reads what they hold") from None
            self.problems.append(f"{self.path / bagmeta.FILE_NAME}: missing")
        except bagmeta.MetadataError as exc:
            if not self.recover:
                raise BagMetadataError(f"{exc}; --recover reads the splits alone") from None
            self.meta_error = str(exc)
            self.problems.append(f"{exc}; ignored, topics and counts from the splits")
        if self.recover or self.meta is None:
            files = split_files(self.path)
        else:
            files = [self.path / f for f in self.meta["relative_file_paths"]]
            missing = [str(f) for f in files if not f.is_file()]
            if missing:
                raise BagError(f"{missing[0]}: listed in metadata.yaml but missing")
        if not files:
            raise BagError(f"{self.path}: no .mcap split files")
        return files

    def _check(self) -> None:
        for s in self.scans:
            if not s.ok:
                raise BagError(
                    f"{s.path}: {s.describe()}. Readable with --recover: {s.message_count} "
                    f"messages in {s.chunks} complete chunks (bytes 0..{s.readable_bytes} "
                    f"of {s.size})")
        if self.meta is not None:
            counts = self.counts()
            for t in bagmeta.topics_from(self.meta):
                if counts.get(t.name, 0) != t.message_count:
                    raise BagError(f"{self.dir / bagmeta.FILE_NAME}: topic {t.name} has "
                                   f"{t.message_count} messages in metadata but "
                                   f"{counts.get(t.name, 0)} in the splits")

    # ----------------------------------------------------------- contents
    def topics(self) -> dict[str, bagmeta.TopicInfo]:
        """Topic name -> TopicInfo (type, hash, offered QoS, count in the readable splits)."""
        out: dict[str, bagmeta.TopicInfo] = {}
        if self.meta is not None and not self.recover:
            out = {t.name: t for t in bagmeta.topics_from(self.meta)}
        for s in self.scans:
            for cid, ch in s.channels.items():
                schema = s.schemas.get(ch.schema_id)
                t = out.get(ch.topic)
                if t is None:
                    t = out[ch.topic] = bagmeta.TopicInfo(
                        ch.topic, schema.name if schema else "",
                        ch.metadata.get("topic_type_hash", ""),
                        self._channel_qos(s, ch), ch.message_encoding, 0)
        counts = self.counts()
        for name, t in out.items():
            t.message_count = counts.get(name, 0)
        return out

    def _channel_qos(self, s: FileScan, ch) -> list[dict]:
        """A channel's offered QoS; a broken value is a BagError, or with recover a problem."""
        try:
            return bagqos.from_yaml(ch.metadata.get("offered_qos_profiles"))
        except bagqos.QosError as exc:
            problem = f"{s.path}: channel {ch.topic}: offered_qos_profiles {exc}"
            if not self.recover:
                raise BagError(problem) from None
            if problem not in self.problems:
                self.problems.append(problem)
            return []

    def counts(self) -> dict[str, int]:
        """Messages per topic in the readable splits."""
        out: dict[str, int] = {}
        for s in self.scans:
            for cid, n in s.counts.items():
                topic = s.channels[cid].topic if cid in s.channels else f"<channel {cid}>"
                out[topic] = out.get(topic, 0) + n
        return out

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in file order (= arrival order at the recorder), split by split."""
        want = None if topics is None else {_absolute(t) for t in topics}
        for s in self.scans:
            full = scan(s.path, keep=True)
            for cid, t, _, data in full.messages:
                ch = full.channels.get(cid)
                if ch is None or (want is not None and ch.topic not in want):
                    continue
                schema = full.schemas.get(ch.schema_id)
                yield BagMessage(ch.topic, schema.name if schema else "", t, data, s.path.name)

    def decode(self, msg: BagMessage):
        """A message's CDR bytes as a rosbags message object (types from the bag's schemas)."""
        try:
            return self.registry.decode(msg.data, msg.type)
        except KeyError:
            self.registry.ensure(msg.type)
            return self.registry.decode(msg.data, msg.type)

    def counters(self) -> dict | None:
        """The recorder's per-topic received/written counters, if it closed the bag."""
        raw = ((self.meta or {}).get("custom_data") or {}).get("kickcatch_ros.counters")
        return json.loads(raw) if raw else None

    def info(self) -> dict:
        """Topics, types, counts, duration and splits, as plain data (JSON-ready)."""
        starts = [s.start_ns for s in self.scans if s.start_ns is not None]
        ends = [s.end_ns for s in self.scans if s.end_ns is not None]
        start, end = (min(starts), max(ends)) if starts else (0, 0)
        topics = self.topics()
        return {
            "bag": str(self.path), "storage_identifier": "mcap",
            "version": (self.meta or {}).get("version"),
            "ros_distro": (self.meta or {}).get("ros_distro"),
            "intact": not self.problems,
            "recovered": self.recover,
            "start_ns": start, "end_ns": end, "duration_s": (end - start) * 1e-9,
            "message_count": sum(t.message_count for t in topics.values()),
            "size_bytes": sum(s.size for s in self.scans),
            "topics": [{"name": t.name, "type": t.type, "count": t.message_count,
                        "type_hash": t.type_hash, "serialization_format": t.serialization_format,
                        "qos": [{"reliability": q["reliability"], "durability": q["durability"]}
                                for q in t.offered_qos]}
                       for t in sorted(topics.values(), key=lambda t: t.name)],
            "files": [{"path": s.path.name, "messages": s.message_count, "chunks": s.chunks,
                       "closed": s.closed, "status": "ok" if s.ok else "damaged",
                       "problems": s.problems, "start_ns": s.start_ns or 0,
                       "duration_ns": (s.end_ns or 0) - (s.start_ns or 0)}
                      for s in self.scans],
            "problems": list(self.problems),
            "counters": self.counters(),
        }


def _absolute(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def format_info(info: dict) -> str:
    """Human-readable info, laid out like ``ros2 bag info``."""
    lines = [f"Files:             {', '.join(f['path'] for f in info['files'])}",
             f"Bag size:          {info['size_bytes'] / 1024:.1f} KiB",
             "Storage id:        mcap",
             f"ROS Distro:        {info['ros_distro'] or '(no metadata.yaml)'}",
             f"Duration:          {info['duration_s']:.9f}s",
             f"Start:             {info['start_ns'] * 1e-9:.9f} s",
             f"End:               {info['end_ns'] * 1e-9:.9f} s",
             f"Messages:          {info['message_count']}",
             "Topic information:"]
    counters = info.get("counters") or {}
    for t in info["topics"]:
        c = counters.get(t["name"])
        extra = f" | Received: {c['received']}" if c else ""
        lines.append(f"  Topic: {t['name']} | Type: {t['type']} | Count: {t['count']}{extra} | "
                     f"Serialization Format: {t['serialization_format']}")
    lines.append("Splits:")
    for f in info["files"]:
        lines.append(f"  {f['path']}: {f['messages']} messages, {f['chunks']} chunks, "
                     f"{f['duration_ns'] * 1e-9:.3f} s, {f['status']}")
        lines.extend(f"    ! {p}" for p in f["problems"])
    if info["problems"] and info["recovered"]:
        lines.append(f"Recovered {info['message_count']} messages from a damaged bag:")
        lines.extend(f"  - {p}" for p in info["problems"])
    return "\n".join(lines)


# ------------------------------------------------------------------ rebuild
def _rewrite(s: FileScan, out: Path) -> FileScan:
    """A complete MCAP copy of what ``s`` holds readable (same schemas, channels, messages)."""
    full = scan(s.path, keep=True)
    sink = DirectSink(out)
    w = Writer(sink, compression=CompressionType.ZSTD)
    w.start(profile=full.header.profile if full.header else "ros2",
            library="kickcatch_ros bag recover")
    sids = {sid: w.register_schema(sc.name, sc.encoding, sc.data)
            for sid, sc in full.schemas.items()}
    cids = {cid: w.register_channel(ch.topic, ch.message_encoding, sids.get(ch.schema_id, 0),
                                    dict(ch.metadata))
            for cid, ch in full.channels.items()}
    for cid, t, pt, data in full.messages:
        if cid in cids:
            w.add_message(cids[cid], t, data, pt)
    w.finish()
    sink.fsync()
    sink.close()
    return scan(out)


def rebuild(path: str | Path) -> dict:
    """Make a damaged bag readable again; return what was recovered.

    Each damaged split gets a complete copy ``<name>.recovered.mcap`` (the
    original stays untouched); metadata.yaml is rewritten to list the intact
    splits and the copies (an old one is kept as ``metadata.yaml.bak``, a
    corrupt one as ``metadata.yaml.corrupt``: topics and counts then come
    from the splits alone).
    """
    bag = Bag(path, recover=True)
    if bag.path.is_file():
        raise BagError(f"{bag.path}: rebuild needs the bag directory, not one file")
    scans, recovered = [], []
    for s in bag.scans:
        if s.ok:
            scans.append(s)
            continue
        out = s.path.with_name(s.path.name.replace(".mcap", ".recovered.mcap"))
        if out.exists():
            out.unlink()
        scans.append(_rewrite(s, out))
        recovered.append({"from": s.path.name, "to": out.name, "messages": s.message_count,
                          "problems": s.problems})
    topics = Bag(path, recover=True).topics()
    files = [bagmeta.FileInfo(s.path.name, s.start_ns or 0,
                              (s.end_ns or 0) - (s.start_ns or 0), s.message_count)
             for s in scans]
    old, kept = bag.dir / bagmeta.FILE_NAME, None
    if old.exists():
        kept = bagmeta.FILE_NAME + (".corrupt" if bag.meta_error else ".bak")
        old.replace(bag.dir / kept)
    custom = {"kickcatch_ros.recovered": json.dumps(recovered)}
    bagmeta.write(bag.dir, bagmeta.build(files, list(topics.values()), custom))
    return {"bag": str(bag.dir), "recovered_files": recovered, "old_metadata": kept,
            "message_count": sum(f.message_count for f in files),
            "files": [f.path for f in files]}
