"""Real-time plant stepper: advances the actuator model by one control sample.

Design:

* Coil currents: exact zero-order hold of the coil voltages. The back-EMF
  e = f_em(z) z_dot enters each substep as a known input, linear in time
  from its value and rate at the substep start (a first-order hold, finer
  than holding it constant: the currents follow the EMF within 21 us, so a
  held EMF would lag by a whole substep). For u - e(tau) linear in tau,
  L di/dt = u - e - R i has the exact closed form i(tau) = ia + ib tau +
  V exp(Lambda tau) V^-1 (i_0 - ia) with -L^-1 R = V Lambda V^-1 (real
  negative eigenvalues: L SPD, R diagonal positive): for e = 0 this is expm
  of the augmented ZOH matrix, for any substep length. The mechanics sees
  this exact i(tau); the EMF's departure from its hold at the substep end
  (through R^-1) enters the step-size control with tolerance ``atol_i``.
* Mechanics [z, z_dot, d, d_dot]: RODAS4 (Hairer & Wanner; order 4(3),
  L-stable, stiffly accurate Rosenbrock method) with the analytic Jacobian
  and error control per substep. No Newton iterations: one 4 x 4 solve per
  stage, done by block elimination (rows 0 and 2 of the Jacobian are fixed).
  Substeps adapt by themselves: 1 at rest on the piezo (the static solution
  is smooth and L-stability damps the 8 us contact mode), 1-5 in flight,
  ~100 through the 0.1 ms contact phase of a kick or an impact. While the
  mass flies, the free piezo's tolerance grows with the gap (``r_gap``): it
  only matters through a later contact, and otherwise its 40 us ringing
  would force small substeps. Kick onset and end and sampled-waveform edges
  are substep boundaries; the kick is evaluated at every stage time.
* Compiled with numba (``cache=True``, cache in ``__pycache__`` or
  $NUMBA_CACHE_DIR): a fresh checkout pays a one-off compile on the first
  step (8 s on an idle 2-core machine, up to 30 s under load); later
  processes load the cache in under a second.
* :meth:`MagneticStepper.step` is pure (no step-size memory across samples).

Measured on this 2-core machine (Setup 1, dt = 0.5 ms, per sample, p50 /
worst): this kernel 7 us at rest, 7-14 us in flight, 130-330 us in the kick
sample. Alternatives, same model:

* the same kernel interpreted by CPython (NUMBA_DISABLE_JIT=1): 255 us at
  rest, 2.2 ms in flight, 54-106 ms in the kick sample;
* CasADi: a Function of N fixed 2-stage Radau IIA steps (3 unrolled Newton
  iterations, exact stage Jacobian, ``casadi_splines`` forces, mapaccum),
  interpreted: 0.62 / 2.7 / 17.8 ms for N = 1 / 10 / 50; code-generated
  and compiled with gcc -O2 (``casadi.external``): 0.12 / 0.34 / 1.2 ms;
  fixed N has no error control, and with N = 50 (10 us) z_dot after the
  first kick sample is still 25 % off the reference;
* scipy ``solve_ivp(Radau)`` restarted per sample at rtol 1e-6: 2.8 ms at
  rest, 0.7 ms in flight, 16-120 ms in the kick sample.

``bench/bench_magnetic_stepper.py`` prints the current figures.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.interpolate import CubicSpline

from kickcatch_ros.magnetic.model import ModelParams
from kickcatch_ros.magnetic.piezo import KickWaveform, SampledWaveform


class StepperError(RuntimeError):
    """The stepper could not advance (non-finite input or divergence); state unchanged."""


_STATUS = {1: "non-finite state", 2: "substep below the minimum", 3: "too many substeps",
           4: "proof mass left the force-table range",
           5: "non-finite state, input or time given to the stepper"}

# RODAS4 in Hairer's implementation form: (I/(gamma h) - J) k_i =
# f(t + c_i h, y + sum a_ij k_j) + sum C_ij k_j / h + h d_i f_t;
# y_new = y + sum b_i k_i, error estimate k_6 (stiffly accurate).
_GAMMA = 0.25
_C = np.array([0.0, 0.386, 0.21, 0.63, 1.0, 1.0])
_D = np.array([0.25, -0.1043, 0.1035, -0.3620000000000023e-01, 0.0, 0.0])
_A = np.zeros((6, 6))
_A[1, 0] = 0.1544e1
_A[2, :2] = (0.9466785280815826, 0.2557011698983284)
_A[3, :3] = (0.3314825187068521e1, 0.2896124015972201e1, 0.9986419139977817)
_A[4, :4] = (0.1221224509226641e1, 0.6019134481288629e1, 0.1253708332932087e2,
             -0.6878860361058950)
_A[5, :5] = (*_A[4, :4], 1.0)
_CC = np.zeros((6, 6))
_CC[1, 0] = -0.56688e1
_CC[2, :2] = (-0.2430093356833875e1, -0.2063599157091915)
_CC[3, :3] = (-0.1073529058151375, -0.9594562251023355e1, -0.2047028614809616e2)
_CC[4, :4] = (0.7496443313967647e1, -0.1024680431464352e2, -0.3399990352819905e2,
              0.1170890893206160e2)
_CC[5, :5] = (0.8083246795921522e1, -0.7981132988064893e1, -0.3152159432874371e2,
              0.1631930543123136e2, -0.6058818238834054e1)

# indices into the constants vector
_M, _G, _CF, _MP, _KA, _CA, _GAIN, _KC, _FS, _RD, _CAP, _Z0, _IHZ, _EMF, _ZLO, _ZHI, _WP = range(17)
_NCP = 17
# header of the packed data vector after the constants, then arrays from _HEAD on
_HN, _HNINT, _HDT, _HRTOL, _HHMIN, _HMAX, _HRGAP, _HATOLI, _HATOL = range(17, 26)
_HEAD = _HATOL + 4
# waveform modes
_W_NONE, _W_KICK, _W_ZOH, _W_LIN = 0, 1, 2, 3


# ------------------------------------------------------------------ kernel
@njit(cache=True, error_model="numpy")
def _spline(coef, row, z, z0, ihz):
    """Value and slope at z of row ``row`` of uniform-grid piecewise cubics
    (coef: (rows, N-1, 4), ascending powers of z - z_k)."""
    k = int((z - z0) * ihz)
    k = min(max(k, 0), coef.shape[1] - 1)
    dz = z - (z0 + k / ihz)
    c0, c1, c2, c3 = coef[row, k, 0], coef[row, k, 1], coef[row, k, 2], coef[row, k, 3]
    return c0 + dz * (c1 + dz * (c2 + dz * c3)), c1 + dz * (2.0 * c2 + 3.0 * dz * c3)


@njit(cache=True, error_model="numpy")
def _ra(s, kc, fs):
    """Activation R_a (eq. 12) and its slope."""
    if s >= 0.0:
        return 0.0, 0.0
    if s > -2.0 * fs / kc:
        q = kc * kc / (4.0 * fs)
        return q * s * s, 2.0 * q * s
    return -kc * s - fs, -kc


@njit(cache=True, error_model="numpy")
def _piezo_u(t, t_mid, mode, wp, ws):
    """Piezo voltage (V) and its rate (V/s) at t, wp = [amp, tau1, tau2, t0, t_end, dt_w].

    ``t_mid`` (the substep midpoint) picks the sample or segment: substeps never
    cross an edge, and the midpoint is immune to rounding at the edges."""
    if mode == _W_NONE or t_mid < wp[3] or t_mid >= wp[4]:
        return 0.0, 0.0
    tau = t - wp[3]
    if mode == _W_KICK:
        tau = max(tau, 0.0)
        e1, e2 = math.exp(-tau / wp[1]), math.exp(-tau / wp[2])
        return wp[0] * (e2 - e1), wp[0] * (e1 / wp[1] - e2 / wp[2])
    k = min(int((t_mid - wp[3]) / wp[5]), ws.shape[0] - 1)
    if mode == _W_ZOH:
        return ws[k], 0.0
    k = min(k, ws.shape[0] - 2)
    slope = (ws[k + 1] - ws[k]) / wp[5]
    return ws[k] + slope * (tau - k * wp[5]), slope


@njit(cache=True, error_model="numpy")
def _next_break(t, mode, wp):
    """First waveform discontinuity strictly after t (s), or +inf."""
    if mode == _W_NONE or t >= wp[4]:
        return np.inf
    if t < wp[3]:
        return wp[3]
    if mode == _W_KICK:
        return wp[4]
    k = math.floor((t - wp[3]) / wp[5]) + 1.0
    tb = wp[3] + k * wp[5]
    if tb <= t * (1.0 + 1e-15) + 1e-18:
        tb += wp[5]
    return min(tb, wp[4])


@njit(cache=True, error_model="numpy")
def _currents(tau, ia, ib, cv, V, lam, out, dout):
    """Exact current i(tau) = ia + ib tau + V exp(lam tau) cv and di/dtau (A, A/s)."""
    n = lam.shape[0]
    for r in range(n):
        out[r] = ia[r] + ib[r] * tau
        dout[r] = ib[r]
    for q in range(n):
        e = math.exp(lam[q] * tau) * cv[q]
        for r in range(n):
            out[r] += V[r, q] * e
            dout[r] += V[r, q] * lam[q] * e


@njit(cache=True, error_model="numpy")
def _mech(y, cur, ua, cp, fpm, fem, f, J, with_jac):
    """Mechanical rhs f (4,) and, if with_jac, its Jacobian J (4, 4) at y = [z, zd, d, dd]."""
    z, zd, d, dd = y[0], y[1], y[2], y[3]
    m, kc, fs, rd = cp[_M], cp[_KC], cp[_FS], cp[_RD]
    fp, dfp = _spline(fpm, 0, z, cp[_Z0], cp[_IHZ])
    fe, dfe = 0.0, 0.0
    for k in range(cur.shape[0]):
        v, dv = _spline(fem, k, z, cp[_Z0], cp[_IHZ])
        fe += cur[k] * v
        dfe += cur[k] * dv
    rab, drab = _ra(z - d, kc, fs)
    tb = math.tanh(rd * (zd - dd))
    fb = 0.5 * rab * (1.0 - tb)
    rac, drac = _ra(cp[_CAP] - z, kc, fs)
    tc = math.tanh(-rd * zd)
    fc = 0.5 * rac * (1.0 - tc)
    f[0] = zd
    f[1] = (fp + fe + fb - fc - cp[_CF] * zd) / m - cp[_G]
    f[2] = dd
    f[3] = (-cp[_CA] * dd - cp[_KA] * d - fb + cp[_GAIN] * ua) / cp[_MP] - cp[_G]
    if with_jac:
        kb = 0.5 * drab * (1.0 - tb)             # dF_c/ds
        cb = -0.5 * rab * rd * (1.0 - tb * tb)   # dF_c/ds_dot
        kcap = 0.5 * drac * (1.0 - tc)
        ccap = -0.5 * rac * rd * (1.0 - tc * tc)
        J[:, :] = 0.0
        J[0, 1] = 1.0
        J[1, 0] = (dfp + dfe + kb + kcap) / m
        J[1, 1] = (cb + ccap - cp[_CF]) / m
        J[1, 2] = -kb / m
        J[1, 3] = -cb / m
        J[2, 3] = 1.0
        J[3, 0] = -kb / cp[_MP]
        J[3, 1] = -cb / cp[_MP]
        J[3, 2] = (kb - cp[_KA]) / cp[_MP]
        J[3, 3] = (cb - cp[_CA]) / cp[_MP]


@njit(cache=True, error_model="numpy")
def _factor(J, al, F):
    """Factor I al - J for the mechanical Jacobian, whose rows 0 and 2 are
    always [0, 1, 0, 0] and [0, 0, 0, 1]: eliminating k_1 = al k_0 - r_0 and
    k_3 = al k_2 - r_2 leaves a 2 x 2 system in (k_0, k_2); F (9,) keeps its
    inverse and the coefficients :func:`_solve` needs. False if singular."""
    a, b, c, d = J[1, 0], J[1, 1], J[1, 2], J[1, 3]
    e, f, g, hh = J[3, 0], J[3, 1], J[3, 2], J[3, 3]
    p00, p01 = al * (al - b) - a, -c - d * al
    p10, p11 = -e - f * al, al * (al - hh) - g
    det = p00 * p11 - p01 * p10
    if det == 0.0 or not math.isfinite(det):
        return False
    F[0], F[1], F[2], F[3] = p11 / det, -p01 / det, -p10 / det, p00 / det
    F[4], F[5], F[6], F[7], F[8] = al, al - b, d, f, al - hh
    return True


@njit(cache=True, error_model="numpy")
def _solve(F, r):
    """Overwrite r (4,) with (I al - J)^-1 r, using F from :func:`_factor`."""
    s0 = r[1] + F[5] * r[0] - F[6] * r[2]
    s1 = r[3] - F[7] * r[0] + F[8] * r[2]
    k0 = F[0] * s0 + F[1] * s1
    k2 = F[2] * s0 + F[3] * s1
    r[1] = F[4] * k0 - r[0]
    r[3] = F[4] * k2 - r[2]
    r[0], r[2] = k0, k2


@njit(cache=True, error_model="numpy")
def _entry(t0, x, u, wave, ws, data):
    """Unpack the packed constants (see MagneticStepper._pack) and advance one sample.

    Returns (status, accepted substeps, rejected substeps, x_next). Few
    arguments on purpose: numba's dispatch costs ~0.5 us per argument.
    """
    n, nint = int(data[_HN]), int(data[_HNINT])
    out = np.empty(4 + n)
    if not math.isfinite(t0):
        return 5, 0, 0, out
    for r in range(x.shape[0]):
        if not math.isfinite(x[r]):
            return 5, 0, 0, out
    for r in range(u.shape[0]):
        if not math.isfinite(u[r]):
            return 5, 0, 0, out
    o = _HEAD
    lam = data[o:o + n]
    o += n
    V = data[o:o + n * n].reshape((n, n))
    o += n * n
    Vinv = data[o:o + n * n].reshape((n, n))
    o += n * n
    Rinv = data[o:o + n * n].reshape((n, n))
    o += n * n
    Lm = data[o:o + n * n].reshape((n, n))
    o += n * n
    fpm = data[o:o + 4 * nint].reshape((1, nint, 4))
    o += 4 * nint
    fem = data[o:o + 4 * n * nint].reshape((n, nint, 4))
    dt = data[_HDT]
    st, acc, rej = _sample(t0, dt, x, u, data[:_NCP], fpm, fem, V, Vinv, lam, Rinv, Lm,
                           int(wave[0]), wave[1:], ws, data[_HATOL:_HATOL + 4], data[_HATOLI],
                           data[_HRTOL], data[_HRGAP], dt, data[_HHMIN], int(data[_HMAX]), out)
    return st, acc, rej, out


@njit(cache=True, error_model="numpy")
def _sample(t0, dt, x, u, cp, fpm, fem, V, Vinv, lam, Rinv, Lm, mode, wp, ws,
            atol, atol_i, rtol, r_gap, h0, h_min, max_steps, out):
    """Advance x (n + 4,) from t0 by dt into out. Returns (status, accepted, rejected)."""
    n = lam.shape[0]
    y = np.empty(4)
    y[0], y[1], y[2], y[3] = x[0], x[1], x[2 + n], x[3 + n]
    i0 = x[2:2 + n].copy()
    w, w1, iss, ib, cv = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    e0, de = np.empty(n), np.empty(n)
    cur, dcur = np.empty(n), np.empty(n)
    f, ft, yn, ys, dy = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    J, Fm = np.empty((4, 4)), np.empty(9)
    K = np.empty((6, 4))
    t, t_end, h_ctrl = t0, t0 + dt, h0
    acc, rej = 0, 0
    while t_end - t > 1e-12 * dt:
        if acc + rej >= max_steps:
            return 3, acc, rej
        if y[0] < cp[_ZLO] or y[0] > cp[_ZHI]:
            return 4, acc, rej
        # the 1e-13 s guard keeps rounding just below an edge from making a tiny step
        h = min(h_ctrl, t_end - t, _next_break(t + 1e-13, mode, wp) - t)
        ua, dua = _piezo_u(t, t + 0.5 * h, mode, wp, ws)
        _mech(y, i0, ua, cp, fpm, fem, f, J, True)
        # The coil drive over the substep is w(tau) = u - e0 - e1 tau, the back-EMF
        # e = f_em(z) z_dot taken linear in time from its value and rate now
        # (a first-order hold). For such an input L di/dt = w - R i has the
        # exact solution i = ia + ib tau + V exp(Lambda tau) V^-1 (i0 - ia)
        # with ib = R^-1 w1 and ia = R^-1 (w0 - L ib).
        for r in range(n):
            e0[r], e1 = 0.0, 0.0
            if cp[_EMF] != 0.0:
                v, dv = _spline(fem, r, y[0], cp[_Z0], cp[_IHZ])
                e0[r], e1 = v * y[1], dv * y[1] * y[1] + v * f[1]
            w[r] = u[r] - e0[r]
            w1[r] = -e1
        for r in range(n):
            ib[r] = 0.0
            for q in range(n):
                ib[r] += Rinv[r, q] * w1[q]
        for r in range(n):
            lb = 0.0
            for q in range(n):
                lb += Lm[r, q] * ib[q]
            w[r] -= lb
        for r in range(n):
            iss[r] = 0.0
            for q in range(n):
                iss[r] += Rinv[r, q] * w[q]
        for q in range(n):
            cv[q] = 0.0
            for r in range(n):
                cv[q] += Vinv[q, r] * (i0[r] - iss[r])
        _currents(0.0, iss, ib, cv, V, lam, cur, dcur)
        fe_t = 0.0
        for k in range(n):
            fe_t += dcur[k] * _spline(fem, k, y[0], cp[_Z0], cp[_IHZ])[0]
        ft[0], ft[1], ft[2], ft[3] = 0.0, fe_t / cp[_M], 0.0, cp[_GAIN] * dua / cp[_MP]
        if not _factor(J, 1.0 / (_GAMMA * h), Fm):
            return 1, acc, rej
        for st in range(6):
            if st == 0:
                for r in range(4):
                    K[0, r] = f[r] + h * _D[0] * ft[r]
            else:
                for r in range(4):
                    ys[r] = y[r]
                    for q in range(st):
                        ys[r] += _A[st, q] * K[q, r]
                _currents(_C[st] * h, iss, ib, cv, V, lam, cur, dcur)
                ua = _piezo_u(t + _C[st] * h, t + 0.5 * h, mode, wp, ws)[0]
                _mech(ys, cur, ua, cp, fpm, fem, f, J, False)
                for r in range(4):
                    acc_r = f[r] + h * _D[st] * ft[r]
                    for q in range(st):
                        acc_r += _CC[st, q] * K[q, r] / h
                    K[st, r] = acc_r
            _solve(Fm, K[st])
        for r in range(4):
            dy[r] = K[5, r]
            for q in range(5):
                dy[r] += _A[5, q] * K[q, r]
            yn[r] = y[r] + dy[r]
        # While the mass flies, the free piezo only matters through a later
        # contact, so its error may grow with the gap (r_gap * gap in m, times
        # its natural frequency in m/s); in contact the full tolerance holds.
        gap = max(0.0, min(y[0] - y[2], yn[0] - yn[2]))
        err = 0.0
        for r in range(4):
            sc = atol[r] + rtol * max(abs(y[r]), abs(yn[r]))
            if r == 2:
                sc += r_gap * gap
            elif r == 3:
                sc += r_gap * gap * cp[_WP]
            err += (K[5, r] / sc) ** 2
        # The back-EMF's departure from its first-order hold, seen through R^-1,
        # is the current error at the substep end (the coils settle in 21 us).
        ecur = 0.0
        if cp[_EMF] != 0.0:
            for r in range(n):
                de[r] = (_spline(fem, r, yn[0], cp[_Z0], cp[_IHZ])[0] * yn[1]
                         - e0[r] + w1[r] * h)
            for r in range(n):
                di = 0.0
                for q in range(n):
                    di += Rinv[r, q] * de[q]
                ecur = max(ecur, abs(di) / (atol_i + rtol * abs(i0[r])))
        err = math.sqrt((err + ecur * ecur) / 5.0)
        if err <= 1.0:
            t += h
            for r in range(4):
                y[r] = yn[r]
            _currents(h, iss, ib, cv, V, lam, cur, dcur)
            for r in range(n):
                i0[r] = cur[r]
            acc += 1
            fac = min(6.0, 0.9 * err ** -0.25) if err > 0.0 else 6.0
            # a step trimmed to an edge must not shrink the controller's step
            h_ctrl = h * fac if fac < 1.0 else max(h_ctrl, h * fac)
        else:
            h_ctrl = h * (max(0.2, 0.9 * err ** -0.25) if math.isfinite(err) else 0.1)
            rej += 1
            if h_ctrl < h_min:
                return 2, acc, rej
    out[0], out[1], out[2 + n], out[3 + n] = y[0], y[1], y[2], y[3]
    for r in range(n):
        out[2 + r] = i0[r]
    for r in range(out.shape[0]):
        if not math.isfinite(out[r]):
            return 1, acc, rej
    return 0, acc, rej


# ----------------------------------------------------------------- wrapper
def spline_coefficients(z_grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Local cubic coefficients (N-1, 4), ascending powers of (z - z_k), of a
    not-a-knot cubic spline through ``values`` on the uniform ``z_grid``."""
    c = CubicSpline(z_grid, values).c  # (4, N-1), descending powers
    return np.ascontiguousarray(c[::-1].T)


