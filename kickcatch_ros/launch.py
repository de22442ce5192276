"""Start node executables as separate OS processes (no rclpy import).

Resolves executables as ros2run does: ``<prefix>/lib/kickcatch_ros/<exe>``
of the package registered in the ament index. A :class:`Graph` runs several
nodes, prefixes each output line with the node's name, forwards SIGINT and
SIGTERM, and reports a node that died.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from kickcatch_ros import actuators
from kickcatch_ros.rosenv import ensure_ros_env

__all__ = ["Graph", "LaunchError", "executable", "share_dir", "start_graph"]

PACKAGE = "kickcatch_ros"


class LaunchError(RuntimeError):
    """An executable cannot be found or a node failed."""


def package_prefix(env: dict[str, str] | None = None, package: str = PACKAGE) -> Path:
    """First prefix on AMENT_PREFIX_PATH where ``package`` is registered (as ament_index does)."""
    env = ensure_ros_env(dict(os.environ if env is None else env))
    for pfx in env["AMENT_PREFIX_PATH"].split(os.pathsep):
        if (Path(pfx) / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return Path(pfx)
    raise LaunchError(f"package '{package}' is not in the ament index of AMENT_PREFIX_PATH="
                      f"{env['AMENT_PREFIX_PATH']} (run 'make setup')")


def executable(name: str, env: dict[str, str] | None = None) -> Path:
    """Path of node executable ``name`` as ros2run finds it."""
    lib = package_prefix(env) / "lib" / PACKAGE
    exe = lib / name
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        have = sorted(p.name for p in lib.iterdir()) if lib.is_dir() else []
        raise LaunchError(f"no executable '{name}' in {lib}; available: {have}")
    return exe


def share_dir(env: dict[str, str] | None = None) -> Path:
    """``<prefix>/share/kickcatch_ros`` (installed params live in ``params/``)."""
    return package_prefix(env) / "share" / PACKAGE


@dataclass
class Node:
    """One node process of a graph."""

    name: str
    exe: str
    args: list[str] = field(default_factory=list)
    proc: subprocess.Popen | None = None
    lines: list[str] = field(default_factory=list)


class Graph:
    """A set of node processes sharing one environment.

    Output lines go to ``out`` prefixed ``[name]`` and are kept in
    ``node.lines``. Use as a context manager: leaving it stops every node
    (SIGINT, then SIGTERM, then SIGKILL after ``grace_s``).
    """

    def __init__(self, env: dict[str, str], out=sys.stdout, echo: bool = True):
        self.env = env
        self.nodes: list[Node] = []
        self._out = out
        self._echo = echo
        self._lock = threading.Lock()

    def start(self, name: str, exe: str, args: list[str] | None = None, *,
              prefix: list[str] | None = None, env: dict[str, str] | None = None) -> Node:
        """Start node executable ``exe``; ``prefix`` runs it under another command (such as
        ``ip netns exec NAME``), ``env`` replaces the graph's environment for this node."""
        node = Node(name, exe, list(args or []))
        cmd = [*(prefix or ()), str(executable(exe, self.env)), *node.args]
        node.proc = subprocess.Popen(cmd, env=env or self.env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     start_new_session=True)
        threading.Thread(target=self._pump, args=(node,), daemon=True).start()
        self.nodes.append(node)
        return node

    def _pump(self, node: Node) -> None:
        for line in node.proc.stdout:
            line = line.rstrip("\n")
            with self._lock:
                node.lines.append(line)
                if self._echo:
                    print(f"[{node.name}] {line}", file=self._out, flush=True)

    def wait(self, node: Node, timeout: float | None = None) -> int:
        """Wait for ``node`` to exit; raise LaunchError if another node fails first."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            rc = node.proc.poll()
            if rc is not None:
                time.sleep(0.05)  # let the pump thread drain the last lines
                return rc
            for other in self.nodes:
                if other is not node and other.proc.poll() not in (None, 0):
                    raise LaunchError(f"node '{other.name}' exited with {other.proc.returncode}")
            if deadline is not None and time.monotonic() > deadline:
                raise LaunchError(f"node '{node.name}' did not finish within {timeout} s")
            time.sleep(0.05)

    def stop(self, grace_s: float = 5.0) -> dict[str, int]:
        """Stop every node still running; return the exit codes by name."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            alive = [n for n in self.nodes if n.proc.poll() is None]
            for n in alive:
                try:
                    os.killpg(n.proc.pid, sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + grace_s
            while any(n.proc.poll() is None for n in alive) and time.monotonic() < end:
                time.sleep(0.05)
        return {n.name: n.proc.returncode for n in self.nodes}

    def __enter__(self) -> Graph:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def node_args(graph: str, own: str, env: dict[str, str], extra_files=(), overrides=()) -> list[str]:
    """--ros-args for one node: its own file, then the shared '/**' file, user files, -p.

    rclpy applies parameter sections in order of first appearance and -p values join the
    '/**' section, so the node's own file comes first and -p overrides every file.
    """
    params = share_dir(env) / "params"
    args = ["--ros-args", "--params-file", str(params / own),
            "--params-file", str(params / actuators.get(graph).shared_params)]
    for f in extra_files:
        args += ["--params-file", str(Path(f).resolve())]
    for o in overrides:
        args += ["-p", o]
    return args


def realtime_cores(node_name: str) -> tuple[str, ...]:
    """Default pinning of a real-time graph, from the registry: plant on core 0, its
    controller on core 1 (on two cores this lifted the samples answered from 81 % to 93 %,
    bench/bench_realtime.py); a ``-p cpu_core:=...`` override wins."""
    if (os.cpu_count() or 1) < 2:
        return ()
    cores = {n.name: n.core for a in actuators.ACTUATORS.values() for n in a.graph if n.core}
    return (f"cpu_core:={cores[node_name]}",) if node_name in cores else ()


def start_graph(graph: Graph, name: str, lockstep: bool, extra_files=(), overrides=(),
                hardware: bool = False) -> None:
    """Start every node of actuator ``name``'s graph in ``graph``; lock-step nodes follow
    /clock. ``hardware``: start all but the plant simulator, whose place a rig driver
    speaking the contract takes (real time only: a rig has no lock-step)."""
    act = actuators.get(name)
    if hardware and lockstep:
        raise LaunchError("--hardware runs in real time: a rig does not follow /clock")
    mode = "lockstep" if lockstep else "realtime"
    for node in act.graph:
        if hardware and node.plant:
            continue
        pinned = () if lockstep else realtime_cores(node.name)
        if not lockstep and node.plant:
            pinned += act.realtime_plant
        ov = [*node.fixed, *pinned, *overrides]
        sim_time = lockstep and not node.wall_clock
        ov.append(f"clock_mode:={mode}" if node.plant
                  else f"use_sim_time:={'true' if sim_time else 'false'}")
        background = ["nice", "-n", "10"] if not lockstep and node.background else None
        graph.start(node.name, node.executable,
                    node_args(name, node.params, graph.env, extra_files, ov), prefix=background)


def run_until_signal(graph: Graph) -> int:
    """Block until SIGINT/SIGTERM (exit 0 after a clean stop) or until a node dies (exit 1;
    2 when it died of a bad parameter, the nodes' own code for it)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    dead = None
    while not stop.is_set() and dead is None:
        dead = next((n for n in graph.nodes if n.proc.poll() is not None), None)
        stop.wait(0.1)
    codes = graph.stop()
    if dead is not None:
        print(f"[launch] node '{dead.name}' exited with {dead.proc.returncode}; graph stopped",
              file=sys.stderr)
        return 2 if dead.proc.returncode == 2 else 1
    bad = {k: v for k, v in codes.items() if v not in (0, -2, -15, 130)}
    return 1 if bad else 0
