"""View node: the running graph's topics, live, in Foxglove (``kickcatch view``).

A rclpy node ``view`` runs a Foxglove WebSocket server (protocol
``foxglove.websocket.v1``, the ``foxglove-sdk`` package) on localhost and
advertises one channel per ROS topic of the graph (searched every
``DISCOVERY_PERIOD_S``): message encoding ``cdr``, schema encoding ``ros2msg``
with the complete message definition rosbag2 writes for the type
(:class:`kickcatch_ros.bag.schemas.TypeRegistry`), so Foxglove decodes the CDR
bytes as it decodes this project's bags.

Nothing is subscribed until a Foxglove client subscribes to a channel: only
then does the node create a raw ROS subscription (bytes, never deserialised)
with the publishers' reliability and durability and keep-last
``QOS_DEPTH``; each message is logged to the channel unchanged, with log time
= wall time of arrival (ns). When the last client unsubscribes (or
disconnects) the ROS subscription is destroyed again. With no client the node
adds nothing to the control loop but its DDS participant and the graph
queries once a second.

The SDK calls the server listener from its own thread; the listener only
queues the event, and the node's thread (the one spinning the executor)
creates and destroys the subscriptions between two spins.

Action feedback topics (``<action>/_action/feedback``, type
``pkg/action/X_FeedbackMessage``) have no ``.msg`` file; their definitions are
built by the same registry from the installed ``X.action`` (its feedback
section, and ``unique_identifier_msgs/UUID goal_id`` + ``pkg/X_Feedback
feedback`` for the wrapper), as rclpy builds those types.
"""
from __future__ import annotations

import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import foxglove
from foxglove import Channel, Schema

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from kickcatch_ros.bag import qos as bagqos
from kickcatch_ros.bag.schemas import SCHEMA_ENCODING, TypeRegistry, prefixes
from kickcatch_ros.ros.topics import ACTION_PARTS, message_class, qos_dict, qos_profile

NODE_NAME = "view"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DISCOVERY_PERIOD_S = 1.0   # wall s between two searches of the graph
QOS_DEPTH = 100            # keep-last depth of the bridge's subscriptions
SPIN_S = 0.05              # wall s of callbacks between two looks at the listener's queue
LAYOUTS = Path(__file__).with_name("view_layouts")


def layout_path(graph: str) -> Path:
    """The Foxglove layout (JSON) of graph ``magnetic`` or ``sphere``."""
    return LAYOUTS / f"{graph}.json"


# ------------------------------------------------------------------ types
def _action_sections(pkg: str, action: str) -> list[str] | None:
    """Goal, result and feedback texts of the installed ``pkg/action/<action>.action``."""
    for pfx in prefixes():
        f = pfx / "share" / pkg / "action" / f"{action}.action"
        if f.is_file():
            sections, lines = [], []
            for line in f.read_bytes().decode("utf-8").splitlines(keepends=True):
                if line.rstrip("\r\n") == "---":     # rosidl's separator: a line '---'
                    sections.append("".join(lines))
                    lines = []
                else:
                    lines.append(line)
            sections.append("".join(lines))
            return sections if len(sections) == 3 else None
    return None


class Definitions(TypeRegistry):
    """The bags' definitions (rosbag2's rule), plus the message types of an action.

    ``TypeRegistry.ensure`` asks ``_builtin_text`` for a type without a ``.msg``
    file; here an action's ``X_Goal``, ``X_Result``, ``X_Feedback`` (a section of
    ``X.action``) and ``X_FeedbackMessage`` get their text before the fallback.
    """

    def _builtin_text(self, name: str) -> str:
        pkg, _, typ = name.split("/")
        for part in ACTION_PARTS:
            if typ.endswith(part) and len(typ) > len(part):
                action = typ[:-len(part)]
                sections = _action_sections(pkg, action)
                if sections is None:
                    break
                if part == "_FeedbackMessage":
                    return (f"unique_identifier_msgs/UUID goal_id\n"
                            f"{pkg}/{action}_Feedback feedback\n")
                return sections[("_Goal", "_Result", "_Feedback").index(part)]
        return super()._builtin_text(name)


# ------------------------------------------------------------------ bridge
@dataclass
class Bridged:
    """One ROS topic, its Foxglove channel and (while clients want it) its subscription."""

    type_name: str
    channel: Channel
    clients: set[int] = field(default_factory=set)
    sub: object | None = None
    request: dict | None = None     # the subscription's QoS (rosbag2 profile dict)


class Listener(foxglove.ServerListener):
    """The SDK's server listener: queues (subscribe?, client id, channel id) for the node."""

    def __init__(self, events: queue.SimpleQueue):
        self.events = events

    def on_subscribe(self, client, channel) -> None:
        self.events.put((True, client.id, channel.id))

    def on_unsubscribe(self, client, channel) -> None:
        self.events.put((False, client.id, channel.id))


