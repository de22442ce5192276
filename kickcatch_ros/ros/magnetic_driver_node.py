"""The magnetic rig driver: the rig's I/O board in the plant simulator's place.

The same node as the simulator (:class:`kickcatch_ros.ros.plant_node.MagneticRigNode`:
topics, types, units, rate, command verdicts, watchdog, diagnostics) with a
:class:`kickcatch_ros.magnetic.device.DeviceCore` as its core: each sample reads the
device's sensors and writes its coil voltages instead of integrating the physics.
Real time only (a rig cannot wait for a lock-step handshake); no ground truth and no
reset service (simulator only). The device is the parameter ``device``, a
:class:`~kickcatch_ros.magnetic.device.MagneticDevice` class as ``module:Class``,
constructed with ``device_config``. Contract: msg_schemas/README.md.
"""
from __future__ import annotations

from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from kickcatch_ros.magnetic.device import DRIVER_SPECS, DeviceCore, DriverSettings, open_device
from kickcatch_ros.ros import params as rosparams
from kickcatch_ros.ros.plant_node import MagneticRigNode, RigCore
from kickcatch_ros.ros.runner import run_node, spin

NODE_NAME = "magnetic_driver"
PARAM_FILES = ("magnetic_driver.yaml",)


def device_core(node: Node) -> RigCore:
    """The driver's core: the ``device`` parameter's class, opened, behind a DeviceCore."""
    defaults = rosparams.file_defaults(node.get_name(), PARAM_FILES)
    flat = rosparams.declare(node, DRIVER_SPECS, defaults, read_only=True)
    settings = DriverSettings.from_flat(flat)
    device = open_device(settings["device"], settings["device_config"])
    core = DeviceCore(device, settings, name=settings["device"])
    return RigCore(core, settings, f"magnetic/{settings['device']}",
                   f"device {settings['device']}: {core.n_coils} coils, "
                   f"|u| <= {core.coil_u_max:g} V")


class MagneticDriver(MagneticRigNode):
    """The magnetic rig node over a device; see the module docstring."""

    def __init__(self, **node_kwargs):
        try:
            super().__init__(NODE_NAME, device_core, **node_kwargs)
        except BaseException:
            self.close_device()      # opened before a later check failed
            raise

    def close_device(self) -> None:
        """0 V on the coils and the device released (once)."""
        core = getattr(self, "plant", None)
        if isinstance(core, DeviceCore):
            core.close()

    def destroy_node(self) -> None:
        self.close_device()
        super().destroy_node()


def _run(node: MagneticDriver) -> int:
    executor = EventsExecutor() if node.settings["executor"] == "events" else SingleThreadedExecutor()
    return spin(node, executor)


def main(args=None) -> int:
    return run_node(MagneticDriver, NODE_NAME, args, _run)
