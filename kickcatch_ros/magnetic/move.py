"""The life cycle of one move of the magnetic actuator, as the controller node runs it (no rclpy).

A move takes the proof mass from the resting position it is at (the rest on the piezo or a
stable equilibrium) to another one: trajectory from the library or the planner -> kick ->
tracking -> settle -> coils off. It comes as a MoveTo action goal or as a MoveGoal topic
message (library trajectories only); :class:`MoveBook` holds the rules and the measured
figures of both, one move at a time; the node (:mod:`kickcatch_ros.ros.controller_node`)
converts the messages, talks to the planner service, publishes and logs.

States (:attr:`MoveBook.state`): ``idle`` -> ``planning`` (an action goal accepted: waiting
for the first sample, judged, taken from the library or planned) -> ``starting`` (handed
to the controller, the move begins with the next sample) -> ``kicking`` -> ``tracking`` ->
``settling`` (the controller's modes) -> ``off`` (switched off: the outcome is known; an
action move waits there until the node collects its result). A cancel in flight turns
``kicking``/``tracking``/``settling`` into ``catch-hold``: the controller goes on to the
goal, and the coils go off (without the settle dwell) once the mass is within
``settle_pos_tol`` of it in the settle mode.

Calls, all from the node's one thread:

* action goal: :meth:`MoveBook.accept` (refuse or accept) -> :meth:`~MoveBook.prepare`
  (endpoints, kick, library) -> :meth:`~MoveBook.plan_request` and
  :func:`plan_failure` when it must be planned -> :meth:`~MoveBook.start_action` ->
  :meth:`~MoveBook.collect` once it ended -> :meth:`~MoveBook.goal_done`;
* topic goal: :meth:`~MoveBook.queue_topic_goal` when it arrives, :meth:`~MoveBook.start_due`
  at every sample before the controller steps (starts or drops the earliest due goal);
* every controlled sample, after the controller's step: :meth:`~MoveBook.step` (figures,
  feedback, the end of the move);
* the controller stopped from outside: :meth:`~MoveBook.end` (coils zeroed by a watchdog),
  :meth:`~MoveBook.restart` (a fresh controller core).

Units: SI. Times in s of plant time; stamps (the topic goals' ``start_time``, the sample
stamps they are compared with) in integer ns of plant time, so that the comparisons are
exact; positions in m, currents in A, the current integral in A^2 s, kick voltages in V.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from kickcatch_ros import contract
from kickcatch_ros.magnetic.kick import Kick

REST = "rest"              # the label of the rest on the piezo (library keys, endpoints)
GOAL_QUEUE = contract.GOAL_QOS.depth   # topic goals waiting for their start_time, at most (10)
GOAL_MAX_AGE_S = 1.0       # s of plant time: an older latched goal is dropped, not started
BUSY = "a move is running (one goal at a time)"
STATES = ("idle", "planning", "starting", "kicking", "tracking", "settling", "catch-hold", "off")
_PHASES = {"kick": "kicking", "track": "tracking", "settle": "settling"}


@dataclass
class Move:
    """Book-keeping of the running move (measured quantities only).

    ``start``/``goal`` are labels ("rest" or a stable height, m), ``goal_z`` m; ``t_start``
    s, plant time of the move's first sample; ``t_track`` s, plant time at which tracking
    starts (after the kick); ``t_final`` s, the plan's T_f; ``kick`` none or volts (the
    result's kick voltage); ``action`` True for a MoveTo goal (feedback, a result to
    collect), False for a topic goal. Figures: ``i2`` = int i^T i dt (A^2 s) and ``i_max``
    = max |i_k| (A) of the measured currents; ``z_final`` m (estimate) and ``t_end`` s at
    the switch-off (NaN until then, or when the controller was stopped from outside);
    ``outcome`` the result's message once the move ended, else None.
    """

    start: object
    goal: object
    goal_z: float
    t_start: float
    t_track: float
    t_final: float
    kick: Kick
    traj: object
    action: bool
    i2: float = 0.0
    i_max: float = 0.0
    z_final: float = math.nan
    t_end: float = math.nan
    last_feedback: float = -math.inf   # s, plant time of the last feedback
    mode: str = ""                     # the controller's mode at the last sample ('' before)
    cancel_requested: bool = False
    outcome: str | None = None


@dataclass(frozen=True)
class Prepared:
    """A goal judged against the resting position: ``start``/``goal`` labels, ``goal_z`` m,
    the goal's ``kick`` (OPTIMISE_KICK: as planned), and ``found`` the library's
    (Trajectory, its Kick: none or volts), or None: it must be planned."""

    start: object
    goal: object
    goal_z: float
    kick: Kick
    found: tuple | None


@dataclass(frozen=True)
class PlanRequest:
    """What to ask the planner for (PlanTrajectory): endpoints by index (``rest_index`` for
    the rest), ``n_sigma`` sigma parameters (eq. 36), and ``kick`` (None: no kick is asked
    for, as away from the rest; else the goal's, OPTIMISE_KICK = let the planner choose)."""

    start_index: int
    goal_index: int
    n_sigma: int
    kick: Kick | None


@dataclass(frozen=True)
class Feedback:
    """MoveTo feedback of one sample: controller ``mode``, ``time`` s since the move
    started, measured ``position`` m, ``reference`` m (the plan at this time)."""

    mode: str
    time: float
    position: float
    reference: float


@dataclass(frozen=True)
class Booked:
    """What one sample did to the move: ``feedback`` to publish (or None) and ``ended``, the
    outcome when the move ended at this sample (else None)."""

    feedback: Feedback | None = None
    ended: str | None = None


_NOTHING = Booked()


@dataclass(frozen=True)
class MoveResult:
    """The figures of an ended move (MoveTo result): ``final_position`` m (estimate at the
    switch-off), ``final_error`` m (minus the goal), ``t_final`` s (planned T_f), ``kick``
    (applied: none or volts), ``settle_time`` s (start to switch-off), ``end_time`` s (plant
    time of the switch-off), ``current_integral`` A^2 s, ``max_current`` A, ``success``
    (settled), ``message`` (the outcome)."""

    final_position: float
    final_error: float
    t_final: float
    kick: Kick
    settle_time: float
    end_time: float
    current_integral: float
    max_current: float
    success: bool
    message: str

    @property
    def canceled(self) -> bool:
        """The client canceled it (caught in flight)."""
        return self.message.startswith("canceled")


@dataclass(frozen=True)
class TopicGoal:
    """A MoveGoal waiting in the queue: ``start_ns`` its start_time (ns of plant time),
    ``goal_index`` and ``kick_voltage`` (V, the wire spelling) as sent."""

    start_ns: int
    goal_index: int
    kick_voltage: float


@dataclass(frozen=True)
class TopicStart:
    """What the earliest due topic goal came to: ``move`` started, or dropped with ``drop``
    one of "late" (due more than GOAL_MAX_AGE_S ago), "refused" (a move runs, a field out
    of range), "failed" (not at a resting position, already there, no library entry) and
    ``reason`` (the text)."""

    move: Move | None = None
    drop: str = ""
    reason: str = ""


def same_position(a, b) -> bool:
    """Two labels ("rest" or heights in m) name the same resting position (1 um)."""
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return abs(float(a) - float(b)) < 1e-6


def plan_failure(success: bool | None, status: str = "") -> str:
    """Why a planner answer cannot be flown ('' when it can): ``success`` None = no answer,
    False = the planner failed with ``status``."""
    if success is None:
        return "planner: no answer"
    return "" if success else f"planner: {status}"


class MoveBook:
    """One move at a time: the accept/refuse rules, the topic-goal queue and the figures.

    ``stable`` the stable equilibrium heights (m, lowest first: goal index k is
    ``stable[k]``); ``library`` {(start, goal): Trajectory} (labels "rest" or heights in m);
    ``dt`` s, the sample period; ``kick_of`` reads a goal's ``kick_voltage`` (V, the wire
    spelling) into a :class:`Kick`, raising ValueError with the refusal's text (the node
    passes ``kickcatch_ros.ros.convert.kick_from_goal`` bound to the piezo's U_max);
    ``rest_index`` the goal index that names the rest (MoveTo.Goal.REST, -1);
    ``rest_tolerance_m`` m, how close to a resting position a move may start;
    ``feedback_period_s`` s of plant time between feedbacks; ``n_sigma`` the sigma
    parameters of on-demand plans.

    The controller (:class:`~kickcatch_ros.magnetic.controller.MagneticController`) is passed
    to the calls that read or drive it, as the node replaces it after a restart.
    Counters: ``rejected_goals`` and ``last_rejection`` (the text), over both goal paths.
    """

    def __init__(self, stable, library: dict, dt: float, kick_of: Callable[[float], Kick], *,
                 rest_index: int = -1, rest_tolerance_m: float = 1e-4,
                 feedback_period_s: float = 0.005, n_sigma: int = 4):
        self.stable, self.library, self.dt, self.kick_of = stable, library, dt, kick_of
        self.rest_index = rest_index
        self.rest_tolerance_m = rest_tolerance_m
        self.feedback_period_s = feedback_period_s
        self.n_sigma = n_sigma
        self.move: Move | None = None
        self.goal_active = False   # an action goal is accepted and not finished (planning too)
        self.queue: list[TopicGoal] = []   # waiting topic goals, in order of start_ns
        self.rejected_goals = 0
        self.last_rejection = ""

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> str:
        """One of :data:`STATES` (module doc)."""
        m = self.move
        if m is None:
            return "planning" if self.goal_active else "idle"
        if m.outcome is not None:
            return "off"
        if m.cancel_requested:
            return "catch-hold"
        return _PHASES.get(m.mode, "starting")

    def _reject(self, why: str) -> None:
        self.rejected_goals += 1
        self.last_rejection = why

    # -------------------------------------------------------------- judgements
    def resting_label(self, z: float):
        """'rest' or the stable height nearest to ``z`` (m), or None if not at a resting
        position (within ``rest_tolerance_m``)."""
        candidates = [(REST, 0.0)] + [(h, h) for h in self.stable]
        label, h = min(candidates, key=lambda c: abs(c[1] - z))
        return label if abs(h - z) <= self.rest_tolerance_m else None

    def bad_fields(self, goal_index: int, kick_voltage: float) -> str:
        """Why a goal index and kick voltage (V) are out of range, or ''."""
        n = len(self.stable)
        if goal_index != self.rest_index and not 0 <= goal_index < n:
            return f"goal index {goal_index} out of range (REST or 0..{n - 1})"
        try:
            self.kick_of(kick_voltage)
        except ValueError as exc:
            return str(exc)
        return ""

    def refusal(self, goal_index: int, kick_voltage: float, ctrl) -> str:
        """Why a goal cannot start now, or '': one at a time (an action goal planning, a
        move running, the controller ``ctrl`` busy), then its fields."""
        if self.goal_active or self.move is not None or ctrl.busy:
            return BUSY
        return self.bad_fields(goal_index, kick_voltage)

    def endpoints(self, goal_index: int, z_hat: float) -> tuple:
        """(start, goal, goal_z m) of a goal from the estimate ``z_hat`` (m); ValueError:
        not at a resting position, index out of range, already at the goal."""
        here = self.resting_label(z_hat if math.isfinite(z_hat) else math.nan)
        if here is None:
            raise ValueError(f"not at a resting position (z = {z_hat * 1e3:.4f} mm)")
        if goal_index == self.rest_index:
            goal, goal_z = REST, 0.0
        elif 0 <= goal_index < len(self.stable):
            goal = goal_z = self.stable[goal_index]
        else:
            raise ValueError(f"goal index {goal_index} out of range "
                             f"(REST or 0..{len(self.stable) - 1})")
        if goal == here:
            raise ValueError("already at the goal")
        return here, goal, goal_z

    def from_library(self, start, goal, kick: Kick):
        """(Trajectory, its Kick) from the library, or None. OPTIMISE_KICK (the goal's "as
        planned") takes the library's kick; another kick than the library's must be planned."""
        for (s, g), traj in self.library.items():
            if same_position(s, start) and same_position(g, goal):
                if not kick.is_optimise and kick != traj.kick:
                    return None
                return traj, traj.kick
        return None

    def prepare(self, goal_index: int, kick_voltage: float, z_hat: float) -> Prepared:
        """Endpoints from the estimate ``z_hat`` (m), the goal's kick and the library's
        trajectory for them; ValueError as :meth:`endpoints` (or ``kick_of``)."""
        start, goal, goal_z = self.endpoints(goal_index, z_hat)
        kick = self.kick_of(kick_voltage)
        return Prepared(start, goal, goal_z, kick, self.from_library(start, goal, kick))

    def index(self, label) -> int:
        """The goal index of a label: ``rest_index`` or the stable height's position."""
        return self.rest_index if label == REST else self.stable.index(label)

    def plan_request(self, prep: Prepared) -> PlanRequest:
        """The planner request of a goal not in the library. A kick starts only from the
        rest: elsewhere none is asked for."""
        return PlanRequest(self.index(prep.start), self.index(prep.goal), self.n_sigma,
                           prep.kick if prep.start == REST else None)

    # ----------------------------------------------------------- action goals
    def accept(self, goal_index: int, kick_voltage: float, ctrl) -> str:
        """An action goal arrives: '' and the slot is taken (``goal_active``) until
        :meth:`goal_done`, else the refusal (counted)."""
        why = self.refusal(goal_index, kick_voltage, ctrl)
        if why:
            self._reject(why)
            return why
        self.goal_active = True
        return ""

    def start_action(self, ctrl, prep: Prepared, traj, kick: Kick, t_last: float) -> Move:
        """Fly ``traj`` with ``kick`` (none or volts) for the accepted goal ``prep``: it
        begins with the sample after the last answered one (``t_last`` s)."""
        return self._begin(ctrl, prep, traj, kick, t_last + self.dt, action=True)

    def collect(self, z_hat: float, t_last: float) -> MoveResult:
        """The result of the ended action move, which leaves the book. A move stopped from
        outside has no switch-off figures: the estimate ``z_hat`` (m) and the last answered
        sample's time ``t_last`` (s) stand in."""
        m, self.move = self.move, None
        z_final = m.z_final if math.isfinite(m.z_final) else z_hat
        t_end = m.t_end if math.isfinite(m.t_end) else t_last
        return MoveResult(final_position=z_final, final_error=z_final - m.goal_z,
                          t_final=m.t_final, kick=m.kick, settle_time=t_end - m.t_start,
                          end_time=t_end, current_integral=m.i2, max_current=m.i_max,
                          success=m.outcome == "settled", message=m.outcome)

    def goal_done(self) -> None:
        """The action goal finished (whatever the way): the slot is free."""
        self.goal_active = False

    # ------------------------------------------------------------ topic goals
    def queue_topic_goal(self, start_ns: int, goal_index: int, kick_voltage: float,
                         last_ns: int) -> float | None:
        """A MoveGoal arrives (``start_ns`` its start_time, ``last_ns`` the last answered
        sample's stamp, ns). Waiting goals are kept in order of start_time, at most
        :data:`GOAL_QUEUE` (the latest due is dropped, counted): a goal far in the future
        never holds up an earlier one. Returns how late it arrived after its start_time (s;
        it then starts with the next sample), else None."""
        late = (last_ns - start_ns) * 1e-9 if 0 <= start_ns < last_ns else None
        bisect.insort(self.queue, TopicGoal(start_ns, goal_index, kick_voltage),
                      key=lambda g: g.start_ns)
        if len(self.queue) > GOAL_QUEUE:
            self.queue.pop()
            self._reject(f"goal topic: more than {GOAL_QUEUE} goals waiting")
        return late

    def start_due(self, ctrl, ns: int, z_hat: float) -> TopicStart | None:
        """At the sample stamped ``ns`` (before the controller steps): the earliest waiting
        goal whose start_time has come starts (library trajectories only: no waiting), or is
        dropped (counted): due more than :data:`GOAL_MAX_AGE_S` ago, refused, or no move
        (``z_hat`` m the estimate it starts from). None: no goal due."""
        if not self.queue or self.queue[0].start_ns > ns:
            return None
        g = self.queue.pop(0)
        late = ns - g.start_ns
        if late > GOAL_MAX_AGE_S * 1e9:
            reason = f"due {late * 1e-9:.3f} s ago"
            self._reject(f"goal topic: {reason}")
            return TopicStart(drop="late", reason=reason)
        why = self.refusal(g.goal_index, g.kick_voltage, ctrl)
        if why:
            self._reject(why)
            return TopicStart(drop="refused", reason=why)
        try:
            prep = self.prepare(g.goal_index, g.kick_voltage, z_hat)
            if prep.found is None:
                raise ValueError(f"no library entry for {prep.start} -> {prep.goal}")
        except ValueError as exc:
            self._reject(f"goal topic: {exc}")
            return TopicStart(drop="failed", reason=str(exc))
        traj, kick = prep.found
        return TopicStart(move=self._begin(ctrl, prep, traj, kick, ns * 1e-9, action=False))

    def _begin(self, ctrl, prep: Prepared, traj, kick: Kick, t_start: float,
               action: bool) -> Move:
        self.move = Move(start=prep.start, goal=prep.goal, goal_z=prep.goal_z,
                         t_start=t_start,
                         t_track=t_start + (ctrl.settings.t_kick if kick.is_volts else 0.0),
                         t_final=traj.T_f, kick=kick, traj=traj, action=action)
        ctrl.start(traj, kick)
        return self.move

    # --------------------------------------------------------------- samples
    def step(self, ctrl, t: float, position: float, currents: np.ndarray, out, z_hat: float,
             cancel_requested: bool = False) -> Booked:
        """One controlled sample at plant time ``t`` (s), after ``ctrl.step`` gave ``out``:
        the measured ``position`` (m) and ``currents`` (n,) A, the estimate ``z_hat`` (m),
        ``cancel_requested`` (the action goal's client asked to cancel).

        Accumulates the figures, gives feedback every ``feedback_period_s`` (action moves)
        and ends the move: caught after a cancel (coils off at once), or switched off by the
        controller (settled, settle timeout, stopped). An ended topic move leaves the book;
        an ended action move stays (its figures go on) until :meth:`collect`.
        """
        m = self.move
        if m is None:
            return _NOTHING
        m.i2 += float(currents @ currents) * self.dt
        m.i_max = max(m.i_max, float(np.max(np.abs(currents))))
        m.mode = out.mode
        feedback = None
        # half a sample of slack: t is ns * 1e-9, so 5 ms of stamps can differ as 4.999999 ms
        if t - m.last_feedback >= self.feedback_period_s - 0.5 * self.dt and m.action:
            m.last_feedback = t
            feedback = Feedback(mode=out.mode, time=t - m.t_start, position=float(position),
                                reference=float(m.traj.at(max(t - m.t_track, 0.0))[0][0]))
        cancel = m.action and cancel_requested
        m.cancel_requested = m.cancel_requested or cancel
        if (cancel and ctrl.mode == "settle"
                and abs(z_hat - m.goal_z) <= ctrl.settings.settle_pos_tol
                and m.outcome is None):
            # canceled in flight: the catch is finished (tracking to the goal, held until the
            # mass is within settle_pos_tol of it), then the coils go off without the dwell
            ctrl.abort()
            m.z_final, m.t_end = z_hat, t
            m.outcome = f"canceled: caught, coils off at {t - m.t_start:.4f} s"
            return Booked(feedback, m.outcome)
        if not ctrl.busy and m.outcome is None:
            m.z_final, m.t_end = z_hat, t
            if not m.action:   # a goal from the topic: nobody collects the result
                self.move = None
            m.outcome = ("settled" if ctrl.settled else
                         "settle timeout" if ctrl.settle_timed_out else "stopped")
            return Booked(feedback, m.outcome)
        return _NOTHING if feedback is None else Booked(feedback)

    # ------------------------------------------------------ stopped from outside
    def end(self, reason: str) -> str | None:
        """The controller was stopped from outside (a watchdog zeroed the coils): the
        running move ends with ``reason`` (returned); None if none was running. An action
        move stays in the book until :meth:`collect`; a topic move leaves it (nobody collects
        its result, and a move left in the book would refuse every later goal)."""
        m = self.move
        if m is None or m.outcome is not None:
            return None
        m.outcome = reason
        if not m.action:
            self.move = None
        return reason

    def restart(self, reason: str) -> str | None:
        """A fresh controller core (coils off): the waiting topic goals are forgotten, a
        running move ends with ``reason`` (returned, else None) and a topic move leaves the
        book (an action move waits for :meth:`collect`)."""
        self.queue.clear()
        ended = self.end(reason)
        if self.move is not None and not self.move.action:
            self.move = None     # a topic move that had ended already
        return ended
