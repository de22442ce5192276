"""Trajectory-planner node: the CasADi/IPOPT planner behind a ROS service.

Service ``magnetic/plan`` (kickcatch_interfaces/PlanTrajectory). A failed or
unconverged solve answers ``success: false`` with the solver status and an
empty trajectory; it is never handed out as a reference.
"""
from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from kickcatch_interfaces.srv import PlanTrajectory
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from kickcatch_ros.magnetic.equilibria import find_equilibria
from kickcatch_ros.magnetic.forces import load_forces
from kickcatch_ros.magnetic.params import from_flat
from kickcatch_ros.contract import DIAGNOSTICS
from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.ros import params as rosparams
from kickcatch_ros.ros.convert import kick_from_plan_request, trajectory_to_msg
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
        self.counts = {"served": 0, "refused": 0, "unconverged": 0}
        self.last_refusal = ""
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self.create_timer(1.0, self.publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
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
            kick = kick_from_plan_request(req, self.act.piezo_U_max)
            n_sigma = int(req.n_sigma) or self.p["default_n_sigma"]
            if not MIN_N_SIGMA <= n_sigma <= MAX_N_SIGMA:
                raise ValueError(f"n_sigma {n_sigma} outside {MIN_N_SIGMA}..{MAX_N_SIGMA} "
                                 "(0 = the default)")
            _check_fields(req, self.act.tube_cap)
            w1 = req.w1 if req.w1 > 0 else self.p["w1"]
            w2 = req.w2 if req.w2 > 0 else (self.p["w2"] if self.p["w2"] > 0 else None)
            result = plan(self.act, self.forces, start, goal, kick=kick, n_sigma=n_sigma,
                          w1=w1, w2=w2, max_wall_s=self.p["max_wall_s"],
                          max_iter=self.p["max_iter"])
        except ValueError as exc:
            res.success, res.status = False, f"refused: {exc}"
            self.counts["refused"] += 1
            self.last_refusal = res.status
            self.get_logger().warn(res.status, throttle_duration_sec=1.0)
            return res
        self.counts["served" if result.success else "unconverged"] += 1
        res.success, res.status = bool(result.success), str(result.status)
        res.t_final, res.cost = float(result.T_f), float(result.cost)
        res.solve_time = float(result.ipopt_time_s)
        if result.success:
            res.trajectory = trajectory_to_msg(result.trajectory, result.kick)
        self.get_logger().info(f"plan {start} -> {goal}: {res.status}, T_f = {res.t_final:.4f} s, "
                               f"IPOPT {res.solve_time:.3f} s")
        return res


    def publish_diagnostics(self) -> None:
        """'trajectory_planner: requests': served, refused, unconverged, the last refusal."""
        values = {k: str(v) for k, v in self.counts.items()} | {"last_refusal": self.last_refusal}
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.append(DiagnosticStatus(
            level=DiagnosticStatus.OK, name="trajectory_planner: requests",
            message=f"{self.counts['served']} served, {self.counts['refused']} refused",
            hardware_id=f"magnetic/{self.act.setup}",
            values=[KeyValue(key=k, value=v) for k, v in values.items()]))
        self.pub_diag.publish(arr)


def _check_fields(req, tube_cap: float) -> None:
    """ValueError for a field that may be NaN (= unset) but never infinite, a height outside
    the tube [0, tube_cap] m, or a non-finite initial state."""
    for name in ("start_height", "goal_height", "w1", "w2"):
        if math.isinf(getattr(req, name)):
            raise ValueError(f"{name} is {getattr(req, name)}")
    for name in ("start_height", "goal_height") + (("initial_position",) if req.has_initial_state else ()):
        h = getattr(req, name)
        if math.isfinite(h) and not 0.0 <= h <= tube_cap:
            raise ValueError(f"{name} {h} m outside the tube [0, {tube_cap}] m")
    if req.has_initial_state:
        for name in ("initial_position", "initial_velocity", "initial_acceleration"):
            if not math.isfinite(getattr(req, name)):
                raise ValueError(f"{name} is {getattr(req, name)}")


def main(args=None) -> int:
    return run_node(TrajectoryPlanner, "trajectory_planner", args)
