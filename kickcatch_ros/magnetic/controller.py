"""Flatness-based cascade controller of the magnetic actuator (first paper, Section 2.2.2).

No rclpy here. Units SI; state x = [z, z_dot, i_1..i_n, d, d_dot] (m, m/s, A, m, m/s);
flat state xi = [z, z', z''] (m, m/s, m/s^2), virtual input v = z''' (m/s^3).

Structure (Figure 2 of the paper)
---------------------------------
* Flatness inverse and current distribution, eqs. (7), (21)-(24): F_em = m (z'' + g) +
  c_f z' - F_pm(z), i = r f_em(z), r = F_em / |f_em|^2, the minimum-norm currents giving
  the force F_em; defined once in :mod:`kickcatch_ros.magnetic.flatness` (``flat_currents``,
  the planner's i_pred). Discrete eq. (26) below applies its ``flat_force`` to sample-mean
  forces, written out in the compiled kernel (``tests/magnetic/test_flatness.py`` compares them).
* Inner current loop, eqs. (17)-(19): u = -K_i i + S_i w.
* Feedback linearisation, eqs. (20), (25), (26), and the outer law (27):
  v = z_ref''' + K_z (xi_ref - xi).

Continuous design (Table 4), :func:`continuous_design`
------------------------------------------------------
K_i places eig(-L^-1 (R + K_i)) at p_i. For n inputs the placement is not
unique; Table 4's K_i is the one whose closed-loop matrix is in real modal form,
L^-1 (R + K_i) = [[400, 100], [-100, 400]] 1/s ("modal", default): it gives the
off-diagonals 1.19 and 0.41 exactly; the diagonals -279.64 / -279.24 against the
printed -280.3 / -279.8 differ by the resistance: K_ii = (L M)_ii - R, and Table 3's
wire geometry gives R = 281.55 Ohm (printed 281), i.e. -280.19 / -279.79.
``scipy.signal.place_poles`` (YT) returns the same gain with the coil indices
swapped, [[-279.24, 0.41], [1.19, -279.64]] ("place"). K_z by pole placement on the triple
integrator is [7.5e6, 1.1e5, 550] (1/s^3, 1/s^2, 1/s, order [z, z', z'']); Table 4
prints [7500, 110, 0.5] x 10^3, the last entry rounded (550 = sum of -p_z).
Two misprints are corrected: eq. (19) as printed, S_i = [L (K_i+R)^-1 L^-1]^-1 =
L (K_i+R) L^-1, has no unit DC gain unless L and K_i + R commute (they do not
here); the prefilter that gives stationary accuracy, and that eq. (26) itself
assumes, is S_i = K_i + R (kept: :attr:`ContinuousDesign.S_i`; the printed form
is :attr:`ContinuousDesign.S_i_eq19`). Eq. (26) has c_f z' in the numerator;
differentiating eq. (7) gives c_f z'', which is used.

Why a discrete design (:func:`discrete_design`)
-----------------------------------------------
L/R is 7-21 us (eigenvalues of -L^-1 R: -4.8e4 and -1.5e5 1/s), the sample is
T = 0.5 ms: over one zero-order-hold sample the open coil settles completely,
Phi = exp(-L^-1 R T) ~ 2e-11, Gamma ~ R^-1. Table 4's K_i ~ -R cancels R to 0.5 %
in continuous time; run naively at 2 kHz, u_k = -K_i i_k + S_i w_k gives the
sampled loop Phi - Gamma K_i with eigenvalues 0.997 and 0.992, i.e. -5.9 and
-16 1/s instead of -400 +- 100i (and a 0.5 % resistance error makes it
unstable). Instead:

* Inner loop: the sampled coils i_{k+1} = Phi i_k + Gamma (u_k - e_k) (exact
  ZOH; e = back-EMF f_em z', compensated) get u_k = -K_d i_k + S_d w_k + e_k
  with K_d = Gamma^-1 (Phi - A_d), S_d = Gamma^-1 (I - A_d), A_d = expm(A_cl T),
  A_cl = -L^-1 (R + K_i) the continuous closed loop. Then i_{k+1} = A_d i_k +
  (I - A_d) w_k: at every sample instant exactly the continuous closed loop of
  Table 4 with w held; eigenvalues exp(p_i T) = 0.8177 +- 0.0409i.
* Linearisation (discrete eq. 26): the coil settles within tens of us, so the
  proof mass sees the current i(tau) = i_ss + exp(A tau)(i_k - i_ss), i_ss =
  R^-1 (u - e). r_k (w_k = r_k f_em) is chosen so that the sample-mean force
  F_pm + f_em . i equals m (a_k + g - b) + c_f z'_mid, where F_pm and f_em are
  Simpson means along the predicted path z(tau) (with the jerk of the magnet
  forces, see below), and the current transient meets f_em at the sample start.
  The demanded sample-mean acceleration a_k is then delivered in one sample.
* Outer loop: a_k is the acceleration over [t_k, t_k+1), so the sampled flat
  system with xi_k = [z_k, z'_k, a_{k-1}] and a_k = a_{k-1} + T v_k is
  xi_{k+1} = Phi_z xi_k + Gamma_z v_k, Phi_z = [[1, T, T^2/2], [0, 1, T], [0, 0, 1]],
  Gamma_z = [T^3/2, T^2, T] (a acts from the start of the sample, hence not the
  ZOH triple integrator [T^3/6, T^2/2, T]). K_zd places eig(Phi_z - Gamma_z K_zd)
  at exp(p_z T) = 0.9037 +- 0.0452i, 0.9277; K_zd = [6.54e6, 9.60e4, 481].
  The reference enters as xi_ref,k = [z_r(t_k), z_r'(t_k), a_r,k-1] with the
  sample-mean a_r,k = (z_r'(t_{k+1}) - z_r'(t_k)) / T, v_ff = (a_r,k - a_r,k-1) / T.
* Within a sample the acceleration ramps: the magnet stiffness dF/dz ~ 0.5 N/m
  times z' ~ 0.1 m/s gives a jerk j up to ~1.5e4 m/s^3, and the reference ramps
  with its own jerk j_ref. Equal sample means of the acceleration then move z
  differently by (j_ref - j) T^3/12 per sample (160 nm; the loop's DC gain of 29
  turned it into a 4 um lag). The velocity reference is shifted by
  c_k = (j - j_ref) T^2/12 (j: the model jerk over the previous sample) and a_r
  by (c_k - c_k-1)/T, which brings the noise-free tracking error from 4 um to
  0.4 um; the observer's prediction carries the same -j T^3/12 term.
* Delay (``command_delay`` = d samples, 0..MAX_COMMAND_DELAY): in lock step the
  plant applies the command computed from the sample at t_k over [t_k, t_k+1), no
  delay. In real time (and on a rig) the plant applies the command answering t_k
  from t_k+d on (contract: msg_schemas/README.md); until then it applies the d
  commands sent before. The controller predicts the observer and the coil
  currents across those d samples with exactly those commands (known: it sent
  them) and computes the command for the state at t_k+d, so the loop is the
  delay-free design shifted by d samples (a Smith predictor on the exactly known
  coil model). Uncompensated, one sample of delay raised the peak tracking error of
  a 40 ms move from 4.6 um to 245-524 um.
  A sample that never arrived (:meth:`MagneticController.missed`) is predicted
  with the command the plant held over it. A measurement latency (plant
  ``sensors.latency_samples`` > 0) is not compensated.

Observer (:class:`ForceModelObserver`)
--------------------------------------
Extended Kalman filter on s = [z, z', b] (b: acceleration bias, m/s^2, random
walk, absorbing slow force-model errors). Prediction with the same sample-mean
model acceleration and jerk the controller uses (applied voltages, measured
currents, the force tables); measurement: position only. Tuning
(:class:`ControllerSettings`): measurement variance sigma_z^2 + q^2/12 (2 um
noise, 0.5 um quantisation, the plant's); white acceleration noise sigma_a =
0.5 m/s^2 (model and 10 uA current-noise errors are ~0.05 m/s^2; 0.5 keeps the
filter responsive to unmodelled forces); bias random walk 5 m/s^2/sqrt(s). With
these the velocity error is ~0.5 mm/s rms (1.8 mm/s max) in a transition and
the position error ~1 um rms. A kick is an unknown impulse: for 0.5 ms after
its onset the filter adds a velocity impulse of 2 m/s (1 sigma) at a uniformly
random time in the sample, then re-acquires z' from the positions (about 5 mm/s
error one sample later). Resting on the piezo (within 3 sigma_z of it, slower
than 10 mm/s, net model force downward) the piezo carries the load: z holds,
z' = 0, b is frozen; the first lifting sample leaves out the current transient
(the contact carries it). z'' = model acceleration of the last sample + b.

Sequencer (:meth:`MagneticController.start`, :meth:`MagneticController.step`)
-----------------------------------------------------------------------------
'rest' (u = 0) -> [optional 'kick': the kick request is output once, coils off
for T_kick] -> 'track' (trajectory time 0 = first tracking sample) -> 'settle'
(hold xi_f until |z_hat - z_f| <= settle_pos_tol and |z'_hat| <= settle_speed_tol
for settle_dwell) -> 'rest'. A settle that exceeds settle_timeout also ends in
'rest', flagged ``settle_timed_out``. Voltages are always clipped to
+-act.coil_u_max; a non-finite measurement gives u = 0 (observer predicts only).

Implementation
--------------
This module keeps the design, the sequencer, the queue of sent commands and the
state; the per-sample arithmetic -- the observer's update and prediction, the forces
along the predicted path (Simpson nodes), the mean-force map, the reference, eqs.
(27), (26), (18) and the coil prediction -- is compiled with numba in
:mod:`kickcatch_ros.magnetic.controller_kernels`, one short function per step above,
the same operations in the same order. The numpy version it replaced (frozen in
``tests/_controller_reference.py``; ``tests/magnetic/test_controller_speed.py`` checks that
both agree to rounding, 1e-9 relative, sample by sample) spent ~130-145 us per
tracking sample on ufunc dispatch, floating-point status checks and allocations
of 2-element arrays; now ~20 us (CPU, p50, Setup 1, plant stepping between the
calls, 2-core machine; ``bench/bench_controller.py`` prints both). The
constructor compiles the kernels in a fresh checkout (~8 s) or loads numba's cache
(~0.2 s), so that the first sample does not.
"""
from __future__ import annotations

