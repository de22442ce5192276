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
  (:class:`FullStepper`). ``integrator.keep_solver`` (default) keeps one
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
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from kickcatch_ros.contract import KICK_MAX_LEAD_S
from kickcatch_ros.magnetic.plant import Status
from kickcatch_ros.settings import ParamSpec, SampledSettings, SettingsError, validated
from kickcatch_ros.sphere import experiments as ex
from kickcatch_ros.sphere import model
from kickcatch_ros.sphere import primitives as pr
from kickcatch_ros.sphere.kinematics import cardan_from_matrix, rotation_matrix
from kickcatch_ros.sphere.params import SphereActuator
from kickcatch_ros.sphere.simulate import RectPulses, simulate

N_BEAMS = 4
EDGE_EPS_S = 1e-12          # s: edges this close to a sample boundary fall on it
MAX_TILT_DEG = 45.0         # largest tilt reset_to_normal accepts (workspace ~40 deg)

_P = "sphere."
SPHERE_PLANT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(_P + "fidelity", "str", "full (28-state model) or discrete (eq. 52 primitive table)",
              choices=("full", "discrete"), default="full"),
    # 1 kHz: a kick's edges are executed exactly whatever the rate; the sphere settles in
    # 50-80 ms and rocks with a ~23 ms period, so 1 kHz gives >20 samples per rocking
    # period and ~100 per kick, while the paper's controller decides once per kick.
    ParamSpec(_P + "sample_rate_hz", "float", "Hz, sensor and command sample rate", 100.0,
              20000.0, default=1000.0),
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


@dataclass
class KickRecord:
    """One kick (full: one actuation episode). Normals are (x_sn, y_sn) of eq. (53)."""

    t_start: float                      # s, plant time
    n0: np.ndarray                      # (2,) normal at the start
    transform: np.ndarray               # (2, 2) M = s R(theta) of mismatch and scatter
    action: int | None = None           # primitive action (None: not a primitive)
    u_k: float | None = None            # primitive intensity
    dn_model: np.ndarray | None = None  # (2,) the model's / table's change (full: at settle)
    n1: np.ndarray | None = None        # (2,) normal when settled (mismatch included)
    t_settled: float | None = None      # s
    settle_s: float | None = None       # discrete: transition time
    outside_table: bool = False

    @property
    def dn(self) -> np.ndarray | None:
        """(2,) the applied normal change n1 - n0 (None until settled)."""
        return None if self.n1 is None else self.n1 - self.n0


@dataclass
class _Program:
    t0: float                           # s, plant time of the program origin
    t_end: float                        # s, last falling edge
    pulses: RectPulses                  # absolute start times
    action: int | None = None
    u_k: float | None = None
    t_kick: float = 0.0                 # s, first edge
    started: bool = False

    def nonzero(self) -> bool:
        return any(a > 0.0 and w > 0.0 for a, w in zip(self.pulses.amplitude, self.pulses.width))


class SphereStepperError(RuntimeError):
    """The full model's integration failed or produced a non-finite state."""


