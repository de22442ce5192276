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

import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from kickcatch_ros.bag import qos as bagqos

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
        "custom_data": {str(k): str(v) for k, v in (custom_data or {}).items()},
        "ros_distro": ros_distro(),
    }
    return {"rosbag2_bagfile_information": info}


def dump(doc: dict) -> str:
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)


def write(bag_dir: Path, doc: dict) -> Path:
    """Write ``metadata.yaml`` atomically (a reader never sees half a file)."""
    path = Path(bag_dir) / FILE_NAME
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(dump(doc))
    tmp.replace(path)
    return path


class MetadataError(ValueError):
    """metadata.yaml is missing fields or is not rosbag2 metadata."""


def read(bag_dir: Path) -> dict:
    """Parse and check ``<bag_dir>/metadata.yaml``; return its bagfile information."""
    path = Path(bag_dir) / FILE_NAME
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise MetadataError(f"{path}: not valid YAML: {exc}") from exc
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise MetadataError(f"{path}: no 'rosbag2_bagfile_information' mapping")
    need = ("version", "storage_identifier", "duration", "starting_time", "message_count",
            "topics_with_message_count", "relative_file_paths")
    missing = [k for k in need if k not in info]
    if missing:
        raise MetadataError(f"{path}: missing {missing}")
    return info


def topics_from(info: dict) -> list[TopicInfo]:
    """TopicInfo list of a parsed bagfile information mapping (any version >= 4)."""
    out = []
    for entry in info.get("topics_with_message_count") or []:
        tm = entry["topic_metadata"]
        out.append(TopicInfo(name=tm["name"], type=tm["type"],
                             type_hash=tm.get("type_description_hash", ""),
                             offered_qos=bagqos.from_yaml(tm.get("offered_qos_profiles")),
                             serialization_format=tm.get("serialization_format", "cdr"),
                             message_count=int(entry.get("message_count", 0))))
    return out
