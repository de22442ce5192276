"""The plant in its own OS process, driven from this test process over real DDS."""
import math
import os
import signal
import time

import numpy as np
import pytest

import rclpy  # ROS is no option here: a missing rclpy fails the suite
# The events executor keeps up with kHz topics in one Python process; the default does not.
from rclpy.experimental import EventsExecutor  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from ros_helpers import Responder, Spinner, wait_until  # noqa: E402

from kickcatch_ros.launch import Graph, share_dir  # noqa: E402
from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings  # noqa: E402
from kickcatch_ros.ros.plant_node import from_msg_time  # noqa: E402
from kickcatch_ros.settings import load_params  # noqa: E402

pytestmark = pytest.mark.ros


def plant_args(**params):
    p = share_dir() / "params"
    # node file first: rclpy applies parameter sections in order of first appearance,
    # and -p values join the '/**' section, so they win only over files listed before it
    args = ["--ros-args", "--params-file", str(p / "plant_simulator.yaml"),
            "--params-file", str(p / "magnetic_actuator.yaml")]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return args


def finite(msgs, field):
    return all(np.all(np.isfinite(np.asarray(getattr(m, field), dtype=float))) for m in msgs)


def timing(resp):
    """The newest 'plant_simulator: timing' values."""
    st = resp.statuses("plant_simulator: timing")
    return {kv.key: kv.value for kv in st[-1].values} if st else {}


def lag(resp) -> int:
    """Wall clock minus the newest received sample's stamp, ns (this test process may work
    off a backlog for a moment: callers wait for it to drop)."""
    return time.time_ns() - from_msg_time(resp.pos[-1].header.stamp)


def counters(resp):
    st = resp.statuses("plant_simulator: commands")
    return {kv.key: kv.value for kv in st[-1].values} if st else {}


