"""Recorder node: the graph's topics into a rosbag2 bag (MCAP), like ``ros2 bag record``.

It subscribes with ``raw=True``, so the serialized bytes go into the bag
unchanged, to a list of topics or to every topic the graph shows (searched
every ``discovery_period_s``; hidden topics are left out). A topic is
subscribed as soon as it appears, even if only a subscriber names it yet
(the plant's command topic), so the first commands are not missed. The
subscription matches the publishers' QoS (reliable only if all publishers
are, as rosbag2 does) with a deep keep-last queue, and is made best effort
if a best-effort publisher appears later.

Record time: ROS (wall) time at arrival, or with ``use_sim_time`` the last
/clock value received; as in rosbag2, nothing is written before the first
/clock (those messages are counted as received, not written), except latched
(transient-local) messages: they are a run's inputs (a goal, a reference) and
are written with the first /clock's time. The bag is
written by :class:`kickcatch_ros.bag.BagWriter`; SIGINT/SIGTERM close it
completely, and after SIGKILL every closed split and every finished chunk of
the open one is on disk (chunks are ended every ``chunk_flush_period_s``).
On close it logs, and prints as one JSON line, the per-topic counters.

``max_duration_s`` counts wall time from the first message written (the
recording's start: the recorder is subscribed and a first message came, with
``use_sim_time`` the first after /clock; nothing written, no end). A message
that reaches the recorder (DDS reception time) after start + duration is not
written and not counted as received, but as ``after_duration``; every one
received before is written: the last ``TAKE_WINDOW_S`` are taken straight
from the subscriptions by reception time, not through the executor.
"""
from __future__ import annotations

import json
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from kickcatch_ros.bag import qos as bagqos
from kickcatch_ros.bag.schemas import SchemaError
from kickcatch_ros.bag.writer import BagWriter
from kickcatch_ros.ros.params import declare
from kickcatch_ros.ros.runner import parameter_error
from kickcatch_ros.ros.topics import clock_ns, message_class, qos_dict, qos_profile, topic_names
from kickcatch_ros.settings import ParamSpec

SPECS = (
    ParamSpec("output", "str", "bag directory to create ('' = rosbag2_<date-time> here)",
              default=""),
    ParamSpec("topics", "str", "comma-separated topics to record ('' = every topic)",
              default=""),
    ParamSpec("exclude", "str", "comma-separated topics never recorded", default=""),
    ParamSpec("discovery_period_s", "float", "s wall, how often the graph is searched",
              0.01, 60.0, default=0.1),
    ParamSpec("max_bag_size_bytes", "int", "bytes, split when a file reaches this (0 = never)",
              0, 2**62, default=0),
    ParamSpec("max_bag_duration_s", "float",
              "s record time, split when a file spans this (0 = never)", 0.0, 1e9, default=0.0),
    ParamSpec("chunk_size_bytes", "int", "bytes, uncompressed MCAP chunk size", 512, 2**30,
              default=256 * 1024),
    ParamSpec("chunk_flush_period_s", "float",
              "s wall, end the open chunk at least this often (0 = only when full)",
              0.0, 3600.0, default=0.5),
    ParamSpec("compression", "str", "MCAP chunk compression", choices=("zstd", "lz4", "none"),
              default="zstd"),
    ParamSpec("qos_depth", "int", "keep-last depth of the recording subscriptions", 1, 1_000_000,
              default=10000),
    ParamSpec("max_duration_s", "float",
              "s wall, record this long from the first message written (the recorder is "
              "subscribed and a message came; with use_sim_time the first after /clock), then "
              "close; later messages are not written (0 = until a signal)",
              0.0, 1e9, default=0.0),
    ParamSpec("executor", "str", "rclpy executor", choices=("events", "default"),
              default="events"),
)

NEVER = 2**63 - 1      # ns, the end of a recording without max_duration_s
TAKE_WINDOW_S = 0.05   # s wall before the duration's end (> the executor's return latency):
#                        from then on messages are taken by reception time
TAKE_SETTLE_NS = 5_000_000  # ns after the end: a message received before it is in the queue

