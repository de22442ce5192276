"""Compiled per-sample arithmetic of the magnetic controller (numba).

:class:`~kickcatch_ros.magnetic.controller.MagneticController` keeps the design, the
sequencer and the state and calls these kernels for the arithmetic of each sample;
the model and the laws are explained in :mod:`kickcatch_ros.magnetic.controller`.
The flatness formulas inside them, eq. (7) solved for the coil force (F_des in
:func:`voltages`) and eq. (7) itself (the model acceleration in :func:`hold_prediction`),
are those of :mod:`kickcatch_ros.magnetic.flatness` (``flat_force``, ``acceleration``),
written out here in the same order; ``tests/magnetic/test_flatness.py`` checks that they agree.
Each function names the controller method or equation it implements and repeats
its operations in the same order, as plain float loops over the n coils. Only sums
of products (matrix-vector and matrix products) may round differently, as numpy's
BLAS orders or fuses (FMA) them its own way; ``tests/magnetic/test_controller_speed.py``
compares the frozen numpy original sample by sample (1e-9 relative).

Why: interpreted, the same work on n-element numpy arrays cost ~100 us per sample,
mostly ufunc dispatch, numpy's floating-point status checks and array allocations.
A kernel call here costs 0.3-2.4 us (Setup 1, hot), up to half of it numba's
dispatch (~0.1 us per argument): hence the constants travel as three packed arrays.
``cache=True`` (cache in ``__pycache__`` or $NUMBA_CACHE_DIR): a fresh checkout
compiles for ~8 s on the 2-core machine, later processes load the cache in ~0.2 s;
the controller's constructor does either (``MagneticController._warm_up``).

Entry points (called from Python):

* :func:`ekf_update`, :func:`ekf_predict` -- the observer (``ForceModelObserver``);
* :func:`hold_prediction` -- observer and coil currents over one sample for an
  applied command and the path it was made for (``MagneticController._hold_prediction``);
* :func:`control` -- the reference, outer law (27), discrete eq. (26) and inner
  law (18) (``MagneticController._control``);
* :func:`valid_sample` -- the measurement check of ``MagneticController.step``.

Packed data (:func:`pack`, once per controller):

* ``C`` (C_XS + N,): constants at the indices below -- the observer's (``O_*``, the
  same vector ``ForceModelObserver.consts``), the controller's (``C_*``) -- then the
  force-table grid z_0..z_N-1 (m) from ``C_XS`` on.
* ``M`` (9, n, n): design matrices at the indices ``M_*``.
* ``tab`` (N-1, 4, 2 + 2n): coefficients of the force splines of ``MagneticForces``
  per grid interval, descending powers of z - z_k (scipy's PPoly order, as
  ``forces._UniformPPoly``), columns [F_pm, dF_pm/dz, f_em 1..n, df_em/dz 1..n];
  the quadratic derivative splines get a leading zero, which leaves Horner's
  result bit for bit unchanged.
* ``ref`` (K, 5) of a trajectory, rows [t, z, z', z'', z'''] (``ReferenceSampler.table``).

A spline evaluated at a NaN height raises ValueError, as ``_UniformPPoly`` does.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# observer constants (ForceModelObserver.consts, and the head of C)
O_T, O_Q_BIAS, O_FLOOR_TOP, O_Z_FLOOR, O_T3_12, O_FLOOR_SPEED = range(6)
N_O = 6
# controller constants, then the grid
(C_MASS, C_G, C_CF, C_U_MAX, C_EMF, C_X0, C_X1, C_INV_H, C_LAST, C_T3_48, C_T3_6,
 C_SIGMA_A, C_KZ) = range(N_O, N_O + 13)   # C_KZ .. C_KZ + 2: K_zd of eq. (27)
C_XS = C_KZ + 3
C_T = O_T
# matrices (n, n) of the discrete design
M_PSI, M_IPSI_RINV, M_R_INV, M_RK, M_RS, M_K_D, M_S_D, M_PHI, M_GAMMA = range(9)
# tab columns
COL_F, COL_DF, COL_F_EM = 0, 1, 2
# rows of the work array of hold_prediction / control: (n,) vectors
W_F0, W_FM, W_F1, W_FBAR, W_G, W_H, W_W, W_IBAR, W_DF = range(9)

TINY = 1e-30   # floor of the denominator of r (the value of flatness.TINY)


def observer_constants(dt: float, q_bias: float, floor_top: float, z_floor: float,
                       floor_speed: float) -> np.ndarray:
    """The observer's constants (N_O,): sample dt (s), bias variance per sample q_bias
    ((m/s^2)^2), top of the resting band and piezo height (m), resting speed (m/s)."""
    O = np.zeros(N_O)
    O[[O_T, O_Q_BIAS, O_FLOOR_TOP, O_Z_FLOOR, O_T3_12, O_FLOOR_SPEED]] = (
        dt, q_bias, floor_top, z_floor, dt ** 3 / 12.0, floor_speed)
    return O


def pack(forces, design, act, observer_consts, sigma_a: float, emf: bool):
    """(C, M, tab) for ``forces`` (MagneticForces) and ``design`` (DiscreteDesign).

    ``observer_consts`` (N_O,) from :func:`observer_constants`; ``sigma_a`` m/s^2;
    ``emf``: back-EMF compensation on. The splines are read from ``forces`` (the
    coefficients its ``F_pm``, ``dF_pm``, ``f_em``, ``df_em`` evaluate), which must
    share one grid.
    """
    pps = (forces._F, forces._dF, forces._f, forces._df)
    f = pps[0]
    for p in pps[1:]:
        if not (np.array_equal(p.x, f.x) and p.inv_h == f.inv_h):
            raise ValueError("the force splines do not share one grid")
    cols = []
    for p in pps:
        c = np.asarray(p.c, dtype=float)                     # (N-1, k+1, outputs)
        cols.append(np.concatenate([np.zeros((c.shape[0], 4 - c.shape[1], c.shape[2])), c],
                                   axis=1))
    tab = np.ascontiguousarray(np.concatenate(cols, axis=2))
    dt = float(observer_consts[O_T])
    C = np.zeros(C_XS + len(f.x))
    C[:N_O] = observer_consts
    C[[C_MASS, C_G, C_CF, C_U_MAX, C_EMF]] = (act.pm_mass, act.g, act.c_f, act.coil_u_max,
                                              float(emf))
    C[[C_X0, C_X1, C_INV_H, C_LAST]] = (f.x0, f.x1, f.inv_h, f.last)
    C[[C_T3_48, C_T3_6, C_SIGMA_A]] = (dt ** 3 / 48.0, dt ** 3 / 6.0, sigma_a)
    C[C_KZ:C_KZ + 3] = design.K_zd
    C[C_XS:] = f.x
    d = design
    M = np.ascontiguousarray(np.stack(
        [d.Psi, (np.eye(len(d.Psi)) - d.Psi) @ d.R_inv, d.R_inv, d.R_inv @ d.K_d,
         d.R_inv @ d.S_d, d.K_d, d.S_d, d.Phi, d.Gamma]).astype(float))
    return C, M, tab


# ----------------------------------------------------------------- small helpers
@njit(cache=True, error_model="numpy")
def valid_sample(position, currents, n):
    """A finite position (m) and n finite currents (A)."""
    if not math.isfinite(position) or currents.shape[0] != n:
        return False
    for k in range(n):
        if not math.isfinite(currents[k]):
            return False
    return True


@njit(cache=True, error_model="numpy")
def _dot(a, b):
    """a . b of two (n,) vectors."""
    acc = 0.0
    for k in range(a.shape[0]):
        acc += a[k] * b[k]
    return acc


@njit(cache=True, error_model="numpy")
def _dot_mat(g, A, x):
    """g . (A x): g, x (n,), A (n, n)."""
    acc = 0.0
    for r in range(x.shape[0]):
        ax = 0.0
        for k in range(x.shape[0]):
            ax += A[r, k] * x[k]
        acc += g[r] * ax
    return acc


@njit(cache=True, error_model="numpy")
def _affine(A, x, B, y, out):
    """out = A x + B y: x, y, out (n,), A, B (n, n)."""
    for r in range(x.shape[0]):
        ax, by = 0.0, 0.0
        for k in range(x.shape[0]):
            ax += A[r, k] * x[k]
            by += B[r, k] * y[k]
        out[r] = ax + by


# ----------------------------------------------------------------- force splines
@njit(cache=True, error_model="numpy")
def _locate(C, z):
    """Interval and offset (m) of height z (m), clamped to the grid (``_UniformPPoly._row``)."""
    if z != z:
        raise ValueError("force splines evaluated at a NaN height")
    x0, x1 = C[C_X0], C[C_X1]
    z = x0 if z < x0 else x1 if z > x1 else z
    i = int((z - x0) * C[C_INV_H])
    last = int(C[C_LAST])
    i = last if i > last else i
    return i, z - C[C_XS + i]


@njit(cache=True, error_model="numpy")
def _horner(tab, i, col, t):
    v = 0.0
    for j in range(tab.shape[1]):
        v = v * t + tab[i, j, col]
    return v


@njit(cache=True, error_model="numpy")
def F_pm(C, tab, z):
    """Total ring force (N) at z (m), as ``MagneticForces.F_pm``."""
    i, t = _locate(C, z)
    return _horner(tab, i, COL_F, t)


@njit(cache=True, error_model="numpy")
def dF_pm(C, tab, z):
    """dF_pm/dz (N/m) at z (m), as ``MagneticForces.dF_pm``."""
    i, t = _locate(C, z)
    return _horner(tab, i, COL_DF, t)


@njit(cache=True, error_model="numpy")
def f_em(C, tab, z, out):
    """Force per ampere of each coil (N/A) at z (m) into ``out`` (n,) (``MagneticForces.f_em``)."""
    i, t = _locate(C, z)
    for k in range(out.shape[0]):
        out[k] = _horner(tab, i, COL_F_EM + k, t)


@njit(cache=True, error_model="numpy")
def df_em(C, tab, z, out):
    """d f_em/dz (N/(A m)) at z (m) into ``out`` (n,) (``MagneticForces.df_em``)."""
    n = out.shape[0]
    i, t = _locate(C, z)
    for k in range(n):
        out[k] = _horner(tab, i, COL_F_EM + n + k, t)


# ----------------------------------------------------------------- path forces
@njit(cache=True, error_model="numpy")
def resting(s, a_model, O):
    """``ForceModelObserver.resting`` for s = [z, z', b] and the last model acceleration."""
    return (s[0] <= O[O_FLOOR_TOP] and abs(s[1]) < O[O_FLOOR_SPEED]
            and a_model + s[2] <= 0.0)


@njit(cache=True, error_model="numpy")
def nodes(s, C, tab, a, jerk, wk):
    """Forces over the coming sample for mean acceleration ``a`` (m/s^2) and ``jerk`` (m/s^3).

    From the estimate s = [z, z', b] along z(tau) = z + z' tau + a_0 tau^2 / 2 +
    jerk tau^3 / 6, a_0 = a - jerk T / 2. Returns (z_mid m, dz_mid m/s, F_bar N the
    Simpson mean of F_pm, F_1 - F_0 N) and writes f_0, f_mid, f_1 (f_em at the start, middle, end) and the
    Simpson mean f_bar (N/A) into the rows W_F0, W_FM, W_F1, W_FBAR of ``wk``.
    """
    T = C[C_T]
    z0, dz0 = s[0], s[1]
    F0 = F_pm(C, tab, z0)
    f_em(C, tab, z0, wk[W_F0])
    a0 = a - 0.5 * T * jerk
    zm = z0 + 0.5 * T * dz0 + 0.125 * T * T * a0 + C[C_T3_48] * jerk
    z1 = z0 + T * dz0 + 0.5 * T * T * a0 + C[C_T3_6] * jerk
    f_em(C, tab, zm, wk[W_FM])
    f_em(C, tab, z1, wk[W_F1])
    F1 = F_pm(C, tab, z1)
    F_bar = (F0 + 4.0 * F_pm(C, tab, zm) + F1) / 6.0
    for k in range(wk.shape[1]):
        wk[W_FBAR, k] = (wk[W_F0, k] + 4.0 * wk[W_FM, k] + wk[W_F1, k]) / 6.0
    dz_mid = dz0 + 0.5 * T * a - T * T / 8.0 * jerk
    return zm, dz_mid, F_bar, F1 - F0


@njit(cache=True, error_model="numpy")
def mean_force_map(rest, M, wk):
    """(g, h) into rows W_G, W_H of ``wk``: interval-mean coil force = g . i_ss + h . i_k (N).

    i(tau) = i_ss + exp(A tau) (i_k - i_ss), i_ss = R^-1 (u - e): the steady part
    meets the mean f_bar, the transient (tens of us) the start value f_0, whence
    h = Psi^T f_0 and g = f_bar - h. Resting on the piezo (``rest``), the contact
    carries the load while a lifting current rises, so the transient is left out
    there: h = 0, g = f_bar.
    """
    n = wk.shape[1]
    Psi = M[M_PSI]
    for j in range(n):
        acc = 0.0
        if not rest:
            for k in range(n):
                acc += Psi[k, j] * wk[W_F0, k]
        wk[W_H, j] = acc
        wk[W_G, j] = wk[W_FBAR, j] - acc


# ----------------------------------------------------------------- observer (EKF)
@njit(cache=True, error_model="numpy")
def ekf_update(s, P, r_meas, z_meas):
    """``ForceModelObserver.update`` in place: s (3,), P (3, 3), r_meas m^2, z_meas m.

    k = P[:, 0] / (P[0, 0] + r), s += k (z_meas - z), P -= k P[0, :], symmetrised.
    """
    den = P[0, 0] + r_meas
    k = (P[0, 0] / den, P[1, 0] / den, P[2, 0] / den)
    innov = z_meas - s[0]
    for i in range(3):
        s[i] += k[i] * innov
    Pn = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Pn[i, j] = P[i, j] - k[i] * P[0, j]
    for i in range(3):
        for j in range(3):
            P[i, j] = 0.5 * (Pn[i, j] + Pn[j, i])


@njit(cache=True, error_model="numpy")
def ekf_predict(s, P, a_model, kappa, damp, sigma_a, jerk, floor, sigma_v, O):
    """``ForceModelObserver.predict`` in place on s (3,), P (3, 3); returns the new a_model.

    ``a_model`` m/s^2 sample-mean model acceleration, ``kappa`` 1/s^2, ``damp`` 1/s,
    ``sigma_a`` m/s^2, ``jerk`` m/s^3, ``sigma_v`` m/s, ``O`` the observer constants
    (or C, which starts with them); see the method's docstring.
    """
    T = O[O_T]
    z, dz, b = s[0], s[1], s[2]
    acc = a_model + b
    h = 0.5 * T * T
    G = (T * T / 2, T, 0.0)   # Q_a = G G^T
    q = sigma_a * sigma_a
    if floor and s[0] <= O[O_FLOOR_TOP] and s[1] < O[O_FLOOR_SPEED] and acc < 0.0:
        # resting: z stays, z' = 0, b has no effect; P loses its z' row and column
        s[0], s[1] = max(z, O[O_Z_FLOOR]), 0.0
        for i in range(3):
            for j in range(3):
                mask = 0.0 if i == 1 or j == 1 else 1.0
                P[i, j] = P[i, j] * mask + q * (G[i] * G[j])
        return -b
    zn = z + T * dz + h * acc - O[O_T3_12] * jerk
    dzn = dz + T * acc
    if floor and zn < O[O_Z_FLOOR]:   # lands: inelastic
        zn, dzn = O[O_Z_FLOOR], 0.0
    s[0], s[1] = zn, dzn
    F = ((1.0 + h * kappa, T - h * damp, h), (T * kappa, 1.0 - T * damp, T), (0.0, 0.0, 1.0))
    FP = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            FP[i, j] = F[i][0] * P[0, j] + F[i][1] * P[1, j] + F[i][2] * P[2, j]
    for i in range(3):   # P = F P F^T + sigma_a^2 Q_a
        for j in range(3):
            P[i, j] = (FP[i, 0] * F[j][0] + FP[i, 1] * F[j][1] + FP[i, 2] * F[j][2]
                       + q * (G[i] * G[j]))
    P[2, 2] += O[O_Q_BIAS]
    if sigma_v:   # + sigma_v^2 Q_v on [z, z'], Q_v = [[T^2/3, T/2], [T/2, 1]]
        qv = sigma_v * sigma_v
        P[0, 0] += qv * (T * T / 3.0)
        P[0, 1] += qv * (T / 2.0)
        P[1, 0] += qv * (T / 2.0)
        P[1, 1] += qv * 1.0
    return a_model


# ----------------------------------------------------------------- prediction
@njit(cache=True, error_model="numpy")
def _model_jerk(C, dF, wk, a):
    """Model jerk (m/s^3) within the sample from the end-point forces and the mean current."""
    acc = 0.0
    for k in range(wk.shape[1]):
        acc += (wk[W_F1, k] - wk[W_F0, k]) * wk[W_IBAR, k]
    return (dF + acc) / (C[C_MASS] * C[C_T]) - C[C_CF] / C[C_MASS] * a


@njit(cache=True, error_model="numpy")
def hold_prediction(s, P, a_model, i_k, u, a, jerk, floor, sigma_v, C, M, tab, i_next):
    """Observer and coil currents over one sample (``MagneticController._hold_prediction``).

    The plant applies ``u`` (n,) V from the currents ``i_k`` (n,) A; the command was
    made for the path (``a`` m/s^2, ``jerk`` m/s^3) from the present estimate (s, P,
    ``a_model`` m/s^2). The interval-mean current gives the sample-mean model
    acceleration and its jerk, and the observer predicts with them (s, P in place;
    ``floor``, ``sigma_v`` as :func:`ekf_predict`). Writes the currents at the sample
    end into ``i_next`` (n,) A; returns (new a_model m/s^2, model jerk m/s^3).
    """
    n = i_k.shape[0]
    m, T = C[C_MASS], C[C_T]
    wk = np.empty((9, n))
    rest = resting(s, a_model, C)
    z_mid, dz_mid, F_bar, dF = nodes(s, C, tab, a, jerk, wk)
    w = wk[W_W]   # u minus the back-EMF
    for k in range(n):
        w[k] = u[k] - wk[W_FBAR, k] * dz_mid if C[C_EMF] else u[k]
    _affine(M[M_PSI], i_k, M[M_IPSI_RINV], w, wk[W_IBAR])   # i_bar
    mean_force_map(rest, M, wk)
    F_em = _dot_mat(wk[W_G], M[M_R_INV], w) + _dot(wk[W_H], i_k)
    acc = (F_bar + F_em - C[C_CF] * dz_mid) / m - C[C_G]
    jerk_model = _model_jerk(C, dF, wk, acc)
    # stiffness d a/d z for the covariance: secant over the sample, else the slope
    dz_path = T * dz_mid
    if abs(dz_path) > 1e-9:
        kappa = (jerk_model + C[C_CF] / m * acc) * T / dz_path
    else:
        df_em(C, tab, z_mid, wk[W_DF])
        kappa = (dF_pm(C, tab, z_mid) + _dot(wk[W_DF], wk[W_IBAR])) / m
    a_new = ekf_predict(s, P, acc, kappa, C[C_CF] / m, C[C_SIGMA_A], jerk_model, floor,
                        sigma_v, C)
    _affine(M[M_PHI], i_k, M[M_GAMMA], w, i_next)
    return a_new, jerk_model


# ----------------------------------------------------------------- control
@njit(cache=True, error_model="numpy")
def reference_at(ref, tq):
    """``ReferenceSampler.at``: (z, z', z'', z''') at trajectory time tq (s) from ``ref``."""
    last = ref.shape[0] - 1
    if tq >= ref[last, 0]:
        return ref[last, 1], ref[last, 2], ref[last, 3], 0.0
    lo, hi = 0, ref.shape[0]   # bisect_right on the times
    while lo < hi:
        mid = (lo + hi) // 2
        if tq < ref[mid, 0]:
            hi = mid
        else:
            lo = mid + 1
    k = max(lo - 1, 0)
    h = tq - ref[k, 0]
    z, dz, ddz, v = ref[k, 1], ref[k, 2], ref[k, 3], ref[k, 4]
    return (z + dz * h + ddz * h * h / 2 + v * h ** 3.0 / 6, dz + ddz * h + v * h * h / 2,
            ddz + v * h, v)


@njit(cache=True, error_model="numpy")
def reference(ref, tau, settle, a_ref_prev, T):
    """(z_r, z_r', a_r,k-1, v_ff, a_r,k, jerk over the sample) at trajectory time tau (s).

    Module doc, Outer loop: a_r,k = (z_r'(t_k+1) - z_r'(t_k)) / T is the sample-mean
    reference acceleration, v_ff = (a_r,k - a_r,k-1) / T. Settling (``settle``) the
    final state is held. ``a_ref_prev`` NaN before the first sample: the initial z''.
    """
    last = ref.shape[0] - 1
    if settle:
        z, dz, a_now, jerk = ref[last, 1], ref[last, 2], ref[last, 3], 0.0
    else:
        z, dz, _, jerk = reference_at(ref, tau)
        a_now = (reference_at(ref, tau + T)[1] - dz) / T
    a_prev = ref[0, 3] if a_ref_prev != a_ref_prev else a_ref_prev
    return z, dz, a_prev, (a_now - a_prev) / T, a_now, jerk


@njit(cache=True, error_model="numpy")
def outer_law(s, a_model, ref, tau, settle, jerk, c_prev, a_ref_prev, C):
    """Eq. (27) on the sampled flat system: v = v_ff + K_zd (xi_ref - xi_hat).

    xi_hat = [z, z', z''] of the observer (z'' = a_model + b), xi_ref = [z_r, z_r' + c,
    a_r,k-1]; the jerk correction c = (jerk - jerk_ref) T^2 / 12 (module doc, with
    ``jerk`` the model jerk of the previous sample) also shifts a_r,k by
    (c - c_prev) / T (``c_prev`` NaN: none yet). Returns (z_r m, z_r' m/s,
    a_r,k-1 m/s^2, v m/s^3, a_cmd = z''_hat + T v m/s^2, c m/s, a_r,k m/s^2).
    """
    T = C[C_T]
    z_r, dz_r, a_prev, v_ff, a_ref, jerk_ref = reference(ref, tau, settle, a_ref_prev, T)
    c = (jerk - jerk_ref) * T * T / 12.0
    dz_r += c
    dc = 0.0 if c_prev != c_prev else (c - c_prev) / T
    a_ref += dc
    v_ff += dc / T
    ddz_hat = a_model + s[2]
    v = v_ff + (C[C_KZ] * (z_r - s[0]) + C[C_KZ + 1] * (dz_r - s[1])
                + C[C_KZ + 2] * (a_prev - ddz_hat))
    return z_r, dz_r, a_prev, v, ddz_hat + T * v, c, a_ref


@njit(cache=True, error_model="numpy")
def voltages(s, a_model, i_k, a_cmd, jerk, C, M, tab, u):
    """Discrete eq. (26) and the inner law (18) for the sample-mean acceleration ``a_cmd``.

    r (A^2/N) makes the sample-mean force along the path (``jerk`` m/s^3) meet
    F_des = m (a_cmd - b + g) + c_f z'_mid - F_bar; then u = -K_d i_k + S_d r f_mid
    (+ f_bar z'_mid, the back-EMF), clipped to +-u_max, into ``u`` (n,) V.
    Returns (F_des N, r, saturated).
    """
    n = i_k.shape[0]
    wk = np.empty((9, n))
    rest = resting(s, a_model, C)
    z_mid, dz_mid, F_bar, dF = nodes(s, C, tab, a_cmd, jerk, wk)
    F_des = C[C_MASS] * (a_cmd - s[2] + C[C_G]) + C[C_CF] * dz_mid - F_bar
    mean_force_map(rest, M, wk)
    g, f_mid = wk[W_G], wk[W_FM]
    # u = -K_d i_k + S_d r f_mid + e  =>  i_ss = -R^-1 K_d i_k + r R^-1 S_d f_mid
    num = F_des - _dot(wk[W_H], i_k) + _dot_mat(g, M[M_RK], i_k)
    den = _dot_mat(g, M[M_RS], f_mid)
    r = num / (TINY if TINY > den else den)
    K, S, u_max = M[M_K_D], M[M_S_D], C[C_U_MAX]
    saturated = False
    for i in range(n):
        fb, sw = 0.0, 0.0
        for j in range(n):
            fb += -K[i, j] * i_k[j]
            sw += S[i, j] * (r * f_mid[j])
        v = fb + sw
        if C[C_EMF]:
            v = v + wk[W_FBAR, i] * dz_mid
        w = -u_max if v < -u_max else v   # NaN stays NaN, as numpy's clip
        w = u_max if w > u_max else w
        saturated = saturated or w != v
        u[i] = w
    return F_des, r, saturated


@njit(cache=True, error_model="numpy")
def control(s, a_model, i_k, ref, tau, settle, jerk, c_prev, a_ref_prev, C, M, tab, u):
    """``MagneticController._control``: :func:`outer_law` (27), then :func:`voltages` (26, 18).

    Writes u (n,) V; returns (z_r, z_r', a_r,k-1, v, a_cmd, r, F_des, saturated, c,
    a_r,k) -- xi_ref, the diagnostics and the new jerk-correction state.
    """
    z_r, dz_r, a_prev, v, a_cmd, c, a_ref = outer_law(s, a_model, ref, tau, settle, jerk,
                                                       c_prev, a_ref_prev, C)
    F_des, r, saturated = voltages(s, a_model, i_k, a_cmd, jerk, C, M, tab, u)
    return z_r, dz_r, a_prev, v, a_cmd, r, F_des, saturated, c, a_ref
