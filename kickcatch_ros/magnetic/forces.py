"""Magnetic force tables of the actuator (eqs. 7-9), their splines and RBF fits (eq. 37).

The paper precomputes F_pm,k(z) and f_em,k(z) with ANSYS Maxwell; here magpylib
computes them analytically. Geometry (see ``params/magnetic_actuator.yaml``):
``z`` is the height of the proof-mass centre; ring k is a ``CylinderSegment``
centred at ``act.ring_z[k]`` polarized (0, 0, ring_B[k]) T, the same way as the
proof mass (0, 0, B_p) T; solenoid k is a set of coaxial ``current.Circle``
loops filling its winding cross-section, centred at ``act.coil_z[k]``, carrying
``coil_turns`` ampere-turns in total for 1 A (positive current = +z field).

Force method ("charge", the default). The proof mass is uniformly magnetized
along z, M = B_p / mu0, so the exact force from any external field B is
``F_z = M * (int_top B_z dA - int_bottom B_z dA)`` (magnetic surface charges on
its end faces). magpylib gives B_z of the rings and loops at Gauss-Legendre
radii on both faces; the sources are axisymmetric, so one azimuth suffices.
``method="getft"`` instead calls ``magpylib.getFT`` on a meshed
``magnet.Cylinder`` moved along a path; it is kept as a cross-check only:
measured on Setup 1 (ring 1, 36 heights, against the exact charge result) its
error does not shrink when the mesh is refined -- 0.33 % at meshing (4,3,4),
1.1 % at (4,4,8), 0.30 % at (8,8,16), 0.09 % at 64 cells, 0.11 % at 125 --
because the equal-moment polar cells are not a convergent quadrature, and it
is 10-100x slower.

Resolution (convergence, measured on Setup 1 over the whole table): face
quadrature with 6 vs 12 radial nodes changes F_pm by 1.5e-15 N (of 3.5e-4 N
peak); we use 8. Coil loops sit on a Gauss-Legendre grid of the winding
cross-section (current weighted by the node weights), see :data:`COIL_GRID`.
Against a (16, 48) reference, the max f_em error relative to its peak is
1.0e-4 for (4, 8) loops, 2.0e-6 for (4, 12), 8.9e-8 for (4, 16) (used) and
6.6e-14 for (8, 32); the axial count matters because the proof mass passes
0.3 mm from the winding. Setup 4 (5 rings, 4 coils) takes about 2 s.
"""
from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.constants import mu_0
from scipy.interpolate import CubicSpline

from kickcatch_ros.magnetic.params import MagneticActuator
from kickcatch_ros.rig import default_cache_dir  # noqa: F401  (also this module's API)

log = logging.getLogger(__name__)

MU0 = mu_0  # the vacuum permeability magpylib uses (CODATA, scipy.constants)
FACE_NODES = 8  # Gauss-Legendre radii per end face of the proof mass
COIL_GRID = (4, 16)  # Gauss-Legendre loops (radial, axial) per solenoid
TABLE_VERSION = f"charge-v1-face{FACE_NODES}-coil{COIL_GRID[0]}x{COIL_GRID[1]}"


# ----------------------------------------------------------------------------- tables

def z_grid_of(act: MagneticActuator) -> np.ndarray:
    """Table heights in m: ``arange(z_min, z_max + step/2, step)``, shape (N,)."""
    return np.arange(act.z_min, act.z_max + act.z_step / 2, act.z_step)


def ring_sources(act: MagneticActuator) -> list:
    """One magpylib ``CylinderSegment`` per ring magnet (Table 1 size, Table 2 B and centre)."""
    import magpylib as magpy

    dim = (act.ring_r_in, act.ring_r_out, act.ring_height, 0.0, 360.0)
    return [magpy.magnet.CylinderSegment(polarization=(0.0, 0.0, b), dimension=dim,
                                         position=(0.0, 0.0, zc))
            for b, zc in zip(act.ring_B, act.ring_z)]


