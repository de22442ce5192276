"""Hardware emulation of the magnetic actuator around the physics (no rclpy).

:class:`MagneticPlant` is what the plant-simulator node wraps and what
in-process experiments call directly: it validates and saturates commands,
runs a command watchdog, adds seeded sensor noise, quantisation and latency,
scatters the effective kick, steps the physics one sample at a time, and
holds a safe state if the integrator fails. One call of :meth:`measure` and
one of :meth:`advance` per sample; everything is deterministic for a seed.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from kickcatch_ros.contract import KICK_MAX_LEAD_S, MAGNETIC_RATE_HZ
from kickcatch_ros.magnetic import model
from kickcatch_ros.magnetic.params import MagneticActuator
from kickcatch_ros.magnetic.piezo import KickWaveform, SampledWaveform
from kickcatch_ros.magnetic.stepper import MagneticStepper, StepperError
from kickcatch_ros.rig import SAMPLING_SPECS, Status
from kickcatch_ros.settings import ParamSpec, SampledSettings, SettingsError, validated

PLANT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("setup", "str", "Table 2 setup name", default="setup1"),
    ParamSpec("sample_rate_hz", "float", "Hz, sensor and command sample rate", 1000.0, 20000.0,
              default=MAGNETIC_RATE_HZ),
    ParamSpec("seed", "int", "seed of sensor noise and kick scatter", 0, 2**31 - 1, default=1),
    ParamSpec("initial_state", "str", "rest or equilibriumN", default="rest"),
    ParamSpec("cmd_timeout_s", "float", "s, command watchdog (plant time)", 1e-4, 10.0,
              default=0.01),
    ParamSpec("stale_command_s", "float", "s, oldest accepted command stamp (realtime)", 1e-4,
              10.0, default=0.005),
    ParamSpec("sensors.position_noise_m", "float", "m, 1-sigma position noise", 0.0, 1e-3,
              default=2e-6),
    ParamSpec("sensors.position_resolution_m", "float", "m, position quantisation (0 = none)",
              0.0, 1e-3, default=5e-7),
    ParamSpec("sensors.current_noise_a", "float", "A, 1-sigma current noise", 0.0, 1.0,
              default=1e-5),
    ParamSpec("sensors.current_resolution_a", "float", "A, current quantisation (0 = none)",
              0.0, 1.0, default=1e-6),
    ParamSpec("sensors.latency_samples", "int", "samples of measurement delay", 0, 1000,
              default=0),
    ParamSpec("kick.scatter_rel", "float", "1-sigma relative scatter of the effective kick",
              0.0, 1.0, default=0.02),
    *SAMPLING_SPECS,
)


@dataclass(frozen=True)
class PlantSettings(SampledSettings):
    """Validated plant-simulator parameters (see params/plant_simulator.yaml)."""

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any]) -> PlantSettings:
        settings = cls(validated(flat, PLANT_SPECS))
        init = settings["initial_state"]
        if init != "rest" and not (init.startswith("equilibrium") and init[11:].isdigit()):
            raise SettingsError(f"parameter 'initial_state' is '{init}', expected rest or "
                                "equilibriumN (N = index of a stable equilibrium)")
        return settings


@dataclass
class CommandStats:
    """Counters of everything the plant did with its commands."""

    accepted: int = 0
    rejected_nonfinite: int = 0
    rejected_length: int = 0
    rejected_stale: int = 0
    saturated: int = 0
    lost: int = 0
    watchdog_trips: int = 0
    kicks_accepted: int = 0
    kicks_rejected: int = 0
    kicks_saturated: int = 0
    requests_refused: int = 0    # service requests refused (a reset to an unknown mode or well)

    @property
    def rejected(self) -> int:
        return self.rejected_nonfinite + self.rejected_length + self.rejected_stale


@dataclass(frozen=True)
class Measurement:
    """What the hardware's sensors report for one sample."""

    t: float                # plant time of the sample, s
    position: float         # proof-mass centre height, m
    currents: np.ndarray    # (n,) solenoid currents, A


@dataclass(frozen=True)
class Truth:
    """Ground truth at one sample (never needed by a controller)."""

    t: float
    x: np.ndarray           # (n + 4,) state of eq. (13)
    u_coil: np.ndarray      # (n,) applied, saturated coil voltages, V
    u_piezo: float          # applied piezo voltage, V
    contact_force: float    # N, eq. (10)
    energy: float           # J, model.energy