import math
from bisect import bisect_right
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from scipy.linalg import expm
from scipy.signal import place_poles

from kickcatch_ros.magnetic import controller_kernels as kernels
from kickcatch_ros.magnetic.flatness import model_acceleration
from kickcatch_ros.magnetic.kick import NO_KICK, Kick, require_kick
from kickcatch_ros.magnetic.params import MagneticActuator
from kickcatch_ros.settings import ParamSpec, validated

_F64 = np.dtype(np.float64)

TABLE4_POLES_I = (-400 + 100j, -400 - 100j)       # 1/s, p_i of Table 4
TABLE4_POLES_Z = (-200 + 100j, -200 - 100j, -150 + 0j)  # 1/s, p_z of Table 4
MODES = ("rest", "kick", "track", "settle")
MAX_COMMAND_DELAY = 4   # samples between a measurement and the application of its command
FLOOR_SPEED = 0.01  # m/s, below this an estimate at the piezo counts as resting on it


# -------------------------------------------------------------- continuous design
def closed_loop_matrix(poles) -> np.ndarray:
    """Real block-diagonal matrix with eigenvalues ``poles`` (1/s).

    A pair s +- jw gives the block [[s, -w], [w, s]]; a real pole a diagonal entry.
    """
    poles = [complex(p) for p in poles]
    n = len(poles)
    A = np.zeros((n, n))
    k, used = 0, [False] * n
    for j, p in enumerate(poles):
        if used[j]:
            continue
        used[j] = True
        if abs(p.imag) < 1e-12 * max(1.0, abs(p)):
            A[k, k] = p.real
            k += 1
            continue
        mate = next((q for q in range(j + 1, n) if not used[q]
                     and abs(poles[q] - p.conjugate()) < 1e-9 * abs(p)), None)
        if mate is None:
            raise ValueError(f"pole {p} has no complex conjugate in {poles}")
        used[mate] = True
        s, w = p.real, abs(p.imag)
        A[k:k + 2, k:k + 2] = [[s, -w], [w, s]]
        k += 2
    return A


