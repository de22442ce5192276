"""The controller node in-process (private Context): sample pairing, stale data, bad goals."""
import math
import time

import numpy as np
import pytest

import rclpy  # ROS is no option here: a missing rclpy fails the suite
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from kickcatch_interfaces.msg import CoilCurrents, CoilVoltageCommand, ProofMassPosition  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from ros_helpers import DEEP  # noqa: E402

from kickcatch_ros.ros.controller_node import MagneticControllerNode  # noqa: E402
from kickcatch_ros.ros.convert import from_msg_time, to_msg_time  # noqa: E402
from kickcatch_ros.contract import MAGNETIC as TOPICS  # noqa: E402
from kickcatch_ros.ros.qos import STREAM as QOS  # noqa: E402
from kickcatch_ros.settings import SettingsError  # noqa: E402

pytestmark = pytest.mark.ros


class FakeSensors:
    """Publishes sensor samples like the plant and records the controller's answers."""

    def __init__(self, ctx):
        self.node = rclpy.create_node("fake_sensors", context=ctx)
        self.pos = self.node.create_publisher(ProofMassPosition, TOPICS["position"], QOS)
        self.cur = self.node.create_publisher(CoilCurrents, TOPICS["currents"], QOS)
        self.cmds, self.diag = [], []
        self.node.create_subscription(CoilVoltageCommand, TOPICS["coil_cmd"], self.cmds.append, DEEP)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, DEEP)

    def sample(self, ns, z=2.5086e-3, i=(0.0, 0.0), cur_stamp=None):
        p = ProofMassPosition(position=z)
        p.header.stamp = to_msg_time(ns)
        c = CoilCurrents(current=list(i))
        c.header.stamp = to_msg_time(ns if cur_stamp is None else cur_stamp)
        self.pos.publish(p)
        self.cur.publish(c)


def spin_for(ex, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.005)


def spin_until(ex, cond, timeout=10.0):
    """Spin until ``cond()`` (events, not a wall window: a loaded machine only takes longer)."""
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    return cond()


def send(ex, fake, ns, **kw):
    """One sample; returns once the controller's command stamped ``ns`` arrived."""
    fake.sample(ns, **kw)
    assert spin_until(ex, lambda: any(from_msg_time(c.header.stamp) == ns for c in fake.cmds)), ns


