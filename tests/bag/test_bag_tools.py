"""Issue 11: the bag tools on a corrupt metadata.yaml, and ``record --duration``.

A corrupt metadata.yaml (binary bytes, a field of the wrong type, a broken
``offered_qos_profiles``) is one line ``kickcatch bag: error: ...`` naming
the file and the field, exit 2; with ``--recover`` the metadata comes from
the MCAP splits alone and every message is read. Bags are written without
ROS (``write_bag`` of test_bag_files); the duration test runs a real
real-time plant and a recorder with ``max_duration_s``.
"""
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from kickcatch_ros.app import cli as kickcatch_cli
from kickcatch_ros.bag import Bag, BagError, rebuild
from test_bag_files import write_bag

KICKCATCH = str(Path(sys.executable).with_name("kickcatch"))   # the console script
N = 30                                                          # samples per topic
TOPICS = ("/magnetic/currents", "/magnetic/position")
PREFIX = "kickcatch bag: error: "


def closed_bag(path: Path) -> dict:
    """A closed bag of N samples on TOPICS; return the payloads sent per topic."""
    w, sent = write_bag(path, n=N)
    w.close()
    return sent


def edited(change):
    """A corruption that edits the parsed bagfile information with ``change(info)``."""
    def corrupt(meta: Path) -> None:
        doc = yaml.safe_load(meta.read_text())
        change(doc["rosbag2_bagfile_information"])
        meta.write_text(yaml.safe_dump(doc, sort_keys=False))
    return corrupt


def topic(i: int, key: str, value):
    return edited(lambda info: info["topics_with_message_count"][i].__setitem__(key, value))


def topic_meta(key: str, value, i: int = 0):
    return edited(lambda info: info["topics_with_message_count"][i]["topic_metadata"]
                  .__setitem__(key, value))


def top(key: str, value):
    return edited(lambda info: info.__setitem__(key, value))


def binary(meta: Path) -> None:
    """Random bytes that are not UTF-8 (a lone continuation byte first)."""
    meta.write_bytes(b"\x80" + random.Random(11).randbytes(600))


QOS_FIELD = "topics_with_message_count[0].topic_metadata.offered_qos_profiles"
# The reported cases: name -> (corruption, what the error says about it)
REPORTED = {
    "binary": (binary, "not UTF-8 text"),
    "message_count": (top("message_count", "abc"), "message_count is 'abc', not an integer"),
    "topic message_count": (topic(1, "message_count", "abc"),
                            "topics_with_message_count[1].message_count is 'abc'"),
    "qos unparsable": (topic_meta("offered_qos_profiles", "[{history: keep_last"),
                       f"{QOS_FIELD}: not valid YAML"),
    "qos non-mappings": (topic_meta("offered_qos_profiles", "- 1\n- keep_last"),
                         f"{QOS_FIELD}: profile 0: 1 is not a QoS profile mapping"),
}
# Every other field the reader uses, of the wrong type
FIELDS = {
    "control bytes": (lambda m: m.write_bytes(b"\x00\x01\x02 rosbag2"), "not valid YAML"),
    "not a mapping": (lambda m: m.write_text("- just\n- a list\n"),
                      "no 'rosbag2_bagfile_information' mapping"),
    "version": (top("version", "nine"), "version is 'nine', not an integer"),
    "storage_identifier": (top("storage_identifier", 5), "storage_identifier is 5"),
    "duration": (top("duration", "long"), "duration is 'long', not a mapping"),
    "duration ns": (top("duration", {"nanoseconds": "x"}), "duration.nanoseconds is 'x'"),
    "starting_time ns": (top("starting_time", {"nanoseconds_since_epoch": 1.5}),
                         "starting_time.nanoseconds_since_epoch is 1.5"),
    "count bool": (top("message_count", True), "message_count is True, not an integer"),
    "count negative": (top("message_count", -1), "message_count is -1, not a count >= 0"),
    "topics": (top("topics_with_message_count", "none"),
               "topics_with_message_count is 'none', not a list"),
    "topic entry": (edited(lambda i: i["topics_with_message_count"].append("x")),
                    "topics_with_message_count[2] is 'x', not a mapping"),
    "topic_metadata": (topic(0, "topic_metadata", [1]),
                       "topics_with_message_count[0].topic_metadata is [1], not a mapping"),
    "topic name": (topic_meta("name", 5), "topic_metadata.name is 5, not a string"),
    "topic type": (topic_meta("type", None), "topic_metadata.type is missing"),
    "type hash": (topic_meta("type_description_hash", 7),
                  "topic_metadata.type_description_hash is 7"),
    "serialization": (topic_meta("serialization_format", []),
                      "topic_metadata.serialization_format is []"),
    "qos not a list": (topic_meta("offered_qos_profiles", "reliable"),
                       f"{QOS_FIELD}: is 'reliable', not a list of QoS profiles"),
    "qos depth": (topic_meta("offered_qos_profiles", [{"depth": "deep"}]),
                  f"{QOS_FIELD}: profile 0: depth is 'deep', not an integer"),
    "qos deadline": (topic_meta("offered_qos_profiles", [{"deadline": "never"}]),
                     f"{QOS_FIELD}: profile 0: deadline is 'never'"),
    "files": (top("relative_file_paths", "b_0.mcap"),
              "relative_file_paths is 'b_0.mcap', not a list"),
    "file name": (top("relative_file_paths", [3]), "relative_file_paths[0] is 3, not a string"),
    "ros_distro": (top("ros_distro", 3), "ros_distro is 3, not a string"),
    "custom_data": (top("custom_data", "x"), "custom_data is 'x', not a mapping"),
    "counters json": (top("custom_data", {"kickcatch_ros.counters": "{oops"}),
                      "custom_data.kickcatch_ros.counters: not valid JSON"),
    "counters type": (top("custom_data", {"kickcatch_ros.counters":
                                          json.dumps({"/a": {"received": "x", "written": 1}})}),
                      "custom_data.kickcatch_ros.counters['/a'].received is 'x'"),
}


