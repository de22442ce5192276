"""The plant simulator for the sphere micromirror (``plant_simulator`` with ``actuator: sphere``).

Thin layer over :class:`kickcatch_ros.sphere.plant.SpherePlant`. One process
hosts one actuator: a sphere rig is its own ``plant_simulator`` instance. It
publishes the measured surface normal (geometry_msgs/Vector3Stamped) and
obeys streamed beam voltages and pulse programs; the sample clock, the
lock-step handshake and the diagnostics are those of the magnetic plant
(:mod:`kickcatch_ros.ros.plant_base`). Contract: msg_schemas/README.md.
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Vector3, Vector3Stamped
from kickcatch_interfaces.msg import BeamVoltageCommand, PulseProgram, SphereState
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from kickcatch_ros.actuators import ACTUATOR_SPEC
from kickcatch_ros.rig import SAMPLING_SPECS
from kickcatch_ros.ros import params as rosparams
from kickcatch_ros.ros.convert import from_msg_time, to_msg_time
from kickcatch_ros.contract import SPHERE as TOPICS
from kickcatch_ros.ros.plant_base import SampledPlantNode
from kickcatch_ros.ros.qos import STREAM as QOS
from kickcatch_ros.settings import validated
from kickcatch_ros.sphere.params import SPHERE_SPECS
from kickcatch_ros.sphere.params import from_flat as sphere_from_flat
from kickcatch_ros.sphere.plant import SPHERE_PLANT_SPECS, SpherePlant, SpherePlantSettings

PARAM_FILES = ("plant_simulator.yaml", "sphere_actuator.yaml")
NODE_SPECS = (ACTUATOR_SPEC, *SAMPLING_SPECS)   # the node's own; the rest: the sphere's


class _Settings(dict):
    """Node-level values plus the sample period of the sphere plant."""

    def __init__(self, values, dt_ns: int):
        super().__init__(values)
        self.dt_ns = dt_ns


def _unique(specs):
    seen, out = set(), []
    for s in specs:  # sphere.max_voltage_v is in both tables, with one meaning
        if s.name not in seen:
            seen.add(s.name)
            out.append(s)
    return tuple(out)


class SpherePlantSimulator(SampledPlantNode):
    command_name = "beam command"

    def __init__(self, **node_kwargs):
        super().__init__("plant_simulator", **node_kwargs)
        defaults = rosparams.file_defaults(self.get_name(), PARAM_FILES)
        flat = rosparams.declare(self, NODE_SPECS, defaults)
        flat |= rosparams.declare(self, _unique(SPHERE_PLANT_SPECS + SPHERE_SPECS), defaults)
        ps = SpherePlantSettings.from_flat(flat)
        self.plant = SpherePlant(sphere_from_flat(flat), ps)
        self.settings = _Settings(validated(flat, NODE_SPECS), ps.dt_ns)
        self.hardware_id = f"sphere/{ps.fidelity}"
        self.setup_sampling()
        self._last_normal = np.array([0.0, 0.0, 1.0])
        self.pub_normal = self.create_publisher(Vector3Stamped, TOPICS["normal"], QOS)
        self.sensor_publishers = (self.pub_normal,)
        self.pub_truth = (self.create_truth_publisher(SphereState, TOPICS["truth"])
                          if self.settings["publish_ground_truth"] else None)
        self.create_subscription(BeamVoltageCommand, TOPICS["beam_cmd"], self.on_beam_cmd, QOS)
        self.create_subscription(PulseProgram, TOPICS["pulse_cmd"], self.on_pulses, QOS)
        self.create_service(Trigger, TOPICS["reset"], self.on_reset)
        self.get_logger().info(f"sphere ({ps.fidelity}), {1e9 / self.dt_ns:.0f} Hz, "
                               f"{self.settings['clock_mode']}")

    # ------------------------------------------------------------- commands
    def on_beam_cmd(self, msg: BeamVoltageCommand) -> None:
        self.on_command(from_msg_time(msg.header.stamp), list(msg.voltage))

    def check_command(self, voltage, age: float):
        return self.plant.check_voltages(voltage, age)

    def apply_checked(self, u) -> None:
        self.plant.apply_voltages(u)

    def on_pulses(self, msg: PulseProgram) -> None:
        self._events += 1
        start_ns = from_msg_time(msg.start_time)
        start = None if start_ns == 0 else (start_ns - self._t0_ns) * 1e-9
        reason = self.plant.command_pulses(list(msg.amplitude), list(msg.delay), list(msg.width),
                                           start)
        if reason is not None:
            self.get_logger().error(f"pulse program rejected: {reason}", throttle_duration_sec=1.0)

    def on_reset(self, _req, res: Trigger.Response) -> Trigger.Response:
        self._events += 1
        self.plant.reset_to("rest")
        res.success, res.message = True, "reset to rest"
        return res

    # -------------------------------------------------------------- samples
    def publish_sample(self) -> None:
        meas = self.plant.measure()
        if not (np.all(np.isfinite(meas.normal)) and self.plant.state_is_finite()):
            self.plant._hold_safe("non-finite measurement")
            return
        stamp = to_msg_time(self.stamp_ns())
        self._last_normal = meas.normal
        self.publish_clock_and_diagnostics(stamp)
        self._publish_normal(stamp)
        if self.truth_subscribed:
            truth = self.plant.truth()
            st = SphereState(normal=Vector3(x=float(truth.normal[0]), y=float(truth.normal[1]),
                                            z=float(truth.normal[2])),
                             angles=truth.angles.tolist(), beam_voltage=truth.voltage.tolist(),
                             settled=bool(truth.settled))
            st.header.stamp = stamp
            self.pub_truth.publish(st)

    def _publish_normal(self, stamp) -> None:
        n = self._last_normal
        msg = Vector3Stamped(vector=Vector3(x=float(n[0]), y=float(n[1]), z=float(n[2])))
        msg.header.stamp = stamp
        msg.header.frame_id = "sphere_plant"
        self.pub_normal.publish(msg)

    def publish_sample_again(self) -> None:
        stamp = to_msg_time(self.stamp_ns())
        self.pub_clock.publish(Clock(clock=stamp))
        self._publish_normal(stamp)
