"""The installed layout is what ros2run and ament_index expect."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from kickcatch_ros import bootstrap
from kickcatch_ros.launch import LaunchError, executable, package_prefix

REPO = Path(__file__).resolve().parent.parent
NODES = sorted(p.name for p in (REPO / "nodes").iterdir() if os.access(p, os.X_OK))


def test_package_is_registered_in_the_ament_index():
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    assert Path(get_package_prefix("kickcatch_ros")) == Path(sys.prefix)
    share = Path(get_package_share_directory("kickcatch_ros"))
    assert (share / "package.xml").is_file()
    assert {p.name for p in (share / "params").glob("*.yaml")} == {
        p.name for p in (REPO / "params").glob("*.yaml")}


@pytest.mark.parametrize("name", NODES)
def test_every_node_is_an_executable_where_ros2run_looks(name):
    # ros2run: <prefix of the package>/lib/<package>/<executable>, executable file
    exe = package_prefix() / "lib" / "kickcatch_ros" / name
    assert exe.is_file() and os.access(exe, os.X_OK)
    assert exe.read_text().startswith(f"#!{sys.prefix}/bin/python")
    assert executable(name) == exe


def test_interfaces_are_registered_too():
    from ament_index_python.packages import get_package_share_directory
    share = Path(get_package_share_directory("kickcatch_interfaces"))
    assert (share / "msg" / "CoilVoltageCommand.msg").is_file()


def test_unknown_executable_names_what_exists():
    with pytest.raises(LaunchError, match="no executable 'nope'.*plant_simulator"):
        executable("nope")


def test_kickcatch_run_starts_a_node_executable():
    # an invalid parameter makes the node exit at once with a clear error
    proc = subprocess.run([sys.prefix + "/bin/kickcatch", "run", "plant_simulator", "--ros-args",
                           "-p", "setup:=setup9"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "unknown setup 'setup9'" in proc.stderr


def test_install_layout_into_a_fresh_prefix(tmp_path):
    installed = bootstrap.install_layout(tmp_path)
    assert sorted(p.name for p in installed) == NODES
    assert (tmp_path / "share/ament_index/resource_index/packages/kickcatch_ros").is_file()
    assert (tmp_path / "share/kickcatch_ros/params/plant_simulator.yaml").is_file()
    wrapper = (tmp_path / "lib/kickcatch_ros/plant_simulator").read_text()
    assert str(REPO / "nodes" / "plant_simulator") in wrapper


def test_fix_wheel_paths_rewrites_the_build_machine_include(tmp_path):
    cmake = tmp_path / "share/std_msgs/cmake"
    cmake.mkdir(parents=True)
    f = cmake / "export_std_msgs__rosidl_generator_pyExport.cmake"
    f.write_text(f'INTERFACE_INCLUDE_DIRECTORIES "{bootstrap.WHEEL_BUILD_PYTHON}/include/'
                 f'python3.11;{bootstrap.WHEEL_BUILD_PYTHON}/lib/python3.11/site-packages/'
                 'numpy/_core/include"\n')
    assert bootstrap.fix_wheel_paths(tmp_path) == 1
    text = f.read_text()
    assert bootstrap.WHEEL_BUILD_PYTHON not in text
    for inc in text.split('"')[1].split(";"):
        assert Path(inc).is_dir()
    assert bootstrap.fix_wheel_paths(tmp_path) == 0   # idempotent
