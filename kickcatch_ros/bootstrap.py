"""Set-up steps run by the Makefile inside the project's virtual environment.

Standard library only: these steps run before the project is installed.

    python -m kickcatch_ros.bootstrap fix-wheel-paths
    python -m kickcatch_ros.bootstrap build-interfaces
    python -m kickcatch_ros.bootstrap install-layout   (also writes <venv>/setup.bash)

Each step names itself in its error messages and exits non-zero on failure.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGE = "kickcatch_ros"
# The ROS wheels were built in a manylinux image whose Python lived here; the
# exported CMake targets of every interface package still name its headers.
WHEEL_BUILD_PYTHON = "/opt/python/cp311-cp311"


class StepError(RuntimeError):
    """A set-up step failed; the message names the step and the cause."""


def prefix() -> Path:
    """The install prefix: the virtual environment running this module."""
    return Path(sys.prefix)


def fix_wheel_paths(pfx: Path) -> int:
    """Point the wheels' exported include directories at this venv's Python.

    The ``*__rosidl_generator_pyExport.cmake`` files of the ROS wheels list
    ``/opt/python/cp311-cp311/include/python3.11`` and that image's numpy
    headers as INTERFACE_INCLUDE_DIRECTORIES. CMake rejects an imported target
    whose include directory does not exist, so a package depending on
    std_msgs fails to configure. The right paths are this interpreter's
    headers and this venv's numpy headers. Returns the number of files fixed.
    """
    import numpy  # the wheels' own dependency, installed before this step

    py_include = sysconfig.get_paths()["include"]
    if not Path(py_include, "Python.h").is_file():
        raise StepError(f"fix-wheel-paths: no Python.h in {py_include}; install the Python headers")
    ver = f"python{sys.version_info.major}.{sys.version_info.minor}"
    replace = {
        f"{WHEEL_BUILD_PYTHON}/include/{ver}": py_include,
        f"{WHEEL_BUILD_PYTHON}/lib/{ver}/site-packages/numpy/_core/include": numpy.get_include(),
    }
    fixed = 0
    for path in sorted((pfx / "share").glob("*/cmake/*Export.cmake")):
        text = path.read_text()
        new = text
        for old, good in replace.items():
            new = new.replace(old, good)
        if new != text:
            path.write_text(new)
            fixed += 1
    leftover = [p for p in (pfx / "share").glob("*/cmake/*Export.cmake")
                if WHEEL_BUILD_PYTHON in p.read_text()]
    if leftover:
        raise StepError(f"fix-wheel-paths: unknown build paths remain in {leftover[0]}")
    return fixed


def _run(step: str, cmd: list[str], env: dict[str, str]) -> None:
    print(f"[{step}] {' '.join(cmd)}", flush=True)
    proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if proc.returncode != 0:
        sys.stdout.write(proc.stdout[-8000:])
        raise StepError(f"{step}: '{cmd[0]} {cmd[1]}' exited with {proc.returncode} (output above)")


def build_interfaces(pfx: Path, src: Path, build: Path) -> None:
    """Configure, build and install the rosidl package ``src`` into ``pfx``."""
    if shutil.which("cmake") is None:
        raise StepError("build-interfaces: cmake not found; install cmake (Debian: apt-get install cmake)")
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = str(pfx)
    env["CMAKE_PREFIX_PATH"] = str(pfx)
    env["PATH"] = f"{pfx / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    configure = [
        "cmake", "-S", str(src), "-B", str(build),
        f"-DCMAKE_INSTALL_PREFIX={pfx}", f"-DCMAKE_PREFIX_PATH={pfx}",
        f"-DPython3_EXECUTABLE={pfx / 'bin' / 'python'}", "-DPython3_FIND_VIRTUALENV=ONLY",
        "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release",
    ]
    _run("build-interfaces/configure", configure, env)
    _run("build-interfaces/build", ["cmake", "--build", str(build), "--parallel", "2"], env)
    _run("build-interfaces/install", ["cmake", "--install", str(build)], env)


WRAPPER = """#!{python}
# Installed by kickcatch_ros (like an ament_python console script, symlink-install style):
# runs the node executable from the source tree with this environment's Python.
import runpy
import sys

