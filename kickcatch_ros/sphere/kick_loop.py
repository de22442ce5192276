"""Sample-by-sample supervision of the sphere action controller (no rclpy).

:class:`KickLoop` is what the ``sphere_controller`` node runs once per
measured mirror normal (the plant's sample rate), and what the in-process
experiments run against :class:`~kickcatch_ros.sphere.plant.SpherePlant`:

1. Each sample's normal (3,) joins a window of the last ``settle.hold_s``.
2. The sphere counts as at rest when that window is full, its least-squares
   rate of turn is below ``settle.rate_rad_s`` and no sample strays more than
   ``settle.band`` from the fitted line (sensor noise passes, the ~23 ms
   rocking of a kick does not). This is judged from the measurements only,
   so it works unchanged on the rig.
3. After a kick, the window only takes samples from ``settle.min_wait_s``
   after the program's start (the pulses and the first impact lie before).
   When the sphere rests, n1 = the window's mean is the kick's outcome: the
   controller learns from (n0, n1) and a :class:`KickReport` is emitted. A
   kick that has not come to rest after ``kick_timeout_s`` is reported as
   timed out and not learned from.
4. At rest, the controller decides on the window's mean and the reference
   at this sample's time; a kick becomes a pulse program (:class:`Program`)
   of the primitive grid (action a: v_low on beams a, a+1, the high voltage
   v_low + u_K (v_max - v_low) on the others), starting at this sample.

A measurement that is not a finite (3,) upward vector is refused with a
reason (:attr:`KickLoop.issue`), empties the window and never leads to a
kick; so does a gap of more than ``max_gap_s`` between two samples (or a
time jump), and :meth:`KickLoop.interrupt` (the node's stale watchdog). Time is the measurement stamp in integer ns, so the ROS graph and an
in-process run see the same numbers.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from kickcatch_ros.settings import ParamSpec, SettingsError, validated
from kickcatch_ros.sphere import experiments as ex
from kickcatch_ros.sphere import geometry as geo
from kickcatch_ros.sphere.action_control import Decision, SphereActionController, angle_between
from kickcatch_ros.sphere.primitives import PrimitiveGrid

_P = "sphere.loop."
LOOP_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(_P + "settle.hold_s", "float", "s, window of measurements that must be at rest "
              "(> half the ~23 ms rocking period)", 1e-3, 1.0, default=0.02),
    ParamSpec(_P + "settle.rate_rad_s", "float", "rad/s, largest fitted rate of turn at rest "
              "(5 deg/s, the plant's settle rule)", 1e-4, 10.0, default=math.radians(5.0)),
    ParamSpec(_P + "settle.band", "float", "largest deviation of a resting sample from the "
              "fitted line, normal units (5 x the plant's 1e-4 noise)", 1e-6, 0.1, default=5e-4),
    ParamSpec(_P + "settle.min_wait_s", "float", "s after a program's start before its outcome "
              "is watched (the model's kicks settle in 47-72 ms; a small kick moves slower than the "
              "band can see)", 0.0, 1.0, default=0.06),
    ParamSpec(_P + "kick_timeout_s", "float", "s, a kick not at rest by then is reported as "
              "timed out, not learned from", 0.01, 10.0, default=0.3),
    ParamSpec(_P + "max_gap_s", "float", "s of plant time between two measurements beyond which "
              "the window starts afresh (missing samples)", 1e-4, 10.0, default=0.005),
    ParamSpec(_P + "grid.v_low_v", "float", "V, low pair (Section 4.1: 35 V)", 0.0, 80.0,
              default=ex.V_LOW),
    ParamSpec(_P + "grid.v_max_v", "float", "V, high pair at u_K = 1 (Section 4.1: 80 V)", 0.0,
              80.0, default=ex.V_HIGH),
    ParamSpec(_P + "grid.width_low_s", "float", "s, low pair pulse width", 0.0, 0.05,
              default=2e-3),
    ParamSpec(_P + "grid.width_high_s", "float", "s, high pair pulse width", 0.0, 0.05,
              default=2e-3),
    ParamSpec(_P + "grid.delay_s", "float", "s, high pair's rising edge after the low pair's",
              -0.05, 0.05, default=0.0),
)


@dataclass(frozen=True)
class LoopSettings:
    """Validated :data:`LOOP_SPECS` (names without the prefix), SI units."""

    hold_s: float
    rate_rad_s: float
    band: float
    min_wait_s: float
    kick_timeout_s: float
    max_gap_s: float
    grid: PrimitiveGrid

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any] | None = None) -> LoopSettings:
        v = validated({k: x for k, x in (flat or {}).items() if k.startswith(_P)}, LOOP_SPECS)
        g = {k[len(_P) + 5:]: x for k, x in v.items() if k.startswith(_P + "grid.")}
        if g["v_max_v"] <= g["v_low_v"]:
            raise SettingsError(f"parameter '{_P}grid.v_max_v' must exceed grid.v_low_v")
        grid = PrimitiveGrid(v_low=g["v_low_v"], v_max=g["v_max_v"], width_low=g["width_low_s"],
                             width_high=g["width_high_s"], delay=g["delay_s"])
        return cls(v[_P + "settle.hold_s"], v[_P + "settle.rate_rad_s"], v[_P + "settle.band"],
                   v[_P + "settle.min_wait_s"], v[_P + "kick_timeout_s"], v[_P + "max_gap_s"],
                   grid)


# --- reference -----------------------------------------------------------------------------------

#: Smallest z of a unit reference normal (tilted less than 89.9999 deg from the plant's z).
MIN_REFERENCE_Z = 1e-6


class Reference:
    """Reference mirror normal: constant, or piecewise linear in (x, y) over time.

    ``times`` (k,) s after ``start_s`` (plant time), strictly increasing;
    ``normals`` (k, 3) upward unit vectors (renormalised). Before the first
    and after the last point the end values hold.
    """

    def __init__(self, normals: Any, times: Sequence[float] | None = None, start_s: float = 0.0):
        n = np.asarray(normals, dtype=float)
        n = n.reshape(1, -1) if n.ndim == 1 else n
        if n.ndim != 2 or n.shape[1] != 3 or len(n) == 0:
            raise ValueError(f"reference normals must have shape (k, 3), got {np.shape(normals)}")
        t = np.zeros(1) if times is None or len(times) == 0 else np.asarray(times, dtype=float)
        if len(t) != len(n):
            raise ValueError(f"reference has {len(t)} times for {len(n)} normals")
        if not (np.all(np.isfinite(n)) and np.all(np.isfinite(t)) and math.isfinite(start_s)):
            raise ValueError("reference times and normals must be finite")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("reference times must increase strictly")
        with np.errstate(over="ignore"):
            norm = np.linalg.norm(n, axis=1, keepdims=True)
        if not np.all(np.isfinite(norm) & (norm > 0.0)):
            raise ValueError("reference normals must have a finite, non-zero length")
        unit = n / norm
        # upwards after renormalisation: (x, y, 5e-324) passes z > 0 but is horizontal
        if np.any(unit[:, 2] < MIN_REFERENCE_Z):
            raise ValueError(f"reference normals must point upwards (z >= {MIN_REFERENCE_Z:g} "
                             "as unit vectors)")
        self.normals = unit
        self.times, self.start_s = t, float(start_s)

    @classmethod
    def eq64(cls, a_max: float = 0.44, f1: float = 0.02, duration_s: float = 50.0,
             rate_hz: float = 20.0, start_s: float = 0.0) -> Reference:
        """Eq. (64): (x, y) = A_max cos(2 pi f1 t) [cos, sin](2 pi f1 t), sampled at rate_hz."""
        t = np.arange(0.0, duration_s + 0.5 / rate_hz, 1.0 / rate_hz)
        c = a_max * np.cos(2 * np.pi * f1 * t)
        xy = np.stack([c * np.cos(2 * np.pi * f1 * t), c * np.sin(2 * np.pi * f1 * t)], axis=1)
        return cls(np.column_stack([xy, np.sqrt(1.0 - np.sum(xy**2, axis=1))]), t, start_s)

    def at(self, t_s: float) -> np.ndarray:
        """Unit reference normal (3,) at plant time t_s."""
        tau = t_s - self.start_s
        if len(self.times) == 1:
            return self.normals[0].copy()
        xy = [np.interp(tau, self.times, self.normals[:, i]) for i in (0, 1)]
        return geo.normal_3d(xy)


# --- programs and reports --------------------------------------------------------------------------

@dataclass(frozen=True)
class Program:
    """A beam pulse program (msg PulseProgram): per beam (4,) V, s, s; starts at start_ns."""

    start_ns: int
    amplitude: tuple[float, ...]
    delay: tuple[float, ...]
    width: tuple[float, ...]


def primitive_program(grid: PrimitiveGrid, action: int, u_k: float, start_ns: int) -> Program:
    """The primitive of ``action`` with intensity u_K in [0, 1] as a program from start_ns."""
    if action not in range(4) or not 0.0 <= u_k <= 1.0:
        raise ValueError(f"no primitive for action {action}, u_K {u_k}")
    kick = ex.Kick(grid.v_low, ex.u_k_to_voltage(u_k, grid.v_low, grid.v_max), grid.width_low,
                   grid.width_high, grid.delay, 0.0, 0, action)
    p = kick.pulses()
    return Program(int(start_ns), tuple(p.amplitude), tuple(p.start), tuple(p.width))


@dataclass
class KickReport:
    """One kick from decision to rest. Times s (plant), normals (2,), angles rad."""

    index: int
    t_decision: float
    t_settled: float
    decision: Decision
    n0: np.ndarray
    n1: np.ndarray
    learned: dict
    timed_out: bool = False

    @property
    def psi_achieved(self) -> float:
        """Rotation (rad) of the kick, as the learner measures it (eqs. 61-63)."""
        return angle_between(geo.normal_3d(self.n0), geo.normal_3d(self.n1))

    @property
    def phi_after(self) -> float:
        """Error angle Phi (rad) from the rest after the kick to the decision's reference."""
        return angle_between(geo.normal_3d(self.n1), self.decision.ref)


