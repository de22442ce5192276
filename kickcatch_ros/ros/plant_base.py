"""What every plant-simulator node shares: sample clock, lock-step loop, diagnostics.

A subclass sets ``self.plant`` (a core plant with ``k``, ``t``, ``measure``,
``advance``, ``note_lost_command``, ``status``), ``self.settings`` and
``self.hardware_id``, calls :meth:`setup_sampling`, and implements
:meth:`publish_sample` and :meth:`publish_sample_again`. Its command callbacks
use :meth:`command_age` and call :meth:`answered` for the sample's command, and
count every callback in ``self._events``.
"""
from __future__ import annotations

import math
import time

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

# keep last 100: 50 ms of history at 2 kHz, so a subscriber starved of CPU for a moment
# (a recorder on a loaded machine) still gets every sample
QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
POLL_S = 0.002  # lock-step wait granularity, wall s


class SampledPlantNode(Node):
    """Base of the plant-simulator nodes; see the module docstring."""

    def setup_sampling(self) -> None:
        """Clock mode, counters, /clock and /diagnostics publishers, the real-time timer."""
        self.dt_ns = self.settings.dt_ns
        self.lockstep = self.settings["clock_mode"] == "lockstep"
        self._t0_ns = 0 if self.lockstep else self.get_clock().now().nanoseconds
        self._cmd_for_k: int | None = None      # sample index the last accepted command answers
        self._next_diag = 0.0
        self._overruns = 0
        self._events = 0                         # callbacks run, to know when all are drained
        self._wall0 = time.monotonic()
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", QOS)
        self.pub_clock = self.create_publisher(Clock, "/clock", QOS) if self.lockstep else None
        if not self.lockstep:
            self.create_timer(self.dt_ns * 1e-9, self.on_timer)

    def command_age(self, stamp_ns: int) -> float:
        """Age (s) of a command stamp; -inf if it is from the future of the plant clock.

        In lock-step only the current sample's stamp is fresh (age 0); any other is stale.
        """
        if self.lockstep:
            if stamp_ns > self.stamp_ns():
                return -math.inf
            return 0.0 if stamp_ns == self.stamp_ns() else math.inf
        return (self.now_ns() - stamp_ns) * 1e-9

    def answered(self) -> None:
        """The current sample's command arrived: the lock-step loop may step."""
        self._cmd_for_k = self.plant.k

    def publish_clock_and_diagnostics(self, stamp: Time) -> None:
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=stamp))
        if self.plant.t >= self._next_diag - 1e-12:
            self._next_diag = self.plant.t + self.settings["diagnostics_period_s"]
            self.publish_diagnostics(stamp)

    # ------------------------------------------------------------------ time
    def stamp_ns(self) -> int:
        """Stamp of the current sample: plant time in lockstep, ROS time otherwise."""
        return self._t0_ns + self.plant.k * self.dt_ns

    def now_ns(self) -> int:
        return self.stamp_ns() if self.lockstep else self.get_clock().now().nanoseconds

    def publish_diagnostics(self, stamp: Time) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = stamp
        for st in self.plant.status():
            arr.status.append(DiagnosticStatus(
                level=bytes([st.level]), name=f"plant_simulator: {st.name}", message=st.message,
                hardware_id=self.hardware_id,
                values=[KeyValue(key=k, value=v) for k, v in st.values.items()]))
        timing = {"mode": self.settings["clock_mode"], "overruns": str(self._overruns),
                  "real_time_factor": f"{self.plant.t / max(time.monotonic() - self._wall0, 1e-9):.3f}"}
        arr.status.append(DiagnosticStatus(
            level=DiagnosticStatus.OK, name="plant_simulator: timing", message="ok",
            hardware_id=self.hardware_id,
            values=[KeyValue(key=k, value=v) for k, v in timing.items()]))
        self.pub_diag.publish(arr)
        for st in self.plant.status():
            if st.level == 2:
                self.get_logger().error(st.message, throttle_duration_sec=1.0)

    # ---------------------------------------------------------------- loops
    def on_timer(self) -> None:
        """Real-time mode: one sample per timer tick."""
        late_ns = self.get_clock().now().nanoseconds - (self.stamp_ns() + self.dt_ns)
        if late_ns > self.dt_ns:
            self._overruns += 1
        self.publish_sample()
        self.plant.advance()

    def run_lockstep(self, executor, max_samples: int | None = None) -> None:
        """Lock-step mode: publish, wait for the command of this sample, step.

        Runs until shutdown, or for ``max_samples`` samples (tests).
        """
        timeout = self.settings["lockstep.handshake_timeout_s"]
        first = self.settings["lockstep.wait_for_first_command"]
        stop = None if max_samples is None else self.plant.k + max_samples
        while rclpy.ok(context=self.context) and (stop is None or self.plant.k < stop):
            k = self.plant.k
            self.publish_sample()
            deadline = time.monotonic() + timeout
            while self._cmd_for_k != k and rclpy.ok(context=self.context):
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    if first and self._cmd_for_k is None:
                        # nobody has answered yet: offer sample 0 again (late joiners)
                        self.publish_sample_again()
                        deadline = time.monotonic() + timeout
                        continue
                    self.plant.note_lost_command()
                    self.get_logger().warn(f"lost command for t = {self.plant.t:.6f} s",
                                           throttle_duration_sec=1.0)
                    break
                # A constant timeout keeps rclpy's iterator over ready callbacks alive
                # between calls (it restarts when the arguments change), so a kick or a
                # reset waiting behind the coil commands is never starved.
                executor.spin_once(timeout_sec=POLL_S)
            self._drain(executor)
            self.plant.advance()

    def _drain(self, executor) -> None:
        """Run every callback already waiting (kicks, resets) before the plant steps."""
        for _ in range(100):
            before = self._events
            executor.spin_once(timeout_sec=0.0)
            if self._events == before:
                return

