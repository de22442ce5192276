"""Optimal trajectory planner (first paper, Section 2.2.3; kickcatch_ros.magnetic.planner).

Kept short: single IPOPT starts (``n_starts=1``) and few sigma parameters.
"""
from __future__ import annotations

import numpy as np
import pytest

from kickcatch_ros.magnetic import planner as pl
from kickcatch_ros.magnetic.flatness import flat_currents
from kickcatch_ros.magnetic.kick import OPTIMISE_KICK, Kick
from kickcatch_ros.magnetic.library import build_library, load_library
from kickcatch_ros.magnetic.model import ModelParams, equilibrium_state, rest_state
from kickcatch_ros.magnetic.trajectory import Trajectory

Z1, Z2 = 0.0025086, 0.0050671  # m, Setup 1 stable equilibria
FAST = dict(n_starts=1)


@pytest.fixture(scope="module")
def model(setup1, forces1):
    return setup1, forces1


@pytest.fixture(scope="module")
def levels(model):
    """Flat rest states [z, 0, 0] of 'rest', Z1, Z2."""
    p = ModelParams(*model)
    return {"rest": np.array([rest_state(p)[0], 0, 0]),
            Z1: np.array([equilibrium_state(Z1, p)[0], 0, 0]),
            Z2: np.array([equilibrium_state(Z2, p)[0], 0, 0])}


