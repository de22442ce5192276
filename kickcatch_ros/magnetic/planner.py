"""Optimal kick-and-catch trajectory planner, Section 2.2.3 of the first paper (no rclpy).

Problem (eqs. 28-33): minimise J = w1 T_f + w2 T_s sum_{j=0..q} i_j^T i_j over the
transition time T_f, the free parameters sigma and (optionally) the kick voltage
U_p, subject to the triple integrator xi' = [z', z'', v] (eq. 25) from xi_0 to
xi_f. The currents are the minimum-norm flat currents of eqs. (21)-(24),
i = r f_em(z), r = F_em / |f_em|^2, F_em = m z'' + c_f z' + m g - F_pm(z), with the
RBF networks of eq. (37) for F_pm and f_em inside CasADi; IPOPT solves it. The formula
is :mod:`kickcatch_ros.magnetic.flatness` (``flat_currents_casadi`` in the NLP,
``flat_currents`` with the spline force model for the returned i_pred).

Formulation decisions (where the paper leaves room):

* Sampling. The trajectory is sampled at q + 1 uniform instants t_j = j T_f / q
  and v is held constant over each sample interval, so the sampled trajectory
  is exactly what :class:`~kickcatch_ros.magnetic.trajectory.Trajectory` carries
  (z, z', z'' are exact integrals). The nominal v_ctrl of eq. (34) enters as its
  interval mean, (z''_ctrl(t_j+1) - z''_ctrl(t_j)) / T_s, which keeps z'' exact
  at the samples; the small drift of z, z' is removed by the end correction.
* v_opt (eq. 36) is piecewise constant on ``n_sigma + 3`` equal segments
  T_h = T_f / (n_sigma + 3); ``n_sigma`` = s values are free (the paper's
  "number of optimisation parameters" of Fig. 9), the last three are fixed by
  the 3 x 3 linear end-condition system, so xi(T_f) = xi_f holds to rounding.
  ``n_sigma = 0`` with the polynomial nominal is the baseline: the time-optimised
  5th-order polynomial (only T_f optimised; its three correction values only
  undo the sampling drift, ~1e-3 of the nominal jerk).
* Nominal (eq. 35 or polynomial): ``nominal="auto"`` uses the exponential (35)
  for transitions that start on the piezo (kick transitions, also with no kick:
  the paper's Fig. 9 remark) or from a moving state, and the 5th-order
  polynomial for rest-to-rest transitions between levitation equilibria.
* lambda law (38), lambda = [6, 8, 10] + 2.5 v0: read with v0 = z'(T_kick) in m/s
  and lambda DIMENSIONLESS, acting on the normalised time tau = t / T_f, i.e.
  v_ctrl(t) = -sum_l (lambda_l / T_f)^3 a_l exp(-lambda_l t / T_f). Reasons: the
  model's transitions last a few ms to tens of ms; lambda = 6-10 1/s would give
  time constants of 0.1-0.17 s, i.e. a nominal that has not moved by T_f (and,
  with v0 = 0.5 m/s, swings by v0 / lambda ~ 50 mm, ten times the tube); in
  normalised time the nominal settles to exp(-6) = 0.25 % of its span at T_f,
  which matches the paper's "only asymptotically approaches xi_f" that the
  three fixed sigma compensate, and it stays meaningful while T_f is optimised.
* Weights: w1 = 1 and w2 = 1 / i_max^2 (A^-2, i_max = u_max / R), so
  J = T_f + int |i|^2 / i_max^2 dt is in seconds and a transition run at full
  current on one coil costs twice its duration. The paper gives no w1, w2
  (Table 4's beta = 1 is the RBF width of eq. 37; the project fits with
  ``rbf_width_m``).
* Downward motions onto the piezo (goal "rest") are solved as the time-reversed
  problem (Section 2.2.3): plan rest -> start, then mirror in time. The paper's
  "switch the sign of every even derivative" is read with the entries of
  [z, z', z'', z'''] counted from one: the 2nd and 4th entries (z' and v = z''',
  the odd derivative orders) change sign, z and z'' do not; only this makes the
  mirrored curve a solution of eq. (25). "Before evaluating the cost function":
  the reversed problem evaluates the currents of the mirrored motion, i.e.
  with -c_f z' in F_em, so its optimum is exactly optimal for the real motion.
* Kick (Section 2.2.1, Table 4 T_kick = 1 ms): the post-kick state is simulated
  with :class:`~kickcatch_ros.magnetic.stepper.MagneticStepper`, coil voltages
  zero, from :func:`~kickcatch_ros.magnetic.model.rest_state`; xi_0 = T(x) of
  eq. (20) (z'' from eq. 7 without the contact force, the mass has left the
  piezo). The kick is a :class:`~kickcatch_ros.magnetic.kick.Kick`: none, a fixed U_p, or
  ``OPTIMISE_KICK`` (beyond the paper), which makes U_p a decision
  variable: xi_0(U_p) is a CasADi bspline over a table of simulated kicks on
  [KICK_U_MIN, U_max]; the optimum is then re-simulated exactly and polished by
  a second solve with U_p fixed, so a returned trajectory always starts at a
  simulated state. Below ~1.1 V the mass is falling back at T_kick, and below
  2 V it rides the ringing piezo, hence KICK_U_MIN = 2 V.
* Constraints at every sample: |i_k| <= i_max (act.coil_u_max / R times
  ``current_frac``), rest height <= z <= tube cap - 0.2 mm; T_f in [T_min, T_max].
  After the solve the currents are recomputed with the spline force model the
  plant uses and must respect the limit within 1 %.
* Local minima: the NLP has several (active current limits at different
  samples); e.g. 2.51 -> 5.07 mm with s = 4 ends at J = 9.8, 11.4, 15.5 or
  20.6 ms depending on the T_f guess. A cold plan therefore scans the nominal
  (sigma = 0) over T_f (and U_p), then runs IPOPT from ``n_starts`` T_f guesses
  (the best scanned T_f times START_FACTORS) and keeps the best converged run.
  A warm plan (``x0`` = a previous result) runs IPOPT once, with the previous
  primal-dual point when the problem shape matches (typically 1-5 iterations).
* Implementation: IPOPT solves the lifted (multiple-shooting) form, see
  :class:`_Problem`; the returned trajectory is re-evaluated in the condensed
  form with the three last sigma from the exact linear end-condition solve.
  Problems are built once per shape (n_sigma, nominal, kick, q) and cached;
  the transition and the weights are NLP parameters.

A solver failure (infeasible, iteration, wall or CPU time limit) gives
``PlanResult.success = False`` with IPOPT's status and no trajectory.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy.interpolate import CubicSpline

from kickcatch_ros.magnetic.flatness import flat_currents, flat_currents_casadi, model_acceleration
from kickcatch_ros.magnetic.forces import MagneticForces
from kickcatch_ros.magnetic.kick import NO_KICK, Kick, require_kick
from kickcatch_ros.magnetic.model import ModelParams, equilibrium_state, rest_state
from kickcatch_ros.magnetic.params import MagneticActuator
from kickcatch_ros.magnetic.piezo import KickWaveform
from kickcatch_ros.magnetic.stepper import MagneticStepper
from kickcatch_ros.magnetic.trajectory import Trajectory

REST = "rest"
T_KICK = 1.0e-3          # s, Table 4
KICK_U_MIN = 2.0         # V, lowest kick of the U_p table (see module doc)
KICK_U_STEP = 0.5        # V, U_p table spacing
LAMBDA_BASE = (6.0, 8.0, 10.0)  # eq. (38), dimensionless (normalised time)
LAMBDA_SLOPE = 2.5       # eq. (38), per (m/s) of v0
T_REF, L_REF, U_REF = 1e-2, 1e-3, 100.0  # s, m, V: decision-variable scales
Z_CAP_MARGIN = 2e-4      # m below the tube cap
CURRENT_CHECK_TOL = 1e-2  # relative slack of the spline-model current check
OK_STATUSES = ("Solve_Succeeded",)
WARM_IPOPT = {"warm_start_init_point": "yes", "mu_init": 1e-6, "warm_start_bound_push": 1e-9,
              "warm_start_bound_frac": 1e-9, "warm_start_slack_bound_frac": 1e-9,
              "warm_start_slack_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9}
SYMBOLIC = "SX"          # lifted NLP in SX (slower build, faster iterations) or "MX"
START_FACTORS = (0.3, 1.0, 1.6, 0.5)  # cold starts: T_f of the best scanned nominal times these

# Contribution of a unit jerk on the third-, second- and last segment to
# xi(T_f) = [z, z', z'']: rows scaled by T_h^3, T_h^2, T_h (exact integrals).
_END = np.array([[19 / 6, 7 / 6, 1 / 6], [5 / 2, 3 / 2, 1 / 2], [1.0, 1.0, 1.0]])
_END_INV = np.linalg.inv(_END)


def paper_lambda(v0):
    """Eq. (38): lambda = [6, 8, 10] + 2.5 v0; v0 in m/s, lambda dimensionless (tau = t/T_f).

    Works for floats and CasADi symbols; returns a list of three.
    """
    return [b + LAMBDA_SLOPE * v0 for b in LAMBDA_BASE]


# ============================================================== kick (Section 2.2.1)

def _model(act: MagneticActuator, forces: MagneticForces) -> ModelParams:
    return ModelParams(act, forces)


def post_kick_state(act: MagneticActuator, forces: MagneticForces, U_p: float,
                    t_kick: float = T_KICK) -> np.ndarray:
    """Actuator state (n + 4,) at ``t_kick`` (s) after a kick of peak ``U_p`` (V), coils at 0 V.

    Simulated with :class:`MagneticStepper` from :func:`rest_state`; the kick starts at t = 0.
    """
    p = _model(act, forces)
    x = rest_state(p)
    if U_p <= 0.0:
        return x
    n_steps = max(1, math.ceil(t_kick / 5e-4 - 1e-9))
    stepper = MagneticStepper(p, t_kick / n_steps)
    wave = KickWaveform(float(U_p), act.tau1, act.tau2, 0.0)
    for k in range(n_steps):
        x = stepper.step(k * stepper.dt, x, np.zeros(p.n), wave)
    return x


def flat_state(x: np.ndarray, act: MagneticActuator, forces: MagneticForces) -> np.ndarray:
    """T(x) of eq. (20): xi = [z, z', z''] (3,), z'' from eq. (7) without contact forces."""
    n = act.n_coils
    z, dz, i = float(x[0]), float(x[1]), np.asarray(x[2:2 + n], dtype=float)
    return np.array([z, dz, model_acceleration(z, dz, i, forces, act)])


@dataclass(frozen=True)
class KickTable:
    """Simulated kicks: ``U`` (K,) V, states (K, n + 4), xi = T(x) (K, 3) at ``t_kick`` s."""

    U: np.ndarray
    states: np.ndarray
    xi: np.ndarray
    t_kick: float

    def xi_at(self, U_p: float) -> np.ndarray:
        """Cubic-spline interpolated xi (3,) at U_p (V)."""
        return CubicSpline(self.U, self.xi, axis=0)(U_p)

    def casadi(self):
        """CasADi bspline ``U_p (V) -> xi (3,)`` over the table."""
        import casadi as ca

        return ca.interpolant("kick_xi", "bspline", [self.U.tolist()],
                              self.xi.T.ravel(order="F").tolist())


_KICK_TABLES: dict[tuple, KickTable] = {}


def kick_table(act: MagneticActuator, forces: MagneticForces, t_kick: float = T_KICK,
               u_step: float = KICK_U_STEP) -> KickTable:
    """Table of post-kick states over U_p in [KICK_U_MIN, U_max] (cached per process)."""
    key = (act, id(forces), float(t_kick), float(u_step))
    if key not in _KICK_TABLES:
        U = np.arange(KICK_U_MIN, act.piezo_U_max + u_step / 2, u_step)
        states = np.array([post_kick_state(act, forces, u, t_kick) for u in U])
        xi = np.array([flat_state(x, act, forces) for x in states])
        _KICK_TABLES[key] = KickTable(U, states, xi, float(t_kick))
    return _KICK_TABLES[key]


# ============================================================== the NLP

@dataclass(frozen=True)
class _Layout:
    """Sample layout: ``n_seg`` segments of ``m`` samples, q = n_seg m intervals."""

    n_sigma: int
    q_min: int

    @property
    def n_seg(self) -> int:
        return self.n_sigma + 3

    @property
    def m(self) -> int:
        return max(2, math.ceil(self.q_min / self.n_seg))

    @property
    def q(self) -> int:
        return self.n_seg * self.m

    def segment_matrix(self) -> np.ndarray:
        """(q, n_seg) 0/1 matrix: sample interval k lies in segment k // m."""
        E = np.zeros((self.q, self.n_seg))
        E[np.arange(self.q), np.arange(self.q) // self.m] = 1.0
        return E


def _poly_ddz(xi0, zf, T, tau):
    """z'' (m/s^2) of the quintic from xi0 to [zf, 0, 0] over T, at normalised times tau (DM)."""
    z0, dz0, ddz0 = xi0[0], xi0[1], xi0[2]
    c2 = ddz0 * T**2 / 2
    d0 = zf - z0 - dz0 * T - c2
    d1 = (-dz0 - ddz0 * T) * T
    d2 = -ddz0 * T**2
    c3 = 10 * d0 - 4 * d1 + d2 / 2
    c4 = -15 * d0 + 7 * d1 - d2
    c5 = 6 * d0 - 3 * d1 + d2 / 2
    return (2 * c2 + 6 * c3 * tau + 12 * c4 * tau**2 + 20 * c5 * tau**3) / T**2


def _exp_ddz(xi0, zf, T, tau, lam):
    """z'' (m/s^2) of eq. (35) at normalised times tau (DM); lam (3) dimensionless.

    z(t) = z_f + sum_l a_l exp(-lam_l t / T), (a, b, c) fitted to xi0.
    """
    import casadi as ca

    V = ca.vertcat(ca.horzcat(1, 1, 1), ca.horzcat(*lam), ca.horzcat(*[l**2 for l in lam]))
    coef = ca.solve(V, ca.vertcat(xi0[0] - zf, -xi0[1] * T, xi0[2] * T**2))
    return sum(lam[l]**2 * coef[l] * ca.exp(-lam[l] * tau) for l in range(3)) / T**2


def _integrate(xi0, v, h):
    """Exact samples of the triple integrator with v held over each interval: lists z, dz, ddz."""
    z, dz, ddz = [xi0[0]], [xi0[1]], [xi0[2]]
    for vk in v:
        z.append(z[-1] + h * dz[-1] + h**2 / 2 * ddz[-1] + h**3 / 6 * vk)
        dz.append(dz[-1] + h * ddz[-1] + h**2 / 2 * vk)
        ddz.append(ddz[-1] + h * vk)
    return z, dz, ddz


_FUNCS: dict[tuple, Any] = {}


def _integrator(q: int):
    """SX Function (xi0 (3), v (q), h) -> (z, z', z'') (q + 1 each): exact ZOH samples."""
    import casadi as ca

    if ("integ", q) not in _FUNCS:
        xi0, v, h = ca.SX.sym("xi0", 3), ca.SX.sym("v", q), ca.SX.sym("h")
        z, dz, ddz = _integrate([xi0[0], xi0[1], xi0[2]], [v[k] for k in range(q)], h)
        _FUNCS[("integ", q)] = ca.Function("integ", [xi0, v, h],
                                           [ca.vertcat(*z), ca.vertcat(*dz), ca.vertcat(*ddz)])
    return _FUNCS[("integ", q)]


def _currents_function(act: MagneticActuator, forces: MagneticForces):
    """SX Function (z, z', z'', cf_sign) -> i (n,) A with the RBF fits of eq. (37)."""
    import casadi as ca

    key = ("cur", act, id(forces))
    if key not in _FUNCS:
        z, dz, ddz, s = (ca.SX.sym(n) for n in ("z", "dz", "ddz", "cf_sign"))
        i = flat_currents_casadi(z, dz, ddz, forces.rbf(), act, cf_sign=s)
        _FUNCS[key] = ca.Function("flat_currents", [z, dz, ddz, s], [i])
    return _FUNCS[key]


class _Problem:
    """One built NLP (cached per problem shape).

    Condensed vector (what results and warm starts carry): xc = [T_f / T_REF,
    sigma~ (s free), U_p / U_REF], sigma_k = sigma~_k L_REF / T_f^3 (m/s^3).
    Parameters p = [z0, z0', z0'', z_f, cf_sign, w1, w2]; with ``kick`` xi_0 comes
    from the kick-table bspline of U_p instead of p[0:3].

    IPOPT solves the lifted form of eqs. (29)-(32): decision variables T_f, all
    s + 3 sigma, U_p and the samples xi_1 .. xi_(q-1) (scaled), with the exact
    ZOH steps of eq. (25) as equality constraints and xi_0, xi_q = xi_f fixed, so
    the three last sigma are pinned by the (linear) end conditions. Per sample
    the currents depend on that sample only, which keeps the Hessian sparse:
    ~7 ms per IPOPT iteration for s = 4 or 20 against 15-50 ms for the condensed
    form (states as functions of T_f, sigma). The result is then re-evaluated in
    the condensed form ``out``, where the three last sigma solve the linear
    end-condition system exactly, so xi(T_f) = xi_f holds to rounding.
    """

    NP = 7
    SCALE = np.array([1e-3, 1.0, 1e2])  # m, m/s, m/s^2 of the lifted samples

    def __init__(self, act: MagneticActuator, forces: MagneticForces, n_sigma: int, nominal: str,
                 kick: bool, q_min: int, lambda_law: Callable, sym: str = "SX"):
        t0 = time.perf_counter()
        self.lay = _Layout(n_sigma, q_min)
        self.n_sigma, self.kick, self.nominal, self.lambda_law = n_sigma, kick, nominal, lambda_law
        self.shape = (n_sigma, nominal, kick, self.lay.q, sym)
        self._kick_fn = kick_table(act, forces).casadi() if kick else None
        self._build_condensed(act, forces)
        self._build_lifted(act, forces, sym)
        self.nx = n_sigma + 2
        self._solvers: dict[tuple, Any] = {}
        self._derivs: dict | None = None
        self.build_time_s = time.perf_counter() - t0

    def _xi0(self, Ut, p):
        return self._kick_fn(Ut * U_REF) if self.kick else p[0:3]

    def _v(self, T, sig_all, xi0, zf):
        """Jerk per sample interval (q,): nominal interval means plus v_opt (eq. 34)."""
        import casadi as ca

        q = self.lay.q
        tau = ca.DM(np.arange(q + 1) / q)
        if self.nominal == "poly":
            ddz_nom = _poly_ddz(xi0, zf, T, tau)
        else:
            ddz_nom = _exp_ddz(xi0, zf, T, tau, self.lambda_law(ca.fabs(xi0[1])))
        E = ca.DM(self.lay.segment_matrix())
        return (ddz_nom[1:] - ddz_nom[:-1]) / (T / q) + ca.mtimes(E, sig_all * (L_REF / T**3))

    def _build_condensed(self, act, forces) -> None:
        """MX ``out`` (xc, p) -> (T, v, z, z', z'', I (q+1, n), J, sigma~_last) and ``probe``."""
        import casadi as ca

        lay, s = self.lay, self.n_sigma
        q = lay.q
        Tt, Ut, sig = ca.MX.sym("Tt"), ca.MX.sym("Ut"), ca.MX.sym("sig", s)
        p = ca.MX.sym("p", self.NP)
        xc, T, xi0 = ca.vertcat(Tt, sig, Ut), Tt * T_REF, self._xi0(Ut, p)
        zf, cf_sign, w1, w2 = p[3], p[4], p[5], p[6]
        v0 = self._v(T, ca.vertcat(sig, ca.MX.zeros(3)), xi0, zf)
        integ = _integrator(q)
        z, dz, ddz = integ(xi0, v0, T / q)
        Th = T / lay.n_seg
        r = ca.vertcat((zf - z[q]) / Th**3, -dz[q] / Th**2, -ddz[q] / Th)
        corr = ca.mtimes(ca.DM(_END_INV), r)  # m/s^3, the three last sigma
        v = v0 + ca.mtimes(ca.DM(lay.segment_matrix()[:, s:]), corr)
        z, dz, ddz = integ(xi0, v, T / q)
        I = _currents_function(act, forces).map(q + 1)(z.T, dz.T, ddz.T, cf_sign)  # (n, q + 1)
        J = w1 * T + w2 * (T / q) * ca.sumsqr(I)
        self.out = ca.Function("traj", [xc, p], [T, v, z, dz, ddz, I.T, J, corr * T**3 / L_REF])
        self.probe = ca.Function("probe", [xc, p], [J, ca.mmax(ca.fabs(I)), ca.mmin(z), ca.mmax(z)])
        self.n_cur = I.numel()

    def _build_lifted(self, act, forces, sym: str) -> None:
        import casadi as ca

        q, s, X = self.lay.q, self.n_sigma, getattr(ca, sym)
        Tt, Ut, sig = X.sym("Tt"), X.sym("Ut"), X.sym("sig", s + 3)
        S = X.sym("xi", q - 1, 3)  # scaled samples 1 .. q-1
        p = X.sym("p", self.NP)
        x = ca.vertcat(Tt, sig, Ut, ca.vec(S))
        T, xi0 = Tt * T_REF, self._xi0(Ut, p)
        zf, cf_sign, w1, w2 = p[3], p[4], p[5], p[6]
        h, v = T / q, self._v(T, sig, xi0, zf)
        sc = self.SCALE
        z = ca.vertcat(xi0[0], S[:, 0] * sc[0], zf)
        dz = ca.vertcat(xi0[1], S[:, 1] * sc[1], 0)
        ddz = ca.vertcat(xi0[2], S[:, 2] * sc[2], 0)
        dyn = ca.vertcat(
            (z[1:] - z[:-1] - h * dz[:-1] - h**2 / 2 * ddz[:-1] - h**3 / 6 * v) / sc[0],
            (dz[1:] - dz[:-1] - h * ddz[:-1] - h**2 / 2 * v) / sc[1],
            (ddz[1:] - ddz[:-1] - h * v) / sc[2])
        cur = _currents_function(act, forces)
        if sym == "SX":
            I = ca.horzcat(*[cur(z[j], dz[j], ddz[j], cf_sign) for j in range(q + 1)])
        else:
            I = cur.map(q + 1)(z.T, dz.T, ddz.T, cf_sign)
        J = w1 * T + w2 * h * ca.sumsqr(I)
        self.nlp = ca.Function("nlp", [x, p], [J, ca.vertcat(dyn, ca.vec(I))],
                               ["x", "p"], ["f", "g"])
        self.n_dyn, self.n_lifted = dyn.numel(), x.numel()

    def solver(self, ipopt: dict, warm: bool):
        """(IPOPT solver for these options, seconds spent creating it now).

        The derivative functions are generated once per problem, so another
        option set (limits, warm start) costs only the solver instance.
        """
        import casadi as ca

        key = (tuple(sorted(ipopt.items())), warm)
        if key in self._solvers:
            return self._solvers[key], 0.0
        t0 = time.perf_counter()
        if self._derivs is None:
            o = self.nlp
            self._derivs = {
                "hess_lag": o.factory("nlp_hess_l", ["x", "p", "lam:f", "lam:g"],
                                      ["triu:hess:gamma:x:x"], {"gamma": ["f", "g"]}),
                "jac_g": o.factory("nlp_jac_g", ["x", "p"], ["g", "jac:g:x"]),
                "grad_f": o.factory("nlp_grad_f", ["x", "p"], ["f", "grad:f:x"])}
        opts = {"print_level": 0, "sb": "yes", **ipopt, **(WARM_IPOPT if warm else {})}
        self._solvers[key] = ca.nlpsol("kickcatch_plan", "ipopt", self.nlp,
                                       {"ipopt": opts, "print_time": False, **self._derivs})
        return self._solvers[key], time.perf_counter() - t0

    # ---------------------------------------------------------------- helpers
    def lift(self, xc: np.ndarray, pvec: np.ndarray) -> np.ndarray:
        """Lifted start vector from a condensed one (samples simulated exactly)."""
        _, _, z, dz, ddz, _, _, last = (np.asarray(a, dtype=float).ravel()
                                        for a in self.out(xc, pvec))
        s, q = self.n_sigma, self.lay.q
        S = np.c_[z[1:q], dz[1:q], ddz[1:q]] / self.SCALE
        return np.r_[xc[:1 + s], last, xc[-1], S.ravel(order="F")]

    def condense(self, xl: np.ndarray) -> np.ndarray:
        """Condensed vector [Tt, sigma~ free, Ut] of a lifted one."""
        return np.r_[xl[:1 + self.n_sigma], xl[self.n_sigma + 4]]

    def bounds(self, lbc, ubc, z_lo: float, z_hi: float):
        """Lifted (lbx, ubx) from condensed bounds (Tt, sigma~, Ut) and height limits (m)."""
        q, s = self.lay.q, self.n_sigma
        free = np.full(3, np.inf)
        lo = np.r_[lbc[:1 + s], -free, lbc[-1], np.full(q - 1, z_lo / self.SCALE[0]),
                   np.full(2 * (q - 1), -np.inf)]
        hi = np.r_[ubc[:1 + s], free, ubc[-1], np.full(q - 1, z_hi / self.SCALE[0]),
                   np.full(2 * (q - 1), np.inf)]
        return lo, hi

    def scan(self, X: np.ndarray, pvec: np.ndarray) -> np.ndarray:
        """Probe condensed columns X (nx, N): rows [J, max |i|, min z, max z], shape (4, N)."""
        import casadi as ca

        out = self.probe.map(X.shape[1])(X, np.tile(pvec[:, None], (1, X.shape[1])))
        return np.vstack([np.asarray(ca.DM(o)).ravel() for o in out])


_PROBLEMS: dict[tuple, _Problem] = {}
# Built NLPs kept, least recently used dropped first: each holds 80-100 MB, so a long-running
# planner asked for many shapes (n_sigma, kick modes) must not grow without bound.
MAX_CACHED_PROBLEMS = 8


def _problem(act, forces, n_sigma, nominal, kick, q_min, lambda_law, sym):
    """(problem, seconds spent building it now: 0 if it was cached)."""
    key = (act, id(forces), n_sigma, nominal, kick, q_min, lambda_law, sym)
    if key in _PROBLEMS:
        _PROBLEMS[key] = _PROBLEMS.pop(key)        # most recently used last
        return _PROBLEMS[key], 0.0
    while len(_PROBLEMS) >= MAX_CACHED_PROBLEMS:
        _PROBLEMS.pop(next(iter(_PROBLEMS)))
    _PROBLEMS[key] = prob = _Problem(act, forces, n_sigma, nominal, kick, q_min, lambda_law, sym)
    return prob, prob.build_time_s


def clear_cache() -> None:
    """Forget every built NLP and sub-function (the next plan pays the build again)."""
    _PROBLEMS.clear()
    _FUNCS.clear()


# ============================================================== results

@dataclass
class PlanResult:
    """Outcome of :func:`plan`.

    ``trajectory`` is None unless ``success``. ``T_f`` (s) and ``cost`` (J of eq. 28, in s
    with the default weights) are those of the returned solution (NaN on failure);
    ``kick`` the plan's :class:`Kick` (none or volts; a failed optimised plan keeps
    ``OPTIMISE_KICK``), ``kick_voltage`` its U_p in V or None; ``ipopt_time_s`` is the
    solver's own wall time (CasADi's ``t_wall_total``, evaluations included),
    ``wall_time_s`` the whole call (NLP build if not cached, kick simulation, checks);
    ``iterations`` summed over solves. ``x_opt`` is the scaled decision vector
    [T_f / T_REF, sigma~, U_p / U_REF]; pass the result as ``x0`` to warm start (with
    ``warm_data``, its lifted primal-dual solution, when the problem shape matches).
    """

    success: bool
    status: str
    trajectory: Trajectory | None
    T_f: float
    cost: float
    kick: Kick
    ipopt_time_s: float
    wall_time_s: float
    iterations: int
    build_time_s: float = 0.0
    x_opt: np.ndarray | None = None
    n_sigma: int = 0
    info: dict = field(default_factory=dict)
    warm_data: dict | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        require_kick(self.kick)

    @property
    def kick_voltage(self) -> float | None:
        """U_p (V) of the plan's kick, None without one (``kick.voltage``)."""
        return self.kick.voltage


@dataclass(frozen=True)
class _Request:
    xi0: np.ndarray      # (3,) forward-time start
    xi_f: np.ndarray     # (3,) forward-time goal
    reverse: bool
    kick: Kick
    start_label: Any
    goal_label: Any
    x_kick: np.ndarray | None  # full post-kick state for a fixed kick


def _level(spec, p: ModelParams):
    """(label, xi) of a resting position: 'rest' or a height in m (refined to the equilibrium)."""
    if isinstance(spec, str):
        if spec != REST:
            raise ValueError(f"unknown position '{spec}', expected '{REST}' or a height in m")
        return REST, np.array([rest_state(p)[0], 0.0, 0.0])
    z = float(equilibrium_state(float(spec), p)[0])
    return float(spec), np.array([z, 0.0, 0.0])


def _request(act, forces, start, goal, kick: Kick, reverse) -> _Request:
    p = _model(act, forces)
    goal_label, xi_f = _level(goal, p)
    if goal_label == REST and isinstance(start, str) and start == REST:
        raise ValueError("start and goal are both the rest on the piezo")
    x_kick = None
    if isinstance(start, (str, int, float, np.floating)):
        start_label, xi0 = _level(start, p)
    else:
        start_label, xi0 = "state", np.asarray(start, dtype=float).reshape(3)
    if not kick.is_none:
        if start_label != REST or goal_label == REST:
            raise ValueError("a kick is only possible for an upward transition from rest")
        if kick.is_volts:
            U = kick.voltage
            if not KICK_U_MIN <= U <= act.piezo_U_max:
                raise ValueError(f"kick voltage {U} V outside [{KICK_U_MIN}, {act.piezo_U_max}] V")
            x_kick = post_kick_state(act, forces, U)
            xi0 = flat_state(x_kick, act, forces)
    if reverse == "auto":
        reverse = goal_label == REST and start_label != "state"
    if reverse and (not kick.is_none or abs(xi0[1]) + abs(xi0[2]) > 0):
        raise ValueError("the time-reversed problem needs a start at rest (zero z', z'')")
    return _Request(xi0, xi_f, bool(reverse), kick, start_label, goal_label, x_kick)


def _auto_nominal(req: _Request) -> str:
    moving = abs(req.xi0[1]) > 1e-9 or abs(req.xi0[2]) > 1e-9
    from_rest = req.start_label == REST and not req.reverse
    return "exp" if (not req.kick.is_none or moving or from_rest) else "poly"


def _warm_start(prob: _Problem, x0):
    """(condensed start vector or None, lifted warm-start data or None) from ``x0``.

    ``x0`` is a :class:`PlanResult` or a condensed vector. A result of the same
    problem shape also passes its lifted primal-dual solution (IPOPT warm start
    with multipliers); one with another n_sigma passes only T_f (and U_p).
    """
    if not isinstance(x0, PlanResult):
        x0 = np.asarray(x0, dtype=float).ravel()
        return (x0.copy() if x0.shape == (prob.nx,) else None), None
    if x0.x_opt is not None and len(x0.x_opt) == prob.nx:
        xc = np.asarray(x0.x_opt, dtype=float).copy()
    elif np.isfinite(x0.T_f):
        xc = np.r_[x0.T_f / T_REF, np.zeros(prob.nx - 2), 0.0]
    else:
        return None, None
    if prob.kick and x0.kick.is_volts:
        xc[-1] = x0.kick.voltage / U_REF
    wd = x0.warm_data
    same = wd is not None and wd["shape"] == prob.shape
    return xc, (wd if same else None)


def _cold_starts(prob: _Problem, pvec, lbx, ubx, lim, n_starts: int) -> list[np.ndarray]:
    """Start vectors for a cold solve: scan the nominal (sigma = 0) over T_f (and U_p).

    ``lim`` = (i_max, z_lo, z_hi). Starts: the best scanned point (feasible with the
    lowest J, else the least infeasible) with T_f scaled by the first ``n_starts``
    START_FACTORS (the NLP has several local minima, see the module doc).
    """
    i_max, z_lo, z_hi = lim
    Ts = np.geomspace(lbx[0], ubx[0], 28)
    Us = np.linspace(lbx[-1], ubx[-1], 9) if ubx[-1] > lbx[-1] else np.array([lbx[-1]])
    TT, UU = (a.ravel() for a in np.meshgrid(Ts, Us))
    X = np.zeros((prob.nx, TT.size))
    X[0], X[-1] = TT, UU
    J, imax, zmin, zmax = prob.scan(X, pvec)
    viol = (np.maximum(imax / i_max - 1, 0) + np.maximum(z_lo - zmin, 0) / 1e-3
            + np.maximum(zmax - z_hi, 0) / 1e-3)
    viol = np.where(np.isfinite(viol) & np.isfinite(J), viol, np.inf)
    score = np.where(viol > 0, 1e6 + viol, J)
    best = int(np.argmin(score))
    starts = []
    for fac in START_FACTORS[:max(1, n_starts)]:
        g = np.zeros(prob.nx)
        g[0], g[-1] = np.clip(TT[best] * fac, lbx[0], ubx[0]), UU[best]
        starts.append(g)
    return starts


def mirror_in_time(t, z, dz, ddz, v):
    """Time reversal of a sampled trajectory: s(t) = z(T - t).

    Arrays (N,) with v (N,) held over [t_k, t_k+1) (last entry unused). Returns the
    mirrored (t, z, dz, ddz, v): z and z'' keep their sign, z' and v = z''' flip.
    """
    t = np.asarray(t, dtype=float)
    v = np.asarray(v, dtype=float)
    v_m = np.append(-v[:-1][::-1], 0.0)
    return (t[-1] - t[::-1], np.asarray(z)[::-1].copy(), -np.asarray(dz)[::-1],
            np.asarray(ddz)[::-1].copy(), v_m)


def _fail(status, t_start, ipopt_t=0.0, iters=0, build=0.0, kick=NO_KICK, n_sigma=0, info=None):
    return PlanResult(False, status, None, math.nan, math.nan, kick, ipopt_t,
                      time.perf_counter() - t_start, iters, build, None, n_sigma, info or {})


def _solve(prob: _Problem, solver, pvec, guess_c, bounds_c, lim, warm=None):
    """One IPOPT run; returns (xc, f, status, iterations, seconds, lifted warm data).

    ``guess_c`` condensed start, ``bounds_c`` = (lbc, ubc) condensed bounds,
    ``lim`` = (i_max, z_lo, z_hi), ``warm`` lifted primal-dual data or None.
    The seconds are the wall time of the solver call (evaluations included).
    """
    i_max, z_lo, z_hi = lim
    lbx, ubx = prob.bounds(*bounds_c, z_lo, z_hi)
    lbg = np.r_[np.zeros(prob.n_dyn), np.full(prob.n_cur, -i_max)]
    ubg = np.r_[np.zeros(prob.n_dyn), np.full(prob.n_cur, i_max)]
    args = dict(p=pvec, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    if warm is not None:
        args.update(x0=np.clip(warm["x"], lbx, ubx), lam_x0=warm["lam_x"], lam_g0=warm["lam_g"])
    else:
        args["x0"] = np.clip(prob.lift(guess_c, pvec), lbx, ubx)
    t0 = time.perf_counter()
    try:
        sol = solver(**args)
    except RuntimeError as exc:
        st = solver.stats()
        return (None, math.nan, f"solver_error: {exc}", int(st.get("iter_count", 0)),
                time.perf_counter() - t0, None)
    dt = time.perf_counter() - t0
    st = solver.stats()
    xl = np.asarray(sol["x"]).ravel()
    data = {"shape": prob.shape, "x": xl, "lam_x": np.asarray(sol["lam_x"]).ravel(),
            "lam_g": np.asarray(sol["lam_g"]).ravel()}
    return (prob.condense(xl), float(sol["f"]), str(st["return_status"]),
            int(st.get("iter_count", 0)), dt, data)


def plan(act: MagneticActuator, forces: MagneticForces, start, goal, *, x0=None,
         kick: Kick = NO_KICK, n_sigma: int = 4, w1: float = 1.0,
         w2: float | None = None, max_wall_s: float = 10.0, max_iter: int = 300,
         n_starts: int = 3, T_min: float = 2e-3, T_max: float = 0.1, q_min: int = 80,
         current_frac: float = 1.0, nominal: str = "auto", reverse: bool | str = "auto",
         tol: float = 1e-8, lambda_law: Callable = paper_lambda,
         symbolic: str = SYMBOLIC) -> PlanResult:
    """Plan the transition ``start`` -> ``goal`` (eqs. 28-38).

    ``start``: "rest" (on the piezo), a levitation height in m (refined to the
    model's equilibrium, e.g. 2.5086e-3), or a flat state [z, z', z''] (m, m/s,
    m/s^2) to replan from. ``goal``: "rest" or a height in m. ``kick``: a :class:`Kick`,
    NO_KICK, ``Kick.volts(U_p)`` (U_p in [KICK_U_MIN, U_max] V) or OPTIMISE_KICK (a kick
    only for rest -> height); TypeError for anything else.
    ``n_sigma``: free sigma parameters s >= 0 (eq. 36). Weights: ``w1`` (1/s),
    ``w2`` (A^-2, default 1/i_max^2).

    Cold (``x0`` None): ``n_starts`` IPOPT runs from the best scanned nominal and
    scaled T_f, best converged one kept. Warm: one run from ``x0``, a previous
    :class:`PlanResult` or its ``x_opt``. Each IPOPT run stops at ``max_iter``
    iterations or ``max_wall_s`` wall/CPU seconds; no further start begins once
    ``max_wall_s`` has passed. ``T_min``/``T_max`` bound T_f (s); ``q_min`` sample
    intervals at least; ``nominal`` "auto" | "poly" | "exp"; ``reverse`` "auto"
    (time-reversed for goal "rest") | True | False.
    """
    t_start = time.perf_counter()
    if n_sigma < 0:
        raise ValueError("n_sigma must be >= 0")
    req = _request(act, forces, start, goal, require_kick(kick), reverse)
    nominal = _auto_nominal(req) if nominal == "auto" else nominal
    if nominal not in ("poly", "exp"):
        raise ValueError(f"unknown nominal '{nominal}'")
    i_max = current_frac * act.coil_u_max / act.coil_R
    w2 = 1.0 / (act.coil_u_max / act.coil_R) ** 2 if w2 is None else float(w2)
    ipopt = {"max_iter": int(max_iter), "max_wall_time": float(max_wall_s),
             "max_cpu_time": float(max_wall_s), "tol": float(tol)}
    optimise_kick = req.kick.is_optimise
    prob, build = _problem(act, forces, n_sigma, nominal, optimise_kick, q_min, lambda_law,
                           symbolic)
    xs, xe = (req.xi_f, req.xi0) if req.reverse else (req.xi0, req.xi_f)
    pvec = np.r_[xs, xe[0], -1.0 if req.reverse else 1.0, w1, w2]
    z_lo, z_hi = rest_state(_model(act, forces))[0], act.tube_cap - Z_CAP_MARGIN
    q = prob.lay.q
    U_lo, U_hi = (KICK_U_MIN, act.piezo_U_max) if optimise_kick else (0.0, 0.0)
    lbx = np.r_[T_min / T_REF, np.full(n_sigma, -np.inf), U_lo / U_REF]
    ubx = np.r_[T_max / T_REF, np.full(n_sigma, np.inf), U_hi / U_REF]
    warm_c, warm_l = (None, None) if x0 is None else _warm_start(prob, x0)
    solver, t_make = prob.solver(ipopt, warm=warm_l is not None)
    build += t_make
    starts = ([np.clip(warm_c, lbx, ubx)] if warm_c is not None else
              _cold_starts(prob, pvec, lbx, ubx, (i_max, z_lo, z_hi), n_starts))
    best, runs, t_ip, iters = None, [], 0.0, 0
    for k, guess in enumerate(starts):
        if k and time.perf_counter() - t_start - build > max_wall_s:
            break
        xo, f, status, it, tt, data = _solve(prob, solver, pvec, guess, (lbx, ubx),
                                             (i_max, z_lo, z_hi), warm_l)
        runs.append({"T0": float(guess[0] * T_REF), "status": status, "cost": f, "iterations": it})
        t_ip, iters = t_ip + tt, iters + it
        if status in OK_STATUSES and (best is None or f < best[1]):
            best = (xo, f, status, data)
    info = {"nominal": nominal, "reverse": req.reverse, "q": q, "runs": runs,
            "warm": warm_c is not None, "warm_multipliers": warm_l is not None}
    kick_used = req.kick   # none or volts; an optimised kick is resolved by _polish_kick
    if best is None:
        info["ipopt_status"] = runs[0]["status"]
        return _fail(runs[0]["status"], t_start, t_ip, iters, build, kick_used, n_sigma, info)
    xo, f, info["ipopt_status"], warm_data = best
    info["cost_nlp"] = f
    if optimise_kick:
        return _polish_kick(act, forces, start, goal, xo, f, info, t_start, t_ip, iters, build,
                            dict(n_sigma=n_sigma, w1=w1, w2=w2, max_wall_s=max_wall_s,
                                 max_iter=max_iter, T_min=T_min, T_max=T_max, q_min=q_min,
                                 current_frac=current_frac, nominal=nominal, reverse=reverse,
                                 tol=tol, lambda_law=lambda_law, symbolic=symbolic))
    res = _finish(prob, xo, pvec, req, act, forces, i_max, info, t_start, t_ip, iters, build,
                  kick_used, n_sigma, w1, w2)
    res.warm_data = warm_data if res.success else None
    return res


def _polish_kick(act, forces, start, goal, xo, f, info, t_start, t_ip, iters, build, kw):
    """Re-solve with U_p fixed at the optimum and the exactly simulated post-kick state."""
    U_opt = float(xo[-1] * U_REF)
    res = plan(act, forces, start, goal, x0=np.r_[xo[:-1], 0.0], kick=Kick.volts(U_opt), **kw)
    res.info.update(kick_optimised=True, U_opt_table=U_opt, cost_table=f, runs_table=info["runs"],
                    polish_iterations=res.iterations)
    res.ipopt_time_s += t_ip
    res.iterations += iters
    res.build_time_s += build
    res.wall_time_s = time.perf_counter() - t_start
    if res.trajectory is not None:
        res.trajectory.meta.update(kick_optimised=True, U_opt_table=U_opt, cost_table=f)
    return res


def _finish(prob, xo, pvec, req, act, forces, i_max, info, t_start, t_ip, iters, build,
            kick_used, n_sigma, w1, w2) -> PlanResult:
    """Build the Trajectory from the solution, mirror if reversed, check it on the spline model."""
    T, v, z, dz, ddz, I, J, _ = (np.asarray(a, dtype=float) for a in prob.out(xo, pvec))
    T, J = float(T.item()), float(J.item())
    z, dz, ddz = z.ravel(), dz.ravel(), ddz.ravel()
    t = T * np.arange(prob.lay.q + 1) / prob.lay.q
    v = np.append(v.ravel(), 0.0)
    if req.reverse:
        t, z, dz, ddz, v = mirror_in_time(t, z, dz, ddz, v)
        I = I[::-1]
    xi = np.c_[z, dz, ddz]
    i_pred = flat_currents(xi, forces, act)
    bc_err = float(max(np.max(np.abs(xi[0] - req.xi0) / [1e-3, 1.0, 1e3]),
                       np.max(np.abs(xi[-1] - req.xi_f) / [1e-3, 1.0, 1e3])))
    peak = float(np.max(np.abs(i_pred)))
    int_ii = float(T / prob.lay.q * np.sum(i_pred ** 2))
    info.update(bc_err_scaled=bc_err, i_peak_a=peak,
                i_rbf_spline_diff_a=float(np.max(np.abs(I - i_pred))))
    if peak > i_max * (1 + CURRENT_CHECK_TOL):
        return _fail(f"current_limit_violated_on_spline_model ({peak:.4g} A > {i_max:.4g} A)",
                     t_start, t_ip, iters, build, kick_used, n_sigma, info)
    if bc_err > 1e-6:
        return _fail(f"boundary_conditions_violated ({bc_err:.3g})", t_start, t_ip, iters, build,
                     kick_used, n_sigma, info)
    z_lo = rest_state(_model(act, forces))[0]
    if z.min() < z_lo - 1e-9 or z.max() > act.tube_cap - Z_CAP_MARGIN + 1e-9:
        return _fail(f"height_limit_violated ([{z.min():.4g}, {z.max():.4g}] m)", t_start, t_ip,
                     iters, build, kick_used, n_sigma, info)
    sigma = (xo[1:1 + n_sigma] * L_REF / T**3).tolist()
    meta = {"start": req.start_label, "goal": req.goal_label, "kick_voltage": kick_used.voltage,
            "t_kick": T_KICK if kick_used.is_volts else 0.0, "cost": J, "T_f": T,
            "int_iTi_A2s": int_ii, "cost_spline": w1 * T + w2 * int_ii, "n_sigma": n_sigma,
            "sigma_m_per_s3": sigma, "w1": w1, "w2": w2, "i_max_a": i_max,
            "status": info["ipopt_status"],
            "iterations": iters, "xi0": req.xi0.tolist(), "xi_f": req.xi_f.tolist(), **info}
    if req.x_kick is not None:
        meta["post_kick_state"] = req.x_kick.tolist()
    traj = Trajectory(t, z, dz, ddz, v, i_pred, meta)
    return PlanResult(True, info["ipopt_status"], traj, T, J, kick_used, t_ip,
                      time.perf_counter() - t_start, iters, build, xo, n_sigma, info)


def plan_polynomial(act, forces, start, goal, **kw) -> PlanResult:
    """Baseline: the time-optimised 5th-order polynomial (only T_f optimised, no sigma)."""
    return plan(act, forces, start, goal, n_sigma=0, nominal="poly", **kw)
