"""The move life cycle of the magnetic actuator without ROS (kickcatch_ros.magnetic.move).

The rules the controller node applies to MoveTo goals and MoveGoal topic messages: accept
or refuse, endpoints against the resting position, library or planner, the states of a
move, its feedback and result figures, a cancel while planning or in flight, and the
topic-goal queue with its drop reasons. A scripted controller pins the rules sample by
sample; the real MagneticController and plant fly one whole move in-process.
"""
import math
from types import SimpleNamespace

import numpy as np
import pytest
from test_controller import NOISE_OFF, make_plant, quintic

from kickcatch_ros.magnetic.controller import MagneticController
from kickcatch_ros.magnetic.equilibria import find_equilibria
from kickcatch_ros.magnetic.kick import NO_KICK, OPTIMISE_KICK, Kick
from kickcatch_ros.magnetic.move import (BUSY, GOAL_MAX_AGE_S, GOAL_QUEUE, REST, STATES,
                                         MoveBook, PlanRequest, plan_failure, same_position)

DT = 5e-4
DT_NS = 500_000
REST_INDEX = -1
U_MAX = 100.0


def kick_of(volts):
    """The wire spelling of a goal's kick (as kickcatch_ros.ros.convert.kick_from_goal)."""
    if math.isnan(volts):
        return OPTIMISE_KICK
    if volts == 0.0:
        return NO_KICK
    if 0.0 < volts <= U_MAX:
        return Kick.volts(volts)
    raise ValueError(f"kick_voltage {volts} V out of range")


class ScriptedController:
    """The parts of MagneticController a move reads and drives; each sample's mode is set
    by the test (``out``)."""

    def __init__(self, t_kick=1e-3, settle_pos_tol=10e-6):
        self.settings = SimpleNamespace(t_kick=t_kick, settle_pos_tol=settle_pos_tol)
        self.mode, self.pending = "rest", None
        self.settled = self.settle_timed_out = False
        self.started, self.aborts = [], 0

    @property
    def busy(self):
        return self.pending is not None or self.mode != "rest"

    def start(self, traj, kick):
        self.started.append((traj, kick))
        self.pending = (traj, kick)

    def abort(self):
        self.aborts += 1
        self.pending, self.mode = None, "rest"

    def out(self, mode, settled=False, timed_out=False):
        """One step's output in ``mode`` (the sequencer's state after it)."""
        self.pending, self.mode = None, mode
        self.settled, self.settle_timed_out = settled, timed_out
        return SimpleNamespace(mode=mode)


@pytest.fixture(scope="module")
def stable(setup1, forces1):
    return list(find_equilibria(setup1, forces1).stable_m)


@pytest.fixture(scope="module")
def traj01(setup1, forces1, stable):
    return quintic(setup1, forces1, stable[0], stable[1], 0.04)


def make_book(stable, library=None, **kw):
    return MoveBook(stable, {} if library is None else library, DT, kick_of,
                    rest_index=REST_INDEX, **kw)


def lib_of(stable, traj):
    return {(stable[0], stable[1]): traj}


# ------------------------------------------------------------------ accept / refuse
def test_accept_takes_the_slot_and_refuses_out_of_range_fields_and_a_second_goal(stable):
    book, ctrl = make_book(stable), ScriptedController()
    n = len(stable)
    assert book.accept(7, math.nan, ctrl) == f"goal index 7 out of range (REST or 0..{n - 1})"
    assert book.accept(-2, math.nan, ctrl) == f"goal index -2 out of range (REST or 0..{n - 1})"
    # the index is judged before the kick
    assert book.accept(7, -5.0, ctrl).startswith("goal index 7")
    assert book.accept(1, -5.0, ctrl) == "kick_voltage -5.0 V out of range"
    assert book.accept(1, math.inf, ctrl) == "kick_voltage inf V out of range"
    assert (book.rejected_goals, book.last_rejection) == (5, "kick_voltage inf V out of range")
    assert book.state == "idle" and not book.goal_active
    assert book.accept(REST_INDEX, 0.0, ctrl) == ""          # REST is a goal index
    assert book.goal_active and book.state == "planning"
    assert book.accept(1, math.nan, ctrl) == BUSY            # one goal at a time
    assert (book.rejected_goals, book.last_rejection) == (6, BUSY)
    book.goal_done()
    assert book.state == "idle" and book.accept(1, 50.0, ctrl) == ""
    book.goal_done()
    ctrl.start(None, NO_KICK)                                # the controller busy by itself
    assert book.refusal(1, math.nan, ctrl) == BUSY