def make_rig(ctx, sim_time):
    node = MagneticControllerNode(context=ctx, parameter_overrides=[
        Parameter("use_sim_time", value=sim_time)])
    fake = FakeSensors(ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(fake.node)
    assert spin_until(ex, lambda: fake.pos.get_subscription_count() > 0       # discovery
                      and fake.cur.get_subscription_count() > 0
                      and fake.node.count_publishers(TOPICS["coil_cmd"]) > 0)
    return node, fake, ex


@pytest.fixture
def rig(ros_context):
    """Under sim time (lock-step): stamps are plant time, however slowly the test sends them."""
    return make_rig(ros_context, True)


@pytest.fixture
def rt_rig(ros_context):
    """Real time at the defaults: samples must carry current ROS-time stamps."""
    return make_rig(ros_context, False)


def test_one_command_per_sample_stamped_like_the_measurement(rig):
    node, fake, ex = rig
    for k in range(20):
        send(ex, fake, k * 500_000)
    # (after the last sample the stale-data watchdog adds a 0 V command stamped with ROS time)
    stamps = [from_msg_time(c.header.stamp) for c in fake.cmds]
    assert sorted(s for s in set(stamps) if s < 10**15) == [k * 500_000 for k in range(20)]
    assert node.steps == 20
    assert all(np.all(np.isfinite(c.voltage)) and len(c.voltage) == 2 for c in fake.cmds)


def test_mismatched_halves_are_not_controlled(rig):
    node, fake, ex = rig
    fake.sample(1_000_000, cur_stamp=1_500_000)     # halves of different samples
    send(ex, fake, 2_000_000)                        # delivered after them, in order
    assert node.steps == 1 and node.loop.unpaired >= 1
    assert {from_msg_time(c.header.stamp) for c in fake.cmds} == {2_000_000}


def loop_values(fake):
    """The newest 'magnetic_controller: loop' diagnostic values."""
    st = [s for a in fake.diag for s in a.status if s.name == "magnetic_controller: loop"]
    return {kv.key: kv.value for kv in st[-1].values} if st else {}


def test_lost_samples_are_counted_and_predicted_over(rig):
    """Real time: samples that never arrive (a late plant tick, the keep-last-1 queue) are
    counted as dropped, and the core predicts across them (ctrl.missed)."""
    node, fake, ex = rig
    missed = []
    orig = node.ctrl.missed
    node.ctrl.missed = lambda t: (missed.append(t), orig(t))
    for k in (0, 1, 2, 5, 6, 9):                    # samples 3, 4, 7, 8 lost
        send(ex, fake, k * 500_000)
    assert node.steps == 6 and node.loop.dropped == 4
    assert missed == pytest.approx([1.5e-3, 2.0e-3, 3.5e-3, 4.0e-3])
    assert spin_until(ex, lambda: loop_values(fake).get("dropped") == "4")


def test_stamps_going_back_restart_the_controller_instead_of_ignoring_the_plant(rig):
    """A restarted plant starts its stamps again: the controller starts afresh and answers
    the new samples (it used to ignore them as old and report stale data forever)."""
    node, fake, ex = rig
    for k in range(10, 20):
        send(ex, fake, k * 500_000)
    core = node.ctrl
    for k in range(5):                               # the new plant: t = 0 again
        send(ex, fake, k * 500_000)                  # answered, not ignored as old
    assert node.ctrl is not core and node.loop.resyncs == 1
    assert node.steps == 15


def test_stamps_off_the_sample_grid_are_refused_with_an_error(rig):
    """A plant at another rate (1.5 sample periods apart): the design would be wrong, so no
    control, 0 V and an error, never a silent mismatch."""
    node, fake, ex = rig
    send(ex, fake, 0)
    for k in range(1, 6):
        send(ex, fake, k * 750_000)                  # answered with 0 V, not controlled
    assert node.steps == 1 and node.loop.off_grid == 5
    assert all(list(c.voltage) == [0.0, 0.0] for c in fake.cmds)


def test_nonfinite_measurement_gives_zero_volts(rig):
    node, fake, ex = rig
    send(ex, fake, 500_000, z=math.nan)
    send(ex, fake, 1_000_000, i=(math.inf, 0.0))
    assert all(list(c.voltage) == [0.0, 0.0] for c in fake.cmds)
    assert node.loop.invalid == 2


def test_stale_sensor_data_zero_the_coils_and_report_error(rt_rig):
    node, fake, ex = rt_rig
    for _ in range(10):
        send(ex, fake, time.time_ns() // 500_000 * 500_000)
    n = len(fake.cmds)

    def errors():
        return [s for a in fake.diag for s in a.status
                if s.name == "magnetic_controller: loop" and s.level == b"\x02"]
    assert spin_until(ex, lambda: node._stale and len(fake.cmds) > n and errors())
    assert list(fake.cmds[-1].voltage) == [0.0, 0.0]
    assert "stale" in errors()[-1].message


def test_real_time_samples_stamped_far_from_now_are_not_controlled(rt_rig):
    """A sample stamped more than stale_timeout_s (0.1 s) before or after now (a plant on
    another clock, a replayed or forged stamp) is counted and not controlled."""
    node, fake, ex = rt_rig
    now = time.time_ns() // 500_000 * 500_000
    for k, stamp in enumerate((now - 1_000_000_000, now + 3600 * 1_000_000_000, 500_000)):
        fake.sample(stamp)
        assert spin_until(ex, lambda: node.loop.not_current == k + 1)
    assert node.steps == 0
    fake.sample(time.time_ns() // 500_000 * 500_000)
    assert spin_until(ex, lambda: node.steps == 1)


def test_goal_away_from_a_resting_position_is_refused(rig):
    """The resting-position judgement a MoveTo goal starts from (the goal itself, through
    processes, is in test_move_lifecycle.py)."""
    node, fake, ex = rig
    assert node.resting_label(2.5086e-3) == pytest.approx(node.stable[0])
    assert node.resting_label(0.0) == "rest"
    assert node.resting_label(3.8e-3) is None


def test_bad_library_file_is_a_clear_error(ros_context, tmp_path):
    bad = tmp_path / "lib.npz"
    bad.write_bytes(b"not a library")
    with pytest.raises(SettingsError, match="cannot load the trajectory library"):
        MagneticControllerNode(context=ros_context, parameter_overrides=[
            Parameter("library_file", value=str(bad))])


def test_a_move_waits_for_the_planner_service_to_be_discovered(ros_context):
    """The planner may appear after the controller (DDS discovery takes up to ~2 s): the move
    waits for it up to planner_timeout_s, with the loop still running, instead of failing."""
    from kickcatch_interfaces.srv import PlanTrajectory
    from kickcatch_ros.ros.planner_node import SERVICE
    node = MagneticControllerNode(context=ros_context, parameter_overrides=[
        Parameter("planner_timeout_s", value=30.0)])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ready = node._wait_until(node.plan_client.service_is_ready, node.p["planner_timeout_s"])
    spin_for(ex, 0.3)
    assert not ready.done()                                   # no planner yet: still waiting
    planner = rclpy.create_node("late_planner", context=ros_context)
    planner.create_service(PlanTrajectory, SERVICE, lambda req, res: res)
    ex.add_node(planner)
    end = time.monotonic() + 30.0
    while not ready.done() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    assert ready.done() and ready.result() is True
    planner.destroy_node()
    node.destroy_node()


def test_a_missing_planner_fails_the_move_after_planner_timeout_s(ros_context):
    node = MagneticControllerNode(context=ros_context, parameter_overrides=[
        Parameter("planner_timeout_s", value=0.2)])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ready = node._wait_until(node.plan_client.service_is_ready, node.p["planner_timeout_s"])
    end = time.monotonic() + 10.0
    while not ready.done() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    assert ready.done() and ready.result() is False
    node.destroy_node()
