"""The physics of the sphere plant, one stepper per fidelity (no rclpy).

:class:`~kickcatch_ros.sphere.plant.SpherePlant` keeps what every fidelity
shares (sampling, commands, watchdog, sensor, safety, diagnostics) and hands
the physics to one :class:`Stepper`, chosen once from :data:`STEPPERS` by the
parameter ``sphere.fidelity``:

* ``full``: :class:`FullStepper`, the 28-state model of
  :mod:`kickcatch_ros.sphere.model`, integrated exactly between voltage edges;
* ``discrete``: :class:`DiscreteStepper`, eq. (52) from a primitive table
  (:class:`~kickcatch_ros.sphere.primitives.PrimitiveTable`).

What each fidelity does (mismatch, settling, which commands it accepts) is
described in the plant's module doc.

The stepper interface, per sample k over [t0, t1) (plant s):

* :meth:`Stepper.advance` ``(t0, t1, program, segments, t_edge)``: step the
  state over the sample; ``program`` the :class:`Program` owning the beams (or
  None), ``segments`` the piecewise-constant voltages [(start, end, u (4,) V),
  ...] of the sample, ``t_edge`` the next program edge (s, inf if none).
  Starts kicks in the shared :class:`KickLog`; raises
  :class:`SphereStepperError` when it cannot produce a valid state.
* :meth:`Stepper.settle` ``(t1, idle)``: after the clock moved on, end the
  running kick if it has settled (``idle``: no program and 0 V streamed).
* :meth:`Stepper.normal` (3,), :meth:`Stepper.truth_state` (x (28,), angles
  (3,)), :meth:`Stepper.is_finite`: what the sensor and the ground truth read.
* :meth:`Stepper.reset` ``(n (2,))``: rest at normal n; :meth:`Stepper.hold_safe`:
  freeze at rest after a fault.
* Command checks, each None to accept or the reason to reject:
  :meth:`Stepper.setpoint_reason`, :meth:`Stepper.busy_reason`,
  :meth:`Stepper.primitive_reason`.
* ``grid`` (:class:`~kickcatch_ros.sphere.primitives.PrimitiveGrid`) that
  programs are mapped to actions with; ``table`` (the discrete fidelity's
  primitive table, else None).

The records both sides write, :class:`Program`, :class:`KickRecord` and
:class:`KickLog`, live here too, so that this module needs nothing of the plant.
"""
from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from kickcatch_ros.sphere import experiments as ex
from kickcatch_ros.sphere import geometry as geo
from kickcatch_ros.sphere import model
from kickcatch_ros.sphere import primitives as pr
from kickcatch_ros.sphere.kinematics import cardan_from_matrix, rotation_matrix
from kickcatch_ros.sphere.params import SphereActuator
from kickcatch_ros.sphere.simulate import RectPulses, simulate

EDGE_EPS_S = 1e-12          # s: edges this close to a sample boundary fall on it

_P = "sphere."              # prefix of the plant's parameters (SPHERE_PLANT_SPECS)


class SphereStepperError(RuntimeError):
    """A stepper could not produce a valid state (the plant then holds a safe state).

    Full: the integration failed or gave a non-finite state; discrete: a
    table outcome that is not a normal. The message is the plant's fault text.
    """


# --- records shared with the plant ------------------------------------------------------------

@dataclass
class Program:
    """A pulse program the plant accepted. Times in plant s, amplitudes in V."""

    t0: float                           # s, plant time of the program origin
    t_end: float                        # s, last falling edge
    pulses: RectPulses                  # absolute start times
    action: int | None = None           # primitive action (None: not a primitive)
    u_k: float | None = None            # primitive intensity
    t_kick: float = 0.0                 # s, first edge
    started: bool = False               # a stepper has acted on it

    def nonzero(self) -> bool:
        return any(a > 0.0 and w > 0.0 for a, w in zip(self.pulses.amplitude, self.pulses.width))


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

    @property
    def identity(self) -> bool:
        """True if M is the identity (no mismatch, no scatter): the model's own motion."""
        return bool(np.all(self.transform == np.eye(2)))