from kickcatch_ros.rosenv import ensure_ros_env

ensure_ros_env()
sys.argv[0] = {source!r}
runpy.run_path({source!r}, run_name="__main__")
"""


def install_layout(pfx: Path, repo: Path = REPO) -> list[Path]:
    """Lay the package out in ``pfx`` where ros2run and ament_index look.

    - ``share/ament_index/resource_index/packages/kickcatch_ros`` (registration)
    - ``share/kickcatch_ros/package.xml`` and ``share/kickcatch_ros/params/*.yaml``
    - ``lib/kickcatch_ros/<exe>`` for every executable in ``nodes/``
    Returns the installed executables.
    """
    index = pfx / "share" / "ament_index" / "resource_index" / "packages"
    index.mkdir(parents=True, exist_ok=True)
    (index / PACKAGE).write_text("")
    share = pfx / "share" / PACKAGE
    (share / "params").mkdir(parents=True, exist_ok=True)
    shutil.copy2(repo / "package.xml", share / "package.xml")
    for stale in (share / "params").glob("*.yaml"):
        stale.unlink()
    for yaml_file in sorted((repo / "params").glob("*.yaml")):
        shutil.copy2(yaml_file, share / "params" / yaml_file.name)
    lib = pfx / "lib" / PACKAGE
    if lib.exists():
        shutil.rmtree(lib)
    lib.mkdir(parents=True)
    installed = []
    for node in sorted((repo / "nodes").iterdir()):
        if node.is_file() and os.access(node, os.X_OK) and not node.name.startswith("_"):
            exe = lib / node.name
            exe.write_text(WRAPPER.format(python=pfx / "bin" / "python", source=str(node)))
            exe.chmod(0o755)
            installed.append(exe)
    if not installed:
        raise StepError(f"install-layout: no executable files in {repo / 'nodes'}")
    return installed


SETUP_SCRIPT = """\
# kickcatch_ros: what ROS 2 tools (ros2cli, rqt, Foxglove bridges) need to use this venv.
# Written by `make setup`; `kickcatch env` prints the same. Usage:  source {pfx}/setup.bash
_kc_prefix="{pfx}"
case ":${{AMENT_PREFIX_PATH:-}}:" in
  *":$_kc_prefix:"*) ;;
  *) export AMENT_PREFIX_PATH="$_kc_prefix${{AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}}" ;;
esac
case ":$PATH:" in
  *":$_kc_prefix/bin:"*) ;;
  *) export PATH="$_kc_prefix/bin:$PATH" ;;
esac
unset _kc_prefix
# DDS stays on this machine unless you open it (see README)
export ROS_AUTOMATIC_DISCOVERY_RANGE="${{ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}}"
# a ROS domain of this shell's own unless one is set; `kickcatch launch --keep-domain` joins it
export ROS_DOMAIN_ID="${{ROS_DOMAIN_ID:-$(( $$ % 100 + 1 ))}}"
"""


def setup_script(pfx: Path) -> str:
    """The text of ``<pfx>/setup.bash`` (bash or zsh; sourcing it twice changes nothing)."""
    return SETUP_SCRIPT.format(pfx=pfx)


def write_setup_script(pfx: Path) -> Path:
    path = pfx / "setup.bash"
    path.write_text(setup_script(pfx))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m kickcatch_ros.bootstrap")
    parser.add_argument("step", choices=["fix-wheel-paths", "build-interfaces", "install-layout"])
    parser.add_argument("--prefix", type=Path, default=prefix())
    parser.add_argument("--src", type=Path, default=REPO / "msg_schemas")
    parser.add_argument("--build", type=Path, default=REPO / "build" / "msg_schemas")
    args = parser.parse_args(argv)
    try:
        if args.step == "fix-wheel-paths":
            print(f"[fix-wheel-paths] fixed {fix_wheel_paths(args.prefix)} exported CMake files")
        elif args.step == "build-interfaces":
            build_interfaces(args.prefix, args.src, args.build)
        else:
            for exe in install_layout(args.prefix):
                print(f"[install-layout] {exe}")
            print(f"[install-layout] {write_setup_script(args.prefix)}")
    except StepError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