class CommandRules:
    """The contract's rules for the commands of a magnetic rig (msg_schemas/README.md).

    Shared by the simulator's core (:class:`MagneticPlant`) and a rig driver's
    (:class:`kickcatch_ros.magnetic.device.DeviceCore`), so the two cannot drift apart:
    coil commands checked on arrival (length, finite values, age; saturated and counted),
    the watchdog, kicks checked and saturated, and the ``commands`` diagnostic entry.

    A core using it has ``settings`` (``stale_command_s``, ``cmd_timeout_s``), ``stats``
    (:class:`CommandStats`), plant time ``t`` (s), ``fault`` (None, or why it holds a safe
    state) and the limits ``n_coils``, ``coil_u_max`` (V), ``kick_u_max`` (V) and
    ``kick_taus`` ((tau1, tau2), s, of a kick given by its peak only). It calls
    :meth:`_reset_commands` on (re)start and :meth:`_watchdog` once per sample, before
    stepping over it; it may override :meth:`_kick_scale` (the effective kick's scatter)
    and :meth:`_kick_refusal` (a waveform it cannot produce).
    """

    def _reset_commands(self) -> None:
        """No command yet: coils at 0 V, watchdog idle."""
        self.u_cmd = np.zeros(self.n_coils)
        self.u_applied = np.zeros(self.n_coils)
        self.last_cmd_t = -math.inf
        self.watchdog_active = False

    def command_coils(self, voltage: Any, age_s: float = 0.0) -> str | None:
        """Take a coil-voltage command; return None if accepted, else the reason.

        ``voltage`` (V) must have one finite entry per coil; ``age_s`` is how
        old its stamp is (s, plant clock). Out-of-range values are saturated
        at +-max_voltage and counted, not rejected.
        """
        u, reason = self.check_coils(voltage, age_s)
        if reason is None:
            self.apply_coils(u)
        return reason

    def check_coils(self, voltage: Any, age_s: float) -> tuple[np.ndarray | None, str | None]:
        """Validate a command on arrival: (saturated voltages (n,) V, None) or (None, reason).

        Rejections and saturations are counted here; :meth:`apply_coils` applies it
        (at once in lock-step, at its sample in real time). Runs once per sample: plain
        float arithmetic on the n values, numpy only to build the result."""
        u = np.array(voltage, dtype=float).ravel()
        if u.shape != (self.n_coils,):
            self.stats.rejected_length += 1
            return None, f"expected {self.n_coils} voltages, got {u.size}"
        values = u.tolist()
        if not all(map(math.isfinite, values)):
            self.stats.rejected_nonfinite += 1
            return None, "non-finite voltage"
        if not math.isfinite(age_s) or age_s > self.settings["stale_command_s"]:
            self.stats.rejected_stale += 1
            return None, f"stale command ({age_s * 1e3:.3f} ms old)"
        lim = self.coil_u_max
        if max(values) > lim or min(values) < -lim:
            self.stats.saturated += 1
            return np.clip(u, -lim, lim), None
        return u, None

    def apply_coils(self, u: np.ndarray) -> None:
        """Hold checked voltages ``u`` (n,) V from now on; feeds the watchdog."""
        self.u_cmd = u
        self.last_cmd_t = self.t
        self.stats.accepted += 1

    def note_lost_command(self) -> None:
        """A lock-step handshake timed out: the held command stays, the loss counts."""
        self.stats.lost += 1

    def _watchdog(self) -> np.ndarray:
        """The coil voltages (n,) V to hold over this sample: the held command, or 0 V once
        no command was applied for ``cmd_timeout_s`` (a trip is counted) or in a fault."""
        expired = self.t - self.last_cmd_t > self.settings["cmd_timeout_s"] + 1e-12
        if expired and math.isfinite(self.last_cmd_t) and not self.watchdog_active:
            self.stats.watchdog_trips += 1
        self.watchdog_active = expired and math.isfinite(self.last_cmd_t)
        self.u_applied = np.zeros_like(self.u_cmd) if (expired or self.fault) else self.u_cmd
        return self.u_applied

    def _kick_scale(self) -> float:
        """Factor of the effective kick (1: the kick as commanded)."""
        return 1.0

    def _kick_refusal(self, kick: KickWaveform | SampledWaveform) -> str | None:
        """Why this rig cannot produce ``kick``, or None."""
        return None

    def command_kick(self, kick: KickWaveform | SampledWaveform | None = None, *,
                     peak_voltage: float | None = None, samples: Any = None,
                     sample_period: float | None = None, start_time: float | None = None
                     ) -> str | None:
        """Schedule a piezo kick; return None if accepted, else the reason.

        Give either ``peak_voltage`` (eq. 14 with the configured tau1, tau2) or
        ``samples`` (V) with ``sample_period`` (s). ``start_time`` (plant time,
        s) defaults to the start of the next sample. Voltages are saturated to
        [0, U_max] after the seeded scatter has scaled the effective kick. A kick may
        start at most ``KICK_MAX_LEAD_S`` ahead of plant time.
        """
        start = self.t if start_time is None or start_time < self.t else float(start_time)
        scale = self._kick_scale()
        u_max = self.kick_u_max
        try:
            if kick is None and peak_voltage is not None:
                tau1, tau2 = self.kick_taus
                kick = KickWaveform(float(peak_voltage), tau1, tau2, start)
            elif kick is None and samples is not None:
                kick = SampledWaveform(tuple(np.ravel(samples)), float(sample_period), start)
            if kick is None:
                raise ValueError("no waveform given")
            refusal = self._kick_refusal(kick)
            if refusal is not None:
                raise ValueError(refusal)
            if isinstance(kick, KickWaveform):
                u_p = kick.U_p * max(scale, 0.0)
                sat = not 0.0 <= u_p <= u_max
                kick = KickWaveform(min(max(u_p, 0.0), u_max), kick.tau1, kick.tau2,
                                    kick.t_start)
            else:
                arr = kick.array * max(scale, 0.0)
                sat = bool(np.any((arr < 0.0) | (arr > u_max)))
                kick = SampledWaveform(tuple(np.clip(arr, 0.0, u_max)), kick.dt, kick.t_start)
            if not kick.t_start <= self.t + KICK_MAX_LEAD_S:
                raise ValueError(f"starts {kick.t_start - self.t:g} s ahead of plant time "
                                 f"(at most {KICK_MAX_LEAD_S:g} s)")
        except (TypeError, ValueError) as exc:
            self.stats.kicks_rejected += 1
            return f"invalid kick: {exc}"
        self.stats.kicks_saturated += int(sat)
        self.stats.kicks_accepted += 1
        self.kick = kick
        return None

    def command_status(self) -> Status:
        """The ``commands`` diagnostic entry: counters, watchdog, rejections."""
        st = self.stats
        counts = {k: str(v) for k, v in vars(st).items()}
        if self.watchdog_active:
            return Status("commands", 2, f"watchdog: no valid coil command for "
                          f"{self.t - self.last_cmd_t:.4f} s, coils at 0 V", counts)
        if not math.isfinite(self.last_cmd_t):
            return Status("commands", 1, "waiting for the first coil command, coils at 0 V",
                          counts)
        if st.rejected or st.lost or st.saturated or st.kicks_rejected or st.kicks_saturated:
            return Status("commands", 1, f"{st.rejected} rejected, {st.lost} lost, "
                          f"{st.saturated} saturated commands", counts)
        return Status("commands", 0, "ok", counts)


