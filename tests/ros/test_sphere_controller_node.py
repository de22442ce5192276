"""The sphere_controller node as an OS process, against the plant node or a test publisher.

Three graph starts: (1) lock-step, discrete plant with the real primitive table and a 12 deg
mismatch, the controller with a reference parameter: the kicks equal those of
``run_in_process`` with the same settings; then the reference topic and the services on the
same graph. (2) The controller alone, fed by this test: stale measurements. (3) Lock-step with
the full-fidelity plant.

DDS discovery of a process takes up to ~2 s here, so every wait is a generous wait_until on
what the test receives; the controller is started before the plant, and the plant holds
sample 0 until the first answer, so the probe has met the controller before the first kick.
"""
import json
import math
import os
import time

import numpy as np
import pytest

import rclpy  # ROS is no option here: a missing rclpy fails the suite
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import Vector3, Vector3Stamped  # noqa: E402
from kickcatch_interfaces.msg import (BeamVoltageCommand, PulseProgram, SphereKick,  # noqa: E402
                                      SphereReference)
from kickcatch_interfaces.srv import SaveControllerState, SetControllerMode  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from ros_helpers import DEEP, Spinner, wait_until  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from kickcatch_ros import actuators  # noqa: E402
from kickcatch_ros.launch import Graph, node_args  # noqa: E402
from kickcatch_ros.ros import sphere_plant_node  # noqa: E402
from kickcatch_ros.ros.convert import from_msg_time, to_msg_time  # noqa: E402
from kickcatch_ros.ros.qos import STREAM as QOS  # noqa: E402
from kickcatch_ros.ros.sphere_controller_node import (KICK_TOPIC, PARAM_FILES,  # noqa: E402
                                                      REFERENCE_QOS, REFERENCE_TOPIC)
from kickcatch_ros.ros.sphere_plant_node import TOPICS  # noqa: E402
from kickcatch_ros.settings import PARAMS_DIR, load_params  # noqa: E402
from kickcatch_ros.sphere.action_control import (IDEAL_SIGMA, ActionControlSettings,  # noqa: E402
                                                 SphereActionController)
from kickcatch_ros.sphere.kick_loop import (KickLoop, LoopSettings, Reference,  # noqa: E402
                                            run_in_process)
from kickcatch_ros.sphere.params import from_flat as sphere_from_flat  # noqa: E402
from kickcatch_ros.sphere.plant import SpherePlant, SpherePlantSettings  # noqa: E402

pytestmark = pytest.mark.ros

