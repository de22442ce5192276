"""Section 5 of the second paper: setpoint (Figs. 13-14) and tracking (Fig. 15) control, no rclpy.

Each run drives a :class:`~kickcatch_ros.sphere.kick_loop.KickLoop` (the
``sphere_controller`` node's core) against an in-process
:class:`~kickcatch_ros.sphere.plant.SpherePlant` sample by sample, exactly as
the ROS graph does in lock-step (:mod:`kickcatch_ros.ros.sphere_graph_run`
runs the same through the nodes). The plant is the discrete model (52) from
a primitive table with four intensities (the paper's "linearly interpolated
lookup table", Section 5) by default, or the full 28-state model.

Tables (built once, cached by parameter hash): ``setpoint`` 3 x 3 normals
in |x|, |y| <= 0.05 (the reference [0.01, 0.02] lies inside), u_K 0.25 ...
1: 24 simulated kicks, ~20 s; ``tracking`` 9 x 9 in |x|, |y| <= 0.45 (eq.
64 reaches 0.44): 180 kicks, ~1.5 min on two cores.
"""
from __future__ import annotations

from pathlib import Path

from kickcatch_ros.sphere import primitives as pr
from kickcatch_ros.sphere.params import SphereActuator

U_K = (0.25, 0.5, 0.75, 1.0)
TABLES = {
    "setpoint": pr.PrimitiveGrid(n_points=3, extent=0.05, u_k=U_K),
    "tracking": pr.PrimitiveGrid(n_points=9, extent=0.45, u_k=U_K),
}


def cache_dir() -> Path:
    """Where the tables live: the project cache (magnetic.forces.default_cache_dir) / sphere."""
    from kickcatch_ros.magnetic.forces import default_cache_dir
    return default_cache_dir() / "sphere"


def control_table(p: SphereActuator, which: str = "setpoint", directory: str | Path | None = None,
                  workers: int = 2, progress: bool = False) -> Path:
    """Path of the primitive table ``which`` (TABLES), built on first use."""
    if which not in TABLES:
        raise ValueError(f"unknown table '{which}' (one of {sorted(TABLES)})")
    out = pr.build_primitives(p, TABLES[which], directory or cache_dir(), workers=workers,
                              progress=progress)
    if not out["complete"]:
        raise RuntimeError(f"primitive table '{which}' could not be built")
    return Path(out["npz"])
