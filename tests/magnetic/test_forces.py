"""Magnetic force tables, splines, RBF fits and the table cache (kickcatch_ros.magnetic.forces)."""
from __future__ import annotations

import dataclasses
import logging

import casadi as ca
import numpy as np
import pytest

from kickcatch_ros.magnetic import forces as fm
from kickcatch_ros.magnetic.params import load_actuator

MM = 1e-3


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("force_cache")


@pytest.fixture(scope="session")
def act():
    return load_actuator("setup1")


@pytest.fixture(scope="session")
def forces(act, cache_dir):
    return fm.load_forces(act, cache_dir)


def peak(a):
    return float(np.abs(a).max())


# ----------------------------------------------------------------------------- tables

def test_table_shapes_and_grid(act, forces):
    z = np.arange(act.z_min, act.z_max + act.z_step / 2, act.z_step)
    np.testing.assert_array_equal(forces.z_grid, z)
    assert forces.F_pm_table.shape == (2, z.size)
    assert forces.f_em_table.shape == (2, z.size)
    assert forces.n_coils == 2


def test_ring_force_antisymmetric_about_ring_centre_and_decays(act):
    zc = act.ring_z[0]
    d = np.array([0.1, 0.3, 0.6, 1.0, 2.0]) * MM
    _, up, _ = fm.compute_force_tables(act, z=zc + d)
    _, down, _ = fm.compute_force_tables(act, z=zc - d)
    _, centre, _ = fm.compute_force_tables(act, z=np.array([zc]))
    up, down = up[0], down[0]
    assert np.all(up > 0) and np.all(down < 0)  # pushed away from the ring centre
    np.testing.assert_allclose(up, -down, rtol=1e-9)
    assert abs(centre[0, 0]) < 1e-9 * peak(up)
    # Far above, the coaxial dipoles attract (F < 0) and the force falls off as d^-4.
    _, far, _ = fm.compute_force_tables(act, z=zc + np.array([16.0, 24.0]) * MM)
    f16, f24 = far[0]
    assert f16 < f24 < 0 and abs(f16) < 1e-3 * peak(up)
    assert f24 / f16 == pytest.approx((16 / 24) ** 4, rel=0.1)


def test_coil_force_changes_sign_across_coil_centre(act):
    for k, zc in enumerate(act.coil_z):
        d = np.array([0.2, 0.5, 1.0]) * MM
        _, _, below = fm.compute_force_tables(act, z=zc - d)
        _, _, above = fm.compute_force_tables(act, z=zc + d)
        assert np.all(below[k] > 0) and np.all(above[k] < 0)  # +i pulls towards the centre
        np.testing.assert_allclose(below[k], -above[k], rtol=1e-9)


def test_piezo_rest_is_held_down_setup1(act, forces):
    assert forces.F_pm(0.0) - act.pm_mass * act.g < 0


def test_coil_loop_grid_converged(act):
    z = np.linspace(0.0, 6.0, 61) * MM
    _, _, ref = fm.compute_force_tables(act, z=z, coil_grid=(8, 32))
    _, _, used = fm.compute_force_tables(act, z=z)
    assert peak(used - ref) < 2e-7 * peak(ref)


def test_face_quadrature_converged(act, monkeypatch):
    z = np.linspace(-1.0, 6.0, 71) * MM
    _, ring, coil = fm.compute_force_tables(act, z=z)
    monkeypatch.setattr(fm, "FACE_NODES", 2 * fm.FACE_NODES)
    _, ring2, coil2 = fm.compute_force_tables(act, z=z)
    assert peak(ring2 - ring) < 1e-10 * peak(ring)
    assert peak(coil2 - coil) < 1e-10 * peak(coil)


def test_matches_meshed_getft_cross_check(act):
    # getFT's meshed Cylinder is a coarse quadrature (about 0.1 % at 64 cells, see module doc).
    z = np.linspace(-0.5, 6.0, 14) * MM
    _, ring, coil = fm.compute_force_tables(act, z=z)
    _, ring_g, coil_g = fm.compute_force_tables(act, z=z, method="getft", meshing=64)
    assert peak(ring_g - ring) < 3e-3 * peak(ring)
    assert peak(coil_g - coil) < 3e-3 * peak(coil)