def coil_source(act: MagneticActuator, z_centre: float, grid: tuple[int, int] = COIL_GRID):
    """Solenoid as a ``Collection`` of ``Circle`` loops on a Gauss-Legendre grid.

    The loop currents are the quadrature weights of a uniform winding density;
    they sum to ``act.coil_turns`` A (the ampere-turns of 1 A in the wire).
    """
    import magpylib as magpy

    (xr, wr), (xz, wz) = (np.polynomial.legendre.leggauss(n) for n in grid)
    r = act.coil_r_in + (xr + 1) / 2 * (act.coil_r_out - act.coil_r_in)
    h = xz * act.coil_height / 2
    w = np.outer(wr, wz) / 4.0  # weights sum to 1
    loops = [magpy.current.Circle(current=act.coil_turns * w[i, j], diameter=2 * r[i],
                                  position=(0.0, 0.0, z_centre + h[j]))
             for i in range(len(r)) for j in range(len(h))]
    return magpy.Collection(loops)


def _face_charge_force(act: MagneticActuator, sources: list, z: np.ndarray) -> np.ndarray:
    """Exact vertical force in N on the proof mass at heights z, shape (len(sources), len(z))."""
    import magpylib as magpy

    x, w = np.polynomial.legendre.leggauss(FACE_NODES)
    r = (x + 1) / 2 * act.pm_radius
    area_w = 2 * np.pi * r * w * act.pm_radius / 2  # sum = pi R^2
    half = act.pm_height / 2
    zf = np.stack([z + half, z - half])  # (2, N) top, bottom face
    pts = np.stack(np.broadcast_arrays(r[None, None, :], 0.0, zf[:, :, None]), axis=-1)
    bz = magpy.getB(sources, pts.reshape(-1, 3), squeeze=False)[:, 0, 0, :, 2]
    bz = bz.reshape(len(sources), 2, len(z), FACE_NODES) @ area_w  # flux through faces, Wb
    return act.B_p / MU0 * (bz[:, 0] - bz[:, 1])


def _getft_force(act: MagneticActuator, sources: list, z: np.ndarray, meshing) -> np.ndarray:
    """Vertical force in N from ``magpylib.getFT`` on a meshed Cylinder on a path (cross-check)."""
    import magpylib as magpy

    pm = magpy.magnet.Cylinder(polarization=(0.0, 0.0, act.B_p),
                               dimension=(2 * act.pm_radius, act.pm_height))
    pm.position = np.c_[np.zeros_like(z), np.zeros_like(z), z]
    force, _ = magpy.getFT(sources, pm, meshing=meshing, eps=1e-5 * act.pm_height, squeeze=False)
    return force[:, :, 0, 2]


def compute_force_tables(act: MagneticActuator, z: np.ndarray | None = None, method: str = "charge",
                         meshing=64, coil_grid: tuple[int, int] = COIL_GRID):
    """Force tables on the height grid.

    Returns ``(z_grid, F_pm_table, f_em_table)``: z_grid in m, shape (N,);
    F_pm_table in N, shape (m_rings, N), vertical force of each ring (upward
    positive); f_em_table in N/A, shape (n_coils, N), force per ampere of each
    solenoid. ``z`` overrides the grid, ``method`` is "charge" (exact, default)
    or "getft" (meshed ``getFT`` with ``meshing``, for cross-checks only).
    """
    z = z_grid_of(act) if z is None else np.asarray(z, dtype=float)
    rings = ring_sources(act)
    coils = [coil_source(act, zc, coil_grid) for zc in act.coil_z]
    if method == "charge":
        table = _face_charge_force(act, rings + coils, z)
    elif method == "getft":
        table = _getft_force(act, rings + coils, z, meshing)
    else:
        raise ValueError(f"unknown force method '{method}'")
    m = len(rings)
    return z, table[:m], table[m:]


# ----------------------------------------------------------------------------- cache

