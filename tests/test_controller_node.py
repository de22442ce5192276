"""The controller node in-process (private Context): sample pairing, stale data, bad goals."""
import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from kickcatch_interfaces.msg import CoilCurrents, CoilVoltageCommand, ProofMassPosition  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from ros_helpers import DEEP  # noqa: E402

from kickcatch_ros.ros.controller_node import MagneticControllerNode  # noqa: E402
from kickcatch_ros.ros.convert import from_msg_time, to_msg_time  # noqa: E402
from kickcatch_ros.ros.plant_node import QOS, TOPICS  # noqa: E402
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


@pytest.fixture
def rig(ros_context):
    node = MagneticControllerNode(context=ros_context, parameter_overrides=[
        Parameter("stale_timeout_s", value=0.05)])
    fake = FakeSensors(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(fake.node)
    spin_for(ex, 0.3)  # discovery
    return node, fake, ex


def test_one_command_per_sample_stamped_like_the_measurement(rig):
    node, fake, ex = rig
    for k in range(20):
        fake.sample(k * 500_000)
        spin_for(ex, 0.01)
    spin_for(ex, 0.1)
    # (after the last sample the stale-data watchdog adds a 0 V command stamped with ROS time)
    stamps = [from_msg_time(c.header.stamp) for c in fake.cmds]
    assert sorted(s for s in set(stamps) if s < 10**15) == [k * 500_000 for k in range(20)]
    assert node.steps == 20
    assert all(np.all(np.isfinite(c.voltage)) and len(c.voltage) == 2 for c in fake.cmds)


def test_mismatched_halves_and_old_samples_are_not_controlled(rig):
    node, fake, ex = rig
    fake.sample(1_000_000, cur_stamp=1_500_000)     # halves of different samples
    spin_for(ex, 0.1)
    assert node.steps == 0
    fake.sample(2_000_000)
    spin_for(ex, 0.1)
    fake.sample(1_000_000)                          # older than the last one answered
    spin_for(ex, 0.1)
    assert node.steps == 1


def test_nonfinite_measurement_gives_zero_volts(rig):
    node, fake, ex = rig
    fake.sample(500_000, z=math.nan)
    fake.sample(1_000_000, i=(math.inf, 0.0))
    spin_for(ex, 0.2)
    assert fake.cmds and all(list(c.voltage) == [0.0, 0.0] for c in fake.cmds)


def test_stale_sensor_data_zero_the_coils_and_report_error(rig):
    node, fake, ex = rig
    for k in range(10):
        fake.sample(k * 500_000)
        spin_for(ex, 0.005)
    n = len(fake.cmds)
    spin_for(ex, 0.8)                               # > stale_timeout_s, then the 2 Hz report
    assert node._stale
    assert list(fake.cmds[-1].voltage) == [0.0, 0.0] and len(fake.cmds) > n
    errors = [s for a in fake.diag for s in a.status
              if s.name == "magnetic_controller: loop" and s.level == b"\x02"]
    assert errors and "stale" in errors[-1].message


def test_goal_away_from_a_resting_position_is_refused(rig):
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
    ready = node._planner_ready()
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
    ready = node._planner_ready()
    end = time.monotonic() + 10.0
    while not ready.done() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    assert ready.done() and ready.result() is False
    node.destroy_node()
