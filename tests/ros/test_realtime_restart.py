"""Real-time process faults: a restarted plant, followed by the controller, and a killed
controller, caught by the plant's watchdog (a module of its own: the lock-step graphs of
test_move_lifecycle.py and test_magnetic_graph.py use the same topics while they run).

Real time at the defaults, as `kickcatch launch` starts the nodes: plant_simulator and
magnetic_controller (with a one-entry library) in their own processes, an rclpy operator.
"""
import os
import signal
from contextlib import contextmanager

import pytest

import rclpy
from action_msgs.msg import GoalStatus
from rclpy.experimental import EventsExecutor
from ros_helpers import Spinner, wait_until
from test_move_lifecycle import Operator, library_0_to_1, node, reset_to, result_of

from kickcatch_ros.launch import Graph, node_args

pytestmark = pytest.mark.ros


@contextmanager
def realtime_graph(lib):
    """plant_simulator (real time, at the 2.5 mm well) and magnetic_controller (library
    ``lib``) as `kickcatch launch` starts them, and an Operator spinning; yields
    (graph, operator, the plant's arguments) once the controller answers samples."""
    env = dict(os.environ)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    g = Graph(env, echo=False)
    op = None
    plant_args = node_args("magnetic", "plant_simulator.yaml", env,
                           overrides=["clock_mode:=realtime", "initial_state:=equilibrium0"])
    try:
        g.start("plant", "plant_simulator", plant_args)
        g.start("controller", "magnetic_controller", node_args(
            "magnetic", "magnetic_controller.yaml", env, overrides=[f"library_file:={lib}"]))
        op = Operator(ctx)
        ex = EventsExecutor(context=ctx)
        ex.add_node(op.node)
        op.spin = Spinner(ex)
        assert op.client.wait_for_server(timeout_sec=60.0)
        assert wait_until(lambda: int(op.loop_values().get("steps", 0)) > 2000, 120.0), \
            [n.lines[-5:] for n in g.nodes]
        yield g, op, plant_args
    finally:
        if op is not None and op.spin is not None:
            op.spin.stop()
        g.stop()
        ctx.shutdown()


def test_a_restarted_realtime_plant_is_followed_and_the_next_move_succeeds(
        tmp_path_factory, setup1, forces1):
    """Real time at the defaults (as `kickcatch launch` starts them): the plant dies
    (SIGKILL) and a new one starts; its stamps are wall time, so they jump ahead by the
    downtime instead of going back. The controller reports stale data (coils off), then
    restarts its core from the new plant's first sample (`resyncs`) instead of predicting
    over seconds of missed samples, and the next move succeeds."""
    lib, stable = library_0_to_1(tmp_path_factory, setup1, forces1)
    with realtime_graph(lib) as (g, op, plant_args):
        before = int(op.loop_values().get("resyncs", 0))
        os.killpg(node(g, "plant").proc.pid, signal.SIGKILL)
        node(g, "plant").proc.wait(10)
        assert wait_until(lambda: any(s.level == s.ERROR for a in op.diag[-5:] for s in a.status
                                      if s.name == "magnetic_controller: loop"), 10.0), \
            [(s.name, s.level, s.message) for a in op.diag[-5:] for s in a.status]
        g.start("plant", "plant_simulator", plant_args)
        # (>=: a natural stall over stale_timeout_s of a loaded machine resyncs too)
        assert wait_until(lambda: int(op.loop_values().get("resyncs", 0)) >= before + 1, 60.0), \
            node(g, "controller").lines[-10:]
        n = int(op.loop_values().get("steps", 0))
        assert wait_until(lambda: int(op.loop_values().get("steps", 0)) > n + 2000, 60.0)
        assert any("jumped" in ln for ln in node(g, "controller").lines)
        # the restarted core follows the new plant: its estimate is on the truth
        z_hat = float(op.loop_values()["z_hat_m"])
        assert abs(z_hat - op.truth[-1].position) < 20e-6, (z_hat, op.truth[-1].position)
        # a move succeeds; an attempt may abort only for a natural stall of this 2-core
        # machine over stale_timeout_s (issue 10), then the plant is reset and it tries again
        reasons = []
        for _ in range(3):
            handle = op.send(1)
            assert handle.accepted
            res = result_of(op, handle, 120.0)
            if res.status == GoalStatus.STATUS_SUCCEEDED:
                break
            assert "gap" in res.result.message or "stale" in res.result.message, \
                res.result.message
            reasons.append(res.result.message)
            reset_to(op, 0)
        assert res.status == GoalStatus.STATUS_SUCCEEDED, reasons
        assert abs(res.result.final_position - stable[1]) < 20e-6
        print("real-time restart: attempts aborted by natural stalls:", reasons)


def watchdog_trips(op) -> int:
    """The plant's count of watchdog trips, from its newest commands diagnostic."""
    st = [s for a in op.diag for s in a.status if s.name == "plant_simulator: commands"]
    return int({kv.key: kv.value for kv in st[-1].values}.get("watchdog_trips", 0)) if st else 0


def test_killing_the_realtime_controller_mid_move_leaves_the_watchdog_to_zero_the_coils(
        tmp_path_factory, setup1, forces1):
    """Real time at the defaults: SIGKILL the controller while it drives the coils. The
    plant applies nothing stale, its watchdog (cmd_timeout_s, wall time) sets 0 V with a
    trip on /diagnostics, the currents decay and the plant keeps publishing at 0 V."""
    lib, _ = library_0_to_1(tmp_path_factory, setup1, forces1)
    with realtime_graph(lib) as (g, op, _):
        def driven():
            return op.truth and max(map(abs, op.truth[-1].coil_voltage)) > 0.5
        # a move drives the coils; an attempt may abort only for a natural stall of this
        # 2-core machine (issue 10): then the plant is reset and it tries again
        for _ in range(3):
            handle = op.send(1)
            assert handle.accepted
            if wait_until(driven, 10.0):
                break
            result_of(op, handle, 60.0)
            reset_to(op, 0)
        assert driven(), "no move drove the coils"
        trips = watchdog_trips(op)
        os.killpg(node(g, "controller").proc.pid, signal.SIGKILL)
        node(g, "controller").proc.wait(10)
        assert wait_until(lambda: watchdog_trips(op) > trips, 10.0)
        assert wait_until(lambda: max(map(abs, op.truth[-1].current)) < 1e-6, 5.0)
        n0 = len(op.truth)
        assert wait_until(lambda: len(op.truth) > n0 + 100, 10.0)   # the plant runs on, safely
        assert all(list(m.coil_voltage) == [0.0, 0.0] for m in op.truth[n0:])
        assert node(g, "plant").proc.poll() is None