# ----------------------------------------------------------------------------- splines

def test_spline_interpolates_table(forces):
    np.testing.assert_allclose(forces.F_pm(forces.z_grid), forces.F_pm_table.sum(0), rtol=0, atol=1e-18)
    np.testing.assert_allclose(forces.f_em(forces.z_grid), forces.f_em_table, rtol=0, atol=1e-15)


def test_derivatives_match_finite_differences(forces):
    z = np.linspace(-0.9, 14.9, 397) * MM
    h = 1e-7
    fd = (forces.F_pm(z + h) - forces.F_pm(z - h)) / (2 * h)
    assert peak(forces.dF_pm(z) - fd) < 1e-6 * peak(fd)
    fd_em = (forces.f_em(z + h) - forces.f_em(z - h)) / (2 * h)
    assert peak(forces.df_em(z) - fd_em) < 1e-6 * peak(fd_em)


def test_potential_is_antiderivative(forces):
    z = np.linspace(-1.5, 15.5, 411) * MM  # also beyond the table (linear continuation)
    h = 1e-7
    minus_dU = -(forces.U_pm(z + h) - forces.U_pm(z - h)) / (2 * h)
    assert peak(minus_dU - forces.F_pm(z)) < 1e-6 * peak(forces.F_pm_table.sum(0))
    assert forces.U_pm(0.0) == 0.0


def test_scalar_and_array_calls_agree(forces):
    z = np.linspace(-2.0, 16.0, 37) * MM
    n = forces.n_coils
    assert isinstance(forces.F_pm(0.0025), float)
    assert forces.f_em(0.0025).shape == (n,) and forces.f_em(z).shape == (n, z.size)
    for name in ("F_pm", "dF_pm", "U_pm"):
        f = getattr(forces, name)
        np.testing.assert_allclose([f(float(x)) for x in z], f(z), rtol=1e-12, atol=1e-20)
    for name in ("f_em", "df_em"):
        f = getattr(forces, name)
        np.testing.assert_allclose(np.stack([f(x) for x in z], 1), f(z), rtol=1e-12, atol=1e-20)


def test_clamped_outside_table(act, forces):
    lo, hi = forces.z_grid[[0, -1]]
    assert forces.F_pm(hi + 1.0) == forces.F_pm(hi) and forces.dF_pm(hi + 1.0) == forces.dF_pm(hi)
    assert forces.F_pm(lo - 1.0) == forces.F_pm(lo)
    np.testing.assert_array_equal(forces.f_em(lo - 1.0), forces.f_em(lo))
    np.testing.assert_array_equal(forces.f_em(np.array([lo - 1.0, hi + 1.0])), forces.f_em_table[:, [0, -1]])


def test_casadi_bspline_matches_scipy(forces):
    F, f = forces.casadi_splines()
    z = np.linspace(-1.2, 15.2, 4001) * MM
    F_ca = np.array(F.map(z.size)(z[None, :])).ravel()
    f_ca = np.array(f.map(z.size)(z[None, :]))
    assert peak(F_ca - forces.F_pm(z)) < 1e-9 * peak(forces.F_pm_table.sum(0))
    assert peak(f_ca - forces.f_em(z)) < 1e-9 * peak(forces.f_em_table)


# ----------------------------------------------------------------------------- RBF (eq. 37)

def test_rbf_fit_error_bounds(act, forces):
    rbf = forces.rbf()
    assert rbf.F_pm.alpha.shape == (act.rbf_centres,) and rbf.F_pm.beta == act.rbf_width
    np.testing.assert_allclose(rbf.F_pm.gamma[[0, -1]], [act.z_min, act.z_max])
    # Measured 2.8e-3 (worst at the z_min edge) and 8.6e-4 / 4.0e-4 for the coils.
    assert rbf.F_pm.rel_max_err < 5e-3
    assert all(f.rel_max_err < 2e-3 for f in rbf.f_em)
    assert rbf.F_pm.rms_err < 1e-3 * peak(forces.F_pm_table.sum(0))


