"""The plant-simulator node: the hardware's stand-in on the ROS graph.

Thin layer over :class:`kickcatch_ros.magnetic.plant.MagneticPlant`: it
turns messages into core calls and core results into messages. The topic
contract is in msg_schemas/README.md. :class:`MagneticRigNode` is that layer
for any core a factory gives it, so the rig driver
(``kickcatch_ros.ros.magnetic_driver_node``) shares it; :class:`PlantSimulator`
is it with the physics, plus ground truth, reset and lock-step. Two clock modes:

- ``realtime``: a wall-clock timer at the sample rate; stamps are ROS time.
- ``lockstep``: the plant is the only /clock publisher. For sample k it
  publishes the sensors and /clock at t_k, waits until the coil command
  stamped t_k arrives (or the handshake times out: a lost command), then
  steps the physics to t_{k+1}. Same seed, same messages.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from kickcatch_interfaces.msg import (CoilCurrents, CoilVoltageCommand, MagneticState,
                                      PiezoKickCommand, ProofMassPosition)
from kickcatch_interfaces.srv import ResetPlant
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from kickcatch_ros import actuators
from kickcatch_ros.magnetic.forces import load_forces
from kickcatch_ros.magnetic.params import from_flat
from kickcatch_ros.magnetic.plant import PLANT_SPECS, MagneticPlant, PlantSettings
from kickcatch_ros.ros import params as rosparams
from kickcatch_ros.ros.convert import from_msg_time, to_msg_time
from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.ros.plant_base import SampledPlantNode
from kickcatch_ros.ros.qos import STREAM as QOS
from kickcatch_ros.ros.runner import run_node, spin

PARAM_FILES = ("magnetic_actuator.yaml", "plant_simulator.yaml")


@dataclass(frozen=True)
class RigCore:
    """What a core factory gives :class:`MagneticRigNode`.

    ``core``: the sampled core (:class:`MagneticPlant`, or a driver's
    :class:`kickcatch_ros.magnetic.device.DeviceCore`): ``k``, ``t``, ``measure``,
    ``advance``, ``check_coils``, ``apply_coils``, ``command_kick``, ``kick``,
    ``note_lost_command``, ``stats``, ``status``, ``_hold_safe``; ``settings``: its
    validated parameters (the sampling ones of :class:`SampledPlantNode` among them);
    ``hardware_id`` of its diagnostics; ``label``: how the start-up line names it.
    """

    core: Any
    settings: Any
    hardware_id: str
    label: str


# core_factory(node) declares the parameters it needs on ``node`` and builds the core
CoreFactory = Callable[[Node], RigCore]


class MagneticRigNode(SampledPlantNode):
    """The magnetic rig's contract on the ROS graph, whatever the core behind it.

    Publishes ``magnetic/position`` and ``magnetic/currents`` once per sample and takes
    ``magnetic/cmd/coil_voltage`` and ``magnetic/cmd/piezo_kick``, turning messages into
    core calls; the sample clock, the command verdicts and the diagnostics are
    :class:`SampledPlantNode`'s. ``core_factory`` gives the core: :func:`simulator_core`
    (the physics, :class:`PlantSimulator`) or a rig driver's device core
    (``kickcatch_ros.ros.magnetic_driver_node``).
    """

    command_name = "coil command"

    def __init__(self, node_name: str, core_factory: CoreFactory, **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        rig = core_factory(self)
        self.plant, self.settings, self.hardware_id = rig.core, rig.settings, rig.hardware_id
        self.setup_sampling()

        self._pos_msg, self._cur_msg = ProofMassPosition(), CoilCurrents()
        self.pub_pos = self.create_publisher(ProofMassPosition, TOPICS["position"], QOS)
        self.pub_cur = self.create_publisher(CoilCurrents, TOPICS["currents"], QOS)
        self.sensor_publishers = (self.pub_pos, self.pub_cur)
        self.setup_extras()
        self.create_subscription(CoilVoltageCommand, TOPICS["coil_cmd"], self.on_coil_cmd, QOS)
        self.create_subscription(PiezoKickCommand, TOPICS["kick_cmd"], self.on_kick_cmd, QOS)
        self.get_logger().info(f"{rig.label}, {1e9 / self.dt_ns:.0f} Hz, "
                               f"{self.settings['clock_mode']}{self.log_suffix()}")

    def setup_extras(self) -> None:
        """Publishers and services beyond the contract's shared ones (none here)."""

    def log_suffix(self) -> str:
        return ""

    # ------------------------------------------------------------- commands
    def on_coil_cmd(self, msg: CoilVoltageCommand) -> None:
        self.on_command(from_msg_time(msg.header.stamp), msg.voltage)

    def check_command(self, voltage, age: float):
        return self.plant.check_coils(voltage, age)

    def apply_checked(self, u) -> None:
        self.plant.apply_coils(u)

    def on_kick_cmd(self, msg: PiezoKickCommand) -> None:
        self._events += 1
        start_ns = from_msg_time(msg.start_time)
        start = None if start_ns == 0 else (start_ns - self._t0_ns) * 1e-9
        if msg.shape == PiezoKickCommand.SHAPE_DOUBLE_EXPONENTIAL:
            from kickcatch_ros.magnetic.piezo import KickWaveform
            try:
                kick = KickWaveform(msg.peak_voltage, msg.tau1, msg.tau2,
                                    self.plant.t if start is None else start)
            except ValueError as exc:
                self.plant.stats.kicks_rejected += 1
                self.get_logger().error(f"piezo kick rejected: {exc}", throttle_duration_sec=1.0)
                return
            reason = self.plant.command_kick(kick, start_time=start)
        elif msg.shape == PiezoKickCommand.SHAPE_SAMPLES:
            reason = self.plant.command_kick(samples=list(msg.samples),
                                             sample_period=msg.sample_period, start_time=start)
        else:
            self.plant.stats.kicks_rejected += 1
            reason = f"unknown shape {msg.shape}"
        if reason is not None:
            self.get_logger().error(f"piezo kick rejected: {reason}", throttle_duration_sec=1.0)
        else:
            self.get_logger().info(f"piezo kick at t = {self.plant.kick.t_start:.6f} s (received at t = {self.plant.t:.6f} s): {self.plant.kick}")

    # -------------------------------------------------------------- samples
    def publish_sample(self) -> None:
        """Publish this sample's sensors (and clock, diagnostics, extras)."""
        meas = self.plant.measure()
        if not self.sample_is_finite(meas):
            self.plant._hold_safe("non-finite measurement")
            return
        stamp = to_msg_time(self.stamp_ns())
        self.publish_clock_and_diagnostics(stamp)
        self._publish_sensors(stamp, meas)
        self.publish_extras(stamp)

    def sample_is_finite(self, meas) -> bool:
        return math.isfinite(meas.position) and bool(np.all(np.isfinite(meas.currents)))

    def publish_extras(self, stamp: Time) -> None:
        """After a sample's sensors: what only this kind of rig publishes (nothing here)."""

    def _publish_sensors(self, stamp: Time, meas) -> None:
        """Position, then currents, of one sample (messages reused: no allocation per sample)."""
        pos, cur = self._pos_msg, self._cur_msg
        pos.header.stamp = cur.header.stamp = stamp
        pos.position = meas.position
        cur.current = meas.currents.tolist()
        self.pub_pos.publish(pos)
        self.pub_cur.publish(cur)


