"""Planner through its ROS service: round trip against IPOPT's own time, side by side.

Starts `trajectory_planner` as its own process and calls `magnetic/plan` for
2.51 -> 5.07 mm (s = 4 and s = 20) and rest -> 2.51 mm with the kick voltage
optimised, three times each; the first call of a problem shape includes the CasADi build.

    .venv/bin/python bench/bench_planner_service.py [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

from kickcatch_ros.launch import Graph, node_args
from kickcatch_ros.rosenv import isolated_env

CASES = [("eq0 -> eq1, s = 4", 0, 1, 4, False), ("eq0 -> eq1, s = 20", 0, 1, 20, False),
         ("rest -> eq0, kick optimised, s = 4", -1, 0, 4, True)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    env = isolated_env()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "AMENT_PREFIX_PATH",
                                           "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    import rclpy
    from kickcatch_interfaces.srv import PlanTrajectory
    from rclpy.executors import SingleThreadedExecutor

    rows = []
    with Graph(env, echo=False) as g:
        g.start("planner", "trajectory_planner",
                node_args("magnetic", "trajectory_planner.yaml", env))
        rclpy.init()
        node = rclpy.create_node("planner_bench")
        cli = node.create_client(PlanTrajectory, "magnetic/plan")
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        if not cli.wait_for_service(timeout_sec=120.0):
            raise SystemExit("no planner service")
        for label, start, goal, s, kick in CASES:
            for k in range(args.repeats):
                req = PlanTrajectory.Request(start_index=start, start_height=math.nan,
                                             goal_index=goal, goal_height=math.nan, n_sigma=s,
                                             optimise_kick=kick)
                t0 = time.perf_counter()
                fut = cli.call_async(req)
                ex.spin_until_future_complete(fut, timeout_sec=600.0)
                rt = time.perf_counter() - t0
                res = fut.result()
                rows.append({"case": label, "call": k + 1, "success": bool(res.success),
                             "round_trip_s": rt, "ipopt_s": res.solve_time,
                             "overhead_s": rt - res.solve_time})
        node.destroy_node()
        rclpy.shutdown()
    print(f"{'case':<36}{'call':>5}{'round trip s':>14}{'IPOPT s':>10}{'other s':>10}  ok")
    for r in rows:
        print(f"{r['case']:<36}{r['call']:>5}{r['round_trip_s']:14.3f}{r['ipopt_s']:10.3f}"
              f"{r['overhead_s']:10.3f}  {'yes' if r['success'] else 'NO'}")
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