class FullStepper:
    """The full model over one sample of piecewise-constant voltage segments.

    ``keep_solver`` (default): one LSODA solver (rtol 1e-6, the compiled rhs
    and Jacobian of :mod:`simulate`) runs on while the voltages stay the
    same; a sample's end state is its dense output, so the solver's own step
    sizes carry over (at rest it takes steps of many samples). It restarts at
    every voltage change, at a program edge (its t_bound, so an edge is hit
    exactly, as simulate() does), and whenever the state handed in is not
    the one it returned (a reset, a mismatch re-base). Otherwise
    :func:`simulate` per sample: the solver restarts at every sample boundary.
    """

    def __init__(self, p: SphereActuator, keep_solver: bool = True, rtol: float = 1e-6):
        from kickcatch_ros.sphere.compiled import pack
        from kickcatch_ros.sphere.simulate import default_atol

        self.p, self.keep_solver, self.rtol = p, keep_solver, rtol
        self._c, self._w = pack(p)
        self._atol = default_atol()
        self._solver = None
        self._u = self._out = None
        self._t_out = math.nan
        self.restarts = 0

    def step(self, x: np.ndarray, segments: Sequence[tuple[float, float, np.ndarray]],
             t_bound: float = math.inf) -> np.ndarray:
        """x (28,) at the end of [(t0, t1, u (4,) V), ...] (plant s, contiguous) from x at the start.

        ``t_bound``: the next voltage edge known in advance (s, >= the last t1).
        """
        try:
            x1 = (self._step_kept(x, segments, t_bound) if self.keep_solver
                  else self._step_restarted(x, segments))
        except (RuntimeError, ValueError, ArithmeticError) as exc:
            self._solver = None
            raise SphereStepperError(str(exc)) from exc
        if not np.all(np.isfinite(x1)):
            self._solver = None
            raise SphereStepperError("non-finite state")
        return x1

    def _step_restarted(self, x, segments) -> np.ndarray:
        t0 = segments[0][0]
        local = [(a - t0, b - t0, u) for a, b, u in segments]
        t_end = local[-1][1]
        return simulate(self.p, x, t_end, _Segments(local), t_eval=np.array([t_end]),
                        rtol=self.rtol).x[-1]

    def _step_kept(self, x, segments, t_bound) -> np.ndarray:
        from scipy.integrate import LSODA
        from kickcatch_ros.sphere.simulate import _callbacks

        xc = np.asarray(x, float)
        last = len(segments) - 1
        for i, (a, b, u) in enumerate(segments):
            sol = self._solver
            if (sol is None or sol.status != "running" or not np.array_equal(u, self._u)
                    or abs(a - self._t_out) > EDGE_EPS_S or not np.array_equal(xc, self._out)):
                u_seg = np.array(u, float)
                fun, jac = _callbacks(lambda t, u_seg=u_seg: u_seg, self._c, self._w)
                # inner segments end at an edge; the last at the sample end, edge or not
                bound = t_bound if i == last and t_bound > b + EDGE_EPS_S else b
                sol = self._solver = LSODA(fun, a, xc, a + 1e3 if math.isinf(bound) else bound,
                                           rtol=self.rtol, atol=self._atol, jac=jac)
                self._u = u_seg
                self.restarts += 1
            while sol.t < b - EDGE_EPS_S:
                msg = sol.step()
                if sol.status == "failed":
                    raise RuntimeError(f"integration failed at t = {sol.t:.6g} s: {msg}")
            xc = sol.y.copy() if abs(sol.t - b) <= EDGE_EPS_S else sol.dense_output()(b)
            self._out, self._t_out = xc.copy(), b
        return xc


class _Segments:
    piecewise_constant = True

    def __init__(self, segments):
        self.segments = segments
        self.breakpoints = tuple(s[0] for s in segments[1:])

    def __call__(self, tau: float) -> np.ndarray:
        for t0, t1, u in self.segments:
            if tau < t1:
                return u
        return self.segments[-1][2]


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


@dataclass
class PrimitiveTable:
    """A loaded primitive table: the discrete model, its grid and settle times."""

    model: pr.DiscreteSphereModel
    grid: pr.PrimitiveGrid
    settle_ms: np.ndarray | None        # (n, n, m) or None
    path: str

    def __post_init__(self):
        from scipy.interpolate import RegularGridInterpolator

        self._settle = None
        if self.settle_ms is not None:
            s = np.where(np.isfinite(self.settle_ms), self.settle_ms, 1e3 * self.grid.window)
            ax, u = self.model.axis, self.model.u_k
            self._settle = (RegularGridInterpolator((ax, ax), s[:, :, 0]) if len(u) == 1 else
                            RegularGridInterpolator((ax, ax, u), s))

    def settle_s(self, n: Sequence[float], action: int, u_k: float) -> float:
        """Settle time (s) of a kick: the table's, interpolated like dn; else its window."""
        if self._settle is None:
            return self.grid.window
        lim = self.model.axis[-1]
        q = np.clip(ex.rotate_normal(n, -action), -lim, lim)
        u = float(np.clip(u_k, self.model.u_k[0], self.model.u_k[-1]))
        val = float(self._settle(np.array([*q, u] if len(self.model.u_k) > 1 else q))[0])
        return min(max(1e-3 * val, 0.0), self.grid.window)

    def covers(self, n: Sequence[float], action: int) -> bool:
        q = ex.rotate_normal(n, -action)
        return bool(np.all(np.abs(q) <= self.model.axis[-1] + 1e-12))


_TABLES: dict[tuple[str, float], PrimitiveTable] = {}


def load_table(path: str | Path) -> PrimitiveTable:
    """Load (once per process and file version) a primitive table written by build_primitives."""
    path = Path(path).resolve()
    key = (str(path), path.stat().st_mtime)
    if key not in _TABLES:
        m = pr.DiscreteSphereModel.from_file(path)
        g = dict(m.meta.get("grid", {}))
        if "u_k" in g:
            g["u_k"] = tuple(g["u_k"])
        with np.load(path) as z:
            settle = np.asarray(z["settle_ms"], float) if "settle_ms" in z.files else None
        _TABLES[key] = PrimitiveTable(m, pr.PrimitiveGrid(**g), settle, str(path))
    return _TABLES[key]


