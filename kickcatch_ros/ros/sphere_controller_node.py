"""Sphere action-controller node (second paper, Sections 4.2-5): kicks, settling, learning.

Thin layer over :class:`kickcatch_ros.sphere.kick_loop.KickLoop` and
:class:`kickcatch_ros.sphere.action_control.SphereActionController`. Every
measured mirror normal (``sphere/normal``) goes through ``KickLoop.step``:
when the measurements show the sphere at rest the controller decides, and a
kick goes out as a pulse program (``sphere/cmd/pulse_program``) starting at
that sample; its outcome, once the sphere rests again, teaches the learner
and is published on ``sphere/controller/kick`` (kickcatch_interfaces/SphereKick).
Each sample is answered with 0 V on ``sphere/cmd/beam_voltage`` (after any
program), which is the plant's lock-step handshake; so the node runs the
same in real time and in lock-step, against the plant simulator in either
fidelity or against the rig.

Reference: ``sphere/reference`` (SphereReference, latched), constant or
time-varying; the ``reference`` parameter until one arrives, or, with
``wait_for_reference``, no answer at all until then (in lock-step plant time
waits at its first sample). Services:
``~/save_state`` (SaveControllerState: a relative ``.json`` path inside
``state_dir``, or empty for ``state_file``; anything else is refused, so a
client on the network cannot write elsewhere), ``~/reset_state`` (std_srvs/Trigger),
``~/set_mode`` (SetControllerMode: basic | extended, learned state kept).
A steady-clock watchdog: no measurement for ``stale_timeout_s`` -> an ERROR
diagnostic until data return and, in real time, no kick (the rest window is
dropped; under sim time plant time stops with the samples, so the window is kept).
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3, Vector3Stamped
from kickcatch_interfaces.msg import BeamVoltageCommand, PulseProgram, SphereKick, SphereReference
from kickcatch_interfaces.srv import SaveControllerState, SetControllerMode
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

from kickcatch_ros.ros import params as rosparams
from kickcatch_ros.ros.convert import from_msg_time, to_msg_time
from kickcatch_ros import contract
from kickcatch_ros.contract import DIAGNOSTICS
from kickcatch_ros.contract import SPHERE as TOPICS
from kickcatch_ros.ros.qos import sensor_subscription
from kickcatch_ros.ros.qos import REFERENCE as REFERENCE_QOS
from kickcatch_ros.ros.qos import STREAM as QOS
from kickcatch_ros.ros.runner import run_node, spin
from kickcatch_ros.settings import PROCESS_SPECS, ParamSpec, SettingsError
from kickcatch_ros.sphere import geometry as geo
from kickcatch_ros.sphere.action_control import (CONTROLLER_SPECS, ActionControlSettings,
                                                 Decision, SphereActionController)
from kickcatch_ros.sphere.kick_loop import LOOP_SPECS, KickLoop, KickReport, LoopSettings, Reference

NAME = "sphere_controller"
REFERENCE_TOPIC = TOPICS["reference"]
KICK_TOPIC = TOPICS["kick"]
PARAM_FILES = ("sphere_controller.yaml", "sphere_actuator.yaml")
SPECS = (
    ParamSpec("reference", "float[]", "initial constant reference normal (3,), plant frame",
              -1.0, 1.0, default=[0.0, 0.0, 1.0]),
    ParamSpec("stale_timeout_s", "float", "s wall without a measurement -> no kick, ERROR",
              1e-3, 60.0, default=0.05),
    ParamSpec("answer_samples", "bool", "0 V beam command per sample (lock-step handshake)",
              default=True),
    ParamSpec("state_file", "str", "learned state (JSON) for ~/save_state and load_state",
              default=""),
    ParamSpec("load_state", "bool", "start from the learned state in state_file", default=False),
    ParamSpec("state_dir", "str", "the only directory ~/save_state writes a requested path in "
              "(empty: the directory of state_file; both empty: only state_file)", default=""),
    ParamSpec("wait_for_reference", "bool", "hold every answer until a sphere/reference message "
              "arrived (lock-step: plant time waits too)", default=False),
    # the rig owns the rate (contract.SPHERE_RATE_HZ by default); set this only for a rig run
    # at another rate: missing samples and stamps off this grid are counted and reported
    ParamSpec("sample_rate_hz", "float", "Hz, the rig's sample rate", 100.0, 20000.0,
              default=contract.SPHERE_RATE_HZ),
    ParamSpec("diagnostics_period_s", "float", "s wall between /diagnostics", 0.01, 60.0,
              default=0.1),
    ParamSpec("executor", "str", "rclpy executor", choices=("events", "default"),
              default="events"),
    *PROCESS_SPECS,
)


def save_path(requested: str, state_file: str, state_dir: str) -> Path:
    """The file ~/save_state may write: ``state_file`` for an empty request, else a
    relative ``.json`` path that stays inside ``state_dir`` (default: state_file's
    directory) once resolved. Raises ValueError with the reason otherwise."""
    if not requested:
        if not state_file:
            raise ValueError("no path given and state_file is empty")
        return Path(state_file)
    root = state_dir or (str(Path(state_file).parent) if state_file else "")
    if not root:
        raise ValueError("a path was given but neither state_dir nor state_file is set")
    rel = Path(requested)
    if rel.is_absolute() or rel.suffix != ".json":
        raise ValueError(f"path '{requested}' must be relative to state_dir and end in .json")
    base = Path(root).resolve()
    path = (base / rel).resolve()
    if base not in path.parents:
        raise ValueError(f"path '{requested}' leaves state_dir {base}")
    return path


def _vec(v) -> Vector3:
    """A normal (3,), or its horizontal part (2,), as a Vector3."""
    v = geo.normal_3d(v) if len(v) == 2 else v
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


class SphereControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NAME, **kwargs)
        defaults = rosparams.file_defaults(self.get_name(), PARAM_FILES)
        self.p = rosparams.declare(self, SPECS, defaults)
        flat = rosparams.declare(self, CONTROLLER_SPECS + LOOP_SPECS, defaults)
        self.ctrl = SphereActionController(ActionControlSettings.from_flat(flat))
        try:
            ref = Reference(self.p["reference"])
        except ValueError as exc:
            raise SettingsError(f"parameter 'reference': {exc}") from exc
        self.loop = KickLoop(self.ctrl, LoopSettings.from_flat(flat), ref)
        if self.p["load_state"]:
            self._load_state(self.p["state_file"])
        self._last_ns: int | None = None
        self._last_wall: float | None = None
        self._stale = False
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._last_report: KickReport | None = None
        self._warned_clamp = False
        self._have_reference = False
        self._held = None                 # the sample that came before the reference
        self.rejected_references = 0
        self.dt_ns = round(1e9 / self.p["sample_rate_hz"])
        self.missed_samples = 0           # samples the stamps say never arrived
        self.off_grid = 0                 # stamp steps that are no multiple of the sample
        self.refused_samples = 0          # measurements the kick loop refused
        self.refused_requests = 0         # service requests refused (mode, save)
        self.step_us = 0.0

        self.pub_program = self.create_publisher(PulseProgram, TOPICS["pulse_cmd"], QOS)
        self.pub_answer = self.create_publisher(BeamVoltageCommand, TOPICS["beam_cmd"], QOS)
        self.pub_kick = self.create_publisher(SphereKick, KICK_TOPIC, QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, QOS)
        self.create_subscription(Vector3Stamped, TOPICS["normal"], self.on_normal,
                                 sensor_subscription(self.get_parameter("use_sim_time").value))
        self.create_subscription(SphereReference, REFERENCE_TOPIC, self.on_reference, REFERENCE_QOS)
        self.create_service(SaveControllerState, "~/save_state", self.on_save)
        self.create_service(Trigger, "~/reset_state", self.on_reset)
        self.create_service(SetControllerMode, "~/set_mode", self.on_mode)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self.check_stale, clock=steady)
        self.create_timer(self.p["diagnostics_period_s"], self.publish_diagnostics, clock=steady)
        self.get_logger().info(f"{self.ctrl.mode} controller, Phi_min "
                               f"{math.degrees(self.ctrl.settings.phi_min_rad):.3f} deg")

    def _load_state(self, path: str) -> None:
        if not path:
            raise SettingsError("load_state is true but state_file is empty")
        try:
            self.ctrl.load(path)
        except (OSError, ValueError, KeyError) as exc:
            raise SettingsError(f"cannot load the learned state '{path}': {exc}") from exc

    # ---------------------------------------------------------------- inputs
    def on_reference(self, msg: SphereReference) -> None:
        normals = [[v.x, v.y, v.z] for v in msg.normal]
        try:
            ref = Reference(normals, list(msg.t) or None, from_msg_time(msg.start_time) * 1e-9)
        except ValueError as exc:
            self.rejected_references += 1
            self.get_logger().error(f"reference rejected: {exc}", throttle_duration_sec=1.0)
            return
        self.loop.reference = ref
        self._warned_clamp = False
        kind = "constant" if len(ref.times) == 1 else f"{len(ref.times)} points"
        self.get_logger().info(f"reference: {kind}")
        self._have_reference = True
        if self._held is not None:        # answer the sample the plant is waiting on
            held, self._held = self._held, None
            self.on_normal(held)

    def on_normal(self, msg: Vector3Stamped) -> None:
        if self.p["wait_for_reference"] and not self._have_reference:
            self._held = msg
            self.get_logger().info("waiting for a reference on sphere/reference",
                                   throttle_duration_sec=5.0)
            return
        ns = from_msg_time(msg.header.stamp)
        if ns == self._last_ns:          # the plant offered the same sample again
            self._answer(msg.header.stamp)
            return
        if self._last_ns is not None:
            self._check_spacing(ns)
        self._last_ns, self._last_wall = ns, time.monotonic()
        if self._stale:
            self._stale = False
            self.get_logger().info("measurements back", throttle_duration_sec=5.0)
        t0 = time.perf_counter()
        try:
            out = self.loop.step(ns, [msg.vector.x, msg.vector.y, msg.vector.z])
        except ValueError as exc:   # a defect, not an input: report it, never die of it
            self.refused_samples += 1
            self.get_logger().error(f"sample at {ns * 1e-9:.6f} s not controlled: {exc}",
                                    throttle_duration_sec=1.0)
            self._answer(msg.header.stamp)
            return
        self.step_us = (time.perf_counter() - t0) * 1e6
        if self.loop.issue:
            self.refused_samples += self.loop.issue.startswith("measurement refused")
            self.get_logger().warn(self.loop.issue, throttle_duration_sec=1.0)
        if out.report is not None:
            self._last_report = out.report
            self.pub_kick.publish(self._kick_msg(out.report.decision, out.report, ns))
        if out.decision is not None and not out.decision.kick:
            self.pub_kick.publish(self._kick_msg(out.decision, None, ns))
        if out.decision is not None and out.decision.ref_clamped and not self._warned_clamp:
            self._warned_clamp = True
            self.get_logger().warn("reference beyond the reachable range "
                                   f"({math.degrees(self.ctrl.settings.max_reference_tilt_rad):.0f}"
                                   " deg): clamped")
        if out.program is not None:
            pr = out.program
            prog = PulseProgram(start_time=to_msg_time(pr.start_ns), amplitude=list(pr.amplitude),
                                delay=list(pr.delay), width=list(pr.width))
            prog.header.stamp = msg.header.stamp
            self.pub_program.publish(prog)
        self._answer(msg.header.stamp)

    def _check_spacing(self, ns: int) -> None:
        """Count the samples missing since the last stamp, and steps off the sample grid
        (a rig at another rate than ``sample_rate_hz``); decisions go on in plant time."""
        gap = contract.sample_gap(self._last_ns, ns, self.dt_ns)
        if gap < 0:
            return                       # backwards: a restarted plant (the kick loop's case)
        if abs((ns - self._last_ns) - (gap + 1) * self.dt_ns) > self.dt_ns // 100:
            self.off_grid += 1
            self.get_logger().error(
                f"normal stamps {(ns - self._last_ns) * 1e-6:.4f} ms apart, not a multiple of "
                f"{self.dt_ns * 1e-6:.4f} ms: check sample_rate_hz (the rig's rate)",
                throttle_duration_sec=1.0)
        else:
            self.missed_samples += gap

    def _answer(self, stamp) -> None:
        if self.p["answer_samples"]:
            cmd = BeamVoltageCommand(voltage=[0.0] * 4)
            cmd.header.stamp = stamp
            self.pub_answer.publish(cmd)

    def _kick_msg(self, d: Decision, r: KickReport | None, ns: int) -> SphereKick:
        nan = math.nan
        learned = r.learned if r is not None else {}
        msg = SphereKick(
            decision_time=to_msg_time(round(r.t_decision * 1e9) if r else ns),
            index=r.index if r else self.loop.kicks, kick=d.kick, mode=d.mode, action=d.action, intensity=d.u_k,
            theta=d.theta, phi=d.phi, sigma=d.sigma, psi_target=d.psi_target,
            psi_predicted=d.psi_pred, psi_achieved=r.psi_achieved if r else nan,
            sigma_achieved=learned.get("sigma_achieved") or nan,
            phi_after=r.phi_after if r else nan,
            normal_before=_vec(r.n0 if r else self.loop.mean_normal()),
            normal_after=_vec(r.n1) if r else Vector3(x=nan, y=nan, z=nan),
            reference=_vec(d.ref), reference_clamped=d.ref_clamped,
            learned=bool(learned.get("learned", False)), timed_out=bool(r and r.timed_out),
            reason=learned.get("reason", d.reason) if r else d.reason)
        msg.header.stamp = to_msg_time(ns)
        return msg

    # -------------------------------------------------------------- services
    def on_save(self, req, res):
        try:
            path = save_path(req.path, self.p["state_file"], self.p["state_dir"])
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.tmp")
            self.ctrl.save(tmp)
            os.replace(tmp, path)            # a reader never sees half a file
        except (ValueError, OSError) as exc:
            self.refused_requests += 1
            self.get_logger().warn(f"save_state refused: {exc}", throttle_duration_sec=1.0)
            res.success, res.message = False, str(exc)
            return res
        res.success, res.message, res.path = True, "saved", str(path)
        return res

    def on_reset(self, _req, res):
        self.ctrl.reset()
        res.success, res.message = True, "learned state reset to the initial parameters"
        return res

    def on_mode(self, req, res):
        try:
            self.ctrl.mode = req.mode
        except ValueError as exc:
            self.refused_requests += 1
            res.success, res.message = False, str(exc)
            return res
        self.get_logger().info(f"mode: {req.mode}")
        res.success, res.message = True, f"mode {req.mode}"
        return res

    # ------------------------------------------------------------ watchdog
    def check_stale(self) -> None:
        """No measurement for stale_timeout_s (steady clock) -> ERROR; in real time also no kick.

        Under sim time (lock-step) plant time stops with the samples, so a wall-clock pause
        only means a slow plant: it is reported, but the rest window is kept, which keeps a
        lock-step run independent of wall time. A real gap shows in the stamps
        (``sphere.loop.max_gap_s``) either way.
        """
        if self._last_wall is None or self._stale:
            return
        age = time.monotonic() - self._last_wall
        if age > self.p["stale_timeout_s"]:
            self._stale = True
            if self._sim_time:
                self.get_logger().warn(f"no measurement for {age:.3f} s wall (sim time: the "
                                       "plant is slow or stopped)", throttle_duration_sec=5.0)
            else:
                self.loop.interrupt(f"no measurement for {age:.3f} s")
                self.get_logger().error(f"no measurement for {age:.3f} s: no kick until data "
                                        "return")
            self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        if self._stale:
            level, text = DiagnosticStatus.ERROR, "measurements stale: no kick"
        elif self._last_ns is None:
            level, text = DiagnosticStatus.WARN, "waiting for measurements"
        elif self.loop.issue:
            level, text = DiagnosticStatus.WARN, self.loop.issue
        else:
            level, text = DiagnosticStatus.OK, ("kick running" if self.loop.pending else "at rest")
        r = self._last_report
        values = {"mode": self.ctrl.mode, "kicks": str(self.loop.kicks),
                  "rejected_references": str(self.rejected_references),
                  "refused_samples": str(self.refused_samples),
                  "refused_requests": str(self.refused_requests),
                  "missed_samples": str(self.missed_samples), "off_grid": str(self.off_grid),
                  "step_us": f"{self.step_us:.1f}",
                  "sigma_deg": " ".join(f"{math.degrees(s):.2f}" for s in self.ctrl.sigma)}
        if r is not None:
            values |= {"last_action": str(r.decision.action), "last_u_k": f"{r.decision.u_k:.3f}",
                       "last_psi_predicted_deg": f"{math.degrees(r.decision.psi_pred):.4f}",
                       "last_psi_achieved_deg": f"{math.degrees(r.psi_achieved):.4f}",
                       "last_phi_after_deg": f"{math.degrees(r.phi_after):.4f}"}
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.append(DiagnosticStatus(level=level, name=f"{NAME}: loop", message=text,
                                           hardware_id="sphere",
                                           values=[KeyValue(key=k, value=v)
                                                   for k, v in values.items()]))
        self.pub_diag.publish(arr)


def _run(node: SphereControllerNode) -> int:
    return spin(node, EventsExecutor() if node.p["executor"] == "events" else None)


def main(args=None) -> int:
    return run_node(SphereControllerNode, NAME, args, _run)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
