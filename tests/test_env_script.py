"""The one environment script: `source .venv/setup.bash` is all a ROS tool needs.

From a bare environment (no ROS variable, PATH without the venv) the script alone must let a
process find the package and its executables through the ament index (as `ros2 pkg
executables` and `ros2 run` do), resolve the project's interface types, and start a node
that a second process, in the same sourced shell, hears over DDS on this machine.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from kickcatch_ros.bootstrap import setup_script

pytestmark = pytest.mark.ros
VENV = Path(sys.prefix)
SCRIPT = VENV / "setup.bash"

PROBE = r"""
import json, os, shutil
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from kickcatch_interfaces.msg import ProofMassPosition
ProofMassPosition.__class__.__import_type_support__()   # loads the C type support
pfx = get_package_prefix("kickcatch_ros")
lib = os.path.join(pfx, "lib", "kickcatch_ros")
print(json.dumps({
    "prefix": pfx, "share": get_package_share_directory("kickcatch_ros"),
    "executables": sorted(e for e in os.listdir(lib) if os.access(os.path.join(lib, e), os.X_OK)),
    "interfaces_prefix": get_package_prefix("kickcatch_interfaces"),
    "type": ProofMassPosition.__name__,
    "python": shutil.which("python"), "kickcatch": shutil.which("kickcatch"),
    "env": {k: os.environ.get(k) for k in ("AMENT_PREFIX_PATH", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                         "ROS_DOMAIN_ID")}}))
"""

LISTEN = r"""
import rclpy, sys
from kickcatch_interfaces.msg import ProofMassPosition
rclpy.init()
n = rclpy.create_node("env_probe")
got = []
n.create_subscription(ProofMassPosition, "magnetic/position", got.append, 10)
import time
end = time.monotonic() + 60
while len(got) < 20 and time.monotonic() < end:
    rclpy.spin_once(n, timeout_sec=0.1)
print(len(got))
"""


def bare_env():
    """What a fresh login shell has: no ROS variable, no venv on PATH."""
    return {"HOME": os.environ.get("HOME", "/tmp"), "PATH": "/usr/bin:/bin",
            "LANG": "C.UTF-8", "TMPDIR": os.environ.get("TMPDIR", "/tmp")}


def sourced(cmd, timeout=120):
    return subprocess.run(["bash", "-c", f"source '{SCRIPT}' && {cmd}"], env=bare_env(),
                          capture_output=True, text=True, timeout=timeout)


def test_the_script_is_written_by_setup_and_is_what_kickcatch_env_prints():
    assert SCRIPT.is_file(), "make setup writes .venv/setup.bash"
    assert SCRIPT.read_text() == setup_script(VENV)
    out = subprocess.run([str(VENV / "bin" / "kickcatch"), "env"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout == SCRIPT.read_text()


def test_sourced_alone_it_resolves_the_package_executables_and_types():
    res = sourced(f"python - <<'EOF'\n{PROBE}\nEOF")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.strip().splitlines()[-1])
    assert Path(doc["prefix"]) == VENV and Path(doc["interfaces_prefix"]) == VENV
    assert {"plant_simulator", "magnetic_controller", "trajectory_planner", "tour",
            "sphere_controller", "recorder", "replayer", "open_loop_kick"} <= set(doc["executables"])
    assert (Path(doc["share"]) / "params" / "plant_simulator.yaml").is_file()
    assert doc["type"] == "ProofMassPosition"
    assert Path(doc["python"]).parent == VENV / "bin" and doc["kickcatch"]
    env = doc["env"]
    assert env["AMENT_PREFIX_PATH"].split(":")[0] == str(VENV)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 1 <= int(env["ROS_DOMAIN_ID"]) <= 100


def test_sourcing_twice_changes_nothing_and_user_values_are_kept():
    res = sourced(f"a=$(env | sort); source '{SCRIPT}'; b=$(env | sort); "
                  '[ "$a" = "$b" ] && echo same')
    assert res.stdout.strip() == "same", res.stderr
    res = subprocess.run(["bash", "-c", f"source '{SCRIPT}' && echo $ROS_DOMAIN_ID "
                          "$ROS_AUTOMATIC_DISCOVERY_RANGE"],
                         env={**bare_env(), "ROS_DOMAIN_ID": "42",
                              "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"},
                         capture_output=True, text=True)
    assert res.stdout.split() == ["42", "SUBNET"]


def test_a_node_started_through_the_ament_index_is_heard_in_the_same_shell():
    """`ros2 run kickcatch_ros plant_simulator` as ros2run does it (prefix/lib/pkg/exe),
    and a listener in a second process of the same shell."""
    cmd = ('exe="$(python -c \'from ament_index_python.packages import get_package_prefix as p;'
           ' print(p("kickcatch_ros"))\')/lib/kickcatch_ros/plant_simulator"; '
           'share="$(python -c \'from ament_index_python.packages import get_package_share_directory'
           ' as s; print(s("kickcatch_ros"))\')/params"; '
           '"$exe" --ros-args --params-file "$share/plant_simulator.yaml" '
           '--params-file "$share/magnetic_actuator.yaml" -p clock_mode:=realtime '
           '>/dev/null 2>&1 & pid=$!; '
           f"python - <<'EOF'\n{LISTEN}\nEOF\n"
           'kill -INT $pid; wait $pid')
    res = sourced(cmd, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    assert int(res.stdout.split()[0]) >= 20, res.stdout