def default_table(p: SphereActuator, cache_dir: str | Path) -> PrimitiveTable:
    """The default PrimitiveGrid table in ``cache_dir``, built on first use (~8 s CPU)."""
    grid = pr.PrimitiveGrid()
    _, npz = pr.cache_paths(cache_dir, pr.cache_key(p, grid))
    if not npz.exists():
        out = pr.build_primitives(p, grid, cache_dir, workers=2, progress=False)
        if not out["complete"]:
            raise RuntimeError(f"primitive table {npz} could not be built")
    return load_table(npz)


# --- geometry helpers -------------------------------------------------------------------------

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


def _rot2(theta_rad: float) -> np.ndarray:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


def _normal3(x: np.ndarray) -> np.ndarray:
    """Mirror normal (3,) of state x (28,): body z in the inertial frame."""
    return rotation_matrix(x[model.PSI])[:, 2].copy()


def turn_state_to_normal(x: np.ndarray, m: np.ndarray, d_cog: float) -> np.ndarray:
    """x (28,) with the sphere turned about its full-sphere centre so that its normal is m (3,).

    Smallest rotation R from the current normal to m (axis normal x m); the
    attitude becomes R A, the centre of gravity moves with it around the
    fixed full-sphere centre, its velocity turns with R; the body-frame
    angular velocity and the beams are unchanged.
    """
    a = rotation_matrix(x[model.PSI])
    n = a[:, 2]
    v = np.cross(n, m)
    s, c = float(np.linalg.norm(v)), float(n @ m)
    out = np.array(x, float).copy()
    if s < 1e-15:
        return out
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    r = np.eye(3) + k + k @ k * ((1.0 - c) / (s * s))
    a1 = r @ a
    off = np.array([0.0, 0.0, d_cog])
    centre = x[model.XI] + a @ off
    out[model.PSI] = cardan_from_matrix(a1)
    out[model.XI] = centre - rotation_matrix(out[model.PSI]) @ off
    out[model.XID] = r @ x[model.XID]
    return out


