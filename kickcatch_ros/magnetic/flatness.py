"""Differential flatness of the magnetic actuator, first paper eqs. (7), (20)-(24) (no rclpy).

The one definition of the flat map and its inverse; the controller, the planner (its NLP
and its numeric checks) and the closed-loop tools call it from here.

Units SI. Flat output z (m); flat state xi = [z, z', z''] (m, m/s, m/s^2). Eq. (7) without
the contact force (the mass is clear of the piezo), for the total ring force F_pm(z) (N),
the coil force F_em = f_em(z) . i (N, f_em in N/A per coil, i in A) and damping c_f (N s/m):

    m z'' = F_pm(z) + F_em - c_f z' - m g

* forward, the last row of T(x) of eq. (20): :func:`acceleration`, :func:`model_acceleration`;
* inverse, eq. (7) solved for the coil force, :func:`flat_force`,
  F_em = m (z'' + g) + c_f z' - F_pm(z), then the minimum-norm currents of eqs. (21)-(24),
  :func:`min_norm_currents`, i = r f_em(z) with r = F_em / |f_em(z)|^2, which give f_em . i
  = F_em with the least i^T i. :func:`currents` is the two in one.

``cf_sign`` = -1 gives the currents of the time-mirrored motion (the planner's reversed
problem, Section 2.2.3: -c_f z' in F_em).

One formula, two array libraries
--------------------------------
:func:`flat_force`, :func:`min_norm_currents` and :func:`currents` are written once over a
backend (``ops``) that says how to evaluate the force model at z and |f|^2:

* :data:`NUMPY` -- ``forces`` a :class:`~kickcatch_ros.magnetic.forces.MagneticForces`
  (the splines of the force tables, as the plant and the controller use them); z a float
  or an array (N,), f_em then (n,) or (n, N); |f|^2 floored at :data:`TINY` (a 0/0 never
  reaches the currents). Wrappers: :func:`flat_currents`, :func:`distribute`.
* :data:`CASADI` -- ``forces`` a :class:`~kickcatch_ros.magnetic.forces.RbfForces` (the
  RBF fits of eq. 37 inside the planner's NLP); z, z', z'' CasADi SX/MX scalars; f_em a
  column (n, 1); |f|^2 without the floor, so that IPOPT sees a smooth expression (|f_em|^2
  is far from 0 over the tube). Wrapper: :func:`flat_currents_casadi`.

The controller's per-sample law is compiled with numba
(:mod:`kickcatch_ros.magnetic.controller_kernels`: ``voltages`` computes F_des by
:func:`flat_force` with the sample-mean forces of discrete eq. (26), ``hold_prediction`` the
model acceleration by :func:`acceleration`), the same operations in the same order;
``tests/magnetic/test_flatness.py`` checks that the kernels and this module agree.
"""
from __future__ import annotations

import numpy as np

TINY = 1e-30   # floor of |f_em|^2 (N^2/A^2) in the numpy backend


class _Numpy:
    """Force model: MagneticForces (splines); arrays: numpy."""

    name = "numpy"

    @staticmethod
    def F_pm(forces, z):
        """Total ring force (N): float for a float z, else the shape of z."""
        return forces.F_pm(z)

    @staticmethod
    def f_em(forces, z):
        """Force per ampere of each coil (N/A): (n,) for a float z, (n, N) for z (N,)."""
        return np.asarray(forces.f_em(z), dtype=float)

    @staticmethod
    def norm2(f):
        """|f|^2 (N^2/A^2) per column, floored at TINY: () for f (n,), (N,) for f (n, N)."""
        return np.maximum(np.sum(f * f, axis=0), TINY)


class _Casadi:
    """Force model: RbfForces (eq. 37); arrays: CasADi symbols (SX or MX)."""

    name = "casadi"

    @staticmethod
    def F_pm(rbf, z):
        """Total ring force (N) of the RBF fit, a CasADi scalar."""
        return rbf.F_pm.casadi(z)

    @staticmethod
    def f_em(rbf, z):
        """Force per ampere of each coil (N/A) of the RBF fits, a CasADi column (n, 1)."""
        return rbf.f_em_casadi(z)

    @staticmethod
    def norm2(f):
        """|f|^2 (N^2/A^2), a CasADi scalar (no floor: the NLP needs a smooth expression)."""
        import casadi as ca

        return ca.dot(f, f)


