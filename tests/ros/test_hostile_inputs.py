"""Hostile inputs at the process boundary: each is refused with a reason, counted, and
kills nothing. A real-time plant (as `kickcatch launch` starts it) and a planner, at their
defaults otherwise, in their own processes;
the probe is a separate rclpy node. Then every node's bad start parameter: one line, exit 2.
"""
import math
import os
import signal
import subprocess
import time

import pytest

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from kickcatch_interfaces.msg import MagneticState, PiezoKickCommand
from kickcatch_interfaces.srv import PlanTrajectory, ResetPlant
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.experimental import EventsExecutor
from ros_helpers import DEEP, Spinner, wait_until

from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.launch import Graph, executable, node_args, start_graph
from kickcatch_ros.ros.convert import to_msg_time
from kickcatch_ros.ros.qos import STREAM as QOS

pytestmark = pytest.mark.ros
DOUBLE_EXP = PiezoKickCommand.SHAPE_DOUBLE_EXPONENTIAL


class Probe:
    def __init__(self, ctx):
        self.node = n = rclpy.create_node("hostile_probe", context=ctx)
        self.kick = n.create_publisher(PiezoKickCommand, TOPICS["kick_cmd"], QOS)
        self.reset = n.create_client(ResetPlant, TOPICS["reset"])
        self.plan = n.create_client(PlanTrajectory, TOPICS["plan"])
        self.params = n.create_client(SetParameters, "/plant_simulator/set_parameters")
        self.truth, self.diag = [], []
        n.create_subscription(MagneticState, TOPICS["truth"], self.truth.append, DEEP)
        n.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, DEEP)

    def counts(self):
        st = [s for a in self.diag for s in a.status if s.name == "plant_simulator: commands"]
        return {kv.key: int(kv.value) for kv in st[-1].values} if st else {}

    def call(self, client, request, timeout=30.0):
        fut = client.call_async(request)
        assert wait_until(fut.done, timeout)
        return fut.result()


@pytest.fixture(scope="module")
def rig():
    env = dict(os.environ)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    g = Graph(env, echo=False)
    spin = None
    try:
        g.start("plant", "plant_simulator", node_args("magnetic", "plant_simulator.yaml", env,
                                                      overrides=["clock_mode:=realtime"]))
        g.start("planner", "trajectory_planner", node_args("magnetic", "trajectory_planner.yaml", env))
        probe = Probe(ctx)
        ex = EventsExecutor(context=ctx)
        ex.add_node(probe.node)
        spin = Spinner(ex)
        assert probe.reset.wait_for_service(timeout_sec=60.0)
        assert probe.plan.wait_for_service(timeout_sec=60.0)
        assert wait_until(lambda: probe.kick.get_subscription_count() > 0 and probe.truth, 60.0)
        yield g, probe
    finally:
        if spin is not None:
            spin.stop()
        g.stop()
        ctx.shutdown()


def alive(g):
    return all(n.proc.poll() is None for n in g.nodes)


def plant_now(probe):
    t = probe.truth[-1].header.stamp
    return t.sec * 1_000_000_000 + t.nanosec


def send_kicks(probe, kicks):
    """Publish ``kicks`` until the plant has counted them all as rejected (a publisher may
    count a subscriber that has not matched it yet, and the first ones are dropped)."""
    for _ in range(10):
        before = probe.counts().get("kicks_rejected", 0)
        for k in kicks:
            probe.kick.publish(k)
        if wait_until(lambda: probe.counts().get("kicks_rejected", 0) >= before + len(kicks), 3.0):
            return
    raise AssertionError(probe.counts())


