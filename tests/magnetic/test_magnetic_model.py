"""Actuator model of the first paper, eqs. (1)-(15): waveform, contact law,
energy balance, static states and the solve_ivp reference (Setup 1 forces)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm

from kickcatch_ros.magnetic import model as mm
from kickcatch_ros.magnetic.equilibria import find_equilibria
from kickcatch_ros.magnetic.piezo import KickWaveform, SampledWaveform, peak_time, u_hat
from kickcatch_ros.magnetic.reference import simulate_reference

MM = 1e-3


@pytest.fixture(scope="module")
def params(setup1, forces1):
    return mm.ModelParams(setup1, forces1)


def flight_state(params, z, zd):
    x = mm.equilibrium_state(z, params, refine=False)
    x[1] = zd
    return x


# The three zero-input scenarios of the energy checks (also used by test_stepper.py).
def energy_scenarios(params):
    return {
        "drop 1 mm onto the piezo": flight_state(params, 1.0 * MM, 0.0),
        "in flight through the wells": flight_state(params, 3.0 * MM, 0.25),
        "bouncing on the cap": flight_state(params, 13.5 * MM, 1.0),
    }


# ------------------------------------------------------------------ piezo kick
def test_kick_peaks_at_U_p_at_the_analytic_time():
    w = KickWaveform(42.0, 1e-4, 2.5e-3, t_start=3e-3)
    t = w.t_start + np.linspace(0.0, 5e-3, 200001)
    v = w.voltage(t)
    k = int(np.argmax(v))
    assert v[k] == pytest.approx(42.0, rel=1e-9)
    assert t[k] == pytest.approx(w.t_peak, abs=2.5e-8)
    assert w.voltage(w.t_peak) == pytest.approx(42.0, rel=1e-12)
    assert w.t_peak - w.t_start == pytest.approx(0.25e-3 * np.log(25.0) / 2.4, rel=1e-12)
    assert np.all(v >= 0.0)
    # u_hat (15) is the peak of exp(-t/tau2) - exp(-t/tau1): the swapped reading of (14).
    tp = peak_time(1e-4, 2.5e-3)
    assert u_hat(1e-4, 2.5e-3) == pytest.approx(np.exp(-tp / 2.5e-3) - np.exp(-tp / 1e-4))


def test_kick_is_zero_outside_and_rate_is_its_derivative():
    w = KickWaveform(100.0, 1e-4, 2.5e-3, t_start=1e-3)
    assert w.voltage(0.999e-3) == 0.0 and w.voltage(w.end_time) == 0.0
    assert 0.0 < w.voltage(w.end_time - 1e-9) < 1e-6
    t = np.array([1.05e-3, 1.3e-3, 4e-3])
    num = (w.voltage(t + 1e-10) - w.voltage(t - 1e-10)) / 2e-10
    assert np.allclose(w.rate(t), num, rtol=1e-5)
    assert w.voltage(np.zeros((2, 3))).shape == (2, 3)


def test_sampled_waveform_holds_each_sample():
    w = SampledWaveform((1.0, 2.0, 3.0), dt=1e-4, t_start=1e-3)
    t = np.array([0.9e-3, 1.0e-3, 1.05e-3, 1.1e-3, 1.299e-3, 1.3e-3])
    assert np.array_equal(w.voltage(t), [0.0, 1.0, 1.0, 2.0, 3.0, 0.0])
    assert w.end_time == pytest.approx(1.3e-3)
    kick = KickWaveform(20.0, 1e-4, 2.5e-3)
    s = SampledWaveform.from_kick(kick, 1e-5)
    assert s.voltage(kick.t_peak) == pytest.approx(20.0, rel=1e-3)


# ----------------------------------------------------------------- contact law
def test_activation_is_C1_and_potential_integrates_it(setup1):
    k, F = setup1.k_c, setup1.F_star
    s_star = -2 * F / k
    for s0 in (0.0, s_star):
        lo, hi = s0 - 1e-18, s0 + 1e-18
        assert mm.activation(lo, k, F) == pytest.approx(mm.activation(hi, k, F), abs=1e-5 * F)
        assert mm.activation_slope(lo, k, F) == pytest.approx(mm.activation_slope(hi, k, F),
                                                              rel=1e-6, abs=1e-5 * k)
    assert mm.activation(s_star, k, F) == pytest.approx(F)
    for s in (0.3 * s_star, 1.7 * s_star, 40 * s_star):
        h = 1e-6 * abs(s)
        dV = (mm.activation_potential(s + h, k, F) - mm.activation_potential(s - h, k, F)) / (2 * h)
        assert -dV == pytest.approx(mm.activation(s, k, F), rel=1e-6)


def test_contact_force_pushes_apart_and_dissipates(setup1):
    k, F, r = setup1.k_c, setup1.F_star, setup1.r_d
    s = -1e-7
    ra = mm.activation(s, k, F)
    pressing, static, parting = (mm.contact_force(s, v, k, F, r) for v in (-0.5, 0.0, 0.5))
    assert static == pytest.approx(ra / 2)
    assert pressing > static > parting > 0.0
    assert mm.contact_force(1e-9, -1.0, k, F, r) == 0.0


# ---------------------------------------------------------------- rhs, energy
def _states(params):
    rest = mm.rest_state(params)
    x1 = flight_state(params, 2.0 * MM, 0.3)
    x1[2:4] = (0.02, -0.01)
    x2 = rest.copy()
    x2[[1, 2, 3, 5]] = (-0.2, 0.01, 0.03, 0.1)
    x3 = flight_state(params, params.act.tube_cap + 3e-8, 0.4)
    return [rest, x1, x2, x3]


def test_jacobian_matches_finite_differences(params):
    u = np.array([3.0, -2.0, 40.0])
    for x in _states(params)[1:]:
        J = mm.jacobian(0.0, x, u, params)
        for j in range(params.nx):
            h = 1e-7 * max(abs(x[j]), 1e-3 if j in (0, params.i_d) else 1e-2)
            h = min(h, 1e-13) if j in (0, params.i_d) else h  # stay inside one contact branch
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            col = (mm.rhs(0, xp, u, params) - mm.rhs(0, xm, u, params)) / (2 * h)
            assert np.allclose(J[:, j], col, rtol=1e-4, atol=1e-6 * np.abs(J).max()), (x, j)


def _losses(x, params):
    a, n, j = params.act, params.n, params.i_d
    z, zd, i, d, dd = x[0], x[1], x[2:2 + n], x[j], x[j + 1]
    sd = zd - dd
    contact = 0.5 * mm.activation(z - d, a.k_c, a.F_star) * np.tanh(a.r_d * sd) * sd
    cap = 0.5 * mm.activation(a.tube_cap - z, a.k_c, a.F_star) * np.tanh(a.r_d * zd) * zd
    return float(i @ params.R @ i) + a.c_f * zd ** 2 + a.c_A * dd ** 2 + contact + cap


def test_energy_rate_is_input_power_minus_losses(params):
    # dE/dt along rhs, by central differences, against P_in - losses (all losses >= 0).
    u = np.array([5.0, -3.0, 60.0])
    for x in _states(params):
        f = mm.rhs(0.0, x, u, params)
        eps = 1e-10
        dE = (mm.energy(x + eps * f, params) - mm.energy(x - eps * f, params)) / (2 * eps)
        losses = _losses(x, params)
        assert losses >= 0.0
        expected = mm.power_input(x, u, params) - losses
        assert dE == pytest.approx(expected, rel=1e-5, abs=1e-12), x


def test_rest_state_is_static_with_penetration_and_sag(params):
    x = mm.rest_state(params)
    a = params.act
    s, d = x[0] - x[params.i_d], x[params.i_d]
    assert -1e-9 < s < 0.0
    # the piezo carries its own weight plus the mass's weight less the magnets' pull
    load = a.M * a.g + a.pm_mass * a.g - params.forces.F_pm(x[0])
    assert d == pytest.approx(-load / a.k_A, rel=1e-9)
    acc = mm.rhs(0.0, x, np.zeros(params.n + 1), params)
    assert abs(acc[1]) < 1e-6 and abs(acc[-1]) < 1e-6


def test_equilibrium_states_are_static(setup1, forces1, params):
    eq = find_equilibria(setup1, forces1)
    assert len(eq.stable_m) == 2
    for z in eq.stable_m:
        x = mm.equilibrium_state(z, params)
        assert abs(x[0] - z) < 1e-7
        assert np.abs(mm.rhs(0.0, x, np.zeros(params.n + 1), params)).max() < 1e-9
    with pytest.raises(ValueError):
        mm.equilibrium_state(9.0 * MM, params)


# --------------------------------------------------------------- reference
@pytest.mark.parametrize("name", ["drop 1 mm onto the piezo", "in flight through the wells",
                                  "bouncing on the cap"])
def test_reference_energy_never_increases(params, name):
    x0 = energy_scenarios(params)[name]
    t, X = simulate_reference(params, x0, 15e-3, t_eval=np.linspace(0, 15e-3, 1501))
    E = np.array([mm.energy(x, params) for x in X])
    # rtol 1e-10 on states of ~1e-2 gives energy errors far below 1e-12 of the
    # energy in play (E0 - min E); the bound is that fraction.
    tol = 1e-9 * (E[0] - E.min()) + 1e-18
    assert np.max(np.diff(E)) <= tol, (name, np.max(np.diff(E)))
    assert E[-1] < E[0]
    if name == "bouncing on the cap":
        assert X[:, 0].max() > params.act.tube_cap  # it did reach the cap


def test_reference_currents_follow_eq17(setup1, forces1):
    # No back-EMF: currents obey L di/dt = u - R i exactly, whatever the mass does.
    p = mm.ModelParams(dataclasses.replace(setup1, back_emf=False), forces1)
    u = np.array([1.0, -0.5])
    x0 = mm.rest_state(p)
    t = np.linspace(0.0, 2e-4, 41)
    _, X = simulate_reference(p, x0, t[-1], lambda _t: u, t_eval=t)
    lam, V = np.linalg.eig(p.A_i)
    i_ss = np.linalg.solve(p.R, u)
    c = np.linalg.solve(V, -i_ss)
    expected = i_ss + (V * np.exp(np.outer(t, lam))[:, None, :] @ c[:, None])[..., 0]
    assert np.allclose(X[:, 2:4], expected, rtol=1e-7, atol=1e-10)
    # eq. (17): time constants 1/|eig(-L^-1 R)| = (L -+ M)/R = 6.8 us and 21.0 us
    taus = np.sort(-1.0 / lam.real)
    assert taus == pytest.approx(np.array([1.9e-3, 5.9e-3]) / 281.0, rel=1e-12)
    assert X[-1, 2:4] == pytest.approx(i_ss, rel=1e-4)
    step = expm(np.block([[p.A_i, p.L_inv], [np.zeros((2, 4))]]) * t[1])
    assert X[1, 2:4] == pytest.approx(step[:2, 2:] @ u, rel=1e-7)
