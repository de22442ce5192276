"""Real time at the contract's defaults: how much of the 2 kHz loop holds, measured from outside.

Starts plant_simulator (clock_mode realtime, every other parameter at its default) and
magnetic_controller as separate processes, optionally the recorder (all topics) beside
them, and reads, from a probe process:

- the plant's own timing diagnostic over the window: samples published, ticks that held
  a newly accepted command ("applied"), overruns (skipped publications), the command age
  on arrival (p50/p99, plant time base) and its command counters (accepted, stale);
- the rate at which a subscriber sees ``magnetic/position`` (arrivals per wall second).

    .venv/bin/python bench/bench_realtime.py [--seconds 10] [--json] [--cases plain recorder]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

from pathlib import Path

from kickcatch_ros.launch import Graph, node_args, realtime_cores, start_graph
from kickcatch_ros.rosenv import isolated_env

WARMUP_S = 3.0
CASES = {"plain": {}, "unpinned": {"pinned": False}, "recorder": {"record": True},
         "plant-only": {"controller": False}}


def _values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def run_case(seconds: float, record: bool = False, controller: bool = True,
             pinned: bool = True, plant_extra=()) -> dict:
    """One real-time run; figures over a window of ``seconds`` after warm-up.

    ``pinned``: the launcher's default cores (plant 0, controller 1), else unpinned;
    ``plant_extra``: more ``name:=value`` overrides of the plant."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from kickcatch_interfaces.msg import ProofMassPosition
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    env = isolated_env()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "AMENT_PREFIX_PATH",
                                           "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("realtime_probe", context=ctx)
    arrivals: list[float] = []
    diags: list[tuple[float, dict, dict]] = []
    ctrl: list[dict] = []

    def on_diag(arr):
        st = {s.name: s for s in arr.status}
        if "magnetic_controller: loop" in st:
            ctrl.append(_values(st["magnetic_controller: loop"]))
        if "plant_simulator: timing" in st:
            diags.append((time.monotonic(), _values(st["plant_simulator: timing"]),
                          _values(st["plant_simulator: commands"])))

    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    node.create_subscription(ProofMassPosition, "magnetic/position",
                             lambda m: arrivals.append(time.monotonic()), best_effort)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    ex = EventsExecutor(context=ctx)
    ex.add_node(node)
    with Graph(env, echo=False) as g, tempfile.TemporaryDirectory() as bagdir:
        if record:
            g.start("recorder", "recorder", ["--ros-args", "-p", f"output:={bagdir}/bag"])
        pin = realtime_cores if pinned else (lambda _name: ())
        g.start("plant", "plant_simulator", node_args(
            "magnetic", "plant_simulator.yaml", env,
            overrides=[*pin("plant_simulator"), "clock_mode:=realtime", *plant_extra]))
        if controller:
            g.start("controller", "magnetic_controller", node_args(
                "magnetic", "magnetic_controller.yaml", env,
                overrides=list(pin("magnetic_controller"))))
        end = time.monotonic() + 60.0
        while not (diags and int(diags[-1][2].get("accepted", "0")) > 1000) and \
                time.monotonic() < end and (controller or len(diags) < 5):
            ex.spin_once(timeout_sec=0.05)
        t_end = time.monotonic() + WARMUP_S + seconds
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        g.stop()
        in_bag = bag_positions(Path(bagdir) / "bag") if record else None
    ex.shutdown()
    ctx.shutdown()
    out = summarise(diags, arrivals, seconds)
    if in_bag is not None and diags:
        # the whole run: every position the plant published (its counter at the last report,
        # a few samples short of the end) against the recorded ones
        out["bag_fraction"] = in_bag / max(int(diags[-1][1].get("published", "0")), 1)
    if ctrl:
        out |= {k: float(ctrl[-1][k]) for k in ("sample_age_p50_ms", "sample_age_p99_ms")
                if k in ctrl[-1]}
        out["controller_dropped"] = int(ctrl[-1].get("dropped", "0"))
    return out


def bag_positions(bag_dir: Path) -> int:
    """magnetic/position messages in the recorded bag."""
    from kickcatch_ros.bag import Bag
    return sum(1 for _ in Bag(bag_dir).messages(["/magnetic/position"]))


