"""The magnetic graph across processes: plant_simulator and magnetic_controller over DDS.

One lock-step graph (noise off, so that the graph and the in-process run must agree
exactly; the plant's handshake timeout at its default, so that a stalled process loses no
command) serves two tests, in this order: fuzzed messages crash nothing and put no NaN on
any topic; one transition through the graph equals the same core in-process. (A killed
controller and the watchdog: test_realtime_restart.py, in real time. Fuzzed sensor
messages stamped as samples, which reach the controller's NaN checks: test_fuzz_graph.py.)
"""
import math
import os

import numpy as np
import pytest

import rclpy  # ROS is no option here: a missing rclpy fails the suite
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from kickcatch_interfaces.action import MoveTo  # noqa: E402
from kickcatch_interfaces.msg import (CoilCurrents, CoilVoltageCommand, MagneticState,  # noqa: E402
                                      PiezoKickCommand, ProofMassPosition)
from rclpy.action import ActionClient  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from ros_helpers import DEEP, Spinner, wait_until  # noqa: E402
from test_controller import quintic  # noqa: E402

from kickcatch_ros.launch import Graph, node_args  # noqa: E402
from kickcatch_ros.magnetic.closed_loop import run_transition  # noqa: E402
from kickcatch_ros.magnetic.controller import ControllerSettings, MagneticController  # noqa: E402
from kickcatch_ros.magnetic.equilibria import find_equilibria  # noqa: E402
from kickcatch_ros.magnetic.kick import NO_KICK  # noqa: E402
from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings  # noqa: E402
from kickcatch_ros.magnetic.library import save_library  # noqa: E402
from kickcatch_ros.magnetic.planner import PlanResult  # noqa: E402
from kickcatch_ros.contract import MAGNETIC as TOPICS  # noqa: E402
from kickcatch_ros.ros.qos import STREAM as QOS  # noqa: E402
from kickcatch_ros.settings import PARAMS_DIR, load_params  # noqa: E402

pytestmark = pytest.mark.ros
QUIET = {"sensors.position_noise_m": 0.0, "sensors.position_resolution_m": 0.0,
         "sensors.current_noise_a": 0.0, "sensors.current_resolution_a": 0.0,
         "kick.scatter_rel": 0.0}


class Probe:
    """Test-side node: action client, fuzzer and recorder of every graph topic."""

    def __init__(self, ctx):
        self.node = n = rclpy.create_node("probe", context=ctx)
        self.client = ActionClient(n, MoveTo, "magnetic/move_to")
        self.msgs = {k: [] for k in ("pos", "cur", "cmd", "truth", "kick", "diag")}
        for key, typ, topic in (("pos", ProofMassPosition, TOPICS["position"]),
                                ("cur", CoilCurrents, TOPICS["currents"]),
                                ("cmd", CoilVoltageCommand, TOPICS["coil_cmd"]),
                                ("truth", MagneticState, TOPICS["truth"]),
                                ("kick", PiezoKickCommand, TOPICS["kick_cmd"]),
                                ("diag", DiagnosticArray, "/diagnostics")):
            n.create_subscription(typ, topic, self.msgs[key].append, DEEP)
        self.fuzz_cmd = n.create_publisher(CoilVoltageCommand, TOPICS["coil_cmd"], QOS)
        self.fuzz_kick = n.create_publisher(PiezoKickCommand, TOPICS["kick_cmd"], QOS)
        self.fuzz_pos = n.create_publisher(ProofMassPosition, TOPICS["position"], QOS)
        self.fuzz_cur = n.create_publisher(CoilCurrents, TOPICS["currents"], QOS)

    def statuses(self, name):
        return [s for a in self.msgs["diag"] for s in a.status if s.name == name]


@pytest.fixture(scope="module")
def graph(tmp_path_factory, setup1, forces1):
    """plant (lock-step, quiet sensors, at the 2.5 mm equilibrium) + controller with a library."""
    stable = find_equilibria(setup1, forces1).stable_m
    traj = quintic(setup1, forces1, stable[0], stable[1], 0.04)
    lib = tmp_path_factory.mktemp("lib") / "library.npz"
    save_library(lib, {(stable[0], stable[1]): PlanResult(True, "test", traj, traj.T_f, 0.0,
                                                           NO_KICK, 0.0, 0.0, 0)}, "setup1")
    env = dict(os.environ)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    g = Graph(env, echo=False)
    plant_p = [f"{k}:={v}" for k, v in QUIET.items()] + [
        "clock_mode:=lockstep", "initial_state:=equilibrium0"]
    g.start("plant", "plant_simulator", node_args("magnetic", "plant_simulator.yaml", env,
                                                  overrides=plant_p))
    g.start("controller", "magnetic_controller", node_args(
        "magnetic", "magnetic_controller.yaml", env,
        overrides=["use_sim_time:=true", f"library_file:={lib}"]))
    probe = Probe(ctx)
    ex = EventsExecutor(context=ctx)
    ex.add_node(probe.node)
    spin = Spinner(ex)
    assert wait_until(lambda: len(probe.msgs["cmd"]) > 50, 120.0), [n.lines[-5:] for n in g.nodes]
    yield g, probe, traj, stable
    spin.stop()
    g.stop()
    ctx.shutdown()


def stamped(msgs):
    return [m for m in msgs if m.header.stamp.sec or m.header.stamp.nanosec]


