"""Plant and controller in one process, sample by sample, as the ROS graph runs them (no rclpy).

Per sample: ``plant.measure()`` -> ``controller.step`` -> ``plant.command_coils``
(and ``plant.command_kick`` when the controller asks) -> ``plant.advance()``.
:func:`run_transition` records the time series and the figures of merit;
:func:`simulate_continuous` integrates the ideal continuous-time design (true
state, no sampling) with ``solve_ivp`` for comparison.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from kickcatch_ros.magnetic.controller import MagneticController, continuous_design
from kickcatch_ros.magnetic.flatness import acceleration
from kickcatch_ros.magnetic.kick import NO_KICK, Kick
from kickcatch_ros.magnetic.model import ModelParams, rhs


@dataclass
class TransitionResult:
    """Time series (one row per sample) and figures of one transition.

    Series: ``t`` (N,) s; ``z_true``, ``z_meas``, ``z_hat`` (N,) m; ``dz_true``,
    ``dz_hat`` (N,) m/s; ``currents`` (N, n) A (true, at the sample instants);
    ``u`` (N, n) V (commanded, saturated); ``mode`` (N,) str; ``z_ref`` (N,) m
    (NaN outside tracking/settling).
    Figures: ``z_goal`` m; ``final_error`` |z_true(end) - z_goal| m;
    ``settle_time`` s from the start to the switch-off (NaN if never);
    ``energy_i2`` = int i^T i dt (A^2 s) over the run; ``max_abs_i`` A;
    ``coils_off`` (u = 0 and |i| < 1 uA at the end); ``settled`` (switched off by
    the tolerances, not by the timeout); ``max_track_error`` max |z_true - z_ref| m.
    """

    t: np.ndarray
    z_true: np.ndarray
    z_meas: np.ndarray
    z_hat: np.ndarray
    dz_true: np.ndarray
    dz_hat: np.ndarray
    currents: np.ndarray
    u: np.ndarray
    mode: np.ndarray
    z_ref: np.ndarray
    z_goal: float
    final_error: float
    settle_time: float
    energy_i2: float
    max_abs_i: float
    coils_off: bool
    settled: bool
    max_track_error: float

    def summary(self) -> dict:
        """The figures as plain floats/bools."""
        return {k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v)) for k, v in (
            ("final_error_m", self.final_error), ("settle_time_s", self.settle_time),
            ("energy_i2_A2s", self.energy_i2), ("max_abs_i_A", self.max_abs_i),
            ("coils_off", self.coils_off), ("settled", self.settled),
            ("max_track_error_m", self.max_track_error))}


def run_transition(plant, controller: MagneticController, trajectory, kick: Kick = NO_KICK,
                   t_max: float = 1.0, hold_after: float = 0.2,
                   plant_delay: int | None = None) -> TransitionResult:
    """Run one transition from the plant's present state until ``hold_after`` s after
    the controller switched the coils off, or for at most ``t_max`` s of plant time.

    ``kick``: NO_KICK or ``Kick.volts(U_p)`` (a :class:`Kick`), fired by the controller at
    the start.

    The plant applies each command ``plant_delay`` samples late (default: the
    controller's ``command_delay``; 1 is the contract's real-time model); a kick
    keeps its start time.
    """
    n = controller.n
    controller.start(trajectory, kick)
    t0 = plant.t
    rows, t_off = [], None
    delay = controller.command_delay if plant_delay is None else plant_delay
    pending = [np.zeros(n)] * delay                       # commands sent, not yet applied
    z_ref_next = np.nan                                   # delay 1: reference made for t + dt
    while plant.t - t0 < t_max - 1e-12:
        meas = plant.measure()
        x = plant.x
        out = controller.step(meas.t, meas.position, meas.currents)
        pending.append(out.u_coil)
        plant.command_coils(pending.pop(0))
        if out.kick is not None:
            plant.command_kick(peak_voltage=out.kick.peak_voltage, start_time=out.kick.start_time)
        d = out.diagnostics
        z_ref = d["xi_ref"][0] if "xi_ref" in d else np.nan
        if controller.command_delay:
            z_ref, z_ref_next = z_ref_next, z_ref
        rows.append((meas.t, x[0], meas.position, d.get("z_hat", np.nan), x[1],
                     d.get("dz_hat", np.nan), *x[2:2 + n], *out.u_coil, z_ref, out.mode))
        if t_off is None and out.mode == "rest" and not controller.busy:
            t_off = meas.t
        if t_off is not None and meas.t - t_off >= hold_after - 1e-12:
            break
        plant.advance()
    return _result(rows, n, plant.dt, trajectory, t0, t_off, controller)


def _result(rows, n, dt, trajectory, t0, t_off, controller) -> TransitionResult:
    num = np.array([r[:-1] for r in rows], dtype=float)
    modes = np.array([r[-1] for r in rows])
    cur, u = num[:, 6:6 + n], num[:, 6 + n:6 + 2 * n]
    z_goal = float(trajectory.z[-1])
    z_ref = num[:, -1]
    track = np.isfinite(z_ref)
    return TransitionResult(
        t=num[:, 0], z_true=num[:, 1], z_meas=num[:, 2], z_hat=num[:, 3], dz_true=num[:, 4],
        dz_hat=num[:, 5], currents=cur, u=u, mode=modes, z_ref=z_ref, z_goal=z_goal,
        final_error=abs(float(num[-1, 1]) - z_goal),
        settle_time=np.nan if t_off is None else t_off - t0,
        energy_i2=float(np.sum(cur * cur) * dt), max_abs_i=float(np.max(np.abs(cur))),
        coils_off=bool(np.all(u[-1] == 0.0) and np.max(np.abs(cur[-1])) < 1e-6),
        settled=bool(controller.settled),
        max_track_error=float(np.max(np.abs(num[track, 1] - z_ref[track]))) if track.any()
        else np.nan)


# ------------------------------------------------------------ continuous design
class ContinuousLaw:
    """The ideal continuous controller of eqs. (18), (19) (as corrected), (26), (27).

    Uses the true state x (n + 4,) of the model; ``u(t, x)`` -> coil volts (n,),
    unsaturated. ``trajectory`` time 0 is t = 0.
    """

    def __init__(self, params: ModelParams, trajectory, design=None, back_emf_compensation=True):
        self.p, self.traj = params, trajectory
        self.d = design or continuous_design(params.act)
        self.M = -self.d.A_cl  # L^-1 (R + K_i), 1/s
        self.emf = back_emf_compensation and params.act.back_emf

    def u(self, t: float, x: np.ndarray) -> np.ndarray:
        a, f, n = self.p.act, self.p.forces, self.p.n
        z, dz, i = x[0], x[1], x[2:2 + n]
        fem, dfem = f.f_em(z), f.df_em(z)
        ddz = acceleration(f.F_pm(z), fem @ i, dz, a)
        xi_ref, v_ff = self.traj.at(t)
        v = v_ff + self.d.K_z @ (xi_ref - np.array([z, dz, ddz]))
        num = (a.pm_mass * v + a.c_f * ddz - (f.dF_pm(z) + i @ dfem) * dz + fem @ self.M @ i)
        r = num / (fem @ self.M @ fem)
        u = -self.d.K_i @ i + self.d.S_i @ (r * fem)
        return u + fem * dz if self.emf else u


def simulate_continuous(params: ModelParams, trajectory, x0, t_end: float, t_eval=None,
                        design=None, rtol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Integrate model.rhs with the continuous law from x0 (n + 4,) over [0, t_end] s.

    The piezo rows are frozen (the proof mass stays clear of it). Returns (t, X (N, n + 4)).
    """
    law = ContinuousLaw(params, trajectory, design)
    j = params.i_d
    zero_piezo = 0.0

    def f(t, x):
        dx = rhs(t, x, np.append(law.u(t, x), zero_piezo), params)
        dx[j:] = 0.0
        return dx

    atol = np.full(params.nx, 1e-12)
    atol[1] = 1e-9
    sol = solve_ivp(f, (0.0, t_end), np.asarray(x0, dtype=float), method="RK45", rtol=rtol,
                    atol=atol, t_eval=t_eval, max_step=2.5e-4)
    if sol.status != 0:
        raise RuntimeError(f"continuous closed loop failed: {sol.message}")
    return sol.t, sol.y.T