def default_inner_poles(n: int) -> tuple[complex, ...]:
    """Table 4's p_i for n = 2; for other n the same pair repeated (and -400 if n is odd)."""
    poles: list[complex] = []
    while len(poles) + 2 <= n:
        poles += list(TABLE4_POLES_I)
    if len(poles) < n:
        poles.append(-400 + 0j)
    return tuple(poles)


@dataclass(frozen=True)
class ContinuousDesign:
    """Continuous-time cascade gains (Table 4).

    ``K_i`` (n, n) V/A, eq. (18); ``S_i`` = K_i + R (n, n) V/A (unit DC gain);
    ``S_i_eq19`` (n, n) V/A, eq. (19) as printed; ``A_cl`` = -L^-1 (R + K_i) (n, n) 1/s;
    ``K_z`` (3,) [1/s^3, 1/s^2, 1/s] of eq. (27).
    """

    K_i: np.ndarray
    S_i: np.ndarray
    S_i_eq19: np.ndarray
    A_cl: np.ndarray
    K_z: np.ndarray
    poles_i: tuple
    poles_z: tuple


def continuous_design(act: MagneticActuator, poles_i=None, poles_z=TABLE4_POLES_Z,
                      method: str = "modal") -> ContinuousDesign:
    """Pole placement of the inner (eqs. 17-19) and outer (eqs. 25, 27) loops.

    ``method`` "modal": A_cl in real modal form (reproduces Table 4's K_i);
    "place": ``scipy.signal.place_poles`` on (-L^-1 R, L^-1).
    """
    L, R = act.inductance_h, act.resistance_ohm
    L_inv = np.linalg.inv(L)
    poles_i = tuple(default_inner_poles(act.n_coils) if poles_i is None else poles_i)
    if len(poles_i) != act.n_coils:
        raise ValueError(f"{len(poles_i)} inner poles for {act.n_coils} coils")
    if method == "modal":
        A_cl = closed_loop_matrix(poles_i)
        K_i = -L @ A_cl - R
    elif method == "place":
        K_i = place_poles(-L_inv @ R, L_inv, np.array(poles_i)).gain_matrix
        A_cl = -L_inv @ (R + K_i)
    else:
        raise ValueError(f"unknown inner design method '{method}'")
    A_z, B_z = np.diag([1.0, 1.0], 1), np.array([[0.0], [0.0], [1.0]])
    K_z = place_poles(A_z, B_z, np.array(poles_z)).gain_matrix[0]
    S_19 = np.linalg.inv(L @ np.linalg.inv(K_i + R) @ L_inv)
    return ContinuousDesign(K_i, K_i + R, S_19, A_cl, K_z, poles_i, tuple(poles_z))


# ---------------------------------------------------------------- discrete design
@dataclass(frozen=True)
class DiscreteDesign:
    """Sampled-data realisation at period ``dt`` (s); see the module doc.

    Coils: ``Phi``, ``Gamma`` (exact ZOH, Gamma in A/V), ``Psi`` (interval mean),
    ``R_inv``; inner law ``K_d``, ``S_d`` (V/A), closed loop ``A_d``; mean-current
    map ``P``, ``Q`` (i_bar = P i_k + Q w_k). Outer: ``Phi_z`` (3, 3), ``Gamma_z`` (3,),
    ``K_zd`` (3,) [1/s^3, 1/s^2, 1/s]. All (n, n) unless stated.
    """

    dt: float
    Phi: np.ndarray
    Gamma: np.ndarray
    Psi: np.ndarray
    R_inv: np.ndarray
    A_d: np.ndarray
    K_d: np.ndarray
    S_d: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    Phi_z: np.ndarray
    Gamma_z: np.ndarray
    K_zd: np.ndarray
    continuous: ContinuousDesign

    @property
    def inner_poles(self) -> np.ndarray:
        """Eigenvalues of the sampled coil loop Phi - Gamma K_d."""
        return np.linalg.eigvals(self.Phi - self.Gamma @ self.K_d)

    @property
    def outer_poles(self) -> np.ndarray:
        """Eigenvalues of Phi_z - Gamma_z K_zd."""
        return np.linalg.eigvals(self.Phi_z - np.outer(self.Gamma_z, self.K_zd))


def sampled_flat_system(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi_z (3, 3), Gamma_z (3,)) of xi_k = [z_k, z'_k, a_{k-1}], a_k = a_{k-1} + dt v_k."""
    T = dt
    return (np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]]),
            np.array([T ** 3 / 2, T * T, T]))