@dataclass
class StepOutput:
    program: Program | None = None
    report: KickReport | None = None
    decision: Decision | None = None       # a new decision this sample (kick or rest)


@dataclass
class _Pending:
    decision: Decision
    n0: np.ndarray
    t0_ns: int


# --- the loop ------------------------------------------------------------------------------------

class KickLoop:
    """Settle detection, decisions and learning around a :class:`SphereActionController`."""

    def __init__(self, controller: SphereActionController, settings: LoopSettings | None = None,
                 reference: Reference | None = None):
        self.ctrl = controller
        self.s = settings or LoopSettings.from_flat()
        self.reference = reference or Reference([0.0, 0.0, 1.0])
        self.window: deque[tuple[int, np.ndarray]] = deque()
        self.pending: _Pending | None = None
        self.kicks = 0
        self.issue: str | None = None          # why the last sample was refused
        self.resting: Decision | None = None   # the last rest decision while at rest
        self.rate_rad_s = math.nan             # fitted rate of the window (diagnostics)

    def step(self, t_ns: int, normal: Any) -> StepOutput:
        """One measured normal (3,) at plant time t_ns (int ns) -> program / report / decision."""
        out = StepOutput()
        n = self._check(normal)
        if n is None:
            self.window.clear()
            return out
        self.issue = None
        if self.window and not 0 < t_ns - self.window[-1][0] <= self.s.max_gap_s * 1e9:
            self.interrupt(f"measurement gap or time jump: {(t_ns - self.window[-1][0]) * 1e-9:.4f} s")
        p = self.pending
        if p is not None and t_ns < p.t0_ns:
            self.pending = p = None
            self.interrupt("time went back before the running kick; its outcome is dropped")
        if p is not None and t_ns - p.t0_ns < self.s.min_wait_s * 1e9:
            return out
        self._push(t_ns, n)
        quiet = self._quiet()
        if p is not None:
            timed_out = t_ns - p.t0_ns > self.s.kick_timeout_s * 1e9
            if not (quiet or timed_out):
                return out
            out.report = self._finish(t_ns, quiet)
            if not quiet:
                return out
        if quiet:
            self._decide(t_ns, out)
        return out

    def interrupt(self, reason: str) -> None:
        """Missing or stale data: forget the rest window (a decision needs a fresh one)."""
        self.window.clear()
        self.issue = reason

    def _check(self, normal: Any) -> np.ndarray | None:
        v = np.asarray(normal, dtype=float).ravel() if np.size(normal) else np.zeros(0)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            self.issue = f"measurement refused: need a finite (3,) normal, got {np.asarray(normal).tolist()}"
        elif not 0.5 < np.linalg.norm(v) < 1.5 or v[2] <= 0.0:
            self.issue = f"measurement refused: {v.tolist()} is not an upward unit normal"
        else:
            return v / np.linalg.norm(v)
        return None

    def _push(self, t_ns: int, n: np.ndarray) -> None:
        self.window.append((t_ns, n[:2]))
        while self.window and t_ns - self.window[0][0] > self.s.hold_s * 1e9:
            self.window.popleft()

    def _quiet(self) -> bool:
        """Window full, fitted rate below the limit, every sample within the band of the fit."""
        if len(self.window) < 3 or self.window[-1][0] - self.window[0][0] < 0.9 * self.s.hold_s * 1e9:
            return False
        t = np.array([w[0] for w in self.window], float) * 1e-9
        xy = np.array([w[1] for w in self.window])
        t -= t.mean()
        slope = (t @ (xy - xy.mean(axis=0))) / (t @ t)                  # (2,) per s
        resid = xy - xy.mean(axis=0) - np.outer(t, slope)
        self.rate_rad_s = float(np.linalg.norm(slope))                  # ~rad/s for small tilts
        return self.rate_rad_s < self.s.rate_rad_s and float(np.abs(resid).max()) < self.s.band

    def mean_normal(self) -> np.ndarray:
        """(2,) mean of the window."""
        return np.mean([w[1] for w in self.window], axis=0)

    def _finish(self, t_ns: int, quiet: bool) -> KickReport:
        p, n1 = self.pending, self.mean_normal()
        learned = (self.ctrl.learn(p.decision, p.n0, n1) if quiet
                   else {"learned": False, "reason": "kick did not come to rest in time"})
        self.pending = None
        return KickReport(self.kicks, p.t0_ns * 1e-9, t_ns * 1e-9, p.decision, p.n0, n1, learned,
                          timed_out=not quiet)

    def _decide(self, t_ns: int, out: StepOutput) -> None:
        n0 = self.mean_normal()
        d = self.ctrl.decide(n0, self.reference.at(t_ns * 1e-9))
        if not d.kick:
            if self.resting is None or self.resting.action != d.action:
                out.decision = d
            self.resting = d
            return
        self.resting = None
        self.kicks += 1
        out.decision = d
        out.program = primitive_program(self.s.grid, d.action, d.u_k, t_ns)
        self.pending = _Pending(d, n0, t_ns)
        self.window.clear()


