"""Electrostatic beam actuators (Section 3.1, eqs. 2-15; ground contact 23-29).

Each beam k has the generalised coordinates q_B,k = [z_k, phi_k]: z_k is
the height of its suspension (rear end) in m, phi_k its angle in rad (tip up
positive). Arrays here hold all four beams: z, phi, z_dot, phi_dot of shape
(4,). The beam is rigid; its tip (eq. 31) is

    xi_T = (L_B cos(phi) - L_B - d_B/2) e_k + (z + L_B sin(phi)) e_z,

with e_k = (cos delta_k, sin delta_k, 0) pointing from the suspension to the
centre. Dynamics (14)-(15) as printed: centre of gravity at a = 0.5 L_cog
(``cog_lever_fraction``), J_B about it, linear springs k_z, k_phi around
(z_0, 0), damping (13) on the velocities.

Ground plate contacts (23)-(24): the rear end (s_R = z - z_G - d_Iso) and the
beam line above the front edge of the plate (s_F = s_R + L_G tan(phi)); the
virtual insulation layer d_Iso keeps the electrode gap >= 1.5 um.
"""
from __future__ import annotations

import numpy as np

from kickcatch_ros.sphere import capacitance
from kickcatch_ros.sphere.contact import activation_potential, contact_force
from kickcatch_ros.sphere.params import SphereActuator


def directions(p: SphereActuator) -> np.ndarray:
    """e_k (4, 3): unit vectors from each suspension towards the centre."""
    d = np.asarray(p.delta)
    return np.stack([np.cos(d), np.sin(d), np.zeros_like(d)], axis=1)


def tip_position(z: np.ndarray, phi: np.ndarray, p: SphereActuator) -> np.ndarray:
    """xi_T,k of eq. (31), m, shape (4, 3)."""
    e = directions(p)
    out = (p.L_B * np.cos(phi) - p.L_B - 0.5 * p.d_B)[:, None] * e
    out[:, 2] = z + p.L_B * np.sin(phi)
    return out


def tip_jacobian(phi: np.ndarray, p: SphereActuator) -> np.ndarray:
    """d xi_T / d q_B (4, 3, 2): columns for z and phi, m and m/rad."""
    e = directions(p)
    jac = np.zeros((len(phi), 3, 2))
    jac[:, 2, 0] = 1.0
    jac[:, :, 1] = -p.L_B * np.sin(phi)[:, None] * e
    jac[:, 2, 1] = p.L_B * np.cos(phi)
    return jac


def mass_matrix(phi: np.ndarray, p: SphereActuator) -> np.ndarray:
    """M_B,k of eq. (15), shape (4, 2, 2), kg, kg m, kg m^2."""
    a = p.a_cog
    m = np.empty((len(phi), 2, 2))
    m[:, 0, 0] = p.m_B
    m[:, 0, 1] = m[:, 1, 0] = p.m_B * a * np.cos(phi)
    m[:, 1, 1] = p.J_B + p.m_B * a * a
    return m


def internal_forces(z, phi, zd, phid, p: SphereActuator) -> np.ndarray:
    """Velocity, gravity, spring and damping terms of eq. (14), shape (4, 2), N and N m."""
    a = p.a_cog
    fz = p.m_B * a * np.sin(phi) * phid ** 2 - p.m_B * p.g - p.k_z * (z - p.z0) - p.d_Bz * zd
    fphi = -p.m_B * p.g * a * np.cos(phi) - p.k_phi * phi - p.d_Bphi * phid
    return np.stack([fz, fphi], axis=1)


def electrostatic_forces(z, phi, u, p: SphereActuator) -> np.ndarray:
    """Q_ES,k = +0.5 V_k^2 [dC/dz, dC/dphi] (eqs. 6-7, attracting sign), shape (4, 2)."""
    _, dz, dphi = capacitance.rbf(z, phi, p)
    v2 = 0.5 * np.asarray(u, float) ** 2
    return np.stack([v2 * dz, v2 * dphi], axis=1)


def ground_overlaps(z, phi, p: SphereActuator) -> tuple[np.ndarray, np.ndarray]:
    """(s_R, s_F) of eqs. (23)-(24), m, each shape (4,)."""
    s_r = z - (p.z_G + p.d_iso)
    return s_r, s_r + p.L_G * np.tan(phi)


def ground_forces(z, phi, zd, phid, p: SphereActuator) -> np.ndarray:
    """Q_BG,k of eqs. (25)-(29), shape (4, 2): rear and front contacts with the ground plate."""
    s_r, s_f = ground_overlaps(z, phi, p)
    dsf_dphi = p.L_G / np.cos(phi) ** 2
    out = np.zeros((len(z), 2))
    for k in range(len(z)):
        f_r = contact_force(s_r[k], zd[k], p.k_c, p.C, p.r_d)
        f_f = contact_force(s_f[k], zd[k] + dsf_dphi[k] * phid[k], p.k_c, p.C, p.r_d)
        out[k] = (f_r + f_f, f_f * dsf_dphi[k])
    return out


def ground_potential(z, phi, p: SphereActuator) -> float:
    """Energy stored in the eight ground contacts, J."""
    s_r, s_f = ground_overlaps(z, phi, p)
    return float(sum(activation_potential(s, p.k_c, p.C) for s in np.concatenate([s_r, s_f])))


def energy(z, phi, zd, phid, p: SphereActuator) -> float:
    """Kinetic (4) + gravity and spring (5) energy of all beams, J (contacts excluded)."""
    m = mass_matrix(phi, p)
    qd = np.stack([zd, phid], axis=1)
    kin = 0.5 * np.einsum("ki,kij,kj->", qd, m, qd)
    pot = p.m_B * p.g * (z + p.a_cog * np.sin(phi)) + 0.5 * p.k_z * (z - p.z0) ** 2 + 0.5 * p.k_phi * phi ** 2
    return float(kin + pot.sum())
