"""Recorder throughput, side by side with the plain ``mcap`` writer (same messages).

    .venv/bin/python bench/bench_recorder.py [--seconds 3] [--json]

1. Writing only (no ROS): the plant's four per-sample messages (/clock,
   position, currents, ground truth; serialized by rclpy) written N times with
   the plain ``mcap.writer.Writer`` and with ``kickcatch_ros.bag.BagWriter``
   (zstd chunks of 256 KiB both), in messages per second.
2. The recorder node over DDS (localhost, a private domain): this process
   publishes the same four topics with the plant's QoS (reliable, keep last 10)
   as fast as it can, then at the plant's 2 kHz (4 messages per sample); the
   recorder's written count against the published count gives its rate and
   its drops, for the events executor and the default one.

With ``--json`` the last stdout line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from kickcatch_ros.rosenv import isolated_env  # noqa: E402

os.environ.update(isolated_env())

import rclpy  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from kickcatch_interfaces.msg import CoilCurrents, MagneticState, ProofMassPosition  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from kickcatch_ros.bag import BagWriter  # noqa: E402
from kickcatch_ros.bag.schemas import TypeRegistry  # noqa: E402
from kickcatch_ros.launch import Graph  # noqa: E402
from kickcatch_ros.ros.qos import STREAM as QOS  # noqa: E402

TOPICS = {"/clock": Clock, "/magnetic/position": ProofMassPosition,
          "/magnetic/currents": CoilCurrents, "/magnetic/ground_truth": MagneticState}
TYPES = {"/clock": "rosgraph_msgs/msg/Clock",
         "/magnetic/position": "kickcatch_interfaces/msg/ProofMassPosition",
         "/magnetic/currents": "kickcatch_interfaces/msg/CoilCurrents",
         "/magnetic/ground_truth": "kickcatch_interfaces/msg/MagneticState"}
CHUNK = 256 * 1024


def sample(k: int) -> dict:
    """The plant's messages of sample k (2 kHz stamps)."""
    stamp = Time(sec=0, nanosec=k * 500_000 % 1_000_000_000)
    pos = ProofMassPosition(position=1e-6 * k)
    cur = CoilCurrents(current=[1e-5 * k, -1e-5 * k])
    truth = MagneticState(position=1e-6 * k, velocity=0.1, current=[1e-5, 2e-5],
                          coil_voltage=[0.0, 0.0], energy=1e-6)
    for m in (pos, cur, truth):
        m.header.stamp = stamp
    return {"/clock": Clock(clock=stamp), "/magnetic/position": pos,
            "/magnetic/currents": cur, "/magnetic/ground_truth": truth}


def payloads(n_samples: int) -> list[tuple[str, bytes]]:
    return [(t, serialize_message(m)) for k in range(n_samples) for t, m in sample(k).items()]


def bench_plain_mcap(msgs, out: Path) -> float:
    reg = TypeRegistry()
    t0 = time.perf_counter()
    with open(out, "wb") as fh:
        w = Writer(fh, chunk_size=CHUNK, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="bench")
        ch = {}
        for topic, type_name in TYPES.items():
            sid = w.register_schema(type_name, "ros2msg", reg.definition(type_name).encode())
            ch[topic] = w.register_channel(topic, "cdr", sid)
        for i, (topic, data) in enumerate(msgs):
            w.add_message(ch[topic], i * 125_000, data, i * 125_000)
        w.finish()
    return len(msgs) / (time.perf_counter() - t0)


def bench_bag_writer(msgs, out: Path) -> float:
    t0 = time.perf_counter()
    w = BagWriter(out, chunk_size=CHUNK, compression="zstd")
    topics = {t: w.add_topic(t, ty) for t, ty in TYPES.items()}
    for i, (topic, data) in enumerate(msgs):
        tp = topics[topic]
        tp.received += 1
        w.write(tp, data, i * 125_000)
    w.close()
    return len(msgs) / (time.perf_counter() - t0)


def bench_recorder(tmp: Path, executor: str, seconds: float, rate_hz: float | None) -> dict:
    """Publish for ``seconds`` (at ``rate_hz`` samples/s, or flat out) into a recorder."""
    out = tmp / f"rec_{executor}_{int(rate_hz or 0)}"
    node = rclpy.create_node("bench_publisher")
    pubs = {t: node.create_publisher(cls, t, QOS) for t, cls in TOPICS.items()}
    msgs = [sample(k) for k in range(2000)]
    with Graph(dict(os.environ), echo=False) as graph:
        rec = graph.start("recorder", "recorder", [
            "--ros-args", "-p", f"output:={out}", "-p", f"executor:={executor}",
            "-p", f"topics:={','.join(TOPICS)}", "-p", "discovery_period_s:=0.05"])
        end = time.monotonic() + 60
        while time.monotonic() < end and not all(
                any(f"matched {t}" in line for line in rec.lines) for t in TOPICS):
            time.sleep(0.05)
        time.sleep(0.5)
        sent, k = 0, 0
        t0 = time.perf_counter()
        while (now := time.perf_counter()) - t0 < seconds:
            if rate_hz and now < t0 + k / rate_hz:
                left = t0 + k / rate_hz - now     # sleep most of the gap, spin the rest
                if left > 3e-4:
                    time.sleep(left - 2e-4)
                continue
            for t, m in msgs[k % len(msgs)].items():
                pubs[t].publish(m)
            sent += len(TOPICS)
            k += 1
        pub_s = time.perf_counter() - t0
        time.sleep(1.0)                           # let the recorder drain its queues
        os.killpg(rec.proc.pid, signal.SIGINT)
        rec.proc.wait(30)
        time.sleep(0.1)
    node.destroy_node()
    summary = json.loads(next(line for line in reversed(rec.lines) if line.startswith("{")))
    written = sum(summary["topics"][t]["written"] for t in TOPICS)
    shutil.rmtree(out, ignore_errors=True)
    return {"executor": executor, "target_hz": rate_hz or 0, "published": sent,
            "published_per_s": sent / pub_s, "written": written,
            "written_per_s": written / pub_s, "dropped": sent - written}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="s per DDS run")
    ap.add_argument("--samples", type=int, default=10000, help="samples (x4 messages) written")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    rclpy.init()
    try:
        msgs = payloads(args.samples)
        res = {"messages": len(msgs),
               "mcap_writer_msgs_per_s": bench_plain_mcap(msgs, tmp / "plain.mcap"),
               "bag_writer_msgs_per_s": bench_bag_writer(msgs, tmp / "bag"),
               "recorder": [bench_recorder(tmp, ex, args.seconds, hz)
                            for ex in ("events", "default") for hz in (None, 2000.0)]}
    finally:
        rclpy.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"writing {res['messages']} plant messages (zstd, {CHUNK // 1024} KiB chunks):")
    print(f"  plain mcap Writer   {res['mcap_writer_msgs_per_s']:10.0f} msg/s")
    print(f"  BagWriter           {res['bag_writer_msgs_per_s']:10.0f} msg/s")
    print("recorder node over DDS (4 topics, reliable, keep last 10):")
    print(f"  {'executor':8} {'target':>8} {'published':>10} {'pub msg/s':>10} "
          f"{'written':>8} {'rec msg/s':>10} {'dropped':>8}")
    for r in res["recorder"]:
        target = f"{r['target_hz']:.0f} Hz" if r["target_hz"] else "max"
        print(f"  {r['executor']:8} {target:>8} {r['published']:10d} {r['published_per_s']:10.0f} "
              f"{r['written']:8d} {r['written_per_s']:10.0f} {r['dropped']:8d}")
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