def cache_path(act: MagneticActuator, cache_dir: str | Path | None = None) -> Path:
    """Cache file of ``act``'s tables: ``cache_dir / forces_<magnet_key>.npz``."""
    return Path(cache_dir or default_cache_dir()) / f"forces_{act.magnet_key()}.npz"


def _read_cache(path: Path, act: MagneticActuator):
    """Tables from ``path`` if it exists and matches ``act``, else None (with a warning)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as d:
            key, version = str(d["key"]), str(d["version"])
            z, fpm, fem = d["z_grid"], d["F_pm_table"], d["f_em_table"]
        expect = z_grid_of(act)
        ok = (key == act.magnet_key() and version == TABLE_VERSION and z.shape == expect.shape
              and np.allclose(z, expect, rtol=0, atol=1e-12)
              and fpm.shape == (len(act.ring_z), z.size) and fem.shape == (act.n_coils, z.size)
              and np.all(np.isfinite(fpm)) and np.all(np.isfinite(fem)))
    except Exception as exc:  # noqa: BLE001 - any unreadable file is recomputed
        log.warning("force cache %s is unreadable (%s); recomputing", path, exc)
        return None
    if not ok:
        log.warning("force cache %s does not match this actuator; recomputing", path)
        return None
    return z, fpm, fem


def _write_cache(path: Path, act: MagneticActuator, z, fpm, fem) -> None:
    """Write atomically: a temp file in the same directory, then ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, key=act.magnet_key(), version=TABLE_VERSION, z_grid=z,
                     F_pm_table=fpm, f_em_table=fem)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_forces(act: MagneticActuator, cache_dir: str | Path | None = None) -> "MagneticForces":
    """Force model of ``act``, from the cache or computed once and cached (see module doc)."""
    path = cache_path(act, cache_dir)
    tables = _read_cache(path, act)
    if tables is None:
        tables = compute_force_tables(act)
        try:
            _write_cache(path, act, *tables)
        except OSError as exc:
            log.warning("cannot write force cache %s (%s)", path, exc)
    return MagneticForces(*tables, rbf_centres=act.rbf_centres, rbf_width=act.rbf_width)


# ----------------------------------------------------------------------------- splines

class _UniformPPoly:
    """Piecewise polynomial on a uniform grid with fast scalar evaluation.

    ``c`` has scipy PPoly layout (k+1, N-1, n) (descending powers). Arguments
    are clamped to [x[0], x[-1]].
    """

    def __init__(self, x: np.ndarray, c: np.ndarray):
        self.x = np.asarray(x, dtype=float)
        self.x0, self.x1 = float(x[0]), float(x[-1])
        self.inv_h = (len(x) - 1) / (self.x1 - self.x0)
        self.last = len(x) - 2
        self.xs = self.x.tolist()
        self.c = np.ascontiguousarray(np.moveaxis(c, 1, 0))  # (N-1, k+1, n)
        # Plain-float rows[i][out] = coefficient tuple: Python floats beat numpy for one point.
        self.rows = [[tuple(col) for col in blk] for blk in np.moveaxis(self.c, 2, 1).tolist()]

    def _row(self, z: float):
        z = float(z)
        z = self.x0 if z < self.x0 else self.x1 if z > self.x1 else z
        i = int((z - self.x0) * self.inv_h)
        i = self.last if i > self.last else i
        return self.rows[i], z - self.xs[i]

    def scalar1(self, z: float) -> float:
        """Value of output 0 at scalar z."""
        rows, t = self._row(z)
        v = 0.0
        for a in rows[0]:
            v = v * t + a
        return v

    def scalar(self, z: float) -> np.ndarray:
        """Values of all n outputs at scalar z, shape (n,)."""
        rows, t = self._row(z)
        out = []
        for coef in rows:
            v = 0.0
            for a in coef:
                v = v * t + a
            out.append(v)
        return np.array(out)

    def array(self, z: np.ndarray) -> np.ndarray:
        """Values at heights z (any shape S), shape (n,) + S."""
        z = np.clip(np.asarray(z, dtype=float), self.x0, self.x1)
        i = np.minimum(((z - self.x0) * self.inv_h).astype(int), self.last)
        t = z - self.x[i]
        c = self.c[i]  # S + (k+1, n)
        v = c[..., 0, :]
        for j in range(1, c.shape[-2]):
            v = v * t[..., None] + c[..., j, :]
        return np.moveaxis(v, -1, 0)


