"""Record and replay real lock-step runs: plant, commander and recorder as OS processes.

Each recorded run: ``plant_simulator`` (lock-step, one seed) and a commander
(``open_loop_kick``, 0.2 s of plant time), recorded by one or more
``recorder`` processes with sim time. The bags are then checked with the
independent ``mcap`` / ``mcap_ros2`` / ``rosbags`` readers, replayed, compared
between runs, and, for a recorder killed with SIGKILL, recovered.
"""
import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

import rclpy  # ROS is no option here: a missing rclpy fails the suite
from mcap.exceptions import McapError  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_helpers import Spinner, wait_until  # noqa: E402

from kickcatch_ros.bag import Bag, BagError  # noqa: E402
from kickcatch_ros.bag.schemas import installed_hash  # noqa: E402
from kickcatch_ros.launch import Graph, share_dir  # noqa: E402
from kickcatch_ros.ros.topics import message_class  # noqa: E402
from kickcatch_ros.ros.topics import header_stamp_ns  # noqa: E402

pytestmark = pytest.mark.ros

SEED = 5
DURATION_S = 0.2
SAMPLES = 401                      # stamps 0, 0.5 ms, ..., 0.2 s
PLANT_TOPICS = ("/clock", "/magnetic/position", "/magnetic/currents", "/magnetic/ground_truth")
SENSORS = ("/clock", "/magnetic/position", "/magnetic/currents")
COIL = "/magnetic/cmd/coil_voltage"
KICK = "/magnetic/cmd/piezo_kick"
DEEP = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE)
CLI = [sys.executable, "-m", "kickcatch_ros.app.cli", "bag"]
# Controllers whose recorded commands a lock-step replay must reproduce exactly:
# (executable, parameters). The flatness controller joins this list when it exists.
CONTROLLERS = [("open_loop_kick", {"duration_s": DURATION_S})]