def test_resting_position_and_endpoints(stable):
    book = make_book(stable, rest_tolerance_m=1e-4)
    assert book.resting_label(stable[0]) == stable[0]
    assert book.resting_label(stable[1] - 0.99e-4) == stable[1]
    assert book.resting_label(stable[1] + 1.01e-4) is None
    assert book.resting_label(0.0) == REST and book.resting_label(3.8e-3) is None
    assert book.endpoints(1, stable[0] + 5e-6) == (stable[0], stable[1], stable[1])
    assert book.endpoints(REST_INDEX, stable[1]) == (stable[1], REST, 0.0)
    assert book.endpoints(0, 0.0) == (REST, stable[0], stable[0])
    with pytest.raises(ValueError, match=r"^not at a resting position \(z = 3\.8000 mm\)$"):
        book.endpoints(1, 3.8e-3)
    with pytest.raises(ValueError, match="not at a resting position"):
        book.endpoints(1, math.nan)                          # before a valid estimate
    with pytest.raises(ValueError, match="^already at the goal$"):
        book.endpoints(1, stable[1])
    with pytest.raises(ValueError, match=r"goal index 5 out of range \(REST or 0..1\)"):
        book.endpoints(5, stable[0])


def test_library_or_planner_and_the_plan_request(stable, traj01):
    book = make_book(stable, lib_of(stable, traj01), n_sigma=6)
    prep = book.prepare(1, math.nan, stable[0])               # as planned: the library's
    assert prep.found[0] is traj01 and prep.found[1] == NO_KICK and prep.goal_z == stable[1]
    assert book.prepare(1, 0.0, stable[0]).found is not None  # no kick = the library's
    assert book.prepare(1, 50.0, stable[0]).found is None     # another kick: planned
    # heights match within 1 um (a library written with rounded keys)
    shifted = make_book(stable, {(stable[0] + 0.5e-6, stable[1]): traj01})
    assert shifted.prepare(1, math.nan, stable[0]).found is not None
    far = make_book(stable, {(stable[0] + 2e-6, stable[1]): traj01})
    assert far.prepare(1, math.nan, stable[0]).found is None
    assert same_position(REST, REST) and not same_position(REST, 0.0)
    # a kick is asked for only from the rest
    assert book.plan_request(book.prepare(1, 50.0, stable[0])) == PlanRequest(0, 1, 6, None)
    assert book.plan_request(book.prepare(1, 50.0, 0.0)) == PlanRequest(REST_INDEX, 1, 6,
                                                                        Kick.volts(50.0))
    assert book.plan_request(book.prepare(0, math.nan, 0.0)).kick == OPTIMISE_KICK
    assert book.plan_request(book.prepare(REST_INDEX, 0.0, stable[1])) == \
        PlanRequest(1, REST_INDEX, 6, None)
    assert plan_failure(None) == "planner: no answer"
    assert plan_failure(False, "Infeasible_Problem_Detected") == \
        "planner: Infeasible_Problem_Detected"
    assert plan_failure(True, "Solve_Succeeded") == ""


