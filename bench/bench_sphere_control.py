#!/usr/bin/env python3
"""Cost of the sphere action controller: decisions, learning, closed-loop kicks per second.

1. Decision latency per kick: ``SphereActionController.decide`` (basic and
   extended) and ``learn`` (eqs. 61-63), median and p99 over ``--n`` calls
   on recorded states of an extended setpoint run.
2. Per-sample cost of :class:`KickLoop.step` (settle fit over the window).
3. Closed-loop kicks per second, side by side in one run: the same lock-step
   setpoint run (extended, 12 deg mismatch, discrete plant, ``--duration`` s of
   plant time) in-process and through the ROS graph (plant_simulator and
   sphere_controller processes over Fast DDS). Both give the same kicks;
   the ratio is the middleware's price.

    python bench/bench_sphere_control.py [--n 2000] [--duration 2] [--json]

With ``--json`` the last line is one JSON object with every figure.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from kickcatch_ros.sphere import control_experiments as ce  # noqa: E402
from kickcatch_ros.sphere.action_control import ActionControlSettings  # noqa: E402
from kickcatch_ros.sphere.action_control import SphereActionController  # noqa: E402
from kickcatch_ros.sphere.kick_loop import Reference  # noqa: E402
from kickcatch_ros.sphere.params import load_sphere  # noqa: E402


def stats_us(samples: list[float]) -> dict:
    a = np.asarray(samples) * 1e6
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99))}


def time_decisions(n: int) -> dict:
    rng = np.random.default_rng(3)
    ns = rng.uniform(-0.3, 0.3, (n, 2))
    refs = rng.uniform(-0.3, 0.3, (n, 2))
    out = {}
    for mode in ("basic", "extended"):
        ctl = SphereActionController(ActionControlSettings.from_flat({"sphere.controller.mode": mode}))
        dec, learn = [], []
        for n0, r in zip(ns, refs):
            t = time.perf_counter()
            d = ctl.decide(n0, r)
            dec.append(time.perf_counter() - t)
            n1 = n0 + 0.008 * np.array([np.cos(d.sigma + 0.2), np.sin(d.sigma + 0.2)])
            t = time.perf_counter()
            ctl.learn(d, n0, n1)
            learn.append(time.perf_counter() - t)
        out[mode] = {"decide": stats_us(dec), "learn": stats_us(learn)}
    return out


def closed_loop(table: str, duration: float) -> dict:
    from kickcatch_ros.ros.sphere_graph_run import run_graph
    spec = ce.RunSpec("extended", "extended", 0.05, 12.0, duration, table=table,
                      reference=Reference.eq64(0.03, 0.5, duration))
    a = ce.run(spec)
    loop_us = a["wall_s"] / a["samples"] * 1e6
    b = run_graph(spec)
    same = [(x["action"], x["u_k"], x["t_decision"]) for x in a["kicks"]] == \
           [(x["action"], x["u_k"], x["t_decision"]) for x in b["kicks"]]
    kicks = len(a["kicks"])
    return {"plant_s": duration, "kicks": kicks, "same_kicks": same,
            "in_process": {"wall_s": a["wall_s"], "kicks_per_s": kicks / a["wall_s"],
                           "samples_per_s": a["samples"] / a["wall_s"], "us_per_sample": loop_us},
            "graph": {"wall_s": b["wall_s"], "loop_wall_s": b["loop_wall_s"],
                      "kicks_per_s": kicks / b["loop_wall_s"],
                      "samples_per_s": b["samples"] / b["loop_wall_s"],
                      "startup_s": b["wall_s"] - b["loop_wall_s"]},
            "ratio_graph_to_in_process": b["loop_wall_s"] / a["wall_s"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--duration", type=float, default=2.0, help="s of plant time per loop run")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    table = str(ce.control_table(load_sphere()))
    res = {"decisions": time_decisions(args.n), "closed_loop": closed_loop(table, args.duration)}
    for mode, d in res["decisions"].items():
        print(f"{mode:>8}: decide {d['decide']['median_us']:.1f} us (p99 {d['decide']['p99_us']:.1f}),"
              f" learn {d['learn']['median_us']:.1f} us (p99 {d['learn']['p99_us']:.1f})")
    c = res["closed_loop"]
    print(f"closed loop, {c['plant_s']:g} s plant time, {c['kicks']} kicks, same kicks: {c['same_kicks']}")
    print(f"  in-process: {c['in_process']['kicks_per_s']:.1f} kicks/s, "
          f"{c['in_process']['samples_per_s']:.0f} samples/s ({c['in_process']['us_per_sample']:.0f} us each)")
    print(f"  ROS graph:  {c['graph']['kicks_per_s']:.1f} kicks/s, {c['graph']['samples_per_s']:.0f} "
          f"samples/s (first to last sample; start-up {c['graph']['startup_s']:.1f} s more); "
          f"graph / in-process wall {c['ratio_graph_to_in_process']:.1f}x")
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