def ros_args(**params) -> list[str]:
    args = ["--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    return args


def plant_args(**params) -> list[str]:
    p = share_dir() / "params"   # node file first, then the shared '/**' file (README)
    return (["--ros-args", "--params-file", str(p / "plant_simulator.yaml"),
             "--params-file", str(p / "magnetic_actuator.yaml")] + ros_args(**params)[1:])


def recorder_args(out, **params) -> list[str]:
    base = {"output": out, "use_sim_time": True, "discovery_period_s": 0.05,
            "chunk_size_bytes": 16384}
    return ros_args(**(base | params))


def last_json(lines) -> dict:
    return json.loads(next(line for line in reversed(lines) if line.startswith("{")))


def has_lines(node, *needles) -> bool:
    return all(any(n in line for line in node.lines) for n in needles)


def by_stamp(bag: Bag, topic: str) -> dict[int, bytes]:
    """Sample stamp -> payload; every repeat of a stamp (lock-step re-offers) is identical."""
    out: dict[int, bytes] = {}
    for m in bag.messages([topic]):
        stamp = header_stamp_ns(m.data)
        assert out.setdefault(stamp, m.data) == m.data, (topic, stamp)
    return out


def kick_onset(bag: Bag) -> int | None:
    """First sample stamp with piezo voltage applied (ground truth), ns."""
    for m in bag.messages(["/magnetic/ground_truth"]):
        msg = bag.decode(m)
        if msg.piezo_voltage > 0.0:
            return header_stamp_ns(m.data)
    return None


def record_run(tmp, controller, recorders: dict[str, dict], kill: str | None = None,
               stop_signal=signal.SIGINT) -> dict:
    """A lock-step run recorded once: every intact recorder has it from its first command.

    DDS discovery of a process that joins the graph takes 0.05 to 1.7 s here, and a
    recorder that met the controller after the loop started could not have its first
    commands. So the graph starts in the order that rules this out: the recorders, then
    the controller; once each recorder has matched the controller's command publisher,
    the plant, which holds t = 0 (``lockstep.wait_for_subscribers``) until the controller
    and every recorder subscribe to its sensors.
    """
    run = _record_once(tmp, controller, recorders, kill, stop_signal)
    missing = [n for n in run["summaries"] if 0 not in by_stamp(Bag(run["bags"][n]), COIL)]
    assert not missing, f"{missing} did not record the first command (of sample 0)"
    return run


def _record_once(tmp, controller, recorders, kill, stop_signal) -> dict:
    """One lock-step run; return {bags, summaries, controller summary, killed_at}."""
    exe, cparams = controller
    rng = random.Random()
    out = {"bags": {n: tmp / n for n in recorders}, "summaries": {}}
    with Graph(dict(os.environ), echo=False) as graph:
        recs = {n: graph.start(n, "recorder", recorder_args(tmp / n, **p))
                for n, p in recorders.items()}
        cmd = graph.start("controller", exe, ros_args(use_sim_time=True, **cparams))
        assert wait_until(lambda: all(has_lines(r, f"matched {COIL}") for r in recs.values()),
                          60.0), {n: r.lines[-5:] for n, r in recs.items()}
        plant = graph.start("plant", "plant_simulator", plant_args(
            seed=SEED, **{"lockstep.wait_for_subscribers": 1 + len(recorders)}))
        ready = [f"matched {t}" for t in PLANT_TOPICS]
        assert wait_until(lambda: all(has_lines(r, *ready) for r in recs.values()), 60.0), \
            {n: r.lines[-5:] for n, r in recs.items()} | {"plant": plant.lines[-5:]}
        target = rng.choice([2, 3, 4])   # kill while the recorder writes split 'target'
        while cmd.proc.poll() is None:
            splits = sorted(out["bags"][kill].glob("*.mcap"), key=_split_index) if kill else []
            # kill while split 'target' or later is open and holds a few complete chunks (so
            # the recovery below has something to read), at a random moment after that
            if kill and recs[kill].proc.poll() is None and len(splits) > target and _size(
                    splits[-1]) > 3 * recorders[kill].get("chunk_size_bytes", 1 << 20):
                time.sleep(rng.uniform(0.0, 0.03))
                os.killpg(recs[kill].proc.pid, signal.SIGKILL)
                out["killed_at"] = f"split {target}"
            time.sleep(0.005)
        assert cmd.proc.returncode == 0, cmd.lines[-10:]
        # the controller's last command may still be on its way to the recorders (the
        # lock-step plant now waits for a next command that never comes: nothing else moves)
        time.sleep(0.5)
        if kill and recs[kill].proc.poll() is None:
            os.killpg(recs[kill].proc.pid, signal.SIGKILL)
            out["killed_at"] = "end of run"
        out["controller"] = last_json(cmd.lines)
        for n, r in recs.items():
            if n == kill:
                continue
            os.killpg(r.proc.pid, stop_signal)
            assert r.proc.wait(30) == 0, r.lines[-10:]
            time.sleep(0.1)   # output pump
            out["summaries"][n] = last_json(r.lines)
            out["lines_" + n] = list(r.lines)
    return out


_RUNS: dict = {}


def recorded(tmp_path_factory, controller) -> dict:
    """The recorded run of ``controller`` (cached: one run per controller per session)."""
    if controller[0] not in _RUNS:
        _RUNS[controller[0]] = record_run(tmp_path_factory.mktemp(controller[0]), controller,
                                          {"a": {}})
    return _RUNS[controller[0]]


@pytest.fixture(scope="module")
def run_a(tmp_path_factory):
    return recorded(tmp_path_factory, CONTROLLERS[0])


@pytest.fixture(scope="module")
def run_b(tmp_path_factory):
    """A second run, same seed: recorder 'b' stopped by SIGTERM, 'killed' by SIGKILL."""
    # (uncompressed, so that the open split's size counts its chunks for the kill moment)
    killed = {"max_bag_duration_s": 0.04, "chunk_size_bytes": 2048,
              "chunk_flush_period_s": 0.02, "compression": "none"}
    return record_run(tmp_path_factory.mktemp("b"), CONTROLLERS[0], {"b": {}, "killed": killed},
                      kill="killed", stop_signal=signal.SIGTERM)


def make_sink(ctx, topics: dict[str, str]):
    """A test node with raw, deep subscriptions; returns (node, {topic: [payload]})."""
    node = rclpy.create_node("bag_test_sink", context=ctx)
    got = {t: [] for t in topics}
    for topic, type_name in topics.items():
        node.create_subscription(message_class(type_name), topic, got[topic].append, DEEP,
                                 raw=True)
    return node, got


# ---------------------------------------------------------------- tests
def test_independent_readers_decode_every_message_and_counts_match(run_a):
    bag_dir, summary = run_a["bags"]["a"], run_a["summaries"]["a"]
    assert (bag_dir / "metadata.yaml").is_file()
    counts, types = {}, {}
    for name in summary["files"]:
        with open(bag_dir / name, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                types[channel.topic] = schema.name
                assert schema.encoding == "ros2msg" and decoded is not None
    written = {t: c["written"] for t, c in summary["topics"].items() if c["written"]}
    assert counts == written, (sorted(p.name for p in bag_dir.iterdir()),
                               Bag(bag_dir, recover=True).counts(), run_a["lines_a"][-30:])
    for topic in PLANT_TOPICS + (COIL, KICK, "/diagnostics"):
        assert counts.get(topic, 0) > 0, topic
    assert counts["/magnetic/position"] >= SAMPLES and counts[COIL] >= SAMPLES
    for topic, c in summary["topics"].items():     # nothing dropped after the first /clock
        skipped = summary["skipped_before_clock"].get(topic, 0)
        assert c["received"] == c["written"] + skipped, topic
    bag = Bag(bag_dir)
    topics = bag.topics()
    assert {t: i.message_count for t, i in topics.items() if i.message_count} == counts
    for topic, info in topics.items():
        assert info.type == types.get(topic, info.type)
        assert info.type_hash == installed_hash(info.type), topic      # = the wire hash
    assert topics["/magnetic/position"].offered_qos[0]["reliability"] == "reliable"
    assert bag.counters() == {t: {"received": c["received"], "written": c["written"]}
                              for t, c in summary["topics"].items()}
    from rosbags.rosbag2 import Reader   # the rosbags reader accepts metadata v9 as written
    with Reader(bag_dir) as r:
        assert r.message_count == sum(counts.values())
        for conn, _, raw in r.messages():
            bag.registry.decode(raw, conn.msgtype)


def test_round_trip_through_recorder_and_replayer_with_pause_and_remap(run_a, ros_context):
    bag = Bag(run_a["bags"]["a"])
    recorded = {t: [m.data for m in bag.messages([t])]
                for t in PLANT_TOPICS + (COIL, KICK, "/diagnostics")}
    types = {t: bag.topics()[t].type for t in recorded}
    remap = {"/magnetic/position": "/replay/magnetic/position"}
    sink, got = make_sink(ros_context, {remap.get(t, t): types[t] for t in recorded})
    from std_srvs.srv import SetBool
    client = sink.create_client(SetBool, "/replayer/set_paused")
    ex = EventsExecutor(context=ros_context)
    ex.add_node(sink)
    spin = Spinner(ex)
    proc = None
    try:
        # through the CLI, which execs the replayer node
        proc = subprocess.Popen(CLI + ["play", str(bag.path), "--rate", "1.0", "--start-paused",
                                       "--wait-for-subscribers", "20", "--topics", *recorded,
                                       "--remap", "/magnetic/position:=/replay/magnetic/position"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        assert client.wait_for_service(timeout_sec=30.0)
        time.sleep(1.0)
        assert not any(got.values()), "published while paused"
        # (between two spins: rclpy's client is not safe against the spinning thread)
        fut = spin.call(client.call_async, SetBool.Request(data=False))
        assert wait_until(fut.done, 10.0) and fut.result().success
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0, out[-2000:]
        summary = last_json(out.splitlines())
        assert wait_until(lambda: all(len(got[remap.get(t, t)]) == len(recorded[t])
                                      for t in recorded), 10.0)
    finally:
        spin.stop()
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    for t in recorded:
        assert got[remap.get(t, t)] == recorded[t], t           # same bytes, same order
    assert summary["published"] == {t: len(v) for t, v in recorded.items()}


def test_two_lockstep_runs_with_one_seed_record_identical_plant_messages(run_a, run_b):
    a, b = Bag(run_a["bags"]["a"]), Bag(run_b["bags"]["b"])
    assert run_b["summaries"]["b"]["message_count"] > 0          # SIGTERM closed it completely
    stamps = [k * 500_000 for k in range(SAMPLES)]
    # every sample is there from sample 0, except the ground truth of sample 0 (published
    # once, when the sensor topics had their subscribers: the truth topic may match later)
    need = {"/magnetic/ground_truth": SAMPLES - 1}
    for topic in PLANT_TOPICS + (COIL,):
        pa, pb = by_stamp(a, topic), by_stamp(b, topic)
        common = [s for s in stamps if s in pa and s in pb]
        assert len(common) >= need.get(topic, SAMPLES), topic
        diff = next((s for s in common if pa[s] != pb[s]), None)
        assert diff is None, (topic, f"first difference at t = {diff} ns",
                              f"kick onsets {kick_onset(a)} / {kick_onset(b)} ns")


def _split_index(path) -> int:
    """N of '<bag>_N.mcap' (names sort as text: _10 before _2)."""
    return int(path.stem.rsplit("_", 1)[1])


def _size(path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0


def test_sigkill_leaves_closed_splits_and_complete_chunks_readable(run_b):
    bag_dir = run_b["bags"]["killed"]
    assert "killed_at" in run_b and not (bag_dir / "metadata.yaml").exists()
    with pytest.raises(BagError, match=r"metadata\.yaml: missing"):
        Bag(bag_dir)
    bag = Bag(bag_dir, recover=True)
    *closed, last = bag.scans
    assert closed, run_b["killed_at"]
    for s in closed:                       # closed splits: complete, the mcap reader agrees
        assert s.ok, s.describe()
        with open(s.path, "rb") as fh:
            n = sum(1 for _ in make_reader(fh, decoder_factories=[DecoderFactory()])
                    .iter_decoded_messages())
        assert n == s.message_count > 0
    assert not last.closed
    assert any(w in last.describe() for w in ("without a footer", "truncated")), last.describe()
    n_stream = 0                           # the open split: what the stream reader gets
    try:
        for rec in StreamReader(str(last.path)).records:
            n_stream += type(rec).__name__ == "Message"
    except McapError:                      # it stops where the file ends
        pass
    assert last.message_count == n_stream > 0, last.describe()
    # everything recovered is what the intact recorder of the same run got
    full = Bag(run_b["bags"]["b"])
    for topic in PLANT_TOPICS:
        ref = by_stamp(full, topic)
        for stamp, data in by_stamp(bag, topic).items():
            if stamp not in ref:
                # only sample 0's ground truth, published once at plant start, may have
                # reached one recorder and not the other (see the test above)
                assert (topic, stamp) == ("/magnetic/ground_truth", 0), (topic, stamp)
                continue
            assert ref[stamp] == data, (topic, stamp)
    # the recovery path reports what it recovered and rebuilds metadata.yaml
    res = subprocess.run(CLI + ["info", str(bag_dir), "--recover", "--rebuild-metadata", "--json"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout.strip().splitlines()[-1])
    assert report["recovered"] and last.path.name in " ".join(report["problems"])
    assert report["message_count"] == sum(s.message_count for s in bag.scans)
    assert report["rebuilt"]["recovered_files"][0]["from"] == last.path.name
    healed = Bag(bag_dir)
    assert healed.info()["message_count"] == report["message_count"]


def test_truncated_mcap_is_a_clear_error_and_recover_yields_readable_messages(run_a, tmp_path):
    import shutil
    bag_dir = tmp_path / "cut"
    shutil.copytree(run_a["bags"]["a"], bag_dir)
    split = sorted(bag_dir.glob("*.mcap"))[0]
    full = Bag(bag_dir).info()["message_count"]
    data = split.read_bytes()
    split.write_bytes(data[: len(data) * 2 // 3])
    res = subprocess.run(CLI + ["info", str(bag_dir)], capture_output=True, text=True)
    assert res.returncode == 1
    assert f"{split}: truncated at byte" in res.stderr and "--recover" in res.stderr
    res = subprocess.run(CLI + ["export", str(bag_dir), "--recover", "--csv",
                                str(tmp_path / "csv"), "--json"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    topics = json.loads(res.stdout.strip().splitlines()[-1])["topics"]
    recovered = Bag(bag_dir, recover=True)
    n = recovered.info()["message_count"]
    assert 0 < n < full
    assert sum(t["rows"] for t in topics.values()) == n
    assert (tmp_path / "csv" / "magnetic.position.csv").is_file()


def _replay_once(bag: Bag, controller, ctx, want: int) -> tuple[dict, dict]:
    """Lock-step replay of the sensors into a fresh ``controller``; its commands as received."""
    exe, cparams = controller
    sink, got = make_sink(ctx, {COIL: bag.topics()[COIL].type, KICK: bag.topics()[KICK].type})
    ex = EventsExecutor(context=ctx)
    ex.add_node(sink)
    spin = Spinner(ex)
    try:
        with Graph(dict(os.environ), echo=False) as graph:
            ctl = graph.start("controller", exe, ros_args(use_sim_time=True, **cparams))
            assert wait_until(lambda: sink.count_publishers(COIL) > 0, 30.0)
            rep = graph.start("replayer", "replayer", ros_args(
                bag=str(bag.path), topics=",".join(SENSORS), lockstep_topic=COIL,
                lockstep_timeout_s=5.0, wait_for_subscribers_s=30.0))
            assert wait_until(lambda: rep.proc.poll() is not None, 120.0), rep.lines[-5:]
            assert rep.proc.returncode == 0, rep.lines[-10:]
            assert wait_until(lambda: ctl.proc.poll() is not None, 30.0), ctl.lines[-5:]
            wait_until(lambda: len({header_stamp_ns(d) for d in got[COIL]}) >= want, 10.0)
            time.sleep(0.1)
            summary = last_json(rep.lines)
    finally:
        spin.stop()
        sink.destroy_node()
    return summary, got


@pytest.mark.parametrize("controller", CONTROLLERS, ids=[c[0] for c in CONTROLLERS])
def test_replayed_sensors_reproduce_the_recorded_commands(controller, tmp_path_factory,
                                                          ros_context):
    bag = Bag(recorded(tmp_path_factory, controller)["bags"]["a"])
    want_coil, want_kick = by_stamp(bag, COIL), by_stamp(bag, KICK)
    assert len(want_coil) >= SAMPLES
    for attempt in range(3):
        summary, got = _replay_once(bag, controller, ros_context, len(want_coil))
        replay_coil = {}
        for data in got[COIL]:
            assert replay_coil.setdefault(header_stamp_ns(data), data) == data
        missing = sorted(set(want_coil) - set(replay_coil))
        # the test's subscriber may meet the new controller after its first commands
        # (DDS discovery, see record_run); only such a missing *start* is retried
        if not (missing and replay_coil and missing[-1] < min(replay_coil)):
            break
    assert summary["mode"] == "lockstep" and summary["lost_handshakes"] == 0, summary
    for stamp, data in want_coil.items():           # every recorded command, bit for bit
        assert replay_coil.get(stamp) == data, (stamp, attempt)
    assert set(range(0, SAMPLES * 500_000, 500_000)) <= set(replay_coil)
    assert got[KICK] == list(want_kick.values())


def test_recorder_drops_nothing_from_a_realtime_plant_at_2khz(tmp_path):
    """Real-time mode: the plant's 2 kHz timer, ~6,000 messages/s; every sample the plant
    published is in the bag. (A late tick skips publications, counted as overruns: the
    bag's gaps are exactly those, checked against the plant's own recorded counters.)"""
    topics = ("/magnetic/position", "/magnetic/currents", "/magnetic/ground_truth")
    with Graph(dict(os.environ), echo=False) as graph:
        graph.start("plant", "plant_simulator", plant_args(clock_mode="realtime", seed=SEED))
        rec = graph.start("rec", "recorder", recorder_args(
            tmp_path / "rt", use_sim_time=False, topics=",".join(topics + ("/diagnostics",))))
        assert wait_until(lambda: has_lines(rec, *(f"matched {t}" for t in topics)), 60.0), \
            rec.lines[-5:]
        time.sleep(2.0)
        os.killpg(rec.proc.pid, signal.SIGINT)
        assert rec.proc.wait(30) == 0
        time.sleep(0.1)
        summary = last_json(rec.lines)
    bag = Bag(tmp_path / "rt")
    timing = []                      # (stamp, published so far) from the plant's diagnostics
    for m in bag.messages(["/diagnostics"]):
        for st in bag.decode(m).status:
            if st.name == "plant_simulator: timing":
                timing.append((header_stamp_ns(m.data),
                               int({kv.key: kv.value for kv in st.values}["published"])))
    recorded = {t: sorted(by_stamp(bag, t)) for t in topics}
    # compare from the first diagnostics after every topic matched, up to the last one (the
    # recorder starts and stops between the topics of one sample)
    begin = max(stamps[0] for stamps in recorded.values())
    (s0, n0), (s1, n1) = next(d for d in timing if d[0] >= begin), timing[-1]
    assert n1 - n0 >= 1000, timing
    window = {t: [s for s in stamps if s0 < s <= s1] for t, stamps in recorded.items()}
    for topic in topics:
        assert window[topic] == window["/magnetic/position"], topic
        assert len(window[topic]) == n1 - n0, topic
        assert summary["topics"][topic]["received"] == summary["topics"][topic]["written"]


def test_recorder_matches_publisher_qos_and_records_best_effort_offers(tmp_path, ros_context):
    from std_msgs.msg import Int32
    node = rclpy.create_node("qos_publishers", context=ros_context)
    reliable = node.create_publisher(Int32, "/qos_probe", QoSProfile(depth=10))
    with Graph(dict(os.environ), echo=False) as graph:
        rec = graph.start("rec", "recorder", recorder_args(tmp_path / "q", use_sim_time=False,
                                                           topics="/qos_probe"))
        assert wait_until(lambda: has_lines(rec, "matched /qos_probe"), 30.0), rec.lines[-5:]
        assert "reliable" in next(line for line in rec.lines if "recording /qos_probe" in line)
        best_effort = node.create_publisher(
            Int32, "/qos_probe", QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        assert wait_until(lambda: has_lines(rec, "resubscribing best effort"), 30.0)
        assert wait_until(lambda: best_effort.get_subscription_count() > 0
                          and reliable.get_subscription_count() > 0, 30.0)
        for i in range(20):
            (reliable if i % 2 else best_effort).publish(Int32(data=i))
            time.sleep(0.01)
        time.sleep(0.5)
        os.killpg(rec.proc.pid, signal.SIGINT)
        assert rec.proc.wait(30) == 0
    node.destroy_node()
    topic = Bag(tmp_path / "q").topics()["/qos_probe"]
    assert topic.message_count == 20
    assert sorted(q["reliability"] for q in topic.offered_qos) == ["best_effort", "reliable"]


def test_recorder_takes_a_latched_message_from_a_publisher_found_after_it_subscribed(
        tmp_path, ros_context):
    """A topic seen first through a subscriber only (volatile request); the latched publisher
    that appears later still hands its message over, exactly once (live, or through the
    transient-local resubscription; which one is DDS timing: resubscribe_reason below)."""
    from rclpy.qos import DurabilityPolicy
    from std_msgs.msg import Int32
    node = rclpy.create_node("latch_probe", context=ros_context)
    node.create_subscription(Int32, "/latch_probe", lambda m: None, QoSProfile(depth=10))
    with Graph(dict(os.environ), echo=False) as graph:
        rec = graph.start("rec", "recorder", recorder_args(tmp_path / "l", use_sim_time=False,
                                                           topics="/latch_probe"))
        assert wait_until(lambda: has_lines(rec, "recording /latch_probe"), 30.0), rec.lines[-5:]
        assert "0 publishers" in next(ln for ln in rec.lines if "recording /latch_probe" in ln)
        pub = node.create_publisher(Int32, "/latch_probe", QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        pub.publish(Int32(data=7))   # live if the volatile reader matched in time, else latched
        assert wait_until(lambda: has_lines(rec, "matched /latch_probe"), 30.0)
        time.sleep(0.5)
        os.killpg(rec.proc.pid, signal.SIGINT)
        assert rec.proc.wait(30) == 0
    node.destroy_node()
    bag = Bag(tmp_path / "l")
    assert [bag.decode(m).data for m in bag.messages(["/latch_probe"])] == [7]


def test_sim_time_recorder_keeps_latched_messages_from_before_the_first_clock(
        tmp_path, ros_context):
    """rosbag2 drops what comes before the first /clock; a latched input is kept, stamped with
    the first /clock's time, and ordinary messages from before it are counted as skipped."""
    from rclpy.qos import DurabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Int32
    node = rclpy.create_node("latch_clock_probe", context=ros_context)
    latched = node.create_publisher(Int32, "/latched_input", QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    plain = node.create_publisher(Int32, "/plain_input", QoSProfile(depth=10))
    clock = node.create_publisher(Clock, "/clock", QoSProfile(depth=10))
    latched.publish(Int32(data=3))
    with Graph(dict(os.environ), echo=False) as graph:
        rec = graph.start("rec", "recorder", recorder_args(
            tmp_path / "c", topics="/latched_input,/plain_input,/clock"))
        assert wait_until(lambda: has_lines(rec, "matched /latched_input", "matched /plain_input")
                          and plain.get_subscription_count() > 0, 30.0), rec.lines[-5:]
        time.sleep(0.5)                               # the latched sample is in by now
        plain.publish(Int32(data=1))                  # before any /clock: skipped
        time.sleep(0.3)
        for k in range(1, 4):
            c = Clock()
            c.clock.sec = k
            clock.publish(c)
            time.sleep(0.1)
        time.sleep(0.3)
        os.killpg(rec.proc.pid, signal.SIGINT)
        assert rec.proc.wait(30) == 0
        summary = last_json(rec.lines)
    node.destroy_node()
    bag = Bag(tmp_path / "c")
    got = [(m.log_time_ns, bag.decode(m).data) for m in bag.messages(["/latched_input"])]
    assert got == [(1_000_000_000, 3)]
    assert summary["skipped_before_clock"] == {"/plain_input": 1}


def test_lockstep_groups_find_samples_the_recorder_cut():
    """Grouping by sample time, and the per-sample topics a complete group holds."""
    from collections import namedtuple

    from kickcatch_ros.ros.replayer_node import sample_groups, stream_topics
    Msg = namedtuple("Msg", "topic stamp log_time_ns")
    msgs = [Msg(t, k, 10 * k + i) for k in range(4) for i, t in enumerate(("/clock", "/p", "/c"))]
    msgs += [Msg("/goal", 1, 99), Msg("/clock", 4, 40)]   # a latched goal; sample 4 cut short
    groups = sample_groups(msgs, lambda m: m.stamp)
    assert [t for t, _ in groups] == [0, 1, 2, 3, 4]
    assert [m.topic for m in groups[1][1]] == ["/clock", "/p", "/c", "/goal"]  # recorded order
    per_sample = stream_topics(groups, latched={"/goal"})
    assert per_sample == {"/clock", "/p", "/c"}
    assert [t for t, ms in groups if per_sample - {m.topic for m in ms}] == [4]