def test_kicks_with_bad_time_constants_or_far_future_starts_are_refused(rig):
    g, probe = rig
    accepted = probe.counts().get("kicks_accepted", 0)
    far = to_msg_time(plant_now(probe) + 3600 * 10**9)
    kicks = [PiezoKickCommand(shape=DOUBLE_EXP, peak_voltage=50.0, tau1=1e-320, tau2=2.5e-3),
             PiezoKickCommand(shape=DOUBLE_EXP, peak_voltage=50.0, tau1=1e-300, tau2=2.5e-3),
             PiezoKickCommand(shape=DOUBLE_EXP, peak_voltage=50.0, tau1=2.5e-3, tau2=2.5e-3 + 1e-18),
             PiezoKickCommand(shape=DOUBLE_EXP, peak_voltage=50.0, tau1=1e-4, tau2=1e300),
             PiezoKickCommand(shape=DOUBLE_EXP, peak_voltage=50.0, tau1=1e-4, tau2=2.5e-3,
                              start_time=far),
             PiezoKickCommand(shape=PiezoKickCommand.SHAPE_SAMPLES, samples=[10.0] * 10,
                              sample_period=1e-320),
             PiezoKickCommand(shape=PiezoKickCommand.SHAPE_SAMPLES, samples=[10.0] * 200_000,
                              sample_period=1e-6)]
    send_kicks(probe, kicks)
    time.sleep(0.3)
    assert alive(g)
    assert probe.counts()["kicks_accepted"] == accepted
    assert all(math.isfinite(m.position) for m in probe.truth[-200:])
    assert "holding a safe state" not in " ".join(
        s.message for a in probe.diag[-5:] for s in a.status)


def test_a_huge_peak_is_saturated_after_the_scatter(rig):
    """1e9 V: the scatter scales the effective kick first, then the 100 V limit holds (it
    used to be applied after the saturation: 100.58 V)."""
    g, probe = rig
    plant = g.nodes[0]
    before = probe.counts().get("kicks_saturated", 0)
    for shape in (DOUBLE_EXP, PiezoKickCommand.SHAPE_SAMPLES):
        for _ in range(10):
            probe.kick.publish(PiezoKickCommand(shape=shape, peak_voltage=1e9, tau1=1e-4,
                                                tau2=2.5e-3, samples=[1e9] * 100,
                                                sample_period=5e-4))
            if wait_until(lambda: probe.counts().get("kicks_saturated", 0) > before, 2.0):
                break
        before = probe.counts().get("kicks_saturated", 0)
        time.sleep(0.3)
    assert before >= 2
    logged = [float(ln.split("U_p=")[1].split(",")[0]) for ln in plant.lines if "U_p=" in ln]
    assert logged and max(logged) == 100.0, logged
    # the sampled kick holds for 50 ms: many published samples show it, at the limit
    volts = [m.piezo_voltage for m in probe.truth]
    assert 0.0 < max(volts) <= 100.0
    assert sum(v == 100.0 for v in volts) > 10
    assert alive(g)


def test_reset_to_an_unknown_mode_or_well_is_refused(rig):
    g, probe = rig
    before = probe.counts().get("requests_refused", 0)
    res = probe.call(probe.reset, ResetPlant.Request(mode=7, equilibrium_index=0))
    assert not res.success and "mode 7" in res.message
    res = probe.call(probe.reset, ResetPlant.Request(mode=ResetPlant.Request.EQUILIBRIUM,
                                                     equilibrium_index=9))
    assert not res.success and "refused" in res.message
    assert wait_until(lambda: probe.counts().get("requests_refused", 0) >= before + 2, 5.0)
    assert alive(g)


def test_use_sim_time_is_read_only_on_the_plant(rig):
    g, probe = rig
    assert probe.params.wait_for_service(timeout_sec=30.0)
    value = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=True)
    res = probe.call(probe.params, SetParameters.Request(
        parameters=[ParameterMsg(name="use_sim_time", value=value)]))
    assert not res.results[0].successful and "owns the clock" in res.results[0].reason
    n = len(probe.truth)
    assert wait_until(lambda: len(probe.truth) > n + 500, 10.0)     # still publishing


@pytest.mark.parametrize("name, value", [
    ("sample_rate_hz", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=20.0)),
    ("magnetic.solenoid.max_voltage_v",
     ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=1e6)),
    ("setup", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="setup2"))])
