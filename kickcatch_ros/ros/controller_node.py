"""Flatness-cascade controller node for the magnetic actuator.

Thin layer over :class:`kickcatch_ros.magnetic.controller.MagneticController` and the
move book-keeping of :class:`kickcatch_ros.magnetic.move.MoveBook` (accept/refuse rules,
the topic-goal queue, feedback and result figures, the end of a move). It runs once per
sensor sample (the plant's fixed rate): when the position and the currents of one stamp
have arrived it calls ``step`` and publishes the coil voltages stamped like the
measurement (and a kick, before them, when the sequencer asks), then books the sample on
the running move. The same code path serves real time and lock-step; only the plant
decides how time advances. This node holds the ROS side: parameters, subscriptions, the
action server, the planner client and its waits, publishing, diagnostics, watchdog, logs.

Action ``magnetic/move_to`` (kickcatch_interfaces/MoveTo): trajectory from the
library file or the planner service -> kick -> tracking -> settle -> coils off.
Topic ``magnetic/goal`` (kickcatch_interfaces/MoveGoal, latched): the same move as a
message, for library trajectories; it starts at the first sensor sample stamped at or
after its ``start_time``, so a bag that recorded it replays the whole run into a fresh
controller (the rig-data workflow). No result; progress shows on /diagnostics.
A steady-clock watchdog zeroes the coils and reports ERROR when sensor data
stop arriving for ``stale_timeout_s``.
"""
from __future__ import annotations

import functools
import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from kickcatch_interfaces.action import MoveTo
from kickcatch_interfaces.msg import (CoilCurrents, CoilVoltageCommand, MoveGoal,
                                      PiezoKickCommand, ProofMassPosition, ReferenceTrajectory)
from kickcatch_interfaces.srv import PlanTrajectory
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.task import Future

from kickcatch_ros.magnetic.controller import (CONTROLLER_SPECS, MAX_COMMAND_DELAY,
                                               ControllerSettings, MagneticController)
from kickcatch_ros.magnetic.equilibria import find_equilibria
from kickcatch_ros.magnetic.forces import load_forces
from kickcatch_ros.magnetic.kick import Kick
from kickcatch_ros.magnetic.move import MoveBook, plan_failure
from kickcatch_ros.magnetic.params import from_flat
from kickcatch_ros.ros import params as rosparams
from kickcatch_ros.ros.convert import (from_msg_time, kick_from_goal, kick_to_field,
                                       kick_to_plan_request, to_msg_time, trajectory_from_msg,
                                       trajectory_to_msg)
from kickcatch_ros import contract
from kickcatch_ros.contract import DIAGNOSTICS
from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.ros.qos import GOAL as GOAL_QOS
from kickcatch_ros.ros.qos import REFERENCE as LATCHED_QOS
from kickcatch_ros.ros.qos import sensor_subscription
from kickcatch_ros.ros.qos import STREAM as QOS
from kickcatch_ros.ros.runner import run_node, spin
from kickcatch_ros.settings import PROCESS_SPECS, ParamSpec, SettingsError

ACTION, GOAL_TOPIC, PLAN_SERVICE = TOPICS["move_to"], TOPICS["goal"], TOPICS["plan"]
FIRST_SAMPLE_WAIT_S = 10.0   # s wall a goal waits for the first sensor sample
PARAM_FILES = ("magnetic_controller.yaml", "magnetic_actuator.yaml")
SPECS = (
    ParamSpec("setup", "str", "Table 2 setup name", default="setup1"),
    # the rig owns the rate (contract.MAGNETIC_RATE_HZ by default); set this only for a rig
    # run at another rate: stamps off this grid stop the loop (_check_spacing)
    ParamSpec("sample_rate_hz", "float", "Hz, control rate = the rig's sample rate", 1000.0,
              20000.0, default=contract.MAGNETIC_RATE_HZ),
    ParamSpec("library_file", "str", "trajectory library (.npz); '' = plan every move",
              default=""),
    ParamSpec("planner_timeout_s", "float", "s wall, wait for the planner service, and again "
              "for its answer; then the goal aborts", 0.1, 3600.0, default=120.0),
    ParamSpec("stale_timeout_s", "float", "s wall, no sensor sample for this long -> 0 V",
              1e-3, 10.0, default=0.1),
    ParamSpec("rest_tolerance_m", "float", "m, how close to a resting position a move may start",
              1e-6, 1e-3, default=1e-4),
    ParamSpec("n_sigma", "int", "sigma parameters for on-demand plans (eq. 36)", 1, 32,
              default=4),
    ParamSpec("executor", "str", "rclpy executor: default (SingleThreadedExecutor) or events",
              choices=("default", "events"), default="events"),
    ParamSpec("feedback_period_s", "float", "s plant time between action feedback messages",
              1e-4, 10.0, default=0.005),
    ParamSpec("command_delay_samples", "int", "real time: samples from a measurement to the "
              "application of its command (= the plant's); 0 under sim time (lock-step)", 1,
              MAX_COMMAND_DELAY, default=contract.COMMAND_DELAY_SAMPLES),
    *PROCESS_SPECS,
)


