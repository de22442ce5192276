"""The magnetic rig's I/O board behind the plant's core interface (no rclpy).

:class:`MagneticDevice` is what a rig's I/O board offers: the coil drivers (``n_coils``
channels, at most ``max_voltage_v`` each), the position and current sensors, and the
piezo amplifier that fires a kick. :class:`DeviceCore` turns such a device into the core
that :class:`kickcatch_ros.ros.plant_base.SampledPlantNode` samples, with the interface
:class:`~kickcatch_ros.magnetic.plant.MagneticPlant` gives the simulator (``k``, ``t``,
``measure``, ``advance``, ``check_coils``, ``apply_coils``, ``command_kick``,
``note_lost_command``, ``stats``, ``status``), so the magnetic driver node
(``kickcatch_ros.ros.magnetic_driver_node``) is the simulator node with this core: it
reads and writes the device instead of integrating physics. The command rules (length,
finite values, age, saturation, counters, the watchdog, kick limits) are the simulator's
own (:class:`~kickcatch_ros.magnetic.plant.CommandRules`), so the two cannot drift apart.

Writing a driver for a real rig: implement :class:`MagneticDevice` in a module of your
own and start ``magnetic_driver -p device:=your_module:YourBoard`` (``device_config`` is
passed to the constructor: a port, an address, a calibration file). The core calls
``read`` once per published sample (the newest position in m of the proof-mass centre, in
the contract's frame, and the coil currents in A) and ``write_coils`` once per sample (a
late tick writes the samples it catches up on back to back; volts, already saturated to
±``max_voltage_v``, held until the next write); ``fire_kick`` starts the piezo kick at
once (peak V, duration s from onset to zero voltage); ``close`` sets every output to 0 V.
None may block for more than a fraction of a sample; any exception makes the core hold
0 V with an ERROR until the driver restarts. Convert units and frames inside the class;
a board watchdog of a few samples also covers a dead driver process (the core writes
every sample). ``tests/fake_device.py`` is a worked example, checked by
``tests/ros/test_rig_contract.py``.
"""
from __future__ import annotations

import importlib
import math
from dataclasses import replace
from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np

from kickcatch_ros.magnetic.piezo import KickWaveform, SampledWaveform
from kickcatch_ros.magnetic.plant import (PLANT_SPECS, CommandRules, CommandStats, Measurement,
                                          Status)
from kickcatch_ros.settings import ParamSpec, SampledSettings, SettingsError, validated


@runtime_checkable
class MagneticDevice(Protocol):
    """A magnetic rig's I/O board (see the module docstring for how to write one)."""

    n_coils: int             # coil driver channels, one per solenoid
    max_voltage_v: float     # V, largest |coil voltage| the drivers take
    max_kick_voltage_v: float  # V, largest piezo kick peak the amplifier takes

    def read(self) -> tuple[float, np.ndarray]:
        """The newest (position m, coil currents (n,) A)."""

    def write_coils(self, u: np.ndarray) -> None:
        """Hold coil voltages ``u`` (n,) V until the next write."""

    def fire_kick(self, peak_voltage: float, duration_s: float) -> None:
        """Fire a piezo kick now: peak V, duration s (onset to zero voltage)."""

    def close(self) -> None:
        """Every output at 0 V; release the board."""


# The driver's parameters: the device, and the sampling and command rules it shares with
# the simulator (same names, ranges and defaults), real time only.
_SHARED = ("sample_rate_hz", "cmd_timeout_s", "stale_command_s", "command_delay_samples",
           "diagnostics_period_s", "executor", "cpu_core")
DRIVER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("device", "str", "the rig's I/O board: a MagneticDevice class as module:Class "
              "(required)", default=""),
    ParamSpec("device_config", "str", "string handed to the device class's constructor "
              "(a port, an address, a file; '' = its default)", default=""),
    *(s for s in PLANT_SPECS if s.name in _SHARED),
    replace(next(s for s in PLANT_SPECS if s.name == "clock_mode"),
            doc="realtime only: a rig cannot wait for a lock-step handshake",
            choices=("realtime",), default="realtime"),
)


class DriverSettings(SampledSettings):
    """Validated magnetic-driver parameters (see params/magnetic_driver.yaml)."""

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any]) -> DriverSettings:
        mode = flat.get("clock_mode", "realtime")
        if mode == "lockstep":
            raise SettingsError("parameter 'clock_mode' is 'lockstep': the magnetic driver runs "
                                "in real time only (a rig cannot wait for a lock-step "
                                "handshake; use the plant_simulator for lock-step runs)")
        settings = cls(validated(flat, DRIVER_SPECS))
        if not settings["device"]:
            raise SettingsError("parameter 'device' is empty: name the rig's I/O board class "
                                "as module:Class (a kickcatch_ros.magnetic.device.MagneticDevice)")
        return settings