def test_rbf_casadi_equals_numpy(forces):
    rbf = forces.rbf()
    z = np.linspace(-1.0, 15.0, 33) * MM
    for sym in (ca.SX.sym("z"), ca.MX.sym("z")):
        F = ca.Function("F", [sym], [rbf.F_pm.casadi(sym)])
        f = ca.Function("f", [sym], [rbf.f_em_casadi(sym)])
        np.testing.assert_allclose([float(F(x)) for x in z], rbf.F_pm(z), rtol=1e-12, atol=1e-20)
        np.testing.assert_allclose(np.hstack([np.array(f(x)) for x in z]),
                                   np.stack([r(z) for r in rbf.f_em]), rtol=1e-12, atol=1e-20)


def test_rbf_recovers_gaussian_sum():
    z = np.linspace(0.0, 1.0, 201)
    gamma = np.linspace(0.0, 1.0, 11)
    alpha = np.sin(np.arange(11.0))
    y = np.exp(-(((z[:, None] - gamma) / 0.15) ** 2)) @ alpha
    fit = fm.fit_rbf(z, y, 11, 0.15)
    np.testing.assert_allclose(fit.alpha, alpha, atol=1e-8)
    assert fit.max_abs_err < 1e-10 and isinstance(fit(0.3), float)


# ----------------------------------------------------------------------------- cache

def test_second_load_uses_cache(act, forces, cache_dir, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("recomputed")
    monkeypatch.setattr(fm, "compute_force_tables", boom)
    again = fm.load_forces(act, cache_dir)
    np.testing.assert_array_equal(again.F_pm_table, forces.F_pm_table)
    np.testing.assert_array_equal(again.f_em_table, forces.f_em_table)
    assert not list(cache_dir.glob("*.tmp"))  # atomic write left no temp file


def _fake_tables(act, *a, **k):
    z = fm.z_grid_of(act)
    return z, np.ones((len(act.ring_z), z.size)), np.ones((act.n_coils, z.size))


@pytest.mark.parametrize("content", [b"not an npz file", b""])
def test_corrupt_cache_is_recomputed(act, tmp_path, monkeypatch, caplog, content):
    path = fm.cache_path(act, tmp_path)
    path.write_bytes(content)
    monkeypatch.setattr(fm, "compute_force_tables", _fake_tables)
    with caplog.at_level(logging.WARNING, logger=fm.__name__):
        forces = fm.load_forces(act, tmp_path)
    assert "recomputing" in caplog.text
    assert forces.F_pm(0.001) == pytest.approx(2.0)
    with np.load(path) as d:  # rewritten with the new tables
        assert str(d["key"]) == act.magnet_key()


def test_mismatching_cache_is_recomputed(act, forces, tmp_path, monkeypatch, caplog):
    other = dataclasses.replace(act, ring_B=(0.13, 0.1))
    fm._write_cache(fm.cache_path(act, tmp_path), other, forces.z_grid,
                    forces.F_pm_table, forces.f_em_table)  # right name, wrong key inside
    monkeypatch.setattr(fm, "compute_force_tables", _fake_tables)
    with caplog.at_level(logging.WARNING, logger=fm.__name__):
        fixed = fm.load_forces(act, tmp_path)
    assert "does not match" in caplog.text
    assert fixed.F_pm(0.001) == pytest.approx(2.0)


def test_magnet_key_change_gives_new_file(act, cache_dir, monkeypatch):
    other = dataclasses.replace(act, ring_B=(0.13, 0.1))
    assert other.magnet_key() != act.magnet_key()
    assert fm.cache_path(other, cache_dir) != fm.cache_path(act, cache_dir)
    monkeypatch.setattr(fm, "compute_force_tables", _fake_tables)
    fm.load_forces(other, cache_dir)
    assert fm.cache_path(other, cache_dir).exists() and fm.cache_path(act, cache_dir).exists()


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("KICKCATCH_CACHE_DIR", str(tmp_path / "a"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert fm.default_cache_dir() == tmp_path / "a"
    monkeypatch.delenv("KICKCATCH_CACHE_DIR")
    assert fm.default_cache_dir() == tmp_path / "x" / "kickcatch_ros"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert fm.default_cache_dir() == tmp_path / ".cache" / "kickcatch_ros"
