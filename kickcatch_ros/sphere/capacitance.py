"""Capacitance of one beam electrode over its ground plate (eqs. 8-12).

Variables: z = z_S,k, the suspension height of the beam (m; the ground plate
lies at z_G, so the rear gap is g = z - z_G), and phi = phi_k (rad).

The analytic formula (8)-(11) for two hinged plates is evaluated here with
the gap g = z - z_G (eq. 9 prints z_S, i.e. the ground at 0; Section 3.1 and
the RBF centres put it at z_G = -10 um). Its main term simplifies to
eps0 w ln(1 + L_ES sin(phi)/g) / phi, smooth through phi = 0 (parallel plate
limit); the fringe term 2 eps0 w [ln(2 pi/theta)/(2 pi - theta) + ...]
diverges like ln(1/|phi|) and its phi-derivative like 1/phi. The model
therefore uses the 25 x 25 Gaussian RBF network (12) fitted to (8) by least
squares on samples that leave out |phi| < ``fit_exclude`` and gaps below
``fit_min_gap`` (relative error weights, a small ridge term); the fit is smooth
everywhere and decays to zero outside its centres. Against (8), inside the
centres less two spacings, |phi| >= 2 mrad and gaps >= 1.5 um
(:func:`fit_errors`): C within 0.1 %, dC/dz within 1.1 % and dC/dphi within
1.5 % of their largest magnitudes.

Electrostatic generalised forces at constant voltage V (V) are the co-energy
gradient, +0.5 V^2 dC/dq (eqs. 6-7). The paper writes Q_ES = -[F_ES, M_ES]
with F_ES = 0.5 V^2 dC/dz, which would repel; we apply the attracting sign.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from kickcatch_ros.sphere.params import SphereActuator

TWO_PI = 2.0 * math.pi


def analytic(z, phi, p: SphereActuator):
    """C of eq. (8), F, for arrays z (m) and phi (rad); needs both gaps > 0."""
    z, phi = np.broadcast_arrays(np.asarray(z, float), np.asarray(phi, float))
    g = z - p.z_G
    ew = p.eps0 * p.w_ES
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.maximum(p.L_ES * np.sin(phi) / g, -1.0)
    small = np.abs(phi) < 1e-12
    ph = np.where(small, 1.0, phi)
    main = ew * np.where(small, p.L_ES / g, np.log1p(x) / ph)
    th = np.where(small, 1e-300, np.abs(phi))
    fringe = 2.0 * ew * (np.log(TWO_PI / th) / (TWO_PI - th) - np.log1p(-th / TWO_PI) / th)
    return main + np.where(small, np.inf, fringe)


def analytic_grad(z, phi, p: SphereActuator):
    """(dC/dz, dC/dphi) of eq. (8), F/m and F/rad, for phi != 0."""
    z, phi = np.broadcast_arrays(np.asarray(z, float), np.asarray(phi, float))
    g = z - p.z_G
    ew = p.eps0 * p.w_ES
    ls = p.L_ES * np.sin(phi)
    dz = -ew * ls / (phi * g * (g + ls))
    dphi_main = ew * (p.L_ES * np.cos(phi) / ((g + ls) * phi) - np.log1p(ls / g) / phi ** 2)
    th = np.abs(phi)
    dfr = 2.0 * ew * (np.log(TWO_PI / th) / (TWO_PI - th) ** 2 + np.log1p(-th / TWO_PI) / th ** 2)
    return dz, dphi_main + np.sign(phi) * dfr


def _basis(x: np.ndarray, centres: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Gaussians exp(-(x - c)^2 / sigma^2) (n, m) and their x-derivatives."""
    d = x[:, None] - centres[None, :]
    e = np.exp(-(d / sigma) ** 2)
    return e, -2.0 * d / sigma ** 2 * e


def fit_samples(p: SphereActuator) -> tuple[np.ndarray, np.ndarray]:
    """Sample grid (z, phi) of the least-squares fit, flattened (N,), valid points only.

    The grid stops ``fit_margin`` centre spacings inside the outermost centres:
    data right at the edge make the edge Gaussians ring (2.5 % error in C
    against 0.15 % with one spacing of margin).
    """
    cz, cp = p.rbf_centres
    mz, mp = p.fit_margin * (cz[1] - cz[0]), p.fit_margin * (cp[1] - cp[0])
    nz = (p.n_z - 1) * p.fit_oversampling + 1
    nphi = (p.n_phi - 1) * p.fit_oversampling + 1
    z, phi = np.meshgrid(np.linspace(cz[0] + mz, cz[-1] - mz, nz),
                         np.linspace(cp[0] + mp, cp[-1] - mp, nphi), indexing="ij")
    z, phi = z.ravel(), phi.ravel()
    keep = valid(z, phi, p, p.fit_min_gap) & (np.abs(phi) >= p.fit_exclude)
    return z[keep], phi[keep]


def valid(z, phi, p: SphereActuator, min_gap: float):
    """Mask where both electrode ends keep at least ``min_gap`` over the ground plate."""
    g = np.asarray(z) - p.z_G
    return (g >= min_gap) & (g + p.L_ES * np.sin(phi) >= min_gap)


