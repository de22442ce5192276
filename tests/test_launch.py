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