# ------------------------------------------------------------- an action move, scripted
def start_scripted(stable, traj, kick_voltage=math.nan, z0=None, **kw):
    book, ctrl = make_book(stable, lib_of(stable, traj), **kw), ScriptedController()
    assert book.accept(1, kick_voltage, ctrl) == ""
    prep = book.prepare(1, kick_voltage, stable[0] if z0 is None else z0)
    traj_, kick = prep.found
    move = book.start_action(ctrl, prep, traj_, kick, t_last=10.0)
    return book, ctrl, move


def test_an_action_move_books_figures_feedback_and_its_end(stable, traj01):
    book, ctrl, move = start_scripted(stable, traj01)
    assert ctrl.started == [(traj01, NO_KICK)] and book.state == "starting"
    assert move.t_start == 10.0 + DT and move.t_track == move.t_start   # no kick
    assert move.action and move.t_final == traj01.T_f
    cur = np.array([0.3, -0.4])
    fbs, t = [], move.t_start
    for k in range(30):
        t = move.t_start + k * DT
        b = book.step(ctrl, t, stable[0] + 1e-6, cur * (k + 1), ctrl.out("track"), stable[0])
        assert b.ended is None
        if b.feedback:
            fbs.append(b.feedback)
    assert book.state == "tracking"
    # one feedback per 5 ms of plant time, from the first sample
    assert [round(f.time / DT) for f in fbs] == [0, 10, 20]
    f = fbs[1]
    assert f.mode == "track" and f.position == stable[0] + 1e-6
    assert f.reference == float(traj01.at(f.time)[0][0])
    assert move.i2 == pytest.approx(sum(0.25 * (k + 1) ** 2 * DT for k in range(30)), rel=1e-12)
    assert move.i_max == pytest.approx(0.4 * 30)
    b = book.step(ctrl, t + DT, stable[1], np.zeros(2), ctrl.out("settle"), stable[1])
    assert b.ended is None and book.state == "settling"
    t_end = t + 2 * DT
    b = book.step(ctrl, t_end, stable[1], np.zeros(2), ctrl.out("rest", settled=True),
                  stable[1] + 2e-6)
    assert b.ended == "settled" and book.state == "off"
    assert book.refusal(0, math.nan, ctrl) == BUSY          # until its result is collected
    # the figures go on until the node collects the result (execute() resumes later)
    book.step(ctrl, t_end + DT, stable[1], np.array([1.0, 0.0]), ctrl.out("rest"), stable[1])
    assert book.step(ctrl, t_end + 2 * DT, stable[1], np.zeros(2), ctrl.out("rest"),
                     stable[1]).ended is None                # ended once
    i2 = move.i2
    res = book.collect(z_hat=0.0, t_last=99.0)
    assert book.move is None and book.state == "planning"
    assert res.success and res.message == "settled" and not res.canceled
    assert res.final_position == stable[1] + 2e-6
    assert res.final_error == pytest.approx(2e-6, abs=1e-15)
    assert res.end_time == t_end and res.settle_time == t_end - move.t_start
    assert res.current_integral == i2 and res.max_current == pytest.approx(12.0)
    assert res.t_final == traj01.T_f and res.kick == NO_KICK
    book.goal_done()
    assert book.state == "idle"


@pytest.mark.parametrize("settled, timed_out, outcome", [(False, True, "settle timeout"),
                                                          (False, False, "stopped")])
def test_a_move_that_does_not_settle_says_why(stable, traj01, settled, timed_out, outcome):
    book, ctrl, move = start_scripted(stable, traj01)
    book.step(ctrl, move.t_start, stable[0], np.zeros(2), ctrl.out("settle"), stable[0])
    b = book.step(ctrl, move.t_start + DT, stable[0], np.zeros(2),
                  ctrl.out("rest", settled, timed_out), stable[0] + 1e-4)
    assert b.ended == outcome
    res = book.collect(0.0, 0.0)
    assert not res.success and res.message == outcome and not res.canceled
    assert res.final_error == pytest.approx(1e-4 + stable[0] - stable[1])