@lru_cache(maxsize=8)
def rbf_weights(p: SphereActuator) -> np.ndarray:
    """Weights a_ij (F) of eq. (12), shape (n_z, n_phi), least squares on (8)."""
    cz, cp = p.rbf_centres
    z, phi = fit_samples(p)
    c_ref = analytic(z, phi, p)
    ez, _ = _basis(z, cz, p.sigma_z)
    ep, _ = _basis(phi, cp, p.sigma_phi)
    design = (ez[:, :, None] * ep[:, None, :]).reshape(len(z), -1) / c_ref[:, None]
    # normal equations with a ridge term: 625 x 625, well conditioned by the ridge
    gram = design.T @ design
    gram[np.diag_indices_from(gram)] += p.fit_ridge * np.trace(gram) / gram.shape[0]
    a = np.linalg.solve(gram, design.sum(axis=0))
    return a.reshape(p.n_z, p.n_phi)


def rbf(z, phi, p: SphereActuator):
    """(C, dC/dz, dC/dphi) of the RBF network (12) for 1-D arrays z (m), phi (rad)."""
    z, phi = np.atleast_1d(np.asarray(z, float)), np.atleast_1d(np.asarray(phi, float))
    cz, cp = p.rbf_centres
    a = rbf_weights(p)
    ez, dez = _basis(z, cz, p.sigma_z)
    ep, dep = _basis(phi, cp, p.sigma_phi)
    return (np.einsum("ni,ij,nj->n", ez, a, ep), np.einsum("ni,ij,nj->n", dez, a, ep),
            np.einsum("ni,ij,nj->n", ez, a, dep))


def fit_errors(p: SphereActuator, exclude: float = 2.0e-3, min_gap: float = 1.5e-6,
               margin: int = 2) -> dict[str, float]:
    """Largest relative errors of the fit against (8) where the model uses it.

    Checked on a grid offset from the fit samples, inside the centres less
    ``margin`` spacings on every side (a Gaussian network decays at its edges),
    |phi| >= ``exclude`` and both gaps >= ``min_gap`` (the virtual insulation
    layer). Derivative errors are relative to the largest |derivative| there.
    """
    cz, cp = p.rbf_centres
    mz, mp = margin * (cz[1] - cz[0]), margin * (cp[1] - cp[0])
    z, phi = np.meshgrid(np.linspace(cz[0] + mz, cz[-1] - mz, 157),
                         np.linspace(cp[0] + mp, cp[-1] - mp, 163), indexing="ij")
    z, phi = z.ravel(), phi.ravel()
    m = valid(z, phi, p, min_gap) & (np.abs(phi) >= exclude)
    z, phi = z[m], phi[m]
    c_a, (dz_a, dp_a) = analytic(z, phi, p), analytic_grad(z, phi, p)
    c_f, dz_f, dp_f = rbf(z, phi, p)
    return {"C": float(np.max(np.abs(c_f / c_a - 1.0))),
            "dC/dz": float(np.max(np.abs(dz_f - dz_a)) / np.max(np.abs(dz_a))),
            "dC/dphi": float(np.max(np.abs(dp_f - dp_a)) / np.max(np.abs(dp_a)))}


@njit(cache=True)
def rbf_eval(z: float, phi: float, cz0: float, dcz: float, sz: float, cp0: float, dcp: float,
             sp: float, a: np.ndarray) -> tuple[float, float, float]:
    """(C, dC/dz, dC/dphi) of eq. (12) at one point; a is (n_z, n_phi), centres equidistant.

    Gaussians further than 6 sigma away (factor < 2e-16) are skipped.
    """
    nz, nphi = a.shape
    i0 = max(0, int(math.floor((z - 6.0 * sz - cz0) / dcz)))
    i1 = min(nz, int(math.ceil((z + 6.0 * sz - cz0) / dcz)) + 1)
    j0 = max(0, int(math.floor((phi - 6.0 * sp - cp0) / dcp)))
    j1 = min(nphi, int(math.ceil((phi + 6.0 * sp - cp0) / dcp)) + 1)
    ez = np.empty(max(i1 - i0, 0))
    dez = np.empty_like(ez)
    for i in range(i0, i1):
        d = z - (cz0 + i * dcz)
        ez[i - i0] = math.exp(-(d / sz) * (d / sz))
        dez[i - i0] = -2.0 * d / (sz * sz) * ez[i - i0]
    c = 0.0
    cdz = 0.0
    cdp = 0.0
    for j in range(j0, j1):
        e = phi - (cp0 + j * dcp)
        ep = math.exp(-(e / sp) * (e / sp))
        dep = -2.0 * e / (sp * sp) * ep
        row = 0.0
        rowd = 0.0
        for i in range(i0, i1):
            row += ez[i - i0] * a[i, j]
            rowd += dez[i - i0] * a[i, j]
        c += row * ep
        cdz += rowd * ep
        cdp += row * dep
    return c, cdz, cdp
