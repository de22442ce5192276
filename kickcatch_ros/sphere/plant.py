"""Hardware emulation of the sphere micromirror around the physics (no rclpy).

:class:`SpherePlant` is what the plant-simulator node wraps for the sphere
(the counterpart of :class:`kickcatch_ros.magnetic.plant.MagneticPlant`): it
validates and saturates beam-voltage commands, runs a command watchdog,
executes pulse programs with sub-sample timing, adds seeded noise to the
measured mirror normal, injects the model mismatch of Section 5 and holds a
safe state if the integrator fails. One call of :meth:`measure` and one of
:meth:`advance` per sample; everything is deterministic for a seed.

Time: sample k is at t_k = k dt, dt = round(1e9 / sample_rate_hz) ns.
:meth:`measure` reports the state at t_k; :meth:`advance` steps over
[t_k, t_k+1) with the voltages of that interval. A command given between
the two acts from t_k on (zero-order hold); a pulse program acts from its
``start_time`` (plant s; None or a past time = t_k) with exact edge times.

Commands
--------
* Streamed setpoints, :meth:`command_voltages`: four voltages, V, held until
  the next one; saturated to [0, max_voltage_v] (counted).
* Pulse programs, :meth:`command_pulses`: beam k at ``amplitude[k]`` from
  ``start_time + delay[k]`` for ``width[k]`` s (msg PulseProgram). From its
  start to its last falling edge a program owns the beams (0 V outside its
  pulses); the held setpoint applies again afterwards. A new program
  replaces an unfinished one at once.
* Watchdog: armed while the held setpoint has a beam above 0 V. No valid
  command (setpoint or program; a program counts until its last edge) for
  ``cmd_timeout_s`` -> the setpoint is dropped (0 V) and status ERROR until
  the next valid command. A held 0 V setpoint or pulse-only control never
  trips it (its action would change nothing).

Fidelities
----------
* ``full``: the 28-state model of :mod:`kickcatch_ros.sphere.model` with
  simulate.py's solver (LSODA, rtol 1e-6, compiled rhs and Jacobian),
  restarted exactly at every voltage edge, also inside a sample
  (:class:`~kickcatch_ros.sphere.steppers.FullStepper`). ``integrator.keep_solver`` (default) keeps one
  solver running across samples between edges (samples from its dense
  output: ~0.15 ms per sample at rest, ~0.4 s CPU per 100 ms kick on this
  machine); false restarts it every sample via simulate() (~1.1 ms at rest,
  ~0.6 s per kick). Both agree with experiments.run_kick to <= 1e-6 in the
  normal (kept: ~2e-8).
* ``discrete``: eq. (52) from a primitive table
  (:class:`~kickcatch_ros.sphere.primitives.DiscreteSphereModel`). A program
  must be a primitive of the table's :class:`PrimitiveGrid`
  (:func:`program_to_action`): action a <=> the low voltage v_low on beams a
  and a+1 (indices mod 4; Fig. 2b beams a+1, a+2), the high voltage on the
  other two, u_K = (V_high - v_low) / (v_max - v_low) (Section 4.2), both
  pairs of the grid's widths, the high pair's delay minus the low pair's
  equal to the grid's delay, any common delay >= 0. The kick starts at
  T0 = start_time + min(delay); the normal moves from n0 to
  n1 = n0 + dn (dn of the table, mismatch applied) along a smoothstep
  3s^2 - 2s^3, s = (t - T0) / T_settle, T_settle the table's settle time
  interpolated like dn (its window where a kick never settled): C1, no jump,
  reaches n1 exactly when ``settled`` turns true. The table knows only the
  end state, so this path is an interpolation, not dynamics. Rejected with
  a reason: programs that are not a primitive (closest action's mismatches
  named) or fit several actions (all beams equal), u_K outside the table's
  intensities (no extrapolation; a one-intensity table takes only that
  one), and any program before the previous kick has settled (the table
  holds kicks of a resting sphere). An all-zero program is accepted as a
  no-op. Non-zero streamed setpoints are rejected (not a primitive); 0 V
  setpoints are accepted (they feed the watchdog).

Mismatch (Section 5) and kick scatter
-------------------------------------
Each kick's normal change is mapped by M = s R(theta): R turns it by
theta = ``mismatch.direction_deg`` (+ a seeded draw of
``kick.scatter_direction_deg``) about the vertical, counter-clockwise seen
from above (the kick's polar angle sigma grows by theta); s =
``mismatch.width_scale`` (x (1 + ``kick.scatter_rel`` draw)) scales |dn|,
so the rotation width Psi to first order. Discrete: n1 = n0 + M dn, exactly.
Full: a kick episode runs from the first sample with a non-zero voltage (or
the start of a program) until ``settled``; during it the reported normal is
n0 + M (n_model - n0), the model's own motion mapped (transient included);
at its end the model state is re-based: the sphere is turned about its
full-sphere centre so that its normal equals the reported one (the beam
tips keep touching the spherical surface as before; only the small gravity
torque of the shifted centre of gravity changes, as for any resting
orientation). Turning which beams get which voltage cannot realise an
arbitrary angle on a four-fold rig; this can. With M = identity nothing is
re-based and the plant is the model, bit for bit.

Settled (full): no program pending or running, all applied voltages 0 V,
and the mirror normal turning slower than ``settle.rate_deg_s`` for
``settle.hold_s`` (longer than half the ~23 ms rocking period, so a
turnaround of the rocking does not count).

Safety: an integrator failure or a non-finite or unphysical outcome freezes
the sphere at rest at its last finite orientation with every beam at 0 V
and reports ERROR until a reset.

Code: this module holds what the fidelities share (sampling, commands,
watchdog, sensor, safety, diagnostics); the physics of each fidelity is one
stepper of :mod:`kickcatch_ros.sphere.steppers`, chosen once by
``sphere.fidelity`` (:data:`~kickcatch_ros.sphere.steppers.STEPPERS`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from kickcatch_ros.contract import KICK_MAX_LEAD_S, SPHERE_RATE_HZ
from kickcatch_ros.rig import Status
from kickcatch_ros.settings import ParamSpec, SampledSettings, SettingsError, validated
from kickcatch_ros.sphere import experiments as ex
from kickcatch_ros.sphere import primitives as pr
from kickcatch_ros.sphere.params import SphereActuator
from kickcatch_ros.sphere.simulate import RectPulses
from kickcatch_ros.sphere.steppers import (EDGE_EPS_S, STEPPERS, KickLog, KickRecord, Program,
                                           SphereStepperError, Stepper)

N_BEAMS = 4
MAX_TILT_DEG = 45.0         # largest tilt reset_to_normal accepts (workspace ~40 deg)

_P = "sphere."
SPHERE_PLANT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(_P + "fidelity", "str", "full (28-state model) or discrete (eq. 52 primitive table)",
              choices=tuple(STEPPERS), default="full"),
    # 1 kHz: a kick's edges are executed exactly whatever the rate; the sphere settles in
    # 50-80 ms and rocks with a ~23 ms period, so 1 kHz gives >20 samples per rocking
    # period and ~100 per kick, while the paper's controller decides once per kick.
    ParamSpec(_P + "sample_rate_hz", "float", "Hz, sensor and command sample rate", 100.0,
              20000.0, default=SPHERE_RATE_HZ),
    ParamSpec(_P + "seed", "int", "seed of sensor noise and kick scatter", 0, 2**31 - 1, default=1),
    ParamSpec(_P + "initial_normal", "float[]", "mirror normal (3,) of the initial rest, plant frame",
              -1.0, 1.0, default=(0.0, 0.0, 1.0)),
    ParamSpec(_P + "cmd_timeout_s", "float", "s, command watchdog (plant time)", 1e-4, 10.0,
              default=0.01),
    ParamSpec(_P + "stale_command_s", "float", "s, oldest accepted command stamp (realtime)",
              1e-4, 10.0, default=0.005),
    ParamSpec(_P + "max_voltage_v", "float", "V, beam voltage limit (Section 4.1: 0-80 V)", 0.0,
              1000.0, default=80.0),
    ParamSpec(_P + "max_program_s", "float", "s, longest pulse program (last falling edge)", 1e-4,
              10.0, default=0.1),
    ParamSpec(_P + "normal_noise", "float", "1-sigma noise of each measured normal component",
              0.0, 0.1, default=1e-4),
    ParamSpec(_P + "mismatch.direction_deg", "float", "deg, Section 5 kick-direction error "
              "(counter-clockwise from above)", -180.0, 180.0, default=0.0),
    ParamSpec(_P + "mismatch.width_scale", "float", "scale of each kick's normal change", 0.0,
              10.0, default=1.0),
    ParamSpec(_P + "kick.scatter_rel", "float", "1-sigma relative scatter of each kick's width",
              0.0, 1.0, default=0.0),
    ParamSpec(_P + "kick.scatter_direction_deg", "float", "deg, 1-sigma scatter of each kick's "
              "direction", 0.0, 90.0, default=0.0),
    ParamSpec(_P + "settle.rate_deg_s", "float", "deg/s, normal rate below which the sphere rests",
              0.0, 1e4, default=ex.SETTLE_RATE_DEG_S),
    ParamSpec(_P + "settle.hold_s", "float", "s, time below settle.rate_deg_s to be settled", 0.0,
              1.0, default=0.015),
    ParamSpec(_P + "integrator.keep_solver", "bool", "full fidelity: keep one LSODA solver "
              "across samples (else restart it every sample)", default=True),
    ParamSpec(_P + "primitives_file", "str", "primitive table (.npz) of the discrete fidelity; "
              "empty = the default PrimitiveGrid, built on first use", default=""),
    ParamSpec(_P + "primitives_cache_dir", "str", "directory of the default primitive table",
              default="out/sphere"),
    ParamSpec(_P + "discrete.voltage_tol_v", "float", "V, tolerance of a primitive's voltages",
              0.0, 80.0, default=0.5),
    ParamSpec(_P + "discrete.time_tol_s", "float", "s, tolerance of a primitive's widths, delays",
              0.0, 1e-2, default=1e-5),
)


@dataclass(frozen=True)
class SpherePlantSettings(SampledSettings):
    """Validated sphere plant-simulator parameters (names in SPHERE_PLANT_SPECS)."""

    RATE_KEY: ClassVar[str] = _P + "sample_rate_hz"

    @property
    def fidelity(self) -> str:
        return self.values[_P + "fidelity"]

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any]) -> SpherePlantSettings:
        settings = cls(validated(flat, SPHERE_PLANT_SPECS))
        try:
            _unit_normal(settings[_P + "initial_normal"])
        except ValueError as exc:
            raise SettingsError(f"parameter '{_P}initial_normal': {exc}") from exc
        return settings


@dataclass
class SphereCommandStats:
    """Counters of everything the plant did with its commands."""

    accepted: int = 0
    rejected_nonfinite: int = 0
    rejected_length: int = 0
    rejected_stale: int = 0
    rejected_not_primitive: int = 0     # non-zero setpoint in the discrete fidelity
    saturated: int = 0
    lost: int = 0
    watchdog_trips: int = 0
    programs_accepted: int = 0
    programs_rejected_nonfinite: int = 0
    programs_rejected_length: int = 0
    programs_rejected_negative: int = 0
    programs_rejected_too_long: int = 0
    programs_rejected_not_primitive: int = 0
    programs_rejected_busy: int = 0     # discrete: the previous kick has not settled
    programs_rejected_lead: int = 0     # starts more than KICK_MAX_LEAD_S ahead
    programs_saturated: int = 0
    programs_replaced: int = 0
    kicks: int = 0
    kicks_outside_table: int = 0        # discrete: n0 outside the table, clipped to its edge

    @property
    def rejected(self) -> int:
        return (self.rejected_nonfinite + self.rejected_length + self.rejected_stale
                + self.rejected_not_primitive)

    @property
    def programs_rejected(self) -> int:
        return (self.programs_rejected_nonfinite + self.programs_rejected_length
                + self.programs_rejected_negative + self.programs_rejected_too_long
                + self.programs_rejected_not_primitive + self.programs_rejected_busy
                + self.programs_rejected_lead)


@dataclass(frozen=True)
class Measurement:
    """What the hardware's sensor reports for one sample."""

    t: float                # plant time of the sample, s
    normal: np.ndarray      # (3,) mirror normal, unit vector with seeded noise, plant frame


