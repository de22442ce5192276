"""Issue 14: bags open in Foxglove, laid out as rosbag2 Jazzy writes them.

Foxglove parses a ``ros2msg`` schema with ``@foxglove/rosmsg`` (``ros2``
option), which resolves a field type only against a ``MSG:`` line spelled
like the field (``MSG: std_msgs/Header`` for ``std_msgs/Header header``).
rosbag2 Jazzy writes exactly that (rosbag2_cpp ``LocalMessageDefinitionSource::
get_full_text``); the old ``MSG: std_msgs/msg/Header`` failed on every stamped
type, and the lenient python ``mcap_ros2`` never noticed.

* every type the project records: the schema text follows rosbag2's rule,
  checked against a line-by-line reading of the installed ``.msg`` files;
* a real bag (the project's writer, payloads from ``rclpy.serialization`` of
  the real interface types, split, zstd and lz4) is decoded message by
  message with Foxglove's libraries under node (tests/js/decode.mjs, versions
  pinned in tests/js/package.json, installed under build/npm/); counts match
  metadata.yaml and the decoded values match what was serialized;
* rosbag2's layout of metadata.yaml, the channel metadata and the
  ``rosbag2`` metadata record;
* bags written with the old delimiter still read and decode here (the reader
  and the replayer's sample-time rule use the bag's own schema text), while
  Foxglove rejects them: the node check is sensitive to the bug.

Only a missing ``node``/``npm`` skips the Foxglove checks; an npm install
that fails (the registry unreachable) is a failure.
"""
from __future__ import annotations

import array
import dataclasses
import fcntl
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer

from kickcatch_ros.bag import Bag, BagWriter
from kickcatch_ros.bag import metadata as bagmeta
from kickcatch_ros.bag import qos as bagqos
from kickcatch_ros.bag.schemas import (DELIMITER, PRIMITIVE_TYPES, TypeRegistry,
                                       _interface_file, msg_dependencies)

ROOT = Path(__file__).resolve().parents[2]
JS_DIR = ROOT / "tests" / "js"
NPM_DIR = ROOT / "build" / "npm"
DT = 500_000   # ns between samples (2 kHz)
N = 24         # messages per topic

# Every type the project's graphs publish (and so a recorder of all topics records):
# the custom interfaces, and the standard types the nodes and tests use.
CUSTOM = sorted(f"kickcatch_interfaces/msg/{p.stem}"
                for p in (ROOT / "msg_schemas" / "msg").glob("*.msg"))
STANDARD = ["std_msgs/msg/Int32", "geometry_msgs/msg/Vector3Stamped",
            "diagnostic_msgs/msg/DiagnosticArray", "rosgraph_msgs/msg/Clock",
            "rcl_interfaces/msg/Log", "rcl_interfaces/msg/ParameterEvent"]
TYPES = CUSTOM + STANDARD


def topic_of(type_name: str) -> str:
    pkg, _, name = type_name.split("/")
    return f"/foxglove/{pkg}/{name}"


# ------------------------------------------------------------ the schema rule
def msg_text(type_name: str) -> str:
    f = _interface_file(type_name, ".msg")
    assert f is not None, f"{type_name}: no installed .msg"
    return f.read_bytes().decode()


def spelled_fields(text: str, package: str) -> list[str]:
    """Message field types of a .msg text, read line by line (not rosbag2's regex)."""
    out = []
    for line in text.splitlines():
        words = line.split("#", 1)[0].split()
        if len(words) < 2:
            continue
        t = words[0].split("[", 1)[0]
        if "<=" in t or t in PRIMITIVE_TYPES:
            continue
        out.append(t if "/" in t else f"{package}/{t}")
    return out


def first_field_type(text: str) -> str | None:
    """The type of the first field (not a constant) of a .msg text."""
    for line in text.splitlines():
        words = line.split("#", 1)[0].split()
        if len(words) >= 2 and "=" not in line.split("#", 1)[0]:
            return words[0]
    return None


def expected_definition(type_name: str) -> tuple[str, list[str]]:
    """rosbag2's get_full_text, written out anew: depth first, sorted names, each once."""
    order: list[str] = []

    def full(t: str, spelled: str) -> str:
        text = msg_text(t)
        out = text
        for dep in sorted(set(spelled_fields(text, spelled.split("/")[0]))):
            if dep in order:
                continue
            order.append(dep)
            pkg, name = dep.split("/")[0], dep.split("/")[-1]
            out += f"\n{DELIMITER}\nMSG: {dep}\n" + full(f"{pkg}/msg/{name}", dep)
        return out

    return full(type_name, type_name), order


