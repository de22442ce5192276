"""Replayer node: publish a bag's messages again, like ``ros2 bag play``.

Messages go out in the order they were recorded (the recorder's arrival
order), serialized bytes unchanged, on publishers whose reliability and
durability are those the recorded publishers offered (rosbag2's
adapt_offer_to_recorded_offers) with a deep keep-last queue. Topic names
are the recorded (absolute) ones; ROS remapping (``-r /a:=/b``) moves them.

Timing modes:

- timed (default): message i leaves at wall time t0 + (log_time_i - log_time_0) / rate.
  ``clock_hz`` > 0 publishes /clock from bag time at that rate, as
  ``ros2 bag play --clock`` does (a recorded /clock topic is then not replayed).
- lock-step (``lockstep_topic`` set, for bags recorded in lock-step): messages
  are ordered by sample time t_k (``header.stamp``, the value of a /clock
  message; record time for other types), in recorded order within a sample,
  and grouped by it (/clock and sensors of sample k); after a group the
  replayer waits until a message on ``lockstep_topic`` stamped t_k or later
  arrives (the plant's handshake) or ``lockstep_timeout_s`` passes (a lost
  handshake; once nobody publishes on that topic any more, it stops waiting).
  A sample that lacks one of the per-sample topics (the recorder was stopped
  mid-sample, or missed a message) is played without waiting: nobody answers it.
  Until the first sample is answered it is published again every 0.5 s, as
  the plant offers its sample 0 again to late joiners. A
  controller under test then sees exactly the recorded inputs in the
  recorded order, however fast it is. (The whole selection is loaded to
  order it.)

Services: ``~/set_paused`` (std_srvs/SetBool: true pauses, false resumes) and
``~/toggle_paused`` (std_srvs/Trigger). On the end of the bag it waits for
the messages to be acknowledged, prints a JSON summary line and exits.
"""
from __future__ import annotations

import json
import sys
import threading
import time

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import SetBool, Trigger

from kickcatch_ros.bag import Bag, BagError
from kickcatch_ros.bag import qos as bagqos
from kickcatch_ros.ros.params import declare
from kickcatch_ros.ros.topics import header_stamp_ns, message_class, qos_profile, topic_names
from kickcatch_ros.ros.runner import parameter_error
from kickcatch_ros.settings import ParamSpec, SettingsError

SPECS = (
    ParamSpec("bag", "str", "bag directory (or .mcap file) to play", default=""),
    ParamSpec("rate", "float", "playback rate factor (2 = twice as fast)", 1e-3, 1e3, default=1.0),
    ParamSpec("topics", "str", "comma-separated topics to play ('' = all)", default=""),
    ParamSpec("exclude", "str", "comma-separated topics not played", default=""),
    ParamSpec("clock_hz", "float", "Hz wall, publish /clock from bag time (0 = off)", 0.0, 1e4,
              default=0.0),
    ParamSpec("start_paused", "bool", "wait for ~/set_paused false before playing",
              default=False),
    ParamSpec("qos_depth", "int", "keep-last depth of the replay publishers", 1, 1_000_000,
              default=1000),
    ParamSpec("wait_for_subscribers_s", "float",
              "s wall, wait up to this long for a subscriber on every played topic", 0.0, 600.0,
              default=2.0),
    ParamSpec("lockstep_topic", "str", "lock-step mode: the answer topic ('' = timed mode)",
              default=""),
    ParamSpec("lockstep_timeout_s", "float", "s wall to wait for an answer, then go on",
              1e-3, 600.0, default=0.5),
    ParamSpec("recover", "bool", "play what a damaged bag still holds", default=False),
)


FIRST_OFFER_S = 0.5   # s wall between offers of an unanswered first lock-step sample
ACK_WAIT_S = 10.0     # s wall, at most, for subscribers to acknowledge the last messages
EVENT_ACK_WAIT_S = 1.0   # s, longest wait for an event message's acknowledgement (lock-step)


def sample_groups(messages, sample_ns) -> list[tuple[int, list]]:
    """[(t_k ns, [messages of sample k in recorded order])], ordered by sample time."""
    ordered = sorted(((sample_ns(m), i, m) for i, m in enumerate(messages)),
                     key=lambda item: item[:2])
    groups: list[tuple[int, list]] = []
    for t_k, _, msg in ordered:
        if groups and groups[-1][0] == t_k:
            groups[-1][1].append(msg)
        else:
            groups.append((t_k, [msg]))
    return groups


