"""`kickcatch view`: the running graph in Foxglove, over the Foxglove WebSocket protocol.

A lock-step magnetic graph (plant_simulator and magnetic_controller, processes) and
`kickcatch view magnetic` (a process) in this run's ROS domain; the test is a Foxglove client
(a minimal WebSocket client on the standard library, subprotocol foxglove.sdk.v1) and
has a probe node that counts the subscribers of /magnetic/position. Checked: the channels
are advertised as cdr with rosbag2's ros2msg definitions; the view subscribes to nothing
before a client subscribes, forwards the CDR samples unchanged (they decode into the real
types, finite, stamped and advancing) and drops its ROS subscription when the client
unsubscribes; SIGINT and SIGTERM end it with exit code 0. The layouts are valid Foxglove
layouts whose message paths name the contract's topics and real fields.
"""
from __future__ import annotations

import base64
import hashlib
import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import rclpy
from kickcatch_interfaces.msg import (CoilCurrents, MagneticState, PiezoKickCommand,
                                      ProofMassPosition, ReferenceTrajectory, SphereKick,
                                      SphereReference)
from geometry_msgs.msg import Vector3Stamped
from rclpy.serialization import deserialize_message
from ros_helpers import wait_until

from kickcatch_ros import contract
from kickcatch_ros.launch import Graph, node_args
from kickcatch_ros.ros.topics import message_class
from kickcatch_ros.ros.view_node import layout_path

pytestmark = pytest.mark.ros
KICKCATCH = sys.prefix + "/bin/kickcatch"
# foxglove-sdk 0.30 speaks the Foxglove WebSocket protocol under the subprotocol name
# "foxglove.sdk.v1" (the same messages as "foxglove.websocket.v1", which it refuses: HTTP 400)
SUBPROTOCOL = "foxglove.sdk.v1"
POSITION, CURRENTS = "/" + contract.MAGNETIC["position"], "/" + contract.MAGNETIC["currents"]
FEEDBACK = "/" + contract.MAGNETIC["move_to"] + "/_action/feedback"
# what the layouts may plot: the contract's topics (and the MoveTo feedback), by type
TOPIC_TYPES = {
    "magnetic": {POSITION: ProofMassPosition, CURRENTS: CoilCurrents,
                 "/" + contract.MAGNETIC["truth"]: MagneticState,
                 "/" + contract.MAGNETIC["kick_cmd"]: PiezoKickCommand,
                 "/" + contract.MAGNETIC["executed_plan"]: ReferenceTrajectory,
                 FEEDBACK: message_class("kickcatch_interfaces/action/MoveTo_FeedbackMessage")},
    "sphere": {"/" + contract.SPHERE["normal"]: Vector3Stamped,
               "/" + contract.SPHERE["reference"]: SphereReference,
               "/" + contract.SPHERE["kick"]: SphereKick},
}
NUMERIC = {"double", "float", "boolean", "octet", "int8", "uint8", "int16", "uint16", "int32",
           "uint32", "int64", "uint64"}


