"""The package's layers, from an AST scan of every import in kickcatch_ros/ (issue 12).

Every ``import`` and ``from ... import`` counts, also those inside functions (the CLI
imports its heavy modules lazily); relative imports are resolved, and ``from pkg import
name`` where ``name`` is a submodule of ``pkg`` counts as importing that submodule.
Imports by string (``importlib.import_module``, ``actuators.load``) are not seen: that is
how the registry names code without importing it.

Layers:

* the physics and bag packages (``magnetic``, ``sphere``, ``bag``): plain Python, no
  rclpy, rosidl or message packages, nothing of ``kickcatch_ros.ros``,
  ``kickcatch_ros.app`` or the process launcher (``launch``, ``bootstrap``);
* one actuator does not import the other (shared pieces live in ``kickcatch_ros.rig``);
* the controller nodes load no simulator (plant) module, not even through other modules;
* shared modules import no actuator package;
* no import cycle among kickcatch_ros modules.

A failure lists the offending edges as ``importer (file:line) -> imported``.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = "kickcatch_ros"

PHYSICS = ("kickcatch_ros.magnetic", "kickcatch_ros.sphere", "kickcatch_ros.bag")
ACTUATOR_PACKAGES = ("kickcatch_ros.magnetic", "kickcatch_ros.sphere")
# plain Python modules every layer may use; they know no actuator
SHARED = ("kickcatch_ros.contract", "kickcatch_ros.settings", "kickcatch_ros.rig",
          "kickcatch_ros.cli_types", "kickcatch_ros.rosenv", "kickcatch_ros.actuators")
CONTROLLER_NODES = ("kickcatch_ros.ros.controller_node", "kickcatch_ros.ros.sphere_controller_node",
                    "kickcatch_ros.ros.tour_node", "kickcatch_ros.ros.open_loop_node",
                    "kickcatch_ros.ros.planner_node")
SIMULATORS = ("kickcatch_ros.ros.plant_node", "kickcatch_ros.ros.sphere_plant_node",
              "kickcatch_ros.magnetic.plant", "kickcatch_ros.sphere.plant")
# ROS client libraries, type support and message packages (top-level import names)
ROS_EXACT = {"rclpy", "rcl", "rcutils", "rmw", "rpyutils", "ament_index_python", "launch",
             "launch_ros", "ros2cli", "message_filters", "tf2_ros", "builtin_interfaces",
             "kickcatch_interfaces", "std_msgs", "geometry_msgs", "sensor_msgs", "std_srvs",
             "rosgraph_msgs", "rcl_interfaces", "action_msgs", "unique_identifier_msgs",
             "service_msgs", "type_description_interfaces", "lifecycle_msgs", "diagnostic_msgs",
             "nav_msgs", "trajectory_msgs", "visualization_msgs", "statistics_msgs"}
ROS_PREFIXES = ("rclpy", "rcl_", "rmw_", "rosidl")
ROS_SUFFIXES = ("_msgs", "_srvs", "_interfaces", "_actions")


@dataclass(frozen=True)
class Edge:
    src: str          # importing module
    dst: str          # imported module (a kickcatch_ros module or an external top-level name)
    file: str
    line: int
    lazy: bool        # inside a function

    def __str__(self) -> str:
        return f"{self.src} ({self.file}:{self.line}) -> {self.dst}" + (
            " [inside a function]" if self.lazy else "")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted((ROOT / PKG).rglob("*.py"))
            if "__pycache__" not in p.parts}


MODULES = _modules()


def _resolve(mod: str, is_pkg: bool, level: int, name: str | None) -> str:
    """The absolute module of ``from <level dots><name> import ...`` inside ``mod``."""
    if level == 0:
        return name or ""
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    base = base[:len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _target(name: str) -> str:
    """The deepest kickcatch_ros module a dotted name lies in, or the external top level."""
    if name.split(".")[0] != PKG:
        return name.split(".")[0]
    parts = name.split(".")
    while parts and ".".join(parts) not in MODULES:
        parts.pop()
    return ".".join(parts) or name


def _edges_of(mod: str, source: str, rel: str, is_pkg: bool = False) -> list[Edge]:
    """The imports of module ``mod`` (its ``source``, file ``rel``)."""
    tree = ast.parse(source, filename=rel)
    edges: list[Edge] = []

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for a in child.names:
                    edges.append(Edge(mod, _target(a.name), rel, child.lineno, lazy))
            elif isinstance(child, ast.ImportFrom):
                base = _resolve(mod, is_pkg, child.level, child.module)
                for a in child.names:
                    sub = f"{base}.{a.name}"
                    dst = sub if sub in MODULES else _target(base)
                    edges.append(Edge(mod, dst, rel, child.lineno, lazy))
            visit(child, inner)

    visit(tree, False)
    return [e for e in edges if e.dst != mod]


EDGES = [e for mod, path in MODULES.items()
         for e in _edges_of(mod, path.read_text(), str(path.relative_to(ROOT)),
                            path.name == "__init__.py")]


def _in(name: str, packages) -> bool:
    return any(name == p or name.startswith(p + ".") for p in packages)


def _is_ros(name: str) -> bool:
    top = name.split(".")[0]
    return top in ROS_EXACT or top.startswith(ROS_PREFIXES) or top.endswith(ROS_SUFFIXES)


def _fail(what: str, edges) -> None:
    edges = sorted(set(edges), key=lambda e: (e.src, e.line, e.dst))
    if edges:
        pytest.fail(f"{what} ({len(edges)}):\n  " + "\n  ".join(map(str, edges)), pytrace=False)


# ------------------------------------------------------------------ the scan itself
def test_the_scan_sees_lazy_relative_and_submodule_imports():
    src = ("x = 1\ndef f():\n    from . import plant\n    from .plant import Status\n"
           "    import rclpy.node\nfrom kickcatch_ros import contract\n"
           "from ..bag import Bag\nfrom ..sphere.plant import SpherePlant\n")
    got = {(e.dst, e.lazy) for e in _edges_of("kickcatch_ros.magnetic.probe", src, "probe.py")}
    assert got == {("kickcatch_ros.magnetic.plant", True), ("rclpy", True),
                   ("kickcatch_ros.contract", False), ("kickcatch_ros.bag", False),
                   ("kickcatch_ros.sphere.plant", False)}
    assert len(MODULES) > 50 and len(EDGES) > 200
    assert _resolve("kickcatch_ros.ros.plant_node", False, 2, "magnetic.plant") \
        == "kickcatch_ros.magnetic.plant"


# ------------------------------------------------------------------ the rules
def test_physics_and_bag_packages_import_no_ros_and_no_application():
    _fail("physics/bag modules importing ROS, kickcatch_ros.ros or kickcatch_ros.app",
          [e for e in EDGES if _in(e.src, PHYSICS)
           and (_is_ros(e.dst) or _in(e.dst, ("kickcatch_ros.ros", "kickcatch_ros.app",
                                               "kickcatch_ros.launch", "kickcatch_ros.bootstrap")))])


def test_one_actuator_does_not_import_the_other():
    a, b = ACTUATOR_PACKAGES
    _fail("imports between the two actuator packages",
          [e for e in EDGES if (_in(e.src, (a,)) and _in(e.dst, (b,)))
           or (_in(e.src, (b,)) and _in(e.dst, (a,)))])


def _reachable(start: str) -> dict[str, list[Edge]]:
    """kickcatch_ros modules reachable from ``start`` (module-level and lazy imports), with
    the chain of edges that reaches each."""
    graph: dict[str, list[Edge]] = {}
    for e in EDGES:
        if e.dst in MODULES:
            graph.setdefault(e.src, []).append(e)
    seen: dict[str, list[Edge]] = {start: []}
    todo = [start]
    while todo:
        m = todo.pop()
        for e in graph.get(m, ()):
            if e.dst not in seen:
                seen[e.dst] = seen[m] + [e]
                todo.append(e.dst)
    return seen


def test_controller_nodes_load_no_simulator():
    bad = []
    for node in CONTROLLER_NODES:
        assert node in MODULES, f"{node} is gone: update CONTROLLER_NODES"
        for mod, chain in _reachable(node).items():
            if mod in SIMULATORS:
                bad.append(f"{node} -> {mod} via " + " ; ".join(map(str, chain)))
    if bad:
        pytest.fail("controller nodes that load a simulator module:\n  " + "\n  ".join(bad),
                    pytrace=False)


def test_shared_modules_import_no_actuator_package():
    for m in SHARED:
        assert m in MODULES, f"{m} is gone: update SHARED"
    _fail("shared modules importing an actuator package, ROS nodes or the application",
          [e for e in EDGES if e.src in SHARED
           and _in(e.dst, (*ACTUATOR_PACKAGES, "kickcatch_ros.ros", "kickcatch_ros.app"))])


def _cycles() -> list[list[str]]:
    """Strongly connected components (more than one module) of the import graph (Tarjan)."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for e in EDGES:
        if e.dst in MODULES:
            graph[e.src].add(e.dst)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def _one_cycle(comp: list[str]) -> list[str]:
    """A shortest import cycle through the first module of the component ``comp``."""
    inside = {m: sorted({e.dst for e in EDGES if e.src == m and e.dst in comp}) for m in comp}
    start = comp[0]
    prev: dict[str, str] = {}
    todo = [start]
    while todo:
        m = todo.pop(0)
        for n in inside[m]:
            if n == start:
                path = [m]
                while path[-1] != start:
                    path.append(prev[path[-1]])
                return [start, *reversed(path[:-1]), start]
            if n not in prev:
                prev[n] = m
                todo.append(n)
    return comp


def test_no_import_cycles():
    cycles = _cycles()
    if cycles:
        lines = []
        for comp in cycles:
            lines.append("cycle among " + ", ".join(comp) + ", e.g. "
                         + " -> ".join(_one_cycle(comp)) + "; the edges:")
            lines += [f"    {e}" for e in sorted(set(EDGES), key=lambda e: (e.src, e.line))
                      if e.src in comp and e.dst in comp]
        pytest.fail("import cycles (module-level and lazy imports):\n  " + "\n  ".join(lines),
                    pytrace=False)