def stream_topics(groups: list[tuple[int, list]], latched: set[str]) -> set[str]:
    """Topics published once per sample: in at least half of the groups, not latched."""
    counts: dict[str, int] = {}
    for _, msgs in groups:
        for topic in {m.topic for m in msgs}:
            counts[topic] = counts.get(topic, 0) + 1
    return {t for t, n in counts.items() if 2 * n >= len(groups) and t not in latched}


class Timeline:
    """Wall time of bag time at a rate, with pause/resume (thread-safe)."""

    def __init__(self, rate: float, paused: bool):
        self.rate = rate
        self._lock = threading.Lock()
        self._bag0: int | None = None
        self._wall0 = 0.0
        self._paused_at = time.monotonic() if paused else None
        self.resumed = threading.Event()
        if not paused:
            self.resumed.set()

    def start(self, bag_ns: int) -> None:
        with self._lock:
            self._bag0, self._wall0 = bag_ns, time.monotonic()
            if self._paused_at is not None:
                self._paused_at = self._wall0

    def pause(self, paused: bool) -> None:
        with self._lock:
            now = time.monotonic()
            if paused and self._paused_at is None:
                self._paused_at = now
                self.resumed.clear()
            elif not paused and self._paused_at is not None:
                self._wall0 += now - self._paused_at
                self._paused_at = None
                self.resumed.set()

    @property
    def paused(self) -> bool:
        return self._paused_at is not None

    def bag_now(self) -> int | None:
        with self._lock:
            if self._bag0 is None:
                return None
            now = self._paused_at or time.monotonic()
            return self._bag0 + round((now - self._wall0) * self.rate * 1e9)

    def wait_for(self, bag_ns: int) -> None:
        """Sleep until bag time ``bag_ns`` is due (not while paused)."""
        while True:
            self.resumed.wait()
            with self._lock:
                due = self._wall0 + (bag_ns - self._bag0) * 1e-9 / self.rate
            left = due - time.monotonic()
            if left <= 0 and not self.paused:
                return
            time.sleep(min(max(left, 0.0), 0.01))