def _smoothstep(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


# --- the plant --------------------------------------------------------------------------------

class SpherePlant:
    """The emulated sphere micromirror: physics (full or discrete) plus sensor, limits, safety."""

    def __init__(self, p: SphereActuator, settings: SpherePlantSettings):
        self.p = p
        self.settings = settings
        self.fidelity = settings.fidelity
        self.dt = settings.dt
        self.u_max = settings[_P + "max_voltage_v"]
        self.stats = SphereCommandStats()
        self.stepper = FullStepper(p, settings[_P + "integrator.keep_solver"])
        self.table: PrimitiveTable | None = None
        if self.fidelity == "discrete":
            f = settings[_P + "primitives_file"]
            if f:
                if not Path(f).exists():
                    raise FileNotFoundError(f"sphere.primitives_file {f} does not exist (build one "
                                            "with `kickcatch sphere primitives`)")
                self.table = load_table(f)
            else:
                self.table = default_table(p, settings[_P + "primitives_cache_dir"])
            self.grid = self.table.grid
            ex.rest(p)              # truth() places the rest state at the normal
        else:
            self.grid = pr.PrimitiveGrid()
            ex.warm(p)              # load the compiled model before the first sample
        self.reset_to_normal(settings[_P + "initial_normal"])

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
        nxy = (float(v[0]), float(v[1]))
        if self.fidelity == "full":
            self.x = np.array(ex.initial_state(self.p, nxy), float)
        else:
            self.n = np.array(nxy)
        self.k = getattr(self, "k", 0)
        self.t = self.k * self.dt
        self.u_cmd = np.zeros(N_BEAMS)
        self.last_cmd_t = -math.inf
        self.watchdog_active = False
        self.program: _Program | None = None
        self.kick: KickRecord | None = None          # running kick / episode
        self.last_kick: KickRecord | None = None     # the last finished one
        self._quiet_since = -math.inf                # at rest
        self.fault: str | None = None
        if not hasattr(self, "rng"):
            # Two streams, so the noise of a sample never depends on when a kick came.
            seed = self.settings[_P + "seed"]
            self.rng = np.random.default_rng([seed, 0])        # sensor noise
            self.kick_rng = np.random.default_rng([seed, 1])   # kick scatter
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
        if self.fidelity == "discrete" and np.any(clipped > 0.0):
            self.stats.rejected_not_primitive += 1
            return None, ("discrete fidelity: non-zero streamed voltages are not a primitive; "
                          "send a pulse program")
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
        if self.fidelity == "discrete":
            if self.program is not None or self.kick is not None:
                st.programs_rejected_busy += 1
                end = (self.kick.t_start + self.kick.settle_s) if self.kick else self.program.t_end
                return (f"discrete fidelity: kick in progress until t = {end:.4f} s; the discrete "
                        "model kicks a resting sphere only")
            if why is None and action is not None:
                u_lo, u_hi = float(self.table.model.u_k[0]), float(self.table.model.u_k[-1])
                tol_u = tol[0] / (self.grid.v_max - self.grid.v_low)
                if not u_lo - tol_u <= u_k <= u_hi + tol_u:
                    why = (f"u_K = {u_k:.4f} outside the table's intensities [{u_lo:g}, {u_hi:g}] "
                           "(no extrapolation)")
                u_k = float(np.clip(u_k, u_lo, u_hi))
            if why is not None:
                st.programs_rejected_not_primitive += 1
                return f"discrete fidelity: {why}"
        st.programs_saturated += int(np.any(sat != a))
        if self.program is not None:
            st.programs_replaced += 1
        self.program = _Program(start, start + length, RectPulses(
            tuple(sat.tolist()), tuple((start + d).tolist()), tuple(w.tolist())),
            action, u_k, start + float(np.min(d)))
        self._note_command()
        st.programs_accepted += 1
        return None

    def state_is_finite(self) -> bool:
        """True while the model state (full: x, discrete: the normal) is finite."""
        state = self.x if self.fidelity == "full" else self.n
        return bool(np.all(np.isfinite(state)))

    def _note_command(self) -> None:
        self.last_cmd_t = self.t
        self.watchdog_active = False

    # ---------------------------------------------------------------- sensors
    def normal(self) -> np.ndarray:
        """True mirror normal (3,), unit vector (mismatch included)."""
        if self.fidelity == "discrete":
            return ex.normal_3d(self.n)
        if self.kick is None or self._identity(self.kick):
            return _normal3(self.x)
        return ex.normal_3d(self._apparent_xy())

    def measure(self) -> Measurement:
        """The sensor reading of this sample: the normal plus seeded noise, renormalised."""
        v = self.normal() + self.settings[_P + "normal_noise"] * self.rng.standard_normal(3)
        return Measurement(self.t, v / np.linalg.norm(v))

    def truth(self) -> Truth:
        """Ground truth of this sample."""
        if self.fidelity == "discrete":
            psi = np.array([*ex.angles_from_normal(self.n), 0.0])
            x = ex.placed_state(self.p, self.n)
        else:
            x = self._apparent_state()
            psi = x[model.PSI].copy()
        return Truth(self.t, x, self.normal(), psi, self._voltage_at(self.t, self._stream()),
                     self.settled)

    @property
    def settled(self) -> bool:
        """At rest: no program pending or running, no kick in progress (see module doc)."""
        if self.fidelity == "discrete":
            return self.program is None and self.kick is None
        return self.program is None and self.kick is None and not np.any(self._stream() > 0.0)

    # ---------------------------------------------------------------- physics
    def advance(self) -> None:
        """Step over one sample with the held setpoint / program (watchdog applied)."""
        self._watchdog()
        t0, t1 = self.t, (self.k + 1) * self.dt
        if self.fault is None:
            if self.fidelity == "full":
                self._advance_full(t0, t1)
            else:
                self._advance_discrete(t0, t1)
        self.k += 1
        self.t = self.k * self.dt
        if self.program is not None and self.t >= self.program.t_end - EDGE_EPS_S:
            self.last_cmd_t = max(self.last_cmd_t, self.program.t_end)   # a command until its end
            self.program = None
        if self.fault is None:
            if self.fidelity == "full":
                self._settle_full()
            else:
                self._settle_discrete()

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

    def _start_kick(self, n0: np.ndarray, action: int | None, u_k: float | None) -> KickRecord:
        s = self.settings
        e_w, e_d = self.kick_rng.standard_normal(2)          # drawn for every kick
        scale = s[_P + "mismatch.width_scale"] * max(0.0, 1.0 + s[_P + "kick.scatter_rel"] * e_w)
        theta = s[_P + "mismatch.direction_deg"] + s[_P + "kick.scatter_direction_deg"] * e_d
        self.stats.kicks += 1
        return KickRecord(self.t, n0.copy(), scale * _rot2(math.radians(theta)), action, u_k)

    @staticmethod
    def _identity(kick: KickRecord) -> bool:
        return bool(np.all(kick.transform == np.eye(2)))

    # full fidelity
    def _apparent_xy(self) -> np.ndarray:
        n = ex.normal_of(self.x)
        k = self.kick
        if k is None or self._identity(k):
            return n
        return k.n0 + k.transform @ (n - k.n0)

    def _apparent_state(self) -> np.ndarray:
        if self.kick is None or self._identity(self.kick):
            return self.x.copy()
        return turn_state_to_normal(self.x, ex.normal_3d(self._apparent_xy()), self.p.d_cog)

    def _advance_full(self, t0: float, t1: float) -> None:
        segs = self._segments(t0, t1)
        pg = self.program
        if pg is not None and not pg.started and pg.t0 < t1 - EDGE_EPS_S:
            pg.started = True
            if pg.nonzero():
                if self.kick is not None:
                    self._finish_full_kick()            # commit the unfinished kick first
                self.kick = self._start_kick(ex.normal_of(self.x), pg.action, pg.u_k)
        if self.kick is None and any(np.any(u > 0.0) for _, _, u in segs):
            self.kick = self._start_kick(ex.normal_of(self.x), None, None)
        try:
            self.x = self.stepper.step(self.x, segs, self._next_edge(t1))
        except (SphereStepperError, FloatingPointError, ValueError, ArithmeticError) as exc:
            self._hold_safe(f"integrator failure at t = {t0:.6f} s: {exc}")

    def _settle_full(self) -> None:
        s = self.settings
        quiet = (self.program is None and not np.any(self._stream() > 0.0)
                 and ex.normal_rate_deg_s(self.x) < s[_P + "settle.rate_deg_s"])
        if not quiet:
            self._quiet_since = math.inf
            return
        self._quiet_since = min(self._quiet_since, self.t)
        if self.kick is not None and self.t - self._quiet_since >= s[_P + "settle.hold_s"] - 1e-12:
            self._finish_full_kick()

    def _finish_full_kick(self) -> None:
        k = self.kick
        k.dn_model = ex.normal_of(self.x) - k.n0
        if not self._identity(k):
            self.x = turn_state_to_normal(self.x, ex.normal_3d(self._apparent_xy()), self.p.d_cog)
        k.n1, k.t_settled = ex.normal_of(self.x), self.t
        self.kick, self.last_kick = None, k

    # discrete fidelity
    def _advance_discrete(self, t0: float, t1: float) -> None:
        pg = self.program
        if pg is None or pg.started or pg.t_kick >= t1 - EDGE_EPS_S:
            return
        pg.started = True
        if pg.action is None:
            return                                      # an all-zero program: no kick
        k = self._start_kick(self.n, pg.action, pg.u_k)
        k.t_start = pg.t_kick
        k.outside_table = not self.table.covers(self.n, pg.action)
        self.stats.kicks_outside_table += int(k.outside_table)
        dn = self.table.model.delta_n(self.n, pg.action, pg.u_k)
        k.dn_model = np.asarray(dn, float)
        k.n1 = self.n + (k.dn_model if self._identity(k) else k.transform @ k.dn_model)
        k.settle_s = self.table.settle_s(self.n, pg.action, pg.u_k)
        if not (np.all(np.isfinite(k.n1)) and float(k.n1 @ k.n1) < 1.0):
            self._hold_safe(f"discrete model outcome {k.n1} is not a normal (kick at t = {t0:.6f} s)")
            return
        self.kick = k

    def _settle_discrete(self) -> None:
        k = self.kick
        if k is None:
            return
        if k.settle_s <= 0.0 or self.t - k.t_start >= k.settle_s - EDGE_EPS_S:
            self.n = k.n1.copy()
            k.t_settled = self.t
            self.kick, self.last_kick = None, k
        else:
            self.n = k.n0 + _smoothstep((self.t - k.t_start) / k.settle_s) * (k.n1 - k.n0)

    def _hold_safe(self, reason: str) -> None:
        """Freeze at rest at the last finite orientation with every beam at 0 V."""
        self.fault = reason
        self.program = None
        if self.fidelity == "full":
            x = self._apparent_state() if np.all(np.isfinite(self.x)) else ex.rest(self.p).copy()
            psi = x[model.PSI] if np.all(np.isfinite(x[model.PSI])) else np.zeros(3)
            safe = ex.rest(self.p).copy()
            off = np.array([0.0, 0.0, self.p.d_cog])
            safe[model.XI] = safe[model.XI] + off - rotation_matrix(psi) @ off
            safe[model.PSI] = psi
            self.x = safe
        if self.kick is not None:
            self.kick.t_settled = None
            self.last_kick, self.kick = self.kick, None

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
