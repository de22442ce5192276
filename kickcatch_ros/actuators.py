"""The actuator registry: what the launcher, the plant node and the CLI know of each rig.

One entry per actuator. Adding a third actuator means one entry here plus the new
actuator's own core package, params files and nodes; nothing else reads a list of
actuators. Entries name code by dotted ``"module:attribute"`` strings, loaded only
when used (:func:`load`), so this module imports neither rclpy nor an actuator package.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

from kickcatch_ros import contract
from kickcatch_ros.settings import ParamSpec


@dataclass(frozen=True)
class GraphNode:
    """One node process of an actuator's graph.

    ``params``: the node's own params file (params/), applied before the actuator's
    shared file; ``fixed``: ``-p`` overrides this graph always passes; ``core``: the CPU
    core it is pinned to in real time on a machine with two cores or more;
    ``background``: started at a lower priority in real time (no real-time work);
    ``wall_clock``: its answers do not depend on time, so in lock-step it does not follow
    /clock (which would wake it once per sample on the cores the loop needs);
    ``plant``: the node a rig driver replaces (``kickcatch launch ... --hardware``).
    """

    name: str
    executable: str
    params: str
    fixed: tuple[str, ...] = ()
    core: str | None = None
    background: bool = False
    wall_clock: bool = False
    plant: bool = False


@dataclass(frozen=True)
class Actuator:
    """One rig: its plant, its graph, its parameters and its commands.

    ``plant_node``: "module:Class" of the simulator node the plant_simulator executable
    runs for ``actuator:=<name>``; ``shared_params``: the '/**' file of the actuator's
    physical parameters every node of its graph reads; ``realtime_plant``: ``-p``
    defaults of the plant in real time (a user's ``-p`` wins); ``cli``: "module:function"
    adding the actuator's subcommands to the ``kickcatch`` parser; ``topics``: its
    contract names; ``rate_hz``: its default sample rate (the plant owns the value).
    """

    name: str
    description: str
    plant_node: str
    shared_params: str
    graph: tuple[GraphNode, ...]
    topics: dict[str, str]
    rate_hz: float
    cli: str
    realtime_plant: tuple[str, ...] = ()

    def node(self, name: str) -> GraphNode:
        """The graph node called ``name`` (KeyError names the graph's nodes)."""
        for n in self.graph:
            if n.name == name:
                return n
        raise KeyError(f"graph '{self.name}' has no node '{name}'; "
                       f"nodes: {[n.name for n in self.graph]}")


_PLANT = GraphNode("plant_simulator", "plant_simulator", "plant_simulator.yaml", core="0",
                   plant=True)

ACTUATORS: dict[str, Actuator] = {
    "magnetic": Actuator(
        name="magnetic",
        description="magnetic multistable actuator (Olbrich et al., Actuators 2021, 10, 183)",
        plant_node="kickcatch_ros.ros.plant_node:PlantSimulator",
        shared_params="magnetic_actuator.yaml",
        graph=(_PLANT,
               # IPOPT is no real-time work: it yields the cores to plant and controller,
               # and as a pure service it needs no /clock (bench_graph: lock-step tour
               # RTF 0.43 -> 0.63)
               GraphNode("trajectory_planner", "trajectory_planner", "trajectory_planner.yaml",
                         background=True, wall_clock=True),
               GraphNode("magnetic_controller", "magnetic_controller",
                         "magnetic_controller.yaml", core="1")),
        topics=contract.MAGNETIC,
        rate_hz=contract.MAGNETIC_RATE_HZ,
        cli="kickcatch_ros.app.magnetic_cli:add_subcommands",
    ),
    "sphere": Actuator(
        name="sphere",
        description="rotating sphere micromirror (Olbrich et al., Actuators 2022, 11, 90)",
        plant_node="kickcatch_ros.ros.sphere_plant_node:SpherePlantSimulator",
        shared_params="sphere_actuator.yaml",
        graph=(GraphNode("plant_simulator", "plant_simulator", "plant_simulator.yaml",
                         fixed=("actuator:=sphere",), core="0", plant=True),
               GraphNode("sphere_controller", "sphere_controller", "sphere_controller.yaml",
                         core="1")),
        topics=contract.SPHERE,
        rate_hz=contract.SPHERE_RATE_HZ,
        cli="kickcatch_ros.app.sphere_cli:add_subcommands",
        # the full sphere model costs ~0.4 s of CPU per kick, far more than its 1 ms
        # sample, so real time uses the eq. (52) table
        realtime_plant=("sphere.fidelity:=discrete",),
    ),
}


def names() -> tuple[str, ...]:
    """The registered actuators, in registry order."""
    return tuple(ACTUATORS)


def get(name: str) -> Actuator:
    """The actuator called ``name``; a KeyError names the registered ones."""
    try:
        return ACTUATORS[name]
    except KeyError:
        raise KeyError(f"unknown actuator '{name}'; registered: {list(ACTUATORS)}") from None


def load(dotted: str):
    """The object a ``"package.module:attribute"`` string names (imported now)."""
    module, _, attr = dotted.partition(":")
    return getattr(importlib.import_module(module), attr)


# The plant_simulator executable's first parameter: which rig this process emulates.
ACTUATOR_SPEC = ParamSpec("actuator", "str", "which rig this plant emulates (one per process)",
                          choices=names(), default="magnetic")
