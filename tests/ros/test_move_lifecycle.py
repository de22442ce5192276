"""The MoveTo life cycle through the graph: cancel, one goal at a time, planner failures.

One lock-step graph of processes (plant_simulator, trajectory_planner, magnetic_controller
with a library for 0 -> 1) serves the tests, in this order: a cancel in flight finishes the
catch and ends CANCELED; a cancel while planning ends the goal at once with nothing moved; a
second goal while the first plans is refused; a killed planner aborts the goal after
``planner_timeout_s`` and a restarted planner serves the next one; a plant stalled mid-flight
aborts nothing; a killed and restarted plant is followed; goal fields out of range are
refused. The planner is held mid-plan with SIGSTOP, so "while planning" is certain.
"""
import math
import os
import signal
import time

import pytest

import rclpy
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray
from kickcatch_interfaces.action import MoveTo
from kickcatch_interfaces.msg import MagneticState
from kickcatch_interfaces.srv import PlanTrajectory, ResetPlant
from rclpy.action import ActionClient
from rclpy.experimental import EventsExecutor
from ros_helpers import DEEP, Spinner, wait_until
from test_controller import quintic

from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.launch import Graph, node_args
from kickcatch_ros.magnetic.equilibria import find_equilibria
from kickcatch_ros.magnetic.kick import NO_KICK
from kickcatch_ros.magnetic.library import save_library
from kickcatch_ros.magnetic.planner import PlanResult

pytestmark = pytest.mark.ros
# the timeout under test (the default, 120 s, would make the test wait two minutes)
PLANT_OVERRIDES = ["clock_mode:=lockstep", "initial_state:=equilibrium0"]
PLANNER_TIMEOUT_S = 15.0   # > one plan on a loaded 2-core machine (3-6 s)


class Operator:
    """Test-side node: MoveTo client, reset client, ground truth and diagnostics."""

    def __init__(self, ctx):
        self.spin = None      # the Spinner: every action call goes through Spinner.call
        self.node = n = rclpy.create_node("operator", context=ctx)
        self.client = ActionClient(n, MoveTo, TOPICS["move_to"])
        self.reset = n.create_client(ResetPlant, TOPICS["reset"])
        self.plan = n.create_client(PlanTrajectory, TOPICS["plan"])
        self.truth, self.diag, self.feedback = [], [], []
        n.create_subscription(MagneticState, TOPICS["truth"], self.truth.append, DEEP)
        n.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, DEEP)

    def send(self, goal_index, kick_voltage=math.nan):
        """The goal handle once the server answered (accepted or not)."""
        fut = self.spin.call(self.client.send_goal_async,
                             MoveTo.Goal(goal_index=goal_index, kick_voltage=kick_voltage),
                             feedback_callback=self.feedback.append)
        assert wait_until(fut.done, 30.0)
        return fut.result()

    def loop_values(self):
        st = [s for a in self.diag for s in a.status if s.name == "magnetic_controller: loop"]
        return {kv.key: kv.value for kv in st[-1].values} if st else {}


def result_of(op, handle, timeout):
    fut = op.spin.call(handle.get_result_async)
    assert wait_until(fut.done, timeout)
    return fut.result()


def library_0_to_1(tmp_path_factory, setup1, forces1):
    """A library holding one quintic 0 -> 1 (no planner needed); returns (path, stable)."""
    stable = find_equilibria(setup1, forces1).stable_m
    traj = quintic(setup1, forces1, stable[0], stable[1], 0.04)
    lib = tmp_path_factory.mktemp("lib") / "library.npz"
    save_library(lib, {(stable[0], stable[1]): PlanResult(True, "test", traj, traj.T_f, 0.0,
                                                           NO_KICK, 0.0, 0.0, 0)}, "setup1")
    return lib, stable


@pytest.fixture(scope="module")
def graph(tmp_path_factory, setup1, forces1):
    lib, stable = library_0_to_1(tmp_path_factory, setup1, forces1)
    env = dict(os.environ)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    g = Graph(env, echo=False)
    spin = None
    try:
        g.start("plant", "plant_simulator", node_args("magnetic", "plant_simulator.yaml", env,
                                                      overrides=PLANT_OVERRIDES))
        g.start("planner", "trajectory_planner", planner_args(env))
        g.start("controller", "magnetic_controller", node_args(
            "magnetic", "magnetic_controller.yaml", env, overrides=[
                "use_sim_time:=true", f"library_file:={lib}",
                f"planner_timeout_s:={PLANNER_TIMEOUT_S}"]))
        op = Operator(ctx)
        ex = EventsExecutor(context=ctx)
        ex.add_node(op.node)
        spin = op.spin = Spinner(ex)
        assert op.client.wait_for_server(timeout_sec=60.0)
        assert op.plan.wait_for_service(timeout_sec=60.0)
        assert wait_until(lambda: int(op.loop_values().get("steps", 0)) > 100, 120.0), \
            [n.lines[-5:] for n in g.nodes]
        yield g, op, stable
    finally:
        if spin is not None:
            spin.stop()
        g.stop()
        ctx.shutdown()