class Replayer(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__("replayer", **kwargs)
        self.p = declare(self, SPECS, {})
        if not self.p["bag"]:
            raise BagError("parameter 'bag' is empty: give the bag directory to play")
        self.bag = Bag(self.p["bag"], recover=self.p["recover"])
        for problem in self.bag.problems:
            self.get_logger().warn(f"damaged bag, playing what is readable: {problem}")
        self.timeline = Timeline(self.p["rate"], self.p["start_paused"])
        self.selected = self._select()
        self.pubs = {}
        self.latched: set[str] = set()     # transient-local topics: never offered twice
        for name, info in self.selected.items():
            offer = bagqos.offer_for(info.offered_qos, self.p["qos_depth"])
            if offer["durability"] == "transient_local":
                self.latched.add(name)
            self.pubs[name] = self.create_publisher(message_class(info.type), name,
                                                    qos_profile(offer))
        self.published = {name: 0 for name in self.selected}
        self.lost_handshakes = 0
        self.lost_stamps: list[int] = []   # ns, sample times whose answer never came
        self.offered_again = 0             # times the first sample was published again
        self.incomplete: list[int] = []    # ns, lock-step samples with a stream topic missing
        self.unanswered = 0
        self._answered_ns = -1
        self._answer = threading.Condition()
        self.answer_sub = None
        if self.p["lockstep_topic"]:
            self._lockstep_subscribe()
        self.clock_pub = None
        if self.p["clock_hz"] > 0:
            self.clock_pub = self.create_publisher(message_class("rosgraph_msgs/msg/Clock"),
                                                   "/clock", 10)
        self.create_service(SetBool, "~/set_paused", self.on_set_paused)
        self.create_service(Trigger, "~/toggle_paused", self.on_toggle_paused)

    def _select(self) -> dict:
        topics = self.bag.topics()
        wanted, excluded = topic_names(self.p["topics"]), topic_names(self.p["exclude"])
        if self.p["clock_hz"] > 0 and "/clock" in topics:
            excluded.add("/clock")
            self.get_logger().info("publishing /clock from bag time; the recorded /clock is "
                                   "not replayed")
        unknown = wanted - set(topics)
        if unknown:
            raise BagError(f"{self.bag.path}: no topics {sorted(unknown)} in the bag "
                           f"(it has {sorted(topics)})")
        return {n: t for n, t in topics.items()
                if (not wanted or n in wanted) and n not in excluded}

    def _lockstep_subscribe(self) -> None:
        name = self.p["lockstep_topic"]
        name = name if name.startswith("/") else "/" + name
        type_name = self.bag.topics().get(name)
        type_name = type_name.type if type_name else self._graph_type(name)
        self.answer_sub = self.create_subscription(
            message_class(type_name), name, self._on_answer,
            qos_profile(bagqos.profile(depth=self.p["qos_depth"])), raw=True)

    def _graph_type(self, name: str) -> str:
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            for topic, types in self.get_topic_names_and_types():
                if topic == name and len(types) == 1:
                    return types[0]
            time.sleep(0.05)
        raise BagError(f"lockstep topic {name} is neither in the bag nor on the graph")

    # ------------------------------------------------------------ callbacks
    def _on_answer(self, data: bytes) -> None:
        with self._answer:
            self._answered_ns = max(self._answered_ns, header_stamp_ns(data))
            self._answer.notify_all()

    def on_set_paused(self, req: SetBool.Request, res: SetBool.Response) -> SetBool.Response:
        self.timeline.pause(req.data)
        res.success, res.message = True, "paused" if req.data else "playing"
        self.get_logger().info(res.message)
        return res

    def on_toggle_paused(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self.timeline.pause(not self.timeline.paused)
        res.success, res.message = True, "paused" if self.timeline.paused else "playing"
        return res

    # ------------------------------------------------------------ playing
    def wait_for_subscribers(self) -> None:
        """Wait for a subscriber on every topic (and the lock-step answer publisher)."""
        end = time.monotonic() + self.p["wait_for_subscribers_s"]
        while time.monotonic() < end:
            if (all(p.get_subscription_count() > 0 for p in self.pubs.values())
                    and (self.answer_sub is None or self.answer_sub.get_publisher_count() > 0)):
                return
            time.sleep(0.02)
        idle = [n for n, p in self.pubs.items() if p.get_subscription_count() == 0]
        if idle and self.p["wait_for_subscribers_s"] > 0:
            self.get_logger().warn(f"no subscribers on {idle}; playing anyway")

    def _sample_time(self):
        """msg -> sample time in ns: /clock value, header.stamp, else record time."""
        kinds = {}
        for name, info in self.selected.items():
            fields = self.bag.registry.typestore.fielddefs.get(info.type, ((), ()))[1]
            if info.type == "rosgraph_msgs/msg/Clock":
                kinds[name] = "stamp"
            elif fields and fields[0][1][1] == "std_msgs/msg/Header":
                kinds[name] = "stamp"

        def sample_ns(msg) -> int:
            return header_stamp_ns(msg.data) if msg.topic in kinds else msg.log_time_ns
        return sample_ns

    def play(self) -> dict:
        """Publish the selected messages; return the summary."""
        self.wait_for_subscribers()
        wall0 = time.monotonic()
        clock = threading.Thread(target=self._clock_loop, daemon=True) if self.clock_pub else None
        if self.p["lockstep_topic"]:
            self._play_lockstep(clock)
        else:
            self._play_timed(clock)
        for pub in self.pubs.values():
            pub.wait_for_all_acked(Duration(seconds=ACK_WAIT_S))
        self._done = True
        return {"bag": str(self.bag.path), "published": self.published,
                "message_count": sum(self.published.values()),
                "lost_handshakes": self.lost_handshakes, "lost_stamps_ns": self.lost_stamps[:20],
                "incomplete_samples": len(self.incomplete),
                "incomplete_stamps_ns": self.incomplete[:20],
                "first_sample_offered_again": self.offered_again, "unanswered": self.unanswered,
                "wall_s": time.monotonic() - wall0, "rate": self.p["rate"],
                "mode": "lockstep" if self.p["lockstep_topic"] else "timed"}

    def _publish(self, msg) -> None:
        self.pubs[msg.topic].publish(msg.data)
        self.published[msg.topic] += 1

    def _play_timed(self, clock) -> None:
        for i, msg in enumerate(self.bag.messages(self.selected)):
            if i == 0:
                self.timeline.start(msg.log_time_ns)
                if clock:
                    clock.start()
            self.timeline.wait_for(msg.log_time_ns)
            if not rclpy.ok(context=self.context):
                return
            self._publish(msg)

    def _play_lockstep(self, clock) -> None:
        """One group per sample time; wait for the answer to each complete group."""
        groups = sample_groups(self.bag.messages(self.selected), self._sample_time())
        per_sample = stream_topics(groups, self.latched)
        for i, (t_k, msgs) in enumerate(groups):
            if i == 0:
                self.timeline.start(msgs[0].log_time_ns)
                if clock:
                    clock.start()
            self.timeline.resumed.wait()
            if not rclpy.ok(context=self.context):
                return
            self._publish_group(msgs, per_sample)
            missing = per_sample - {m.topic for m in msgs}
            if missing:
                # the recorder missed part of this sample (stopped mid-sample, or starved):
                # nobody will answer it, so do not wait; report it
                self.incomplete.append(t_k)
                self.get_logger().warn(f"sample at {t_k * 1e-9:.6f} s lacks {sorted(missing)} "
                                       "in the bag: played without a handshake",
                                       throttle_duration_sec=1.0)
                continue
            again = [m for m in msgs if m.topic not in self.latched] if i == 0 else None
            self._handshake(t_k, again)

    def _publish_group(self, msgs: list, per_sample: set) -> None:
        """One sample's messages: events first (a goal, a reference), acknowledged before the
        sample itself goes out. They come on other topics, and DDS orders nothing across
        writers: a controller could otherwise see the sample before the goal due with it
        and start its move one sample late (found as a bit-for-bit replay mismatch)."""
        events = [m for m in msgs if m.topic not in per_sample]
        for msg in events:
            self._publish(msg)
        for topic in {m.topic for m in events}:
            self.pubs[topic].wait_for_all_acked(Duration(seconds=EVENT_ACK_WAIT_S))
        for msg in msgs:
            if msg.topic in per_sample:
                self._publish(msg)

    def _handshake(self, group_ns: int, offer_again: list | None = None) -> None:
        """Wait for the answer to the sample at ``group_ns``; none once the answerer left.

        ``offer_again``: the first sample's messages, published again every
        ``FIRST_OFFER_S`` until answered (for up to ``wait_for_subscribers_s``, at
        least ``lockstep_timeout_s``), as the plant offers its sample 0 again
        (DDS discovery: a subscriber the publisher already counts may not have
        matched it yet and dropped them). A controller must ignore a repeated stamp.
        """
        # the first sample waits as long as the subscribers may take to appear: the answerer
        # may still be matching one of the topics (DDS discovery is per endpoint pair)
        wait = self.p["lockstep_timeout_s"]
        if offer_again:
            wait = max(wait, self.p["wait_for_subscribers_s"])
        end = time.monotonic() + wait
        offer = time.monotonic() + FIRST_OFFER_S
        with self._answer:
            while self._answered_ns < group_ns:
                if self.answer_sub.get_publisher_count() == 0:
                    self.unanswered += 1       # the controller under test has exited
                    return
                now = time.monotonic()
                if now >= end:
                    self.lost_handshakes += 1
                    self.lost_stamps.append(group_ns)
                    return
                if offer_again and now >= offer:
                    for msg in offer_again:
                        self.pubs[msg.topic].publish(msg.data)
                    self.offered_again += 1
                    offer = now + FIRST_OFFER_S
                self._answer.wait(min(end - now, offer - now if offer_again else end - now, 0.05))

    def _clock_loop(self) -> None:
        Clock = message_class("rosgraph_msgs/msg/Clock")
        period = 1.0 / self.p["clock_hz"]
        while rclpy.ok(context=self.context) and not getattr(self, "_done", False):
            now = self.timeline.bag_now()
            if now is not None and not self.timeline.paused:
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = divmod(now, 1_000_000_000)
                self.clock_pub.publish(msg)
            time.sleep(period)


def main(args=None) -> int:
    try:
        rclpy.init(args=args)
    except RuntimeError as exc:           # rclpy's RCLError: e.g. a missing params file
        print(f"replayer: error: {parameter_error(exc)}", file=sys.stderr)
        return 2
    node, spinner = None, None
    try:
        node = Replayer()
        # services and lock-step answers run beside the playing thread; the events
        # executor keeps the GIL while it spins in a thread, the default one does not
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        spinner = threading.Thread(target=ex.spin, daemon=True)
        spinner.start()
        summary = node.play()
        print(json.dumps(summary), flush=True)
        return 0
    except (BagError, SettingsError, ParameterException) as exc:
        print(f"replayer: error: {parameter_error(exc)}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if rclpy.ok():
            rclpy.shutdown()
        if spinner is not None:
            spinner.join(2.0)
        if node is not None:
            node.destroy_node()
