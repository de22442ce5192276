"""The plant-simulator node in-process, with a private rclpy Context."""
import math
import time

import numpy as np
import pytest

import rclpy  # ROS is no option here: a missing rclpy fails the suite
from kickcatch_interfaces.srv import ResetPlant  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from kickcatch_ros.ros.plant_node import TOPICS, PlantSimulator, from_msg_time  # noqa: E402
from kickcatch_ros.settings import SettingsError  # noqa: E402
from ros_helpers import Responder  # noqa: E402

pytestmark = pytest.mark.ros


def make(ctx, **params):
    over = [Parameter(k, value=v) for k, v in params.items()]
    return PlantSimulator(context=ctx, parameter_overrides=over)


def test_lockstep_handshake_advances_one_sample_per_command(ros_context):
    # a generous handshake timeout: on a loaded machine a 0.2 s stall would count as lost
    plant = make(ros_context, **{"lockstep.handshake_timeout_s": 10.0})
    resp = Responder(ros_context, voltage=[2.0, 1.0], kick_at_ns=1_000_000)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(plant)
    ex.add_node(resp.node)
    plant.run_lockstep(ex, max_samples=60)
    for _ in range(2000):
        ex.spin_once(timeout_sec=0.001)
    stamps = [from_msg_time(m.header.stamp) for m in resp.pos]
    uniq = sorted(set(stamps))
    assert uniq[:60] == [k * 500_000 for k in range(60)]           # 2 kHz plant time
    assert [from_msg_time(c.clock) for c in resp.clock][:60] == uniq[:60]
    assert plant.plant.stats.accepted >= 60 and plant.plant.stats.lost == 0
    assert plant.plant.stats.kicks_accepted == 1
    # the held command reaches the coils (ZOH), currents approach R^-1 u
    assert resp.truth[-1].coil_voltage.tolist() == [2.0, 1.0]
    assert resp.truth[-1].current[0] == pytest.approx(2.0 / 281.0, rel=0.05)
    assert max(t.position for t in resp.truth) > 1e-3
    for m in resp.truth:
        assert all(math.isfinite(v) for v in (m.position, m.velocity, m.energy))


def test_lockstep_waits_for_the_first_command(ros_context):
    plant = make(ros_context, **{"lockstep.handshake_timeout_s": 0.05})
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(plant)
    import threading
    t = threading.Thread(target=plant.run_lockstep, args=(ex, 5), daemon=True)
    t.start()
    t.join(0.5)
    assert plant.plant.k == 0 and t.is_alive()      # nobody answered: time stands still
    resp = Responder(ros_context)
    ex.add_node(resp.node)
    t.join(10.0)
    assert not t.is_alive() and plant.plant.k == 5


def test_lost_commands_are_counted_and_the_watchdog_trips(ros_context):
    plant = make(ros_context, **{"lockstep.handshake_timeout_s": 0.01,
                                 "lockstep.wait_for_first_command": False})
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(plant)
    plant.plant.command_coils([3.0, 3.0])
    plant.run_lockstep(ex, max_samples=30)       # 15 ms, nobody answers
    assert plant.plant.stats.lost == 30
    assert plant.plant.watchdog_active and plant.plant.u_applied.tolist() == [0.0, 0.0]


def test_reset_service(ros_context):
    plant = make(ros_context, clock_mode="realtime")
    client_node = rclpy.create_node("client", context=ros_context)
    cli = client_node.create_client(ResetPlant, TOPICS["reset"])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(plant)
    ex.add_node(client_node)
    assert cli.wait_for_service(timeout_sec=5.0)
    fut = cli.call_async(ResetPlant.Request(mode=ResetPlant.Request.EQUILIBRIUM,
                                            equilibrium_index=1))
    ex.spin_until_future_complete(fut, timeout_sec=5.0)
    assert fut.result().success and fut.result().position == pytest.approx(5.07e-3, abs=3e-5)
    fut = cli.call_async(ResetPlant.Request(mode=ResetPlant.Request.EQUILIBRIUM,
                                            equilibrium_index=7))
    ex.spin_until_future_complete(fut, timeout_sec=5.0)
    assert not fut.result().success and "out of range" in fut.result().message


def test_realtime_plant_time_follows_the_wall_clock_through_a_stall(ros_context):
    """Real time: sample k belongs to steady time mono0 + k T whatever the ticks do. A
    50 ms stall of the process (as a loaded machine gives) is caught up at the next tick:
    the skipped samples are stepped and counted as overruns, the newest is published, and
    every stepped sample is either published or an overrun. (How many ticks come on time
    is measured in bench/, not asserted here.)"""
    plant = make(ros_context, clock_mode="realtime")
    resp = Responder(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(plant)
    ex.add_node(resp.node)

    def spin(wall_s):
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.001)

    def tick_and_check_time_base():
        """One tick brings the plant to the sample due at it: k - 1 = the due sample."""
        due = lambda: (time.monotonic_ns() - plant._mono0_ns) // plant.dt_ns  # noqa: E731
        before = due()
        plant.on_timer()
        assert before <= plant.plant.k - 1 <= due()

    spin(0.2)
    overruns_before = plant.timing.overruns
    time.sleep(0.05)            # the stall: no tick for 100 samples
    tick_and_check_time_base()  # the first tick after it
    assert plant.timing.overruns - overruns_before >= 95
    spin(0.2)
    tick_and_check_time_base()
    assert plant.timing.published + plant.timing.overruns == plant.plant.k
    ex.remove_node(plant)       # no more ticks; drain what is in flight to the responder
    end = time.monotonic() + 5.0
    while len(resp.pos) < plant.timing.published and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    assert len(resp.pos) == plant.timing.published   # reliable, keep last 1000: none lost
    stamps = np.array([from_msg_time(m.header.stamp) for m in resp.pos])
    steps = np.diff(stamps)
    assert np.all(steps > 0) and np.all(steps % plant.dt_ns == 0)   # on the sample grid
    assert steps.max() >= 100 * plant.dt_ns                          # the stall's jump
    assert stamps[-1] == plant._t0_ns + (plant.plant.k - 1) * plant.dt_ns


def test_bad_parameters_stop_the_node_with_a_clear_error(ros_context):
    with pytest.raises(SettingsError, match="unknown setup"):
        make(ros_context, setup="setup9")
    with pytest.raises(SettingsError, match="clock_mode"):
        make(ros_context, clock_mode="warp")
