"""Sphere kinematics and mass geometry (Section 3.2, Appendix A.1-A.2).

Cardan angles psi = (alpha, beta, gamma), rad: the body frame is the inertial
frame turned about x by alpha, then the new y by beta, then the new z by gamma,
so ``_I A_S = R_x(alpha) R_y(beta) R_z(gamma)`` (A1). Body z is the axis of the
flat face (the mirror), which points up at psi = 0; the full-sphere centre sits
``d_cog`` above the centre of gravity along body z (eq. 30).

Eq. (20) as printed adds a T * omega_dot term; the kinematic relation is
psi_dot = T^-1 omega_S, which is what :func:`cardan_rates` returns.
"""
from __future__ import annotations

import math

import numpy as np


def rotation_matrix(psi: np.ndarray) -> np.ndarray:
    """``_I A_S`` of (A1): body -> inertial, shape (3, 3), for psi (3,) in rad."""
    sa, ca = math.sin(psi[0]), math.cos(psi[0])
    sb, cb = math.sin(psi[1]), math.cos(psi[1])
    sg, cg = math.sin(psi[2]), math.cos(psi[2])
    return np.array([
        [cb * cg, -cb * sg, sb],
        [ca * sg + cg * sa * sb, ca * cg - sa * sb * sg, -cb * sa],
        [sa * sg - ca * cg * sb, cg * sa + ca * sb * sg, ca * cb],
    ])


def omega_from_rates(psi: np.ndarray) -> np.ndarray:
    """``_omega T_psi_dot`` of (A2): omega_S = T psi_dot, shape (3, 3)."""
    sb, cb = math.sin(psi[1]), math.cos(psi[1])
    sg, cg = math.sin(psi[2]), math.cos(psi[2])
    return np.array([[cb * cg, sg, 0.0], [-cb * sg, cg, 0.0], [sb, 0.0, 1.0]])


def cardan_rates(psi: np.ndarray, omega_s: np.ndarray) -> np.ndarray:
    """psi_dot (3,) rad/s from body angular velocity omega_S (3,) rad/s: T^-1 omega_S (eq. 16).

    Singular at beta = +-90 deg (gimbal lock), far outside the 40 deg workspace.
    """
    sb, cb = math.sin(psi[1]), math.cos(psi[1])
    sg, cg = math.sin(psi[2]), math.cos(psi[2])
    ad = (cg * omega_s[0] - sg * omega_s[1]) / cb
    return np.array([ad, sg * omega_s[0] + cg * omega_s[1], omega_s[2] - sb * ad])


def cardan_from_matrix(a: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_matrix` for |beta| < 90 deg: psi (3,) in rad."""
    beta = math.asin(max(-1.0, min(1.0, a[0, 2])))
    return np.array([math.atan2(-a[1, 2], a[2, 2]), beta, math.atan2(-a[0, 1], a[0, 0])])


def surface_normal_xy(psi: np.ndarray) -> np.ndarray:
    """x_sn, y_sn of eq. (53): horizontal components of the mirror normal, shape (2,)."""
    return np.array([math.sin(psi[1]), -math.cos(psi[1]) * math.sin(psi[0])])


def cut_sphere_volume(r: float, cut: float) -> float:
    """Volume (m^3) of a sphere of radius r (m) with the cap of half-angle cut/2 removed."""
    h = r * (1.0 - math.cos(0.5 * cut))
    return 4.0 / 3.0 * math.pi * r ** 3 - math.pi * h * h * (3.0 * r - h) / 3.0


def cut_sphere_cog_offset(r: float, cut: float) -> float:
    """d_cog (m): distance from the full-sphere centre down to the centre of gravity."""
    h = r * (1.0 - math.cos(0.5 * cut))
    v_cap = math.pi * h * h * (3.0 * r - h) / 3.0
    z_cap = 3.0 * (2.0 * r - h) ** 2 / (4.0 * (3.0 * r - h))
    return v_cap * z_cap / cut_sphere_volume(r, cut)


def cut_sphere_theta(r: float, cut: float) -> np.ndarray:
    """Theta_xx, Theta_yy, Theta_zz of (A5)-(A6) in m^5 (inertia about the centre / density)."""
    c2, c4 = math.cos(0.5 * cut), math.cos(0.25 * cut)
    t_xx = r ** 5 * math.pi / 60.0 * (c2 + 1.0) ** 2 * (16.0 - 9.0 * c2 ** 3 + 18.0 * c2 ** 2 - 17.0 * c2)
    t_zz = 8.0 / 15.0 * r ** 5 * math.pi * c4 ** 6 * (10.0 + 6.0 * c4 ** 4 - 15.0 * c4 ** 2)
    return np.array([t_xx, t_xx, t_zz])


def cut_sphere_inertia(r: float, cut: float, mass: float, d_cog: float) -> np.ndarray:
    """Diagonal of _S J_S (A7) about the centre of gravity, kg m^2, shape (3,).

    The density is mass / volume of the cut sphere (Table A1's m_S and r give
    7850 kg/m^3, steel).
    """
    rho = mass / cut_sphere_volume(r, cut)
    return rho * cut_sphere_theta(r, cut) - mass * d_cog ** 2 * np.array([1.0, 1.0, 0.0])


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: skew(v) @ w == cross(v, w), as R_SP of eq. (39)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
