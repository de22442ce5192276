"""The plant in its own OS process, driven from this test process over real DDS."""
import math
import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
# The events executor keeps up with kHz topics in one Python process; the default does not.
from rclpy.experimental import EventsExecutor  # noqa: E402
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


def test_realtime_plant_obeys_commands_and_its_watchdog_fires(ros_context):
    with Graph(dict(os.environ), echo=False) as graph:
        # 1 kHz and no ground truth: this test process must keep up with every message
        graph.start("plant", "plant_simulator", plant_args(clock_mode="realtime",
                                                           cmd_timeout_s=0.05,
                                                           stale_command_s=10.0,
                                                           sample_rate_hz=1000.0,
                                                           publish_ground_truth="false"))
        # a command every 5 ms keeps the 50 ms watchdog fed even on a loaded machine
        resp = Responder(ros_context, voltage=[3.0, 3.0], every=5)
        ex = EventsExecutor(context=ros_context)
        ex.add_node(resp.node)
        spin = Spinner(ex)
        try:
            # commands reach the coils: the current settles at R^-1 u (3 V / 281 ohm)
            # (the first answers after start-up may be stale while the plant warms up)
            assert wait_until(lambda: resp.cur and abs(resp.cur[-1].current[0] - 3.0 / 281.0)
                              < 1e-4, 60.0), graph.nodes[0].lines[-5:]
            # bad commands over DDS are rejected and counted, nothing breaks
            stamp = resp.pos[-1].header.stamp
            resp.send([math.nan, 0.0], stamp)
            resp.send([1.0, 2.0, 3.0], stamp)
            assert wait_until(lambda: any(
                {kv.key: kv.value for kv in s.values}.get("rejected_nonfinite") == "1"
                and {kv.key: kv.value for kv in s.values}.get("rejected_length") == "1"
                for s in resp.statuses("plant_simulator: commands")), 10.0)
            # silence: the watchdog zeroes the coils and reports ERROR
            resp.answer = False
            assert wait_until(lambda: any(
                s.level == b"\x02" and "watchdog" in s.message
                for s in resp.statuses("plant_simulator: commands")), 10.0), [
                    (s.level, s.message) for s in resp.statuses("plant_simulator: commands")][-3:]
            assert wait_until(lambda: abs(resp.cur[-1].current[0]) < 1e-4, 5.0)
        finally:
            spin.stop()
        assert finite(resp.pos, "position") and finite(resp.cur, "current")
        rates = np.diff([from_msg_time(m.header.stamp) for m in resp.pos]) * 1e-9
        assert np.median(rates) == pytest.approx(1e-3, rel=0.2)     # 1 kHz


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