class KickLog:
    """The running kick (``current``), the last finished one (``last``) and how a kick starts.

    :meth:`start` draws the kick's map M = s R(theta) (plant module doc:
    mismatch and kick scatter) from ``rng``, two standard normals for every
    kick, and counts it in ``stats`` (the plant's SphereCommandStats: kicks,
    kicks_outside_table). ``settings``: the plant's validated parameters.
    """

    def __init__(self, settings: Mapping[str, Any], rng: np.random.Generator, stats: Any):
        self.settings, self.rng, self.stats = settings, rng, stats
        self.current: KickRecord | None = None
        self.last: KickRecord | None = None

    def start(self, t_start: float, n0: np.ndarray, action: int | None, u_k: float | None,
              outside_table: bool = False) -> KickRecord:
        """A new kick from normal n0 (2,) at ``t_start`` (s); the caller makes it ``current``."""
        s = self.settings
        e_w, e_d = self.rng.standard_normal(2)          # drawn for every kick
        scale = s[_P + "mismatch.width_scale"] * max(0.0, 1.0 + s[_P + "kick.scatter_rel"] * e_w)
        theta = s[_P + "mismatch.direction_deg"] + s[_P + "kick.scatter_direction_deg"] * e_d
        self.stats.kicks += 1
        self.stats.kicks_outside_table += int(outside_table)
        return KickRecord(t_start, n0.copy(), scale * geo.planar_rotation(math.radians(theta)),
                          action, u_k, outside_table=outside_table)

    def finish(self) -> None:
        """The running kick has settled: it becomes ``last``."""
        self.current, self.last = None, self.current

    def abort(self) -> None:
        """A fault ends the running kick unsettled (t_settled None); it becomes ``last``."""
        if self.current is not None:
            self.current.t_settled = None
            self.last, self.current = self.current, None

    def clear(self) -> None:
        """Forget both kicks (a reset)."""
        self.current = self.last = None


# --- the interface ----------------------------------------------------------------------------

