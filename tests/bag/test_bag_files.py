"""The bag library without a ROS graph: writer, metadata, splits, damage and recovery, export."""
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from kickcatch_ros.bag import Bag, BagError, BagWriter, rebuild
from kickcatch_ros.bag import qos as bagqos
from kickcatch_ros.bag.export import export_csv
from kickcatch_ros.bag.schemas import TypeRegistry, installed_hash

POS = "kickcatch_interfaces/msg/ProofMassPosition"
CUR = "kickcatch_interfaces/msg/CoilCurrents"
DT = 500_000  # ns, 2 kHz


def encode(reg, type_name, k, **fields):
    ts = reg.typestore
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    cls = ts.types[type_name]
    msg = cls(header=Header(stamp=Time(sec=0, nanosec=k * DT), frame_id=""), **fields)
    return bytes(ts.serialize_cdr(msg, type_name))


def write_bag(path, n=400, **kw):
    """A synthetic 2 kHz run: position and currents per sample, record time = stamp."""
    w = BagWriter(path, **kw)
    pos = w.add_topic("/magnetic/position", POS, [bagqos.profile()])
    cur = w.add_topic("/magnetic/currents", CUR, [bagqos.profile(reliability="best_effort")])
    sent = {"/magnetic/position": [], "/magnetic/currents": []}
    for k in range(n):
        for topic, data in ((pos, encode(w.registry, POS, k, position=k * 1e-6)),
                            (cur, encode(w.registry, CUR, k,
                                         current=np.array([k * 1e-4, -k * 1e-4])))):
            topic.received += 1
            w.write(topic, data, k * DT)
            sent[topic.name].append(data)
    return w, sent


def test_schemas_are_complete_definitions_with_the_installed_hashes():
    reg = TypeRegistry()
    text = reg.definition(CUR)
    assert text.startswith("# Solenoid current measurement")
    assert "\nMSG: std_msgs/Header\n" in text and "\nMSG: builtin_interfaces/Time\n" in text
    assert "=" * 80 in text
    for t in (POS, CUR, "rosgraph_msgs/msg/Clock", "diagnostic_msgs/msg/DiagnosticArray",
              "rcl_interfaces/msg/Log", "kickcatch_interfaces/msg/MagneticState"):
        assert reg.type_hash(t) == installed_hash(t) == reg.typestore.hash_rihs01(t)
        assert reg.type_hash(t).startswith("RIHS01_")