def corrupt_bag(tmp_path: Path, corruption) -> tuple[Path, dict, bytes]:
    """A closed bag whose metadata.yaml is then corrupted; (dir, payloads sent, bad bytes)."""
    bag = tmp_path / "b"
    sent = closed_bag(bag)
    corruption(bag / "metadata.yaml")
    return bag, sent, (bag / "metadata.yaml").read_bytes()


def check_recovered(bag: Path, sent: dict) -> None:
    """--recover: topics, counts and every message from the MCAP split alone."""
    b = Bag(bag, recover=True)
    assert b.meta is None and "metadata.yaml" in b.problems[0]
    info = b.info()
    assert {t["name"]: t["count"] for t in info["topics"]} == {t: N for t in TOPICS}
    assert {t["name"]: t["type"].rsplit("/", 1)[1] for t in info["topics"]} == {
        "/magnetic/currents": "CoilCurrents", "/magnetic/position": "ProofMassPosition"}
    got = {t: [] for t in TOPICS}
    for m in b.messages():
        got[m.topic].append(m.data)
    assert got == sent


@pytest.mark.parametrize("case", sorted(REPORTED))
def test_reported_corrupt_metadata_is_one_line_exit_2_and_recover_reads_the_splits(
        case, tmp_path):
    corruption, says = REPORTED[case]
    bag, sent, bad = corrupt_bag(tmp_path, corruption)
    meta = bag / "metadata.yaml"
    res = subprocess.run([KICKCATCH, "bag", "info", str(bag)], capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and res.stderr.count("\n") == 1, res.stderr
    assert res.stderr.startswith(f"{PREFIX}{meta}: ") and says in res.stderr, res.stderr
    res = subprocess.run([KICKCATCH, "bag", "info", "--recover", "--json", str(bag)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout.strip().splitlines()[-1])
    assert {t["name"]: t["count"] for t in info["topics"]} == {t: N for t in TOPICS}
    assert info["message_count"] == 2 * N and says in info["problems"][0]
    check_recovered(bag, sent)
    assert meta.read_bytes() == bad                         # reading never rewrites it


@pytest.mark.parametrize("case", sorted(FIELDS))
def test_every_used_metadata_field_is_type_checked(case, tmp_path, capsys):
    corruption, says = FIELDS[case]
    bag, sent, _ = corrupt_bag(tmp_path, corruption)
    with pytest.raises(BagError, match="metadata.yaml: ") as err:
        Bag(bag)
    assert says in str(err.value) and "\n" not in str(err.value)
    assert kickcatch_cli.main(["bag", "export", str(bag), "--csv", str(tmp_path / "csv")]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(PREFIX) and says in lines[0], lines
    check_recovered(bag, sent)


def test_rebuild_keeps_a_corrupt_metadata_yaml_as_metadata_yaml_corrupt(tmp_path):
    bag, sent, bad = corrupt_bag(tmp_path, binary)
    res = subprocess.run([KICKCATCH, "bag", "info", "--recover", "--rebuild-metadata", str(bag)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "old metadata.yaml kept as metadata.yaml.corrupt" in res.stdout
    assert (bag / "metadata.yaml.corrupt").read_bytes() == bad
    assert not (bag / "metadata.yaml.bak").exists()
    healed = Bag(bag)                                       # intact again, no --recover
    assert not healed.problems and healed.info()["message_count"] == 2 * N
    assert [m.data for m in healed.messages(["/magnetic/position"])] == sent["/magnetic/position"]
    rebuild(bag)                                            # a valid one is a .bak, as before
    assert (bag / "metadata.yaml.bak").is_file()
    assert (bag / "metadata.yaml.corrupt").read_bytes() == bad


def test_broken_qos_of_an_mcap_channel_is_an_error_or_with_recover_a_problem(tmp_path):
    from mcap.writer import Writer
    path = tmp_path / "q.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        cid = w.register_channel("/probe", "cdr", 0, {"offered_qos_profiles": "- [unclosed"})
        w.add_message(cid, 1, b"\x00\x01\x00\x00", 1)
        w.finish()
    with pytest.raises(BagError, match=r"q\.mcap: channel /probe: offered_qos_profiles not "
                                       r"valid YAML"):
        Bag(path).info()
    b = Bag(path, recover=True)
    assert b.info()["topics"][0]["qos"] == [] and "offered_qos_profiles" in b.problems[0]
    assert kickcatch_cli.main(["bag", "info", str(path)]) == 1   # damaged split, not metadata


# ----------------------------------------------------------------- record --duration
DURATION_S = 2.0
# The span's lower bound: the plant publishes every 0.5 ms, so the last message before
# the end is ~1 ms old unless the loaded 2-core machine stalls the plant; 0.25 s (500
# periods) allows for such a stall and still tells "stopped early" apart.
SPAN_SLACK_S = 0.25
# The exit's upper bound: after the end the recorder closes the bag (fsync, metadata),
# destroys its node and shuts rclpy down, 0.2..0.5 s here; 2 s allows for load.
EXIT_SLACK_S = 2.0


@pytest.mark.ros
def test_record_duration_counts_from_the_first_message_and_writes_nothing_later(tmp_path):
    """``max_duration_s``: every written message reached the recorder within the duration,
    counted from the first written message; the recorder ends by itself that long after."""
    from test_bag import SEED, has_lines, last_json, plant_args, recorder_args

    from kickcatch_ros.launch import Graph
    topics = ("/magnetic/position", "/magnetic/currents", "/magnetic/ground_truth")
    with Graph(dict(os.environ), echo=False) as graph:
        plant = graph.start("plant", "plant_simulator", plant_args(clock_mode="realtime",
                                                                   seed=SEED))
        rec = graph.start("rec", "recorder", recorder_args(
            tmp_path / "d", use_sim_time=False, topics=",".join(topics),
            max_duration_s=DURATION_S))
        assert rec.proc.wait(120) == 0, rec.lines[-10:]    # it ends by itself
        exited_ns = time.time_ns()
        assert plant.proc.poll() is None                   # the plant published throughout
        time.sleep(0.1)                                    # output pump
        summary = last_json(rec.lines)
    log_times, counts = [], {}
    for f in sorted((tmp_path / "d").glob("*.mcap")):      # the independent mcap reader
        with open(f, "rb") as fh:
            for _, channel, message in make_reader(fh).iter_messages():
                log_times.append(message.log_time)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert log_times, f"nothing written: {summary}"     # (the clock ran out in discovery)
    first, last = min(log_times), max(log_times)
    span = (last - first) * 1e-9
    print(f"duration {DURATION_S} s: span {span:.4f} s, exit {(exited_ns - first) * 1e-9:.3f} s "
          f"after the first message; after the end {summary.get('after_duration')}")
    assert DURATION_S - SPAN_SLACK_S <= span <= DURATION_S, span
    assert DURATION_S <= (exited_ns - first) * 1e-9 <= DURATION_S + EXIT_SLACK_S
    for t in topics:                                       # nothing received before it lost
        assert summary["topics"][t]["received"] == summary["topics"][t]["written"] == counts[t]
    assert has_lines(rec, "first message written: recording 2.0 s from now")