def tour_runs(runs: int, library: Path, lockstep: bool = False, extra=()) -> dict:
    """``runs`` times: `kickcatch launch magnetic` (real time unless ``lockstep``) with the
    trajectories of ``library`` and the tour rest -> 0 -> 1 -> 0 -> rest from MoveTo."""
    results = []
    for _ in range(runs):
        env = isolated_env()
        with tempfile.TemporaryDirectory() as out, Graph(env, echo=False) as g:
            start_graph(g, "magnetic", lockstep, overrides=[f"library_file:={library}", *extra])
            tour = g.start("tour", "tour", node_args("magnetic", "tour.yaml", env, overrides=[
                f"use_sim_time:={'true' if lockstep else 'false'}", f"out_dir:={out}"]))
            rc = g.wait(tour, timeout=600)
            doc_path = Path(out) / "tour.json"
            doc = json.loads(doc_path.read_text()) if doc_path.is_file() else {}
        rows = doc.get("transitions", [])
        results.append({"rc": rc, "success": bool(doc.get("success")),
                        "errors_um": [round(r["final_error_m"] * 1e6, 2) for r in rows],
                        "rest_current_ua": [round(r["rest_current_max_a"] * 1e6, 1) for r in rows],
                        "ok": [bool(r["success"]) for r in rows],
                        "messages": [r.get("message", "") for r in rows]})
    return {"runs": results, "succeeded": sum(r["success"] for r in results)}


def summarise(diags, arrivals, seconds: float) -> dict:
    """Differences of the plant's counters over the last ``seconds`` of the run."""
    if len(diags) < 2:
        return {"error": "no timing diagnostics"}
    t_last = diags[-1][0]
    first = next(d for d in diags if d[0] >= t_last - seconds)
    last = diags[-1]
    span = last[0] - first[0]

    def delta(i, key):
        return int(last[i].get(key, "0")) - int(first[i].get(key, "0"))

    published, applied = delta(1, "published"), delta(1, "applied")
    delays = [delta(1, f"applied_delay_{k}") for k in range(7)]
    stepped = max(sum(delays), 1)
    seen = sum(first[0] <= a <= last[0] for a in arrivals)
    return {
        "window_s": span,
        "published_per_s": published / span,
        "applied_fraction": applied / max(published, 1),
        "on_time_fraction": delta(1, "on_time") / max(published, 1),
        "superseded": delta(1, "superseded"),
        "applied_delay_fraction": [round(v / stepped, 4) for v in delays],
        "overruns": delta(1, "overruns"),
        "late_ticks": delta(1, "late_ticks"),
        "rejected_stale": delta(2, "rejected_stale"),
        "accepted": delta(2, "accepted"),
        "command_age_p50_ms": float(last[1].get("command_age_p50_ms", "nan")),
        "command_age_p99_ms": float(last[1].get("command_age_p99_ms", "nan")),
        "tick_lateness_p50_ms": float(last[1].get("tick_lateness_p50_ms", "nan")),
        "tick_lateness_p99_ms": float(last[1].get("tick_lateness_p99_ms", "nan")),
        "subscriber_hz": seen / span,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--cases", nargs="*", default=["plain", "unpinned", "recorder"],
                    choices=list(CASES) + ["none"])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--tours", type=int, default=0, help="also run the real-time tour N times")
    ap.add_argument("--library", default="out/bench/library_setup1.npz")
    ap.add_argument("--delay", type=int, default=0,
                    help="command_delay_samples for plant and controller (0: the defaults)")
    args = ap.parse_args()
    res = {}
    if args.tours:
        lib = Path(args.library).resolve()
        if not lib.is_file():
            from kickcatch_ros.magnetic.library import build_library
            lib.parent.mkdir(parents=True, exist_ok=True)
            build_library("setup1", lib, n_sigma=4, progress=True)
        extra = [f"command_delay_samples:={args.delay}"] if args.delay else []
        res["tour"] = tour_runs(args.tours, lib, extra=extra)
        print(f"real-time tour: {res['tour']['succeeded']} of {args.tours} runs succeeded")
        for r in res["tour"]["runs"]:
            print(f"  final errors um {r['errors_um']}  rest |i| uA {r['rest_current_ua']}  "
                  f"ok {r['ok']}  {r['messages']}")
    for case in args.cases:
        if case == "none":
            continue
        res[case] = run_case(args.seconds, **CASES[case])
    loops = {k: v for k, v in res.items() if k != "tour"}
    print("real time, 2 kHz, defaults      pub/s  sub Hz  applied  overruns  stale  "
          "cmd age p50/p99 ms  sample age p50/p99 ms")
    for case, r in loops.items():
        if "error" in r:
            print(f"  {case:<28} {r['error']}")
            continue
        print(f"  {case:<28}{r['published_per_s']:6.0f} {r['subscriber_hz']:7.0f} "
              f"{100 * r['applied_fraction']:7.1f}% {r['overruns']:9d} {r['rejected_stale']:6d} "
              f"{r['command_age_p50_ms']:9.3f} {r['command_age_p99_ms']:6.3f} "
              f"{r.get('sample_age_p50_ms', float('nan')):12.3f} {r.get('sample_age_p99_ms', float('nan')):6.3f}"
              + (f"  in bag {100 * r['bag_fraction']:.1f}%" if "bag_fraction" in r else ""))
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