def test_qos_profiles_in_the_v9_form():
    p = bagqos.normalized({"history": 1, "depth": 10, "reliability": 2, "durability": 2,
                           "deadline": {"sec": 0, "nsec": 0}, "lifespan": {"sec": 0, "nsec": 0},
                           "liveliness": 1, "liveliness_lease_duration": {"sec": 0, "nsec": 0},
                           "avoid_ros_namespace_conventions": False})
    assert (p["history"], p["reliability"], p["durability"], p["liveliness"]) == (
        "keep_last", "best_effort", "volatile", "automatic")
    assert bagqos.from_yaml(bagqos.to_yaml([p])) == [p]
    assert bagqos.profile()["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert bagqos.request_for([bagqos.profile(), p], 1000)["reliability"] == "best_effort"
    assert bagqos.request_for([bagqos.profile()], 1000)["reliability"] == "reliable"
    assert bagqos.offer_for([p], 100)["reliability"] == "best_effort"


def test_metadata_yaml_has_rosbag2_v9_fields(tmp_path):
    w, _ = write_bag(tmp_path / "b", n=50)
    w.close()
    info = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert set(info) >= {"duration", "starting_time", "message_count", "topics_with_message_count",
                         "compression_format", "compression_mode", "relative_file_paths",
                         "files", "custom_data", "ros_distro"}
    assert info["relative_file_paths"] == ["b_0.mcap"] and info["message_count"] == 100
    assert info["duration"] == {"nanoseconds": 49 * DT}
    tm = info["topics_with_message_count"][1]["topic_metadata"]
    assert tm["type"] == CUR and tm["serialization_format"] == "cdr"
    assert tm["type_description_hash"] == installed_hash(CUR)
    assert tm["offered_qos_profiles"][0]["reliability"] == "best_effort"     # a YAML sequence
    counters = json.loads(info["custom_data"]["kickcatch_ros.counters"])
    assert counters["/magnetic/position"] == {"received": 50, "written": 50}
    # the independent rosbags reader accepts the bag and agrees
    from rosbags.rosbag2 import Reader
    with Reader(tmp_path / "b") as r:
        assert r.message_count == 100
        assert {c.topic: c.digest for c in r.connections}["/magnetic/currents"] == installed_hash(CUR)


def test_splits_by_duration_and_size_and_mcap_ros2_decodes_them(tmp_path):
    w, sent = write_bag(tmp_path / "d", n=400, max_duration_ns=50_000_000, chunk_size=2048)
    summary = w.close()
    assert len(summary["files"]) == 4                      # 0.2 s in 0.05 s splits
    w2, _ = write_bag(tmp_path / "s", n=400, max_bytes=8 * 1024, chunk_size=1024)
    assert len(w2.close()["files"]) >= 3
    got = {t: [] for t in sent}
    for f in summary["files"]:
        with open(tmp_path / "d" / f, "rb") as fh:
            for schema, channel, message, decoded in make_reader(
                    fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                got[channel.topic].append(message.data)
                assert decoded.header.stamp.nanosec == message.log_time
    assert got == sent
    bag = Bag(tmp_path / "d")
    assert [s.message_count for s in bag.scans] == [200] * 4
    assert bag.info()["duration_s"] == pytest.approx(399 * DT * 1e-9)


def test_truncated_split_is_a_clear_error_and_recover_reads_complete_chunks(tmp_path):
    w, sent = write_bag(tmp_path / "t", n=400, max_duration_ns=100_000_000, chunk_size=2048)
    w.close()
    f = tmp_path / "t" / "t_1.mcap"
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(BagError, match=r"t_1\.mcap: truncated at byte \d+"):
        Bag(tmp_path / "t")
    bag = Bag(tmp_path / "t", recover=True)
    damaged = bag.scans[1]
    assert not damaged.closed and damaged.chunks > 0
    # the independent stream reader reads exactly as many messages before it fails
    n_stream = 0
    with pytest.raises(Exception):
        for rec in StreamReader(str(f)).records:
            n_stream += type(rec).__name__ == "Message"
    assert damaged.message_count == n_stream > 0
    got = [m.data for m in bag.messages(["/magnetic/position"])]
    # the intact first split (200 positions) and, after it, what the damaged one still holds
    assert got == sent["/magnetic/position"][:len(got)] and 200 < len(got) < 400
    report = rebuild(tmp_path / "t")
    assert report["recovered_files"][0]["to"] == "t_1.recovered.mcap"
    healed = Bag(tmp_path / "t")                           # no --recover needed any more
    assert healed.info()["message_count"] == bag.info()["message_count"] < 800
    assert (tmp_path / "t" / "metadata.yaml.bak").is_file() and f.is_file()


def test_corrupt_chunk_is_skipped_and_named(tmp_path):
    w, sent = write_bag(tmp_path / "c", n=200, chunk_size=2048, compression="none")
    w.close()
    f = tmp_path / "c" / "c_0.mcap"
    data = bytearray(f.read_bytes())
    i = data.index(sent["/magnetic/position"][100])         # inside an uncompressed chunk
    data[i + 10] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"c_0\.mcap: chunk at byte \d+ is corrupt \(CRC"):
        Bag(tmp_path / "c")
    bag = Bag(tmp_path / "c", recover=True)
    assert bag.scans[0].bad_chunks == 1 and bag.scans[0].closed
    assert 0 < bag.info()["message_count"] < 400


def test_missing_metadata_and_non_mcap_files(tmp_path):
    w, _ = write_bag(tmp_path / "m", n=20)
    w.close()
    (tmp_path / "m" / "metadata.yaml").unlink()
    with pytest.raises(BagError, match=r"metadata\.yaml: missing .*m_0\.mcap.*--recover"):
        Bag(tmp_path / "m")
    assert Bag(tmp_path / "m", recover=True).info()["message_count"] == 40
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world, not a bag")
    with pytest.raises(BagError, match=r"junk\.mcap: not an MCAP file"):
        Bag(junk)


def test_csv_export_flattens_fields_exactly(tmp_path):
    w, _ = write_bag(tmp_path / "e", n=30)
    w.close()
    report = export_csv(Bag(tmp_path / "e"), tmp_path / "csv")
    assert report["/magnetic/currents"]["rows"] == 30
    import csv
    rows = list(csv.DictReader(open(tmp_path / "csv" / "magnetic.currents.csv")))
    assert list(rows[0])[:4] == ["log_time_ns", "header.stamp.sec", "header.stamp.nanosec",
                                 "header.frame_id"]
    assert float(rows[7]["current[1]"]) == -7e-4 and int(rows[7]["log_time_ns"]) == 7 * DT
    pos = list(csv.DictReader(open(tmp_path / "csv" / "magnetic.position.csv")))
    assert [float(r["position"]) for r in pos] == [k * 1e-6 for k in range(30)]


def test_cli_reports_with_json_and_plots(tmp_path):
    w, _ = write_bag(tmp_path / "p", n=100)
    w.close()
    cli = [sys.executable, "-m", "kickcatch_ros.app.cli", "bag"]
    out = subprocess.run(cli + ["info", str(tmp_path / "p"), "--json"], capture_output=True,
                         text=True, check=True).stdout
    info = json.loads(out.strip().splitlines()[-1])
    assert info["message_count"] == 200 and "Topic: /magnetic/position" in out
    out = subprocess.run(cli + ["plot", str(tmp_path / "p"), "-o", str(tmp_path / "fig"),
                                "--json"], capture_output=True, text=True, check=True).stdout
    figs = json.loads(out.strip().splitlines()[-1])["figures"]
    assert figs["magnetic"]["status"] == "plotted" and figs["magnetic"]["samples"] == 100
    assert figs["sphere"]["status"] == "absent" and "no sphere topics" in figs["sphere"]["message"]
    assert (tmp_path / "fig" / "magnetic_actuator.pdf").stat().st_size > 1000
    for sub in ("record", "play", "info", "export", "plot"):
        assert subprocess.run(cli + [sub, "--help"], capture_output=True).returncode == 0


def test_resubscribe_reason_latches_only_while_nothing_was_received():
    from kickcatch_ros.bag import qos
    volatile = qos.request_for([], 1000)                    # subscribed before any publisher
    latched = [qos.profile(durability="transient_local")]
    assert volatile["durability"] == "volatile"
    assert qos.resubscribe_reason(volatile, latched, received=0) == "transient local"
    assert qos.resubscribe_reason(volatile, latched, received=1) is None   # no duplicates
    mixed = latched + [qos.profile()]
    assert qos.resubscribe_reason(volatile, mixed, received=0) is None     # not all latched
    assert qos.resubscribe_reason(qos.request_for(latched, 10), latched, 0) is None
    best = [qos.profile(reliability="best_effort")]
    assert qos.resubscribe_reason(volatile, best, received=5) == "best effort"


def test_a_flushed_chunk_that_reaches_the_size_limit_ends_the_split(tmp_path):
    """The recorder flushes partial chunks on a timer; a split whose file reached max_bytes
    by a flush ends before the next message, not a whole chunk later."""
    w, _ = write_bag(tmp_path / "s", n=50, max_bytes=4096, chunk_size=1 << 20,
                     compression="none")
    split = w._split
    w.flush()
    assert split.sink.tell() >= 4096
    topic = next(iter(w.topics.values()))
    w.write(topic, encode(w.registry, POS, 50, position=0.0), 50 * DT)
    assert w._split is not split          # the next message opened the next split
    w.close()