def default_output() -> str:
    return datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


class Recorder(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        self.p = declare(self, SPECS, {})
        self.sim = bool(self.get_parameter("use_sim_time").value)
        self.wanted = topic_names(self.p["topics"])
        self.excluded = topic_names(self.p["exclude"])
        self.writer = BagWriter(
            Path(self.p["output"] or default_output()),
            max_bytes=self.p["max_bag_size_bytes"],
            max_duration_ns=round(self.p["max_bag_duration_s"] * 1e9),
            chunk_size=self.p["chunk_size_bytes"], compression=self.p["compression"],
            custom_data={"kickcatch_ros.recorder": "sim time" if self.sim else "ros time"})
        self.subs: dict[str, object] = {}
        self.requests: dict[str, dict] = {}
        self.matched: set[str] = set()
        self.skipped: dict[str, int] = {}     # received before the first /clock
        self._held: list = []                  # latched messages before the first /clock
        self.ignored: set[str] = set()
        self._clock: int | None = None
        self.duration_ns = round(self.p["max_duration_s"] * 1e9)
        self.start_ns: int | None = None      # wall ns of the first message written
        self.end_ns = NEVER                   # wall ns; a message received later is not written
        self.late: dict[str, int] = {}        # per topic: received after end_ns, not written
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.sim:
            self._clock_sub = self.create_subscription(
                message_class("rosgraph_msgs/msg/Clock"), "/clock", self._on_clock,
                qos_profile(bagqos.profile(depth=self.p["qos_depth"])), raw=True)
        self.create_timer(self.p["discovery_period_s"], self.discover, clock=steady)
        if self.p["chunk_flush_period_s"] > 0:
            self.create_timer(self.p["chunk_flush_period_s"], self.writer.flush, clock=steady)
        self.get_logger().info(f"recording into {self.writer.path} "
                               f"({'sim' if self.sim else 'ROS'} time, "
                               f"{'topics ' + ','.join(sorted(self.wanted)) if self.wanted else 'all topics'})")
        self.discover()

    # ------------------------------------------------------------ discovery
    def discover(self) -> None:
        """Subscribe to new topics; adapt QoS and offered profiles of known ones."""
        for name, types in self.get_topic_names_and_types():
            if not self._selected(name):
                continue
            if len(types) != 1:
                self._ignore(name, f"has {len(types)} types {types}")
                continue
            infos = self.get_publishers_info_by_topic(name)
            offers = [qos_dict(i.qos_profile) for i in infos]
            if name not in self.subs:
                self._subscribe(name, types[0], offers, infos)
            else:
                self._update(name, offers)
        for name, sub in self.subs.items():
            if name not in self.matched and sub.get_publisher_count() > 0:
                self.matched.add(name)
                self.get_logger().info(f"matched {name} ({sub.get_publisher_count()} publishers)")

    def _selected(self, name: str) -> bool:
        if name in self.excluded or name in self.ignored:
            return False
        if self.wanted:
            return name in self.wanted
        return not any(part.startswith("_") for part in name.split("/"))

    def _ignore(self, name: str, why: str) -> None:
        self.ignored.add(name)
        self.get_logger().warn(f"not recording {name}: {why}")

    def _subscribe(self, name: str, type_name: str, offers: list[dict], infos) -> None:
        try:
            cls = message_class(type_name)
            wire_hash = str(infos[0].topic_type_hash) if infos else None
            topic = self.writer.add_topic(name, type_name, offers, type_hash=wire_hash)
        except (ImportError, AttributeError, SchemaError) as exc:
            self._ignore(name, f"type {type_name} unavailable ({exc})")
            return
        if wire_hash and wire_hash != self.writer.registry.type_hash(type_name):
            self.get_logger().warn(f"{name}: publishers' type hash {wire_hash} differs from the "
                                   f"installed {type_name}; recording the publishers' hash")
        request = bagqos.request_for(offers, self.p["qos_depth"])
        self.requests[name] = request
        self.subs[name] = self.create_subscription(cls, name, self._callback(topic),
                                                   qos_profile(request), raw=True)
        self.get_logger().info(f"recording {name} ({type_name}, {request['reliability']}, "
                               f"{len(offers)} publishers)")

    def _update(self, name: str, offers: list[dict]) -> None:
        topic = self.writer.topics[name]
        if offers and offers != topic.offered_qos:
            topic.offered_qos = offers
        why = bagqos.resubscribe_reason(self.requests[name], offers, topic.received)
        if why is not None:
            self.destroy_subscription(self.subs.pop(name))
            self.matched.discard(name)
            self.get_logger().warn(f"{name}: a best-effort publisher appeared; resubscribing "
                                   "best effort" if why == "best effort" else
                                   f"{name}: latched publishers; resubscribing transient local")
            request = bagqos.request_for(offers, self.p["qos_depth"])
            self.requests[name] = request
            self.subs[name] = self.create_subscription(message_class(topic.type), name,
                                                       self._callback(topic),
                                                       qos_profile(request), raw=True)

    # ------------------------------------------------------------ duration
    def _started(self, t_ns: int) -> None:
        """The first message is written at wall ``t_ns`` (ns): ``max_duration_s`` runs from here."""
        self.start_ns = t_ns
        if self.duration_ns:
            self.end_ns = t_ns + self.duration_ns
            self.get_logger().info(f"first message written: recording "
                                   f"{self.p['max_duration_s']} s from now")

    def _late(self, topic, t_ns: int) -> bool:
        """True (and counted) if a message of ``topic`` received at wall ``t_ns`` is too late."""
        if t_ns <= self.end_ns:
            return False
        self.late[topic.name] = self.late.get(topic.name, 0) + 1
        return True

    def remaining_s(self) -> float:
        """s wall until the duration ends (infinite before the first message or without one)."""
        return float("inf") if self.end_ns == NEVER else (self.end_ns - time.time_ns()) * 1e-9

    def take_until_end(self) -> None:
        """The duration's last moments, outside the executor: poll the subscriptions until
        ``TAKE_SETTLE_NS`` after the end, so every message received up to the end is written."""
        subs = list(self.subs.values()) + ([self._clock_sub] if self.sim else [])
        while True:
            past = time.time_ns() > self.end_ns + TAKE_SETTLE_NS
            self._take(subs)
            if past:
                return
            time.sleep(0.001)

    @staticmethod
    def _take(subs: list) -> None:
        """Every queued message of ``subs`` to its callback, in order of DDS reception time."""
        batch = []
        for sub in subs:
            with sub.handle:
                while (got := sub.handle.take_message(sub.msg_type, True)) is not None:
                    t = got[1].get("received_timestamp") or time.time_ns()
                    batch.append((t, sub.callback, got[0]))
        for t, callback, data in sorted(batch, key=lambda b: b[0]):
            callback(data, t)

    # ------------------------------------------------------------ recording
    def _on_clock(self, data: bytes, t_ns: int | None = None) -> None:
        self._clock = clock_ns(data)
        self._write_held()

    def _write_held(self) -> None:
        """Latched messages that came before the first /clock, stamped with its time."""
        held, self._held = self._held, []
        if held and self.start_ns is None:
            self._started(time.time_ns())
        for topic, data in held:
            self.writer.write(topic, data, self._clock)

    def _callback(self, topic):
        """The subscription callback of ``topic``; ``t_ns``: reception time (wall ns) if known."""
        write = self.writer.write
        if not self.sim:
            def on_message(data: bytes, t_ns: int | None = None) -> None:
                t = time.time_ns() if t_ns is None else t_ns
                if self._late(topic, t):
                    return
                topic.received += 1
                if self.start_ns is None:
                    self._started(t)
                write(topic, data, t)
            return on_message
        is_clock = topic.name == "/clock"

        def on_sim_message(data: bytes, t_ns: int | None = None) -> None:
            wall = time.time_ns() if t_ns is None else t_ns
            if self._late(topic, wall):
                return
            topic.received += 1
            if is_clock:
                self._clock = clock_ns(data)
            if self._clock is None:
                if self.requests.get(topic.name, {}).get("durability") == "transient_local":
                    self._held.append((topic, data))   # a latched input of the run: keep it
                else:
                    self.skipped[topic.name] = self.skipped.get(topic.name, 0) + 1
                return
            if self._held:
                self._write_held()
            if self.start_ns is None:
                self._started(wall)
            write(topic, data, self._clock)
        return on_sim_message

    def close(self) -> dict:
        """Close the bag; report the per-topic counters (received, written)."""
        summary = self.writer.close()
        summary["skipped_before_clock"] = dict(self.skipped)
        summary["after_duration"] = dict(self.late)
        # printed, not logged: /rosout may be gone (external shutdown)
        for name, c in summary["topics"].items():
            print(f"recorder: {name}: received {c['received']}, written {c['written']}",
                  file=sys.stderr)
        print(f"recorder: closed {summary['bag']}: {summary['message_count']} messages in "
              f"{len(summary['files'])} files", file=sys.stderr, flush=True)
        return summary


DRAIN_QUIET_S = 0.05   # s wall without a new message ends the drain after a stop signal
DRAIN_MAX_S = 3.0


def _received(node: Recorder) -> int:
    return sum(t.received for t in node.writer.topics.values())


def spin(node: Recorder, ex, stop: list) -> None:
    """Record until a signal (or ``max_duration_s``), then drain what DDS still holds.

    Whole batches of callbacks run in the executor's C++ loop (not spin_once() per
    message); control comes back every 0.1 s for the stop flag, and ``TAKE_WINDOW_S``
    before the duration's end, whose last messages :meth:`Recorder.take_until_end`
    takes by reception time. The signal handlers are ours, not rclpy's: rclpy's would
    shut the context down at once, and messages already received but not yet taken
    (the last milliseconds) would be lost.
    """
    never = Future()
    left = node.remaining_s() - TAKE_WINDOW_S
    while not stop and rclpy.ok() and left > 0:
        ex.spin_until_future_complete(never, timeout_sec=min(0.1, left))  # a timeout <= 0 blocks
        left = node.remaining_s() - TAKE_WINDOW_S
    if not stop and rclpy.ok():
        node.take_until_end()
        node.get_logger().info(f"{node.p['max_duration_s']} s recorded, closing")
        return
    deadline = time.monotonic() + DRAIN_MAX_S
    before = -1
    while rclpy.ok() and before != _received(node) and time.monotonic() < deadline:
        before = _received(node)
        ex.spin_until_future_complete(never, timeout_sec=DRAIN_QUIET_S)


def main(args=None) -> int:
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as exc:           # rclpy's RCLError: e.g. a missing params file
        print(f"recorder: error: {parameter_error(exc)}", file=sys.stderr)
        return 2
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    node = ex = None
    try:
        node = Recorder()
        ex = EventsExecutor() if node.p["executor"] == "events" else SingleThreadedExecutor()
        ex.add_node(node)
        spin(node, ex, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001 - report a setup error, still close the bag
        print(f"recorder: error: {parameter_error(exc)}", file=sys.stderr)
        if node is None:
            return 2
    finally:
        if ex is not None:
            # the executor lets go of the node's entities before they are destroyed: a
            # recorder that had resubscribed once died of SIGSEGV on SIGINT here (1 in a full
            # suite; rclpy's EventsExecutor and destroyed entities, ros2/rclpy#1644)
            ex.remove_node(node)
            ex.shutdown()
        if node is not None:
            summary = node.close()
            print(json.dumps(summary), flush=True)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