@dataclass(frozen=True)
class Truth:
    """Ground truth at one sample (never needed by a controller)."""

    t: float
    x: np.ndarray           # (28,) model state, mismatch applied (discrete: rest turned to the normal)
    normal: np.ndarray      # (3,) mirror normal, unit vector
    angles: np.ndarray      # (3,) Cardan angles alpha, beta, gamma, rad
    voltage: np.ndarray     # (4,) beam voltages applied at t, V
    settled: bool           # at rest, no program pending or running


# --- programs and primitives ------------------------------------------------------------------

def program_to_action(amplitude: Sequence[float], delay: Sequence[float], width: Sequence[float],
                      grid: pr.PrimitiveGrid, v_tol: float = 0.5, t_tol: float = 1e-5
                      ) -> tuple[int | None, float | None, str | None]:
    """(action, u_K, None) if the program is a primitive of ``grid``, else (None, None, reason).

    See the module doc for the mapping. Voltages V, times s, each (4,).
    An all-zero program is (None, None, None): no kick.
    """
    a, d, w = (np.asarray(v, float) for v in (amplitude, delay, width))
    if not np.any((a > 0.0) & (w > 0.0)):
        return None, None, None
    span = grid.v_max - grid.v_low
    fits, fails = [], []
    for act in range(N_BEAMS):
        lo = [act % 4, (act + 1) % 4]
        hi = [(act + 2) % 4, (act + 3) % 4]
        why = []
        if np.any(np.abs(a[lo] - grid.v_low) > v_tol):
            why.append(f"low pair at {a[lo[0]]:.2f}/{a[lo[1]]:.2f} V, needs {grid.v_low:g} V")
        if abs(a[hi[0]] - a[hi[1]]) > v_tol:
            why.append(f"high pair unequal ({a[hi[0]]:.2f}/{a[hi[1]]:.2f} V)")
        u = (0.5 * (a[hi[0]] + a[hi[1]]) - grid.v_low) / span
        if not -v_tol / span <= u <= 1.0 + v_tol / span:
            why.append(f"high pair {0.5 * (a[hi[0]] + a[hi[1]]):.2f} V outside "
                       f"[{grid.v_low:g}, {grid.v_max:g}] V")
        if np.any(np.abs(w[lo] - grid.width_low) > t_tol) or np.any(np.abs(w[hi] - grid.width_high) > t_tol):
            why.append(f"widths {np.round(1e3 * w, 4).tolist()} ms, need {1e3 * grid.width_low:g} ms "
                       f"(low pair), {1e3 * grid.width_high:g} ms (high pair)")
        if (abs(d[lo[0]] - d[lo[1]]) > t_tol or abs(d[hi[0]] - d[hi[1]]) > t_tol
                or abs((d[hi[0]] - d[lo[0]]) - grid.delay) > t_tol):
            why.append(f"delays {np.round(1e3 * d, 4).tolist()} ms, need high minus low pair "
                       f"{1e3 * grid.delay:g} ms, equal within a pair")
        beams = f"action {act} (low beams {lo[0] + 1}, {lo[1] + 1} of Fig. 2b)"
        if why:
            fails.append((len(why), float(a[lo].sum()), f"{beams}: " + "; ".join(why)))
        else:
            fits.append((act, float(np.clip(u, 0.0, 1.0))))
    if len(fits) > 1:
        return None, None, f"ambiguous: fits actions {[f[0] for f in fits]} (e.g. all beams equal)"
    if not fits:
        return None, None, "not a primitive; closest " + min(fails)[2]
    return fits[0][0], fits[0][1], None


