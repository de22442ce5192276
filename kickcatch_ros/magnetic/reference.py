"""Reference solution of the actuator model: scipy's Radau at tight tolerances.

:func:`simulate_reference` integrates :func:`kickcatch_ros.magnetic.model.rhs`
with ``solve_ivp(method="Radau")`` and the analytic Jacobian, restarting at
every input discontinuity (coil-voltage hold edges, kick onset and end,
sampled-waveform edges). :func:`simulate_stepper` runs the real-time
:class:`~kickcatch_ros.magnetic.stepper.MagneticStepper` over the same
horizon with the same inputs, so the two can be compared sample by sample.

Both return ``(t, X)``: times (N,) in s and states (N, n + 4), rows in the
order of eq. (13).
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np
from scipy.integrate import solve_ivp

from kickcatch_ros.magnetic.model import ModelParams, jacobian, rhs

CoilFn = Callable[[float], np.ndarray]


def default_atol(params: ModelParams) -> np.ndarray:
    """Absolute tolerances per state: 1e-14 m, 1e-10 m/s, 1e-12 A.

    1e-14 m is far below the smallest contact penetration of interest
    (2.5e-11 m resting, ~1e-7 m during a kick).
    """
    atol = np.full(params.nx, 1e-12)
    atol[[0, params.i_d]] = 1e-14
    atol[[1, params.i_d + 1]] = 1e-10
    return atol


def _breakpoints(t0: float, t_end: float, waveform, hold_dt: Optional[float]) -> np.ndarray:
    pts = [t0, t_end]
    if waveform is not None:
        pts += [getattr(waveform, "t_start", t0), getattr(waveform, "end_time", t_end)]
        if hasattr(waveform, "samples") and hasattr(waveform, "dt"):
            pts += list(waveform.t_start + waveform.dt * np.arange(len(waveform.samples)))
    if hold_dt is not None:
        pts += list(t0 + hold_dt * np.arange(int(np.floor((t_end - t0) / hold_dt + 1e-9)) + 1))
    pts = np.unique(np.clip(np.asarray(pts, dtype=float), t0, t_end))
    keep = np.concatenate(([True], np.diff(pts) > 1e-15))  # merge rounding duplicates
    return pts[keep]


def simulate_reference(params: ModelParams, x0, t_end: float, u_coil_fn: Optional[CoilFn] = None,
                       waveform=None, *, t0: float = 0.0, hold_dt: Optional[float] = None,
                       t_eval=None, rtol: float = 1e-10, atol=None,
                       max_step: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the model from ``x0`` (n + 4,) at ``t0`` to ``t_end`` (s).

    ``u_coil_fn(t) -> (n,)`` coil volts (None: zero). With ``hold_dt`` (s) the
    coil voltage is held at u_coil_fn(t_k) over [t_k, t_k + hold_dt), as the
    stepper does; otherwise u_coil_fn is evaluated continuously. ``waveform``
    has ``voltage(t)`` (piezo volts) or is None. ``t_eval`` (s) selects output
    times (default: every solver step). Returns ``(t, X)``, X of shape (N, n + 4).
    """
    n = params.n
    zero = np.zeros(n)
    coil = (lambda t: zero) if u_coil_fn is None else u_coil_fn
    piezo = (lambda t: 0.0) if waveform is None else waveform.voltage
    atol = default_atol(params) if atol is None else atol
    pts = _breakpoints(t0, t_end, waveform, hold_dt)
    t_eval = None if t_eval is None else np.asarray(t_eval, dtype=float)
    ts, xs = [np.array([t0])], [np.asarray(x0, dtype=float)[None, :]]
    x = np.asarray(x0, dtype=float)
    for ta, tb in zip(pts[:-1], pts[1:]):
        held = np.asarray(coil(ta), dtype=float) if hold_dt is not None else None

        def u_of(t: float) -> np.ndarray:
            uc = held if held is not None else np.asarray(coil(t), dtype=float)
            return np.append(uc, piezo(t))

        te = None
        if t_eval is not None:
            te = t_eval[(t_eval > ta) & (t_eval <= tb)]
            if not te.size or te[-1] < tb:
                te = np.append(te, tb)
        sol = solve_ivp(lambda t, y: rhs(t, y, u_of(t), params), (ta, tb), x, method="Radau",
                        rtol=rtol, atol=atol, jac=lambda t, y: jacobian(t, y, u_of(t), params),
                        t_eval=te, max_step=max_step)
        if sol.status != 0:
            raise RuntimeError(f"reference integration failed at t = {ta}: {sol.message}")
        x = sol.y[:, -1]
        keep = sol.t > ta if t_eval is None else np.isin(sol.t, t_eval)
        ts.append(sol.t[keep])
        xs.append(sol.y[:, keep].T)
    t, X = np.concatenate(ts), np.concatenate(xs)
    if t_eval is not None:
        mask = np.isin(t, t_eval)
        t, X = t[mask], X[mask]
    return t, X


def simulate_stepper(params: ModelParams, x0, t_end: float, u_coil_fn: Optional[CoilFn] = None,
                     waveform=None, *, t0: float = 0.0, dt: float = 5e-4,
                     stepper=None) -> tuple[np.ndarray, np.ndarray]:
    """Run :class:`MagneticStepper` from ``x0`` at ``t0`` on the sample grid t0 + k dt.

    The coil voltage is u_coil_fn(t_k) held over each sample (None: zero).
    Returns ``(t, X)`` including the initial sample, X of shape (N, n + 4).
    """
    from kickcatch_ros.magnetic.stepper import MagneticStepper

    stepper = MagneticStepper(params, dt) if stepper is None else stepper
    n_steps = int(round((t_end - t0) / stepper.dt))
    t = t0 + stepper.dt * np.arange(n_steps + 1)
    X = np.empty((n_steps + 1, params.nx))
    X[0] = x0
    zero = np.zeros(params.n)
    for k in range(n_steps):
        uc = zero if u_coil_fn is None else np.asarray(u_coil_fn(t[k]), dtype=float)
        X[k + 1] = stepper.step(t[k], X[k], uc, waveform)
    return t, X
