"""rosbag2 ``metadata.yaml``, version 9 (the Jazzy format), written and read.

Field names follow rosbag2_storage's ``yaml.hpp`` (BagMetadata encode):
``version, storage_identifier, duration.nanoseconds,
starting_time.nanoseconds_since_epoch, message_count,
topics_with_message_count[].{topic_metadata.{name, type,
serialization_format, offered_qos_profiles, type_description_hash},
message_count}, compression_format, compression_mode, relative_file_paths,
files[].{path, starting_time, duration, message_count}, custom_data,
ros_distro``. From version 9 ``offered_qos_profiles`` is a YAML sequence
(see :mod:`kickcatch_ros.bag.qos`). MCAP chunk compression is storage-internal,
so ``compression_format`` and ``compression_mode`` stay empty as rosbag2
writes them for its MCAP plugin.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from kickcatch_ros.bag import qos as bagqos
from kickcatch_ros.bag import yamlout

VERSION = 9
FILE_NAME = "metadata.yaml"
STORAGE_ID = "mcap"


@dataclass
class TopicInfo:
    """One topic of a bag: its rosbag2 topic metadata and message count."""

    name: str
    type: str
    type_hash: str = ""
    offered_qos: list[dict] = field(default_factory=list)
    serialization_format: str = "cdr"
    message_count: int = 0

    def to_yaml(self) -> dict:
        return {"topic_metadata": {"name": self.name, "type": self.type,
                                   "serialization_format": self.serialization_format,
                                   "offered_qos_profiles": [bagqos.normalized(p)
                                                            for p in self.offered_qos],
                                   "type_description_hash": self.type_hash},
                "message_count": int(self.message_count)}


@dataclass
class FileInfo:
    """One split file: name relative to the bag directory, times in ns."""

    path: str
    start_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0

    def to_yaml(self) -> dict:
        return {"path": self.path,
                "starting_time": {"nanoseconds_since_epoch": int(self.start_ns)},
                "duration": {"nanoseconds": int(self.duration_ns)},
                "message_count": int(self.message_count)}


def ros_distro() -> str:
    return os.environ.get("ROS_DISTRO", "jazzy")


def build(files: list[FileInfo], topics: list[TopicInfo],
          custom_data: dict[str, str] | None = None) -> dict:
    """The ``rosbag2_bagfile_information`` document for these splits and topics."""
    used = [f for f in files if f.message_count]
    start = min((f.start_ns for f in used), default=0)
    end = max((f.start_ns + f.duration_ns for f in used), default=start)
    info = {
        "version": VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": int(end - start)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": int(sum(f.message_count for f in files)),
        "topics_with_message_count": [t.to_yaml() for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [f.to_yaml() for f in files],
        "custom_data": {str(k): str(v) for k, v in custom_data.items()} if custom_data else None,
        "ros_distro": ros_distro(),
    }
    return {"rosbag2_bagfile_information": info}


def dump(doc: dict) -> str:
    """YAML text of a metadata document, as rosbag2 (yaml-cpp) lays it out."""
    return yamlout.dump(doc)


def write(bag_dir: Path, doc: dict) -> Path:
    """Write ``metadata.yaml`` atomically (a reader never sees half a file)."""
    path = Path(bag_dir) / FILE_NAME
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(dump(doc))
    tmp.replace(path)
    return path


class MetadataError(ValueError):
    """metadata.yaml is missing fields or is not rosbag2 metadata (one line: file, field, why)."""


REQUIRED = {"version": int, "storage_identifier": str, "duration": dict, "starting_time": dict,
            "message_count": int, "topics_with_message_count": list,
            "relative_file_paths": list}
OPTIONAL = {"ros_distro": str, "custom_data": dict}
_KIND = {int: "an integer", str: "a string", list: "a list", dict: "a mapping"}
COUNTERS = "kickcatch_ros.counters"   # custom_data key: the recorder's JSON counters


def read(bag_dir: Path) -> dict:
    """Parse and check ``<bag_dir>/metadata.yaml``; return its bagfile information.

    Raises ``FileNotFoundError`` if it is missing and :class:`MetadataError`
    if it is not UTF-8 YAML, lacks a required field, or a field the reader
    uses has the wrong type (see :func:`check`).
    """
    path = Path(bag_dir) / FILE_NAME
    doc = _parse(path)
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise MetadataError(f"{path}: no 'rosbag2_bagfile_information' mapping")
    missing = [k for k in REQUIRED if k not in info]
    if missing:
        raise MetadataError(f"{path}: missing {missing}")
    check(path, info)
    return info


def _parse(path: Path):
    """The YAML document of ``path``; MetadataError if unreadable, not UTF-8 or not YAML."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise MetadataError(f"{path}: cannot be read ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MetadataError(f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                            f"{exc.start}), so not rosbag2 metadata") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MetadataError(f"{path}: not valid YAML ({bagqos.yaml_problem(exc)})") from None
    except RecursionError:
        raise MetadataError(f"{path}: not valid YAML (nested too deep)") from None