def finite(msgs, *fields):
    return all(np.all(np.isfinite(np.asarray(getattr(m, f), dtype=float))) for m in msgs
               for f in fields)


def test_fuzzed_messages_crash_no_node_and_no_nan_is_published(graph):
    g, probe, _, _ = graph
    # DDS discovery takes up to ~2 s here: publish only once the graph has matched the fuzzers
    fuzzers = (probe.fuzz_cmd, probe.fuzz_kick, probe.fuzz_pos, probe.fuzz_cur)
    assert wait_until(lambda: all(p.get_subscription_count() > 0 for p in fuzzers), 30.0)
    n_before = len(probe.msgs["cmd"])

    def fuzz_once():
        for v in ([math.nan, 0.0], [math.inf, -math.inf], [1.0], [1e300, -1e300], [0.0] * 7, []):
            probe.fuzz_cmd.publish(CoilVoltageCommand(voltage=v))
        for kick in (PiezoKickCommand(shape=0, peak_voltage=math.nan, tau1=1e-4, tau2=2.5e-3),
                     PiezoKickCommand(shape=0, peak_voltage=50.0, tau1=0.0, tau2=-1.0),
                     PiezoKickCommand(shape=1, samples=[math.nan] * 3, sample_period=1e-4),
                     PiezoKickCommand(shape=1, samples=[1.0], sample_period=0.0),
                     PiezoKickCommand(shape=9)):
            probe.fuzz_kick.publish(kick)
        for pos in (math.nan, math.inf, -1e300, 1e300):
            probe.fuzz_pos.publish(ProofMassPosition(position=pos))
        for cur in ([math.nan, 0.0], [1.0], [1e300, 1e300, 1e300]):
            probe.fuzz_cur.publish(CoilCurrents(current=cur))

    def counts():
        st = probe.statuses("plant_simulator: commands")
        return {kv.key: int(kv.value) for kv in st[-1].values} if st else {}

    def refused_enough():
        c = counts()
        return (c.get("rejected_nonfinite", 0) >= 2 and c.get("rejected_length", 0) >= 3
                and c.get("kicks_rejected", 0) >= 4)

    # the publisher may count a subscriber that has not matched it yet (discovery is per
    # side), so the first batch can be dropped: send again until the plant has seen one
    for _ in range(15):
        fuzz_once()
        if wait_until(refused_enough, 2.0):
            break
    assert wait_until(lambda: len(probe.msgs["cmd"]) > n_before + 400, 60.0)
    assert all(n.proc.poll() is None for n in g.nodes)               # nobody crashed
    # the fuzz went out unstamped (t = 0); every graph message after sample 0 is stamped
    assert finite(stamped(probe.msgs["cmd"]), "voltage")
    assert finite(stamped(probe.msgs["pos"]), "position")
    assert finite(stamped(probe.msgs["cur"]), "current")
    assert finite(probe.msgs["truth"], "position", "velocity", "current", "coil_voltage")
    # the plant counted what it refused
    assert refused_enough(), counts()
    # the mass still rests in its well and the coils are off
    assert abs(probe.msgs["truth"][-1].position - graph[3][0]) < 1e-6
    assert probe.msgs["truth"][-1].coil_voltage.tolist() == [0.0, 0.0]


def test_one_transition_through_the_graph_equals_the_core_in_process(graph, setup1, forces1):
    g, probe, traj, stable = graph
    fut = probe.client.send_goal_async(MoveTo.Goal(goal_index=1, kick_voltage=math.nan))
    assert wait_until(lambda: fut.done(), 30.0)
    handle = fut.result()
    assert handle.accepted
    res_f = handle.get_result_async()
    assert wait_until(lambda: res_f.done(), 120.0)
    res = res_f.result().result
    assert res.success, res.message
    # the same core, in one process: plant and controller with the same settings
    flat = load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")
    flat.update(QUIET, initial_state="equilibrium0")
    plant = MagneticPlant(setup1, forces1, PlantSettings.from_flat(flat))
    ctrl_flat = load_params([PARAMS_DIR / "magnetic_controller.yaml"], "magnetic_controller")
    ctrl = MagneticController(setup1, forces1, plant.dt, ControllerSettings.from_flat(ctrl_flat))
    for _ in range(2000):  # the controller node had been running at rest before the goal
        m = plant.measure()
        plant.command_coils(ctrl.step(m.t, m.position, m.currents).u_coil)
        plant.advance()
    r = run_transition(plant, ctrl, traj, NO_KICK, t_max=1.0, hold_after=0.02)
    k_off = int(np.searchsorted(r.t, r.t[0] + r.settle_time - 1e-9))   # the switch-off sample
    # Bound: noise off and a time-invariant plant at rest before the move, so the only
    # difference is the controller's history before the goal (1 s in-process, however long the
    # graph ran), which leaves the observer's bias estimate a little apart: measured 2-26 nm
    # and 1e-5 relative; asserted 0.1 µm and 1e-3 (the tour's tolerance is 20 µm).
    assert res.final_position == pytest.approx(r.z_hat[k_off], abs=1e-7)
    assert res.current_integral == pytest.approx(r.energy_i2, rel=1e-3)
    assert res.max_current == pytest.approx(r.max_abs_i, rel=1e-3)
    assert res.settle_time == pytest.approx(r.settle_time, abs=1e-9)
    assert abs(res.final_error) < 2e-6 and r.coils_off
