"""Equations of motion of the magnetic actuator, eqs. (1)-(13) of the first paper.

State (eq. 13), shape (n + 4,) for n solenoids::

    x = [z, z_dot, i_1 .. i_n, d, d_dot]     (m, m/s, A .. A, m, m/s)

Input, shape (n + 1,): ``u = [u_1 .. u_n, u_A]`` (coil volts, piezo volts).

* Coils, eqs. (1), (2), (17): L di/dt = u - R i - e, with the back-EMF
  e = f_em(z) z_dot when ``act.back_emf`` (not in eq. (1); with it the model
  conserves energy exactly), e = 0 otherwise.
* Proof mass, eq. (7): m z'' = F_pm(z) + i.f_em(z) + F_c - F_cap - c_f z' - m g.
* Piezo, eqs. (3), (6): M d'' = -M g - c_A d' - k_A d - F_c + (F_max/U_max) u_A.
* Contact, eqs. (10)-(12): penetration s = z - d (s < 0 means overlap),
  F_c = R_a(s) dR_p/ds' = R_a(s) (1 - tanh(r_d s'))/2 >= 0, pushing the proof
  mass up and the piezo down. The tube cap (not in the paper) acts the same way
  downward with s_cap = tube_cap - z, s_cap' = -z'.

No rclpy here; every function is pure.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import brentq

from kickcatch_ros.magnetic.params import MagneticActuator


@dataclass(frozen=True)
class ModelParams:
    """Actuator parameters plus force tables, with derived constants precomputed.

    ``forces`` is a :class:`kickcatch_ros.magnetic.forces.MagneticForces` (or
    an object with the same ``F_pm``, ``dF_pm``, ``f_em``, ``df_em``, ``U_pm``).
    """

    act: MagneticActuator
    forces: Any
    n: int = field(init=False)
    L: np.ndarray = field(init=False, repr=False)      # (n, n) H, eq. (17)
    L_inv: np.ndarray = field(init=False, repr=False)  # (n, n) 1/H
    R: np.ndarray = field(init=False, repr=False)      # (n, n) ohm
    A_i: np.ndarray = field(init=False, repr=False)    # (n, n) 1/s, -L^-1 R
    gain: float = field(init=False)                    # N/V, F_max/U_max of eq. (6)

    def __post_init__(self) -> None:
        a = self.act
        L, R = a.inductance_h, a.resistance_ohm
        L_inv = np.linalg.inv(L)
        for name, value in (("n", a.n_coils), ("L", L), ("L_inv", L_inv), ("R", R),
                            ("A_i", -L_inv @ R), ("gain", a.piezo_gain_n_per_v)):
            object.__setattr__(self, name, value)

    @property
    def nx(self) -> int:
        """State dimension n + 4."""
        return self.n + 4

    @property
    def i_d(self) -> int:
        """Index of the piezo deflection d in the state."""
        return self.n + 2


# ---------------------------------------------------------------- contact law
def activation(s: float, k_c: float, F_star: float) -> float:
    """R_a(s) of eq. (12), N; nonzero only for penetration s < 0 (m)."""
    if s >= 0.0:
        return 0.0
    if s > -2.0 * F_star / k_c:
        return k_c * k_c / (4.0 * F_star) * s * s
    return -k_c * s - F_star


def activation_slope(s: float, k_c: float, F_star: float) -> float:
    """dR_a/ds, N/m (<= 0)."""
    if s >= 0.0:
        return 0.0
    if s > -2.0 * F_star / k_c:
        return k_c * k_c / (2.0 * F_star) * s
    return -k_c


def activation_potential(s: float, k_c: float, F_star: float) -> float:
    """Integral of R_a from s to 0, J (the contact potential is half of it)."""
    if s >= 0.0:
        return 0.0
    s_star = -2.0 * F_star / k_c
    if s > s_star:
        return k_c * k_c * (-s) ** 3 / (12.0 * F_star)
    quad = 2.0 * F_star * F_star / (3.0 * k_c)
    return quad + 0.5 * k_c * (s * s - s_star * s_star) + F_star * (s - s_star)


def contact_force(s: float, s_dot: float, k_c: float, F_star: float, r_d: float) -> float:
    """F_c of eqs. (10)-(11), N: R_a(s) (1 - tanh(r_d s_dot)) / 2 >= 0."""
    ra = activation(s, k_c, F_star)
    return 0.0 if ra == 0.0 else 0.5 * ra * (1.0 - math.tanh(r_d * s_dot))


def _contacts(x: np.ndarray, p: ModelParams) -> tuple[float, float]:
    """(F_c at the piezo, F_cap at the tube cap), both >= 0, N."""
    a, j = p.act, p.i_d
    z, zd, d, dd = x[0], x[1], x[j], x[j + 1]
    fb = contact_force(z - d, zd - dd, a.k_c, a.F_star, a.r_d)
    fc = contact_force(a.tube_cap - z, -zd, a.k_c, a.F_star, a.r_d)
    return fb, fc


# ------------------------------------------------------------------ dynamics
def rhs(t: float, x: np.ndarray, u: np.ndarray, params: ModelParams) -> np.ndarray:
    """dx/dt of eqs. (1)-(13), shape (n + 4,); ``t`` unused (autonomous given u)."""
    p, a = params, params.act
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    n, j = p.n, p.i_d
    z, zd, i, d, dd = x[0], x[1], x[2:2 + n], x[j], x[j + 1]
    fem = np.asarray(p.forces.f_em(z), dtype=float)
    fb, fc = _contacts(x, p)
    emf = fem * zd if a.back_emf else 0.0
    xd = np.empty(p.nx)
    xd[0] = zd
    xd[1] = (float(p.forces.F_pm(z)) + float(i @ fem) + fb - fc - a.c_f * zd) / a.pm_mass - a.g
    xd[2:2 + n] = p.L_inv @ (u[:n] - p.R @ i - emf)
    xd[j] = dd
    xd[j + 1] = (-a.c_A * dd - a.k_A * d - fb + p.gain * u[n]) / a.M - a.g
    return xd


def jacobian(t: float, x: np.ndarray, u: np.ndarray, params: ModelParams) -> np.ndarray:
    """d rhs / dx, shape (n + 4, n + 4)."""
    p, a = params, params.act
    x = np.asarray(x, dtype=float)
    n, j, m = p.n, p.i_d, a.pm_mass
    z, zd, i, d, dd = x[0], x[1], x[2:2 + n], x[j], x[j + 1]
    fem = np.asarray(p.forces.f_em(z), dtype=float)
    dfem = np.asarray(p.forces.df_em(z), dtype=float)
    s, sd, sc = z - d, zd - dd, a.tube_cap - z
    gb = 0.5 * (1.0 - math.tanh(a.r_d * sd))
    gc = 0.5 * (1.0 - math.tanh(-a.r_d * zd))
    dgb = -0.5 * a.r_d * (1.0 - math.tanh(a.r_d * sd) ** 2)
    dgc = -0.5 * a.r_d * (1.0 - math.tanh(-a.r_d * zd) ** 2)
    kb = activation_slope(s, a.k_c, a.F_star) * gb          # dF_c/ds
    cb = activation(s, a.k_c, a.F_star) * dgb               # dF_c/ds_dot
    kc = activation_slope(sc, a.k_c, a.F_star) * gc         # dF_cap/ds_cap
    cc = activation(sc, a.k_c, a.F_star) * dgc              # dF_cap/ds_cap_dot
    J = np.zeros((p.nx, p.nx))
    J[0, 1] = 1.0
    J[1, 0] = (float(p.forces.dF_pm(z)) + float(i @ dfem) + kb + kc) / m
    J[1, 1] = (cb + cc - a.c_f) / m
    J[1, 2:2 + n] = fem / m
    J[1, j] = -kb / m
    J[1, j + 1] = -cb / m
    J[2:2 + n, 2:2 + n] = p.A_i
    if a.back_emf:
        J[2:2 + n, 0] = -p.L_inv @ (dfem * zd)
        J[2:2 + n, 1] = -p.L_inv @ fem
    J[j, j + 1] = 1.0
    J[j + 1, 0] = -kb / a.M
    J[j + 1, 1] = -cb / a.M
    J[j + 1, j] = (kb - a.k_A) / a.M
    J[j + 1, j + 1] = (cb - a.c_A) / a.M
    return J


# -------------------------------------------------------------------- energy
def energy(x: np.ndarray, params: ModelParams) -> float:
    """Stored energy, J: kinetic + gravity + U_pm + piezo + contact potential + i^T L i / 2.

    The contact potential is (1/2) * integral of R_a: the conservative half of
    F_c = R_a/2 - (R_a/2) tanh(r_d s'); the other half only dissipates.
    Gravity is measured from z = 0 and d = 0.
    """
    p, a = params, params.act
    x = np.asarray(x, dtype=float)
    n, j = p.n, p.i_d
    z, zd, i, d, dd = x[0], x[1], x[2:2 + n], x[j], x[j + 1]
    mass = 0.5 * a.pm_mass * zd * zd + a.pm_mass * a.g * z + float(p.forces.U_pm(z))
    piezo = 0.5 * a.M * dd * dd + 0.5 * a.k_A * d * d + a.M * a.g * d
    contact = 0.5 * (activation_potential(z - d, a.k_c, a.F_star)
                     + activation_potential(a.tube_cap - z, a.k_c, a.F_star))
    return mass + piezo + contact + 0.5 * float(i @ p.L @ i)


def power_input(x: np.ndarray, u: np.ndarray, params: ModelParams) -> float:
    """Power fed in by the drives, W: i^T u_coil + (F_max/U_max) u_A d_dot.

    dE/dt = power_input - losses (R i^2, c_f z'^2, c_A d'^2, contact damping);
    with ``back_emf`` False the coil force does unaccounted work, so the
    balance only holds with zero currents.
    """
    p = params
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    return float(x[2:2 + p.n] @ u[:p.n]) + p.gain * u[p.n] * x[p.i_d + 1]


# -------------------------------------------------------------- static states
def piezo_sag(contact_n: float, params: ModelParams) -> float:
    """Static piezo deflection d (m, < 0) under its own weight plus ``contact_n`` (N)."""
    a = params.act
    return -(a.M * a.g + contact_n) / a.k_A


def rest_state(params: ModelParams) -> np.ndarray:
    """Static equilibrium of the proof mass resting on the piezo, coils off, shape (n + 4,).

    Solves F_pm(z) + R_a(s)/2 - m g = 0 with z = s + d and the piezo balance
    k_A d = -M g - R_a(s)/2 (at rest dR_p/ds' = 1/2) for the penetration s < 0.
    Raises ValueError if the magnets alone would lift the mass off the piezo.
    """
    a, f = params.act, params.forces

    def resid(s: float) -> float:
        half = 0.5 * activation(s, a.k_c, a.F_star)
        return float(f.F_pm(s + piezo_sag(half, params))) + half - a.pm_mass * a.g

    if resid(0.0) >= 0.0:
        raise ValueError("the magnetic force alone lifts the proof mass off the piezo")
    lo = -4.0 * a.F_star / a.k_c
    while resid(lo) <= 0.0:
        lo *= 2.0
        if lo < -1e-3:
            raise ValueError("no contact equilibrium within 1 mm penetration")
    s = brentq(resid, lo, 0.0, xtol=1e-22, rtol=4 * np.finfo(float).eps, maxiter=200)
    d = piezo_sag(0.5 * activation(s, a.k_c, a.F_star), params)
    return _state(s + d, d, params)


def equilibrium_state(z_eq: float, params: ModelParams, refine: bool = True) -> np.ndarray:
    """Levitated rest at height ``z_eq`` (m): z_dot = 0, currents 0, piezo sagging alone.

    With ``refine`` Newton polishes ``z_eq`` onto the nearby root of F_pm - m g
    (so the design value 5.0e-3 becomes the model's 5.05e-3).
    """
    a, f = params.act, params.forces
    z = float(z_eq)
    if refine:
        for _ in range(50):
            step = (float(f.F_pm(z)) - a.pm_mass * a.g) / float(f.dF_pm(z))
            z -= step
            if abs(step) < 1e-15:
                break
        if not abs(z - z_eq) < 0.5e-3:
            raise ValueError(f"no equilibrium of F_pm - m g near z = {z_eq} m")
    return _state(z, piezo_sag(0.0, params), params)


def _state(z: float, d: float, params: ModelParams) -> np.ndarray:
    x = np.zeros(params.nx)
    x[0], x[params.i_d] = z, d
    return x