def test_realtime_plant_at_the_defaults_keeps_wall_time_and_obeys_commands(ros_context):
    """clock_mode realtime and every other parameter at its default (2 kHz, stale_command_s
    5 ms, cmd_timeout_s 10 ms): plant time follows the wall clock however late the ticks
    (counted as overruns), commands stamped like the samples are applied, bad stamps are
    rejected and counted, a stalled plant process catches up, silence trips the watchdog."""
    with Graph(dict(os.environ), echo=False) as graph:
        plant = graph.start("plant", "plant_simulator", plant_args(clock_mode="realtime"))
        resp = Responder(ros_context, voltage=[3.0, 3.0])
        ex = EventsExecutor(context=ros_context)
        ex.add_node(resp.node)
        spin = Spinner(ex)
        try:
            # commands reach the coils: the current settles at R^-1 u (3 V / 281 ohm)
            assert wait_until(lambda: resp.cur and abs(resp.cur[-1].current[0] - 3.0 / 281.0)
                              < 1e-4, 60.0), graph.nodes[0].lines[-5:]
            assert wait_until(lambda: int(counters(resp).get("accepted", "0")) > 500, 10.0)
            # stamps are the samples' true times: the newest is never far behind the wall
            # clock (the old tick counter fell 0.6 s behind per second under this load)
            assert wait_until(lambda: 0 <= lag(resp) < 50e6, 10.0), lag(resp)
            t = timing(resp)
            assert int(t["published"]) > 0 and "overruns" in t and "command_age_p99_ms" in t

            # bad stamps over DDS: an hour ahead, and one older than the newest accepted
            stamp = resp.pos[-1].header.stamp
            stale0 = int(counters(resp)["rejected_stale"])
            future = Time(sec=stamp.sec + 3600, nanosec=stamp.nanosec)
            resp.send([1.0, 1.0], future)
            resp.send([1.0, 1.0], Time(sec=stamp.sec - 1, nanosec=stamp.nanosec))
            assert wait_until(lambda: int(counters(resp)["rejected_stale"]) >= stale0 + 2, 10.0)
            # malformed commands with a fresh stamp (sent again until seen: the responder's
            # answer to a newer sample may overtake one, and then it is older: backwards)
            def malformed_seen():
                for bad in ([math.nan, 0.0], [1.0, 2.0, 3.0]):
                    resp.send(bad, resp.pos[-1].header.stamp)
                c = counters(resp)
                return int(c.get("rejected_nonfinite", "0")) >= 1 and \
                    int(c.get("rejected_length", "0")) >= 1
            assert wait_until(malformed_seen, 10.0, poll=0.2)

            # a stalled plant process: plant time catches up with the wall clock
            over0 = int(timing(resp)["overruns"])
            os.kill(plant.proc.pid, signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(plant.proc.pid, signal.SIGCONT)
            assert wait_until(lambda: int(timing(resp)["overruns"]) >= over0 + 500, 10.0)
            assert wait_until(lambda: 0 <= lag(resp) < 50e6, 10.0), lag(resp)

            # silence: the watchdog zeroes the coils within cmd_timeout_s and reports ERROR
            resp.answer = False
            last_sent = time.time_ns()
            assert wait_until(lambda: any(
                s.level == b"\x02" and "watchdog" in s.message
                for s in resp.statuses("plant_simulator: commands")), 10.0)
            assert wait_until(lambda: abs(resp.cur[-1].current[0]) < 1e-4, 5.0)

            def zeroed():
                return [m for m in resp.truth if max(m.coil_voltage) == 0.0
                        and from_msg_time(m.header.stamp) > last_sent - 6e6]
            # the ground truth of those samples may still be on its way: wait for it
            assert wait_until(lambda: zeroed(), 10.0), (
                len(resp.truth), from_msg_time(resp.truth[-1].header.stamp) - last_sent
                if resp.truth else None, timing(resp))
            assert wait_until(lambda: from_msg_time(resp.truth[-1].header.stamp)
                              > last_sent + 50e6, 10.0)      # samples well past the bound
        finally:
            spin.stop()
        assert finite(resp.pos, "position") and finite(resp.cur, "current")
    # after the silence began, no ground-truth sample stamped later than cmd_timeout_s plus
    # the command delay (3 samples), the oldest accepted age and a sample shows the coils on
    # (a stalled plant may skip publications, so the first one seen at 0 V can come later;
    # how soon the watchdog acts is measured in bench/bench_watchdog.py)
    bound = last_sent + (0.010 + 0.005 + (3 + 1) * 0.0005) * 1e9
    late = [m for m in resp.truth if from_msg_time(m.header.stamp) > bound]
    assert late and all(max(map(abs, m.coil_voltage)) == 0.0 for m in late)
    # the stamps step by one sample period (2 kHz) or a whole number of them (overruns)
    steps = np.diff([from_msg_time(m.header.stamp) for m in resp.pos])
    assert np.all(steps % 500_000 == 0) and np.all(steps > 0)


def lockstep_run(ctx, samples, seed):
    """Drive a lock-step plant process for ``samples`` samples; return its messages."""
    with Graph(dict(os.environ), echo=False) as graph:
        graph.start("plant", "plant_simulator", plant_args(clock_mode="lockstep", seed=seed))
        resp = Responder(ctx, voltage=[0.0, 0.0], kick_at_ns=2_000_000)
        ex = EventsExecutor(context=ctx)
        ex.add_node(resp.node)
        spin = Spinner(ex)
        try:
            # both topics: a sample's currents may arrive after the next position (no order
            # across topics)
            assert wait_until(lambda: min(len({from_msg_time(m.header.stamp) for m in msgs})
                                          for msgs in (resp.pos, resp.cur)) >= samples + 1,
                              120.0), graph.nodes[0].lines[-5:]
        finally:
            spin.stop()
        resp.node.destroy_node()
    by_stamp = {}
    for m in resp.pos:
        by_stamp.setdefault(from_msg_time(m.header.stamp), m.position)
    cur = {}
    for m in resp.cur:
        cur.setdefault(from_msg_time(m.header.stamp), tuple(m.current))
    clock = [from_msg_time(c.clock) for c in resp.clock]
    keys = sorted(set(by_stamp) & set(cur))[:samples]
    return keys, [by_stamp[k] for k in keys], [cur[k] for k in keys], clock


def test_lockstep_runs_with_one_seed_publish_identical_messages(ros_context, setup1, forces1):
    n = 300
    k1, z1, i1, c1 = lockstep_run(ros_context, n, seed=5)
    k2, z2, i2, c2 = lockstep_run(ros_context, n, seed=5)
    assert k1 == k2 == [k * 500_000 for k in range(n)]
    assert z1 == z2 and i1 == i2                    # bit for bit
    assert max(z1) > 1e-3                           # the kick flew
    assert sorted(set(c1))[:n] == k1                # /clock ticks once per sample
    # the same core in-process gives the same measurements
    flat = load_params([share_dir() / "params" / "plant_simulator.yaml"], "plant_simulator")
    flat["seed"] = 5
    plant = MagneticPlant(setup1, forces1, PlantSettings.from_flat(flat))
    plant.command_kick(peak_voltage=20.0, start_time=2e-3)
    z_core = []
    for _ in range(n):
        z_core.append(plant.measure().position)
        plant.command_coils([0.0, 0.0])
        plant.advance()
    assert z_core == z1
