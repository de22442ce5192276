"""What every plant-simulator node shares: sample clock, lock-step loop, diagnostics.

A subclass sets ``self.plant`` (a core plant with ``k``, ``t``, ``measure``,
``advance``, ``note_lost_command``, ``status``), ``self.settings`` and
``self.hardware_id``, calls :meth:`setup_sampling`, and implements
:meth:`publish_sample` and :meth:`publish_sample_again`. Its command callbacks
pass streamed commands to :meth:`on_command` and implement ``check_command``
(payload, age s -> (checked command, None) or (None, reason)) and
``apply_checked``; other callbacks count themselves in ``self._events``.

Time base: in lock-step, sample k is stamped k T in sim time (the plant publishes
/clock). In real time, sample k belongs to the steady-clock instant mono0 + k T and
is stamped with the ROS (system) time of that instant, so ``now - stamp`` is a
sample's true age; a late timer tick never slows plant time (see :meth:`on_timer`).
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from kickcatch_ros import contract
from kickcatch_ros.ros.qos import STREAM as QOS
from kickcatch_ros.ros.runner import running
from kickcatch_ros.settings import SettingsError

POLL_S = 0.002  # lock-step wait granularity, wall s
AGE_WINDOW = 2000     # accepted commands whose arrival age the timing diagnostic summarises
MAX_CATCH_UP_S = 1.0  # s: a longer stall of the plant process resynchronises the time base
FIRST_OFFER_S = 1.0   # s wall, at most, between offers of sample 0 before the first command
STEADY_CLOCK = RclClock(clock_type=ClockType.STEADY_TIME)
SYSTEM_CLOCK = RclClock(clock_type=ClockType.SYSTEM_TIME)


@dataclass
class TimingStats:
    """Real-time counters of the sample clock (reported in the timing diagnostic)."""

    published: int = 0          # samples published (ticks that found a sample due)
    overruns: int = 0           # samples skipped: stepped but never published (late ticks)
    late_ticks: int = 0         # ticks that found more than one sample due
    applied: int = 0            # commands applied (each at the tick of one sample)
    on_time: int = 0            # of those, applied in their own slot (answer to k - delay at k)
    superseded: int = 0         # queued commands a newer one replaced before their slot
    resyncs: int = 0            # stalls longer than MAX_CATCH_UP_S
    ages: deque = field(default_factory=lambda: deque(maxlen=AGE_WINDOW))  # s, on arrival
    lateness: deque = field(default_factory=lambda: deque(maxlen=AGE_WINDOW))  # s, tick - due
    # per stepped sample k: k minus the sample the applied command answers
    # (= command_delay_samples when on time), counts for 0, 1, ..., 5, 6 or more
    delays: list = field(default_factory=lambda: [0] * 7)

    def note_age(self, age_s: float) -> None:
        self.ages.append(age_s)

    def note_tick(self, behind: int) -> None:
        self.published += 1
        self.overruns += behind
        self.late_ticks += int(behind > 0)

    def values(self) -> dict[str, str]:
        out = {k: str(getattr(self, k)) for k in ("published", "overruns", "late_ticks", "applied",
                                                  "on_time", "superseded", "resyncs")}
        out |= {f"applied_delay_{k}": str(v) for k, v in enumerate(self.delays)}
        for name, window in (("command_age", self.ages), ("tick_lateness", self.lateness)):
            if window:
                p50, p99 = np.percentile(np.fromiter(window, float), (50, 99))
                out |= {f"{name}_p50_ms": f"{p50 * 1e3:.3f}", f"{name}_p99_ms": f"{p99 * 1e3:.3f}"}
        return out

    def verdict(self) -> tuple[bytes, str]:
        if self.resyncs:
            return DiagnosticStatus.ERROR, f"{self.resyncs} stalls: time base resynchronised"
        if self.overruns:
            return DiagnosticStatus.WARN, f"{self.overruns} samples skipped by late ticks"
        return DiagnosticStatus.OK, "ok"


def _sim_time_is_read_only(params) -> SetParametersResult:
    if any(p.name == "use_sim_time" for p in params):
        return SetParametersResult(successful=False, reason="the plant owns the clock: "
                                   "use_sim_time is read-only here (clock_mode sets the mode)")
    return SetParametersResult(successful=True)


class SampledPlantNode(Node):
    """Base of the plant-simulator nodes; see the module docstring."""

    def setup_sampling(self) -> None:
        """Clock mode, counters, /clock and /diagnostics publishers, the real-time timer."""
        if self.get_parameter("use_sim_time").value:
            raise SettingsError("parameter 'use_sim_time' is true: the plant owns the clock "
                                "(clock_mode lockstep publishes /clock); leave it false")
        self.add_on_set_parameters_callback(_sim_time_is_read_only)
        self.dt_ns = self.settings.dt_ns
        self.lockstep = self.settings["clock_mode"] == "lockstep"
        self._cmd_for_k: int | None = None      # sample index the last accepted command answers
        self._last_cmd_ns: int | None = None    # stamp of the newest accepted command
        self._applied_ns: int | None = None     # stamp of the command applied now (real time)
        self._pending: deque = deque()          # real time: (sample, checked command, stamp ns)
        self.delay = self.settings["command_delay_samples"]
        self._next_diag = 0.0
        self._events = 0                         # callbacks run, to know when all are drained
        self.timing = TimingStats()
        self._wall0 = time.monotonic()
        self.pub_diag = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, QOS)
        self.pub_clock = self.create_publisher(Clock, contract.CLOCK, QOS) if self.lockstep else None
        if self.lockstep:
            self._t0_ns = self._mono0_ns = 0
            return
        # Real time: sample k belongs to steady time mono0 + k T and carries the ROS (system)
        # time t0 + k T of that instant. The first tick of the timer (created just after)
        # falls at or after mono0, so every tick finds its sample due.
        self._mono0_ns = time.monotonic_ns() + self.dt_ns
        self._t0_ns = SYSTEM_CLOCK.now().nanoseconds + self.dt_ns
        self.create_timer(self.dt_ns * 1e-9, self.on_timer, clock=STEADY_CLOCK)

    def command_verdict(self, stamp_ns: int) -> tuple[float, str | None]:
        """(age in s, reason to reject or None) of a command stamped ``stamp_ns``.

        Lock-step: only the current sample's stamp is fresh (age 0), any other is
        stale (age inf); a stamp from the plant's future is rejected. Real time: the
        age is the time-base's now minus the stamp; a stamp more than
        ``FUTURE_TOLERANCE_SAMPLES`` after now, or older than the newest accepted
        command (going backwards), is rejected. Staleness itself is the plant core's
        rule (``stale_command_s``).
        """
        if self.lockstep:
            if stamp_ns > self.stamp_ns():
                return -math.inf, "stamped in the future of the plant clock"
            return (0.0 if stamp_ns == self.stamp_ns() else math.inf), None
        age = (self.now_ns() - stamp_ns) * 1e-9
        if age < -contract.FUTURE_TOLERANCE_SAMPLES * self.dt_ns * 1e-9:
            return age, f"stamped {-age * 1e3:.3f} ms in the future of the plant clock"
        if self._last_cmd_ns is not None and stamp_ns < self._last_cmd_ns:
            return age, (f"stamp goes backwards ({(self._last_cmd_ns - stamp_ns) * 1e-6:.3f} ms "
                         "before the newest accepted command)")
        return age, None

    def on_command(self, stamp_ns: int, payload) -> None:
        """A streamed command (coil or beam voltages) stamped ``stamp_ns`` arrived.

        Checked on arrival (stamp rules here, values by the subclass's ``check_command``,
        rejections counted). Lock-step: applied at once (``apply_checked``), the sample
        may step. Real time: queued and applied at the tick of the sample
        ``command_delay_samples`` after the one it answers (:meth:`_apply_due`).
        """
        self._events += 1
        age, reason = self.command_verdict(stamp_ns)
        if reason is not None:
            self.plant.stats.rejected_stale += 1
        else:
            checked, reason = self.check_command(payload, age)
        if reason is None and self.lockstep:
            self.apply_checked(checked)
            self._cmd_for_k = self.plant.k
        elif reason is None:
            self._last_cmd_ns = stamp_ns
            self.timing.note_age(age)
            self._pending.append(((stamp_ns - self._t0_ns) // self.dt_ns, checked, stamp_ns))
        if reason is not None:
            self.get_logger().warn(f"{self.command_name} rejected: {reason}",
                                   throttle_duration_sec=1.0)

    def _apply_due(self) -> None:
        """Real time, before stepping over sample k: apply the newest queued command that
        answers sample k - command_delay_samples or an earlier one (a late answer is
        applied at the next tick after it arrived; the plant holds the last one until
        then). Older queued commands are superseded, never applied."""
        due = self.plant.k - self.delay
        newest = None
        while self._pending and self._pending[0][0] <= due:
            if newest is not None:
                self.timing.superseded += 1
            newest = self._pending.popleft()
        if newest is not None:
            sample, checked, stamp_ns = newest
            self.apply_checked(checked)
            self._applied_ns = stamp_ns
            self.timing.applied += 1
            self.timing.on_time += int(sample == due)
        if self._applied_ns is not None:
            delay = self.plant.k - (self._applied_ns - self._t0_ns) // self.dt_ns
            self.timing.delays[min(max(delay, 0), len(self.timing.delays) - 1)] += 1

    def publish_clock_and_diagnostics(self, stamp: Time) -> None:
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=stamp))
        if self.plant.t >= self._next_diag - 1e-12:
            self._next_diag = self.plant.t + self.settings["diagnostics_period_s"]
            self.publish_diagnostics(stamp)
            self.refresh_truth_subscribed()

    pub_truth = None
    truth_subscribed = False    # ground truth is published only while someone subscribes

    def create_truth_publisher(self, msg_type, topic: str):
        """The ground-truth publisher; a subscriber's (un)matching switches publication on
        (off) at once, and every diagnostics period double-checks the count."""
        def matched(info) -> None:
            self.truth_subscribed = info.current_count > 0

        return self.create_publisher(msg_type, topic, QOS,
                                     event_callbacks=PublisherEventCallbacks(matched=matched))

    def refresh_truth_subscribed(self) -> None:
        """Look up (once per diagnostics period) whether anyone subscribes to the truth."""
        self.truth_subscribed = (self.pub_truth is not None
                                 and self.pub_truth.get_subscription_count() > 0)

    # ------------------------------------------------------------------ time
    def stamp_ns(self) -> int:
        """Stamp of the current sample: t0 + k T (sim time in lockstep, ROS time otherwise)."""
        return self._t0_ns + self.plant.k * self.dt_ns

    def now_ns(self) -> int:
        """Now in the stamps' time base: the current sample in lockstep, steady time otherwise."""
        if self.lockstep:
            return self.stamp_ns()
        return self._t0_ns + time.monotonic_ns() - self._mono0_ns

    def publish_diagnostics(self, stamp: Time) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = stamp
        for st in self.plant.status():
            arr.status.append(DiagnosticStatus(
                level=bytes([st.level]), name=f"{self.get_name()}: {st.name}", message=st.message,
                hardware_id=self.hardware_id,
                values=[KeyValue(key=k, value=v) for k, v in st.values.items()]))
        timing = {"mode": self.settings["clock_mode"], **self.timing.values(),
                  "real_time_factor": f"{self.plant.t / max(time.monotonic() - self._wall0, 1e-9):.3f}"}
        level, message = self.timing.verdict()
        arr.status.append(DiagnosticStatus(
            level=level, name=f"{self.get_name()}: timing", message=message,
            hardware_id=self.hardware_id,
            values=[KeyValue(key=k, value=v) for k, v in timing.items()]))
        self.pub_diag.publish(arr)
        for st in self.plant.status():
            if st.level == 2:
                self.get_logger().error(st.message, throttle_duration_sec=1.0)

    # ---------------------------------------------------------------- loops
    def on_timer(self) -> None:
        """Real time: bring the physics to the sample due now, publish it, step over it.

        The physics over [t_k, t_k+1] runs at the tick of sample k with the command due
        then (:meth:`_apply_due`: the answer to sample k - command_delay_samples, or the
        newest before it when that one is late). A late tick steps
        the skipped samples with the held command and publishes only the newest; each
        skipped publication counts as an overrun. After a stall of more than
        ``MAX_CATCH_UP_S`` the time base moves on instead (a frozen process cannot have
        emulated the rig meanwhile), reported as a resynchronisation.
        """
        since = time.monotonic_ns() - self._mono0_ns
        due = since // self.dt_ns
        behind = due - self.plant.k
        if behind < 0:
            return  # an early tick: this sample was published already
        if behind * self.dt_ns > MAX_CATCH_UP_S * 1e9:
            self._resynchronise(behind)
            behind = 0
        self.timing.note_tick(behind)
        self.timing.lateness.append((since - due * self.dt_ns) * 1e-9)
        for _ in range(behind):
            self._apply_due()
            self.plant.advance()
        self.publish_sample()
        self._apply_due()
        self.plant.advance()

    def _resynchronise(self, behind: int) -> None:
        """Move the time base on by ``behind`` samples: stamps stay true times."""
        self._mono0_ns += behind * self.dt_ns
        self._t0_ns += behind * self.dt_ns
        self.timing.resyncs += 1
        self.get_logger().error(f"plant process stalled for {behind * self.dt_ns * 1e-9:.3f} s; "
                                "time base moved on (the physics paused meanwhile)")

    def run_lockstep(self, executor, max_samples: int | None = None) -> None:
        """Lock-step mode: publish, wait for the command of this sample, step.

        Runs until shutdown, or for ``max_samples`` samples (tests).
        """
        timeout = self.settings["lockstep.handshake_timeout_s"]
        first = self.settings["lockstep.wait_for_first_command"]
        stop = None if max_samples is None else self.plant.k + max_samples
        self._wait_for_subscribers(executor)
        while running(self) and (stop is None or self.plant.k < stop):
            k = self.plant.k
            self.publish_sample()
            offer = min(timeout, FIRST_OFFER_S) if first and self._cmd_for_k is None else timeout
            deadline = time.monotonic() + offer
            while self._cmd_for_k != k and running(self):
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    if first and self._cmd_for_k is None:
                        # nobody has answered yet: offer sample 0 again (late joiners)
                        self.refresh_truth_subscribed()
                        self.publish_sample_again()
                        deadline = time.monotonic() + offer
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

    def _wait_for_subscribers(self, executor) -> None:
        """Before sample 0: wait until every sensor publisher (``self.sensor_publishers``)
        has ``lockstep.wait_for_subscribers`` matched subscriptions, spinning meanwhile."""
        want = self.settings["lockstep.wait_for_subscribers"]
        pubs = getattr(self, "sensor_publishers", ())
        if not want or self.plant.k:
            return
        self.get_logger().info(f"holding t = 0 until {want} subscribers on "
                               f"{', '.join(p.topic_name for p in pubs)}")
        while running(self) and min(p.get_subscription_count() for p in pubs) < want:
            executor.spin_once(timeout_sec=POLL_S)
        self.get_logger().info(f"{want} subscribers matched: t = 0")

    def _drain(self, executor) -> None:
        """Run every callback already waiting (kicks, resets) before the plant steps."""
        for _ in range(100):
            before = self._events
            executor.spin_once(timeout_sec=0.0)
            if self._events == before:
                return

