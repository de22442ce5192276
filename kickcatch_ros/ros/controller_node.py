"""Flatness-cascade controller node for the magnetic actuator.

Thin layer over :class:`kickcatch_ros.magnetic.controller.MagneticController`.
It runs once per sensor sample (the plant's fixed rate): when the position and
the currents of one stamp have arrived it calls ``step`` and publishes the coil
voltages stamped like the measurement (and a kick, before them, when the
sequencer asks). The same code path serves real time and lock-step; only the
plant decides how time advances.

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

import bisect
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
GOAL_QUEUE = 10            # topic goals waiting for their start_time, at most
GOAL_MAX_AGE_S = 1.0       # s of plant time: an older latched goal is dropped, not started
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


@dataclass
class Move:
    """Book-keeping of the running MoveTo goal (measured quantities only)."""

    goal_z: float
    t_start: float
    kick: Kick                    # none or volts (the result's kick_voltage: kick_to_field)
    t_final: float
    done: Future
    handle: object = None
    traj: object = None
    t_track: float = 0.0          # s, plant time at which tracking starts
    i2: float = 0.0
    i_max: float = 0.0
    z_final: float = math.nan     # m, estimate at the switch-off
    t_end: float = math.nan       # s, plant time of the switch-off
    last_feedback: float = -math.inf
    z_ref: float = math.nan
    samples: list = field(default_factory=list)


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
        self._pos: tuple[int, float] | None = None
        self._cur: tuple[int, np.ndarray] | None = None
        self._last_ns = -1
        self._last_wall = None
        self._stale = False
        self.loop = LoopStats()
        self.move: Move | None = None
        self._goal_active = False    # an action goal is accepted and not finished (planning too)
        self.rejected_goals = 0
        self.last_rejection = ""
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
        self._goal_msgs: list[MoveGoal] = []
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
        from kickcatch_ros.magnetic.planner import load_library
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
        if self.move is not None:
            self._book(ns * 1e-9, self._cur[1], out)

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
        self._goal_msgs.clear()
        if self.move is not None and not self.move.done.done():
            self.move.done.set_result(reason)
        if self.move is not None and self.move.handle is None:
            self.move = None   # a topic goal: nobody awaits its result (execute() clears its own)

    def on_goal_msg(self, msg: MoveGoal) -> None:
        due = from_msg_time(msg.start_time)
        if 0 <= due < self._last_ns:
            self.get_logger().warn(f"goal topic: goal arrived {(self._last_ns - due) * 1e-9:.4f} s "
                                   "after its start_time; it starts with the next sample")
        # waiting goals in order of start_time, at most the topic's depth (the latest due
        # is dropped): a goal far in the future never holds up an earlier one
        bisect.insort(self._goal_msgs, msg, key=lambda m: from_msg_time(m.start_time))
        if len(self._goal_msgs) > GOAL_QUEUE:
            self._goal_msgs.pop()
            self.rejected_goals += 1
            self.last_rejection = f"goal topic: more than {GOAL_QUEUE} goals waiting"
    def _start_topic_goal(self, ns: int) -> None:
        """Start a topic goal whose start_time has come (library trajectories only: no waiting)."""
        if not self._goal_msgs or from_msg_time(self._goal_msgs[0].start_time) > ns:
            return
        msg = self._goal_msgs.pop(0)
        late = ns - from_msg_time(msg.start_time)
        if late > GOAL_MAX_AGE_S * 1e9:
            self.rejected_goals += 1
            self.last_rejection = f"goal topic: due {late * 1e-9:.3f} s ago"
            self.get_logger().warn(f"goal topic: goal due {late * 1e-9:.3f} s ago, dropped",
                                   throttle_duration_sec=1.0)
            return
        why = self._refusal(msg)
        if why:
            self.rejected_goals += 1
            self.last_rejection = why
            self.get_logger().warn(f"goal topic: {why}, goal dropped", throttle_duration_sec=1.0)
            return
        try:
            start, goal, goal_z = self._endpoints(msg.goal_index)
            found = self._from_library(start, goal,
                                       kick_from_goal(msg.kick_voltage, self.act.piezo_U_max))
            if found is None:
                raise ValueError(f"no library entry for {start} -> {goal}")
        except ValueError as exc:
            self.rejected_goals += 1
            self.last_rejection = f"goal topic: {exc}"
            self.get_logger().error(f"goal topic: {exc}", throttle_duration_sec=1.0)
            return
        traj, kick = found
        self.move = Move(goal_z=goal_z, t_start=ns * 1e-9, kick=kick,
                         t_final=traj.T_f, done=Future(), traj=traj,
                         t_track=ns * 1e-9 + (self.ctrl.settings.t_kick if kick.is_volts else 0.0))
        self.ctrl.start(traj, kick)
        self._publish_plan(traj, kick, self.move.t_track)
        self.get_logger().info(f"move {start} -> {goal} from the goal topic")

    def _publish_plan(self, traj, kick: Kick, t_track: float) -> None:
        """The plan this move executes, stamped with the plant time tracking starts (s)."""
        msg = trajectory_to_msg(traj, kick)
        msg.header.stamp = to_msg_time(round(t_track * 1e9))
        self.pub_plan.publish(msg)

    def _from_library(self, start, goal, kick: Kick):
        """(Trajectory, its Kick) from the library, or None. OPTIMISE_KICK (the goal's "as
        planned") takes the library's kick."""
        for (s, g), traj in self.library.items():
            if _same(s, start) and _same(g, goal):
                if not kick.is_optimise and kick != traj.kick:
                    return None  # another kick than the library's: it must be planned
                return traj, traj.kick
        return None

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
            if self.move is not None and not self.move.done.done():
                self.move.done.set_result("aborted: sensor data stale")

    # ------------------------------------------------------------ MoveTo action
    def on_goal(self, goal) -> GoalResponse:
        """One goal at a time, planning included; a bad field is refused here (logged, counted)."""
        why = self._refusal(goal)
        if why:
            self.rejected_goals += 1
            self.last_rejection = why
            self.get_logger().warn(f"MoveTo rejected: {why}", throttle_duration_sec=1.0)
            return GoalResponse.REJECT
        self._goal_active = True
        return GoalResponse.ACCEPT

    def _refusal(self, goal) -> str:
        """Why ``goal`` (MoveTo.Goal or MoveGoal) cannot start now, or ''."""
        if self._goal_active or self.move is not None or self.ctrl.busy:
            return "a move is running (one goal at a time)"
        return self._bad_fields(goal.goal_index, goal.kick_voltage)

    def _bad_fields(self, index: int, v: float) -> str:
        """Why a goal index and kick voltage (V) are out of range, or ''."""
        n = len(self.stable)
        if index != MoveTo.Goal.REST and not 0 <= index < n:
            return f"goal index {index} out of range (REST or 0..{n - 1})"
        try:
            kick_from_goal(v, self.act.piezo_U_max)
        except ValueError as exc:
            return str(exc)
        return ""

    def on_cancel(self, _goal_handle) -> CancelResponse:
        """Accepted: while planning the goal ends at once; in flight the catch is finished."""
        return CancelResponse.ACCEPT

    def resting_label(self, z: float):
        """'rest' or the stable height nearest to ``z``, or None if not at a resting position."""
        candidates = [("rest", 0.0)] + [(h, h) for h in self.stable]
        label, h = min(candidates, key=lambda c: abs(c[1] - z))
        return label if abs(h - z) <= self.p["rest_tolerance_m"] else None

    async def execute(self, goal_handle):
        try:
            return await self._execute(goal_handle)
        finally:
            self._goal_active = False

    async def _execute(self, goal_handle):
        req = goal_handle.request
        result = MoveTo.Result()
        try:
            # a goal may come before the first sensor sample (the action server is found
            # first): the position must be known before the start is judged
            if not await self._wait_for(lambda: self.steps > 0, FIRST_SAMPLE_WAIT_S, goal_handle):
                raise RuntimeError(f"no sensor sample within {FIRST_SAMPLE_WAIT_S:g} s")
            start, goal, goal_z = self._endpoints(req.goal_index)
            kick = kick_from_goal(req.kick_voltage, self.act.piezo_U_max)
            traj, kick = await self._trajectory(start, goal, kick, goal_handle)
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
        t_start = self._last_ns * 1e-9 + self.dt  # the move begins with the next sample
        self.move = Move(goal_z=goal_z, t_start=t_start, kick=kick,
                         t_final=traj.T_f, done=Future(), handle=goal_handle, traj=traj,
                         t_track=t_start + (self.ctrl.settings.t_kick if kick.is_volts else 0.0))
        self.ctrl.start(traj, kick)
        self._publish_plan(traj, kick, self.move.t_track)
        self.get_logger().info(f"move {start} -> {goal}: T_f = {traj.T_f * 1e3:.1f} ms, "
                               f"kick {kick_to_field(kick):.1f} V")
        outcome = await self.move.done
        move, self.move = self.move, None
        z_final = move.z_final if math.isfinite(move.z_final) else self.z_hat
        result.final_position, result.final_error = z_final, z_final - goal_z
        result.t_final, result.kick_voltage = traj.T_f, kick_to_field(move.kick)
        t_end = move.t_end if math.isfinite(move.t_end) else self._last_ns * 1e-9
        result.settle_time, result.end_time = t_end - t_start, t_end
        result.current_integral, result.max_current = move.i2, move.i_max
        result.success = outcome == "settled"
        result.message = outcome
        if outcome.startswith("canceled"):
            goal_handle.canceled()
        else:
            (goal_handle.succeed if result.success else goal_handle.abort)()
        return result

    def _endpoints(self, goal_index: int):
        here = self.resting_label(self.z_hat if math.isfinite(self.z_hat) else math.nan)
        if here is None:
            raise ValueError(f"not at a resting position (z = {self.z_hat * 1e3:.4f} mm)")
        if goal_index == MoveTo.Goal.REST:
            goal, goal_z = "rest", 0.0
        elif 0 <= goal_index < len(self.stable):
            goal = goal_z = self.stable[goal_index]
        else:
            raise ValueError(f"goal index {goal_index} out of range (REST or 0..{len(self.stable) - 1})")
        if goal == here:
            raise ValueError("already at the goal")
        return here, goal, goal_z

    async def _trajectory(self, start, goal, kick: Kick, handle):
        """(Trajectory, its Kick: none or volts) from the library, else from the planner.

        Each wait (for the service, for its answer) lasts at most planner_timeout_s and
        ends early on a cancel (:class:`Canceled`)."""
        found = self._from_library(start, goal, kick)
        if found is not None:
            return found
        timeout = self.p["planner_timeout_s"]
        if not await self._wait_for(self.plan_client.service_is_ready, timeout, handle):
            raise RuntimeError(f"no library entry for {start} -> {goal} and no planner at "
                               f"{PLAN_SERVICE} within {self.p['planner_timeout_s']:g} s")
        req = PlanTrajectory.Request(start_index=self._index(start), start_height=math.nan,
                                     goal_index=self._index(goal), goal_height=math.nan,
                                     n_sigma=self.p["n_sigma"])
        if start == "rest":   # a kick starts only from the rest: elsewhere none is asked for
            kick_to_plan_request(kick, req)
        call = self.plan_client.call_async(req)
        try:
            answered = await self._wait_for(call.done, timeout, handle)
        finally:
            if not call.done():
                self.plan_client.remove_pending_request(call)
        if not answered:
            raise RuntimeError(f"planner: no answer within {timeout:g} s (planner_timeout_s)")
        res = call.result()
        if res is None or not res.success:
            raise RuntimeError(f"planner: {res.status if res else 'no answer'}")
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

    def _index(self, label) -> int:
        return MoveTo.Goal.REST if label == "rest" else self.stable.index(label)

    def _book(self, t: float, currents: np.ndarray, out) -> None:
        """Accumulate the measured figures of the running move; finish it when it ends."""
        m = self.move
        m.i2 += float(currents @ currents) * self.dt
        m.i_max = max(m.i_max, float(np.max(np.abs(currents))))
        # half a sample of slack: t is ns * 1e-9, so 5 ms of stamps can differ as 4.999999 ms
        if t - m.last_feedback >= self.p["feedback_period_s"] - 0.5 * self.dt \
                and m.handle is not None:
            m.last_feedback = t
            m.handle.publish_feedback(MoveTo.Feedback(
                mode=out.mode, time=t - m.t_start, position=float(self._pos[1]),
                reference=float(m.traj.at(max(t - m.t_track, 0.0))[0][0])))
        if (m.handle is not None and m.handle.is_cancel_requested and self.ctrl.mode == "settle"
                and abs(self.z_hat - m.goal_z) <= self.ctrl.settings.settle_pos_tol
                and not m.done.done()):
            # canceled in flight: the catch is finished (tracking to the goal, held until the
            # mass is within settle_pos_tol of it), then the coils go off without the dwell
            self.ctrl.abort()
            m.z_final, m.t_end = self.z_hat, t
            m.done.set_result(f"canceled: caught, coils off at {t - m.t_start:.4f} s")
            return
        if not self.ctrl.busy and not m.done.done():
            m.z_final, m.t_end = self.z_hat, t
            if m.handle is None:  # a goal from the topic: nobody awaits the result
                self.move = None
            m.done.set_result("settled" if self.ctrl.settled else
                              "settle timeout" if self.ctrl.settle_timed_out else "stopped")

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
                  "rejected_goals": str(self.rejected_goals), "last_rejection": self.last_rejection,
                  **self.loop.values()}
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.append(DiagnosticStatus(level=level, name="magnetic_controller: loop",
                                           message=msg, hardware_id=f"magnetic/{self.act.setup}",
                                           values=[KeyValue(key=k, value=v)
                                                   for k, v in values.items()]))
        self.pub_diag.publish(arr)


def _same(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return abs(float(a) - float(b)) < 1e-6


def _run(node: MagneticControllerNode) -> int:
    return spin(node, EventsExecutor() if node.p["executor"] == "events" else None)


def main(args=None) -> int:
    return run_node(MagneticControllerNode, "magnetic_controller", args, _run)
