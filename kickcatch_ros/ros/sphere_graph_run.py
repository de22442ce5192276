"""A Section 5 run through the ROS graph: plant_simulator and sphere_controller processes.

:func:`run_graph` is the graph's counterpart of
:func:`kickcatch_ros.sphere.control_experiments.run`: the same
:class:`RunSpec`, the same parameter files, in lock-step (so the same kicks),
but every sample crosses Fast DDS between two processes. The controller is
started first with any learned state (a JSON file) and holds its answers
until the reference (latched topic) arrives, which the probe sends once it
receives the plant's first sample; so plant time starts only when the
controller has the reference and the probe records every sample. A probe node records the kicks (``sphere/controller/kick``) and the
measured normals; the run ends after ``duration_s`` of plant time.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import Vector3, Vector3Stamped
from kickcatch_interfaces.msg import SphereKick, SphereReference
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from kickcatch_ros.launch import Graph, node_args, realtime_cores
from kickcatch_ros.ros.convert import from_msg_time
from kickcatch_ros.contract import SPHERE as TOPICS
from kickcatch_ros.ros.qos import REFERENCE as REFERENCE_QOS
from kickcatch_ros.rosenv import isolated_env
from kickcatch_ros.sphere.control_experiments import RunSpec, tracking_result

DEEP = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)


class GraphRunError(RuntimeError):
    pass


def _p(name: str, value) -> str:
    if isinstance(value, bool):
        value = "true" if value else "false"
    elif isinstance(value, (list, tuple)):
        value = "[" + ",".join(repr(float(v)) for v in value) + "]"
    return f"{name}:={value}"


def _reference_msg(spec: RunSpec, t0_ns: int = 0) -> SphereReference:
    """The run's reference; its start at ``t0_ns`` + start_s (0: plant time, lock-step)."""
    ref = spec.reference
    msg = SphereReference(normal=[Vector3(x=float(n[0]), y=float(n[1]), z=float(n[2]))
                                  for n in ref.normals])
    if len(ref.times) > 1:
        msg.t = [float(t) for t in ref.times]
    ns = t0_ns + round(ref.start_s * 1e9)
    msg.start_time.sec, msg.start_time.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
    return msg


class _Probe:
    """Records kicks and measured normals; publishes the reference (latched)."""

    def __init__(self, ctx):
        self.node = rclpy.create_node("sphere_run_probe", context=ctx)
        self.kicks: list[SphereKick] = []
        self.normals: list[tuple[int, np.ndarray]] = []
        self.walls: list[float] = []      # monotonic s at each received normal
        self.node.create_subscription(SphereKick, TOPICS["kick"], self.kicks.append, DEEP)
        self.node.create_subscription(Vector3Stamped, TOPICS["normal"], self._on_normal, DEEP)
        self.pub_ref = self.node.create_publisher(SphereReference, TOPICS["reference"], REFERENCE_QOS)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_normal(self, msg: Vector3Stamped) -> None:
        v = msg.vector
        self.normals.append((from_msg_time(msg.header.stamp), np.array([v.x, v.y, v.z])))
        self.walls.append(time.monotonic())

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.node.destroy_node()


def _wait(cond, timeout: float, what: str, node=None) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.02)
    tail = "" if node is None else "; last lines: " + " | ".join(node.lines[-5:])
    raise GraphRunError(f"timed out after {timeout:g} s waiting for {what}{tail}")