def discrete_design(act: MagneticActuator, dt: float, poles_i=None,
                    poles_z=TABLE4_POLES_Z, method: str = "modal") -> DiscreteDesign:
    """Discrete inner and outer loops whose sampled poles are exp(p dt) (module doc)."""
    cd = continuous_design(act, poles_i, poles_z, method)
    L, R = act.inductance_h, act.resistance_ohm
    n = act.n_coils
    A = -np.linalg.solve(L, R)
    I = np.eye(n)
    Phi = expm(A * dt)
    R_inv = np.linalg.inv(R)
    Gamma = (I - Phi) @ R_inv
    Psi = np.linalg.solve(A, Phi - I) / dt
    A_d = expm(cd.A_cl * dt)
    G_inv = np.linalg.inv(Gamma)
    K_d, S_d = G_inv @ (Phi - A_d), G_inv @ (I - A_d)
    P = Psi - (I - Psi) @ R_inv @ K_d
    Q = (I - Psi) @ R_inv @ S_d
    Phi_z, Gamma_z = sampled_flat_system(dt)
    K_zd = place_poles(Phi_z, Gamma_z[:, None], np.exp(np.array(poles_z) * dt)).gain_matrix[0]
    return DiscreteDesign(dt, Phi, Gamma, Psi, R_inv, A_d, K_d, S_d, P, Q, Phi_z, Gamma_z,
                          K_zd, cd)


# --------------------------------------------------------------------- settings
_S = "controller."
CONTROLLER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(_S + "inner_poles_re", "float[]",
              "1/s, real parts of p_i (Table 4; unset: that pair per two coils)", -1e6, 0.0,
              default=[p.real for p in TABLE4_POLES_I]),
    ParamSpec(_S + "inner_poles_im", "float[]", "1/s, imaginary parts of p_i", -1e6, 1e6,
              default=[p.imag for p in TABLE4_POLES_I]),
    ParamSpec(_S + "outer_poles_re", "float[]", "1/s, real parts of p_z (Table 4)", -1e6, 0.0,
              default=[p.real for p in TABLE4_POLES_Z]),
    ParamSpec(_S + "outer_poles_im", "float[]", "1/s, imaginary parts of p_z", -1e6, 1e6,
              default=[p.imag for p in TABLE4_POLES_Z]),
    ParamSpec(_S + "inner_design", "str", "modal (Table 4's K_i) or place (scipy YT)",
              choices=("modal", "place"), default="modal"),
    ParamSpec(_S + "t_kick_s", "float", "s, T_kick of Table 4 (coils off after a kick)", 0.0,
              0.1, default=1e-3),
    ParamSpec(_S + "settle_pos_tol_m", "float", "m, |z_hat - z_f| to switch off", 1e-7, 1e-3,
              default=10e-6),
    ParamSpec(_S + "settle_speed_tol_m_per_s", "float", "m/s, |z'_hat| to switch off", 1e-5, 1.0,
              default=5e-3),
    ParamSpec(_S + "settle_dwell_s", "float", "s, both tolerances held this long", 0.0, 1.0,
              default=10e-3),
    ParamSpec(_S + "settle_timeout_s", "float", "s, give up holding after this long", 1e-3,
              100.0, default=0.5),
    ParamSpec(_S + "observer.position_noise_m", "float", "m, 1-sigma sensor noise", 1e-9, 1e-3,
              default=2e-6),
    ParamSpec(_S + "observer.position_resolution_m", "float", "m, sensor quantisation", 0.0,
              1e-3, default=5e-7),
    ParamSpec(_S + "observer.accel_noise_m_per_s2", "float", "m/s^2, model-force error 1-sigma",
              1e-6, 1e5, default=0.5),
    ParamSpec(_S + "observer.bias_walk_m_per_s2_sqrt_s", "float",
              "m/s^2/sqrt(s), bias random walk (0 = no bias state)", 0.0, 1e4, default=5.0),
    ParamSpec(_S + "observer.kick_velocity_noise_m_per_s", "float",
              "m/s, 1-sigma velocity impulse per sample while the piezo kicks", 0.0, 100.0,
              default=2.0),
    ParamSpec(_S + "observer.kick_impulse_time_s", "float",
              "s, how long after the kick onset the velocity noise applies", 0.0, 0.1,
              default=0.5e-3),
    ParamSpec(_S + "back_emf_compensation", "bool", "add f_em(z) z' to the coil voltage",
              default=True),
)