class MagneticStepper:
    """Advance the actuator state by one control sample of ``dt`` seconds.

    ``params``: :class:`~kickcatch_ros.magnetic.model.ModelParams`; ``dt`` in
    [1e-4, 2e-3] s (default 0.5 ms = 2 kHz; 1e-5..1e-2 accepted). ``rtol`` and
    ``atol`` (for [z, z_dot, d, d_dot] in m, m/s, m, m/s) bound the local
    error per substep of the mechanics, ``atol_i`` (A) the coil-current lag
    behind the back-EMF, ``r_gap`` (1) the free piezo's extra tolerance per
    metre of gap; more than ``max_substeps`` substeps in one sample, or one
    shorter than ``h_min`` (s), is a divergence. :meth:`step` is a pure
    function of its arguments (no step-size memory between samples), hence
    deterministic.
    """

    def __init__(self, params: ModelParams, dt: float = 5e-4, rtol: float = 1e-6,
                 atol=(1e-11, 1e-7, 1e-11, 1e-7), atol_i: float = 1e-7, r_gap: float = 1e-3,
                 h_min: float = 1e-11, max_substeps: int = 20000) -> None:
        if not 1e-5 <= dt <= 1e-2:
            raise ValueError(f"dt = {dt} s is outside [1e-5, 1e-2] s")
        self.params, self.dt = params, float(dt)
        self._data = self._pack(params, self.dt, rtol, atol, atol_i, r_gap, h_min,
                                max_substeps)
        self._no_wave = (np.zeros(7), np.zeros(2))
        self._wave_key, self._wave_val = None, self._no_wave
        self.last_substeps = (0, 0)

    @staticmethod
    def _pack(params, dt, rtol, atol, atol_i, r_gap, h_min, max_substeps) -> np.ndarray:
        """All constants of the kernel in one float vector (layout: _H* indices)."""
        a, fo = params.act, params.forces
        zg = np.asarray(fo.z_grid, dtype=float)
        hz = (zg[-1] - zg[0]) / (len(zg) - 1)
        if not np.allclose(np.diff(zg), hz, rtol=1e-6, atol=0.0):
            raise ValueError("the stepper needs force tables on a uniform z grid")
        fpm = spline_coefficients(zg, np.asarray(fo.F_pm_table, dtype=float).sum(axis=0))
        fem = np.stack([spline_coefficients(zg, row)
                        for row in np.atleast_2d(np.asarray(fo.f_em_table, dtype=float))])
        lam, V = np.linalg.eig(params.A_i)
        if np.max(np.abs(lam.imag)) > 0 or np.max(lam.real) >= 0:
            raise ValueError("-L^-1 R must have real negative eigenvalues")
        V = V.real
        head = np.zeros(_HEAD)
        head[:_NCP] = (a.pm_mass, a.g, a.c_f, a.M, a.k_A, a.c_A, params.gain, a.k_c, a.F_star,
                       a.r_d, a.tube_cap, zg[0], 1.0 / hz, float(a.back_emf), zg[0], zg[-1],
                       math.sqrt(a.k_A / a.M))
        head[_HN], head[_HNINT], head[_HDT] = params.n, len(zg) - 1, dt
        head[_HRTOL], head[_HHMIN], head[_HMAX] = rtol, h_min, max_substeps
        head[_HATOL:_HATOL + 4] = atol
        head[_HRGAP], head[_HATOLI] = r_gap, atol_i
        return np.concatenate([head, lam.real, V.ravel(), np.linalg.inv(V).ravel(),
                               np.linalg.inv(params.R).ravel(), params.L.ravel(), fpm.ravel(),
                               fem.ravel()])

    def _waveform(self, t0: float, waveform):
        """Kernel form (wave = [mode, amp, tau1, tau2, t_start, t_end, dt_w], samples)."""
        if waveform is None or t0 >= getattr(waveform, "end_time", np.inf):
            return self._no_wave
        if isinstance(waveform, (KickWaveform, SampledWaveform)):
            if waveform is not self._wave_key:  # frozen, so cache per object
                self._wave_key, self._wave_val = waveform, self._fixed_waveform(waveform)
            return self._wave_val
        # any object with voltage(t): piecewise-linear through knots <= 10 us apart
        k = max(2, int(math.ceil(self.dt / 1e-5)))
        tk = t0 + self.dt * np.arange(k + 1) / k
        vk = np.asarray(waveform.voltage(tk), dtype=float)
        if vk.shape != tk.shape or not np.all(np.isfinite(vk)):
            raise StepperError("piezo waveform returned non-finite or misshaped voltages")
        return np.array([_W_LIN, 0.0, 0.0, 0.0, t0, t0 + self.dt, self.dt / k]), vk

    @staticmethod
    def _fixed_waveform(w):
        if isinstance(w, KickWaveform):
            return (np.array([_W_KICK, w.amplitude, w.tau1, w.tau2, w.t_start, w.end_time, 1.0]),
                    np.zeros(2))
        if not w.samples:
            return np.zeros(7), np.zeros(2)
        return np.array([_W_ZOH, 0.0, 0.0, 0.0, w.t_start, w.end_time, w.dt]), w.array

    def step(self, t0: float, x, u_coil, waveform=None) -> np.ndarray:
        """State (n + 4,) at t0 + dt from state ``x`` (n + 4,) at ``t0`` (s).

        ``u_coil`` (n,) coil volts held over the sample; ``waveform`` None or
        an object with ``voltage(t)`` (piezo volts, evaluated inside the
        sample). Raises :class:`StepperError` on a non-finite input or when
        the integration diverges, never returns non-finite values.
        """
        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u_coil, dtype=np.float64)
        if x.shape != (self.params.nx,) or u.shape != (self.params.n,):
            raise StepperError(f"expected x of shape ({self.params.nx},) and u_coil "
                               f"({self.params.n},), got {x.shape} and {u.shape}")
        wave, ws = self._waveform(t0, waveform)
        status, acc, rej, out = _entry(float(t0), x, u, wave, ws, self._data)
        self.last_substeps = (acc, rej)
        if status:
            raise StepperError(f"stepper failed at t = {t0!r} s: {_STATUS[status]} "
                               f"after {acc} substeps ({rej} rejected)")
        return out