class MagneticPlant(CommandRules):
    """The emulated rig: physics plus sensors, actuator limits and safety."""

    def __init__(self, act: MagneticActuator, forces: Any, settings: PlantSettings):
        self.act = act
        self.settings = settings
        self.params = model.ModelParams(act, forces)
        self.dt = settings.dt
        self.stepper = MagneticStepper(self.params, self.dt)
        self.stats = CommandStats()
        self._stable = None
        try:
            self.reset_to(settings["initial_state"])
        except ValueError as exc:
            raise SettingsError(f"parameter 'initial_state' is '{settings['initial_state']}': "
                                f"{exc}") from exc
        # compile (or load the cached) stepper now, not in the first sample of a run
        self.stepper.step(0.0, self.x, np.zeros(act.n_coils), None)

    # ----------------------------------------------------------------- reset
    def stable_equilibria(self) -> list[float]:
        """Stable levitation heights of this setup, m (ascending)."""
        if self._stable is None:
            from kickcatch_ros.magnetic.equilibria import find_equilibria
            self._stable = list(find_equilibria(self.act, self.params.forces).stable_m)
        return self._stable

    def reset_to(self, target: str) -> float:
        """Reset to ``rest`` or ``equilibriumN``; clear commands, kick and fault.

        Returns the new proof-mass height, m. Raises ValueError for an unknown
        target or equilibrium index. Counters and the noise sequence go on.
        """
        if target == "rest":
            x = model.rest_state(self.params)
        elif target.startswith("equilibrium") and target[11:].isdigit():
            idx, stable = int(target[11:]), self.stable_equilibria()
            if idx >= len(stable):
                raise ValueError(f"equilibrium index {idx} out of range: {self.act.setup} has "
                                 f"{len(stable)} stable equilibria")
            x = model.equilibrium_state(stable[idx], self.params)
        else:
            raise ValueError(f"unknown reset target '{target}'")
        self.x = x
        self.k = 0 if not hasattr(self, "k") else self.k
        self.t = self.k * self.dt
        self._reset_commands()
        self.kick: KickWaveform | SampledWaveform | None = None
        self.fault: str | None = None
        self._delay: deque[Measurement] = deque(maxlen=self.settings["sensors.latency_samples"] + 1)
        if not hasattr(self, "rng"):
            # Two streams, so the noise of a sample never depends on when a kick arrived.
            seed = self.settings["seed"]
            self.rng = np.random.default_rng([seed, 0])        # sensor noise
            self.kick_rng = np.random.default_rng([seed, 1])   # kick scatter
        return float(self.x[0])

    # -------------------------------------------------------------- commands
    # (checked and applied by CommandRules; these are the emulated rig's limits)
    @property
    def n_coils(self) -> int:
        return self.act.n_coils

    @property
    def coil_u_max(self) -> float:
        return self.act.coil_u_max

    @property
    def kick_u_max(self) -> float:
        return self.act.piezo_U_max

    @property
    def kick_taus(self) -> tuple[float, float]:
        return self.act.tau1, self.act.tau2

    def _kick_scale(self) -> float:
        """The seeded scatter of the effective kick (drawn for every kick command)."""
        return 1.0 + self.settings["kick.scatter_rel"] * self.kick_rng.standard_normal()

    # ---------------------------------------------------------------- sensors
    def measure(self) -> Measurement:
        """The sensor readings of this sample (noise, quantisation, latency)."""
        s = self.settings
        n = self.act.n_coils
        pos = float(self.x[0] + s["sensors.position_noise_m"] * self.rng.standard_normal())
        cur = self.x[2:2 + n] + s["sensors.current_noise_a"] * self.rng.standard_normal(n)
        step = s["sensors.position_resolution_m"]
        if step > 0:
            pos = float(np.rint(pos / step)) * step   # np.rint keeps the sign of a zero
        step = s["sensors.current_resolution_a"]
        if step > 0:
            cur = np.rint(cur / step) * step
        new = Measurement(self.t, pos, cur)
        self._delay.append(new)
        if self._delay.maxlen == 1:                  # no latency: the newest reading
            return new
        old = self._delay[0]
        return Measurement(self.t, old.position, old.currents)

    def truth(self) -> Truth:
        """Ground truth of this sample."""
        a, x = self.act, self.x
        i_d = self.params.i_d
        f_c = model.contact_force(x[0] - x[i_d], x[1] - x[i_d + 1], a.k_c, a.F_star, a.r_d)
        u_p = 0.0 if self.kick is None else float(self.kick.voltage(self.t))
        return Truth(self.t, x.copy(), self.u_applied.copy(), u_p, float(f_c),
                     float(model.energy(x, self.params)))

    # ---------------------------------------------------------------- physics
    def advance(self) -> None:
        """Step the physics over one sample with the held command (watchdog applied)."""
        self._watchdog()
        if self.fault is None:
            kick = None if self.kick is None or self.kick.end_time <= self.t else self.kick
            try:
                x = self.stepper.step(self.t, self.x, self.u_applied, kick)
                if not np.isfinite(x).all():
                    raise StepperError("non-finite state")
                self.x = x
            except (StepperError, FloatingPointError, ValueError, ArithmeticError) as exc:
                self._hold_safe(f"integrator failure at t = {self.t:.6f} s: {exc}")
        self.k += 1
        self.t = self.k * self.dt

    def _hold_safe(self, reason: str) -> None:
        """Freeze at the last finite state, at rest, with every actuator off."""
        self.fault = reason
        self.kick = None
        self.u_applied = np.zeros_like(self.u_cmd)
        self.x = self.x.copy()
        self.x[1] = 0.0
        self.x[2:2 + self.act.n_coils] = 0.0
        self.x[self.params.i_d + 1] = 0.0

    # ------------------------------------------------------------ diagnostics
    def status(self) -> list[Status]:
        """Diagnostic entries: commands/watchdog and integrator."""
        cmd = self.command_status()
        integ = (Status("integrator", 2, f"holding a safe state: {self.fault}")
                 if self.fault else Status("integrator", 0, "ok"))
        integ.values = {"t": f"{self.t:.6f}", "z": f"{self.x[0]:.6e}"}
        return [cmd, integ]
