"""Rerun the flatness controller against recorded sensor data (the rig-data workflow).

Record a lock-step closed-loop move (plant, magnetic_controller with a library, a stamped goal on
`magnetic/goal`), then replay the recorded sensors and the goal into a fresh controller: it
reproduces every recorded coil command bit for bit.
"""
import math
import os
import signal
import time

import numpy as np
import pytest

import rclpy  # ROS is no option here: a missing rclpy fails the suite
from kickcatch_interfaces.msg import MoveGoal  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from ros_helpers import DEEP, Spinner, wait_until  # noqa: E402
from test_bag import by_stamp, last_json, make_sink, plant_args, recorder_args, ros_args  # noqa: E402
from test_controller import quintic  # noqa: E402

from kickcatch_ros.bag import Bag  # noqa: E402
from kickcatch_ros.launch import Graph  # noqa: E402
from kickcatch_ros.magnetic.equilibria import find_equilibria  # noqa: E402
from kickcatch_ros.magnetic.kick import NO_KICK  # noqa: E402
from kickcatch_ros.magnetic.library import save_library  # noqa: E402
from kickcatch_ros.magnetic.planner import PlanResult  # noqa: E402
from kickcatch_ros.ros.convert import from_msg_time, to_msg_time  # noqa: E402
from kickcatch_ros.ros.controller_node import GOAL_QOS  # noqa: E402

pytestmark = pytest.mark.ros
COIL, KICK, GOAL = "/magnetic/cmd/coil_voltage", "/magnetic/cmd/piezo_kick", "/magnetic/goal"
SENSORS = ("/clock", "/magnetic/position", "/magnetic/currents", GOAL)


@pytest.fixture(scope="module")
def library(tmp_path_factory, setup1, forces1):
    stable = find_equilibria(setup1, forces1).stable_m
    traj = quintic(setup1, forces1, stable[0], stable[1], 0.04)
    path = tmp_path_factory.mktemp("lib") / "library.npz"
    save_library(path, {(stable[0], stable[1]): PlanResult(True, "test", traj, traj.T_f, 0.0,
                                                           NO_KICK, 0.0, 0.0, 0)}, "setup1")
    return path


def test_replayed_sensors_and_goal_reproduce_the_flatness_controllers_commands(
        library, tmp_path, ros_context):
    bag_dir = tmp_path / "bag"
    probe = rclpy.create_node("goal_probe", context=ros_context)
    clock = []
    probe.create_subscription(Clock, "/clock", lambda m: clock.append(from_msg_time(m.clock)), DEEP)
    goal_pub = probe.create_publisher(MoveGoal, GOAL, GOAL_QOS)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(probe)
    spin = Spinner(ex)
    try:
        with Graph(dict(os.environ), echo=False) as g:
            rec = g.start("recorder", "recorder", recorder_args(
                bag_dir, topics=",".join(SENSORS + (COIL, KICK))))
            time.sleep(2.0)   # DDS discovery: the recorder must meet the plant before sample 0
            plant = g.start("plant", "plant_simulator", plant_args(seed=5,
                                                                   initial_state="equilibrium0"))
            ctl0 = g.start("controller", "magnetic_controller",
                           ros_args(use_sim_time=True, library_file=str(library)))
            # both goal subscribers matched, the recorder's and the controller's (counting
            # one let the controller meet the latched goal after it was due: it then starts
            # late, and the replay, whose goal comes in time, cannot match it)
            assert wait_until(lambda: goal_pub.get_subscription_count() >= 2 and clock, 60.0)
            now = clock[-1]
            # latched: a subscriber that matches late still gets it; 2 s of plant time
            # (lock-step: 1-4 s of wall time) for it to arrive before it is due
            start = now + 2_000_000_000
            goal = MoveGoal(goal_index=1, kick_voltage=math.nan, start_time=to_msg_time(start))
            goal.header.stamp = to_msg_time(now)
            goal_pub.publish(goal)
            assert wait_until(lambda: clock and clock[-1] > start + 80_000_000, 120.0)
            os.killpg(rec.proc.pid, signal.SIGINT)
            assert rec.proc.wait(30) == 0, rec.lines[-10:]
            ctl_lines, rec_lines = list(ctl0.lines), list(rec.lines)
            # a lost handshake (the controller over 5 s late) would make the run
            # irreproducible: not what this test is about, so say so by name
            assert not any("lost command" in ln for ln in plant.lines), plant.lines[-5:]
            assert any("from the goal topic" in ln for ln in ctl_lines), ctl_lines[-10:]
            assert not any("after its start_time" in ln for ln in ctl_lines), ctl_lines[-10:]
    finally:
        spin.stop()
        probe.destroy_node()
    bag = Bag(bag_dir)
    want = by_stamp(bag, COIL)
    assert len(by_stamp(bag, GOAL)) == 1, [ln for ln in rec_lines if "goal" in ln or "{" in ln]
    assert not any("goal topic:" in ln for ln in ctl_lines), ctl_lines   # on time, not dropped
    # the move happened: the recorded commands drive the coils
    volts = [bag.decode(m).voltage for m in bag.messages([COIL])]
    assert max(float(np.max(np.abs(v))) for v in volts if len(v)) > 0.5

    # replay the sensors and the goal into a fresh controller, in lock-step
    sink, got = make_sink(ros_context, {COIL: bag.topics()[COIL].type})
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sink)
    spin = Spinner(ex)
    try:
        with Graph(dict(os.environ), echo=False) as g:
            ctl = g.start("controller", "magnetic_controller",
                          ros_args(use_sim_time=True, library_file=str(library)))
            assert wait_until(lambda: sink.count_publishers(COIL) > 0, 30.0)
            rep = g.start("replayer", "replayer", ros_args(
                bag=str(bag.path), topics=",".join(SENSORS), lockstep_topic=COIL,
                lockstep_timeout_s=5.0, wait_for_subscribers_s=30.0))
            assert wait_until(lambda: rep.proc.poll() is not None, 300.0), rep.lines[-5:]
            assert rep.proc.returncode == 0, rep.lines[-10:]
            summary = last_json(rep.lines)
            wait_until(lambda: len(got[COIL]) >= len(want), 10.0)
            assert ctl.proc.poll() is None
            replay_ctl_lines = list(ctl.lines)
    finally:
        spin.stop()
        sink.destroy_node()
    from kickcatch_ros.ros.topics import header_stamp_ns
    replayed = {}
    for data in got[COIL]:
        replayed.setdefault(header_stamp_ns(data), data)
    assert summary["lost_handshakes"] == 0, ({k: summary.get(k) for k in (
        "lost_handshakes", "lost_stamps_ns", "incomplete_stamps_ns", "first_sample_offered_again",
        "wall_s")},
        replay_ctl_lines[-6:])
    # the recorder, stopped by SIGINT while the graph runs, cuts its topics at slightly
    # different samples: only a tail of the bag may be incomplete, and the replayer says so
    per_topic = [set(by_stamp(bag, t)) for t in SENSORS[:3]]
    complete = set.intersection(*per_topic)
    incomplete = set.union(*per_topic) - complete
    assert summary["incomplete_samples"] == len(incomplete), summary
    assert all(s > max(complete) for s in incomplete), sorted(incomplete)[:5]
    first = min(replayed)   # the subscriber may meet the new controller after its first answers
    compared = [s for s in want if s >= first and s not in incomplete]
    assert len(compared) > 0.9 * len(want)
    for stamp in compared:                              # bit for bit
        assert replayed.get(stamp) == want[stamp], (stamp, replay_ctl_lines[-6:], summary)