@dataclass(frozen=True)
class ControllerSettings:
    """Tuning of :class:`MagneticController` (SI units; see :data:`CONTROLLER_SPECS`)."""

    poles_i: tuple | None = None                # 1/s; None: Table 4 (default_inner_poles)
    poles_z: tuple = TABLE4_POLES_Z             # 1/s
    inner_design: str = "modal"
    t_kick: float = 1e-3                        # s
    settle_pos_tol: float = 10e-6               # m (5 sigma of the sensor)
    settle_speed_tol: float = 5e-3              # m/s
    settle_dwell: float = 10e-3                 # s
    settle_timeout: float = 0.5                 # s
    sigma_z: float = 2e-6                       # m
    z_resolution: float = 5e-7                  # m
    sigma_a: float = 0.5                        # m/s^2
    sigma_bias: float = 5.0                     # m/s^2/sqrt(s)
    sigma_v_kick: float = 2.0                   # m/s per sample
    kick_impulse_time: float = 0.5e-3           # s after the kick onset with sigma_v_kick
    back_emf_compensation: bool = True

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any]) -> "ControllerSettings":
        v = validated(flat, CONTROLLER_SPECS)
        q = lambda n: v[_S + n]  # noqa: E731 - short local accessor

        def poles(re, im):
            if len(q(re)) != len(q(im)):
                raise ValueError(f"{_S}{re} and {_S}{im} differ in length")
            return tuple(complex(a, b) for a, b in zip(q(re), q(im)))

        given = any(_S + k in flat for k in ("inner_poles_re", "inner_poles_im"))
        return cls(poles_i=poles("inner_poles_re", "inner_poles_im") if given else None,
                   poles_z=poles("outer_poles_re", "outer_poles_im"),
                   inner_design=q("inner_design"), t_kick=q("t_kick_s"),
                   settle_pos_tol=q("settle_pos_tol_m"),
                   settle_speed_tol=q("settle_speed_tol_m_per_s"),
                   settle_dwell=q("settle_dwell_s"), settle_timeout=q("settle_timeout_s"),
                   sigma_z=q("observer.position_noise_m"),
                   z_resolution=q("observer.position_resolution_m"),
                   sigma_a=q("observer.accel_noise_m_per_s2"),
                   sigma_bias=q("observer.bias_walk_m_per_s2_sqrt_s"),
                   sigma_v_kick=q("observer.kick_velocity_noise_m_per_s"),
                   kick_impulse_time=q("observer.kick_impulse_time_s"),
                   back_emf_compensation=q("back_emf_compensation"))


# --------------------------------------------------------------------- observer
class ForceModelObserver:
    """EKF on s = [z, z', b] (m, m/s, m/s^2) from positions and the force model.

    Call :meth:`reset` once, then per sample :meth:`update` (measured position)
    followed by :meth:`predict` (interval-mean model acceleration over the
    coming sample). See the module doc for the model and the tuning.
    """

    def __init__(self, dt: float, settings: ControllerSettings, z_floor: float):
        self.dt = dt
        self.r_meas = settings.sigma_z ** 2 + settings.z_resolution ** 2 / 12.0
        self.q_bias = settings.sigma_bias ** 2 * dt
        self.floor_top = z_floor + 3.0 * settings.sigma_z
        self.z_floor = z_floor
        T = dt
        self.G = np.array([T * T / 2, T, 0.0])
        self.Q_a = np.outer(self.G, self.G)   # per (m/s^2)^2 of acceleration noise
        self.Q_v = np.array([[T * T / 3.0, T / 2.0], [T / 2.0, 1.0]])   # per (m/s)^2 of impulse
        # the same constants for the compiled update/prediction (controller_kernels, which
        # forms Q_a = G G^T and Q_v from dt as above)
        self.consts = kernels.observer_constants(dt, self.q_bias, self.floor_top, z_floor,
                                                 FLOOR_SPEED)
        self.s = np.zeros(3)
        self.P = np.zeros((3, 3))
        self.a_model = 0.0   # model acceleration (without b) used over the last sample
        self.ready = False

    @property
    def s(self) -> np.ndarray:
        """State estimate [z, z', b] (3,) m, m/s, m/s^2; updated in place by the kernels."""
        return self._s

    @s.setter
    def s(self, value) -> None:
        self._s = np.array(value, dtype=float).reshape(3)

    @property
    def P(self) -> np.ndarray:
        """Covariance of s (3, 3); updated in place by the kernels."""
        return self._P

    @P.setter
    def P(self, value) -> None:
        self._P = np.array(value, dtype=float).reshape(3, 3)

    def reset(self, z: float, a_model: float, var_dz: float = 1e-6, var_b: float = 1.0) -> None:
        """Start at rest at z (m): b = -a_model (m/s^2), or 0 when resting on the piezo.

        ``var_dz`` ((m/s)^2) and ``var_b`` ((m/s^2)^2) are the initial variances.
        """
        self.s = np.array([z, 0.0, 0.0])
        on_floor = self.on_floor(a_model)
        b = 0.0 if on_floor or self.q_bias == 0.0 else -a_model
        self.s[2] = b
        self.P = np.diag([self.r_meas, var_dz, var_b if self.q_bias else 0.0])
        self.a_model = -b
        self.ready = True

    def reset_bias(self, var_b: float = 0.0) -> None:
        """Zero the bias (e.g. the mass leaves the piezo in a kick)."""
        self.s[2] = 0.0
        self.P[2, :] = self.P[:, 2] = 0.0
        self.P[2, 2] = var_b

    def update(self, z_meas: float) -> None:
        """Measurement update with one position sample (m).

        Gain k = P[:, 0] / (P[0, 0] + r), s += k (z_meas - z), P -= k P[0, :],
        symmetrised (:func:`controller_kernels.ekf_update`).
        """
        kernels.ekf_update(self._s, self._P, self.r_meas, float(z_meas))

    def predict(self, a_model: float, kappa: float, damp: float, sigma_a: float,
                jerk: float = 0.0, floor: bool = True, sigma_v: float = 0.0) -> None:
        """Advance over one sample with interval-mean model acceleration ``a_model`` (m/s^2).

        ``jerk`` (m/s^3) is its ramp within the sample (moves z by -jerk T^3/12);
        ``kappa`` = d a/d z (1/s^2) and ``damp`` = c_f/m (1/s) linearise it for
        the covariance; ``sigma_a`` (m/s^2) is the acceleration noise and
        ``sigma_v`` (m/s) that of a velocity impulse at a uniformly random time in
        the sample (a kick). With ``floor`` the piezo carries the mass while it
        rests there (module doc). With acc = a_model + b:

        * resting: z stays, z' = 0, and b has no effect (so it is not learnt there);
          P loses its z' row and column and gains sigma_a^2 Q_a;
        * else z += T z' + T^2/2 acc - T^3/12 jerk, z' += T acc (an inelastic landing
          on the piezo if z would pass it), P = F P F^T + sigma_a^2 Q_a + q_bias on b
          (+ sigma_v^2 Q_v on [z, z']), F the Jacobian with ``kappa`` and ``damp``.

        The arithmetic is :func:`controller_kernels.ekf_predict`.
        """
        self.a_model = kernels.ekf_predict(
            self._s, self._P, float(a_model), float(kappa), float(damp), float(sigma_a),
            float(jerk), bool(floor), float(sigma_v), self.consts)

    def on_floor(self, acc: float) -> bool:
        """Held by the piezo: within 3 sigma_z of it, slower than 10 mm/s, net ``acc`` down."""
        return self.s[0] <= self.floor_top and self.s[1] < FLOOR_SPEED and acc < 0.0

    def resting(self) -> bool:
        """On the piezo at rest now (no upward acceleration over the last sample)."""
        return (self.s[0] <= self.floor_top and abs(self.s[1]) < FLOOR_SPEED
                and self.ddz <= 0.0)

    @property
    def z(self) -> float:
        return float(self.s[0])

    @property
    def dz(self) -> float:
        return float(self.s[1])

    @property
    def bias(self) -> float:
        return float(self.s[2])

    @property
    def ddz(self) -> float:
        """Acceleration over the last sample, model + bias, m/s^2."""
        return self.a_model + float(self.s[2])