def assert_exact_integrals(tr: Trajectory) -> None:
    """Each sample follows from the previous one with v held constant (eq. 25, exact)."""
    h = np.diff(tr.t)
    v = tr.v[:-1]
    z = tr.z[:-1] + tr.dz[:-1] * h + tr.ddz[:-1] * h**2 / 2 + v * h**3 / 6
    dz = tr.dz[:-1] + tr.ddz[:-1] * h + v * h**2 / 2
    ddz = tr.ddz[:-1] + v * h
    np.testing.assert_allclose(z, tr.z[1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(dz, tr.dz[1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ddz, tr.ddz[1:], rtol=0, atol=1e-6)
    assert np.allclose(h, h[0], rtol=1e-12) and tr.t[0] == 0.0


def assert_close3(a, b, atol=(1e-12, 1e-10, 1e-7)) -> None:
    """[z, z', z''] equal within atol (m, m/s, m/s^2)."""
    err = np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
    assert np.all(err <= np.asarray(atol)), (a, b, err)


def assert_boundary(tr: Trajectory, xi0, xi_f) -> None:
    assert_close3([tr.z[0], tr.dz[0], tr.ddz[0]], xi0)
    assert_close3(tr.xi_f, xi_f)


def assert_currents_ok(tr: Trajectory, act, forces) -> None:
    i_max = act.coil_u_max / act.coil_R
    assert np.max(np.abs(tr.i_pred)) <= i_max * (1 + pl.CURRENT_CHECK_TOL)
    xi = np.c_[tr.z, tr.dz, tr.ddz]
    np.testing.assert_allclose(tr.i_pred, flat_currents(xi, forces, act), atol=1e-12)


@pytest.fixture(scope="module")
def up(model):
    return pl.plan(*model, Z1, Z2, n_sigma=2, **FAST)


@pytest.fixture(scope="module")
def down_levitated(model):
    return pl.plan(*model, Z2, Z1, n_sigma=2, **FAST)


@pytest.fixture(scope="module")
def baseline_up(model):
    return pl.plan_polynomial(*model, Z1, Z2, **FAST)


@pytest.mark.parametrize("name", ["up", "down_levitated"])
def test_rest_to_rest_converges_and_meets_boundary(name, request, model, levels):
    act, forces = model
    res = request.getfixturevalue(name)
    a, b = (Z1, Z2) if name == "up" else (Z2, Z1)
    assert res.success and res.status == "Solve_Succeeded", res.status
    tr = res.trajectory
    assert tr.meta["nominal"] == "poly" and not tr.meta["reverse"]
    assert_boundary(tr, levels[a], levels[b])
    assert_exact_integrals(tr)
    assert_currents_ok(tr, act, forces)
    assert 2e-3 <= res.T_f <= 0.1 and res.T_f == pytest.approx(tr.T_f, rel=1e-12)
    assert res.cost == pytest.approx(tr.meta["cost_spline"], rel=2e-2)  # RBF vs spline model
    assert res.iterations > 0 and res.ipopt_time_s > 0 and res.wall_time_s >= res.ipopt_time_s
    assert np.all(tr.z >= levels["rest"][0])


def test_optimised_beats_time_optimal_polynomial(up, baseline_up):
    # Fig. 9: for s > 1 the superposition is cheaper than the time-optimised polynomial.
    assert baseline_up.success and baseline_up.n_sigma == 0
    assert baseline_up.trajectory.meta["nominal"] == "poly"
    assert up.cost < 0.97 * baseline_up.cost, (up.cost, baseline_up.cost)


def test_kick_transition_starts_at_simulated_post_kick_state(model, levels):
    act, forces = model
    res = pl.plan(act, forces, "rest", Z1, kick=Kick.volts(20.0), n_sigma=2, **FAST)
    assert res.success, res.status
    tr = res.trajectory
    x = pl.post_kick_state(act, forces, 20.0)
    assert x[1] > 0.4 and x[0] > 0.0  # flying upwards at T_kick
    xi0 = pl.flat_state(x, act, forces)
    assert_boundary(tr, xi0, levels[Z1])
    assert tr.meta["nominal"] == "exp" and tr.meta["kick_voltage"] == 20.0
    assert tr.meta["t_kick"] == pl.T_KICK
    np.testing.assert_array_equal(tr.meta["post_kick_state"], x)
    assert_exact_integrals(tr)
    assert_currents_ok(tr, act, forces)


def test_kick_table_matches_simulation(model):
    act, forces = model
    table = pl.kick_table(act, forces)
    assert table.U[0] == pl.KICK_U_MIN and table.U[-1] == act.piezo_U_max
    assert np.all(np.diff(table.xi[:, 1]) > 0)  # harder kick, faster mass
    for U in (7.3, 63.1):
        exact = pl.flat_state(pl.post_kick_state(act, forces, U), act, forces)
        assert_close3(table.xi_at(U), exact, atol=(1e-7, 1e-4, 2e-2))  # ~3e-5 relative
        assert_close3(table.casadi()(U).full().ravel(), exact, atol=(1e-7, 1e-4, 2e-2))


def test_kick_voltage_optimised(model, levels):
    act, forces = model
    res = pl.plan(act, forces, "rest", Z1, kick=OPTIMISE_KICK, n_sigma=2, **FAST)
    assert res.success, res.status
    U = res.kick.voltage
    assert pl.KICK_U_MIN <= U <= act.piezo_U_max
    assert res.info["kick_optimised"] and res.info["U_opt_table"] == U
    # polished on the exactly simulated state, so the cost hardly moves
    assert res.cost == pytest.approx(res.info["cost_table"], rel=1e-3)
    assert_boundary(res.trajectory, pl.flat_state(pl.post_kick_state(act, forces, U), act, forces),
                    levels[Z1])


def test_mirror_in_time_reverses_boundary_conditions():
    rng = np.random.default_rng(3)
    n, h = 40, 1e-4
    v = np.append(rng.normal(0, 1e3, n - 1), 0.0)
    z, dz, ddz = [1e-3], [0.2], [-5.0]
    for k in range(n - 1):
        z.append(z[-1] + dz[-1] * h + ddz[-1] * h**2 / 2 + v[k] * h**3 / 6)
        dz.append(dz[-1] + ddz[-1] * h + v[k] * h**2 / 2)
        ddz.append(ddz[-1] + v[k] * h)
    t = h * np.arange(n)
    m = Trajectory(*pl.mirror_in_time(t, z, dz, ddz, v), np.zeros((n, 2)))
    assert_exact_integrals(m)
    assert (m.z[0], m.dz[0], m.ddz[0]) == (z[-1], -dz[-1], ddz[-1])
    assert (m.z[-1], m.dz[-1], m.ddz[-1]) == (z[0], -dz[0], ddz[0])


def test_downward_onto_piezo_via_time_reversal(model, levels):
    act, forces = model
    res = pl.plan(act, forces, Z1, "rest", n_sigma=2, **FAST)
    assert res.success, res.status
    tr = res.trajectory
    assert tr.meta["reverse"] is True
    assert_boundary(tr, levels[Z1], levels["rest"])  # the ORIGINAL boundary conditions
    assert_exact_integrals(tr)
    assert_currents_ok(tr, act, forces)
    assert np.all(tr.z >= levels["rest"][0] - 1e-12)
    # the reversed problem priced the mirrored motion (c_f z' sign flipped): same cost
    assert res.cost == pytest.approx(tr.meta["cost_spline"], rel=2e-2)
    # at the end the coils hold the mass just above the piezo: F_em = m g - F_pm(z_rest)
    f_end = tr.i_pred[-1] @ forces.f_em(tr.z[-1])
    assert f_end == pytest.approx(act.pm_mass * act.g - forces.F_pm(tr.z[-1]), rel=1e-9)


@pytest.mark.parametrize("kw", [dict(max_iter=1), dict(T_max=2.5e-3)],
                         ids=["max_iter=1", "T_max too small"])
def test_impossible_request_fails_cleanly(model, kw):
    res = pl.plan(*model, "rest", Z2, n_sigma=2, n_starts=1, **kw)
    assert res.success is False and res.trajectory is None
    assert isinstance(res.status, str) and res.status and res.status not in pl.OK_STATUSES
    assert np.isnan(res.T_f) and np.isnan(res.cost)
    if kw.get("max_iter") == 1:
        assert res.status == "Maximum_Iterations_Exceeded"


def test_warm_start_from_previous_solution(model, up):
    res = pl.plan(*model, Z1, Z2, n_sigma=2, x0=up)
    assert res.success and res.info["warm"]
    assert res.iterations <= 5 and res.cost == pytest.approx(up.cost, rel=1e-6)


def test_library_round_trip(model, tmp_path):
    act, forces = model
    path = tmp_path / "lib.npz"
    built = build_library("setup1", path, n_sigma=2, progress=False, kick=Kick.volts(30.0),
                          act=act, forces=forces, **FAST)
    assert all(r.success for r in built.values()), {k: r.status for k, r in built.items()}
    lib = load_library(path)
    levels = ["rest", Z1, Z2]
    assert set(lib) == {(a, b) for a in levels for b in levels if a != b}
    for key, tr in lib.items():
        ref = built[key].trajectory
        for name in ("t", "z", "dz", "ddz", "v", "i_pred"):
            np.testing.assert_array_equal(getattr(tr, name), getattr(ref, name))
        assert tr.meta["cost"] == pytest.approx(built[key].cost)
        assert tr.meta["T_f"] == pytest.approx(tr.T_f)
        assert tr.meta["kick_voltage"] == (30.0 if key[0] == "rest" else None)


def test_mx_build_gives_the_same_optimum(model, up):
    # the lifted NLP built in MX instead of SX (faster build, slower iterations)
    res = pl.plan(*model, Z1, Z2, n_sigma=2, x0=up, symbolic="MX")
    assert res.success and not res.info["warm_multipliers"]
    assert res.cost == pytest.approx(up.cost, rel=1e-5)
