"""The plant simulator as the sphere micromirror (actuator: sphere), in-process."""
import math

import numpy as np
import pytest

import rclpy  # ROS is no option here: a missing rclpy fails the suite
from geometry_msgs.msg import Vector3Stamped  # noqa: E402
from kickcatch_interfaces.msg import BeamVoltageCommand, PulseProgram, SphereState  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from ros_helpers import DEEP  # noqa: E402

from kickcatch_ros.ros.convert import from_msg_time, to_msg_time  # noqa: E402
from kickcatch_ros.ros.qos import STREAM as QOS  # noqa: E402
from kickcatch_ros.ros.plant_node import make_plant_node  # noqa: E402
from kickcatch_ros.ros.sphere_plant_node import TOPICS, SpherePlantSimulator  # noqa: E402

pytestmark = pytest.mark.ros


class Answerer:
    """Answers every normal with a 0 V beam command of its stamp; sends one kick program."""

    def __init__(self, ctx, kick_at_ns=None):
        self.node = rclpy.create_node("answerer", context=ctx)
        self.normals, self.truth = [], []
        self.cmd = self.node.create_publisher(BeamVoltageCommand, TOPICS["beam_cmd"], QOS)
        self.prog = self.node.create_publisher(PulseProgram, TOPICS["pulse_cmd"], QOS)
        self.node.create_subscription(Vector3Stamped, TOPICS["normal"], self.on_normal, DEEP)
        self.node.create_subscription(SphereState, TOPICS["truth"], self.truth.append, DEEP)
        self.kick_at_ns = kick_at_ns

    def on_normal(self, msg):
        self.normals.append(msg)
        if self.kick_at_ns is not None:
            p = PulseProgram(amplitude=[35.0, 35.0, 80.0, 80.0], delay=[0.0] * 4,
                             width=[2e-3] * 4, start_time=to_msg_time(self.kick_at_ns))
            self.prog.publish(p)
            self.kick_at_ns = None
        c = BeamVoltageCommand(voltage=[0.0] * 4)
        c.header.stamp = msg.header.stamp
        self.cmd.publish(c)


def test_the_actuator_parameter_picks_the_sphere_plant(ros_context):
    node = make_plant_node(context=ros_context, parameter_overrides=[
        Parameter("actuator", value="sphere"), Parameter("sphere.fidelity", value="discrete")])
    assert isinstance(node, SpherePlantSimulator)
    node.destroy_node()


@pytest.mark.parametrize("fidelity,samples", [("discrete", 150), ("full", 40)])
def test_lockstep_kick_turns_the_measured_normal(ros_context, fidelity, samples):
    plant = SpherePlantSimulator(context=ros_context, parameter_overrides=[
        Parameter("sphere.fidelity", value=fidelity),
        Parameter("lockstep.handshake_timeout_s", value=10.0)])
    ans = Answerer(ros_context, kick_at_ns=2_000_000)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(plant)
    ex.add_node(ans.node)
    plant.run_lockstep(ex, max_samples=samples)
    for _ in range(500):
        ex.spin_once(timeout_sec=0.001)
    stamps = sorted({from_msg_time(m.header.stamp) for m in ans.normals})
    assert stamps[:samples] == [k * 1_000_000 for k in range(samples)]    # 1 kHz plant time
    assert plant.plant.stats.programs_rejected == 0
    n = np.array([[m.vector.x, m.vector.y, m.vector.z] for m in ans.normals])
    assert np.all(np.isfinite(n)) and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    truth = np.array([[s.normal.x, s.normal.y, s.normal.z] for s in ans.truth])
    tilt = math.degrees(math.acos(truth[-1, 2]))
    assert tilt > 0.05                                  # the kick turned the mirror
    assert max(max(s.beam_voltage) for s in ans.truth) == pytest.approx(80.0)


class Attacker(Answerer):
    """Before each valid 0 V answer, a NaN command and a 3-beam command of the same stamp;
    once, a program with a NaN amplitude and one with 3 beams."""

    def on_normal(self, msg):
        if not self.normals:
            for amp in ([math.nan] * 4, [35.0] * 3):
                self.prog.publish(PulseProgram(amplitude=amp, delay=[0.0] * len(amp),
                                               width=[1e-3] * len(amp)))
        for v in ([math.nan, 0.0, 0.0, 0.0], [80.0] * 3):
            c = BeamVoltageCommand(voltage=v)
            c.header.stamp = msg.header.stamp
            self.cmd.publish(c)
        super().on_normal(msg)


def test_bad_beam_commands_and_programs_over_dds_are_counted_and_never_applied(ros_context):
    """Lock-step over DDS: every sample gets a NaN and a wrong-length command before its
    valid one. Each bad one is counted by its reason, none reaches the beams, and the valid
    answers keep the handshake: no sample is lost."""
    n = 40
    plant = SpherePlantSimulator(context=ros_context, parameter_overrides=[
        Parameter("sphere.fidelity", value="discrete"),
        Parameter("lockstep.handshake_timeout_s", value=10.0)])
    att = Attacker(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(plant)
    ex.add_node(att.node)
    plant.run_lockstep(ex, max_samples=n)
    for _ in range(200):
        ex.spin_once(timeout_sec=0.001)
    st = plant.plant.stats
    assert st.lost == 0 and st.accepted >= n
    assert st.rejected_nonfinite >= n and st.rejected_length >= n
    assert st.programs_rejected_nonfinite == 1 and st.programs_rejected_length == 1
    assert st.programs_accepted == 0
    assert ans_truth_at_zero(att.truth)


def ans_truth_at_zero(truth) -> bool:
    """Every ground-truth sample had 0 V on all four beams."""
    return len(truth) > 0 and all(max(map(abs, s.beam_voltage)) == 0.0 for s in truth)


def test_reset_service_brings_a_kicked_mirror_back_to_zero_rotation(ros_context):
    """sphere/reset (std_srvs/Trigger) over rclpy: after a kick turned the mirror, the
    reset puts it at rest at zero rotation, and the samples go on from there."""
    from std_srvs.srv import Trigger
    plant = SpherePlantSimulator(context=ros_context, parameter_overrides=[
        Parameter("sphere.fidelity", value="discrete"),
        Parameter("lockstep.handshake_timeout_s", value=10.0)])
    ans = Answerer(ros_context, kick_at_ns=2_000_000)
    client = ans.node.create_client(Trigger, TOPICS["reset"])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(plant)
    ex.add_node(ans.node)
    plant.run_lockstep(ex, max_samples=150)
    for _ in range(200):
        ex.spin_once(timeout_sec=0.001)
    tilt = math.degrees(math.acos(ans.truth[-1].normal.z))
    assert tilt > 0.05
    assert client.wait_for_service(timeout_sec=10.0)
    fut = client.call_async(Trigger.Request())
    ex.spin_until_future_complete(fut, timeout_sec=10.0)
    assert fut.done() and fut.result().success, fut.result()
    n0 = len(ans.truth)
    plant.run_lockstep(ex, max_samples=20)
    for _ in range(200):
        ex.spin_once(timeout_sec=0.001)
    after = ans.truth[n0:]
    assert len(after) >= 10
    z = [s.normal.z for s in after]
    assert min(z) > 1.0 - 1e-12, min(z)               # zero rotation, and it stays there
    assert all(max(s.beam_voltage) == 0.0 for s in after)