def run_in_process(plant, loop: KickLoop, *, n_kicks: int | None = None,
                   duration_s: float | None = None, max_samples: int = 10_000_000,
                   on_report=None, on_sample=None) -> dict:
    """Drive ``loop`` against an in-process SpherePlant sample by sample, as the graph does.

    Per sample: measure -> loop.step -> the program (starting at this sample)
    -> a 0 V beam answer -> advance; the node does the same over topics in
    lock-step. Stops after ``n_kicks`` reports or ``duration_s`` of plant
    time. ``on_sample(t_ns, normal)`` sees every measurement the loop got.
    Returns reports (list of KickReport), samples, rejected (plant's reasons
    for refused programs).
    """
    reports, rejected, k = [], [], 0
    while k < max_samples:
        m = plant.measure()
        t_ns = int(round(m.t * 1e9))
        if duration_s is not None and t_ns * 1e-9 >= duration_s:
            break
        out = loop.step(t_ns, m.normal)
        if on_sample is not None:
            on_sample(t_ns, m.normal)
        if out.program is not None:
            pr = out.program
            why = plant.command_pulses(pr.amplitude, pr.delay, pr.width, pr.start_ns * 1e-9)
            if why is not None:
                rejected.append(why)
        plant.command_voltages(np.zeros(4))
        plant.advance()
        k += 1
        if out.report is not None:
            reports.append(out.report)
            if on_report is not None:
                on_report(out.report)
            if n_kicks is not None and len(reports) >= n_kicks:
                break
    return {"reports": reports, "samples": k, "rejected": rejected}


__all__ = ["KickLoop", "KickReport", "LOOP_SPECS", "LoopSettings", "Program", "Reference",
           "StepOutput", "primitive_program", "run_in_process"]
