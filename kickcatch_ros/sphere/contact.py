"""Contact and friction laws (Section 3.3, eqs. 23-51), scalar, compiled.

Every contact (beam rear and front on the ground plate, eqs. 23-24; beam tip
in the sphere, eq. 32) has an overlap s (m, negative = penetration) and its
rate v = s_dot (m/s). Its force along the contact normal is eq. (25)

    F = R_a(s) dR_p/dv = R_a(s) (1 - tanh(r_d v)) / 2      (26)-(27)

so the static force is R_a/2 (potential :func:`activation_potential`), and
the remainder -R_a tanh(r_d v)/2 always opposes v: impacts only dissipate.

Friction at a beam tip (eqs. 45-51), with the smoothed slip speed
w = sqrt(eps + |v_t|^2) of (51), acts against the slip with magnitude

    F^D(w) = chi(s) d_v w + mu_c F tanh(w/v_c)
             + (mu_s - mu_c tanh(v_s/v_c)) F (w/v_s) exp(0.5 - 0.5 (w/v_s)^2)

Decisions (the paper's Table A1 signs and eq. 48 are not dissipative as
printed, see ``params/sphere_actuator.yaml``): coefficients are magnitudes
and the force opposes the slip; eq. (48)'s ``d_v v_s`` amplitude term is
dropped (:func:`friction_eq48_as_printed` keeps it, for comparison); the
viscous part, which does not scale with F, is switched on by the contact with
chi(s), a C1 smoothstep from 0 at s = 0 to 1 at s = -s_visc.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def activation(s: float, k_c: float, c: float) -> float:
    """R_a of eq. (26), N: 0 apart, quadratic up to C, then linear with stiffness k_c."""
    if s >= 0.0:
        return 0.0
    if s > -2.0 * c / k_c:
        return k_c * k_c * s * s / (4.0 * c)
    return -k_c * s - c


@njit(cache=True)
def activation_potential(s: float, k_c: float, c: float) -> float:
    """Energy (J) stored in a contact: integral of R_a/2 from s to 0 (static part of eq. 25)."""
    if s >= 0.0:
        return 0.0
    s_star = -2.0 * c / k_c
    if s > s_star:
        return -k_c * k_c * s * s * s / (24.0 * c)
    u_star = c * c / (3.0 * k_c)
    return u_star + (-0.25 * k_c * s_star * s_star - 0.5 * c * s_star) + (0.25 * k_c * s * s + 0.5 * c * s)


@njit(cache=True)
def power_slope(v: float, r_d: float) -> float:
    """dR_p/dv of eq. (27): 1 when closing fast, 1/2 at rest, 0 when opening fast."""
    return 0.5 * (1.0 - math.tanh(r_d * v))


@njit(cache=True)
def contact_force(s: float, v: float, k_c: float, c: float, r_d: float) -> float:
    """F_* of eq. (25), N, >= 0, pushing the overlap open."""
    if s >= 0.0:
        return 0.0
    return activation(s, k_c, c) * power_slope(v, r_d)


@njit(cache=True)
def viscous_activation(s: float, s_visc: float) -> float:
    """chi(s): 0 out of contact, C1 smoothstep to 1 at penetration s_visc (not in the paper)."""
    if s >= 0.0:
        return 0.0
    x = -s / s_visc
    if x >= 1.0:
        return 1.0
    return x * x * (3.0 - 2.0 * x)


@njit(cache=True)
def stribeck_weight(w: float, v_s: float) -> float:
    """(w/v_s) exp(0.5 - 0.5 (w/v_s)^2): slope of eq. (48) in w, peak 1 at w = v_s."""
    x = w / v_s
    return x * math.exp(0.5 - 0.5 * x * x)


@njit(cache=True)
def friction_magnitude(w: float, f_n: float, chi: float, d_v: float, mu_c: float, v_c: float,
                       mu_s: float, v_s: float) -> float:
    """F^D of eq. (49), N, >= 0, at smoothed slip speed w (m/s) and normal force f_n (N)."""
    stribeck = (mu_s - mu_c * math.tanh(v_s / v_c)) * f_n * stribeck_weight(w, v_s)
    return chi * d_v * w + mu_c * f_n * math.tanh(w / v_c) + stribeck


def friction_eq48_as_printed(w: float, f_n: float, d_v: float, mu_c: float, v_c: float,
                             mu_s: float, v_s: float) -> float:
    """F^D with eq. (48) as printed (its d_v v_s amplitude term kept), magnitudes as above.

    Negative (pushing along the slip) at small w when f_n < about 0.01 N with
    Table A1 values; kept only to show why the model drops the term.
    """
    return (d_v * w + mu_c * f_n * math.tanh(w / v_c)
            - (d_v * v_s - (mu_s - mu_c * math.tanh(v_s / v_c)) * f_n) * stribeck_weight(w, v_s))


def friction_is_dissipative(mu_c: float, v_c: float, mu_s: float, v_s: float) -> bool:
    """True if the normal-force part of F^D is >= 0 for every slip speed (d_v >= 0 assumed)."""
    w = np.concatenate([np.geomspace(1e-6, 1.0, 400) * min(v_c, v_s),
                        np.linspace(0.0, 30.0, 3000)[1:] * max(v_c, v_s)])
    g = mu_c * np.tanh(w / v_c) + (mu_s - mu_c * math.tanh(v_s / v_c)) * (w / v_s) * np.exp(
        0.5 - 0.5 * (w / v_s) ** 2)
    return bool(np.all(g >= 0.0)) and mu_c >= 0.0
