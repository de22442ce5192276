"""Full sphere micromirror model: four beams + 6-DoF cut sphere (Section 3).

State x, shape (28,), SI units (:data:`LAYOUT`)::

    x[0:4]    z_k        beam suspension heights z_S,k, m (beams 1..4)
    x[4:8]    phi_k      beam angles, rad (tip up positive)
    x[8:11]   xi_S       sphere centre of gravity, inertial, m
    x[11:14]  psi        Cardan angles alpha, beta, gamma, rad (A1)
    x[14:18]  z_dot_k    m/s
    x[18:22]  phi_dot_k  rad/s
    x[22:25]  xi_dot_S   m/s
    x[25:28]  omega_S    angular velocity in the body frame, rad/s (eq. 16)

Input u, shape (4,): beam voltages V_k in V (eqs. 6-7).

:func:`rhs_numpy` writes the model the paper's way, generalised forces
Q = F dv/dq_dot (eqs. 28, 35-37, 50) from the overlap rates; the compiled
:func:`rhs` (:mod:`kickcatch_ros.sphere.compiled`) writes it with contact
forces and torques. They agree to rounding (tested). Integration:
:func:`kickcatch_ros.sphere.simulate.simulate`; symmetry of Fig. 7:
:func:`rotate_quarter`, :func:`rotate_inputs`.

Decisions beyond the parameter file (see also :mod:`contact`, :mod:`capacitance`):

* Euler's equation keeps the gyroscopic term: J omega_dot = Q_omega -
  d_omega omega - omega x (J omega); eq. (19) drops it (it does no work, so
  the energy balance is the same, but angular momentum needs it).
* Eq. (34) prints xi_dot_C = xi_dot_S - d_cog A [[0,1,0],[-1,0,0],[0,0,0]] omega;
  with xi_C = xi_S + A [0, 0, d_cog] (eq. 30) the sign is +. We differentiate (30).
* Eq. (42) names xi_S (centre of gravity) but says "to the full sphere
  centre"; the contact normal is taken towards xi_C.
* Beam-sphere friction acts only in contact: its Coulomb and Stribeck parts
  scale with F_BS, its viscous part is switched on by the contact (chi(s)).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import fsolve

from kickcatch_ros.sphere import beams, compiled
from kickcatch_ros.sphere.contact import (activation_potential, contact_force, friction_magnitude,
                                          viscous_activation)
from kickcatch_ros.sphere.kinematics import cardan_from_matrix, cardan_rates, rotation_matrix, skew
from kickcatch_ros.sphere.params import SphereActuator

N_BEAMS = 4
N_STATE = 28
Z, PHI, XI, PSI = slice(0, 4), slice(4, 8), slice(8, 11), slice(11, 14)
ZD, PHID, XID, OMEGA = slice(14, 18), slice(18, 22), slice(22, 25), slice(25, 28)
LAYOUT = {"z": Z, "phi": PHI, "xi": XI, "psi": PSI,
          "z_dot": ZD, "phi_dot": PHID, "xi_dot": XID, "omega": OMEGA}


def rhs(t: float, x: np.ndarray, u: np.ndarray, p: SphereActuator) -> np.ndarray:
    """x_dot (28,) of the compiled model at time t (s), state x (28,), voltages u (4,) V."""
    return compiled.rhs(t, x, u, p)


def rhs_numpy(t: float, x: np.ndarray, u: np.ndarray, p: SphereActuator) -> np.ndarray:
    """x_dot (28,), plain numpy, written after eqs. (14), (16)-(22), (25)-(51)."""
    x = np.asarray(x, float)
    z, phi, xi, psi = x[Z], x[PHI], x[XI], x[PSI]
    zd, phid, xid, om = x[ZD], x[PHID], x[XID], x[OMEGA]
    a = rotation_matrix(psi)
    j_body = p.inertia_body
    r_sc = np.array([0.0, 0.0, p.d_cog])
    xi_c = xi + a @ r_sc
    dxic_dom = -a @ skew(r_sc)                      # xi_C_dot = xi_S_dot + dxic_dom omega_S
    tips = beams.tip_position(z, phi, p)
    jt = beams.tip_jacobian(phi, p)
    v_tip = np.einsum("kij,kj->ki", jt, np.stack([zd, phid], axis=1))

    q_b = (beams.internal_forces(z, phi, zd, phid, p) + beams.electrostatic_forces(z, phi, u, p)
           + beams.ground_forces(z, phi, zd, phid, p))
    q_xi = np.zeros(3)
    q_om = np.zeros(3)
    for k in range(N_BEAMS):
        d = tips[k] - xi_c
        dist = math.sqrt(d @ d)
        s = dist - p.r                                # (32)
        if s >= 0.0:
            continue
        n = d / dist
        v = n @ (v_tip[k] - xid - dxic_dom @ om)      # (33)
        f_n = contact_force(s, v, p.k_c, p.C, p.r_d)
        q_b[k] += f_n * (n @ jt[k])                   # (28): F dv/dq_B
        q_xi += -f_n * n                              # (35), (37)
        q_om += -f_n * (n @ dxic_dom)                 # (36), (37)
        # friction (38)-(50), against the slip
        r_sp = a.T @ (tips[k] - xi)                   # (40)
        dxp_dom = -a @ skew(r_sp)                     # (38)
        v_r = xid + dxp_dom @ om - v_tip[k]           # (41)
        v_t = (np.eye(3) - np.outer(n, n)) @ v_r      # (43)-(44)
        w = math.sqrt(p.eps_abs + v_t @ v_t)          # (51)
        f_d = friction_magnitude(w, f_n, viscous_activation(s, p.s_visc), p.d_v, p.mu_c, p.v_c,
                                 p.mu_s, p.v_s)
        grad = v_t / w                                # d|v_t| / d v_r
        q_b[k] += -f_d * (grad @ -jt[k])
        q_xi += -f_d * grad
        q_om += -f_d * (grad @ dxp_dom)

    qdd = np.linalg.solve(beams.mass_matrix(phi, p), q_b[:, :, None])[:, :, 0]
    out = np.empty(N_STATE)
    out[Z], out[PHI], out[XI] = zd, phid, xid
    out[PSI] = cardan_rates(psi, om)
    out[ZD], out[PHID] = qdd[:, 0], qdd[:, 1]
    out[XID] = (q_xi - p.d_xi * xid) / p.m_S - np.array([0.0, 0.0, p.g])            # (21)-(22)
    out[OMEGA] = (q_om - p.d_omega * om - np.cross(om, j_body * om)) / j_body        # (19), (22)
    return out


def sphere_overlaps(x: np.ndarray, p: SphereActuator) -> np.ndarray:
    """s_S,k of eq. (32), m, shape (4,): beam tip distance outside the sphere surface."""
    tips = beams.tip_position(x[Z], x[PHI], p)
    xi_c = x[XI] + rotation_matrix(x[PSI]) @ np.array([0.0, 0.0, p.d_cog])
    return np.linalg.norm(tips - xi_c, axis=1) - p.r


def energy(x: np.ndarray, p: SphereActuator) -> float:
    """Total mechanical energy, J: beams (4)-(5), sphere (17)-(18), contact springs.

    The zero of gravity is z = 0; electrostatic co-energy is not included, so
    this is the storage function of the model with all voltages at zero.
    """
    x = np.asarray(x, float)
    e = beams.energy(x[Z], x[PHI], x[ZD], x[PHID], p) + beams.ground_potential(x[Z], x[PHI], p)
    om = x[OMEGA]
    e += 0.5 * p.m_S * x[XID] @ x[XID] + 0.5 * om @ (p.inertia_body * om) + p.m_S * p.g * x[XI][2]
    e += sum(activation_potential(s, p.k_c, p.C) for s in sphere_overlaps(x, p))
    return float(e)


def rest_state(p: SphereActuator) -> np.ndarray:
    """x (28,): the sphere at psi = 0 resting on the four beam tips, zero voltages.

    Solves the symmetric static balance for (z_k, phi_k, xi_z), all beams alike.
    """
    w_tip = p.m_S * p.g / N_BEAMS
    z_s, phi_s, xi_s = 1e-6, 1e-3, 1e-9                       # unknown scales

    def state(v):
        x = np.zeros(N_STATE)
        x[Z], x[PHI], x[XI][2] = v[0] * z_s, v[1] * phi_s, xi0 + v[2] * xi_s
        return x

    def residual(v):
        x = state(v)
        xd = rhs_numpy(0.0, x, np.zeros(N_BEAMS), p)
        m = beams.mass_matrix(x[PHI], p)[0]
        q = m @ xd[[ZD.start, PHID.start]]
        return [q[0] / (p.k_z * z_s), q[1] / (p.k_phi * phi_s), xd[XID.start + 2] / p.g]

    z0 = p.z0 - w_tip / p.k_z
    phi0 = -w_tip * p.L_B / p.k_phi
    tip = beams.tip_position(np.full(N_BEAMS, z0), np.full(N_BEAMS, phi0), p)[0]
    rho = math.hypot(tip[0], tip[1])
    s0 = -math.sqrt(8.0 * p.C * w_tip) / p.k_c
    xi0 = tip[2] + math.sqrt((p.r + s0) ** 2 - rho ** 2) - p.d_cog
    sol, info, ok, msg = fsolve(residual, [z0 / z_s, phi0 / phi_s, 0.0], full_output=True, xtol=1e-12)
    if ok != 1 or np.max(np.abs(info["fvec"])) > 1e-8:
        raise RuntimeError(f"rest state not found: {msg}")
    return state(sol)


def rotate_quarter(x: np.ndarray, turns: int = 1) -> np.ndarray:
    """State x (28,) turned by ``turns`` x (-90 deg) about the vertical axis (Fig. 7).

    A clockwise quarter turn seen from above carries beam k onto beam k+1
    (Fig. 2b numbering), so beam states shift by one; the sphere's position
    and velocity rotate, its attitude becomes R _I A_S, and its body-frame
    angular velocity is unchanged. Pair with :func:`rotate_inputs`.
    """
    x = np.asarray(x, float)
    turns %= 4
    th = -0.5 * math.pi * turns
    rot = np.array([[math.cos(th), -math.sin(th), 0.0], [math.sin(th), math.cos(th), 0.0],
                    [0.0, 0.0, 1.0]])
    out = x.copy()
    for sl in (Z, PHI, ZD, PHID):
        out[sl] = np.roll(x[sl], turns)
    out[XI], out[XID] = rot @ x[XI], rot @ x[XID]
    out[PSI] = cardan_from_matrix(rot @ rotation_matrix(x[PSI]))
    return out


def rotate_inputs(u: np.ndarray, turns: int = 1) -> np.ndarray:
    """Beam voltages (4,) matching :func:`rotate_quarter`: u'[k + turns] = u[k]."""
    return np.roll(np.asarray(u, float), turns % 4)
