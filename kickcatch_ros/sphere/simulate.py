"""Integration of the sphere model with scipy's stiff solvers.

The contacts are very stiff (k_c = 5e6 N/m on a 0.1 mg beam: modes near
1e6 rad/s, lightly damped), so the solver must be implicit. All methods get
the compiled rhs and its difference Jacobian. Voltage edges are integration
boundaries: the solver restarts there instead of stepping over a jump.

Measured on this 2-core machine (shared, CPU seconds), the Fig. 5 kick
(35/35/80/80 V, 2 ms) over 60 ms at rtol 1e-6, against Radau at rtol 1e-8:

    LSODA  0.4 s   (default: its BDF/Adams core is Fortran, little Python per step)
    BDF    2.6 s
    Radau  3.0 s   (Python Newton loop per step)

with sphere position errors of 0.1-1.3 nm and angle errors near 1e-5 deg for
all three; the reference run takes about 10 s of CPU.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp

from kickcatch_ros.sphere.compiled import jac_kernel, pack, rhs_kernel
from kickcatch_ros.sphere.model import N_BEAMS, N_STATE
from kickcatch_ros.sphere.params import SphereActuator

VoltageFn = Callable[[float], np.ndarray]


@dataclass(frozen=True)
class RectPulses:
    """Rectangular voltage pulses, one per beam (Section 4.1, Figs. 4-5).

    ``amplitude`` (V), ``start`` and ``width`` (s), each shape (4,): beam k is
    at amplitude[k] for start[k] <= t < start[k] + width[k], else 0 V.
    """

    amplitude: tuple[float, ...]
    start: tuple[float, ...]
    width: tuple[float, ...]
    piecewise_constant: bool = field(default=True, init=False)

    def __call__(self, t: float) -> np.ndarray:
        a, s, w = (np.asarray(v, float) for v in (self.amplitude, self.start, self.width))
        return np.where((t >= s) & (t < s + w), a, 0.0)

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return tuple(sorted(set(self.start) | {s + w for s, w in zip(self.start, self.width)}))

    @classmethod
    def same(cls, amplitude: float, width: float, start: float = 0.0) -> "RectPulses":
        """The same pulse on all four beams."""
        return cls((amplitude,) * N_BEAMS, (start,) * N_BEAMS, (width,) * N_BEAMS)


@dataclass
class SimResult:
    """t (n,) s, x (n, 28) states; solver statistics and wall time (s)."""

    t: np.ndarray
    x: np.ndarray
    nfev: int
    njev: int
    nlu: int
    wall_s: float


def default_atol(position_m: float = 1e-11, rate_per_s: float = 1e4) -> np.ndarray:
    """Absolute tolerances (28,): positions to ``position_m``, angles to that at 1 mm, rates x ``rate_per_s``.

    1e-11 m is 0.4 % of the 2.6 nm resting penetration of a beam tip.
    """
    ang = position_m / 1e-3
    pos = np.array([position_m] * 4 + [ang] * 4 + [position_m] * 3 + [ang] * 3)
    return np.concatenate([pos, pos * rate_per_s])


def simulate(p: SphereActuator, x0: np.ndarray, t_end: float, voltage_fn: VoltageFn | None = None, *,
             breakpoints: Sequence[float] | None = None, t_eval: np.ndarray | None = None,
             rtol: float = 1e-6, atol: np.ndarray | float | None = None, method: str = "LSODA",
             max_step: float = np.inf) -> SimResult:
    """Integrate from x0 (28,) at t = 0 to t_end (s) under voltages ``voltage_fn(t)`` (4,) V.

    ``breakpoints`` (s) default to ``voltage_fn.breakpoints`` if it has them;
    a ``voltage_fn`` with ``piecewise_constant`` is evaluated once per segment.
    Returns the states at ``t_eval`` (default: every solver step).
    """
    c, w = pack(p)
    voltage_fn = voltage_fn or (lambda t: np.zeros(N_BEAMS))
    if breakpoints is None:
        breakpoints = getattr(voltage_fn, "breakpoints", ())
    edges = [0.0] + sorted(b for b in set(breakpoints) if 0.0 < b < t_end) + [t_end]
    constant = getattr(voltage_fn, "piecewise_constant", False)
    atol = default_atol() if atol is None else atol
    x = np.asarray(x0, float).copy()
    keep0 = t_eval is None or np.any(np.asarray(t_eval) == 0.0)
    ts, xs = ([np.array([0.0])], [x[None, :]]) if keep0 else ([], [])
    stats = np.zeros(3, int)
    wall = time.perf_counter()
    for t0, t1 in zip(edges[:-1], edges[1:]):
        u_seg = np.asarray(voltage_fn(0.5 * (t0 + t1)), float)
        u_of = (lambda t: u_seg) if constant else (lambda t: np.asarray(voltage_fn(t), float))
        fun, jac = _callbacks(u_of, c, w)
        te = None
        if t_eval is not None:
            wanted = np.asarray(t_eval)[(np.asarray(t_eval) > t0) & (np.asarray(t_eval) <= t1)]
            te = np.unique(np.append(wanted, t1))       # always reach t1 for the next segment
        sol = solve_ivp(fun, (t0, t1), x, method=method, jac=jac, rtol=rtol, atol=atol,
                        t_eval=te, max_step=max_step)
        if sol.status != 0:
            raise RuntimeError(f"integration failed at t = {sol.t[-1]:.6g} s: {sol.message}")
        keep = (np.isin(sol.t, wanted) if t_eval is not None else slice(1, None))
        ts.append(sol.t[keep])
        xs.append(sol.y.T[keep])
        stats += (sol.nfev, sol.njev, sol.nlu)
        x = sol.y[:, -1].copy()
    return SimResult(np.concatenate(ts), np.concatenate(xs), int(stats[0]), int(stats[1]),
                     int(stats[2]), time.perf_counter() - wall)


def _callbacks(u_of: Callable[[float], np.ndarray], c: np.ndarray, w: np.ndarray):
    def fun(t, y):
        out = np.empty(N_STATE)
        rhs_kernel(y, u_of(t), c, w, out)
        return out

    def jac(t, y):
        u = u_of(t)
        f0 = np.empty(N_STATE)
        rhs_kernel(y, u, c, w, f0)
        out = np.empty((N_STATE, N_STATE))
        jac_kernel(y, u, c, w, f0, out)
        return out

    return fun, jac