# ------------------------------------------------------------ a WebSocket client
class WebSocket:
    """Just enough RFC 6455 for a Foxglove client: handshake, masked text out, frames in."""

    GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"

    def __init__(self, host: str, port: int, protocol: str, timeout: float = 10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                           f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {protocol}\r\n"
                           "\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self._fill()
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        lines = head.decode().split("\r\n")
        assert lines[0].split()[1] == "101", lines
        fields = {k.strip().lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines[1:])}
        accept = base64.b64encode(hashlib.sha1((key + self.GUID).encode()).digest()).decode()
        assert fields.get("sec-websocket-accept") == accept, fields
        self.protocol = fields.get("sec-websocket-protocol")

    def _fill(self) -> None:
        data = self.sock.recv(1 << 16)
        if not data:
            raise ConnectionError("the server closed the connection")
        self.buf += data

    def _take(self, n: int) -> bytes:
        while len(self.buf) < n:
            self._fill()
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def _send(self, opcode: int, payload: bytes) -> None:
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))

    def send_json(self, obj) -> None:
        self._send(0x1, json.dumps(obj).encode())

    def recv(self) -> tuple[int, bytes]:
        """The next whole message: (1 text | 2 binary, payload); answers pings."""
        opcode, parts = None, []
        while True:
            b0, b1 = self._take(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._take(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._take(8))[0]
            mask = self._take(4) if b1 & 0x80 else None
            data = self._take(n)
            if mask:
                data = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
            op = b0 & 0x0F
            if op == 0x9:
                self._send(0xA, data)
                continue
            if op == 0x8:
                raise ConnectionError(f"close frame {data!r}")
            if op == 0xA:
                continue
            if op != 0x0:
                opcode = op
            parts.append(data)
            if b0 & 0x80:
                return opcode, b"".join(parts)

    def close(self) -> None:
        try:
            self._send(0x8, struct.pack(">H", 1000))
        except OSError:
            pass
        self.sock.close()


# ------------------------------------------------------------ fixtures
def start_view(env, *args) -> tuple[subprocess.Popen, list[str]]:
    proc = subprocess.Popen([KICKCATCH, "view", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[str] = []

    def pump():
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
    threading.Thread(target=pump, daemon=True).start()
    return proc, lines


def view_port(proc, lines, timeout=60.0) -> int:
    found = []

    def banner():
        found[:] = [m for ln in lines if (m := re.search(r"ws://127\.0\.0\.1:(\d+)", ln))]
        return found or proc.poll() is not None
    assert wait_until(banner, timeout, poll=0.05) and found, lines
    return int(found[0].group(1))


def stop(proc, sig, timeout=20.0) -> int:
    os.killpg(proc.pid, sig)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise


@pytest.fixture(scope="module")
def rig():
    """Lock-step plant + controller, `kickcatch view magnetic --port 0`, a probe node."""
    env = dict(os.environ)            # conftest: this run's ROS_DOMAIN_ID, localhost discovery
    assert env.get("ROS_DOMAIN_ID")
    g = Graph(env, echo=False)
    view = None
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        g.start("plant", "plant_simulator", node_args("magnetic", "plant_simulator.yaml", env,
                overrides=["clock_mode:=lockstep", "initial_state:=equilibrium0"]))
        g.start("controller", "magnetic_controller", node_args(
            "magnetic", "magnetic_controller.yaml", env, overrides=["use_sim_time:=true"]))
        view, lines = start_view(env, "magnetic", "--port", "0")
        probe = rclpy.create_node("view_probe", context=ctx)
        yield g, view, lines, probe
    finally:
        if view is not None and view.poll() is None:
            stop(view, signal.SIGKILL)
        g.stop()
        ctx.shutdown()


def subscribers(probe, topic) -> list[str]:
    return sorted(i.node_name for i in probe.get_subscriptions_info_by_topic(topic))


def advertised(ws, topics, timeout) -> dict[str, dict]:
    """Channels by topic once every one of ``topics`` was advertised (serverInfo checked)."""
    channels, info = {}, None
    end = time.monotonic() + timeout
    while time.monotonic() < end and not (info and topics <= set(channels)):
        op, data = ws.recv()
        if op != 1:
            continue
        msg = json.loads(data)
        if msg["op"] == "serverInfo":
            info = msg
        elif msg["op"] == "advertise":
            channels.update({c["topic"]: c for c in msg["channels"]})
        elif msg["op"] == "unadvertise":
            channels = {t: c for t, c in channels.items() if c["id"] not in msg["channelIds"]}
    assert info is not None and topics <= set(channels), (info, sorted(channels))
    return channels


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


# ------------------------------------------------------------ tests
def test_view_bridges_on_demand_and_forwards_cdr(rig):
    g, view, lines, probe = rig
    t0 = time.monotonic()
    port = view_port(view, lines)
    assert wait_until(lambda: subscribers(probe, POSITION) == ["magnetic_controller"], 60.0), \
        (subscribers(probe, POSITION), [n.lines[-5:] for n in g.nodes])
    ws = WebSocket("127.0.0.1", port, SUBPROTOCOL)
    try:
        assert ws.protocol == SUBPROTOCOL
        ch = advertised(ws, set(TOPIC_TYPES["magnetic"]), 30.0)
        for topic, typ in ((POSITION, "ProofMassPosition"), (CURRENTS, "CoilCurrents")):
            c = ch[topic]
            assert c["encoding"] == "cdr" and c["schemaEncoding"] == "ros2msg", c
            assert c["schemaName"] == f"kickcatch_interfaces/msg/{typ}"
            assert "\nMSG: std_msgs/Header\n" in c["schema"], c["schema"]
        assert "\nMSG: kickcatch_interfaces/MoveTo_Feedback\n" in ch[FEEDBACK]["schema"]
        # every topic the magnetic layout plots is on offer, with the type the layout assumes
        for topic, cls in TOPIC_TYPES["magnetic"].items():
            assert topic in ch and ch[topic]["schemaName"].endswith("/" + cls.__name__), topic

        # advertised, but nothing subscribed to ROS: the view is in the graph, not on the topic
        assert wait_until(lambda: "view" in probe.get_node_names(), 20.0)
        time.sleep(1.5)           # more than one discovery period of the view
        assert subscribers(probe, POSITION) == ["magnetic_controller"]
        assert "view" not in subscribers(probe, CURRENTS)

        ids = {1: (POSITION, ProofMassPosition), 2: (CURRENTS, CoilCurrents)}
        ws.send_json({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": ch[topic]["id"]} for sid, (topic, _) in ids.items()]})
        got = {1: [], 2: []}
        end = time.monotonic() + 40.0
        while time.monotonic() < end and min(len(v) for v in got.values()) < 300:
            op, data = ws.recv()
            if op != 2:
                continue
            assert data[0] == 1, data[:1]          # opcode 1: message data
            sid, log_time = struct.unpack_from("<IQ", data, 1)
            got[sid].append((log_time, deserialize_message(data[13:], ids[sid][1])))
        assert min(len(v) for v in got.values()) >= 300, {k: len(v) for k, v in got.items()}
        assert "view" in subscribers(probe, POSITION)
        now = time.time_ns()
        for sid, msgs in got.items():
            logs = [t for t, _ in msgs]
            stamps = [stamp_ns(m) for _, m in msgs]
            assert all(abs(now - t) < 120e9 for t in logs), (now, logs[:3])   # wall ns
            assert logs == sorted(logs)
            assert all(b > a for a, b in zip(stamps, stamps[1:])), stamps[:20]  # advancing
            assert stamps[0] > 0 and stamps[-1] - stamps[0] > 0.05e9            # > 100 samples
        assert all(math.isfinite(m.position) and 0 <= m.position < 0.02 for _, m in got[1])
        assert all(len(m.current) == 2 and all(map(math.isfinite, m.current)) for _, m in got[2])

        ws.send_json({"op": "unsubscribe", "subscriptionIds": [1, 2]})
        assert wait_until(lambda: subscribers(probe, POSITION) == ["magnetic_controller"]
                          and "view" not in subscribers(probe, CURRENTS), 10.0), \
            subscribers(probe, POSITION)
    finally:
        ws.close()
    rc = stop(view, signal.SIGINT)
    assert rc == 0, lines[-20:]
    assert not any("Traceback" in ln for ln in lines), lines
    assert any("subscribed /magnetic/position" in ln for ln in lines), lines
    assert time.monotonic() - t0 < 120


def test_sigterm_exits_0_and_a_taken_port_is_one_line():
    env = dict(os.environ)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy, blines = start_view(env, "--port", str(taken.getsockname()[1]))
        assert busy.wait(60.0) == 1
    assert wait_until(lambda: any("error" in ln for ln in blines), 5.0), blines
    errors = [ln for ln in blines if "error" in ln]
    assert len(errors) == 1 and errors[0].startswith("kickcatch view: error: "), blines
    assert not any("Traceback" in ln for ln in blines), blines
    proc, lines = start_view(env, "sphere", "--port", "0")
    view_port(proc, lines)
    assert any(str(layout_path("sphere")) in ln for ln in lines), lines
    assert stop(proc, signal.SIGTERM) == 0, lines
    assert not any("Traceback" in ln for ln in lines), lines


@pytest.mark.parametrize("bad", ["-1", "65536", "8765.5", "http", "nan"])
def test_bad_port_is_one_line_exit_2(bad):
    proc = subprocess.run([KICKCATCH, "view", "--port", bad], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and proc.stdout == "", proc
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("kickcatch view: error:")


def test_print_layout_names_the_file():
    proc = subprocess.run([KICKCATCH, "view", "--print-layout", "magnetic"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    path = Path(proc.stdout.strip())
    assert path == layout_path("magnetic") and json.loads(path.read_text())["configById"]


# ------------------------------------------------------------ layouts
def _resolve(cls, fields: list[str], topic: str) -> None:
    """Walk a Foxglove message path's fields through the rclpy class; it must end in a number."""
    typ = None
    for f in fields:
        m = re.fullmatch(r"(\w+)(\[(?:\d+|:)\])?", f)
        assert m and cls is not None, (topic, fields)
        types = cls.get_fields_and_field_types()
        assert m.group(1) in types, (topic, f, sorted(types))
        typ = types[m.group(1)]
        if m.group(2):
            arr = re.fullmatch(r"sequence<([^,>]+)(?:, \d+)?>|([^\[]+)\[\d+\]", typ)
            assert arr, (topic, f, typ)
            typ = arr.group(1) or arr.group(2)
        if "/" in typ:
            pkg, name = typ.split("/")
            try:
                cls = message_class(f"{pkg}/msg/{name}")
            except (AttributeError, ImportError):
                cls = message_class(f"{pkg}/action/{name}")
        else:
            cls = None
    assert typ in NUMERIC, (topic, fields, typ)


def _tree_panels(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert node["direction"] in ("row", "column")
    return _tree_panels(node["first"]) + _tree_panels(node["second"])


@pytest.mark.parametrize("graph", ["magnetic", "sphere"])
def test_layouts_plot_contract_topics(graph):
    lay = json.loads(layout_path(graph).read_text())
    assert {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"} <= set(lay)
    panels = lay["configById"]
    assert sorted(_tree_panels(lay["layout"])) == sorted(panels)
    allowed = TOPIC_TYPES[graph]
    seen = set()
    for pid, cfg in panels.items():
        assert pid.split("!")[0] == "Plot" and cfg["paths"], pid
        values = [p["value"] for p in cfg["paths"]]
        if cfg.get("xAxisPath"):
            values.append(cfg["xAxisPath"]["value"])
        for v in values:
            topic, *fields = v.split(".")
            assert topic in allowed, (pid, v, sorted(allowed))
            _resolve(allowed[topic], fields, topic)
            seen.add(topic)
    assert seen == set(allowed)