class Stepper(abc.ABC):
    """The physics of one fidelity between samples (module doc: the interface).

    ``p``: the actuator parameters; ``settings``: the plant's validated
    parameters (keys ``sphere.*``); ``kicks``: the plant's :class:`KickLog`.
    """

    grid: pr.PrimitiveGrid
    table: pr.PrimitiveTable | None = None

    def __init__(self, p: SphereActuator, settings: Mapping[str, Any], kicks: KickLog):
        self.p, self.kicks = p, kicks

    @abc.abstractmethod
    def reset(self, n: tuple[float, float]) -> None:
        """Rest at normal n (2,), no kick running."""

    @abc.abstractmethod
    def normal(self) -> np.ndarray:
        """True mirror normal (3,), unit vector (mismatch included)."""

    @abc.abstractmethod
    def truth_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(x (28,), Cardan angles (3,) rad) of the ground truth, mismatch included."""

    @abc.abstractmethod
    def is_finite(self) -> bool:
        """True while the state is finite."""

    @abc.abstractmethod
    def advance(self, t0: float, t1: float, program: Program | None,
                segments: Sequence[tuple[float, float, np.ndarray]], t_edge: float) -> None:
        """Step over [t0, t1) (module doc); SphereStepperError if no valid state results."""

    @abc.abstractmethod
    def settle(self, t: float, idle: bool) -> None:
        """At sample time t (s): end the running kick if it has settled."""

    def hold_safe(self) -> None:
        """Freeze at rest at the last finite orientation (the plant drops kick and program)."""

    def setpoint_reason(self, u: np.ndarray) -> str | None:
        """None if this fidelity can hold the saturated setpoint u (4,) V, else why not."""
        return None

    def busy_reason(self, program: Program | None) -> str | None:
        """None if a new program may replace ``program`` (the current one) now, else why not."""
        return None

    def primitive_reason(self, action: int | None, u_k: float | None, why: str | None
                         ) -> tuple[float | None, str | None]:
        """(u_K to record, None) to accept a program that program_to_action mapped to
        (action, u_k, why), or (u_k, reason) to reject it."""
        return u_k, None


# --- full fidelity ----------------------------------------------------------------------------

class FullStepper(Stepper):
    """The 28-state model: state ``x`` (28,), kick episodes mapped by M, exact voltage edges.

    A kick episode starts with a program that has a non-zero pulse (an
    unfinished one is committed first) or with the first non-zero voltage,
    and ends when the sphere has been quiet (idle, normal rate below
    ``sphere.settle.rate_deg_s``) for ``sphere.settle.hold_s``; then the state
    is re-based to the mapped normal (:func:`turn_state_to_normal`).

    Integration (:meth:`step`), ``sphere.integrator.keep_solver`` (default):
    one LSODA solver (rtol 1e-6, the compiled rhs and Jacobian of
    :mod:`simulate`) runs on while the voltages stay the same; a sample's end
    state is its dense output, so the solver's own step sizes carry over (at
    rest it takes steps of many samples). It restarts at every voltage change,
    at a program edge (its t_bound, so an edge is hit exactly, as simulate()
    does), and whenever the state handed in is not the one it returned (a
    reset, a mismatch re-base). Otherwise :func:`simulate` per sample: the
    solver restarts at every sample boundary. ``restarts`` counts the solver
    starts.
    """

    def __init__(self, p: SphereActuator, settings: Mapping[str, Any], kicks: KickLog,
                 rtol: float = 1e-6):
        from kickcatch_ros.sphere.compiled import pack
        from kickcatch_ros.sphere.simulate import default_atol

        super().__init__(p, settings, kicks)
        self.keep_solver, self.rtol = settings[_P + "integrator.keep_solver"], rtol
        self.settle_rate_deg_s = settings[_P + "settle.rate_deg_s"]
        self.settle_hold_s = settings[_P + "settle.hold_s"]
        self.grid = pr.PrimitiveGrid()
        self._c, self._w = pack(p)
        self._atol = default_atol()
        self._solver = None
        self._u = self._out = None
        self._t_out = math.nan
        self.restarts = 0
        ex.warm(p)              # load the compiled model before the first sample
        self.x = np.array(ex.rest(p), float)
        self._quiet_since = -math.inf                # s, since when the sphere is quiet

    # ------------------------------------------------------------ interface
    def reset(self, n: tuple[float, float]) -> None:
        """Placed at n (2,) and left 60 ms without voltage, as experiments.initial_state."""
        self.x = np.array(ex.initial_state(self.p, n), float)
        self._quiet_since = -math.inf

    def normal(self) -> np.ndarray:
        k = self.kicks.current
        if k is None or k.identity:
            return _normal3(self.x)
        return geo.normal_3d(self._apparent_xy())

    def truth_state(self) -> tuple[np.ndarray, np.ndarray]:
        x = self._apparent_state()
        return x, x[model.PSI].copy()

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.x)))

    def advance(self, t0: float, t1: float, program: Program | None,
                segments: Sequence[tuple[float, float, np.ndarray]], t_edge: float) -> None:
        kicks, pg = self.kicks, program
        if pg is not None and not pg.started and pg.t0 < t1 - EDGE_EPS_S:
            pg.started = True
            if pg.nonzero():
                if kicks.current is not None:
                    self._finish_kick(t0)               # commit the unfinished kick first
                kicks.current = kicks.start(t0, ex.normal_of(self.x), pg.action, pg.u_k)
        if kicks.current is None and any(np.any(u > 0.0) for _, _, u in segments):
            kicks.current = kicks.start(t0, ex.normal_of(self.x), None, None)
        try:
            self.x = self.step(self.x, segments, t_edge)
        except (SphereStepperError, FloatingPointError, ValueError, ArithmeticError) as exc:
            raise SphereStepperError(f"integrator failure at t = {t0:.6f} s: {exc}") from exc

    def settle(self, t: float, idle: bool) -> None:
        quiet = idle and ex.normal_rate_deg_s(self.x) < self.settle_rate_deg_s
        if not quiet:
            self._quiet_since = math.inf
            return
        self._quiet_since = min(self._quiet_since, t)
        if self.kicks.current is not None and t - self._quiet_since >= self.settle_hold_s - 1e-12:
            self._finish_kick(t)

    def hold_safe(self) -> None:
        x = self._apparent_state() if np.all(np.isfinite(self.x)) else ex.rest(self.p).copy()
        psi = x[model.PSI] if np.all(np.isfinite(x[model.PSI])) else np.zeros(3)
        safe = ex.rest(self.p).copy()
        off = np.array([0.0, 0.0, self.p.d_cog])
        safe[model.XI] = safe[model.XI] + off - rotation_matrix(psi) @ off
        safe[model.PSI] = psi
        self.x = safe

    # -------------------------------------------------------------- kicks
    def _apparent_xy(self) -> np.ndarray:
        """The reported normal (2,): n0 + M (n_model - n0) during a mapped kick, else the model's."""
        n = ex.normal_of(self.x)
        k = self.kicks.current
        if k is None or k.identity:
            return n
        return k.n0 + k.transform @ (n - k.n0)

    def _apparent_state(self) -> np.ndarray:
        """x (28,) turned to the reported normal (a copy)."""
        k = self.kicks.current
        if k is None or k.identity:
            return self.x.copy()
        return turn_state_to_normal(self.x, geo.normal_3d(self._apparent_xy()), self.p.d_cog)

    def _finish_kick(self, t: float) -> None:
        """End the running kick at t (s): record it and re-base x to the reported normal."""
        k = self.kicks.current
        k.dn_model = ex.normal_of(self.x) - k.n0
        if not k.identity:
            self.x = turn_state_to_normal(self.x, geo.normal_3d(self._apparent_xy()), self.p.d_cog)
        k.n1, k.t_settled = ex.normal_of(self.x), t
        self.kicks.finish()

    # ---------------------------------------------------------- integration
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


# --- discrete fidelity ------------------------------------------------------------------------