def test_the_plants_parameters_are_read_only_over_the_parameter_service(rig, name, value):
    """A client on the network cannot change the rig's rate, limits or setup at run time."""
    g, probe = rig
    assert probe.params.wait_for_service(timeout_sec=30.0)
    res = probe.call(probe.params, SetParameters.Request(
        parameters=[ParameterMsg(name=name, value=value)]))
    assert not res.results[0].successful, name
    assert "read-only" in res.results[0].reason.lower() or "read only" in res.results[0].reason.lower(), \
        res.results[0].reason
    t0 = plant_now(probe)
    n = len(probe.truth)
    assert wait_until(lambda: len(probe.truth) > n + 1000, 10.0)
    dt = [b.header.stamp.nanosec - a.header.stamp.nanosec
          for a, b in zip(probe.truth[-1000:], probe.truth[-999:])]
    assert max(set(dt), key=dt.count) == 500_000          # still 2 kHz
    assert plant_now(probe) > t0 and alive(g)


@pytest.mark.parametrize("n_sigma", [4294967295, 1000, 33])
def test_plan_requests_beyond_the_bounds_are_refused_at_once(rig, n_sigma):
    g, probe = rig
    t0 = time.monotonic()
    res = probe.call(probe.plan, PlanTrajectory.Request(start_index=0, goal_index=1,
                                                       start_height=math.nan,
                                                       goal_height=math.nan, n_sigma=n_sigma))
    assert not res.success and "n_sigma" in res.status
    assert time.monotonic() - t0 < 5.0
    assert alive(g)


def test_plan_request_with_an_infinite_field_is_refused(rig):
    g, probe = rig
    res = probe.call(probe.plan, PlanTrajectory.Request(start_index=0, goal_index=1,
                                                       start_height=math.inf,
                                                       goal_height=math.nan))
    assert not res.success and "start_height" in res.status
    assert alive(g)


# ------------------------------------------------------------ shutdown
@pytest.mark.parametrize("lockstep, sig", [(False, signal.SIGINT), (True, signal.SIGTERM)])
def test_stop_signals_end_every_node_cleanly(lockstep, sig):
    """SIGINT or SIGTERM: exit 0, no traceback, no FATAL from a callback cut short."""
    env = dict(os.environ)
    with Graph(env, echo=False) as g:
        start_graph(g, "magnetic", lockstep=lockstep)
        assert wait_until(lambda: all(any("[INFO]" in ln for ln in n.lines) for n in g.nodes),
                          90.0), [n.lines[-3:] for n in g.nodes]
        time.sleep(2.0)                   # the loop runs (and, in lock-step, answers)
        for n in g.nodes:
            os.killpg(n.proc.pid, sig)
        codes = {n.name: n.proc.wait(15) for n in g.nodes}
    assert codes == {n.name: 0 for n in g.nodes}
    for n in g.nodes:
        assert not [ln for ln in n.lines if "Traceback" in ln or "FATAL" in ln], n.lines[-20:]


# ------------------------------------------------------------ bad start parameters
BAD_STARTS = [
    ("plant_simulator", ["-p", "sample_rate_hz:=-5.0"], "sample_rate_hz"),
    ("plant_simulator", ["-p", "sample_rate_hz:=1e9"], "sample_rate_hz"),
    ("plant_simulator", ["-p", "initial_state:=equilibrium9"], "initial_state"),
    ("plant_simulator", ["-p", "use_sim_time:=true"], "use_sim_time"),
    ("plant_simulator", ["-p", "seed:=abc"], "seed"),
    ("plant_simulator", ["--params-file", "/nonexistent/plant.yaml"], "parameter file"),
    ("magnetic_controller", ["-p", "stale_timeout_s:=1e9"], "stale_timeout_s"),
    ("trajectory_planner", ["-p", "default_n_sigma:=1000"], "default_n_sigma"),
    ("sphere_controller", ["-p", "stale_timeout_s:=-1.0"], "stale_timeout_s"),
    ("recorder", ["-p", "executor:=5"], "executor"),
    ("replayer", ["-p", "bag:="], "bag"),
]


@pytest.mark.parametrize("exe, args, name", BAD_STARTS, ids=[f"{e}-{n}" for e, _, n in BAD_STARTS])
def test_a_bad_start_parameter_is_one_line_and_exit_2(exe, args, name, tmp_path):
    proc = subprocess.run([str(executable(exe)), "--ros-args", *args], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr + proc.stdout
    ours = [ln for ln in proc.stderr.splitlines() if ln.startswith(f"{exe}: error: ")]
    assert len(ours) == 1 and name in ours[0], proc.stderr
    assert not list(tmp_path.iterdir())          # nothing written (no empty bag)