def test_a_kick_delays_tracking_by_t_kick(stable, traj01):
    lib = {(REST, stable[0]): traj01}
    book, ctrl = make_book(stable, lib), ScriptedController(t_kick=2e-3)
    prep = book.prepare(0, 30.0, 0.0)           # not the library's (none): to be planned
    assert prep.found is None and prep.kick == Kick.volts(30.0)
    move = book.start_action(ctrl, prep, traj01, Kick.volts(30.0), t_last=1.0)
    assert move.t_start == 1.0 + DT and move.t_track == move.t_start + 2e-3
    b = book.step(ctrl, move.t_start, 0.0, np.zeros(2), ctrl.out("kick"), 0.0)
    assert book.state == "kicking" and b.feedback.reference == float(traj01.at(0.0)[0][0])


def test_feedback_keeps_its_period_at_epoch_stamps(stable, traj01):
    """Real-time stamps (ns since 1970) in float seconds differ from 5 ms by up to ~0.2 us:
    half a sample of slack keeps one feedback per 10 samples."""
    book, ctrl = make_book(stable, lib_of(stable, traj01)), ScriptedController()
    book.accept(1, math.nan, ctrl)
    prep = book.prepare(1, math.nan, stable[0])
    ns0 = 1_700_000_000_123_000_000
    move = book.start_action(ctrl, prep, *prep.found, t_last=(ns0 - DT_NS) * 1e-9)
    at = [k for k in range(200) if book.step(
        ctrl, (ns0 + k * DT_NS) * 1e-9, stable[0], np.zeros(2), ctrl.out("track"),
        stable[0]).feedback]
    assert at == list(range(0, 200, 10))


# -------------------------------------------------------------------- cancel
def test_cancel_while_planning_frees_the_slot_and_moves_nothing(stable, traj01):
    book, ctrl = make_book(stable, lib_of(stable, traj01)), ScriptedController()
    assert book.accept(REST_INDEX, math.nan, ctrl) == ""
    book.queue_topic_goal(0, 1, math.nan, last_ns=-1)
    due = book.start_due(ctrl, 0, stable[0])                 # a topic goal meanwhile: refused
    assert due.drop == "refused" and due.reason == BUSY
    book.goal_done()                                         # the node ends the canceled goal
    assert book.state == "idle" and book.move is None and ctrl.started == []
    assert book.accept(1, math.nan, ctrl) == ""              # the next goal is accepted


def test_cancel_in_flight_holds_until_caught_then_coils_off(stable, traj01):
    book, ctrl, move = start_scripted(stable, traj01, feedback_period_s=0.005)
    t = move.t_start
    book.step(ctrl, t, stable[0], np.zeros(2), ctrl.out("track"), stable[0], True)
    assert book.state == "catch-hold" and move.outcome is None and ctrl.aborts == 0
    # at the goal while still tracking: the path is finished first (the settle mode)
    b = book.step(ctrl, t, stable[1], np.zeros(2), ctrl.out("track"), stable[1], True)
    assert b.ended is None and ctrl.aborts == 0
    # in the settle mode but 11 um away: the catch is not finished
    b = book.step(ctrl, t + DT, stable[1], np.zeros(2), ctrl.out("settle"),
                  stable[1] + 11e-6, True)
    assert b.ended is None and ctrl.aborts == 0 and book.state == "catch-hold"
    # within settle_pos_tol (10 um): coils off at once, without the dwell
    b = book.step(ctrl, t + 2 * DT, stable[1], np.zeros(2), ctrl.out("settle"),
                  stable[1] - 9e-6, True)
    assert b.ended == "canceled: caught, coils off at 0.0010 s" and ctrl.aborts == 1
    assert not ctrl.busy and book.state == "off"
    res = book.collect(0.0, 0.0)
    assert res.canceled and not res.success and res.settle_time == pytest.approx(2 * DT)
    assert res.final_position == stable[1] - 9e-6