NUMPY = _Numpy()
CASADI = _Casadi()


# ------------------------------------------------------------------ the one definition
def flat_force(dz, ddz, F_pm, act, cf_sign=1.0):
    """Coil force F_em (N) that gives z'' (m/s^2) at speed z' (m/s) under the ring force
    F_pm (N): eq. (7) without contact solved for F_em, m (z'' + g) + cf_sign c_f z' - F_pm.

    Any array library: floats, numpy arrays of one shape, CasADi symbols.
    """
    return act.pm_mass * (ddz + act.g) + cf_sign * act.c_f * dz - F_pm


def acceleration(F_pm, F_em, dz, act):
    """z'' (m/s^2) of eq. (7) without contact for the ring force F_pm (N), the coil force
    F_em (N) and the speed z' (m/s); :func:`flat_force` is its inverse in F_em."""
    return (F_pm + F_em - act.c_f * dz) / act.pm_mass - act.g


def min_norm_currents(F_em, f, ops=NUMPY):
    """Eqs. (21)-(24): currents i = r f (A), r = F_em / |f|^2, for the force F_em (N) and the
    force per ampere f (N/A) of each coil: f . i = F_em with the least i^T i.

    numpy: F_em () with f (n,) -> (n,); F_em (N,) with f (n, N) -> (n, N). CasADi: f (n, 1).
    """
    return F_em / ops.norm2(f) * f


def currents(z, dz, ddz, forces, act, cf_sign=1.0, ops=NUMPY):
    """Flatness inverse: the minimum-norm currents (A) realising xi = [z, z', z''].

    ``forces`` the force model of ``ops`` (module doc); ``act`` the actuator (pm_mass kg,
    g m/s^2, c_f N s/m). numpy: z a float -> (n,), z (N,) -> (n, N) (coil-major, as f_em);
    CasADi: (n, 1).
    """
    f = ops.f_em(forces, z)
    return min_norm_currents(flat_force(dz, ddz, ops.F_pm(forces, z), act, cf_sign), f, ops)


# ---------------------------------------------------------------------- numpy wrappers
def flat_currents(xi, forces, act, cf_sign: float = 1.0) -> np.ndarray:
    """Flatness inverse with the spline force model: currents (A) realising xi.

    ``xi`` (3,) = [z, z', z''] (m, m/s, m/s^2) -> (n,); (N, 3) -> (N, n) (the planner's
    i_pred, a Trajectory's currents). ``forces`` a MagneticForces.
    """
    xi = np.asarray(xi, dtype=float)
    if xi.ndim == 1:
        return currents(float(xi[0]), xi[1], xi[2], forces, act, cf_sign)
    return currents(xi[:, 0], xi[:, 1], xi[:, 2], forces, act, cf_sign).T


def distribute(F_em, z, forces) -> np.ndarray:
    """Minimum-norm currents of eqs. (21)-(24), A, for the coil force F_em (N) at z (m).

    ``F_em`` and ``z`` scalars -> (n,); arrays of shape (N,) -> (N, n).
    """
    i = min_norm_currents(np.asarray(F_em, dtype=float), NUMPY.f_em(forces, z))
    return i if i.ndim == 1 else i.T


def model_acceleration(z: float, dz: float, i, forces, act) -> float:
    """z'' (m/s^2) of eq. (7) without contact at z (m), z' (m/s) for currents ``i`` (n,) A."""
    return acceleration(forces.F_pm(z), float(np.dot(forces.f_em(z), i)), dz, act)


# --------------------------------------------------------------------- CasADi wrapper
def flat_currents_casadi(z, dz, ddz, rbf, act, cf_sign=1.0):
    """Flatness inverse inside the planner's NLP: currents (n, 1) A, CasADi, at one sample
    z (m), z' (m/s), z'' (m/s^2) (SX/MX scalars) with the RBF fits ``rbf`` of eq. (37)."""
    return currents(z, dz, ddz, rbf, act, cf_sign, ops=CASADI)
