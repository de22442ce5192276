"""Open-loop kick commander: holds the coils at 0 V, fires one piezo kick.

The demo's second process. It answers every measurement with a zero coil
command stamped like the measurement (which is what the plant's lock-step
handshake waits for), schedules a kick at ``kick_time_s``, records the
measured position, and after ``duration_s`` of plant time writes a summary
JSON and exits. The summary uses only sensor topics; the ground truth is
logged beside it for comparison.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.duration import Duration
from kickcatch_interfaces.msg import (CoilCurrents, CoilVoltageCommand, MagneticState,
                                      PiezoKickCommand, ProofMassPosition)
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.ros.convert import from_msg_time, to_msg_time
from kickcatch_ros.ros.qos import STREAM as QOS
from kickcatch_ros.ros.runner import run_node
from kickcatch_ros.settings import ParamSpec

MAX_STEP_S = 1.0   # s, the largest stamp step taken as the plant's next sample

SPECS = (
    ParamSpec("coils", "int", "number of solenoids to command", 1, 16, default=2),
    # 25 V: the model lands the mass in the 5.07 mm well for any U_p in 20-100 V (README),
    # so the seeded 2 % kick scatter cannot change where the demo ends
    ParamSpec("kick_voltage_v", "float", "V, piezo peak voltage U_p of eq. (14)", 0.0, 100.0,
              default=25.0),
    ParamSpec("tau1_s", "float", "s, tau_1 of eq. (14)", 1e-7, 1.0, default=1e-4),
    ParamSpec("tau2_s", "float", "s, tau_2 of eq. (14)", 1e-7, 1.0, default=2.5e-3),
    ParamSpec("kick_time_s", "float", "s plant time of the kick onset", 0.0, 100.0,
              default=0.005),
    ParamSpec("duration_s", "float", "s plant time to run", 1e-3, 1000.0, default=0.6),
    ParamSpec("settle_band_m", "float", "m, settled when within this of the final height",
              1e-7, 1e-3, default=2e-5),
    ParamSpec("summary_file", "str", "path of the summary JSON ('' = none)", default=""),
)


class OpenLoopKick(Node):
    def __init__(self, **kwargs):
        super().__init__("open_loop_kick", **kwargs)
        from kickcatch_ros.ros.params import declare
        self.p = declare(self, SPECS, {})
        self.pub_cmd = self.create_publisher(CoilVoltageCommand, TOPICS["coil_cmd"], QOS)
        self.pub_kick = self.create_publisher(PiezoKickCommand, TOPICS["kick_cmd"], QOS)
        self.create_subscription(ProofMassPosition, TOPICS["position"], self.on_position, QOS)
        self.create_subscription(CoilCurrents, TOPICS["currents"], self.on_currents, QOS)
        self.create_subscription(MagneticState, TOPICS["truth"], self.on_truth, QOS)
        self.t: list[float] = []
        self.wall: list[float] = []       # monotonic wall time of each new sample, s
        self.z: list[float] = []
        self.i_max = 0.0
        self.truth_z: dict[int, float] = {}
        self.kick_sent = False
        self.done = False
        self._dt_ns: int | None = None
        self._last_ns: int | None = None
        self.ignored = 0                  # sensor messages that were not plausible samples

    def on_position(self, msg: ProofMassPosition) -> None:
        ns = from_msg_time(msg.header.stamp)
        if self._last_ns is not None and ns == self._last_ns:
            self._answer(msg)  # the plant offered the same sample again
            return
        if not self._plausible(ns, msg.position):
            self.ignored += 1
            self.get_logger().warn(f"position sample ignored (stamp {ns} ns, value "
                                   f"{msg.position!r}): not the plant's next sample",
                                   throttle_duration_sec=1.0)
            return
        if self._last_ns is not None and self._dt_ns is None:
            self._dt_ns = ns - self._last_ns
        self._last_ns = ns
        t = ns * 1e-9
        self.t.append(t)
        self.z.append(msg.position)
        self.wall.append(time.monotonic())
        if not self.kick_sent and t + 1e-12 >= self.p["kick_time_s"] - 2e-3:
            self._kick(ns)
        self._answer(msg)
        if t >= self.p["duration_s"]:
            self.done = True

    def _plausible(self, ns: int, z: float) -> bool:
        """A finite position whose stamp goes forward by at most MAX_STEP_S (a spoofed or
        corrupt sample must neither end the run nor enter the summary)."""
        if not math.isfinite(z) or ns < 0:
            return False
        return self._last_ns is None or 0 < ns - self._last_ns <= MAX_STEP_S * 1e9

    def _answer(self, msg: ProofMassPosition) -> None:
        cmd = CoilVoltageCommand(voltage=[0.0] * self.p["coils"])
        cmd.header.stamp = msg.header.stamp
        self.pub_cmd.publish(cmd)

    def _kick(self, now_ns: int) -> None:
        start_ns = max(round(self.p["kick_time_s"] * 1e9), now_ns + 2 * (self._dt_ns or 500_000))
        kick = PiezoKickCommand(shape=PiezoKickCommand.SHAPE_DOUBLE_EXPONENTIAL,
                                peak_voltage=self.p["kick_voltage_v"], tau1=self.p["tau1_s"],
                                tau2=self.p["tau2_s"], start_time=to_msg_time(start_ns))
        kick.header.stamp = to_msg_time(now_ns)
        self.pub_kick.publish(kick)
        self.kick_sent = True
        self.get_logger().info(f"kick {self.p['kick_voltage_v']:.1f} V at t = {start_ns * 1e-9:.4f} s")

    def on_currents(self, msg: CoilCurrents) -> None:
        i = np.asarray(msg.current, dtype=float)
        if i.shape != (self.p["coils"],) or not np.all(np.isfinite(i)):
            self.ignored += 1
            return
        self.i_max = max(self.i_max, float(np.max(np.abs(i))))

    def on_truth(self, msg: MagneticState) -> None:
        self.truth_z[from_msg_time(msg.header.stamp)] = msg.position

    def summary(self) -> dict:
        """Apex, final height and settle time from the measured position."""
        t, z = np.asarray(self.t), np.asarray(self.z)
        after = t >= self.p["kick_time_s"]
        tail = t >= t[-1] - 0.02
        z_final = float(np.mean(z[tail]))
        outside = np.nonzero(after & (np.abs(z - z_final) > self.p["settle_band_m"]))[0]
        settle = float(t[outside[-1]] - self.p["kick_time_s"]) if outside.size else 0.0
        truth_final = self.truth_z[max(self.truth_z)] if self.truth_z else math.nan
        return {"kick_voltage_v": self.p["kick_voltage_v"], "samples": int(t.size),
                "t_end_s": float(t[-1]), "apex_m": float(np.max(z[after])) if after.any() else 0.0,
                "final_position_m": z_final, "final_truth_m": truth_final,
                "settle_time_s": settle, "max_abs_current_a": self.i_max,
                "loop_wall_s": self.wall[-1] - self.wall[0],
                "loop_real_time_factor": (t[-1] - t[0]) / max(self.wall[-1] - self.wall[0], 1e-9),
                "ignored_messages": self.ignored}


def _run(node: OpenLoopKick) -> int:
    ex = EventsExecutor()  # keeps up with three kHz topics; the default executor lags
    ex.add_node(node)
    while rclpy.ok() and not node.done:
        ex.spin_once(timeout_sec=0.1)
    if not node.done:
        return 1
    # the last command must reach its subscribers (the plant, a recorder) before the
    # process, and with it the DDS writer that would resend it, is gone
    for pub in (node.pub_cmd, node.pub_kick):
        pub.wait_for_all_acked(Duration(seconds=2.0))
    summary = node.summary()
    print(json.dumps(summary), flush=True)
    if node.p["summary_file"]:
        Path(node.p["summary_file"]).write_text(json.dumps(summary, indent=2))
    return 0


def main(args=None) -> int:
    return run_node(OpenLoopKick, "open_loop_kick", args, _run, graceful=False)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