def _ppoly(x: np.ndarray, table: np.ndarray, nu: int = 0) -> _UniformPPoly:
    """Cubic (not-a-knot) spline of table rows (n, N), or its derivative/antiderivative."""
    s = CubicSpline(x, table.T, axis=0)
    s = s.derivative(nu) if nu > 0 else s.antiderivative(-nu) if nu < 0 else s
    return _UniformPPoly(x, s.c)


def _is_scalar(z) -> bool:
    return isinstance(z, float) or np.ndim(z) == 0


@dataclass
class MagneticForces:
    """Spline-interpolated magnetic forces (eqs. 7-9), as the paper's lookup tables.

    ``z_grid`` (N,) in m, ``F_pm_table`` (m, N) in N per ring, ``f_em_table``
    (n, N) in N/A per solenoid. Cubic not-a-knot splines of the tables.
    ``rbf_centres``, ``rbf_width`` (m) are the eq. (37) defaults of :meth:`rbf`.
    Outside [z_grid[0], z_grid[-1]] every method evaluates at the clamped z
    (so F, f are constant there and dF, df keep the end slope), except U_pm,
    which continues linearly so that F_pm = -dU_pm/dz holds everywhere.
    """

    z_grid: np.ndarray
    F_pm_table: np.ndarray
    f_em_table: np.ndarray
    rbf_centres: int = 60
    rbf_width: float = 4.0e-4
    _F: _UniformPPoly = field(init=False, repr=False)
    _dF: _UniformPPoly = field(init=False, repr=False)
    _A: _UniformPPoly = field(init=False, repr=False)
    _f: _UniformPPoly = field(init=False, repr=False)
    _df: _UniformPPoly = field(init=False, repr=False)

    def __post_init__(self):
        z, total = self.z_grid, self.F_pm_table.sum(axis=0, keepdims=True)
        self._F, self._dF, self._A = (_ppoly(z, total, nu) for nu in (0, 1, -1))
        self._A0 = self._A.scalar1(0.0)
        self._f, self._df = (_ppoly(z, self.f_em_table, nu) for nu in (0, 1))

    @property
    def n_coils(self) -> int:
        return self.f_em_table.shape[0]

    def F_pm(self, z):
        """Total ring force in N (upward positive); float for scalar z, else shape of z."""
        return self._F.scalar1(z) if _is_scalar(z) else self._F.array(z)[0]

    def dF_pm(self, z):
        """dF_pm/dz in N/m; float for scalar z, else shape of z."""
        return self._dF.scalar1(z) if _is_scalar(z) else self._dF.array(z)[0]

    def U_pm(self, z):
        """Magnetic potential energy in J, F_pm = -dU_pm/dz, U_pm(0) = 0."""
        if _is_scalar(z):
            zc = min(max(z, self._F.x0), self._F.x1)
            return self._A0 - self._A.scalar1(zc) - self._F.scalar1(zc) * (z - zc)
        z = np.asarray(z, dtype=float)
        zc = np.clip(z, self._F.x0, self._F.x1)
        return self._A0 - self._A.array(zc)[0] - self._F.array(zc)[0] * (z - zc)

    def f_em(self, z):
        """Force per ampere of each solenoid in N/A: shape (n,) for scalar z, (n,) + shape(z) else."""
        return self._f.scalar(z) if _is_scalar(z) else self._f.array(z)

    def df_em(self, z):
        """d f_em / dz in N/(A m), shapes as :meth:`f_em`."""
        return self._df.scalar(z) if _is_scalar(z) else self._df.array(z)

    def rbf(self, n_centres: int | None = None, width: float | None = None) -> "RbfForces":
        """RBF networks of eq. (37) for F_pm (total) and each f_em,k, fitted on the table.

        Defaults: ``rbf_centres`` centres and width ``rbf_width`` (from the actuator).
        """
        n_centres = n_centres or self.rbf_centres
        width = width or self.rbf_width
        total = self.F_pm_table.sum(axis=0)
        return RbfForces(fit_rbf(self.z_grid, total, n_centres, width),
                         tuple(fit_rbf(self.z_grid, row, n_centres, width) for row in self.f_em_table))

    def casadi_splines(self):
        """CasADi Functions ``F_pm(z) -> scalar`` (N) and ``f_em(z) -> n-vector`` (N/A).

        Cubic B-spline interpolants (``casadi.interpolant(..., 'bspline', ...)``)
        of the same tables; the argument is clamped to the table range.
        """
        import casadi as ca

        grid = [self.z_grid.tolist()]
        F = ca.interpolant("F_pm_table", "bspline", grid, self.F_pm_table.sum(axis=0).tolist())
        f = ca.interpolant("f_em_table", "bspline", grid, self.f_em_table.ravel(order="F").tolist())
        z = ca.MX.sym("z")
        zc = ca.fmin(ca.fmax(z, float(self.z_grid[0])), float(self.z_grid[-1]))
        return (ca.Function("F_pm", [z], [F(zc)], ["z"], ["F_pm"]),
                ca.Function("f_em", [z], [f(zc)], ["z"], ["f_em"]))