def run_graph(spec: RunSpec, env: dict[str, str] | None = None, timeout_s: float = 600.0,
              trace_every: int = 10, before_plant=None, before_start=None,
              realtime: bool = False) -> dict:
    """Run ``spec`` through the graph; the same result keys as control_experiments.run.

    ``before_plant()``: called once the controller runs, before the plant starts and before
    plant time begins, e.g. to wait until a recorder has matched the controller;
    ``before_start()``: once the plant offers sample 0, before the reference starts plant
    time (lock-step), e.g. to wait until a recorder has matched the plant too.
    ``realtime``: the plant on its wall-clock time base and the controller on ROS time, pinned
    as the launcher pins them; the run starts when the probe sends the reference (times in
    the result count from then) and lasts ``duration_s`` of wall time.
    """
    if realtime:
        return _run_realtime(spec, env, timeout_s, trace_every)
    wall = time.perf_counter()
    env, ctx, tmp, probe = _session(env)
    try:
        # a generous handshake: a stalled controller must not let the plant step without it
        # the first sample is offered again every 2 s until answered (the probe may match late)
        ctl_over, plant_over = _overrides(
            spec, Path(tmp.name), [_p("use_sim_time", True),
                                   _p("reference", spec.reference.at(0.0).tolist())],
            [_p("clock_mode", "lockstep"), _p("lockstep.handshake_timeout_s", 2.0)])
        with Graph(env, echo=False) as g:
            # plant time starts only when the controller has the reference, which the probe
            # sends once it sees the plant's first sample: nothing of the run is missed
            ctl = g.start("sphere_controller", "sphere_controller",
                          node_args("sphere", "sphere_controller.yaml", g.env, (), ctl_over))
            if before_plant is not None:
                before_plant()
            plant = g.start("plant_simulator", "plant_simulator",
                            node_args("sphere", "plant_simulator.yaml", g.env, (), plant_over))
            _wait(lambda: any(ns == 0 for ns, _ in probe.normals[:5]), 120.0,
                  "the plant's first sample at the probe", plant)
            if before_start is not None:
                before_start()
            probe.pub_ref.publish(_reference_msg(spec))
            end_ns = round(spec.duration_s * 1e9)
            _wait(lambda: (probe.normals and probe.normals[-1][0] >= end_ns)
                  or ctl.proc.poll() is not None or plant.proc.poll() is not None,
                  timeout_s, f"{spec.duration_s:g} s of plant time", plant)
            for node in (ctl, plant):
                if node.proc.poll() is not None:
                    raise GraphRunError(f"{node.name} exited: " + " | ".join(node.lines[-8:]))
            rejected = [ln for ln in plant.lines if "pulse program rejected" in ln]
    finally:
        probe.close()
        rclpy.shutdown(context=ctx)
        tmp.cleanup()
    return _result(spec, probe, rejected, end_ns, trace_every, time.perf_counter() - wall)


def _session(env):
    """(isolated env, rclpy context, temporary directory, probe) of one run; the probe
    lives in this process, with the same domain and localhost discovery as the nodes."""
    env = isolated_env(env, keep_domain=True)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                           "AMENT_PREFIX_PATH") if k in env})
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    return env, ctx, tempfile.TemporaryDirectory(prefix="sphere_run_"), _Probe(ctx)


def _overrides(spec: RunSpec, tmp: Path, ctl_mode: list[str], plant_mode: list[str]):
    """(controller, plant) -p overrides of ``spec`` after each node's clock-mode ones."""
    ctl = [*ctl_mode, _p("wait_for_reference", True)]
    ctl += [_p(k, v) for k, v in spec.controller_params().items()]
    if spec.state is not None:
        path = tmp / "state.json"
        path.write_text(json.dumps(spec.state))
        ctl += [_p("state_file", str(path)), _p("load_state", True)]
    return ctl, [*plant_mode, *(_p(k, v) for k, v in spec.plant_params().items())]