def test_schema_text_is_rosbag2_jazzys_for_every_recorded_type():
    assert len(CUSTOM) >= 12 and "kickcatch_interfaces/msg/CoilCurrents" in CUSTOM
    reg = TypeRegistry()
    for t in TYPES:
        text = reg.definition(t)
        want, order = expected_definition(t)
        assert text == want, t
        assert reg.dependencies(t) == order, t
        sections = text.split(f"\n{DELIMITER}\n")
        assert sections[0] == msg_text(t)              # the root's .msg, byte for byte
        names = [s.split("\n", 1)[0] for s in sections[1:]]
        assert all(n.startswith("MSG: ") for n in names), t
        names = [n[5:] for n in names]
        assert names == order and len(set(names)) == len(names), t       # each once
        assert not any("/msg/" in n for n in names), t                    # as spelled
        spelled = set()
        for s in sections:                 # every MSG: name is a field type spelled so
            body = s.split("\n", 1)[1] if s.startswith("MSG: ") else s
            own = s[5:].split("/")[0] if s.startswith("MSG: ") else t.split("/")[0]
            spelled.update(spelled_fields(body, own))
        assert set(names) == spelled, t
    # the orders rosbag2 writes (a std::set per type, depth first), spelled out
    assert reg.dependencies("geometry_msgs/msg/Vector3Stamped") == [
        "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"]
    assert reg.dependencies("diagnostic_msgs/msg/DiagnosticArray") == [
        "diagnostic_msgs/DiagnosticStatus", "diagnostic_msgs/KeyValue", "std_msgs/Header",
        "builtin_interfaces/Time"]
    assert reg.dependencies("rcl_interfaces/msg/ParameterEvent") == [
        "builtin_interfaces/Time", "rcl_interfaces/Parameter", "rcl_interfaces/ParameterValue"]
    assert reg.dependencies("kickcatch_interfaces/msg/CoilCurrents") == [
        "std_msgs/Header", "builtin_interfaces/Time"]
    assert reg.dependencies("std_msgs/msg/Int32") == []


def test_dependency_parser_follows_rosbag2s_regex():
    text = ("# a comment naming std_msgs/Header\n"
            "uint8 OK=0\n"
            "std_msgs/Header header\n"
            "  Point[] points   # bare: own package\n"
            "geometry_msgs/Vector3[<=3] bounded\n"
            "geometry_msgs/Vector3[2] fixed\n"
            "string<=8 name\n"
            "builtin_interfaces/msg/Time t\n"
            "\n"
            "float64 x\n")
    assert msg_dependencies(text, "pkg") == [
        "builtin_interfaces/msg/Time", "geometry_msgs/Vector3", "pkg/Point", "std_msgs/Header"]


# ------------------------------------------------------------ real messages
def message_class(type_name: str):
    import importlib
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


_INT_RANGE = {"int8": (-128, 127), "uint8": (0, 255), "int16": (-2**15, 2**15 - 1),
              "uint16": (0, 2**16 - 1), "int32": (-2**31, 2**31 - 1), "uint32": (0, 2**32 - 1),
              "int64": (-2**63, 2**63 - 1), "uint64": (0, 2**64 - 1)}


def _value(slot, k: int, i: int):
    """A deterministic value for a field of rosidl type ``slot`` (k: message, i: position)."""
    from rosidl_parser import definition as d
    if isinstance(slot, d.Array):
        return [_value(slot.value_type, k, i + j) for j in range(slot.size)]
    if isinstance(slot, d.AbstractSequence):
        n = (k + i) % 3 + 1
        if isinstance(slot, d.BoundedSequence):
            n = min(n, slot.maximum_size)
        return [_value(slot.value_type, k, i + j) for j in range(n)]
    if isinstance(slot, d.AbstractString):
        s = f"s{k}-{i} µm"
        return s[:slot.maximum_size] if getattr(slot, "maximum_size", None) else s
    if isinstance(slot, d.NamespacedType):
        return make_message("/".join([*slot.namespaces, slot.name]), k, i)
    t = slot.typename
    if t == "boolean":
        return (k + i) % 2 == 0
    if t in ("octet", "byte"):       # below 128: rosbags reads 'byte' as int8, ROS 2 as uint8
        return bytes([(k * 7 + i) % 128])
    if t == "char":
        return chr(65 + (k + i) % 26)
    if t in ("float", "double"):
        return (k * 4 + i) * 0.25 - 3.0           # exact in float32 too
    lo, hi = _INT_RANGE[t]
    if t in ("int64", "uint64"):
        return (1 << 60) + k * 1000 + i           # beyond 2**53: JS decodes a bigint
    return lo + (k * 37 + i * 11) % (hi - lo)