# ------------------------------------------------------------------- controller
class ReferenceSampler:
    """:meth:`Trajectory.at` with plain floats (the same formulas, ~10x faster).

    ``at(tq)`` -> (z, z', z'', v) in m, m/s, m/s^2, m/s^3. ``table`` (K, 5), rows
    [t, z, z', z'', v], is the same for the compiled controller
    (:func:`controller_kernels.reference_at`).
    """

    def __init__(self, traj):
        self.t = [float(x) for x in traj.t]
        self.rows = list(zip(*(np.asarray(a, dtype=float).tolist()
                               for a in (traj.z, traj.dz, traj.ddz, traj.v))))
        self.table = np.ascontiguousarray(np.column_stack([self.t, self.rows]), dtype=float)
        self.t_end = self.t[-1]
        zf, dzf, ddzf, _ = self.rows[-1]
        self.final = (zf, dzf, ddzf, 0.0)

    def at(self, tq: float) -> tuple[float, float, float, float]:
        if tq >= self.t_end:
            return self.final
        k = max(bisect_right(self.t, tq) - 1, 0)
        h = tq - self.t[k]
        z, dz, ddz, v = self.rows[k]
        return (z + dz * h + ddz * h * h / 2 + v * h ** 3 / 6, dz + ddz * h + v * h * h / 2,
                ddz + v * h, v)


@dataclass(frozen=True)
class KickRequest:
    """Ask the plant for a piezo kick of eq. (14): ``peak_voltage`` V from ``start_time`` s."""

    peak_voltage: float
    start_time: float


@dataclass
class ControlOutput:
    """Result of one :meth:`MagneticController.step`.

    ``u_coil`` (n,) V, saturated; ``kick`` a request (at most once per start) or None;
    ``mode`` one of :data:`MODES`; ``diagnostics`` a dict of floats/bools.
    """

    u_coil: np.ndarray
    kick: KickRequest | None
    mode: str
    diagnostics: dict = field(default_factory=dict)


