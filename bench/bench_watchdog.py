"""The plant's command watchdog in real time, from outside, over many trials.

Starts plant_simulator (clock_mode realtime, every other parameter at its default) and lets
this process play the controller: it answers every position with 1 V on both coils (stamped
like the sample), then falls silent. Per trial it measures, in plant (ROS) time, from the
stamp of the last sample it answered to the first ground-truth sample with the coils at 0 V,
and compares it with the contract's bound: the answer is applied D samples after its sample
and held for cmd_timeout_s; the watchdog zeroes the coils from the first sample boundary
after that, and the ground truth stamped t reports the voltage applied over the sample
before t: (D + 2) T + cmd_timeout_s in all (12.5 ms at the defaults).

    .venv/bin/python bench/bench_watchdog.py [--trials 100] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import threading
import time

import numpy as np

from kickcatch_ros.launch import Graph, node_args, realtime_cores
from kickcatch_ros.rosenv import isolated_env
from kickcatch_ros.settings import PARAMS_DIR, load_params

ON_S, OFF_S = 0.15, 0.05     # s wall answering, then silent (> cmd_timeout_s + the delay)


class Controller:
    """Answers positions with 1 V while ``answering``; records truth (stamp ns, volts)."""

    def __init__(self, ctx):
        import rclpy
        from kickcatch_interfaces.msg import CoilVoltageCommand, MagneticState, ProofMassPosition
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from kickcatch_ros.contract import MAGNETIC
        from kickcatch_ros.ros.qos import LOOP, STREAM
        self.node = n = rclpy.create_node("watchdog_bench", context=ctx)
        self.Cmd = CoilVoltageCommand
        self.pub = n.create_publisher(CoilVoltageCommand, MAGNETIC["coil_cmd"], STREAM)
        self.answering = False
        self.last_answered = 0
        self.truth: list[tuple[int, float]] = []
        self.lock = threading.Lock()
        n.create_subscription(ProofMassPosition, MAGNETIC["position"], self.on_pos, LOOP)
        n.create_subscription(MagneticState, MAGNETIC["truth"], self.on_truth,
                              QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))

    def on_pos(self, msg) -> None:
        if self.answering:
            cmd = self.Cmd(voltage=[1.0, 1.0])
            cmd.header.stamp = msg.header.stamp
            self.pub.publish(cmd)
            self.last_answered = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec

    def on_truth(self, msg) -> None:
        with self.lock:
            self.truth.append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                               float(max(abs(v) for v in msg.coil_voltage))))


def trial_latency(ctl: Controller, last_ns: int) -> float | None:
    """s from the last answered sample to the first truth sample at 0 V after it."""
    with ctl.lock:
        later = [(t, v) for t, v in ctl.truth if t > last_ns]
    powered = [t for t, v in later if v > 0.5]
    zero = [t for t, v in later if v == 0.0 and (not powered or t > powered[-1])]
    return (zero[0] - last_ns) * 1e-9 if zero and powered else None


def run(trials: int) -> dict:
    import rclpy
    from rclpy.experimental import EventsExecutor

    env = isolated_env()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "AMENT_PREFIX_PATH",
                                           "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    flat = load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")
    bound = (flat["command_delay_samples"] + 2) / flat["sample_rate_hz"] + flat["cmd_timeout_s"]
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    ctl = Controller(ctx)
    ex = EventsExecutor(context=ctx)
    ex.add_node(ctl.node)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.01)
                                               for _ in iter(stop.is_set, True)], daemon=True)
    lat: list[float] = []
    missing = 0
    with Graph(env, echo=False) as g:
        g.start("plant", "plant_simulator", node_args("magnetic", "plant_simulator.yaml", env,
                overrides=[*realtime_cores("plant_simulator"), "clock_mode:=realtime"]))
        spinner.start()
        end = time.monotonic() + 60.0
        while not ctl.truth and time.monotonic() < end:
            time.sleep(0.05)
        for _ in range(trials):
            ctl.answering = True
            time.sleep(ON_S)
            ctl.answering = False
            last = ctl.last_answered
            time.sleep(OFF_S)
            got = trial_latency(ctl, last)
            if got is None:
                missing += 1
            else:
                lat.append(got)
            with ctl.lock:
                ctl.truth = ctl.truth[-200:]
        stop.set()
        spinner.join(2.0)
    ex.shutdown()
    ctx.shutdown()
    a = np.asarray(lat)
    return {"trials": trials, "measured": int(a.size), "no_zero_seen": missing,
            "bound_ms": bound * 1e3, "within_bound": int(np.sum(a <= bound + 1e-9)),
            "p50_ms": float(np.percentile(a, 50) * 1e3) if a.size else None,
            "p99_ms": float(np.percentile(a, 99) * 1e3) if a.size else None,
            "max_ms": float(a.max() * 1e3) if a.size else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    r = run(args.trials)
    print(f"watchdog, real time, defaults: {r['measured']} of {r['trials']} trials measured; "
          f"last answered sample -> coils at 0 V: p50 {r['p50_ms']:.2f} ms, p99 "
          f"{r['p99_ms']:.2f} ms, max {r['max_ms']:.2f} ms; within the bound "
          f"{r['bound_ms']:.1f} ms: {r['within_bound']}")
    if args.json:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