def _typed(path: Path, where: str, value, kind: type):
    """``value`` if it is of ``kind`` (an int is never a bool), else MetadataError."""
    if isinstance(value, kind) and not (kind is int and isinstance(value, bool)):
        return value
    if value is None:
        raise MetadataError(f"{path}: {where} is missing ({_KIND[kind]} expected)")
    raise MetadataError(f"{path}: {where} is {bagqos.shown(value)}, not {_KIND[kind]}")


def _count(path: Path, where: str, value) -> int:
    """``value`` if it is an integer >= 0 (a message count or ns), else MetadataError."""
    if _typed(path, where, value, int) < 0:
        raise MetadataError(f"{path}: {where} is {value}, not a count >= 0")
    return value


def check(path: Path, info: dict) -> None:
    """Check the type of every field the reader uses; MetadataError names the first bad one."""
    for key, kind in REQUIRED.items():
        _typed(path, key, info[key], kind)
    for key, kind in OPTIONAL.items():
        if info.get(key) is not None:
            _typed(path, key, info[key], kind)
    _count(path, "message_count", info["message_count"])
    _count(path, "duration.nanoseconds", info["duration"].get("nanoseconds"))
    _count(path, "starting_time.nanoseconds_since_epoch",
           info["starting_time"].get("nanoseconds_since_epoch"))
    for i, name in enumerate(info["relative_file_paths"]):
        if not _typed(path, f"relative_file_paths[{i}]", name, str):
            raise MetadataError(f"{path}: relative_file_paths[{i}] is empty")
    for i, entry in enumerate(info["topics_with_message_count"]):
        _check_topic(path, f"topics_with_message_count[{i}]", entry)
    _check_counters(path, (info.get("custom_data") or {}).get(COUNTERS))


def _check_topic(path: Path, where: str, entry) -> None:
    """One ``topics_with_message_count`` entry: names, types, count and offered QoS."""
    _typed(path, where, entry, dict)
    tm = _typed(path, f"{where}.topic_metadata", entry.get("topic_metadata"), dict)
    for key in ("name", "type"):
        _typed(path, f"{where}.topic_metadata.{key}", tm.get(key), str)
    for key in ("type_description_hash", "serialization_format"):
        if tm.get(key) is not None:
            _typed(path, f"{where}.topic_metadata.{key}", tm[key], str)
    _count(path, f"{where}.message_count", entry.get("message_count", 0))
    try:
        bagqos.from_yaml(tm.get("offered_qos_profiles"))
    except bagqos.QosError as exc:
        raise MetadataError(f"{path}: {where}.topic_metadata.offered_qos_profiles: {exc}") from None


def _check_counters(path: Path, raw) -> None:
    """The recorder's counters: JSON ``{topic: {received: int, written: int}}``, if present."""
    if raw is None:
        return
    where = f"custom_data.{COUNTERS}"
    try:
        counters = json.loads(_typed(path, where, raw, str))
    except json.JSONDecodeError as exc:
        raise MetadataError(f"{path}: {where}: not valid JSON ({exc.msg} at offset "
                            f"{exc.pos})") from None
    for topic, c in _typed(path, where, counters, dict).items():
        c = _typed(path, f"{where}[{topic!r}]", c, dict)
        for key in ("received", "written"):
            _count(path, f"{where}[{topic!r}].{key}", c.get(key))


def topics_from(info: dict) -> list[TopicInfo]:
    """TopicInfo list of a parsed, checked (:func:`read`) bagfile information mapping."""
    out = []
    for entry in info.get("topics_with_message_count") or []:
        tm = entry["topic_metadata"]
        out.append(TopicInfo(name=tm["name"], type=tm["type"],
                             type_hash=tm.get("type_description_hash") or "",
                             offered_qos=bagqos.from_yaml(tm.get("offered_qos_profiles")),
                             serialization_format=tm.get("serialization_format") or "cdr",
                             message_count=entry.get("message_count", 0)))
    return out