def planner_args(env):
    return node_args("magnetic", "trajectory_planner.yaml", env)


def planner_answers(op, timeout):
    """True once a plan request from the operator is answered (a refusal counts)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        fut = op.plan.call_async(PlanTrajectory.Request(start_index=99, goal_index=99))
        if wait_until(fut.done, 2.0):
            return True
        op.plan.remove_pending_request(fut)
    return False


def node(g, name):
    return next(n for n in reversed(g.nodes) if n.name == name)


def reset_to(op, index):
    fut = op.reset.call_async(ResetPlant.Request(mode=ResetPlant.Request.EQUILIBRIUM,
                                                 equilibrium_index=index))
    assert wait_until(lambda: fut.done() and fut.result().success, 30.0)
    n = int(op.loop_values().get("steps", 0))
    assert wait_until(lambda: int(op.loop_values().get("steps", 0)) > n + 400, 60.0)  # observer


def test_cancel_in_flight_finishes_the_catch_then_coils_off(graph):
    g, op, stable = graph
    op.feedback.clear()
    box = {}

    def on_feedback(msg):
        """The cancel goes out from the first kick/track feedback, in the spinning thread:
        a lock-step move is over in ~0.1 s of wall time, too soon for a poll of this test."""
        op.feedback.append(msg)
        if "handle" in box and "cancel" not in box and msg.feedback.mode in ("kick", "track"):
            box["cancel"] = box["handle"].cancel_goal_async()
    fut = op.spin.call(op.client.send_goal_async,
                       MoveTo.Goal(goal_index=1, kick_voltage=math.nan),
                       feedback_callback=on_feedback)
    assert wait_until(fut.done, 30.0)
    handle = box["handle"] = fut.result()
    assert handle.accepted
    assert wait_until(lambda: "cancel" in box, 60.0), [f.feedback.mode for f in op.feedback]
    cancel = box["cancel"]
    res = result_of(op, handle, 60.0)
    assert wait_until(cancel.done, 10.0) and len(cancel.result().goals_canceling) == 1, \
        (cancel.result(), res.result.message)
    assert res.status == GoalStatus.STATUS_CANCELED, res.result.message
    assert res.result.message.startswith("canceled: caught"), res.result.message
    # caught at the goal, not dropped: the mass rests in the upper well with the coils off
    n = len(op.truth)
    assert wait_until(lambda: len(op.truth) > n + 200, 30.0)
    assert abs(op.truth[-1].position - stable[1]) < 20e-6
    assert op.truth[-1].coil_voltage.tolist() == [0.0, 0.0]
    assert res.result.settle_time == pytest.approx(res.result.t_final, abs=2e-3)


def test_cancel_while_planning_ends_the_goal_at_once_and_a_second_goal_is_refused(graph):
    g, op, stable = graph
    reset_to(op, 0)
    planner = node(g, "planner")
    os.killpg(planner.proc.pid, signal.SIGSTOP)          # held mid-plan
    try:
        first = op.send(MoveTo.Goal.REST)                # not in the library: it is planned
        assert first.accepted
        time.sleep(0.5)
        second = op.send(1)                              # in the library, but one at a time
        assert not second.accepted
        assert wait_until(lambda: "one goal at a time" in op.loop_values().get(
            "last_rejection", ""), 10.0)
        t0 = time.monotonic()
        op.spin.call(first.cancel_goal_async)
        res = result_of(op, first, 10.0)
        assert time.monotonic() - t0 < 2.0
        assert res.status == GoalStatus.STATUS_CANCELED
        assert "before the move started" in res.result.message
    finally:
        os.killpg(planner.proc.pid, signal.SIGCONT)
    # nothing moved: the mass is still in the lower well, the coils are off
    assert abs(op.truth[-1].position - stable[0]) < 20e-6
    assert op.truth[-1].coil_voltage.tolist() == [0.0, 0.0]
    # and the next goal is accepted (the slot is free again) and succeeds
    handle = op.send(1)
    assert handle.accepted
    assert result_of(op, handle, 120.0).status == GoalStatus.STATUS_SUCCEEDED


def test_a_killed_planner_aborts_the_goal_and_a_restarted_one_serves_the_next(graph):
    g, op, stable = graph
    reset_to(op, 0)
    planner = node(g, "planner")
    os.killpg(planner.proc.pid, signal.SIGSTOP)          # the request reaches a stopped planner
    handle = op.send(MoveTo.Goal.REST)
    assert handle.accepted
    time.sleep(0.5)
    os.killpg(planner.proc.pid, signal.SIGKILL)          # ... and it dies mid-plan
    t0 = time.monotonic()
    res = result_of(op, handle, PLANNER_TIMEOUT_S + 30.0)
    assert res.status == GoalStatus.STATUS_ABORTED
    assert "planner" in res.result.message, res.result.message
    assert time.monotonic() - t0 < PLANNER_TIMEOUT_S + 5.0
    new = g.start("planner", "trajectory_planner", planner_args(g.env))
    # the dead planner stays in the DDS graph for its lease (20 s), so "service ready" says
    # nothing: wait until the new one answers a plan itself, then for the controller to meet it
    assert wait_until(lambda: any("resting positions" in ln for ln in new.lines), 60.0), new.lines
    assert planner_answers(op, 60.0)
    time.sleep(1.0)
    handle = op.send(MoveTo.Goal.REST)
    assert handle.accepted
    res = result_of(op, handle, 180.0)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    assert abs(res.result.final_position) < 20e-6


def test_a_stalled_lockstep_plant_pauses_the_move_and_aborts_nothing(graph):
    """Lock-step: plant time stops with a stalled plant (SIGSTOP 0.3 s mid-flight), so the
    controller only reports it; the move goes on and succeeds (it used to abort with the
    coils off mid-flight)."""
    g, op, stable = graph
    reset_to(op, 0)
    plant = node(g, "plant")
    op.feedback.clear()
    handle = op.send(1)
    assert handle.accepted
    assert wait_until(lambda: any(f.feedback.mode == "track" for f in op.feedback), 60.0)
    os.killpg(plant.proc.pid, signal.SIGSTOP)
    time.sleep(0.3)
    os.killpg(plant.proc.pid, signal.SIGCONT)
    res = result_of(op, handle, 120.0)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    assert abs(res.result.final_error) < 20e-6
    ctl = node(g, "controller")
    assert any("plant time is paused" in ln for ln in ctl.lines), ctl.lines[-10:]


def test_a_killed_and_restarted_plant_is_followed_and_the_next_move_succeeds(graph):
    """Lock-step: the plant dies (SIGKILL) and a new one starts at t = 0, its stamps below
    the controller's last answered one; the controller restarts its core and answers the new
    plant (it used to ignore it as old and deadlock), and the next move succeeds."""
    g, op, stable = graph
    old = node(g, "plant")
    before = int(op.loop_values().get("resyncs", 0))
    os.killpg(old.proc.pid, signal.SIGKILL)
    old.proc.wait(10)
    g.start("plant", "plant_simulator", node_args("magnetic", "plant_simulator.yaml", g.env,
                                                  overrides=PLANT_OVERRIDES))
    assert wait_until(lambda: int(op.loop_values().get("resyncs", 0)) > before, 60.0), \
        node(g, "controller").lines[-10:]
    n = int(op.loop_values().get("steps", 0))
    assert wait_until(lambda: int(op.loop_values().get("steps", 0)) > n + 400, 60.0)
    op.feedback.clear()
    handle = op.send(1)
    assert handle.accepted
    res = result_of(op, handle, 120.0)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    assert abs(res.result.final_position - stable[1]) < 20e-6
    check_feedback([f.feedback for f in op.feedback if f.goal_id == handle.goal_id],
                   res.result, stable)


def check_feedback(fb, result, stable):
    """MoveTo feedback of one successful move 0 -> 1: every feedback_period_s (5 ms) of plant
    time, in order, through tracking to settling; measured position and reference on the
    planned path, ending at the goal."""
    assert len(fb) >= 0.8 * result.settle_time / 0.005, (len(fb), result.settle_time)
    t = [f.time for f in fb]
    assert all(b > a for a, b in zip(t, t[1:])) and t[-1] <= result.settle_time + 1e-9
    gaps = sorted({round(b - a, 6) for a, b in zip(t, t[1:])})
    assert all(abs(b - a - 0.005) < 1e-6 for a, b in zip(t, t[1:])), gaps   # one per 5 ms
    modes = [f.mode for f in fb]
    assert "track" in modes and modes[-1] in ("settle", "rest")
    assert modes.index("track") < len(modes) - 1 - modes[::-1].index("track") or modes.count("track") == 1
    lo, hi = min(stable[0], stable[1]) - 0.5e-3, max(stable[0], stable[1]) + 0.5e-3
    assert all(lo <= f.position <= hi and lo <= f.reference <= hi for f in fb)
    track = [f for f in fb if f.mode == "track"]
    assert max(abs(f.position - f.reference) for f in track) < 100e-6   # measured on the plan
    assert abs(fb[-1].reference - stable[1]) < 1e-9 and abs(fb[-1].position - stable[1]) < 20e-6


@pytest.mark.parametrize("goal_index, kick", [(1, -5.0), (1, math.inf), (1, 101.0),
                                              (7, math.nan), (-2, math.nan)])
def test_goal_fields_out_of_range_are_refused(graph, goal_index, kick):
    g, op, _ = graph
    n = int(op.loop_values().get("rejected_goals", 0))
    assert not op.send(goal_index, kick).accepted
    assert wait_until(lambda: int(op.loop_values().get("rejected_goals", 0)) > n, 10.0)
    assert all(node(g, name).proc.poll() is None for name in ("plant", "controller"))
