"""Tour client: sends MoveTo goals one after another and reports each transition.

Default tour (Setup 1): rest -> 2.5 mm with a kick -> 5 mm -> 2.5 mm -> rest.
Prints a table (transition, kick voltage, T_f, int i^T i dt, max |i|, final
position error, settle time, coils off at rest), writes PNG plots of position
and squared currents from the measured topics, and a summary JSON.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from kickcatch_interfaces.action import MoveTo
from kickcatch_interfaces.msg import CoilCurrents, ProofMassPosition, ReferenceTrajectory
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from kickcatch_ros.magnetic.report import tour_table
from kickcatch_ros.ros.convert import from_msg_time, trajectory_from_msg
from kickcatch_ros.ros.qos import REFERENCE as LATCHED_QOS
from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.ros.runner import run_node
from kickcatch_ros.settings import ParamSpec

DEEP = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
SPECS = (
    ParamSpec("goals", "str[]", "goal of each move: an equilibrium index or 'rest'",
              default=["0", "1", "0", "rest"]),
    ParamSpec("kick_voltage_v", "float", "V for moves from rest; -1 = as planned", -1.0, 100.0,
              default=-1.0),
    ParamSpec("tolerance_m", "float", "m, a transition succeeds within this final error", 1e-7,
              1e-3, default=2e-5),
    ParamSpec("dwell_s", "float", "s plant time to watch the coils off at rest after each move",
              0.0, 10.0, default=0.02),
    ParamSpec("switch_off_delay_s", "float", "s plant time from the switch-off to the start of "
              "that watch (real time: the command delay, a few samples)", 0.0, 1.0,
              default=0.0025),
    ParamSpec("out_dir", "str", "directory for plots and summary ('' = none)", default=""),
    ParamSpec("timeout_s", "float", "s wall for one move", 1.0, 3600.0, default=300.0),
)


class Tour(Node):
    def __init__(self, **kwargs):
        super().__init__("tour", **kwargs)
        from kickcatch_ros.ros.params import declare
        self.p = declare(self, SPECS, {})
        self.client = ActionClient(self, MoveTo, TOPICS["move_to"])
        self.t, self.z, self.ti, self.i = [], [], [], []
        self.n_coils, self.ignored = None, 0
        self.create_subscription(ProofMassPosition, TOPICS["position"], self.on_pos, DEEP)
        self.create_subscription(CoilCurrents, TOPICS["currents"], self.on_cur, DEEP)
        self.plans = []        # (t_track s plant time, Trajectory) of each executed move
        self.create_subscription(ReferenceTrajectory, TOPICS["executed_plan"], self.on_plan,
                                 LATCHED_QOS)

    def on_pos(self, msg):
        if not math.isfinite(msg.position):
            self.ignored += 1          # a corrupt or spoofed sample stays out of the record
            return
        self.t.append(from_msg_time(msg.header.stamp) * 1e-9)
        self.z.append(msg.position)

    def on_plan(self, msg):
        try:
            self.plans.append((from_msg_time(msg.header.stamp) * 1e-9, trajectory_from_msg(msg)))
        except ValueError as exc:
            self.get_logger().warn(f"executed plan ignored: {exc}")

    def on_cur(self, msg):
        i = list(msg.current)
        if self.n_coils is None and 1 <= len(i) <= 16:
            self.n_coils = len(i)          # the plant's coil count, from its first message
        if len(i) != self.n_coils or not all(math.isfinite(x) for x in i):
            self.ignored += 1
            return
        self.ti.append(from_msg_time(msg.header.stamp) * 1e-9)
        self.i.append(i)

    def move(self, ex, goal_index: int, kick: float):
        """Run one MoveTo goal to the end; returns its result (or None on rejection)."""
        fut = self.client.send_goal_async(MoveTo.Goal(goal_index=goal_index, kick_voltage=kick))
        ex.spin_until_future_complete(fut, timeout_sec=self.p["timeout_s"])
        handle = fut.result()
        if handle is None or not handle.accepted:
            return None
        res = handle.get_result_async()
        ex.spin_until_future_complete(res, timeout_sec=self.p["timeout_s"])
        return None if res.result() is None else res.result().result

    def dwell(self, ex, t_off: float, seconds: float) -> float:
        """Max |i| (A) measured from ``switch_off_delay_s`` after the switch-off at ``t_off``
        (s, plant time) for ``seconds``; waits until those samples have arrived."""
        t0 = t_off + self.p["switch_off_delay_s"]
        end = time.monotonic() + 60.0
        # both records: the plot needs the positions too, and they may lag the currents
        while rclpy.ok() and (not self.ti or self.ti[-1] < t0 + seconds
                              or not self.t or self.t[-1] < t0 + seconds) \
                and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.1)
        ti, i = np.asarray(self.ti), np.asarray(self.i).reshape(len(self.ti), -1)
        tail = i[(ti > t0 + 1e-4) & (ti <= t0 + seconds)]
        return float(np.max(np.abs(tail))) if tail.size else math.nan


def run(node: Tour, ex) -> tuple[list[dict], bool]:
    if not node.client.wait_for_server(timeout_sec=60.0):
        raise RuntimeError(f"no MoveTo action server at {TOPICS['move_to']}")
    # let the controller's observer see the plant first (it starts moves from a resting position)
    end = time.monotonic() + 60.0
    while len(node.t) < 50 and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.1)
    if len(node.t) < 50:
        raise RuntimeError("no sensor data from the plant")
    rows, ok, here = [], True, "rest"
    for goal in node.p["goals"]:
        idx = MoveTo.Goal.REST if goal == "rest" else int(goal)
        kick = node.p["kick_voltage_v"] if here == "rest" and node.p["kick_voltage_v"] >= 0 \
            else math.nan
        wall0 = time.monotonic()
        res = node.move(ex, idx, kick)
        wall = time.monotonic() - wall0
        coil_max = node.dwell(ex, res.end_time, node.p["dwell_s"]) if res else math.nan
        row = {"transition": f"{here} -> {goal}", "success": bool(res and res.success),
               "message": res.message if res else "rejected or timed out"}
        if res is not None:
            row.update(kick_voltage_v=res.kick_voltage, t_final_s=res.t_final,
                       current_integral_a2s=res.current_integral, max_current_a=res.max_current,
                       final_error_m=res.final_error, settle_time_s=res.settle_time,
                       rest_current_max_a=coil_max, wall_s=wall,
                       t_begin_s=res.end_time - res.settle_time)
            row["success"] = (row["success"] and abs(res.final_error) <= node.p["tolerance_m"]
                              and coil_max < 1e-4)
        rows.append(row)
        ok &= row["success"]
        node.get_logger().info(f"{row['transition']}: {row['message']}")
        if not row["success"]:
            break
        here = goal
    return rows, ok


def plot(node: Tour, rows: list[dict], out: Path) -> list[Path]:
    """Position and squared currents of each transition, against time since its goal (Fig. 7 style)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t, z = np.asarray(node.t), np.asarray(node.z)
    ti, i = np.asarray(node.ti), np.asarray(node.i).reshape(len(node.ti), -1)
    done = [r for r in rows if "t_begin_s" in r]
    fig, axes = plt.subplots(2, max(len(done), 1), figsize=(3.2 * max(len(done), 1), 5),
                             squeeze=False, sharey="row")
    for col, r in enumerate(done):
        t0, t1 = r["t_begin_s"], r["t_begin_s"] + r["settle_time_s"] + 0.03
        m, mi = (t >= t0) & (t <= t1), (ti >= t0) & (ti <= t1)
        axes[0, col].plot((t[m] - t0) * 1e3, z[m] * 1e3, "C0", lw=0.8, label="measured")
        plan = next((p for p in node.plans if t0 - 1e-9 <= p[0] <= t1), None)
        if plan is not None:           # the plan the controller executed, from its topic
            tp = (plan[0] + plan[1].t - t0) * 1e3
            axes[0, col].plot(tp, plan[1].z * 1e3, "C1--", lw=0.8, label="plan")
            axes[1, col].plot(tp, (np.asarray(plan[1].i_pred) ** 2).sum(axis=1) * 1e6, "C1--",
                              lw=0.8, label="plan")
        axes[0, col].set_title(f"{r['transition']}" + (f", kick {r['kick_voltage_v']:.1f} V"
                                                       if r.get("kick_voltage_v") else ""), fontsize=9)
        axes[1, col].plot((ti[mi] - t0) * 1e3, (i[mi] ** 2).sum(axis=1) * 1e6, "C0", lw=0.8,
                          label="measured")
        axes[1, col].set_xlabel("t since the goal / ms")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("z / mm")
    axes[1, 0].set_ylabel("Σ i² / mA²")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "tour.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


def _run(node: Tour) -> int:
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        rows, ok = run(node, ex)
    except RuntimeError as exc:
        print(f"tour: {exc}", file=sys.stderr)
        return 1
    print(tour_table(rows), flush=True)
    if node.p["out_dir"]:
        out = Path(node.p["out_dir"])
        out.mkdir(parents=True, exist_ok=True)
        files = plot(node, rows, out)
        (out / "tour.json").write_text(json.dumps({"transitions": rows, "success": ok,
                                                   "plots": [str(f) for f in files]}, indent=2))
    print(json.dumps({"transitions": rows, "success": ok}), flush=True)
    return 0 if ok else 1


def main(args=None) -> int:
    return run_node(Tour, "tour", args, _run, graceful=False)