class DiscreteStepper(Stepper):
    """Eq. (52) from a primitive table: state ``n`` (2,), the normal (mismatch included).

    The table is ``sphere.primitives_file`` or, if that is empty, the default
    grid's table in ``sphere.primitives_cache_dir`` (built on first use). A
    kick starts at its program's first edge, moves n from n0 to n0 + M dn
    along a smoothstep over the table's settle time and ends there exactly.
    Only primitives of the table's grid, within its intensities, from a
    resting sphere; no non-zero streamed setpoints.
    """

    def __init__(self, p: SphereActuator, settings: Mapping[str, Any], kicks: KickLog):
        super().__init__(p, settings, kicks)
        f = settings[_P + "primitives_file"]
        if f:
            if not Path(f).exists():
                raise FileNotFoundError(f"sphere.primitives_file {f} does not exist (build one "
                                        "with `kickcatch sphere primitives`)")
            self.table = pr.load_table(f)
        else:
            self.table = pr.default_table(p, settings[_P + "primitives_cache_dir"])
        self.grid = self.table.grid
        self.voltage_tol_v = settings[_P + "discrete.voltage_tol_v"]
        ex.rest(p)              # truth() places the rest state at the normal
        self.n = np.zeros(2)

    # ------------------------------------------------------------ interface
    def reset(self, n: tuple[float, float]) -> None:
        """Exactly at n (2,)."""
        self.n = np.array(n)

    def normal(self) -> np.ndarray:
        return geo.normal_3d(self.n)

    def truth_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The rest state turned to the normal (experiments.placed_state), gamma = 0."""
        return ex.placed_state(self.p, self.n), np.array([*geo.angles_from_normal(self.n), 0.0])

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.n)))

    def advance(self, t0: float, t1: float, program: Program | None,
                segments: Sequence[tuple[float, float, np.ndarray]], t_edge: float) -> None:
        pg = program
        if pg is None or pg.started or pg.t_kick >= t1 - EDGE_EPS_S:
            return
        pg.started = True
        if pg.action is None:
            return                                      # an all-zero program: no kick
        k = self.kicks.start(pg.t_kick, self.n, pg.action, pg.u_k,
                             outside_table=not self.table.covers(self.n, pg.action))
        dn = self.table.model.delta_n(self.n, pg.action, pg.u_k)
        k.dn_model = np.asarray(dn, float)
        k.n1 = self.n + (k.dn_model if k.identity else k.transform @ k.dn_model)
        k.settle_s = self.table.settle_s(self.n, pg.action, pg.u_k)
        if not (np.all(np.isfinite(k.n1)) and float(k.n1 @ k.n1) < 1.0):
            raise SphereStepperError(f"discrete model outcome {k.n1} is not a normal "
                                     f"(kick at t = {t0:.6f} s)")
        self.kicks.current = k

    def settle(self, t: float, idle: bool) -> None:
        k = self.kicks.current
        if k is None:
            return
        if k.settle_s <= 0.0 or t - k.t_start >= k.settle_s - EDGE_EPS_S:
            self.n = k.n1.copy()
            k.t_settled = t
            self.kicks.finish()
        else:
            self.n = k.n0 + _smoothstep((t - k.t_start) / k.settle_s) * (k.n1 - k.n0)

    # ------------------------------------------------------------ commands
    def setpoint_reason(self, u: np.ndarray) -> str | None:
        if np.any(u > 0.0):
            return ("discrete fidelity: non-zero streamed voltages are not a primitive; "
                    "send a pulse program")
        return None

    def busy_reason(self, program: Program | None) -> str | None:
        k = self.kicks.current
        if program is None and k is None:
            return None
        end = (k.t_start + k.settle_s) if k else program.t_end
        return (f"discrete fidelity: kick in progress until t = {end:.4f} s; the discrete "
                "model kicks a resting sphere only")

    def primitive_reason(self, action: int | None, u_k: float | None, why: str | None
                         ) -> tuple[float | None, str | None]:
        """Also rejects u_K outside the table's intensities (no extrapolation); u_K clipped."""
        if why is None and action is not None:
            u_lo, u_hi = float(self.table.model.u_k[0]), float(self.table.model.u_k[-1])
            tol_u = self.voltage_tol_v / (self.grid.v_max - self.grid.v_low)
            if not u_lo - tol_u <= u_k <= u_hi + tol_u:
                why = (f"u_K = {u_k:.4f} outside the table's intensities [{u_lo:g}, {u_hi:g}] "
                       "(no extrapolation)")
            u_k = float(np.clip(u_k, u_lo, u_hi))
        return u_k, None if why is None else f"discrete fidelity: {why}"


def _smoothstep(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


STEPPERS: dict[str, type[Stepper]] = {"full": FullStepper, "discrete": DiscreteStepper}
"""The stepper class of each value of ``sphere.fidelity``."""