def make_message(type_name: str, k: int, i: int = 0):
    cls = message_class(type_name)
    msg = cls()
    for j, (name, slot) in enumerate(zip(cls.get_fields_and_field_types(), cls.SLOT_TYPES)):
        setattr(msg, name, _value(slot, k, i + j))
    return msg


def plain(value):
    """A message (rclpy or rosbags) or field as plain JSON-like data, as decode.mjs reports it."""
    import numpy as np
    if hasattr(value, "get_fields_and_field_types"):
        return {n: plain(getattr(value, n)) for n in value.get_fields_and_field_types()}
    if dataclasses.is_dataclass(value):   # rosbags; constants (upper case in ROS 2) left out
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not f.name.startswith("__") and not f.name.isupper()}
    if isinstance(value, (bytes, bytearray)):
        return value[0] if len(value) == 1 else list(value)
    if isinstance(value, (list, tuple, array.array, np.ndarray)):
        return [plain(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, np.generic):
        return plain(value.item())
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return value if abs(value) <= 2**53 - 1 else str(value)
    if isinstance(value, float):
        return None if not math.isfinite(value) else value
    return value


def legacy_definition(reg: TypeRegistry, type_name: str) -> str:
    """The schema text of the old writer: field order, 'MSG: pkg/msg/Type', texts stripped."""
    from rosbags.typesys.base import Nodetype
    reg.ensure(type_name)
    fields = reg.typestore.fielddefs

    def refs(t: str) -> list[str]:
        out = []
        for _, (node, arg) in fields[t][1]:
            if node == Nodetype.NAME:
                out.append(arg)
            elif node in (Nodetype.ARRAY, Nodetype.SEQUENCE) and arg[0][0] == Nodetype.NAME:
                out.append(arg[0][1])
        return out

    order, seen, stack = [], {type_name}, list(reversed(refs(type_name)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        order.append(dep)
        stack.extend(reversed(refs(dep)))
    parts = [msg_text(type_name).rstrip("\n")]
    parts += [f"{DELIMITER}\nMSG: {dep}\n{msg_text(dep).rstrip(chr(10))}" for dep in order]
    return "\n".join(parts) + "\n"


def write_bag(path: Path, legacy: bool = False, **kw) -> tuple[dict, dict]:
    """A bag of N messages of every type; returns ({topic: [rclpy msg]}, close summary)."""
    from rclpy.serialization import serialize_message
    w = BagWriter(path, **kw)
    sent: dict[str, list] = {}
    topics = []
    for t in TYPES:
        topic = w.add_topic(topic_of(t), t, [bagqos.profile()])
        if legacy:
            topic.definition = legacy_definition(w.registry, t)
        topics.append((topic, t))
    for k in range(N):
        for topic, t in topics:
            msg = make_message(t, k)
            topic.received += 1
            w.write(topic, serialize_message(msg), k * DT)
            sent.setdefault(topic.name, []).append(msg)
    return sent, w.close()


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("foxglove")
    new, summary = write_bag(tmp / "zstd", max_bytes=24_000, chunk_size=4096)
    _, lz4 = write_bag(tmp / "lz4", compression="lz4")
    _, legacy = write_bag(tmp / "legacy", legacy=True)
    return {"sent": new, "zstd": tmp / "zstd", "lz4": tmp / "lz4", "legacy": tmp / "legacy",
            "summary": summary}


# ------------------------------------------------------------ node + npm
def _npm_install() -> Path:
    """tests/js installed under build/npm/<hash of its manifests>; the directory to run in."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip(f"Foxglove decode check needs node and npm: not installed "
                    f"(node: {node or 'missing'}, npm: {npm or 'missing'})")
    manifests = [f for f in ("package.json", "package-lock.json") if (JS_DIR / f).exists()]
    digest = hashlib.sha256(b"".join((JS_DIR / f).read_bytes() for f in manifests)).hexdigest()
    target = NPM_DIR / digest[:16]
    NPM_DIR.mkdir(parents=True, exist_ok=True)
    with open(NPM_DIR / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)        # one install at a time (parallel runs)
        done = target / "node_modules" / ".kickcatch-installed"
        if not done.is_file():
            shutil.rmtree(target, ignore_errors=True)
            target.mkdir()
            for f in manifests:
                shutil.copy2(JS_DIR / f, target / f)
            cmd = [npm, "ci" if "package-lock.json" in manifests else "install",
                   "--no-audit", "--no-fund", "--loglevel=error"]
            env = dict(os.environ, npm_config_update_notifier="false")
            try:
                res = subprocess.run(cmd, cwd=target, env=env, capture_output=True, text=True,
                                     timeout=300)
            except subprocess.TimeoutExpired:
                pytest.fail(f"`{' '.join(cmd)}` in {target} took over 300 s: is the npm "
                            "registry reachable from this machine?")
            if res.returncode != 0:
                pytest.fail(f"`{' '.join(cmd)}` in {target} failed (exit {res.returncode}): "
                            "the npm registry may be unreachable, or a version pinned in "
                            f"tests/js/package.json is gone. npm said:\n"
                            f"{(res.stdout + res.stderr)[-3000:]}")
            done.write_text(" ".join(cmd) + "\n")
        shutil.copy2(JS_DIR / "decode.mjs", target / "decode.mjs")   # beside node_modules
    return target


@pytest.fixture(scope="module")
def foxglove():
    """decode(bag_dir) -> the report of tests/js/decode.mjs over the bag's splits."""
    where = _npm_install()

    def decode(bag_dir: Path, values: bool = False) -> dict:
        files = [str(bag_dir / f) for f in bagmeta.read(bag_dir)["relative_file_paths"]]
        flags = ["--values"] if values else []
        res = subprocess.run(["node", str(where / "decode.mjs"), *flags, *files], cwd=where,
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, f"decode.mjs failed:\n{res.stderr[-3000:]}"
        return json.loads(res.stdout)
    return decode


# ------------------------------------------------------------ tests
def test_foxglove_decodes_every_message_and_counts_match_metadata(bags, foxglove):
    for kind in ("zstd", "lz4"):
        bag_dir = bags[kind]
        info = bagmeta.read(bag_dir)
        report = foxglove(bag_dir, values=True)
        assert {n: s for n, s in report["schemas"].items() if not s["ok"]} == {}, kind
        assert set(report["schemas"]) == set(TYPES)
        failed = {t: r["errors"] for t, r in report["topics"].items() if r["failed"]}
        assert failed == {}, kind
        decoded = {t: r["decoded"] for t, r in report["topics"].items()}
        in_metadata = {e["topic_metadata"]["name"]: e["message_count"]
                       for e in info["topics_with_message_count"]}
        assert decoded == in_metadata == {topic_of(t): N for t in TYPES}, kind
        assert sum(decoded.values()) == info["message_count"] == Bag(bag_dir).info()[
            "message_count"]
        per_file = {Path(f["path"]).name: f["messages"] for f in report["files"]}
        assert per_file == {f["path"]: f["message_count"] for f in info["files"]}, kind
        for topic, msgs in bags["sent"].items():      # Foxglove sees what was serialized
            assert report["topics"][topic]["values"] == [plain(m) for m in msgs], (kind, topic)
            assert report["topics"][topic]["first"] == plain(msgs[0]), (kind, topic)
    assert len(bagmeta.read(bags["zstd"])["relative_file_paths"]) >= 3   # splits re-register


def test_bag_layout_is_rosbag2_jazzys(bags):
    bag_dir = bags["zstd"]
    text = (bag_dir / "metadata.yaml").read_text()
    info = yaml.safe_load(text)["rosbag2_bagfile_information"]
    assert list(info) == ["version", "storage_identifier", "duration", "starting_time",
                          "message_count", "topics_with_message_count", "compression_format",
                          "compression_mode", "relative_file_paths", "files", "custom_data",
                          "ros_distro"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["compression_format"] == info["compression_mode"] == ""
    assert info["relative_file_paths"] == [f["path"] for f in info["files"]] == [
        f"zstd_{i}.mcap" for i in range(len(info["files"]))]
    assert all(list(f) == ["path", "starting_time", "duration", "message_count"]
               for f in info["files"])
    reg = TypeRegistry()
    for entry in info["topics_with_message_count"]:
        tm = entry["topic_metadata"]
        assert list(entry) == ["topic_metadata", "message_count"]
        assert list(tm) == ["name", "type", "serialization_format", "offered_qos_profiles",
                            "type_description_hash"]
        assert tm["type_description_hash"] == reg.type_hash(tm["type"])
        assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", tm["type_description_hash"])
        assert tm["offered_qos_profiles"] == [bagqos.profile()]
        assert list(tm["offered_qos_profiles"][0]) == [
            "history", "depth", "reliability", "durability", "deadline", "lifespan",
            "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"]
    assert isinstance(info["ros_distro"], str) and info["ros_distro"]
    assert json.loads(info["custom_data"]["kickcatch_ros.counters"])
    # laid out as yaml-cpp writes it: sequences indented under their key, "" for empty
    # strings, no folded lines, no newline after the last line
    assert text.startswith("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: "
                           "mcap\n  duration:\n    nanoseconds: ")
    assert "\n  topics_with_message_count:\n    - topic_metadata:\n        name: " in text
    assert '\n  compression_format: ""\n  compression_mode: ""\n' in text
    assert "\n  relative_file_paths:\n    - zstd_0.mcap\n" in text
    assert not text.endswith("\n")
    assert bagmeta.dump(bagmeta.build([], [], {})).endswith("custom_data: ~\n  ros_distro: "
                                                            f"{bagmeta.ros_distro()}")
    for f in info["files"]:
        with open(bag_dir / f["path"], "rb") as fh:
            r = make_reader(fh)
            summary = r.get_summary()
            assert r.get_header().profile == "ros2"
            for sc in summary.schemas.values():
                assert sc.encoding == "ros2msg" and sc.data.decode() == reg.definition(sc.name)
            for ch in summary.channels.values():
                assert ch.message_encoding == "cdr"
                assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
                assert ch.metadata["topic_type_hash"] == reg.type_hash(
                    summary.schemas[ch.schema_id].name)
                assert ch.metadata["offered_qos_profiles"] == bagqos.to_yaml([bagqos.profile()])
                assert ch.metadata["offered_qos_profiles"].startswith(
                    "- history: keep_last\n  depth: 10\n  reliability: reliable\n")
            records = list(r.iter_metadata())
            assert [m.name for m in records] == ["rosbag2"]
            assert set(records[0].metadata) == {"serialized_metadata"}
            inner = yaml.safe_load(records[0].metadata["serialized_metadata"])
            assert inner["version"] == 9 and inner["files"][0]["path"] == f["path"]
            assert {m.sequence for _, _, m in r.iter_messages()} == {0}
    assert bagqos.to_yaml([]) == "[]" and bagqos.from_yaml("[]") == []


def test_bags_with_the_old_delimiter_still_read_here_but_not_in_foxglove(bags, foxglove):
    from kickcatch_ros.ros.topics import header_stamp_ns
    old, new = Bag(bags["legacy"]), Bag(bags["zstd"])
    schemas = {sc.name: sc.data.decode() for s in old.scans for sc in s.schemas.values()}
    assert "\nMSG: std_msgs/msg/Header\n" in schemas["kickcatch_interfaces/msg/CoilCurrents"]
    assert old.counts() == new.counts() == {topic_of(t): N for t in TYPES}
    stamped = {t for t in TYPES if first_field_type(msg_text(t)) == "std_msgs/Header"}
    assert "kickcatch_interfaces/msg/CoilCurrents" in stamped and len(stamped) >= 10
    decoded_new, got_old = {}, {}
    for m in new.messages():
        decoded_new.setdefault(m.topic, []).append(plain(new.decode(m)))
    for m in old.messages():        # decoded with the types of the bag's own schema text
        got_old.setdefault(m.topic, []).append(plain(old.decode(m)))
    assert got_old == decoded_new
    assert decoded_new == {t: [plain(x) for x in msgs] for t, msgs in bags["sent"].items()}
    for bag in (old, new):          # the replayer's sample-time rule: first field a Header
        fields = bag.registry.typestore.fielddefs
        for t in TYPES:
            first = fields[t][1][0][1]
            assert (first[1] == "std_msgs/msg/Header") == (t in stamped), (t, first)
        for m in bag.messages([topic_of("kickcatch_interfaces/msg/CoilCurrents")]):
            st = bag.decode(m).header.stamp
            assert header_stamp_ns(m.data) == st.sec * 1_000_000_000 + st.nanosec
    # Foxglove: with the old delimiter every stamped type fails to parse (the issue); the
    # parser only gets by where it resolves a name itself (builtin_interfaces/Time, bare names)
    report = foxglove(bags["legacy"])
    bad = {n for n, s in report["schemas"].items() if not s["ok"]}
    assert stamped <= bad <= {t for t in TYPES if TypeRegistry().dependencies(t)}
    for t in bad:
        assert "Expected 1 top level type definition for" in report["schemas"][t]["error"], t
        assert report["topics"][topic_of(t)]["failed"] == N, t
    assert "Expected 1 top level type definition for 'std_msgs/Header' but found 0" in (
        report["schemas"]["kickcatch_interfaces/msg/CoilCurrents"]["error"])
    assert report["topics"][topic_of("std_msgs/msg/Int32")]["decoded"] == N


def test_a_foreign_old_bag_decodes_from_its_schema_alone(tmp_path):
    """A type installed nowhere, with the old 'MSG: std_msgs/msg/Header', from the schema."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    own = "std_msgs/Header header\nfloat64[] values  # V\nstring note\n"
    text = (own + f"{DELIMITER}\nMSG: std_msgs/msg/Header\n" + msg_text("std_msgs/msg/Header")
            .rstrip() + f"\n{DELIMITER}\nMSG: builtin_interfaces/msg/Time\n"
            + msg_text("builtin_interfaces/msg/Time").rstrip() + "\n")
    ts = get_typestore(Stores.EMPTY)
    ts.register(get_types_from_msg(text, "legacy_msgs/msg/Reading"))
    Reading = ts.types["legacy_msgs/msg/Reading"]
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    import numpy as np
    path = tmp_path / "foreign_0.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="an older writer")
        sid = w.register_schema("legacy_msgs/msg/Reading", "ros2msg", text.encode())
        cid = w.register_channel("/reading", "cdr", sid, {"offered_qos_profiles": "",
                                                         "topic_type_hash": ""})
        for k in range(5):
            msg = Reading(header=Header(stamp=Time(sec=k, nanosec=7), frame_id="rig"),
                          values=np.array([k * 0.5, -1.0]), note=f"n{k}")
            w.add_message(cid, k * DT, bytes(ts.serialize_cdr(msg, "legacy_msgs/msg/Reading")),
                          k * DT, k)
        w.finish()
    bag = Bag(path)
    got = [bag.decode(m) for m in bag.messages()]
    assert [(g.header.stamp.sec, g.note, list(g.values)) for g in got] == [
        (k, f"n{k}", [k * 0.5, -1.0]) for k in range(5)]
    assert bag.registry.typestore.fielddefs["legacy_msgs/msg/Reading"][1][0][1][1] == (
        "std_msgs/msg/Header")


def test_metadata_yaml_layout_reads_back_as_written():
    """yaml-cpp's layout (yamlout) quotes what a YAML reader would take for something else."""
    from kickcatch_ros.bag import yamlout
    tricky = ["", "~", "null", "true", "no", "12", "-5", "- a", "a: b", "a:", "#x", "a #x",
              "x ", " x", "µm", "tab\there", "line\nbreak", 'q"uote', "back\\slash", "{j: 1}",
              "[1]", "@at", "2024-01-01", "1:30", ".nan", "?", ":", "a\x7fb", "\x00", "é",
              '{"/a": {"received": 1}}', "RIHS01_00ff", "/magnetic/position", "sim time"]
    doc = {"k": {s: s for s in tricky}, "l": tricky, "e": [], "m": {}, "n": None,
           "b": [True, False], "i": [0, -1, 2**63 - 1], "nested": [[1, 2], [], {"a": [{}]}]}
    assert yaml.safe_load(yamlout.dump(doc)) == doc
    assert yamlout.dump({"a": [], "b": None, "c": ""}) == 'a:\n  []\nb: ~\nc: ""'
    assert yamlout.dump([{"x": {"sec": 1}}]) == "- x:\n    sec: 1"
