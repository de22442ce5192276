"""Compiled right-hand side and Jacobian of the sphere model (numba).

Same model as :func:`kickcatch_ros.sphere.model.rhs_numpy` (state layout
there), written with contact forces and torques instead of generalised-force
Jacobians: the beam-tip force f acts on the beam through d xi_T/d q_B and on
the sphere as -f at the tip, torque r_SP x (-f) about the centre of gravity.

The Jacobian is a forward difference of the compiled rhs (28 extra calls,
~0.1 ms): steps are 1.5e-8 of max(|x_j|, typical_j), far below the nm
penetrations and the 1 um/s slip regularisation, so contact stiffnesses and
friction slopes are resolved. ``cache=True``: the first call in a fresh
checkout compiles for ~10-20 s. numba's cache does not notice edits to the
njit functions imported from :mod:`contact` and :mod:`capacitance`; after
changing those, delete ``kickcatch_ros/sphere/__pycache__``.

Cost on this 2-core machine: 0.6 us per rhs call with all voltages zero,
3.5 us with four beams energised (one 11 x 11 window of the RBF network each).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from kickcatch_ros.sphere.capacitance import rbf_eval, rbf_weights
from kickcatch_ros.sphere.contact import contact_force, friction_magnitude, viscous_activation
from kickcatch_ros.sphere.params import SphereActuator

_NAMES = ("g", "z0", "d_B", "L_B", "m_B", "J_B", "a", "k_z", "k_phi", "d_Bz", "d_Bphi", "z_G", "L_G",
          "d_iso", "r", "m_S", "d_cog", "d_omega", "d_xi", "Jx", "Jy", "Jz", "k_c", "C", "r_d", "d_v",
          "mu_c", "v_c", "mu_s", "v_s", "eps", "s_visc", "cz0", "dcz", "sz", "cp0", "dcp", "sp",
          "cd0", "cd1", "cd2", "cd3", "sd0", "sd1", "sd2", "sd3")
(G, Z0, DB, LB, MB, JB, ACOG, KZ, KPHI, DBZ, DBPHI, ZG, LG, DISO, R, MS, DCOG, DOM, DXI, JX, JY, JZ,
 KC, CC, RD, DV, MUC, VC, MUS, VS, EPS, SVISC, CZ0, DCZ, SZ, CP0, DCP, SP, CD0, _, _, _, SD0,
 _, _, _) = range(len(_NAMES))

# typical magnitudes for the difference steps: z, phi, xi, psi, then their rates
_TYPICAL = np.array([1e-6] * 4 + [1e-3] * 4 + [1e-5] * 3 + [1e-3] * 3
                    + [1e-3] * 4 + [1.0] * 4 + [1e-3] * 3 + [1.0] * 3)


@lru_cache(maxsize=8)
def pack(p: SphereActuator) -> tuple[np.ndarray, np.ndarray]:
    """(constants (46,), RBF weights (n_z, n_phi)) for the kernels."""
    cz, cp = p.rbf_centres
    jb = p.inertia_body
    vals = dict(g=p.g, z0=p.z0, d_B=p.d_B, L_B=p.L_B, m_B=p.m_B, J_B=p.J_B, a=p.a_cog, k_z=p.k_z,
                k_phi=p.k_phi, d_Bz=p.d_Bz, d_Bphi=p.d_Bphi, z_G=p.z_G, L_G=p.L_G, d_iso=p.d_iso,
                r=p.r, m_S=p.m_S, d_cog=p.d_cog, d_omega=p.d_omega, d_xi=p.d_xi, Jx=jb[0], Jy=jb[1],
                Jz=jb[2], k_c=p.k_c, C=p.C, r_d=p.r_d, d_v=p.d_v, mu_c=p.mu_c, v_c=p.v_c,
                mu_s=p.mu_s, v_s=p.v_s, eps=p.eps_abs, s_visc=p.s_visc, cz0=cz[0], dcz=cz[1] - cz[0],
                sz=p.sigma_z, cp0=cp[0], dcp=cp[1] - cp[0], sp=p.sigma_phi)
    for k in range(4):
        vals[f"cd{k}"], vals[f"sd{k}"] = math.cos(p.delta[k]), math.sin(p.delta[k])
    c = np.array([vals[n] for n in _NAMES])
    c.flags.writeable = False
    w = np.ascontiguousarray(rbf_weights(p))
    w.flags.writeable = False
    return c, w


@njit(cache=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True)
def rhs_kernel(x, u, c, w, out):
    """Write x_dot (28,) into out for state x (28,), voltages u (4,) V. Scalar code, no allocation."""
    sa, ca = math.sin(x[11]), math.cos(x[11])
    sb, cb = math.sin(x[12]), math.cos(x[12])
    sg, cg = math.sin(x[13]), math.cos(x[13])
    # _I A_S of (A1), row-major a_ij
    a00, a01, a02 = cb * cg, -cb * sg, sb
    a10, a11, a12 = ca * sg + cg * sa * sb, ca * cg - sa * sb * sg, -cb * sa
    a20, a21, a22 = sa * sg - ca * cg * sb, cg * sa + ca * sb * sg, ca * cb
    wbx, wby, wbz = x[25], x[26], x[27]                  # omega_S, body frame
    wx = a00 * wbx + a01 * wby + a02 * wbz               # inertial omega
    wy = a10 * wbx + a11 * wby + a12 * wbz
    wz = a20 * wbx + a21 * wby + a22 * wbz
    xs, ys, zs = x[8], x[9], x[10]
    vxs, vys, vzs = x[22], x[23], x[24]
    dc = c[DCOG]
    rcx, rcy, rcz = dc * a02, dc * a12, dc * a22         # r_SC, eq. (30)
    xcx, xcy, xcz = xs + rcx, ys + rcy, zs + rcz
    t0, t1, t2 = _cross(wx, wy, wz, rcx, rcy, rcz)
    vcx, vcy, vcz = vxs + t0, vys + t1, vzs + t2          # xi_C_dot
    fx = fy = fz = 0.0                                   # force on the sphere, inertial
    tx = ty = tz = 0.0                                   # torque about the centre of gravity, inertial
    lb = c[LB]
    for k in range(4):
        z, ph, zd, phd = x[k], x[4 + k], x[14 + k], x[18 + k]
        cph, sph = math.cos(ph), math.sin(ph)
        ex, ey = c[CD0 + k], c[SD0 + k]
        hor = lb * cph - lb - 0.5 * c[DB]
        px, py, pz = hor * ex, hor * ey, z + lb * sph     # tip, eq. (31)
        jx, jy, jz = -lb * sph * ex, -lb * sph * ey, lb * cph   # d tip / d phi
        vtx, vty, vtz = jx * phd, jy * phd, zd + jz * phd
        # beam internal terms of (14)
        qz = c[MB] * c[ACOG] * sph * phd * phd - c[MB] * c[G] - c[KZ] * (z - c[Z0]) - c[DBZ] * zd
        qp = -c[MB] * c[G] * c[ACOG] * cph - c[KPHI] * ph - c[DBPHI] * phd
        if u[k] != 0.0:                                  # (6)-(7), attracting
            _, cdz, cdp = rbf_eval(z, ph, c[CZ0], c[DCZ], c[SZ], c[CP0], c[DCP], c[SP], w)
            v2 = 0.5 * u[k] * u[k]
            qz += v2 * cdz
            qp += v2 * cdp
        # ground plate, rear and front (23)-(29)
        s_r = z - (c[ZG] + c[DISO])
        f_r = contact_force(s_r, zd, c[KC], c[CC], c[RD])
        dsf = c[LG] / (cph * cph)
        f_f = contact_force(s_r + c[LG] * sph / cph, zd + dsf * phd, c[KC], c[CC], c[RD])
        qz += f_r + f_f
        qp += f_f * dsf
        # beam tip in the sphere (30)-(51)
        dx, dy, dz = px - xcx, py - xcy, pz - xcz
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        s = dist - c[R]
        if s < 0.0:
            nx, ny, nz = dx / dist, dy / dist, dz / dist
            v_n = nx * (vtx - vcx) + ny * (vty - vcy) + nz * (vtz - vcz)
            f_n = contact_force(s, v_n, c[KC], c[CC], c[RD])
            rx, ry, rz = px - xs, py - ys, pz - zs       # r_SP, inertial
            t0, t1, t2 = _cross(wx, wy, wz, rx, ry, rz)
            vrx, vry, vrz = vxs + t0 - vtx, vys + t1 - vty, vzs + t2 - vtz   # (41)
            vr_n = vrx * nx + vry * ny + vrz * nz
            utx, uty, utz = vrx - vr_n * nx, vry - vr_n * ny, vrz - vr_n * nz
            wv = math.sqrt(c[EPS] + utx * utx + uty * uty + utz * utz)      # (51)
            f_d = friction_magnitude(wv, f_n, viscous_activation(s, c[SVISC]), c[DV], c[MUC],
                                     c[VC], c[MUS], c[VS]) / wv
            # force on the tip; the sphere gets the opposite at the tip
            gx, gy, gz = f_n * nx + f_d * utx, f_n * ny + f_d * uty, f_n * nz + f_d * utz
            fx -= gx
            fy -= gy
            fz -= gz
            t0, t1, t2 = _cross(rx, ry, rz, gx, gy, gz)
            tx -= t0
            ty -= t1
            tz -= t2
            qz += gz
            qp += gx * jx + gy * jy + gz * jz
        # M_B qdd = Q, eq. (15)
        m12 = c[MB] * c[ACOG] * cph
        m22 = c[JB] + c[MB] * c[ACOG] * c[ACOG]
        det = c[MB] * m22 - m12 * m12
        out[k] = zd
        out[4 + k] = phd
        out[14 + k] = (m22 * qz - m12 * qp) / det
        out[18 + k] = (c[MB] * qp - m12 * qz) / det
    out[8] = vxs
    out[9] = vys
    out[10] = vzs
    ad = (cg * wbx - sg * wby) / cb                      # psi_dot = T^-1 omega_S (A2)
    out[11] = ad
    out[12] = sg * wbx + cg * wby
    out[13] = wbz - sb * ad
    out[22] = (fx - c[DXI] * vxs) / c[MS]
    out[23] = (fy - c[DXI] * vys) / c[MS]
    out[24] = (fz - c[DXI] * vzs) / c[MS] - c[G]
    tbx = a00 * tx + a10 * ty + a20 * tz                 # body frame: A^T torque
    tby = a01 * tx + a11 * ty + a21 * tz
    tbz = a02 * tx + a12 * ty + a22 * tz
    jbx, jby, jbz = c[JX], c[JY], c[JZ]
    out[25] = (tbx - c[DOM] * wbx - (jbz - jby) * wby * wbz) / jbx
    out[26] = (tby - c[DOM] * wby - (jbx - jbz) * wbz * wbx) / jby
    out[27] = (tbz - c[DOM] * wbz - (jby - jbx) * wbx * wby) / jbz


@njit(cache=True)
def jac_kernel(x, u, c, w, f0, out):
    """Forward-difference Jacobian d x_dot / d x (28, 28) into out; f0 = rhs at x."""
    xp = x.copy()
    f1 = np.empty_like(f0)
    for j in range(x.size):
        h = 1.5e-8 * max(abs(x[j]), _TYPICAL[j])
        xp[j] = x[j] + h
        h = xp[j] - x[j]
        rhs_kernel(xp, u, c, w, f1)
        for i in range(x.size):
            out[i, j] = (f1[i] - f0[i]) / h
        xp[j] = x[j]


def rhs(t: float, x: np.ndarray, u: np.ndarray, p: SphereActuator) -> np.ndarray:
    """x_dot (28,) at state x (28,), voltages u (4,) V; t is unused (autonomous)."""
    c, w = pack(p)
    out = np.empty(28)
    rhs_kernel(np.asarray(x, float), np.asarray(u, float), c, w, out)
    return out


def jacobian(t: float, x: np.ndarray, u: np.ndarray, p: SphereActuator) -> np.ndarray:
    """d x_dot / d x (28, 28) by forward differences of the compiled rhs."""
    c, w = pack(p)
    x = np.asarray(x, float)
    u = np.asarray(u, float)
    f0 = np.empty(28)
    rhs_kernel(x, u, c, w, f0)
    out = np.empty((28, 28))
    jac_kernel(x, u, c, w, f0, out)
    return out
