"""The recorder's and replayer's documented claims, through real processes (issue 15).

README.md ("Record and replay") and msg_schemas/README.md ("Recorder and replayer") say:
the replayer publishes with the recorded ``offered_qos_profiles``, ``--clock HZ`` publishes
/clock from bag time (the recorded /clock is then not replayed), ``--rate`` scales the
timing, ``~/set_paused`` / ``~/toggle_paused`` pause and resume, and the recorder splits by
size (``--max-bag-size``). One real recording (``kickcatch bag record``, ROS time) of a
test node's publishers serves every test: a reliable 200 Hz stream of numbered strings, a
best-effort topic, a /clock whose values (1000 s + ...) are far from the bag's record times,
and a latched (transient-local) ``magnetic/goal``. Each replay is ``kickcatch bag play``;
a probe node checks what it publishes, with the DDS source timestamps of the replayer's
writes (not the probe's callback times) for every timing check. Last, the goal-topic drop
rules of ``magnetic_controller`` (msg_schemas/README.md, ``magnetic/goal``) with the test
as its lock-step plant.
"""
import json
import os
import signal
import statistics
import subprocess
import sys
import threading
import time

import pytest
import yaml

import rclpy  # ROS is no option here: a missing rclpy fails the suite
from kickcatch_interfaces.msg import MoveGoal  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from ros_helpers import Spinner, wait_until  # noqa: E402
from std_msgs.msg import Int32, String  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from kickcatch_ros.bag import Bag  # noqa: E402
from kickcatch_ros.ros.qos import GOAL as GOAL_QOS  # noqa: E402

pytestmark = pytest.mark.ros

CLI = [sys.executable, "-m", "kickcatch_ros.app.cli", "bag"]
STREAM, BEST, CLOCK, GOAL = "/kc/stream", "/kc/best_effort", "/clock", "/magnetic/goal"
N_STREAM = 500                 # numbered strings at 200 Hz: a 2.5 s bag
PERIOD_S = 0.005
EVERY = 4                      # best-effort and /clock messages: one per 4 stream messages
PAYLOAD = "x" * 300            # ~0.3 kB per stream message
RECORDED_CLOCK_S = 1000        # recorded /clock values: 1000 s + k * 20 ms (bag time ~1.7e9 s)
MAX_BAG_SIZE = 32 * 1024       # bytes per split (-> ~7 splits)
CHUNK_SIZE = 4096              # bytes, uncompressed (compression none: the size on disk)
DEEP = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
BEST_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT)


def index(text: str) -> int:
    return int(text.split("|", 1)[0])


def last_json(lines) -> dict:
    return json.loads(next(line for line in reversed(lines) if line.startswith("{")))


class Proc:
    """A CLI process (own session) whose output lines are kept in ``lines``."""

    def __init__(self, args):
        self.proc = subprocess.Popen(CLI + args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, bufsize=1, start_new_session=True)
        self.lines: list[str] = []
        self._pump = threading.Thread(target=self._read, daemon=True)
        self._pump.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def has(self, *needles) -> bool:
        return all(any(n in line for line in self.lines) for n in needles)

    def signal(self, sig):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, sig)

    def wait(self, timeout) -> int:
        rc = self.proc.wait(timeout)
        self._pump.join(5.0)
        return rc

    def kill(self):
        self.signal(signal.SIGKILL)


@pytest.fixture(scope="module")
def ctx():
    c = rclpy.Context()
    rclpy.init(context=c)
    yield c
    if c.ok():
        rclpy.shutdown(context=c)