# ----------------------------------------------------------------------------- RBF (eq. 37)

@dataclass(frozen=True)
class RbfFit:
    """sum_mu alpha_mu exp(-((z - gamma_mu) / beta)^2), eq. (37).

    ``alpha`` (eta,) in the unit of the fitted values, ``gamma`` (eta,) in m,
    ``beta`` in m. Errors are measured on the fitted table points, in the
    values' unit; ``rel_max_err`` = max_abs_err / max |values|.
    """

    alpha: np.ndarray
    gamma: np.ndarray
    beta: float
    max_abs_err: float
    rms_err: float
    rel_max_err: float

    def __call__(self, z):
        """NumPy evaluation; float for scalar z, else shape of z."""
        z = np.asarray(z, dtype=float)
        v = np.exp(-(((z[..., None] - self.gamma) / self.beta) ** 2)) @ self.alpha
        return float(v) if v.ndim == 0 else v

    def casadi(self, z_sym):
        """CasADi expression of the fit for a scalar SX or MX symbol ``z_sym``."""
        import casadi as ca

        basis = ca.exp(-(((z_sym - ca.DM(self.gamma)) / self.beta) ** 2))
        return ca.dot(ca.DM(self.alpha), basis)


@dataclass(frozen=True)
class RbfForces:
    """RBF fits of the total ring force F_pm (N) and of each f_em,k (N/A)."""

    F_pm: RbfFit
    f_em: tuple[RbfFit, ...]

    def f_em_casadi(self, z_sym):
        """CasADi n-vector of the f_em fits."""
        import casadi as ca

        return ca.vertcat(*[f.casadi(z_sym) for f in self.f_em])


def fit_rbf(z: np.ndarray, values: np.ndarray, n_centres: int, width: float) -> RbfFit:
    """Least-squares fit of eq. (37): ``n_centres`` centres equidistant over [min z, max z].

    z in m (shape (N,)), values shape (N,), width = beta in m.
    """
    z, values = np.asarray(z, dtype=float), np.asarray(values, dtype=float)
    gamma = np.linspace(z.min(), z.max(), n_centres)
    phi = np.exp(-(((z[:, None] - gamma) / width) ** 2))
    alpha = np.linalg.lstsq(phi, values, rcond=None)[0]
    err = phi @ alpha - values
    max_err = float(np.abs(err).max())
    return RbfFit(alpha, gamma, float(width), max_err, float(np.sqrt(np.mean(err ** 2))),
                  max_err / float(np.abs(values).max()))