@dataclass
class LoopStats:
    """Counters of the sample stream as the controller saw it (/diagnostics)."""

    dropped: int = 0        # samples that never reached the controller (or were replaced)
    resyncs: int = 0        # stamps went backwards or jumped a gap: a restarted plant
    off_grid: int = 0       # stamp steps that are no multiple of the sample period
    invalid: int = 0        # samples with a non-finite or misshaped measurement (0 V answered)
    not_current: int = 0    # real time: samples stamped too far from now, not controlled
    unpaired: int = 0       # halves (position or currents) replaced before their partner came
    ages: deque = field(default_factory=lambda: deque(maxlen=2000))  # s, sample age at step

    def values(self) -> dict[str, str]:
        out = {k: str(getattr(self, k)) for k in ("dropped", "resyncs", "off_grid", "invalid",
                                                  "not_current", "unpaired")}
        if self.ages:
            p50, p99 = np.percentile(np.fromiter(self.ages, float), (50, 99))
            out |= {"sample_age_p50_ms": f"{p50 * 1e3:.3f}", "sample_age_p99_ms": f"{p99 * 1e3:.3f}"}
        return out


class Canceled(Exception):
    """The client canceled the goal before the mass moved."""


class MagneticControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("magnetic_controller", **kwargs)
        defaults = rosparams.file_defaults(self.get_name(), PARAM_FILES)
        flat = rosparams.declare(self, SPECS, defaults)
        flat |= rosparams.declare(self, CONTROLLER_SPECS, defaults)
        flat |= rosparams.declare_magnetic(self, defaults)
        self.p = flat
        self.act = from_flat(flat, flat["setup"])
        self.forces = load_forces(self.act)
        self.dt = 1.0 / flat["sample_rate_hz"]
        self.dt_ns = round(1e9 / flat["sample_rate_hz"])
        self.sim_time = self.get_parameter("use_sim_time").value
        self.command_delay = 0 if self.sim_time else flat["command_delay_samples"]
        self.ctrl = self._new_core()
        self.stable = list(find_equilibria(self.act, self.forces).stable_m)
        self.library = self._load_library(flat["library_file"])
        self.book = MoveBook(self.stable, self.library, self.dt,
                             functools.partial(kick_from_goal, u_max=self.act.piezo_U_max),
                             rest_index=MoveTo.Goal.REST,
                             rest_tolerance_m=flat["rest_tolerance_m"],
                             feedback_period_s=flat["feedback_period_s"], n_sigma=flat["n_sigma"])
        self._move_handle = None   # the goal handle of the running action move
        self._move_done: Future | None = None   # its outcome, awaited by execute()
        self._pos: tuple[int, float] | None = None
        self._cur: tuple[int, np.ndarray] | None = None
        self._last_ns = -1
        self._last_wall = None
        self._stale = False
        self.loop = LoopStats()
        self.steps = 0
        self.step_us = 0.0
        self.z_hat = math.nan
        self._u_last = np.zeros(self.act.n_coils)

        self._cmd_msg = CoilVoltageCommand()
        self.pub_cmd = self.create_publisher(CoilVoltageCommand, TOPICS["coil_cmd"], QOS)
        self.pub_kick = self.create_publisher(PiezoKickCommand, TOPICS["kick_cmd"], QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, QOS)
        self.pub_plan = self.create_publisher(ReferenceTrajectory, TOPICS["executed_plan"],
                                              LATCHED_QOS)
        loop_qos = sensor_subscription(self.sim_time)
        self.create_subscription(ProofMassPosition, TOPICS["position"], self.on_position, loop_qos)
        self.create_subscription(CoilCurrents, TOPICS["currents"], self.on_currents, loop_qos)
        self.create_subscription(MoveGoal, GOAL_TOPIC, self.on_goal_msg, GOAL_QOS)
        self.plan_client = self.create_client(PlanTrajectory, PLAN_SERVICE)
        self.action = ActionServer(self, MoveTo, ACTION, execute_callback=self.execute,
                                   goal_callback=self.on_goal, cancel_callback=self.on_cancel)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self.check_stale, clock=steady)
        self.create_timer(0.5, self.publish_diagnostics, clock=steady)
        self.get_logger().info(f"{self.act.setup}: {self.act.n_coils} coils at "
                               f"{flat['sample_rate_hz']:.0f} Hz, library "
                               f"{len(self.library)} transitions")

    # ---------------------------------------------------------------- inputs
    def _load_library(self, path: str) -> dict:
        if not path:
            return {}
        from kickcatch_ros.magnetic.library import load_library
        try:
            return load_library(path)
        except (OSError, ValueError, KeyError) as exc:
            raise SettingsError(f"cannot load the trajectory library '{path}': {exc}") from exc

    def on_position(self, msg: ProofMassPosition) -> None:
        self._note_unpaired(self._pos)
        self._pos = (from_msg_time(msg.header.stamp), msg.position)
        self._try_step()

    def on_currents(self, msg: CoilCurrents) -> None:
        self._note_unpaired(self._cur)
        self._cur = (from_msg_time(msg.header.stamp), np.asarray(msg.current, dtype=float))
        self._try_step()

    def _note_unpaired(self, half) -> None:
        if half is not None and half[0] > self._last_ns:
            self.loop.unpaired += 1   # never controlled: its partner did not come

    def _is_current(self, ns: int) -> bool:
        """Real time: a sample stamped more than stale_timeout_s from now (either way) is
        not controlled (counted); sim time: every stamp is plant time."""
        if self.sim_time or abs(time.time_ns() - ns) <= self.p["stale_timeout_s"] * 1e9:
            return True
        self.loop.not_current += 1
        self.get_logger().warn(f"sensor sample stamped {(ns - time.time_ns()) * 1e-9:+.3f} s "
                               "from now: not controlled", throttle_duration_sec=1.0)
        return False

    def _new_core(self) -> MagneticController:
        return MagneticController(self.act, self.forces, self.dt,
                                  ControllerSettings.from_flat(self.p), self.command_delay)

    def _try_step(self) -> None:
        """Control once both halves of one sample are in, and only once per stamp.

        In real time only the newest sample is answered (keep-last 1 subscriptions);
        samples that never arrived are counted and predicted over with the commands the
        plant applied. Stamps that go backwards, or jump ahead by more than
        stale_timeout_s, mean a restarted plant: the controller starts afresh.
        """
        if self._pos is None or self._cur is None or self._pos[0] != self._cur[0]:
            return
        ns = self._pos[0]
        if ns == self._last_ns:
            self._publish_cmd(self._u_last, ns)  # the plant offered the same sample again
            return
        if not self._is_current(ns):
            self._pos = self._cur = None
            return
        if self._last_ns >= 0 and ns - self._last_ns > self.p["stale_timeout_s"] * 1e9:
            self._resync_after_gap(ns)
        elif self._last_ns >= 0 and not self._check_spacing(ns):
            return
        self._last_ns, self._last_wall = ns, time.monotonic()
        if self._stale:
            self._stale = False
            self.get_logger().info("sensor data back")
        if not self.sim_time:
            self.loop.ages.append((time.time_ns() - ns) * 1e-9)
        self._start_topic_goal(ns)
        t0 = time.perf_counter()
        out = self.ctrl.step(ns * 1e-9, self._pos[1], self._cur[1])
        self.step_us = (time.perf_counter() - t0) * 1e6
        self.steps += 1
        self.z_hat = out.diagnostics.get("z_hat", self.z_hat)
        self.loop.invalid += int(not out.diagnostics.get("valid", True))
        if out.kick is not None:
            self._publish_kick(out.kick.peak_voltage, round(out.kick.start_time * 1e9))
        self._u_last = out.u_coil
        self._publish_cmd(out.u_coil, ns)
        if self.book.move is not None:
            self._book(ns * 1e-9, out)

    def _check_spacing(self, ns: int) -> bool:
        """Book the stamp step from the last answered sample; False: do not control it."""
        gap = contract.sample_gap(self._last_ns, ns, self.dt_ns)
        off_grid = abs((ns - self._last_ns) - (gap + 1) * self.dt_ns) > self.dt_ns // 100
        if gap < 0:
            self.loop.resyncs += 1
            self.get_logger().error(
                f"sensor stamps went back {(self._last_ns - ns) * 1e-9:.4f} s (a restarted "
                "plant?): controller restarted, any move aborted")
            self._restart_core("aborted: sensor stamps went backwards (plant restarted)")
            return True
        if off_grid:
            self.loop.off_grid += 1
            self.get_logger().error(
                f"sensor stamps {(ns - self._last_ns) * 1e-6:.4f} ms apart, not a multiple of "
                f"this controller's {self.dt_ns * 1e-6:.4f} ms sample: check sample_rate_hz; "
                "coils at 0 V", throttle_duration_sec=1.0)
            self._restart_core("aborted: sensor stamps off the controller's sample grid")
            self._last_ns = ns
            self._publish_cmd(self._u_last, ns)
            return False
        self.loop.dropped += gap
        for k in range(1, gap + 1):
            self.ctrl.missed((self._last_ns + k * self.dt_ns) * 1e-9)
        return True

    def _resync_after_gap(self, ns: int) -> None:
        """Samples resume after more than stale_timeout_s of sample time (a plant restarted
        or stalled in real time, a rig rebooted): predicting over the gap is meaningless,
        so the core starts afresh from this sample."""
        self.loop.resyncs += 1
        self.get_logger().error(
            f"sensor stamps jumped {(ns - self._last_ns) * 1e-9:.4f} s ahead (a restarted or "
            "stalled plant?): controller restarted from this sample, any move aborted")
        self._restart_core("aborted: sensor data resumed after a gap (plant restarted?)")

    def _restart_core(self, reason: str) -> None:
        """A fresh controller core (coils off); a running move ends with ``reason``."""
        self.ctrl = self._new_core()
        self._u_last = np.zeros(self.act.n_coils)
        self._move_ended(self.book.restart(reason))   # the waiting topic goals are forgotten

    def on_goal_msg(self, msg: MoveGoal) -> None:
        """Queue a topic goal until its start_time (MoveBook.queue_topic_goal)."""
        late = self.book.queue_topic_goal(from_msg_time(msg.start_time), msg.goal_index,
                                          msg.kick_voltage, self._last_ns)
        if late is not None:
            self.get_logger().warn(f"goal topic: goal arrived {late:.4f} s "
                                   "after its start_time; it starts with the next sample")

    def _start_topic_goal(self, ns: int) -> None:
        """Start a topic goal whose start_time has come (library trajectories only: no waiting),
        or log why it was dropped (MoveBook.start_due)."""
        due = self.book.start_due(self.ctrl, ns, self.z_hat)
        if due is None:
            return
        if due.drop == "late":
            self.get_logger().warn(f"goal topic: goal {due.reason}, dropped",
                                   throttle_duration_sec=1.0)
        elif due.drop == "refused":
            self.get_logger().warn(f"goal topic: {due.reason}, goal dropped",
                                   throttle_duration_sec=1.0)
        elif due.drop:
            self.get_logger().error(f"goal topic: {due.reason}", throttle_duration_sec=1.0)
        else:
            m = due.move
            self._publish_plan(m.traj, m.kick, m.t_track)
            self.get_logger().info(f"move {m.start} -> {m.goal} from the goal topic")

    def _publish_plan(self, traj, kick: Kick, t_track: float) -> None:
        """The plan this move executes, stamped with the plant time tracking starts (s)."""
        msg = trajectory_to_msg(traj, kick)
        msg.header.stamp = to_msg_time(round(t_track * 1e9))
        self.pub_plan.publish(msg)

    def _publish_cmd(self, u, ns: int) -> None:
        cmd = self._cmd_msg   # reused: no allocation per sample
        cmd.voltage = np.asarray(u, dtype=float).tolist()
        cmd.header.stamp = to_msg_time(ns)
        self.pub_cmd.publish(cmd)

    def _publish_kick(self, volts: float, start_ns: int) -> None:
        k = PiezoKickCommand(shape=PiezoKickCommand.SHAPE_DOUBLE_EXPONENTIAL, peak_voltage=volts,
                             tau1=self.act.tau1, tau2=self.act.tau2,
                             start_time=to_msg_time(start_ns))
        k.header.stamp = to_msg_time(start_ns)
        self.pub_kick.publish(k)

    def check_stale(self) -> None:
        """Steady-clock watchdog: no sensor sample for stale_timeout_s -> 0 V, abort, ERROR.

        Under sim time (lock-step) plant time stops with the samples, so a wall-clock pause
        is only reported: the move goes on when the samples return (a loaded machine
        stalls the plant for 0.1-1 s now and then)."""
        if self._last_wall is None or self._stale:
            return
        age = time.monotonic() - self._last_wall
        if age > self.p["stale_timeout_s"] and self.sim_time:
            self._stale = True
            self.get_logger().error(f"no sensor sample for {age:.3f} s of wall time (plant "
                                    "time is paused with them; the move waits)")
            self.publish_diagnostics()
        elif age > self.p["stale_timeout_s"]:
            self._stale = True
            self.ctrl.abort()
            self._u_last = np.zeros(self.act.n_coils)
            self._publish_cmd(self._u_last, self.get_clock().now().nanoseconds)
            self.get_logger().error(f"no sensor data for {age:.3f} s: coils at 0 V")
            self.publish_diagnostics()
            self._move_ended(self.book.end("aborted: sensor data stale"))

    # ------------------------------------------------------------ MoveTo action
    def on_goal(self, goal) -> GoalResponse:
        """One goal at a time, planning included; a bad field is refused here (logged, counted)."""
        why = self.book.accept(goal.goal_index, goal.kick_voltage, self.ctrl)
        if why:
            self.get_logger().warn(f"MoveTo rejected: {why}", throttle_duration_sec=1.0)
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def on_cancel(self, _goal_handle) -> CancelResponse:
        """Accepted: while planning the goal ends at once; in flight the catch is finished."""
        return CancelResponse.ACCEPT

    def resting_label(self, z: float):
        """'rest' or the stable height nearest to ``z``, or None if not at a resting position."""
        return self.book.resting_label(z)

    async def execute(self, goal_handle):
        try:
            return await self._execute(goal_handle)
        finally:
            self.book.goal_done()

    async def _execute(self, goal_handle):
        req = goal_handle.request
        result = MoveTo.Result()
        try:
            # a goal may come before the first sensor sample (the action server is found
            # first): the position must be known before the start is judged
            if not await self._wait_for(lambda: self.steps > 0, FIRST_SAMPLE_WAIT_S, goal_handle):
                raise RuntimeError(f"no sensor sample within {FIRST_SAMPLE_WAIT_S:g} s")
            prep = self.book.prepare(req.goal_index, req.kick_voltage, self.z_hat)
            traj, kick = (prep.found if prep.found is not None
                          else await self._plan(prep, goal_handle))
        except Canceled:
            goal_handle.canceled()
            result.message = "canceled before the move started"
            self.get_logger().info("MoveTo canceled while preparing: nothing moved")
            return result
        except (ValueError, RuntimeError) as exc:
            goal_handle.abort()
            result.message = str(exc)
            self.get_logger().error(f"MoveTo failed: {exc}")
            return result
        self._move_handle, self._move_done = goal_handle, Future()
        move = self.book.start_action(self.ctrl, prep, traj, kick, self._last_ns * 1e-9)
        self._publish_plan(traj, kick, move.t_track)
        self.get_logger().info(f"move {prep.start} -> {prep.goal}: T_f = {traj.T_f * 1e3:.1f} ms, "
                               f"kick {kick_to_field(kick):.1f} V")
        await self._move_done
        self._move_handle = self._move_done = None
        res = self.book.collect(self.z_hat, self._last_ns * 1e-9)
        result.final_position, result.final_error = res.final_position, res.final_error
        result.t_final, result.kick_voltage = res.t_final, kick_to_field(res.kick)
        result.settle_time, result.end_time = res.settle_time, res.end_time
        result.current_integral, result.max_current = res.current_integral, res.max_current
        result.success = res.success
        result.message = res.message
        if res.canceled:
            goal_handle.canceled()
        else:
            (goal_handle.succeed if result.success else goal_handle.abort)()
        return result

    async def _plan(self, prep, handle):
        """(Trajectory, its Kick: none or volts) from the planner, for a goal the library
        lacks (``prep``: MoveBook.prepare).

        Each wait (for the service, for its answer) lasts at most planner_timeout_s and
        ends early on a cancel (:class:`Canceled`)."""
        timeout = self.p["planner_timeout_s"]
        if not await self._wait_for(self.plan_client.service_is_ready, timeout, handle):
            raise RuntimeError(f"no library entry for {prep.start} -> {prep.goal} and no planner "
                               f"at {PLAN_SERVICE} within {self.p['planner_timeout_s']:g} s")
        plan = self.book.plan_request(prep)
        req = PlanTrajectory.Request(start_index=plan.start_index, start_height=math.nan,
                                     goal_index=plan.goal_index, goal_height=math.nan,
                                     n_sigma=plan.n_sigma)
        if plan.kick is not None:   # None: no kick asked for (the message's defaults)
            kick_to_plan_request(plan.kick, req)
        call = self.plan_client.call_async(req)
        try:
            answered = await self._wait_for(call.done, timeout, handle)
        finally:
            if not call.done():
                self.plan_client.remove_pending_request(call)
        if not answered:
            raise RuntimeError(f"planner: no answer within {timeout:g} s (planner_timeout_s)")
        res = call.result()
        why = plan_failure(None if res is None else res.success,
                           "" if res is None else res.status)
        if why:
            raise RuntimeError(why)
        traj = trajectory_from_msg(res.trajectory, {"cost": res.cost})
        return traj, traj.kick

    async def _wait_for(self, condition, timeout_s: float, handle) -> bool:
        """True once ``condition()`` holds, False after ``timeout_s`` of wall time;
        raises :class:`Canceled` when the client cancels ``handle`` meanwhile."""
        ok = await self._wait_until(lambda: condition() or handle.is_cancel_requested, timeout_s)
        if handle.is_cancel_requested:
            raise Canceled()
        return ok and condition()

    def _wait_until(self, condition, timeout_s: float) -> Future:
        """A future that turns True once ``condition()`` holds, False after ``timeout_s`` of
        wall time; polled every 50 ms by a steady-clock timer, the loop keeps running."""
        done = Future()
        if condition():
            done.set_result(True)
            return done
        deadline = time.monotonic() + timeout_s

        def poll():
            if done.done():
                return
            if condition() or time.monotonic() > deadline:
                done.set_result(bool(condition()))
                self.destroy_timer(timer)

        timer = self.create_timer(0.05, poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
        return done

    def _book(self, t: float, out) -> None:
        """The running move's figures at this sample (MoveBook.step): its feedback, its end."""
        handle = self._move_handle
        booked = self.book.step(self.ctrl, t, self._pos[1], self._cur[1], out, self.z_hat,
                                handle is not None and handle.is_cancel_requested)
        if booked.feedback is not None:
            f = booked.feedback
            handle.publish_feedback(MoveTo.Feedback(mode=f.mode, time=f.time,
                                                    position=f.position, reference=f.reference))
        self._move_ended(booked.ended)

    def _move_ended(self, outcome: str | None) -> None:
        """Hand the end of an action move to execute() (nobody awaits a topic move)."""
        if outcome is not None and self._move_done is not None:
            self._move_done.set_result(outcome)

    # -------------------------------------------------------------- diagnostics
    def publish_diagnostics(self) -> None:
        level = DiagnosticStatus.ERROR if self._stale else DiagnosticStatus.OK
        msg = self.ctrl.mode
        if self._stale:
            msg = ("sensor data stale: plant time paused" if self.sim_time
                   else "sensor data stale: coils at 0 V")
        values = {"mode": self.ctrl.mode, "steps": str(self.steps),
                  "step_us": f"{self.step_us:.1f}", "z_hat_m": f"{self.z_hat:.7e}",
                  "command_delay_samples": str(self.command_delay),
                  "rejected_goals": str(self.book.rejected_goals),
                  "last_rejection": self.book.last_rejection,
                  **self.loop.values()}
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.append(DiagnosticStatus(level=level, name="magnetic_controller: loop",
                                           message=msg, hardware_id=f"magnetic/{self.act.setup}",
                                           values=[KeyValue(key=k, value=v)
                                                   for k, v in values.items()]))
        self.pub_diag.publish(arr)


def _run(node: MagneticControllerNode) -> int:
    return spin(node, EventsExecutor() if node.p["executor"] == "events" else None)


def main(args=None) -> int:
    return run_node(MagneticControllerNode, "magnetic_controller", args, _run)