SEED = 7
REF0 = [0.01, 0.02, 0.9997]
PHI_MIN = math.radians(0.05)
DIAG = "sphere_controller: loop"
# A lost handshake (no answer within this wall time) lets the plant step without the
# controller's program: generous, so a loaded machine does not change the run.
LOCKSTEP = {"lockstep.handshake_timeout_s": 3.0}


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def vec(v: Vector3) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def fmt(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(repr(float(x)) for x in v) + "]"
    return repr(v) if isinstance(v, float) else str(v)


def overrides(params: dict) -> list[str]:
    return [f"{k}:={fmt(v)}" for k, v in params.items()]


def has_line(node, needle) -> bool:
    return any(needle in line for line in list(node.lines))


def count_lines(node, needle) -> int:
    return sum(needle in line for line in list(node.lines))


def start_nodes(g: Graph, params: dict, which=("sphere_controller", "plant_simulator"),
                lockstep=True, before_plant=None):
    """Start nodes of the 'sphere' graph as start_graph does, in the order of ``which``.

    ``before_plant()`` (a readiness check) runs before the plant is started.
    """
    sphere = actuators.get("sphere")
    started = {}
    for name in which:
        node = sphere.node(name)
        if node.plant and before_plant is not None:
            before_plant()
        ov = [*node.fixed, *overrides(params)]
        ov.append(f"clock_mode:={'lockstep' if lockstep else 'realtime'}" if node.plant
                  else f"use_sim_time:={'true' if lockstep else 'false'}")
        started[name] = g.start(node.name, node.executable,
                                node_args("sphere", node.params, g.env, (), ov))
    return started


def in_process(params: dict, duration_s: float):
    """run_in_process with the nodes' parameter files plus ``params``; also the rest decisions."""
    plant_flat = load_params([PARAMS_DIR / f for f in sphere_plant_node.PARAM_FILES],
                             "plant_simulator") | params
    plant_flat = {k: v for k, v in plant_flat.items() if k.startswith("sphere.")}
    ctrl_flat = load_params([PARAMS_DIR / f for f in PARAM_FILES], "sphere_controller") | params
    plant = SpherePlant(sphere_from_flat(plant_flat), SpherePlantSettings.from_flat(plant_flat))
    ctrl = SphereActionController(ActionControlSettings.from_flat(ctrl_flat))
    loop = KickLoop(ctrl, LoopSettings.from_flat(ctrl_flat), Reference(ctrl_flat["reference"]))
    rests = []
    step = loop.step

    def recorded(t_ns, n):
        out = step(t_ns, n)
        if out.decision is not None and not out.decision.kick:
            rests.append((t_ns, out.decision))
        return out

    loop.step = recorded
    out = run_in_process(plant, loop, duration_s=duration_s)
    return out, rests, ctrl_flat


class Probe:
    """The test's node: records kicks, programs, answers, diagnostics; publishes references."""

    def __init__(self, ctx, name, publish_normals=False):
        self.node = n = rclpy.create_node(name, context=ctx)
        self.kicks, self.programs, self.answers, self.diag = [], [], [], []
        self.clock_ns = None
        n.create_subscription(SphereKick, KICK_TOPIC, self.kicks.append, DEEP)
        n.create_subscription(PulseProgram, TOPICS["pulse_cmd"], self.programs.append, DEEP)
        n.create_subscription(BeamVoltageCommand, TOPICS["beam_cmd"], self.answers.append, DEEP)
        n.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, DEEP)
        n.create_subscription(Clock, "/clock", self.on_clock,
                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.ref_pub = n.create_publisher(SphereReference, REFERENCE_TOPIC, REFERENCE_QOS)
        self.normal_pub = (n.create_publisher(Vector3Stamped, TOPICS["normal"], QOS)
                           if publish_normals else None)
        self.save = n.create_client(SaveControllerState, "sphere_controller/save_state")
        self.reset = n.create_client(Trigger, "sphere_controller/reset_state")
        self.mode = n.create_client(SetControllerMode, "sphere_controller/set_mode")
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(n)
        self.spinner = Spinner(self.ex)

    def on_clock(self, msg):
        self.clock_ns = from_msg_time(msg.clock)

    def close(self):
        self.spinner.stop()
        self.node.destroy_node()

    def call(self, client, request, timeout=30.0):
        assert client.wait_for_service(timeout_sec=timeout), client.srv_name
        fut = client.call_async(request)
        assert wait_until(fut.done, timeout), f"no answer from {client.srv_name}"
        return fut.result()

    def publish_reference(self, normals, t=(), start_ns=0):
        msg = SphereReference(start_time=to_msg_time(start_ns), t=[float(x) for x in t],
                              normal=[Vector3(x=float(a), y=float(b), z=float(c))
                                      for a, b, c in normals])
        msg.header.stamp = to_msg_time(self.clock_ns or 0)
        self.ref_pub.publish(msg)

    def statuses(self, name=DIAG):
        return [s for arr in list(self.diag) for s in arr.status if s.name == name]

    def kicks_after(self, i, kick=None):
        return [m for m in self.kicks[i:] if kick is None or m.kick == kick]


@pytest.fixture(scope="module")
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    if ctx.ok():
        rclpy.shutdown(context=ctx)


@pytest.fixture(scope="module")
def table():
    from kickcatch_ros.sphere.control_experiments import control_table
    from kickcatch_ros.sphere.params import load_sphere
    return str(control_table(load_sphere(), "setpoint"))


def discrete_params(table):
    # stale_timeout_s: under sim time the node's wall-clock watchdog only reports (the rest
    # window is kept, so kicks never depend on wall time); 2 s keeps its warning out of the log
    # on a loaded machine, which the key test checks.
    return {"sphere.fidelity": "discrete", "sphere.primitives_file": table,
            "sphere.mismatch.direction_deg": 12.0, "sphere.seed": SEED, "reference": REF0,
            "stale_timeout_s": 2.0, **LOCKSTEP}


@pytest.fixture(scope="class")
def discrete_graph(context, table, tmp_path_factory):
    """Lock-step graph: discrete plant (table, seed, 12 deg mismatch), controller with REF0
    (its ~/save_state confined to ``g.state_dir``)."""
    probe = Probe(context, "sphere_probe")
    g = Graph(dict(os.environ), echo=False)
    g.state_dir = tmp_path_factory.mktemp("state")
    try:
        def ready():
            assert wait_until(lambda: probe.node.count_publishers(KICK_TOPIC) >= 1
                              and probe.ref_pub.get_subscription_count() >= 1, 60.0), \
                nodes["sphere_controller"].lines[-10:]
        nodes = {}
        nodes.update(start_nodes(g, {**discrete_params(table), "state_dir": str(g.state_dir)},
                                 which=("sphere_controller",)))
        ready()
        nodes.update(start_nodes(g, discrete_params(table), which=("plant_simulator",)))
        yield g, nodes, probe
    finally:
        g.stop()
        probe.close()


def d_index(reports, t_ns):
    """Kicks decided before plant time t_ns (the index of a rest message)."""
    return sum(round(r.t_decision * 1e9) < t_ns for r in reports)


def on_segment(xy, a, b, tol=1e-9):
    """xy (2,) on the segment a -> b (2,) each."""
    d = b - a
    s = float((xy - a) @ d / (d @ d))
    return -tol <= s <= 1 + tol and np.linalg.norm(a + s * d - xy) < tol


class TestDiscreteGraph:
    """One lock-step graph (discrete plant) for the equivalence, reference and service tests."""

    def test_lockstep_graph_kicks_like_run_in_process(self, discrete_graph, table):
        """THE equivalence: same (action, intensity, decision time), phi_after to 1e-9, same rests."""
        g, nodes, probe = discrete_graph
        out, rests, _ = in_process(discrete_params(table), duration_s=1.0)
        want = out["reports"]
        assert out["rejected"] == [] and 6 <= len(want) <= 10 and rests   # kicks, then rest
        # every message the node sends, in order: per sample the outcome first, then a rest decision
        events = sorted([(round(r.t_settled * 1e9), 0, r) for r in want]
                        + [(t, 1, d) for t, d in rests], key=lambda e: e[:2])
        ctl, plant = nodes["sphere_controller"], nodes["plant_simulator"]
        assert wait_until(lambda: len(probe.kicks) >= len(events), 120.0), \
            (len(probe.kicks), ctl.lines[-10:], plant.lines[-10:])
        got = probe.kicks[:len(events)]
        lost = [ln for ln in plant.lines if "lost command" in ln]   # would explain a mismatch
        assert [(m.kick, from_msg_time(m.header.stamp)) for m in got] == \
            [(kind == 0, t) for t, kind, _ in events], lost
        kicks = [m for m in got if m.kick]
        assert [m.index for m in kicks] == list(range(1, len(want) + 1))
        for m, r in zip(kicks, want):
            d = r.decision
            assert (m.action, m.intensity, from_msg_time(m.decision_time)) == \
                (d.action, d.u_k, round(r.t_decision * 1e9)), m.index
            assert abs(m.phi_after - r.phi_after) < 1e-9, (m.index, m.phi_after, r.phi_after)
            assert abs(m.psi_achieved - r.psi_achieved) < 1e-9
            assert m.phi == pytest.approx(d.phi, abs=1e-12)
            assert m.psi_predicted == pytest.approx(d.psi_pred, abs=1e-12)
            assert np.allclose(vec(m.normal_after)[:2], r.n1, atol=1e-12)
            assert m.kick and m.mode == "extended" and m.learned and not m.timed_out
            assert not m.reference_clamped and np.allclose(vec(m.reference), unit(REF0), atol=1e-12)
        assert kicks[-1].phi_after < PHI_MIN < kicks[0].phi_after
        for m, (t, d) in zip([m for m in got if not m.kick], rests):      # the rest decisions
            assert from_msg_time(m.decision_time) == t
            assert m.action == d.action and m.phi == pytest.approx(d.phi, abs=1e-12)
            assert m.phi <= PHI_MIN and math.isnan(m.phi_after) and m.index == d_index(want, t)
        assert not has_line(plant, "rejected") and not has_line(ctl, "refused")
        assert not has_line(plant, "lost command") and not has_line(ctl, "no measurement for")

    def test_reference_topic_constant_clamped_time_varying_and_invalid(self, discrete_graph):
        g, nodes, probe = discrete_graph
        ctl = nodes["sphere_controller"]
        assert wait_until(lambda: probe.kicks_after(0, kick=False) and probe.clock_ns, 120.0)

        # a constant reference after the start: the decisions use it, and the sphere rests there
        a = unit([0.03, -0.02, 1.0])
        i0 = len(probe.kicks)
        probe.publish_reference([a])
        assert wait_until(lambda: any(not m.kick and np.allclose(vec(m.reference), a, atol=1e-12)
                                      for m in probe.kicks_after(i0)), 120.0), ctl.lines[-10:]
        new = probe.kicks_after(i0)
        assert len(probe.kicks_after(i0, kick=True)) >= 2
        assert has_line(ctl, "reference: constant")
        first = next(k for k, m in enumerate(new) if np.allclose(vec(m.reference), a, atol=1e-12))
        assert all(np.allclose(vec(m.reference), a, atol=1e-12) for m in new[first + 1:])
        rest = [m for m in new if not m.kick][-1]
        assert rest.phi <= PHI_MIN

        # beyond the 40 deg workspace: clamped onto the cone, in its direction, with a warning
        far = [math.sin(math.radians(50.0)), 0.0, math.cos(math.radians(50.0))]
        i1 = len(probe.kicks)
        probe.publish_reference([far])
        assert wait_until(lambda: len(probe.kicks_after(i1, kick=True)) >= 2
                          and all(m.reference_clamped for m in probe.kicks_after(i1, kick=True)[1:]),
                          120.0), ctl.lines[-10:]
        clamped = [m for m in probe.kicks_after(i1, kick=True) if m.reference_clamped]
        assert clamped
        for m in clamped:
            r = vec(m.reference)
            assert math.degrees(math.acos(r[2])) == pytest.approx(40.0, abs=1e-9)
            assert r[0] > 0.0 and abs(r[1]) < 1e-12
        assert wait_until(lambda: has_line(ctl, "clamped"), 30.0)
        assert any("WARN" in ln and "clamped" in ln for ln in ctl.lines)

        # a time-varying reference (piecewise linear from now), then three invalid ones: rejected
        # with an error, and the decisions go on using the time-varying one
        b0, b1 = unit([-0.01, 0.01, 1.0]), unit([-0.04, 0.05, 1.0])
        start = probe.clock_ns
        probe.publish_reference([b0, b1], t=[0.0, 30.0], start_ns=start)
        i2 = len(probe.kicks)

        def follows_b(m):
            return not m.reference_clamped and on_segment(vec(m.reference)[:2], b0[:2], b1[:2])

        assert wait_until(lambda: sum(follows_b(m) for m in probe.kicks_after(i2)) >= 2, 120.0)
        assert has_line(ctl, "reference: 2 points")
        # (one at a time: the latched topic keeps only the last sample, depth 1)
        for j, bad in enumerate(([[b0, b1], [0.0, 0.0], start],          # not increasing
                                 [[[0.0, 0.1, -1.0]], (), 0],             # downwards
                                 [[b0, b1], [0.0], start])):              # 1 time, 2 normals
            time.sleep(1.1)      # refusals are logged at most once a second
            probe.publish_reference(*bad)
            assert wait_until(lambda: count_lines(ctl, "reference rejected") > j, 30.0), \
                ctl.lines[-10:]
        assert any("ERROR" in ln and "reference rejected" in ln and "increase strictly" in ln
                   for ln in ctl.lines)
        assert any("reference rejected" in ln and "upwards" in ln for ln in ctl.lines)
        i3 = len(probe.kicks)
        assert wait_until(lambda: len(probe.kicks_after(i3)) >= 3, 120.0), ctl.lines[-10:]
        after = probe.kicks_after(i3)
        assert all(follows_b(m) for m in after)
        refs = {tuple(np.round(vec(m.reference), 12)) for m in probe.kicks_after(i2)}
        assert len(refs) >= 3                                 # it moves: interpolated in time
        assert ctl.proc.poll() is None

    def test_services_mode_save_and_reset(self, discrete_graph, tmp_path):
        g, nodes, probe = discrete_graph
        ctl = nodes["sphere_controller"]
        assert wait_until(lambda: len(probe.kicks) >= 2, 120.0)

        res = probe.call(probe.mode, SetControllerMode.Request(mode="fancy"))
        assert not res.success and "fancy" in res.message
        res = probe.call(probe.mode, SetControllerMode.Request(mode="basic"))
        assert res.success, res.message
        i0 = len(probe.kicks)
        probe.publish_reference([unit([0.02, 0.03, 1.0])])

        def basic_kicks():
            """Kicks from the first basic one on (before it: at most the running kick's outcome)."""
            ks = probe.kicks_after(i0, kick=True)
            first = next((j for j, m in enumerate(ks) if m.mode == "basic"), None)
            return [] if first is None else ks[first:]

        assert wait_until(lambda: len(basic_kicks()) >= 3, 120.0), ctl.lines[-10:]
        ks = probe.kicks_after(i0, kick=True)
        assert ks.index(basic_kicks()[0]) <= 1
        assert all(m.mode == "basic" and m.intensity == 1.0 and not m.learned for m in basic_kicks())
        assert all(abs(m.sigma - IDEAL_SIGMA[m.action]) < 1e-12 for m in basic_kicks())  # fixed sigma
        assert wait_until(lambda: any(dict((kv.key, kv.value) for kv in s.values).get("mode")
                                      == "basic" for s in probe.statuses()), 30.0)

        # save: a JSON state the controller loads, holding what the extended runs learned
        # (basic mode learns nothing, so the state stays put while the sphere keeps kicking)
        ctrl_flat = load_params([PARAMS_DIR / f for f in PARAM_FILES], "sphere_controller")
        fresh = SphereActionController(ActionControlSettings.from_flat(ctrl_flat))
        state_dir = g.state_dir
        path = state_dir / "sub" / "state.json"
        res = probe.call(probe.save, SaveControllerState.Request(path="sub/state.json"))
        assert res.success and res.path == str(path.resolve()), res.message
        state = json.loads(path.read_text())
        c = SphereActionController(ActionControlSettings.from_flat(ctrl_flat))
        c.load(path)
        assert np.allclose(c.sigma, state["sigma_rad"]) and np.allclose(c.bias, state["bias_rad"])
        assert sum(state["kicks_learned"]) >= 6
        assert np.max(np.abs(c.sigma - fresh.sigma)) > math.radians(1.0)
        # no path and no state_file parameter: refused
        res = probe.call(probe.save, SaveControllerState.Request(path=""))
        assert not res.success and "state_file" in res.message

        res = probe.call(probe.reset, Trigger.Request())
        assert res.success, res.message
        res = probe.call(probe.save, SaveControllerState.Request(path="reset.json"))
        assert res.success
        assert json.loads((state_dir / "reset.json").read_text()) == json.loads(
            json.dumps(fresh.state_dict()))
        # a client on the network writes nothing outside state_dir, and nothing but JSON
        outside = tmp_path / "outside.json"
        for bad in (str(outside), "../outside.json", "sub/../../outside.json", "state.txt",
                    "sub", ""):
            res = probe.call(probe.save, SaveControllerState.Request(path=bad))
            assert not res.success and res.message, bad
        assert not outside.exists()
        assert sorted(p.name for p in state_dir.rglob("*")) == ["reset.json", "state.json", "sub"]

        res = probe.call(probe.mode, SetControllerMode.Request(mode="extended"))
        assert res.success, res.message
        i1 = len(probe.kicks)
        assert wait_until(lambda: any(m.mode == "extended" for m in probe.kicks_after(i1)), 120.0)
        assert ctl.proc.poll() is None


def test_stale_measurements_stop_the_kicks_and_report_error(context):
    """The controller alone, fed by this test (stamps 1 ms apart, one per answer)."""
    probe = Probe(context, "normal_source", publish_normals=True)
    rng = np.random.default_rng(3)
    hold_ns = 0.9 * LoopSettings.from_flat().hold_s * 1e9
    try:
        with Graph(dict(os.environ), echo=False) as g:
            ctl = start_nodes(g, {"reference": REF0, "stale_timeout_s": 1.0},
                              which=("sphere_controller",), lockstep=False)["sphere_controller"]
            assert wait_until(lambda: probe.normal_pub.get_subscription_count() >= 1
                              and probe.node.count_publishers(TOPICS["beam_cmd"]) >= 1
                              and probe.node.count_publishers(TOPICS["pulse_cmd"]) >= 1
                              and probe.statuses(), 60.0), ctl.lines[-10:]
            assert probe.statuses()[-1].level == DiagnosticStatus.WARN   # waiting for data

            def sample(k):
                """Publish a resting normal stamped k ms; wait for its 0 V answer."""
                n = unit(np.array([0.0, 0.0, 1.0]) + 1e-4 * rng.standard_normal(3))
                msg = Vector3Stamped(vector=Vector3(x=n[0], y=n[1], z=n[2]))
                msg.header.stamp = to_msg_time(k * 1_000_000)
                probe.normal_pub.publish(msg)
                assert wait_until(lambda: probe.answers and from_msg_time(
                    probe.answers[-1].header.stamp) == k * 1_000_000, 10.0), k

            # a decision on the first full rest window, then the (nil) kick's outcome; stop
            # while the next rest window is half full
            k = 0
            while not probe.programs:
                sample(k)
                k += 1
                assert k < 100
            p1 = from_msg_time(probe.programs[0].start_time)
            assert hold_ns <= p1 <= hold_ns / 0.9 + 1e6
            stop_at = (p1 + 60_000_000 + 10_000_000) // 1_000_000
            while k <= stop_at:
                sample(k)
                k += 1
            assert len(probe.programs) == 1
            assert all(list(a.voltage) == [0.0] * 4 for a in probe.answers)
            n_answers = len(probe.answers)
            stamps = sorted({from_msg_time(a.header.stamp) for a in probe.answers})
            assert stamps == [j * 1_000_000 for j in range(k)]        # one answer per sample

            # the publisher stops: ERROR (stale), no program, no answer
            n_diag = len(probe.statuses())
            assert wait_until(lambda: any(s.level == DiagnosticStatus.ERROR
                                          for s in probe.statuses()[n_diag:]), 30.0)
            err = [s for s in probe.statuses()[n_diag:] if s.level == DiagnosticStatus.ERROR]
            assert "stale" in err[0].message
            assert wait_until(lambda: has_line(ctl, "no measurement for"), 10.0)
            n_err = len(probe.statuses())
            assert wait_until(lambda: len(probe.statuses()) >= n_err + 3, 30.0)  # still ERROR
            assert probe.statuses()[-1].level == DiagnosticStatus.ERROR
            assert len(probe.programs) == 1 and len(probe.answers) == n_answers

            # resume: the diagnostic recovers before the next kick, which needs a fresh window
            resume = k
            n_diag = len(probe.statuses())
            sample(k)
            k += 1
            assert wait_until(lambda: any(s.level in (DiagnosticStatus.OK, DiagnosticStatus.WARN)
                                          for s in probe.statuses()[n_diag:]), 30.0)
            assert len(probe.programs) == 1
            assert wait_until(lambda: has_line(ctl, "measurements back"), 10.0)
            while len(probe.programs) < 2:
                sample(k)
                k += 1
                assert k < resume + 100
            p2 = from_msg_time(probe.programs[1].start_time)
            assert p2 >= resume * 1_000_000 + hold_ns      # without the interrupt: p1 + 78 ms
            assert p2 > p1 + (60 + 18) * 1_000_000

            # the stamp spacing, against the contract's 1 kHz: 3 samples missing are counted,
            # then a step of 1.5 ms is off the grid (a rig at another rate)
            def loop_values():
                st = probe.statuses()
                return {kv.key: kv.value for kv in st[-1].values} if st else {}
            assert loop_values()["missed_samples"] == "0" and loop_values()["off_grid"] == "0"
            sample(k + 3)
            k += 4
            assert wait_until(lambda: loop_values()["missed_samples"] == "3", 10.0)
            msg = Vector3Stamped(vector=Vector3(x=0.0, y=0.0, z=1.0))
            msg.header.stamp = to_msg_time(k * 1_000_000 + 500_000)
            probe.normal_pub.publish(msg)
            assert wait_until(lambda: loop_values()["off_grid"] == "1", 10.0)
            assert wait_until(lambda: has_line(ctl, "not a multiple of 1.0000 ms"), 10.0)
            assert loop_values()["missed_samples"] == "3"
            assert ctl.proc.poll() is None
    finally:
        probe.close()


def test_full_fidelity_lockstep_graph(context):
    """The 28-state plant (~0.4 s CPU per kick): two kicks that come to rest in time."""
    probe = Probe(context, "full_probe")
    try:
        with Graph(dict(os.environ), echo=False) as g:
            params = {"sphere.fidelity": "full", "sphere.seed": SEED, "reference": REF0, **LOCKSTEP}
            nodes = {}

            def ready():
                assert wait_until(lambda: probe.node.count_publishers(KICK_TOPIC) >= 1, 60.0)

            nodes.update(start_nodes(g, params, before_plant=ready))
            ctl, plant = nodes["sphere_controller"], nodes["plant_simulator"]
            assert wait_until(lambda: len(probe.kicks_after(0, kick=True)) >= 2, 300.0), \
                (ctl.lines[-10:], plant.lines[-10:])
            kicks = probe.kicks_after(0, kick=True)[:2]
            assert [m.index for m in kicks] == [1, 2]
            assert all(not m.timed_out and m.learned and m.mode == "extended" for m in kicks)
            assert all(math.isfinite(m.phi_after) and m.psi_achieved > math.radians(0.1)
                       for m in kicks)
            assert kicks[1].phi_after < kicks[0].phi < math.radians(2.0)
            assert has_line(plant, "sphere (full)")
            assert not has_line(plant, "rejected") and not has_line(plant, "safe state")
    finally:
        probe.close()


def test_save_path_stays_inside_state_dir(tmp_path):
    """~/save_state's rule, without the graph: state_file for an empty request, a relative
    .json path inside state_dir (or state_file's directory), nothing else."""
    from kickcatch_ros.ros.sphere_controller_node import save_path
    (tmp_path / "link").symlink_to("/")
    assert save_path("", str(tmp_path / "s.json"), "") == tmp_path / "s.json"
    assert save_path("a/b.json", "", str(tmp_path)) == (tmp_path / "a" / "b.json").resolve()
    assert save_path("b.json", str(tmp_path / "s.json"), "") == (tmp_path / "b.json").resolve()
    for bad, dir_ in (("", ""), ("b.json", ""), ("/etc/b.json", str(tmp_path)),
                      ("../b.json", str(tmp_path)), ("link/etc/b.json", str(tmp_path)),
                      ("b.yaml", str(tmp_path)), (".json", str(tmp_path))):
        with pytest.raises(ValueError):
            save_path(bad, "", dir_)