def test_no_cancel_means_the_settle_mode_is_left_to_the_controller(stable, traj01):
    book, ctrl, move = start_scripted(stable, traj01)
    b = book.step(ctrl, move.t_start, stable[1], np.zeros(2), ctrl.out("settle"), stable[1])
    assert b.ended is None and ctrl.aborts == 0 and ctrl.busy


# --------------------------------------------------------- stopped from outside
def test_a_watchdog_or_a_restart_ends_the_move_without_switch_off_figures(stable, traj01):
    book, ctrl, move = start_scripted(stable, traj01)
    book.step(ctrl, move.t_start, stable[0], np.zeros(2), ctrl.out("track"), stable[0])
    assert book.end("aborted: sensor data stale") == "aborted: sensor data stale"
    assert book.end("again") is None and book.restart("later") is None   # ended once
    assert book.move is move                                 # waits for collect
    res = book.collect(z_hat=4.0e-3, t_last=move.t_start + 7 * DT)
    assert res.message == "aborted: sensor data stale" and not res.success
    assert res.final_position == 4.0e-3 and res.end_time == move.t_start + 7 * DT
    assert res.settle_time == pytest.approx(7 * DT)
    assert book.end("x") is None and book.restart("x") is None   # nothing running


def test_a_restart_forgets_waiting_topic_goals_and_the_topic_move(stable, traj01):
    book, ctrl = make_book(stable, lib_of(stable, traj01)), ScriptedController()
    for ns in (0, 10 * DT_NS):
        book.queue_topic_goal(ns, 1, math.nan, last_ns=-1)
    assert book.start_due(ctrl, 0, stable[0]).move is not None
    assert book.restart("aborted: sensor stamps went backwards (plant restarted)") == \
        "aborted: sensor stamps went backwards (plant restarted)"
    assert book.move is None and book.queue == [] and book.state == "idle"


def test_a_watchdog_stop_of_a_topic_move_frees_the_book_for_the_next_goal(stable, traj01):
    """Nobody collects a topic move's result: stopped from outside, it leaves the book at
    once, and the next goal is not refused as 'a move is running'."""
    book, ctrl = make_book(stable, lib_of(stable, traj01)), ScriptedController()
    book.queue_topic_goal(0, 1, math.nan, last_ns=-1)
    assert book.start_due(ctrl, 0, stable[0]).move is not None
    assert book.end("aborted: sensor data stale") == "aborted: sensor data stale"
    assert book.move is None
    ctrl.abort()                # the node's watchdog switched the controller off too
    assert book.refusal(1, math.nan, ctrl) == ""