class MagneticController:
    """Discrete flatness-based cascade controller with observer and transition sequencer.

    ``act`` actuator, ``forces`` its :class:`~kickcatch_ros.magnetic.forces.MagneticForces`,
    ``dt`` sample period (s), ``settings`` :class:`ControllerSettings`. Deterministic;
    all state lives in the instance.
    """

    def __init__(self, act: MagneticActuator, forces, dt: float = 5e-4,
                 settings: ControllerSettings | None = None, command_delay: int = 0):
        from kickcatch_ros.magnetic import model

        if command_delay not in range(MAX_COMMAND_DELAY + 1):
            raise ValueError(f"command_delay must be 0..{MAX_COMMAND_DELAY} samples, "
                             f"got {command_delay}")
        self.act, self.forces, self.dt = act, forces, float(dt)
        self.command_delay = command_delay
        self.settings = settings or ControllerSettings()
        s = self.settings
        self.design = discrete_design(act, self.dt, s.poles_i, s.poles_z, s.inner_design)
        self.n = act.n_coils
        self._emf = bool(s.back_emf_compensation and act.back_emf)
        z_floor = float(model.rest_state(model.ModelParams(act, forces))[0])
        self.observer = ForceModelObserver(self.dt, s, z_floor)
        # constants of the compiled per-sample arithmetic (controller_kernels.pack)
        self._C, self._M, self._tab = kernels.pack(forces, self.design, act,
                                                   self.observer.consts, float(s.sigma_a),
                                                   self._emf)
        self._sigma_v_kick = float(s.sigma_v_kick)
        self.mode = "rest"
        self._traj, self._T_f = None, 0.0   # the running trajectory and its T_f (s)
        self._pending: tuple | None = None
        self._i_pred = np.zeros(self.n)
        self._jerk_last = 0.0
        self._t_now = 0.0
        self._plan = (0.0, 0.0)   # (mean acceleration m/s^2, jerk m/s^3) of the last path
        # commands sent and not yet applied, oldest first, each with the path it was made
        # for; [0] is what the plant applies over the coming sample (module doc, Delay)
        self._queue = deque([(np.zeros(self.n), self._plan)] * max(command_delay, 1))
        self._warm_up()
        self._reset_sequence()

    # ---------------------------------------------------------------- sequencer
    def _reset_sequence(self) -> None:
        self._t0 = self._t_kick = self._t_settle = self._t_dwell = None
        self._a_ref_prev = math.nan   # a_r,k-1 (m/s^2); NaN: before the first sample
        self._c_prev = math.nan       # jerk correction c of the last sample (m/s); NaN: none
        self.settled = False
        self.settle_timed_out = False

    def start(self, trajectory, kick: Kick = NO_KICK) -> None:
        """Begin a transition at the next :meth:`step`: the kick (a :class:`Kick`, none or
        volts), then ``trajectory``."""
        kick = require_kick(kick)
        if kick.is_optimise:
            raise ValueError("the controller fires a kick of known voltage (or none), "
                             "not one still to be optimised: plan it first")
        if np.shape(trajectory.i_pred)[1] != self.n:
            raise ValueError("trajectory currents do not match the number of coils")
        self._pending = (trajectory, kick, ReferenceSampler(trajectory))

    def abort(self) -> None:
        """Coils off now (mode 'rest'), forget the transition."""
        self._pending, self._traj, self.mode = None, None, "rest"
        self._reset_sequence()

    @property
    def busy(self) -> bool:
        """True while a transition is pending or running."""
        return self._pending is not None or self.mode != "rest"

    def _advance_mode(self, t: float) -> KickRequest | None:
        kick = None
        if self._pending is not None:
            self._traj, planned, self._ref = self._pending
            self._T_f = self._traj.T_f   # s, read once (a numpy property)
            self._pending = None
            self._reset_sequence()
            if planned.is_volts:
                self.mode, self._t_kick = "kick", t
                kick = KickRequest(planned.voltage, t)
                self.observer.reset_bias(0.0)
            else:
                self.mode, self._t0 = "track", t
        if self.mode == "kick" and t >= self._t_kick + self.settings.t_kick - 1e-9:
            self.mode, self._t0 = "track", t
        if self.mode == "track" and t - self._t0 >= self._T_f - 1e-12:
            self.mode, self._t_settle = "settle", t
        if self.mode == "settle":
            self._check_settled(t)
        return kick

    def _check_settled(self, t: float) -> None:
        s, ob = self.settings, self.observer
        inside = (abs(ob.z - self._ref.final[0]) <= s.settle_pos_tol
                  and abs(ob.dz) <= s.settle_speed_tol)
        if not inside:
            self._t_dwell = None
        elif self._t_dwell is None:
            self._t_dwell = t
        if self._t_dwell is not None and t - self._t_dwell >= s.settle_dwell - 1e-12:
            self.mode, self.settled = "rest", True
        elif t - self._t_settle >= s.settle_timeout:
            self.mode, self.settle_timed_out = "rest", True

    # --------------------------------------------------------------------- step
    def step(self, t: float, position: float, currents) -> ControlOutput:
        """One sample: measured position (m) and currents (n,) A at time t (s).

        Returns the coil voltages to hold over [t + d dt, t + (d + 1) dt), d =
        ``command_delay`` (0: over [t, t + dt)); the sequencer, the reference and a
        kick request are then at t + d dt. A missing (None), non-finite or misshaped
        measurement gives zero voltages (mode unchanged).
        """
        position, i_meas = self._measurement(position, currents)
        if i_meas is None:
            return self._invalid_step(t)
        ob = self.observer
        if not ob.ready:
            ob.reset(position, self._accel(position, 0.0, i_meas))
        else:
            ob.update(position)
        saved = None
        if self.command_delay:
            # until t + d dt the plant applies the commands already sent: predict across them
            # (the observer's own prior moves on by one sample, the rest on a copy)
            self._hold_prediction(t, i_meas, *self._queue[0])
            saved = self._save() if self.command_delay > 1 else None
            for j in range(1, self.command_delay):
                self._hold_prediction(t + j * self.dt, self._i_pred, *self._queue[j])
            t, i_meas = t + self.command_delay * self.dt, self._i_pred
        kick = self._advance_mode(t)
        self._t_now = t
        z, dz, bias = ob.s.tolist()
        ddz = ob.a_model + bias   # ob.ddz
        diag: dict[str, Any] = {"valid": True, "z_hat": z, "dz_hat": dz, "ddz_hat": ddz,
                                "bias": bias}
        if self.mode in ("track", "settle"):
            u = self._control(t, i_meas, diag)
        else:
            u, self._plan = np.zeros(self.n), (ddz, 0.0)
        if saved is not None:
            self._restore(saved, kick is not None)
        self._queue.popleft()
        self._queue.append((u, self._plan))
        if not self.command_delay:
            self._hold_prediction(t, i_meas, u, self._plan)
        diag.update(settled=self.settled, settle_timed_out=self.settle_timed_out)
        return ControlOutput(u, kick, self.mode, diag)

    def _measurement(self, position, currents) -> tuple[float, np.ndarray | None]:
        """(position m, currents (n,) A) as float and float array; currents None if invalid."""
        position = math.nan if position is None else float(position)
        if not (type(currents) is np.ndarray and currents.dtype == _F64 and currents.ndim == 1
                and currents.flags.c_contiguous and currents.flags.writeable):
            # the kernels are compiled for writeable, contiguous float arrays
            currents = np.array(np.nan if currents is None else currents, dtype=float).ravel()
        return position, currents if kernels.valid_sample(position, currents, self.n) else None

    def _save(self) -> tuple:
        """The observer and prediction state, to predict ahead on a copy."""
        ob = self.observer
        return (ob.s.copy(), ob.P.copy(), ob.a_model, self._i_pred, self._jerk_last,
                self._t_now)

    def _restore(self, saved: tuple, kicked: bool) -> None:
        ob = self.observer
        ob.s, ob.P, ob.a_model, self._i_pred, self._jerk_last, self._t_now = saved
        if kicked:  # the kick's bias reset belongs to the real observer too
            ob.reset_bias(0.0)

    def missed(self, t: float) -> None:
        """The sample at t (s) never reached the controller: predict over it.

        The plant applied the command due then; in the slot that this sample's answer
        would have had it holds the newest command it has (the contract's real-time
        rule). The sequencer does not advance.
        """
        if self.observer.ready:
            self._hold_prediction(t, self._i_pred, *self._queue[0])
        last = self._queue[-1]
        self._queue.popleft()
        self._queue.append(last)

    def _invalid_step(self, t: float) -> ControlOutput:
        """No valid measurement: zero volts; the observer and the currents are predicted."""
        u = np.zeros(self.n)
        self._t_now = t
        if self.observer.ready:
            held = self._queue[0][0] if self.command_delay else u
            self._hold_prediction(t, self._i_pred, held, (self.observer.ddz, 0.0))
        self._queue.popleft()
        self._queue.append((u, self._plan))
        return ControlOutput(u, None, self.mode, {"valid": False})

    def _accel(self, z: float, dz: float, i_mean) -> float:
        return model_acceleration(z, dz, i_mean, self.forces, self.act)

    # ------------------------------------------------------ prediction (observer, coils)
    def _hold_prediction(self, t: float, i_k: np.ndarray, u: np.ndarray, plan: tuple) -> None:
        """Observer and currents over [t, t + dt) from currents ``i_k`` (n,) A, with the
        command ``u`` (n,) V the plant applies and the path ``plan`` it was made for.

        ``plan`` = (a m/s^2, jerk m/s^3): the path z(tau) = z + z' tau + a_0 tau^2 / 2 +
        jerk tau^3 / 6 (a_0 = a - jerk T / 2) from the present estimate, along which
        the magnet forces are taken as Simpson means (module doc, Linearisation).
        The interval-mean current of u (coil transient from i_k meeting f_em at the
        sample start, none while resting on the piezo) gives the sample-mean model
        acceleration and jerk; the observer predicts with them, and the currents at
        the sample end, Phi i_k + Gamma (u - e), become the next ``_i_pred``
        (:func:`controller_kernels.hold_prediction`).
        """
        self._t_now = t
        self._plan = plan
        floor, sigma_v = True, 0.0
        if self.mode == "kick":   # no floor; the kick's velocity impulse at first
            floor = False
            if t < self._t_kick + self.settings.kick_impulse_time - 1e-12:
                sigma_v = self._sigma_v_kick
        ob = self.observer
        i_next = np.empty(self.n)
        ob.a_model, self._jerk_last = kernels.hold_prediction(
            ob.s, ob.P, ob.a_model, i_k, u, plan[0], plan[1], floor, sigma_v, self._C,
            self._M, self._tab, i_next)
        self._i_pred = i_next

    # ------------------------------------------------------------------ control law
    def _control(self, t: float, i_k: np.ndarray, diag: dict) -> np.ndarray:
        """Outer law (27) on the sampled flat system, then discrete eq. (26) and inner law (18).

        Compiled as :func:`controller_kernels.control`: the reference xi_ref =
        [z_r, z_r', a_r,k-1] and v_ff at t (``reference``), eq. (27)
        v = v_ff + K_zd (xi_ref - xi_hat) and a_cmd = z''_hat + T v (``outer_law``),
        then r from the sample-mean force (26) and u = -K_d i_k + S_d r f_mid + e
        (18), saturated (``voltages``). The jerk correction of the reference (module
        doc) uses the model jerk of the previous sample; a second pass with the jerk
        at the new current changed the tracking error by < 0.05 um. ``i_k`` (n,) A the
        currents at t; returns u (n,) V and adds xi_ref (3,), v, a_cmd, r, F_em, jerk,
        saturated, tau to ``diag``.
        """
        ob, jerk = self.observer, self._jerk_last
        u = np.empty(self.n)
        tau, settle = float(t - self._t0), self.mode == "settle"
        (z_r, dz_r, a_prev, v, a_cmd, r, F_des, saturated, self._c_prev,
         self._a_ref_prev) = kernels.control(
            ob.s, ob.a_model, i_k, self._ref.table, tau, settle, jerk, self._c_prev,
            self._a_ref_prev, self._C, self._M, self._tab, u)
        self._plan = (a_cmd, jerk)
        diag.update(xi_ref=np.array([z_r, dz_r, a_prev]), v=v, a_cmd=a_cmd, r=r, F_em=F_des,
                    jerk=jerk, saturated=saturated, tau=t - self._t0)
        return u

    def _warm_up(self) -> None:
        """Call every kernel once on scratch data: numba compiles them (a fresh checkout) or
        loads its cache here, in the constructor, not in the first sample of a run."""
        ob = ForceModelObserver(self.dt, self.settings, self.observer.z_floor)
        ob.reset(self.observer.z_floor, 0.0)
        i, u = np.zeros(self.n), np.zeros(self.n)
        kernels.valid_sample(ob.z, i, self.n)
        ob.update(ob.z)
        ob.predict(0.0, 0.0, 0.0, 0.0)
        kernels.hold_prediction(ob.s, ob.P, 0.0, i, u, 0.0, 0.0, True, 0.0, self._C, self._M,
                                self._tab, np.empty(self.n))
        ref = np.zeros((2, 5))
        ref[1, 0] = self.dt
        kernels.control(ob.s, 0.0, i, ref, 0.0, False, 0.0, math.nan, math.nan, self._C,
                        self._M, self._tab, u)