@pytest.fixture(scope="module")
def recording(ctx, tmp_path_factory):
    """A real recording by ``kickcatch bag record`` of a test node's four publishers."""
    out = tmp_path_factory.mktemp("claims") / "bag"
    node = rclpy.create_node("claims_source", context=ctx)
    pubs = {STREAM: node.create_publisher(String, STREAM, QoSProfile(depth=1000)),
            BEST: node.create_publisher(Int32, BEST, QoSProfile(
                depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)),
            CLOCK: node.create_publisher(Clock, CLOCK, QoSProfile(depth=100)),
            GOAL: node.create_publisher(MoveGoal, GOAL, GOAL_QOS)}
    goal = MoveGoal(goal_index=1, kick_voltage=20.0)
    goal.start_time.sec = 7
    pubs[GOAL].publish(goal)                      # latched before the recorder exists
    rec = Proc(["record", "-o", str(out), "--topics", STREAM, BEST, CLOCK, GOAL,
                "--max-bag-size", str(MAX_BAG_SIZE), "--chunk-size", str(CHUNK_SIZE),
                "--compression", "none", "--discovery-period", "0.05"])
    try:
        assert wait_until(lambda: rec.has(*(f"matched {t}" for t in pubs))
                          and all(p.get_subscription_count() > 0 for p in pubs.values()),
                          60.0), rec.lines[-10:]
        time.sleep(0.3)
        t0 = time.monotonic()
        for i in range(N_STREAM):
            pubs[STREAM].publish(String(data=f"{i:06d}|{PAYLOAD}"))
            if i % EVERY == 0:
                pubs[BEST].publish(Int32(data=i))
                c = Clock()
                c.clock.sec, c.clock.nanosec = divmod(
                    RECORDED_CLOCK_S * 10**9 + (i // EVERY) * 20_000_000, 10**9)
                pubs[CLOCK].publish(c)
            left = t0 + (i + 1) * PERIOD_S - time.monotonic()
            if left > 0:
                time.sleep(left)
        time.sleep(0.5)
        rec.signal(signal.SIGINT)
        assert rec.wait(30) == 0, rec.lines[-10:]
    finally:
        rec.kill()
        node.destroy_node()
    return {"bag": out, "summary": last_json(rec.lines), "lines": rec.lines}


class Probe:
    """A test node that subscribes to replayed topics and calls the replayer's services.

    Every received message is kept as (DDS source timestamp ns, received wall ns, message).
    """

    def __init__(self, ctx, subs: dict):
        self.node = rclpy.create_node("claims_probe", context=ctx)
        self.got = {t: [] for t in subs}
        for topic, (cls, qos) in subs.items():
            self.subscribe(topic, cls, qos, self.got[topic])
        self.set_paused = self.node.create_client(SetBool, "/replayer/set_paused")
        self.toggle = self.node.create_client(Trigger, "/replayer/toggle_paused")
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(self.node)
        self.spin = Spinner(ex)

    def subscribe(self, topic, cls, qos, into: list):
        def on_msg(msg, info):
            into.append((info["source_timestamp"], info["received_timestamp"], msg))
        return self.node.create_subscription(cls, topic, on_msg, qos)

    def call(self, client, request):
        assert client.wait_for_service(timeout_sec=30.0)
        fut = client.call_async(request)
        assert wait_until(fut.done, 10.0), "no answer from the replayer"
        return fut.result()

    def close(self):
        self.spin.stop()
        self.node.destroy_node()


def play(bag, *args) -> Proc:
    return Proc(["play", str(bag), "--wait-for-subscribers", "30", *args])


def finish(rep: Proc) -> dict:
    assert rep.wait(60) == 0, rep.lines[-10:]
    return last_json(rep.lines)


def stream_log_times(bag: Bag) -> list[int]:
    times = {}
    for m in bag.messages([STREAM]):
        times[index(bag.decode(m).data)] = m.log_time_ns
    assert sorted(times) == list(range(N_STREAM))
    return [times[i] for i in range(N_STREAM)]


def spacing_ratio(wall_ns: list[int], bag_ns: list[int], k: int = 40) -> float:
    """Median over i of (wall[i+k] - wall[i]) / (bag[i+k] - bag[i]): wall s per bag s."""
    return statistics.median((wall_ns[i + k] - wall_ns[i]) / (bag_ns[i + k] - bag_ns[i])
                             for i in range(len(wall_ns) - k))


# ---------------------------------------------------------------- the recording
def test_recording_holds_every_message_with_the_publishers_qos(recording):
    """The bag every test replays: all messages, and the offered QoS of each publisher."""
    bag = Bag(recording["bag"])
    counts = bag.counts()
    assert counts[STREAM] == N_STREAM and counts[GOAL] == 1, (counts, recording["lines"][-10:])
    assert counts[CLOCK] == counts[BEST] == N_STREAM // EVERY
    qos = {t: info.offered_qos for t, info in bag.topics().items()}
    assert [(q["reliability"], q["durability"]) for q in qos[GOAL]] == [("reliable",
                                                                         "transient_local")]
    assert [(q["reliability"], q["durability"]) for q in qos[STREAM]] == [("reliable",
                                                                           "volatile")]
    assert [q["reliability"] for q in qos[BEST]] == ["best_effort"]


# ---------------------------------------------------------------- claim 1: recorded QoS
def test_replayer_offers_the_recorded_qos_so_a_late_latched_subscriber_gets_the_goal(
        recording, ctx):
    # the early goal subscriber is volatile: it matches whatever durability is offered
    probe = Probe(ctx, {GOAL: (MoveGoal, QoSProfile(depth=10)), STREAM: (String, DEEP),
                        BEST: (Int32, BEST_QOS), CLOCK: (Clock, DEEP)})
    rep = play(recording["bag"])
    try:
        assert wait_until(lambda: probe.got[GOAL] and len(probe.got[STREAM]) >= 20, 60.0), \
            rep.lines[-10:]
        res = probe.call(probe.set_paused, SetBool.Request(data=True))   # keep it alive
        assert res.success and res.message == "paused"
        want = {GOAL: (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL),
                STREAM: (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE),
                CLOCK: (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE),
                BEST: (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)}
        for topic, (reliability, durability) in want.items():
            infos = [i for i in probe.node.get_publishers_info_by_topic(topic)
                     if i.node_name == "replayer"]
            assert len(infos) == 1, (topic, infos)
            q = infos[0].qos_profile
            assert (q.reliability, q.durability) == (reliability, durability), (topic, q)
        # a subscriber that joins after the goal was published: a latched one gets it from
        # the replayer's history, a volatile one nothing (it was not published again)
        late, late_volatile = [], []
        probe.spin.call(probe.subscribe, GOAL, MoveGoal, GOAL_QOS, late)
        probe.spin.call(probe.subscribe, GOAL, MoveGoal, QoSProfile(depth=10), late_volatile)
        assert wait_until(lambda: late, 15.0), "the late transient-local subscriber got no goal"
        time.sleep(0.5)
        assert late_volatile == [] and len(late) == 1
        assert late[0][2] == probe.got[GOAL][0][2]
        assert (late[0][2].goal_index, late[0][2].start_time.sec) == (1, 7)
        assert probe.call(probe.set_paused, SetBool.Request(data=False)).message == "playing"
        summary = finish(rep)
        assert summary["published"][GOAL] == 1
        assert summary["published"][BEST] == N_STREAM // EVERY
        # best effort may drop on the way; here (localhost, deep queue) it delivered all
        assert wait_until(lambda: len(probe.got[STREAM]) == N_STREAM, 10.0)
    finally:
        rep.kill()
        probe.close()


# ---------------------------------------------------------------- claim 2: --clock HZ
def test_clock_is_published_from_bag_time_at_the_rate_and_the_recorded_clock_is_not(
        recording, ctx):
    hz = 50.0
    bag = Bag(recording["bag"])
    log = [m.log_time_ns for m in bag.messages([STREAM, BEST, CLOCK])]
    begin, end = log[0], log[-1]             # the played messages' (bag) time range
    probe = Probe(ctx, {CLOCK: (Clock, DEEP), STREAM: (String, DEEP), BEST: (Int32, BEST_QOS)})
    rep = play(recording["bag"], "--clock", str(hz), "--exclude", GOAL)
    try:
        summary = finish(rep)
        wait_until(lambda: len(probe.got[STREAM]) == N_STREAM, 10.0)
        time.sleep(0.2)
        clock = list(probe.got[CLOCK])
        stream = list(probe.got[STREAM])
    finally:
        rep.kill()
        probe.close()
    assert CLOCK not in summary["published"], summary            # recorded /clock not played
    assert summary["message_count"] == N_STREAM + N_STREAM // EVERY
    values = [c.clock.sec * 10**9 + c.clock.nanosec for _, _, c in clock]
    src = [s for s, _, _ in clock]
    assert len(values) >= 50, len(values)
    # bag time only: no recorded value (1000 s + ...) comes through; after the last message
    # the clock goes on while the replayer waits for acknowledgements (at most 10 s)
    assert all(begin <= v <= end + 10 * 10**9 for v in values), \
        (begin, end, [v for v in values if not begin <= v <= end + 10 * 10**9][:5])
    assert all(b > a for a, b in zip(values, values[1:])), "/clock is not strictly increasing"
    assert values[0] - begin <= 0.5e9 and values[-1] >= end - 0.2e9, (begin, end, values[0],
                                                                     values[-1])
    # while playing, the replayed stream and /clock agree: a stream message leaves at its
    # record time, so /clock published right before it is at most a clock period behind
    first_stream, last_stream = stream[0][0], stream[-1][0]
    playing = [i for i, s in enumerate(src) if first_stream <= s <= last_stream]
    n = len(playing) - 1
    span_s = (src[playing[-1]] - src[playing[0]]) * 1e-9
    print(f"/clock: {len(values)} messages, {n / span_s:.1f} Hz while playing, first "
          f"{(values[0] - begin) * 1e-9:.3f} s after the bag's start, last "
          f"{(values[-1] - end) * 1e-9:+.3f} s from its end")
    assert 0.6 * hz <= n / span_s <= 1.3 * hz, f"/clock at {n / span_s:.1f} Hz, asked {hz}"
    gaps = [(b - a) * 1e-9 for a, b in zip(src, src[1:])]
    assert 0.7 / hz <= statistics.median(gaps) <= 1.5 / hz, statistics.median(gaps)
    # /clock tells the bag time of the replayed messages: a stream message recorded at L
    # leaves at the wall time where /clock reads L (same offset bag - wall, to 20 ms)
    bag_ns = stream_log_times(bag)
    clock_offset = statistics.median(v - s for v, s in zip(values, src))
    stream_offset = statistics.median(bag_ns[index(m.data)] - s for s, _, m in stream)
    assert abs(clock_offset - stream_offset) <= 20e6, (clock_offset - stream_offset) * 1e-9
    # bag time advances at the rate (1) against the replayer's wall time
    advance = [(values[i + 10] - values[i]) / (src[i + 10] - src[i]) for i in playing[:-10]]
    assert 0.8 <= statistics.median(advance) <= 1.25, statistics.median(advance)


# ---------------------------------------------------------------- claim 3: --rate
@pytest.mark.parametrize("rate, band, whole_band", [(2.0, (0.35, 0.7), (0.35, 0.75)),
                                                   (0.5, (1.4, 2.9), (1.4, 2.9))])
def test_rate_scales_the_replay_timing(recording, ctx, rate, band, whole_band):
    """Wall s per bag s: the replayer's publication times (DDS source timestamps) against the
    record times, median over spans of 40 messages, and over the whole stream."""
    bag_ns = stream_log_times(Bag(recording["bag"]))
    probe = Probe(ctx, {STREAM: (String, DEEP)})
    rep = play(recording["bag"], "--rate", str(rate), "--topics", STREAM)
    try:
        summary = finish(rep)
        assert wait_until(lambda: len(probe.got[STREAM]) == N_STREAM, 10.0)
        got = list(probe.got[STREAM])
    finally:
        rep.kill()
        probe.close()
    assert [index(m.data) for _, _, m in got] == list(range(N_STREAM))
    assert summary["published"] == {STREAM: N_STREAM} and summary["rate"] == rate
    wall_ns = [s for s, _, _ in got]
    lo, hi = band
    median = spacing_ratio(wall_ns, bag_ns)
    whole = (wall_ns[-1] - wall_ns[0]) / (bag_ns[-1] - bag_ns[0])
    print(f"rate {rate}: {median:.3f} wall s per bag s (median), {whole:.3f} (whole replay), "
          f"replayer's wall_s {summary['wall_s']:.2f}")
    assert lo <= median <= hi, f"rate {rate}: {median:.3f} wall s per bag s (want {1 / rate})"
    lo, hi = whole_band          # a stall at either end adds to it: a little more room
    assert lo <= whole <= hi, f"rate {rate}: whole replay {whole:.3f} wall s per bag s"


# ---------------------------------------------------------------- claim 4: pause
def test_pause_and_resume_by_both_services_publish_every_message_exactly_once(recording, ctx):
    bag_ns = stream_log_times(Bag(recording["bag"]))
    probe = Probe(ctx, {STREAM: (String, DEEP)})
    got = probe.got[STREAM]
    rep = play(recording["bag"], "--topics", STREAM)
    stops = []                # (count when paused, wall ns of the pause answer)

    def hold(pause_call):
        res = pause_call()
        assert res.success and res.message == "paused", res
        answered = time.time_ns()
        time.sleep(0.3)       # what left before the answer arrives meanwhile
        n = len(got)
        time.sleep(1.2)
        assert len(got) == n, f"published while paused: {n} -> {len(got)}"
        assert n < N_STREAM
        stops.append((n, answered))
    try:
        assert wait_until(lambda: len(got) >= 50, 60.0), rep.lines[-10:]
        hold(lambda: probe.call(probe.toggle, Trigger.Request()))
        res = probe.call(probe.set_paused, SetBool.Request(data=False))
        assert res.success and res.message == "playing"
        assert wait_until(lambda: len(got) >= stops[0][0] + 50, 10.0), "not resumed"
        hold(lambda: probe.call(probe.set_paused, SetBool.Request(data=True)))
        res = probe.call(probe.toggle, Trigger.Request())
        assert res.success and res.message == "playing"
        summary = finish(rep)
        assert wait_until(lambda: len(got) >= N_STREAM, 10.0), len(got)
        time.sleep(0.3)       # a duplicate would still come
        received = list(got)
    finally:
        rep.kill()
        probe.close()
    assert [index(m.data) for _, _, m in received] == list(range(N_STREAM))   # once, in order
    assert summary["message_count"] == N_STREAM == summary["published"][STREAM]
    # each pause shows as a gap of at least the 1.5 s held, and nothing was published in it
    src = [s for s, _, _ in received]
    print("pauses: gaps", [round((src[n] - src[n - 1]) * 1e-9, 3) for n, _ in stops], "s")
    for n, answered in stops:
        assert src[n] - src[n - 1] >= 1.4e9, (n, (src[n] - src[n - 1]) * 1e-9)
        # the message leaving as the pause came may still go out; nothing later does
        assert src[n - 1] <= answered + 0.1e9 and answered < src[n], (n, answered)
    # outside the pauses the timing is the recorded one (rate 1)
    cut = sorted(n for n, _ in stops)
    for a, b in zip([0] + cut, cut + [N_STREAM]):
        if b - a > 45:
            ratio = spacing_ratio(src[a:b], bag_ns[a:b])
            assert 0.7 <= ratio <= 1.4, (a, b, ratio)


# ---------------------------------------------------------------- claim 5: size splits
def test_size_limit_splits_the_recording_and_the_reader_returns_every_message_in_order(
        recording):
    bag_dir = recording["bag"]
    summary = recording["summary"]
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    files = info["relative_file_paths"]
    assert len(files) >= 3, files
    assert files == summary["files"] == [f["path"] for f in info["files"]]
    assert sorted(files) == sorted(p.name for p in bag_dir.glob("*.mcap"))
    assert sum(f["message_count"] for f in info["files"]) == info["message_count"] == \
        summary["message_count"]
    for i, name in enumerate(files):
        path = bag_dir / name
        size = path.stat().st_size
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            footer_summary = reader.get_summary()
            chunks = sorted(footer_summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        data_end = chunks[-1].chunk_start_offset + chunks[-1].chunk_length
        # a split ends at the first chunk boundary at or past the limit: its messages (the
        # chunks) end within the limit plus one chunk. The closing records come on top, as in
        # rosbag2 (the last chunk's message indexes, the rosbag2 metadata record, the summary
        # with every schema again: ~7-10 kB here)
        biggest = max(c.chunk_length for c in chunks)
        print(f"{name}: {size} bytes, data up to byte {data_end}, {len(chunks)} chunks, "
              f"the biggest {biggest} bytes")
        assert biggest <= CHUNK_SIZE + 1024, biggest
        assert data_end <= MAX_BAG_SIZE + biggest, (name, data_end)
        assert size - data_end <= 16 * 1024, (name, size, data_end)
        if i < len(files) - 1:
            assert size >= MAX_BAG_SIZE, (name, size)             # split only at the limit
    # every stream message, in order, across the splits (our reader and mcap's)
    bag = Bag(bag_dir)
    msgs = list(bag.messages())
    stream = [m for m in msgs if m.topic == STREAM]
    assert [index(bag.decode(m).data) for m in stream] == list(range(N_STREAM))
    assert len({m.file for m in stream}) >= 3
    assert [m.file for m in msgs] == sorted((m.file for m in msgs), key=files.index)
    assert all(b.log_time_ns >= a.log_time_ns for a, b in zip(msgs, msgs[1:]))
    independent = []
    for name in files:
        with open(bag_dir / name, "rb") as fh:
            independent += [m.data for _, ch, m in make_reader(fh).iter_messages(
                log_time_order=False) if ch.topic == STREAM]
    assert independent == [m.data for m in stream]
    assert summary["topics"][STREAM] == {"received": N_STREAM, "written": N_STREAM}


# ---------------------------------------------------------------- claim 6: goal-topic drops
@pytest.fixture(scope="module")
def library(tmp_path_factory, setup1, forces1):
    """A library with one move, stable[0] -> stable[1] (no kick): (path, stable)."""
    from test_move_lifecycle import library_0_to_1
    return library_0_to_1(tmp_path_factory, setup1, forces1)


def test_goal_topic_drops_late_unknown_and_concurrent_goals_with_a_logged_reason(library, ctx):
    """msg_schemas/README.md, ``magnetic/goal``: a goal due more than 1 s of plant time ago,
    one without a library entry, and one while a move runs are dropped with a logged reason
    (and counted in ``rejected_goals``); an on-time goal with a library entry starts. The test
    is the lock-step plant: one sample (/clock, position at stable[0], currents 0) at a time,
    the next once the controller answered."""
    from diagnostic_msgs.msg import DiagnosticArray
    from kickcatch_interfaces.msg import CoilCurrents, CoilVoltageCommand, ProofMassPosition

    from kickcatch_ros.launch import Graph
    from kickcatch_ros.ros.convert import to_msg_time
    from kickcatch_ros.ros.qos import STREAM as STREAM_QOS
    lib, stable = library
    node = rclpy.create_node("goal_claims_plant", context=ctx)
    pos = node.create_publisher(ProofMassPosition, "/magnetic/position", STREAM_QOS)
    cur = node.create_publisher(CoilCurrents, "/magnetic/currents", STREAM_QOS)
    clock = node.create_publisher(Clock, CLOCK, QoSProfile(depth=10))
    goals = node.create_publisher(MoveGoal, GOAL, GOAL_QOS)
    answered, diag = set(), []
    node.create_subscription(CoilVoltageCommand, "/magnetic/cmd/coil_voltage",
                             lambda m: answered.add(m.header.stamp.sec * 10**9
                                                    + m.header.stamp.nanosec), DEEP)
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, DEEP)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spin = Spinner(ex)
    dt, t0 = 500_000, 5 * 10**9        # 2 kHz; plant time starts at 5 s (no history needed)
    k = 0

    def sample(timeout: float = 10.0) -> bool:
        """Publish sample k; True (and k + 1) once the controller answered it."""
        nonlocal k
        stamp = to_msg_time(t0 + k * dt)
        c = Clock()
        c.clock = stamp
        clock.publish(c)
        p = ProofMassPosition(position=float(stable[0]))
        p.header.stamp = stamp
        i = CoilCurrents(current=[0.0, 0.0])
        i.header.stamp = stamp
        pos.publish(p)
        cur.publish(i)
        if not wait_until(lambda: t0 + k * dt in answered, timeout, poll=0.0005):
            return False
        k += 1
        return True

    def goal(index: int, start_ns: int) -> None:
        g = MoveGoal(goal_index=index, kick_voltage=float("nan"), start_time=to_msg_time(start_ns))
        g.header.stamp = to_msg_time(t0 + k * dt)
        goals.publish(g)

    def run_until(ctl, needle: str, samples: int = 400) -> None:
        for _ in range(samples):
            assert sample(), f"sample {k} not answered"
            if any(needle in ln for ln in ctl.lines):
                return
        raise AssertionError((needle, ctl.lines[-10:], [
            (t, [(i.node_name, i.node_namespace) for i in node.get_publishers_info_by_topic(t)])
            for t in ("/magnetic/position", "/magnetic/currents", "/clock")]))

    def rejected() -> int | None:
        for arr in reversed(diag):
            for st in arr.status:
                if st.name == "magnetic_controller: loop":
                    return int({kv.key: kv.value for kv in st.values}["rejected_goals"])
        return None
    try:
        with Graph(dict(os.environ), echo=False) as graph:
            ctl = graph.start("controller", "magnetic_controller", [
                "--ros-args", "-p", "use_sim_time:=true", "-p", f"library_file:={lib}"])
            assert wait_until(lambda: node.count_publishers("/magnetic/cmd/coil_voltage") > 0
                              and pos.get_subscription_count() > 0
                              and cur.get_subscription_count() > 0
                              and goals.get_subscription_count() > 0, 60.0), ctl.lines[-10:]
            # sample 0 again every 0.5 s until answered (DDS discovery), as the plant does
            end = time.monotonic() + 30.0
            while not sample(0.5):
                assert time.monotonic() < end, ctl.lines[-10:]
            assert all(sample() for _ in range(20))
            goal(1, 10**9)                                    # due 4 s ago
            run_until(ctl, "s ago, dropped")
            goal(MoveGoal.REST, t0 + k * dt)                  # no library entry to rest
            run_until(ctl, "goal topic: no library entry")
            goal(1, t0 + k * dt)                              # on time, in the library
            run_until(ctl, "from the goal topic")
            goal(MoveGoal.REST, t0 + k * dt)                  # while that move runs
            run_until(ctl, "a move is running (one goal at a time), goal dropped")
            assert all(sample() for _ in range(20))
            assert wait_until(lambda: rejected() == 3, 5.0), rejected()
            lines = list(ctl.lines)
    finally:
        spin.stop()
        node.destroy_node()
    assert sum("from the goal topic" in ln for ln in lines) == 1, lines[-20:]
    late = next(ln for ln in lines if "s ago, dropped" in ln)
    assert "goal due 4.0" in late, late
    unknown = next(ln for ln in lines if "goal topic: no library entry" in ln)
    assert unknown.rstrip().endswith("-> rest"), unknown