def simulator_core(node: Node) -> RigCore:
    """The simulator's core: :class:`MagneticPlant` from the plant-simulator parameters
    and the actuator's physical ones (declared on ``node``)."""
    defaults = rosparams.file_defaults(node.get_name(), PARAM_FILES)
    flat = rosparams.declare(node, (actuators.ACTUATOR_SPEC, *PLANT_SPECS), defaults,
                             read_only=True)
    flat |= rosparams.declare_magnetic(node, defaults)
    settings = PlantSettings.from_flat(flat)
    act = from_flat(flat, settings["setup"])
    return RigCore(MagneticPlant(act, load_forces(act), settings), settings,
                   f"magnetic/{act.setup}", f"{act.setup}: {act.n_coils} coils")


class PlantSimulator(MagneticRigNode):
    """ROS wrapper of the magnetic plant; see the module docstring. Beyond the rig's
    contract it offers what only a simulator can: ground truth, reset, lock-step."""

    def __init__(self, **node_kwargs):
        super().__init__("plant_simulator", simulator_core, **node_kwargs)

    def setup_extras(self) -> None:
        self.pub_truth = (self.create_truth_publisher(MagneticState, TOPICS["truth"])
                          if self.settings["publish_ground_truth"] else None)
        self.create_service(ResetPlant, TOPICS["reset"], self.on_reset)

    def log_suffix(self) -> str:
        return f", seed {self.settings['seed']}"

    def on_reset(self, req: ResetPlant.Request, res: ResetPlant.Response) -> ResetPlant.Response:
        self._events += 1
        modes = {ResetPlant.Request.REST: "rest", ResetPlant.Request.EQUILIBRIUM: "equilibrium"}
        if req.mode not in modes:
            res.success = False
            res.message = f"refused: mode {req.mode} is neither REST (0) nor EQUILIBRIUM (1)"
            self.plant.stats.requests_refused += 1
            self.get_logger().warn(res.message, throttle_duration_sec=1.0)
            return res
        target = "rest" if req.mode == ResetPlant.Request.REST else f"equilibrium{req.equilibrium_index}"
        try:
            res.position = self.plant.reset_to(target)
            res.success, res.message = True, f"reset to {target}"
        except ValueError as exc:
            res.success, res.message = False, f"refused: {exc}"
            self.plant.stats.requests_refused += 1
        self.get_logger().info(res.message)
        return res

    # -------------------------------------------------------------- samples
    def sample_is_finite(self, meas) -> bool:
        return super().sample_is_finite(meas) and bool(np.all(np.isfinite(self.plant.x)))

    def publish_extras(self, stamp: Time) -> None:
        if self.truth_subscribed:
            self.pub_truth.publish(self.truth_msg(self.plant.truth(), stamp))

    def truth_msg(self, truth, stamp: Time) -> MagneticState:
        i_d = self.plant.params.i_d
        n = self.plant.act.n_coils
        msg = MagneticState(position=float(truth.x[0]), velocity=float(truth.x[1]),
                            current=truth.x[2:2 + n].tolist(),
                            piezo_deflection=float(truth.x[i_d]),
                            piezo_velocity=float(truth.x[i_d + 1]),
                            coil_voltage=truth.u_coil.tolist(), piezo_voltage=truth.u_piezo,
                            contact_force=truth.contact_force, energy=truth.energy)
        msg.header.stamp = stamp
        return msg

    def publish_sample_again(self) -> None:
        """Republish the current sample's sensors without drawing new noise."""
        stamp = to_msg_time(self.stamp_ns())
        self.pub_clock.publish(Clock(clock=stamp))
        self._publish_sensors(stamp, self.plant._delay[0])


def _run(node: SampledPlantNode) -> int:
    # the events executor halves the per-sample cost of the lock-step loop (bench/)
    executor = EventsExecutor() if node.settings["executor"] == "events" else SingleThreadedExecutor()
    if not node.lockstep:
        return spin(node, executor)
    executor.add_node(node)
    node.run_lockstep(executor)
    return 0


def make_plant_node(**node_kwargs) -> SampledPlantNode:
    """The simulator node of the ``actuator`` parameter (the registry's ``plant_node``):
    one rig per process."""
    probe = rclpy.create_node("plant_simulator", context=node_kwargs.get("context"),
                              parameter_overrides=node_kwargs.get("parameter_overrides"))
    try:
        defaults = rosparams.file_defaults("plant_simulator", ("plant_simulator.yaml",))
        actuator = rosparams.declare(probe, [actuators.ACTUATOR_SPEC], defaults)["actuator"]
    finally:
        probe.destroy_node()
    actuators.ACTUATOR_SPEC.check(actuator)
    return actuators.load(actuators.get(actuator).plant_node)(**node_kwargs)


def main(args=None) -> int:
    return run_node(make_plant_node, "plant_simulator", args, _run)