def open_device(spec: str, config: str = "") -> MagneticDevice:
    """Import ``spec`` ("module:Class"), construct it with ``config`` and check what it
    offers; any failure is a :class:`SettingsError` naming the parameter."""
    module, sep, name = spec.partition(":")
    if not (module and sep and name):
        raise SettingsError(f"parameter 'device' is '{spec}': expected module:Class, e.g. "
                            "my_rig.board:Board")
    try:
        mod = importlib.import_module(module)
    except Exception as exc:  # ImportError, or whatever the module raises while importing
        raise SettingsError(f"parameter 'device' is '{spec}': cannot import module "
                            f"'{module}': {exc}") from exc
    cls = getattr(mod, name, None)
    if not callable(cls):
        raise SettingsError(f"parameter 'device' is '{spec}': module '{module}' has no class "
                            f"'{name}'")
    try:
        device = cls(config)
    except Exception as exc:
        raise SettingsError(f"parameter 'device_config' is '{config}': {spec} did not open: "
                            f"{exc}") from exc
    problems = [f"no method {m}()" for m in ("read", "write_coils", "fire_kick", "close")
                if not callable(getattr(device, m, None))]
    n = getattr(device, "n_coils", None)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        problems.append(f"n_coils is {n!r}, expected an integer >= 1")
    for attr in ("max_voltage_v", "max_kick_voltage_v"):
        v = getattr(device, attr, None)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v)
                                                                           and v > 0):
            problems.append(f"{attr} is {v!r}, expected a positive number of volts")
    if problems:
        _close_quietly(device)
        raise SettingsError(f"parameter 'device' is '{spec}': not a MagneticDevice: "
                            + "; ".join(problems))
    return device


def _close_quietly(device: Any) -> None:
    try:
        device.close()
    except Exception:  # noqa: BLE001 - closing a device that failed its checks
        pass


class DeviceCore(CommandRules):
    """The core of the magnetic driver node: samples a :class:`MagneticDevice`.

    One :meth:`measure` (a device read) and one :meth:`advance` (a device write: the held
    command, or 0 V from the watchdog or a fault) per sample; a kick is fired at the
    sample nearest its start. Plant time ``t = k dt`` counts samples from the start.
    """

    def __init__(self, device: MagneticDevice, settings: SampledSettings,
                 name: str | None = None):
        self.device = device
        self.name = name or type(device).__name__
        self.settings = settings
        self.dt = settings.dt
        self.n_coils = int(device.n_coils)
        self.coil_u_max = float(device.max_voltage_v)
        self.kick_u_max = float(device.max_kick_voltage_v)
        self.stats = CommandStats()
        self.k, self.t = 0, 0.0
        self.fault: str | None = None
        self.kick: KickWaveform | SampledWaveform | None = None
        self._fired: KickWaveform | None = None     # the accepted kick fired last
        self.reads = self.writes = self.kicks_fired = 0
        self._closed = False
        self._reset_commands()

    @property
    def kick_taus(self) -> tuple[float, float]:
        raise ValueError("this rig has no default kick shape: give tau1 and tau2")

    def _kick_refusal(self, kick) -> str | None:
        if not isinstance(kick, KickWaveform):
            return ("this rig fires kicks given by peak and duration only (the double "
                    "exponential shape), not sampled waveforms")
        return None

    # ---------------------------------------------------------------- sensors
    def measure(self) -> Measurement:
        """The device's newest reading; NaN (not published, the core holds 0 V) if the
        read fails or has the wrong shape."""
        try:
            position, currents = self.device.read()
            position = float(position)
            currents = np.asarray(currents, dtype=float).reshape(-1)
            if currents.shape != (self.n_coils,):
                raise ValueError(f"read {currents.size} currents, expected {self.n_coils}")
        except Exception as exc:  # noqa: BLE001 - any failure of the board's code
            self._hold_safe(f"device read failed at t = {self.t:.6f} s: {exc}")
            return Measurement(self.t, math.nan, np.full(self.n_coils, math.nan))
        self.reads += 1
        return Measurement(self.t, position, currents)

    # --------------------------------------------------------------- actuators
    def advance(self) -> None:
        """Write this sample's coil voltages (watchdog applied), fire a kick due now, step."""
        u = self._watchdog()
        try:
            self.device.write_coils(u)
            self.writes += 1
        except Exception as exc:  # noqa: BLE001 - any failure of the board's code
            self._hold_safe(f"device write_coils failed at t = {self.t:.6f} s: {exc}")
        kick = self.kick
        if (kick is not None and kick is not self._fired and self.fault is None
                and kick.t_start < self.t + 0.5 * self.dt):
            self._fired = kick
            try:
                self.device.fire_kick(float(kick.U_p), float(kick.end_time - kick.t_start))
                self.kicks_fired += 1
            except Exception as exc:  # noqa: BLE001
                self._hold_safe(f"device fire_kick failed at t = {self.t:.6f} s: {exc}")
        self.k += 1
        self.t = self.k * self.dt

    def _hold_safe(self, reason: str) -> None:
        """Coils at 0 V from now on (the first reason is kept), as the simulator's core
        holds a safe state; the driver must be restarted to leave it."""
        if self.fault is None:
            self.fault = reason
        self.kick = None
        self.u_applied = np.zeros(self.n_coils)
        try:
            self.device.write_coils(self.u_applied)
        except Exception:  # noqa: BLE001 - the fault is reported already
            pass

    def close(self) -> None:
        """0 V on every coil, then release the device (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.device.write_coils(np.zeros(self.n_coils))
        finally:
            self.device.close()

    # ------------------------------------------------------------ diagnostics
    def status(self) -> list[Status]:
        """Diagnostic entries: commands/watchdog (the simulator's rules) and the device."""
        dev = (Status("device", 2, f"holding 0 V: {self.fault}") if self.fault
               else Status("device", 0, "ok"))
        dev.values = {"device": self.name, "t": f"{self.t:.6f}", "reads": str(self.reads),
                      "writes": str(self.writes), "kicks_fired": str(self.kicks_fired)}
        return [self.command_status(), dev]