class View(Node):
    """See the module docstring."""

    def __init__(self, context: foxglove.Context, **kwargs):
        super().__init__(NODE_NAME, enable_rosout=False, start_parameter_services=False,
                         **kwargs)
        self.fox = context
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.topics: dict[str, Bridged] = {}
        self.by_channel: dict[int, str] = {}
        self.types = Definitions()
        self.skipped: set[str] = set()
        self.create_timer(DISCOVERY_PERIOD_S, self.discover,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    # ------------------------------------------------------------ discovery
    def discover(self) -> None:
        """Advertise new topics, unadvertise vanished ones, follow the publishers' QoS."""
        seen = set()
        for name, types in self.get_topic_names_and_types():
            if len(types) != 1:
                self._skip(name, f"has {len(types)} types {types}")
                continue
            seen.add(name)
            b = self.topics.get(name)
            if b is not None and b.type_name != types[0]:
                self._remove(name)
                b = None
            if b is None:
                self._advertise(name, types[0])
            elif b.sub is not None:
                request = self._request(name)
                if request is not None and not _same_qos(request, b.request):
                    self.get_logger().info(f"{name}: the publishers' QoS changed; resubscribing")
                    self._unsubscribe(name)
                    self._subscribe(name)
        for name in [n for n in self.topics if n not in seen]:
            self._remove(name)

    def _skip(self, name: str, why: str) -> None:
        if name not in self.skipped:
            self.skipped.add(name)
            self.get_logger().warn(f"not bridging {name}: {why}")

    def _advertise(self, name: str, type_name: str) -> None:
        if name in self.skipped:
            return
        try:
            text = self.types.definition(type_name)
            message_class(type_name)
        except Exception as exc:  # noqa: BLE001 - one topic without a definition is skipped
            self._skip(name, str(exc))
            return
        ch = Channel(name, message_encoding="cdr", context=self.fox,
                     schema=Schema(name=type_name, encoding=SCHEMA_ENCODING,
                                   data=text.encode("utf-8")))
        self.topics[name] = Bridged(type_name, ch)
        self.by_channel[ch.id()] = name

    def _remove(self, name: str) -> None:
        b = self.topics.pop(name)
        self._unsubscribe_bridged(b)
        self.by_channel.pop(b.channel.id(), None)
        b.channel.close()

    # --------------------------------------------------- client subscriptions
    def handle_events(self) -> None:
        """Apply the listener's queued (un)subscriptions: the first client subscribes to
        ROS, the last one leaving destroys the subscription."""
        while True:
            try:
                sub, client, channel = self.events.get_nowait()
            except queue.Empty:
                return
            name = self.by_channel.get(channel)
            b = self.topics.get(name) if name is not None else None
            if b is None:
                continue
            if sub:
                b.clients.add(client)
                if b.sub is None:
                    self._subscribe(name)
            else:
                b.clients.discard(client)
                if not b.clients:
                    self._unsubscribe(name)

    def _request(self, name: str) -> dict | None:
        offers = [qos_dict(i.qos_profile) for i in self.get_publishers_info_by_topic(name)]
        return bagqos.request_for(offers, QOS_DEPTH) if offers else None

    def _subscribe(self, name: str) -> None:
        b = self.topics[name]
        b.request = self._request(name) or bagqos.request_for([], QOS_DEPTH)
        log = b.channel.log

        def forward(data: bytes) -> None:
            log(data, log_time=time.time_ns())

        b.sub = self.create_subscription(message_class(b.type_name), name, forward,
                                         qos_profile(b.request), raw=True)
        self.get_logger().info(f"subscribed {name} ({b.request['reliability']}, "
                               f"{b.request['durability']}) for {len(b.clients)} client(s)")

    def _unsubscribe(self, name: str) -> None:
        if self._unsubscribe_bridged(self.topics[name]):
            self.get_logger().info(f"unsubscribed {name}: no client left")

    def _unsubscribe_bridged(self, b: Bridged) -> bool:
        if b.sub is None:
            return False
        self.destroy_subscription(b.sub)
        b.sub = None
        return True


def _same_qos(a: dict, b: dict | None) -> bool:
    return b is not None and all(a[k] == b[k] for k in ("reliability", "durability"))


def run(graph: str | None, host: str, port: int, stop: threading.Event) -> int:
    """Serve until ``stop`` is set (the caller's SIGINT/SIGTERM handler); the exit code."""
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    fox = foxglove.Context()
    server = node = None
    try:
        node = View(fox)
        try:
            server = foxglove.start_server(name="kickcatch view", host=host, port=port,
                                           server_listener=Listener(node.events), context=fox)
        except RuntimeError as exc:
            print(f"kickcatch view: error: {host}:{port}: {' '.join(str(exc).split())}",
                  file=sys.stderr)
            return 1
        layout = f"; layout {layout_path(graph)}" if graph else ""
        print(f"[view] Foxglove WebSocket server on ws://{host}:{server.port} "
              f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}){layout}", flush=True)
        ex = EventsExecutor()
        ex.add_node(node)
        node.discover()
        never = Future()
        while not stop.is_set() and rclpy.ok():
            # whole batches of callbacks in the executor's C++ loop (as the recorder does)
            ex.spin_until_future_complete(never, timeout_sec=SPIN_S)
            node.handle_events()
        return 0
    finally:
        if server is not None:
            server.stop()
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