# ---------------------------------------------------------------- topic goals
def test_topic_goals_wait_in_order_of_start_time_and_the_latest_is_dropped(stable):
    book = make_book(stable)
    for ns, tag in ((5, 0.1), (3, 0.2), (9, 0.3), (3, 0.4)):   # tag: the order of arrival
        assert book.queue_topic_goal(ns * DT_NS, 1, tag, last_ns=-1) is None
    assert [(g.start_ns // DT_NS, g.kick_voltage) for g in book.queue] == \
        [(3, 0.2), (3, 0.4), (5, 0.1), (9, 0.3)]            # equal start_times: first come
    for ns in range(20, 20 + GOAL_QUEUE - 4):
        book.queue_topic_goal(ns * DT_NS, 1, 0.0, last_ns=-1)
    assert len(book.queue) == GOAL_QUEUE and book.rejected_goals == 0
    book.queue_topic_goal(1 * DT_NS, 1, 1.0, last_ns=-1)     # an early one still gets in
    assert len(book.queue) == GOAL_QUEUE and book.queue[0].start_ns == DT_NS
    assert book.queue[-1].start_ns == 24 * DT_NS             # 25 (the latest due) dropped
    assert (book.rejected_goals, book.last_rejection) == (
        1, f"goal topic: more than {GOAL_QUEUE} goals waiting")
    # a goal that arrives after its start_time starts with the next sample: how late
    assert book.queue_topic_goal(DT_NS, 1, 0.0, last_ns=4 * DT_NS) == pytest.approx(1.5e-3)
    assert book.queue_topic_goal(4 * DT_NS, 1, 0.0, last_ns=4 * DT_NS) is None


def test_a_topic_goal_starts_at_the_first_sample_at_or_after_its_start_time(stable, traj01):
    book, ctrl = make_book(stable, lib_of(stable, traj01)), ScriptedController()
    ns0 = 1_700_000_000_000_000_000                          # epoch stamps: ints compare exactly
    book.queue_topic_goal(ns0 + 100, 1, math.nan, last_ns=-1)
    assert book.start_due(ctrl, ns0, stable[0]) is None and len(book.queue) == 1
    due = book.start_due(ctrl, ns0 + DT_NS, stable[0])
    m = due.move
    assert due.drop == "" and book.queue == [] and ctrl.started == [(traj01, NO_KICK)]
    assert not m.action and m.t_start == (ns0 + DT_NS) * 1e-9 and m.t_track == m.t_start
    assert (m.start, m.goal, m.goal_z) == (stable[0], stable[1], stable[1])
    # no feedback for a topic move, and a cancel flag is not its business
    t = m.t_start
    b = book.step(ctrl, t, stable[0], np.ones(2), ctrl.out("settle"), stable[1], True)
    assert b.feedback is None and b.ended is None and ctrl.aborts == 0
    # it ends by itself and leaves the book at once: nobody collects a topic move
    b = book.step(ctrl, t + DT, stable[1], np.zeros(2), ctrl.out("rest", True), stable[1])
    assert b.ended == "settled" and book.move is None and book.state == "idle"
    assert book.rejected_goals == 0


def test_a_topic_goal_due_more_than_a_second_ago_is_dropped(stable, traj01):
    book, ctrl = make_book(stable, lib_of(stable, traj01)), ScriptedController()
    age_ns = round(GOAL_MAX_AGE_S * 1e9)
    book.queue_topic_goal(0, 1, math.nan, last_ns=-1)
    due = book.start_due(ctrl, 1_250_000_000, stable[0])
    assert (due.move, due.drop, due.reason) == (None, "late", "due 1.250 s ago")
    assert book.last_rejection == "goal topic: due 1.250 s ago" and book.queue == []
    book.queue_topic_goal(0, 1, math.nan, last_ns=-1)        # 1 ns over: dropped
    assert book.start_due(ctrl, age_ns + 1, stable[0]).drop == "late"
    assert ctrl.started == [] and book.rejected_goals == 2
    book.queue_topic_goal(0, 1, math.nan, last_ns=-1)        # exactly 1 s late: started
    assert book.start_due(ctrl, age_ns, stable[0]).move is not None
    assert book.rejected_goals == 2


def test_a_topic_goal_while_a_move_runs_is_dropped(stable, traj01):
    book, ctrl, move = start_scripted(stable, traj01)
    book.queue_topic_goal(0, 0, math.nan, last_ns=-1)
    due = book.start_due(ctrl, DT_NS, stable[1])
    assert (due.drop, due.reason, book.last_rejection) == ("refused", BUSY, BUSY)
    assert book.move is move and len(ctrl.started) == 1


@pytest.mark.parametrize("goal_index, kick_v, z_hat, drop, reason", [
    (7, math.nan, None, "refused", "goal index 7 out of range (REST or 0..1)"),
    (1, 500.0, None, "refused", "kick_voltage 500.0 V out of range"),
    (1, math.nan, 3.8e-3, "failed", "not at a resting position (z = 3.8000 mm)"),
    (0, math.nan, None, "failed", "already at the goal"),
    (REST_INDEX, math.nan, None, "failed", "no library entry for 0.0025086 -> rest"),
    (1, 20.0, None, "failed", "no library entry for 0.0025086 -> 0.0050671"),
])
def test_a_topic_goal_that_cannot_fly_is_dropped_with_its_reason(
        stable, traj01, goal_index, kick_v, z_hat, drop, reason):
    book, ctrl = make_book(stable, lib_of(stable, traj01)), ScriptedController()
    book.queue_topic_goal(0, goal_index, kick_v, last_ns=-1)
    due = book.start_due(ctrl, 0, stable[0] if z_hat is None else z_hat)
    assert (due.move, due.drop, due.reason) == (None, drop, reason)
    assert book.rejected_goals == 1 and ctrl.started == [] and book.state == "idle"
    assert book.last_rejection == (reason if drop == "refused" else f"goal topic: {reason}")


# ------------------------------------------------- one move with the real controller
def test_a_whole_move_with_the_real_controller_and_plant(setup1, forces1, stable, traj01):
    """0 -> 1 as the node flies it: rest for 0.2 s, the goal accepted and taken from the
    library, then once per sample start_due -> controller step -> book.step, until the end;
    the result's figures recomputed from the samples."""
    plant = make_plant(setup1, forces1, initial_state="equilibrium0", **NOISE_OFF)
    ctrl = MagneticController(setup1, forces1, DT)
    book = make_book(stable, lib_of(stable, traj01))
    z_hat, ns = math.nan, 0

    def sample():
        nonlocal z_hat, ns
        m = plant.measure()
        ns = round(m.t * 1e9)
        assert book.start_due(ctrl, ns, z_hat) is None
        out = ctrl.step(ns * 1e-9, m.position, m.currents)
        z_hat = out.diagnostics.get("z_hat", z_hat)
        plant.command_coils(out.u_coil)
        b = book.step(ctrl, ns * 1e-9, m.position, m.currents, out, z_hat)
        plant.advance()
        return m, out, b

    for _ in range(400):
        sample()
    assert book.accept(1, math.nan, ctrl) == ""
    prep = book.prepare(1, math.nan, z_hat)
    move = book.start_action(ctrl, prep, *prep.found, t_last=ns * 1e-9)
    states, fbs, i2, i_max, ended = [], [], 0.0, 0.0, None
    for _ in range(2000):
        m, out, b = sample()
        i2 += float(np.sum(m.currents ** 2)) * DT
        i_max = max(i_max, float(np.max(np.abs(m.currents))))
        states.append(book.state)
        if b.feedback:
            fbs.append(b.feedback)
        if b.ended:
            ended, t_end, z_end = b.ended, ns * 1e-9, z_hat
            break
    assert ended == "settled"
    assert [s for k, s in enumerate(states) if k == 0 or s != states[k - 1]] == \
        ["tracking", "settling", "off"]
    assert fbs[0].time == pytest.approx(0.0, abs=1e-12)
    assert all(abs(b.time - a.time - 0.005) < 1e-6 for a, b in zip(fbs, fbs[1:]))
    modes = [f.mode for f in fbs]
    assert modes[0] == "track" and "settle" in modes and modes[-1] in ("settle", "rest")
    res = book.collect(z_hat=math.nan, t_last=math.nan)
    book.goal_done()
    assert res.success and res.message == "settled" and book.state == "idle"
    assert res.end_time == t_end and res.final_position == z_end
    assert res.settle_time == pytest.approx(traj01.T_f + ctrl.settings.settle_dwell, abs=0.02)
    assert res.current_integral == pytest.approx(i2, rel=1e-12)
    assert res.max_current == i_max
    assert abs(res.final_error) < 10e-6 and abs(plant.x[0] - stable[1]) < 20e-6
    assert not ctrl.busy


def test_states_are_the_documented_ones():
    assert STATES == ("idle", "planning", "starting", "kicking", "tracking", "settling",
                      "catch-hold", "off")
