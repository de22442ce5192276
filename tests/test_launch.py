"""`kickcatch launch magnetic`: one process per node, clean stop on a signal, failure on a death."""
import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.ros
KICKCATCH = sys.prefix + "/bin/kickcatch"


def start():
    return subprocess.Popen([KICKCATCH, "launch", "magnetic", "--lockstep", "--keep-domain"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ))


def wait_for_nodes(proc, names, timeout=120.0):
    """Read the launcher's output until every node has logged a line prefixed [name]."""
    seen, lines, end = set(), [], time.monotonic() + timeout
    while time.monotonic() < end and seen != set(names):
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        seen |= {n for n in names if line.startswith(f"[{n}]")}
    assert seen == set(names), "".join(lines[-20:])
    return lines


def children(pid):
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


NODES = ("plant_simulator", "trajectory_planner", "magnetic_controller")


def test_each_node_is_its_own_process_and_sigterm_stops_all_cleanly():
    proc = start()
    try:
        wait_for_nodes(proc, NODES)
        kids = children(proc.pid)
        assert len(kids) == 3
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
        time.sleep(0.5)
        assert all(not os.path.exists(f"/proc/{k}") or
                   open(f"/proc/{k}/stat").read().split()[2] == "Z" for k in kids)
    finally:
        proc.kill()


def test_a_node_that_dies_ends_the_launch_with_an_error():
    proc = start()
    try:
        wait_for_nodes(proc, NODES)
        os.kill(children(proc.pid)[-1], signal.SIGKILL)
        assert proc.wait(timeout=60) == 1
        assert "exited with" in proc.stdout.read()
    finally:
        proc.kill()


def test_a_bad_parameter_ends_the_launch_with_exit_2_and_one_line():
    proc = subprocess.run([KICKCATCH, "launch", "magnetic", "-p", "sample_rate_hz:=-5.0"],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    out = proc.stdout + proc.stderr
    assert "plant_simulator: error: parameter 'sample_rate_hz'" in out
    assert "Traceback" not in out


def test_hardware_launch_leaves_the_plant_to_a_rig_driver_and_closes_the_loop_over_it(
        ros_context, tmp_path):
    """`kickcatch launch magnetic --hardware` starts planner and controller but no
    plant_simulator; the magnetic driver (fed by the scripted fake device, started apart as
    on a rig PC) takes its place: the controller steps on the driver's samples and the
    driver applies its commands to the device."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.experimental import EventsExecutor
    from ros_helpers import DEEP, Spinner, wait_until

    import fake_device
    from kickcatch_ros.launch import share_dir

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (os.path.dirname(__file__),
                                                    env.get("PYTHONPATH")) if p)
    record = tmp_path / "device_record.txt"
    driver = subprocess.Popen(
        [KICKCATCH, "run", "magnetic_driver", "--ros-args", "--params-file",
         str(share_dir() / "params" / "magnetic_driver.yaml"),
         "-p", "device:=fake_device:FakeDevice", "-p", f"device_config:={record}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    launch = subprocess.Popen([KICKCATCH, "launch", "magnetic", "--hardware", "--keep-domain"],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env=env, start_new_session=True)
    node = rclpy.create_node("hw_probe", context=ros_context)
    diag = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, DEEP)
    ex = EventsExecutor(context=ros_context)
    ex.add_node(node)
    spin = Spinner(ex)

    def value(status, key):
        st = [s for a in list(diag) for s in a.status if s.name == status]
        return int({kv.key: kv.value for kv in st[-1].values}.get(key, 0)) if st else 0
    try:
        lines = wait_for_nodes(launch, ("trajectory_planner", "magnetic_controller"))
        assert any("--hardware: no plant_simulator" in ln for ln in lines)
        assert len(children(launch.pid)) == 2
        assert wait_until(lambda: value("magnetic_controller: loop", "steps") > 1000, 60.0)
        assert wait_until(lambda: value("magnetic_driver: commands", "accepted") > 1000, 30.0)
        assert fake_device.read_record(record)["w"]          # the device got the writes
    finally:
        spin.stop()
        node.destroy_node()   # (an rclpy node outlives its context in the DDS graph)
        for p in (launch, driver):
            p.send_signal(signal.SIGINT)
        assert launch.wait(timeout=60) == 0 and driver.wait(timeout=30) == 0
