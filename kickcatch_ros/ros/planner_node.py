"""Trajectory-planner node: the CasADi/IPOPT planner behind a ROS service.

Service ``magnetic/plan`` (kickcatch_interfaces/PlanTrajectory). A failed or
unconverged solve answers ``success: false`` with the solver status and an
empty trajectory; it is never handed out as a reference.
"""
from __future__ import annotations

import math

from kickcatch_interfaces.srv import PlanTrajectory
from rclpy.node import Node

from kickcatch_ros.magnetic.equilibria import find_equilibria
from kickcatch_ros.magnetic.forces import load_forces
from kickcatch_ros.magnetic.params import from_flat
from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.ros import params as rosparams
from kickcatch_ros.ros.convert import trajectory_to_msg
from kickcatch_ros.ros.runner import run_node
from kickcatch_ros.settings import ParamSpec

SERVICE = TOPICS["plan"]
# sigma parameters of eq. (36) a request may ask for. Each new count builds an NLP (about
# 4 s and 80-100 MB here at 1..32); 1000 took 68 s and 2.4 GB and 2**32 - 1 killed the
# planner (std::bad_alloc), so the request is bounded.
MIN_N_SIGMA, MAX_N_SIGMA = 1, 32
PARAM_FILES = ("trajectory_planner.yaml", "magnetic_actuator.yaml")
SPECS = (
    ParamSpec("setup", "str", "Table 2 setup name", default="setup1"),
    ParamSpec("max_wall_s", "float", "s, wall-time limit of one IPOPT run", 0.1, 600.0,
              default=20.0),
    ParamSpec("max_iter", "int", "IPOPT iteration limit", 1, 100000, default=300),
    ParamSpec("default_n_sigma", "int", "sigma parameters when the request gives 0", 1, 32,
              default=4),
    ParamSpec("w1", "float", "1/s, default weight of T_f in eq. (28)", 0.0, 1e6, default=1.0),
    ParamSpec("w2", "float", "1/(A^2 s), default weight of int i^T i (<= 0: 1/i_max^2)", -1.0,
              1e12, default=-1.0),
)


class TrajectoryPlanner(Node):
    def __init__(self, **kwargs):
        super().__init__("trajectory_planner", **kwargs)
        defaults = rosparams.file_defaults(self.get_name(), PARAM_FILES)
        flat = rosparams.declare(self, SPECS, defaults)
        flat |= rosparams.declare_magnetic(self, defaults)
        self.p = flat
        self.act = from_flat(flat, flat["setup"])
        self.forces = load_forces(self.act)
        self.stable = list(find_equilibria(self.act, self.forces).stable_m)
        self.create_service(PlanTrajectory, SERVICE, self.on_plan)
        self.get_logger().info(f"{self.act.setup}: resting positions rest + "
                               f"{[round(z * 1e3, 4) for z in self.stable]} mm")

    def position(self, index: int, height: float):
        """'rest' or a height in m from a request's index/height pair."""
        if math.isfinite(height):
            return float(height)
        if index == PlanTrajectory.Request.REST:
            return "rest"
        if not 0 <= index < len(self.stable):
            raise ValueError(f"equilibrium index {index} out of range (0..{len(self.stable) - 1})")
        return self.stable[index]

    def on_plan(self, req, res):
        from kickcatch_ros.magnetic.planner import plan
        try:
            start = self.position(req.start_index, req.start_height)
            goal = self.position(req.goal_index, req.goal_height)
            if req.has_initial_state:
                start = [req.initial_position, req.initial_velocity, req.initial_acceleration]
            kick = "optimise" if req.optimise_kick else (req.kick_voltage or None)
            if kick is not None and kick != "optimise" and not 0 < kick <= self.act.piezo_U_max:
                raise ValueError(f"kick voltage {kick} V outside (0, {self.act.piezo_U_max}] V")
            n_sigma = int(req.n_sigma) or self.p["default_n_sigma"]
            if not MIN_N_SIGMA <= n_sigma <= MAX_N_SIGMA:
                raise ValueError(f"n_sigma {n_sigma} outside {MIN_N_SIGMA}..{MAX_N_SIGMA} "
                                 "(0 = the default)")
            _check_finite(req)
            w1 = req.w1 if req.w1 > 0 else self.p["w1"]
            w2 = req.w2 if req.w2 > 0 else (self.p["w2"] if self.p["w2"] > 0 else None)
            result = plan(self.act, self.forces, start, goal, kick_voltage=kick, n_sigma=n_sigma,
                          w1=w1, w2=w2, max_wall_s=self.p["max_wall_s"],
                          max_iter=self.p["max_iter"])
        except ValueError as exc:
            res.success, res.status = False, f"refused: {exc}"
            self.get_logger().warn(res.status)
            return res
        res.success, res.status = bool(result.success), str(result.status)
        res.t_final, res.cost = float(result.T_f), float(result.cost)
        res.solve_time = float(result.ipopt_time_s)
        if result.success:
            res.trajectory = trajectory_to_msg(result.trajectory, result.kick_voltage)
        self.get_logger().info(f"plan {start} -> {goal}: {res.status}, T_f = {res.t_final:.4f} s, "
                               f"IPOPT {res.solve_time:.3f} s")
        return res


def _check_finite(req) -> None:
    """ValueError for a field that may be NaN (= unset) but never infinite, or a non-finite
    initial state."""
    for name in ("start_height", "goal_height", "w1", "w2"):
        if math.isinf(getattr(req, name)):
            raise ValueError(f"{name} is {getattr(req, name)}")
    if req.has_initial_state:
        for name in ("initial_position", "initial_velocity", "initial_acceleration"):
            if not math.isfinite(getattr(req, name)):
                raise ValueError(f"{name} is {getattr(req, name)}")


def main(args=None) -> int:
    return run_node(TrajectoryPlanner, "trajectory_planner", args)
