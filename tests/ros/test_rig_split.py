"""Rig PC and control PC: plant_simulator in one Linux network namespace, the controller and
the recorder in another, joined by a veth pair only; discovery by ROS_STATIC_PEERS (no
multicast), DDS over UDP only (no shared memory across the "hosts"). Skips, with the reason,
where network namespaces cannot be created."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import rclpy  # noqa: F401  (ROS is no option here: a missing rclpy fails the suite)
from test_bag import by_stamp, has_lines, plant_args, recorder_args, ros_args  # noqa: E402
from test_replay_controller import library  # noqa: E402,F401  (fixture)

from kickcatch_ros.bag import Bag  # noqa: E402
from kickcatch_ros.launch import Graph  # noqa: E402
from kickcatch_ros.ros.topics import header_stamp_ns  # noqa: E402

pytestmark = pytest.mark.ros
# RFC 2544's benchmarking range, used only inside this test's own namespaces
RIG_IP, CTL_IP = "198.18.0.1", "198.18.0.2"
COIL, POS = "/magnetic/cmd/coil_voltage", "/magnetic/position"
SEND_GOAL = str(Path(__file__).resolve().parents[1] / "send_goal.py")
# plant time of the move: late enough that the goal sender, started after the controller, is
# discovered before it (up to ~2 s of wall time here; the lock-step graph runs at RTF ~0.5)
GOAL_AT_S = 4.0


def _ip(*args):
    return subprocess.run(["ip", *args], capture_output=True, text=True)


@pytest.fixture
def hosts():
    """Two namespaces 'rig' and 'ctl' joined by one veth pair; removed afterwards."""
    tag = os.environ["ROS_DOMAIN_ID"]
    rig, ctl, vr, vc = f"kcrig{tag}", f"kcctl{tag}", f"kcr{tag}", f"kcc{tag}"
    steps = [("netns", "add", rig), ("netns", "add", ctl),
             ("link", "add", vr, "type", "veth", "peer", "name", vc),
             ("link", "set", vr, "netns", rig), ("link", "set", vc, "netns", ctl),
             ("-n", rig, "addr", "add", f"{RIG_IP}/30", "dev", vr),
             ("-n", ctl, "addr", "add", f"{CTL_IP}/30", "dev", vc),
             ("-n", rig, "link", "set", vr, "up"), ("-n", ctl, "link", "set", vc, "up"),
             ("-n", rig, "link", "set", "lo", "up"), ("-n", ctl, "link", "set", "lo", "up")]

    def remove():
        _ip("netns", "del", rig)
        _ip("netns", "del", ctl)

    for step in steps:
        try:
            r = _ip(*step)
        except FileNotFoundError:
            pytest.skip("network namespaces cannot be created here: no 'ip' command (iproute2)")
        if r.returncode != 0:
            remove()
            pytest.skip(f"network namespaces cannot be created here: 'ip {' '.join(step)}' "
                        f"failed: {r.stderr.strip()}")
    yield {"rig": rig, "ctl": ctl, "veth": vr}
    remove()


def host_env(peer: str) -> dict:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS=peer,
               FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
    return env


def veth_bytes(hosts) -> int:
    r = _ip("-n", hosts["rig"], "-s", "-j", "link", "show", hosts["veth"])
    import json
    stats = json.loads(r.stdout)[0]["stats64"]
    return int(stats["rx"]["bytes"]) + int(stats["tx"]["bytes"])


def lockstep_run(bag_dir, library_file, hosts=None) -> Bag:
    """A lock-step move 2.51 -> 5.07 mm started by a latched goal at plant time GOAL_AT_S;
    with ``hosts`` the plant runs in 'rig' and everything else in 'ctl'."""
    rig = ["ip", "netns", "exec", hosts["rig"]] if hosts else []
    ctl = ["ip", "netns", "exec", hosts["ctl"]] if hosts else []
    env_rig, env_ctl = (host_env(CTL_IP), host_env(RIG_IP)) if hosts else (None, None)
    with Graph(dict(os.environ), echo=False) as g:
        rec = g.start("recorder", "recorder", recorder_args(bag_dir, topics=f"{COIL},{POS}"),
                      prefix=ctl, env=env_ctl)
        time.sleep(2.0)   # discovery: the recorder meets the plant before sample 0
        plant = g.start("plant", "plant_simulator",
                        plant_args(seed=5, initial_state="equilibrium0"), prefix=rig, env=env_rig)
        ctl_node = g.start("controller", "magnetic_controller",
                           ros_args(use_sim_time=True, library_file=str(library_file)),
                           prefix=ctl, env=env_ctl)
        sender = subprocess.Popen([*ctl, sys.executable, SEND_GOAL, "1", str(GOAL_AT_S), "120"],
                                  env=env_ctl or dict(os.environ), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            end = time.monotonic() + 240.0
            while not has_lines(ctl_node, "from the goal topic") and time.monotonic() < end:
                time.sleep(0.1)
            assert has_lines(ctl_node, "from the goal topic"), ctl_node.lines[-10:]
            # on time: a goal that arrived after its start_time would start later
            assert not has_lines(ctl_node, "goal topic:"), ctl_node.lines[-10:]
            time.sleep(4.0)   # > 0.1 s of plant time at the lock-step graph's RTF
        finally:
            os.killpg(sender.pid, signal.SIGTERM)
            sender.wait(10)
        os.killpg(rec.proc.pid, signal.SIGINT)
        assert rec.proc.wait(30) == 0, rec.lines[-10:]
        # a lost handshake (the controller over 5 s late) makes a run irreproducible: by name
        assert not any("lost command" in ln for ln in plant.lines), plant.lines[-5:]
    return Bag(bag_dir)


def test_lockstep_across_two_hosts_is_bit_identical_to_one_host(hosts, library, tmp_path):
    before = veth_bytes(hosts)
    split = lockstep_run(tmp_path / "split", library, hosts)
    carried = veth_bytes(hosts) - before
    single = lockstep_run(tmp_path / "single", library)
    a, b = by_stamp(split, COIL), by_stamp(single, COIL)
    t0 = round(GOAL_AT_S * 1e9)
    window = [s for s in range(t0, t0 + 100_000_001, 500_000)]   # the move's first 100 ms
    assert all(s in a and s in b for s in window), (len(a), len(b))
    assert all(a[s] == b[s] for s in window)                     # bit for bit
    volts = [split.decode(m).voltage for m in split.messages([COIL])
             if header_stamp_ns(m.data) in window]
    assert max(max(abs(v) for v in u) for u in volts) > 0.5       # the move drove the coils
    # every sample and command crossed the veth pair (UDP, no shared memory between hosts)
    assert carried > 500 * len(window), carried


def test_realtime_loop_across_two_hosts(hosts, tmp_path):
    """Real time, defaults: the plant in 'rig' applies the commands of a controller in 'ctl'."""
    env_rig, env_ctl = host_env(CTL_IP), host_env(RIG_IP)
    rig, ctl = ["ip", "netns", "exec", hosts["rig"]], ["ip", "netns", "exec", hosts["ctl"]]
    before = veth_bytes(hosts)
    with Graph(dict(os.environ), echo=False) as g:
        rec = g.start("recorder", "recorder", recorder_args(
            tmp_path / "rt", use_sim_time=False, topics="/diagnostics"), prefix=ctl, env=env_ctl)
        g.start("plant", "plant_simulator", plant_args(clock_mode="realtime"),
                prefix=rig, env=env_rig)
        g.start("controller", "magnetic_controller", ros_args(), prefix=ctl, env=env_ctl)
        time.sleep(8.0)
        os.killpg(rec.proc.pid, signal.SIGINT)
        assert rec.proc.wait(30) == 0, rec.lines[-10:]
    carried = veth_bytes(hosts) - before
    bag = Bag(tmp_path / "rt")
    timing, loop = {}, {}
    for m in bag.messages(["/diagnostics"]):
        for st in bag.decode(m).status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name == "plant_simulator: timing":
                timing = values
            elif st.name == "magnetic_controller: loop":
                loop = values
    assert int(timing["published"]) > 2000 and int(timing["applied"]) > 1000, timing
    assert int(loop["steps"]) > 1000 and loop["command_delay_samples"] == "3", loop
    assert carried > 200 * int(timing["applied"]), carried