def _run_realtime(spec: RunSpec, env, timeout_s: float, trace_every: int) -> dict:
    """run_graph in real time; see there."""
    wall = time.perf_counter()
    env, ctx, tmp, probe = _session(env)
    try:
        ctl_over, plant_over = _overrides(
            spec, Path(tmp.name), [_p("use_sim_time", False), *realtime_cores("sphere_controller")],
            [_p("clock_mode", "realtime"), *realtime_cores("plant_simulator")])
        with Graph(env, echo=False) as g:
            ctl = g.start("sphere_controller", "sphere_controller",
                          node_args("sphere", "sphere_controller.yaml", g.env, (), ctl_over))
            plant = g.start("plant_simulator", "plant_simulator",
                            node_args("sphere", "plant_simulator.yaml", g.env, (), plant_over))
            _wait(lambda: len(probe.normals) > 100 and probe.pub_ref.get_subscription_count(),
                  120.0, "the plant's samples and the controller", plant)
            time.sleep(1.0)        # the controller meets the plant's topics too
            t0 = time.time_ns()
            probe.pub_ref.publish(_reference_msg(spec, t0))
            time.sleep(spec.duration_s)
            for node in (ctl, plant):
                if node.proc.poll() is not None:
                    raise GraphRunError(f"{node.name} exited: " + " | ".join(node.lines[-8:]))
            rejected = [ln for ln in plant.lines if "pulse program rejected" in ln]
            timing = [ln for ln in plant.lines if "stalled" in ln]
    finally:
        probe.close()
        rclpy.shutdown(context=ctx)
        tmp.cleanup()
    probe.normals = [(ns - t0, n) for ns, n in probe.normals if ns >= t0]
    end_ns = round(spec.duration_s * 1e9)
    out = _result(spec, probe, rejected, end_ns, trace_every, time.perf_counter() - wall, t0)
    return out | {"via": "ros graph, real time", "stalls": timing}


def _result(spec: RunSpec, probe: _Probe, rejected: list[str], end_ns: int, trace_every: int,
            wall: float, t0: int = 0) -> dict:
    """``t0``: the stamp (ns) plant time 0 of the run corresponds to (real time)."""
    samples = sorted({ns: n for ns, n in probe.normals if ns < end_ns}.items())
    kicks = [_kick_record(m, t0) for m in probe.kicks
             if m.kick and t0 <= from_msg_time(m.header.stamp) < t0 + end_ns]
    dt = (samples[1][0] - samples[0][0]) * 1e-9 if len(samples) > 1 else math.nan
    loop_wall = probe.walls[-1] - probe.walls[0] if len(probe.walls) > 1 else math.nan
    return tracking_result(spec, samples, trace_every) | {
        "kicks": kicks, "dt": dt, "rejected": rejected, "state": None,
        "kick_running_at_end": _running_at_end(probe, t0 + end_ns), "wall_s": wall,
        "via": "ros graph", "loop_wall_s": loop_wall}


def _running_at_end(probe: _Probe, end_ns: int) -> bool:
    """Whether a kick decided before the end had not come to rest by then."""
    done = {from_msg_time(m.decision_time) for m in probe.kicks
            if m.kick and from_msg_time(m.header.stamp) < end_ns}
    return any(from_msg_time(m.decision_time) < end_ns and from_msg_time(m.decision_time) not in done
               for m in probe.kicks if m.kick)


def _kick_record(m: SphereKick, t0: int = 0) -> dict:
    """One kick as control_experiments.run reports it; times in s from ``t0`` (ns)."""
    v = lambda x: [x.x, x.y]  # noqa: E731
    return {"index": m.index, "t_decision": (from_msg_time(m.decision_time) - t0) * 1e-9,
            "t_settled": (from_msg_time(m.header.stamp) - t0) * 1e-9, "action": m.action,
            "u_k": m.intensity, "mode": m.mode, "phi_before_deg": math.degrees(m.phi),
            "phi_after_deg": math.degrees(m.phi_after),
            "psi_target_deg": math.degrees(m.psi_target),
            "psi_pred_deg": math.degrees(m.psi_predicted),
            "psi_achieved_deg": math.degrees(m.psi_achieved), "n0": v(m.normal_before),
            "n1": v(m.normal_after), "ref": [m.reference.x, m.reference.y, m.reference.z],
            "learned": m.learned, "timed_out": m.timed_out}