# --- settings helpers -------------------------------------------------------------------------

def _unit_normal(n: Sequence[float]) -> np.ndarray:
    """n (3,) normalised; ValueError unless finite, upward and within MAX_TILT_DEG."""
    v = np.asarray(n, float).ravel()
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"need a finite normal of 3 components, got {list(v)}")
    norm = float(np.linalg.norm(v))
    if norm == 0.0:
        raise ValueError("zero normal")
    v = v / norm
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, v[2]))))
    if tilt > MAX_TILT_DEG:
        raise ValueError(f"normal tilted {tilt:.1f} deg, beyond the {MAX_TILT_DEG:g} deg workspace")
    return v


# --- the plant --------------------------------------------------------------------------------

class SpherePlant:
    """The emulated sphere micromirror: sensor, limits, safety around one fidelity's stepper.

    ``stepper``: the :class:`~kickcatch_ros.sphere.steppers.Stepper` of
    ``sphere.fidelity`` (the physics and its state); ``grid``: the
    PrimitiveGrid programs are mapped to actions with; ``table``: the
    discrete fidelity's primitive table (else None); ``kicks``: the running
    and the last kick (:attr:`kick`, :attr:`last_kick`).
    """

    def __init__(self, p: SphereActuator, settings: SpherePlantSettings):
        self.p = p
        self.settings = settings
        self.fidelity = settings.fidelity
        self.dt = settings.dt
        self.u_max = settings[_P + "max_voltage_v"]
        self.stats = SphereCommandStats()
        # Two streams, so the noise of a sample never depends on when a kick came.
        seed = settings[_P + "seed"]
        self.rng = np.random.default_rng([seed, 0])                    # sensor noise
        self.kicks = KickLog(settings, np.random.default_rng([seed, 1]), self.stats)  # kick scatter
        self.stepper: Stepper = STEPPERS[self.fidelity](p, settings, self.kicks)
        self.grid: pr.PrimitiveGrid = self.stepper.grid
        self.table: pr.PrimitiveTable | None = self.stepper.table
        self.reset_to_normal(settings[_P + "initial_normal"])

    @property
    def kick(self) -> KickRecord | None:
        """The running kick (full: actuation episode), None at rest."""
        return self.kicks.current

    @property
    def last_kick(self) -> KickRecord | None:
        """The last finished (or faulted) kick."""
        return self.kicks.last

    @property
    def x(self) -> np.ndarray:
        """Full fidelity: the model state (28,) without the running kick's mismatch map."""
        return self.stepper.x

    @property
    def n(self) -> np.ndarray:
        """Discrete fidelity: the normal (2,), mismatch included."""
        return self.stepper.n

    # ----------------------------------------------------------------- reset
    def reset_to(self, target: str) -> np.ndarray:
        """Reset to ``rest`` (zero rotation); clear commands, program, kick and fault.

        Returns the normal (3,). Raises ValueError for an unknown target.
        Counters and the noise sequence go on.
        """
        if target != "rest":
            raise ValueError(f"unknown reset target '{target}' (rest, or use reset_to_normal)")
        return self.reset_to_normal((0.0, 0.0, 1.0))

    def reset_to_normal(self, n: Sequence[float]) -> np.ndarray:
        """Reset to rest at mirror normal n (3,), as experiments.initial_state prepares it.

        Full: the sphere placed at n and left 60 ms without voltage (placement
        corrected once), so its normal is n to ~1e-4 and it creeps slowly
        towards zero rotation. Discrete: exactly n. Returns the normal (3,).
        Raises ValueError if n is not finite, upward and within 45 deg.
        """
        v = _unit_normal(n)
        self.stepper.reset((float(v[0]), float(v[1])))
        self.k = getattr(self, "k", 0)
        self.t = self.k * self.dt
        self.u_cmd = np.zeros(N_BEAMS)
        self.last_cmd_t = -math.inf
        self.watchdog_active = False
        self.program: Program | None = None
        self.kicks.clear()
        self.fault: str | None = None
        return self.normal()

    # -------------------------------------------------------------- commands
    def command_voltages(self, voltage: Any, age_s: float = 0.0) -> str | None:
        """Take a beam-voltage setpoint (4,) V; return None if accepted, else the reason.

        ``age_s``: how old its stamp is (s, plant clock). Values outside
        [0, max_voltage_v] are saturated and counted, not rejected.
        """
        u, reason = self.check_voltages(voltage, age_s)
        if reason is None:
            self.apply_voltages(u)
        return reason

    def check_voltages(self, voltage: Any, age_s: float) -> tuple[np.ndarray | None, str | None]:
        """Validate a setpoint on arrival: (saturated (4,) V, None) or (None, reason);
        rejections and saturations are counted here, :meth:`apply_voltages` applies it."""
        u = np.asarray(voltage, dtype=float).ravel()
        if u.shape != (N_BEAMS,):
            self.stats.rejected_length += 1
            return None, f"expected {N_BEAMS} voltages, got {u.size}"
        if not np.all(np.isfinite(u)):
            self.stats.rejected_nonfinite += 1
            return None, "non-finite voltage"
        if not math.isfinite(age_s) or age_s > self.settings[_P + "stale_command_s"]:
            self.stats.rejected_stale += 1
            return None, f"stale command ({age_s * 1e3:.3f} ms old)"
        clipped = np.clip(u, 0.0, self.u_max)
        why = self.stepper.setpoint_reason(clipped)
        if why is not None:
            self.stats.rejected_not_primitive += 1
            return None, why
        if np.any(clipped != u):
            self.stats.saturated += 1
        return clipped, None

    def apply_voltages(self, u: np.ndarray) -> None:
        """Hold checked setpoints ``u`` (4,) V from now on; feeds the watchdog."""
        self.u_cmd = u
        self._note_command()
        self.stats.accepted += 1

    def note_lost_command(self) -> None:
        """A lock-step handshake timed out: the held command stays, the loss counts."""
        self.stats.lost += 1

    def command_pulses(self, amplitude: Any, delay: Any, width: Any,
                       start_time: float | None = None) -> str | None:
        """Take a pulse program; return None if accepted, else the reason.

        Beam k at ``amplitude[k]`` V from ``start_time + delay[k]`` for
        ``width[k]`` s (each (4,), delays and widths >= 0, 0 width = off).
        ``start_time`` (plant s) defaults to, and is clamped to, the start of
        the next sample interval (self.t). Amplitudes are saturated to
        [0, max_voltage_v] (counted). Discrete fidelity: only primitives of
        the table's grid, and only when the previous kick has settled.
        """
        st = self.stats
        a, d, w = (np.asarray(v, float).ravel() for v in (amplitude, delay, width))
        if any(v.shape != (N_BEAMS,) for v in (a, d, w)):
            st.programs_rejected_length += 1
            return f"expected {N_BEAMS} amplitudes, delays and widths, got {a.size}, {d.size}, {w.size}"
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(d)) and np.all(np.isfinite(w))
                and (start_time is None or math.isfinite(start_time))):
            st.programs_rejected_nonfinite += 1
            return "non-finite amplitude, delay, width or start time"
        if np.any(d < 0.0) or np.any(w < 0.0):
            st.programs_rejected_negative += 1
            return f"negative delay or width (delay {d.tolist()} s, width {w.tolist()} s)"
        length = float(np.max(d + w))
        if length > self.settings[_P + "max_program_s"]:
            st.programs_rejected_too_long += 1
            return (f"program lasts {length:.4g} s, longer than sphere.max_program_s = "
                    f"{self.settings[_P + 'max_program_s']:g} s")
        sat = np.clip(a, 0.0, self.u_max)
        start = self.t if start_time is None or start_time < self.t else float(start_time)
        if start > self.t + KICK_MAX_LEAD_S:
            st.programs_rejected_lead += 1
            return (f"program starts {start - self.t:.4g} s ahead of plant time (at most "
                    f"{KICK_MAX_LEAD_S:g} s)")
        tol = (self.settings[_P + "discrete.voltage_tol_v"], self.settings[_P + "discrete.time_tol_s"])
        action, u_k, why = program_to_action(sat, d, w, self.grid, *tol)
        busy = self.stepper.busy_reason(self.program)
        if busy is not None:
            st.programs_rejected_busy += 1
            return busy
        u_k, why = self.stepper.primitive_reason(action, u_k, why)
        if why is not None:
            st.programs_rejected_not_primitive += 1
            return why
        st.programs_saturated += int(np.any(sat != a))
        if self.program is not None:
            st.programs_replaced += 1
        self.program = Program(start, start + length, RectPulses(
            tuple(sat.tolist()), tuple((start + d).tolist()), tuple(w.tolist())),
            action, u_k, start + float(np.min(d)))
        self._note_command()
        st.programs_accepted += 1
        return None

    def state_is_finite(self) -> bool:
        """True while the model state (full: x, discrete: the normal) is finite."""
        return self.stepper.is_finite()

    def _note_command(self) -> None:
        self.last_cmd_t = self.t
        self.watchdog_active = False

    # ---------------------------------------------------------------- sensors
    def normal(self) -> np.ndarray:
        """True mirror normal (3,), unit vector (mismatch included)."""
        return self.stepper.normal()

    def measure(self) -> Measurement:
        """The sensor reading of this sample: the normal plus seeded noise, renormalised."""
        v = self.normal() + self.settings[_P + "normal_noise"] * self.rng.standard_normal(3)
        return Measurement(self.t, v / np.linalg.norm(v))

    def truth(self) -> Truth:
        """Ground truth of this sample."""
        x, psi = self.stepper.truth_state()
        return Truth(self.t, x, self.normal(), psi, self._voltage_at(self.t, self._stream()),
                     self.settled)

    @property
    def settled(self) -> bool:
        """At rest: no program pending or running, no kick in progress, every streamed voltage
        0 V (see module doc; the discrete fidelity holds none but 0 V)."""
        return self.kick is None and self._idle()

    # ---------------------------------------------------------------- physics
    def advance(self) -> None:
        """Step over one sample with the held setpoint / program (watchdog applied)."""
        self._watchdog()
        t0, t1 = self.t, (self.k + 1) * self.dt
        if self.fault is None:
            try:
                self.stepper.advance(t0, t1, self.program, self._segments(t0, t1),
                                     self._next_edge(t1))
            except SphereStepperError as exc:
                self._hold_safe(str(exc))
        self.k += 1
        self.t = self.k * self.dt
        if self.program is not None and self.t >= self.program.t_end - EDGE_EPS_S:
            self.last_cmd_t = max(self.last_cmd_t, self.program.t_end)   # a command until its end
            self.program = None
        if self.fault is None:
            self.stepper.settle(self.t, self._idle())

    def _watchdog(self) -> None:
        last = self.last_cmd_t
        if self.program is not None:
            last = max(last, min(self.t, self.program.t_end))
        expired = self.t - last > self.settings[_P + "cmd_timeout_s"] + 1e-12
        if expired and np.any(self.u_cmd > 0.0):
            self.stats.watchdog_trips += 1
            self.watchdog_active = True
            self.u_cmd = np.zeros(N_BEAMS)

    def _stream(self) -> np.ndarray:
        return np.zeros(N_BEAMS) if self.fault else self.u_cmd

    def _idle(self) -> bool:
        """No program pending or running and every streamed voltage 0 V."""
        return self.program is None and not np.any(self._stream() > 0.0)

    def _voltage_at(self, t: float, stream: np.ndarray) -> np.ndarray:
        if self.fault:
            return np.zeros(N_BEAMS)
        pg = self.program
        if pg is not None and pg.t0 <= t < pg.t_end:
            return pg.pulses(t)
        return stream.copy()

    def _segments(self, t0: float, t1: float) -> list[tuple[float, float, np.ndarray]]:
        """Piecewise-constant voltages over [t0, t1) as (start, end, u (4,)), plant s."""
        cuts = [0.0, t1 - t0]
        pg = self.program
        if pg is not None:
            edges = {pg.t0, pg.t_end, *pg.pulses.breakpoints}
            cuts += [e - t0 for e in edges if t0 + EDGE_EPS_S < e < t1 - EDGE_EPS_S]
        cuts = sorted(set(cuts))
        stream = self._stream()
        return [(t0 + a, t0 + b, self._voltage_at(t0 + 0.5 * (a + b), stream))
                for a, b in zip(cuts[:-1], cuts[1:])]

    def _next_edge(self, t1: float) -> float:
        """The first program edge at or after t1 (s), inf if none."""
        pg = self.program
        if pg is None:
            return math.inf
        later = [e for e in (pg.t0, pg.t_end, *pg.pulses.breakpoints) if e >= t1 - EDGE_EPS_S]
        return min(later) if later else math.inf

    def _hold_safe(self, reason: str) -> None:
        """Freeze at rest at the last finite orientation with every beam at 0 V."""
        self.fault = reason
        self.program = None
        self.stepper.hold_safe()
        self.kicks.abort()

    # ------------------------------------------------------------ diagnostics
    def status(self) -> list[Status]:
        """Diagnostic entries: commands/watchdog, model (integrator), kicks."""
        st = self.stats
        counts = {k: str(v) for k, v in vars(st).items()}
        if self.watchdog_active:
            cmd = Status("commands", 2, f"watchdog: no valid beam command for "
                         f"{self.t - self.last_cmd_t:.4f} s, beams at 0 V", counts)
        elif st.rejected or st.lost or st.saturated or st.programs_rejected or st.programs_saturated:
            cmd = Status("commands", 1, f"{st.rejected} rejected, {st.lost} lost, {st.saturated} "
                         f"saturated setpoints; {st.programs_rejected} rejected, "
                         f"{st.programs_saturated} saturated programs", counts)
        else:
            cmd = Status("commands", 0, "ok", counts)
        n = self.normal()
        vals = {"t": f"{self.t:.6f}", "fidelity": self.fidelity, "settled": str(self.settled),
                "normal": " ".join(f"{c:.6f}" for c in n)}
        integ = (Status("integrator", 2, f"holding a safe state: {self.fault}", vals)
                 if self.fault else Status("integrator", 0, "ok", vals))
        lk = self.kick or self.last_kick
        kv = {"kicks": str(st.kicks)}
        if lk is not None:
            kv.update(action=str(lk.action), u_k=str(lk.u_k), t_start=f"{lk.t_start:.6f}",
                      t_settled=str(lk.t_settled))
        kick = (Status("kicks", 1, f"{st.kicks_outside_table} kicks from outside the primitive "
                       "table (clipped to its edge)", kv) if st.kicks_outside_table
                else Status("kicks", 0, "in progress" if self.kick else "ok", kv))
        return [cmd, integ, kick]
