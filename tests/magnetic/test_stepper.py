"""Real-time stepper (kickcatch_ros.magnetic.stepper) against the physics and
against the solve_ivp Radau reference, Setup 1 forces."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm

from kickcatch_ros.magnetic import model as mm
from kickcatch_ros.magnetic.equilibria import find_equilibria
from kickcatch_ros.magnetic.piezo import KickWaveform, SampledWaveform
from kickcatch_ros.magnetic.reference import simulate_reference, simulate_stepper
from kickcatch_ros.magnetic.stepper import MagneticStepper, StepperError

from test_magnetic_model import energy_scenarios

MM = 1e-3
DT = 5e-4


@pytest.fixture(scope="module")
def params(setup1, forces1):
    return mm.ModelParams(setup1, forces1)


@pytest.fixture(scope="module")
def stepper(params):
    return MagneticStepper(params, DT)


def kick(params, U_p, t_start=1e-3):
    return KickWaveform(U_p, params.act.tau1, params.act.tau2, t_start)


# ------------------------------------------------------------------ physics
def test_resting_on_the_piezo_stays_at_rest(params, stepper):
    x0 = mm.rest_state(params)
    t, X = simulate_stepper(params, x0, 1.0, stepper=stepper)
    assert np.all(np.isfinite(X))
    # the static solution of the model is reproduced to rounding: 1e-15 m is
    # 1e-4 of the 2.6e-11 m contact penetration
    assert np.abs(X[:, 0] - x0[0]).max() < 1e-15
    assert np.abs(X[:, params.i_d] - x0[params.i_d]).max() < 1e-15
    assert np.abs(X[:, [1, params.i_d + 1]]).max() < 1e-12


@pytest.mark.parametrize("name", ["drop 1 mm onto the piezo", "in flight through the wells",
                                  "bouncing on the cap"])
def test_stepper_energy_never_increases(params, stepper, name):
    x0 = energy_scenarios(params)[name]
    t, X = simulate_stepper(params, x0, 50e-3, stepper=stepper)
    E = np.array([mm.energy(x, params) for x in X])
    # A local error of rtol 1e-6 could in principle add energy; the bound
    # allowed per sample is 1e-6 of the energy in play (E0 - min E), i.e. the
    # relative tolerance itself. Measured increases are below 1e-9 of it.
    tol = 1e-6 * (E[0] - E.min())
    assert np.max(np.diff(E)) <= tol, (name, np.max(np.diff(E)) / (E[0] - E.min()))
    assert E[-1] < E[0]
    if name == "drop 1 mm onto the piezo":
        assert E[-1] < 1e-2 * E[0]  # the impacts took nearly all of it
    if name == "bouncing on the cap":  # turned round at the cap within one sample
        assert np.any((X[:-1, 1] > 0.3) & (X[1:, 1] < -0.1) & (X[1:, 0] > 13.5 * MM))


def test_small_displacements_from_the_stable_wells_decay(setup1, forces1, params, stepper):
    eq = find_equilibria(setup1, forces1)
    assert len(eq.stable_m) == 2
    for z_eq in eq.stable_m:
        x_eq = mm.equilibrium_state(z_eq, params)
        for dz in (-30e-6, 30e-6):
            x0 = x_eq.copy()
            x0[0] += dz
            t, X = simulate_stepper(params, x0, 0.25, stepper=stepper)
            err = np.abs(X[:, 0] - x_eq[0])
            # friction c_f alone: amplitude ~ exp(-c_f t / 2m) = exp(-8) after 0.25 s
            assert err[-50:].max() < 0.01 * abs(dz), (z_eq, dz)
            assert err[len(err) // 2:].max() < err[:len(err) // 2].max()


def test_currents_settle_as_the_exact_zoh_of_eq17(setup1, forces1):
    p = mm.ModelParams(dataclasses.replace(setup1, back_emf=False), forces1)
    u = np.array([1.0, -0.5])
    x0 = mm.rest_state(p)
    aug = np.zeros((4, 4))
    aug[:2, :2], aug[:2, 2:] = p.A_i, p.L_inv
    for dt in (1e-5, 1e-4, DT):
        st = MagneticStepper(p, dt)
        x1 = st.step(0.0, x0, u)
        Phi = expm(aug * dt)  # exact ZOH: i1 = Ad i0 + Bd u
        assert x1[2:4] == pytest.approx(Phi[:2, 2:] @ u, rel=1e-12, abs=1e-15)
        x2 = st.step(dt, x1, u)
        assert x2[2:4] == pytest.approx(Phi[:2, :2] @ x1[2:4] + Phi[:2, 2:] @ u, rel=1e-12)
    # settling to R^-1 u with the two time constants of eig(-L^-1 R), 6.8 and 21 us
    lam, V = np.linalg.eig(p.A_i)
    i_ss = np.linalg.solve(p.R, u)
    t, X = simulate_stepper(p, x0, 2e-4, lambda _t: u, dt=1e-5)
    modes = np.linalg.solve(V, (X[:, 2:4] - i_ss).T)  # (2, N) modal coordinates
    for k in range(2):
        assert modes[k] == pytest.approx(modes[k, 0] * np.exp(lam[k] * t), rel=1e-9, abs=1e-15)
    assert X[-1, 2:4] == pytest.approx(i_ss, rel=1e-4)
    _, XR = simulate_reference(p, x0, 2e-4, lambda _t: u, t_eval=t, hold_dt=1e-5)
    assert np.abs(XR[:, 2:4] - X[:, 2:4]).max() < 1e-9 * np.abs(i_ss).max()


# -------------------------------------------------------- against the reference
# Bound: |dz| <= 1 um and |dz_dot| <= 1 mm/s over 20 ms. That is 4e-4 of the
# 2.5 mm well spacing and < 0.2 % of the take-off velocity, far below what a
# position sensor or the catch controller resolves; it follows from rtol 1e-6
# per substep over ~100-200 substeps and leaves ~5x margin on the measured
# errors (0.2 um, 40 um/s). The piezo state is compared only while the mass
# touches it (in flight it is integrated to a gap-relative tolerance).
@pytest.mark.parametrize("U_p", [20.0, 100.0])
def test_kick_agrees_with_the_reference(params, stepper, U_p):
    x0 = mm.rest_state(params)
    w = kick(params, U_p)
    t, XS = simulate_stepper(params, x0, 20e-3, waveform=w, stepper=stepper)
    _, XR = simulate_reference(params, x0, 20e-3, waveform=w, t_eval=t)
    assert np.abs(XS[:, 0] - XR[:, 0]).max() < 1e-6
    assert np.abs(XS[:, 1] - XR[:, 1]).max() < 1e-3
    # back-EMF currents (a few uA here): within 1 uA, 1e-5 of the 85 mA coil
    # range; the EMF is held over substeps of up to 0.5 ms in flight
    assert np.abs(XS[:, 2:4] - XR[:, 2:4]).max() < 1e-6
    touching = XR[:, 0] - XR[:, params.i_d] < 1e-6
    assert np.abs(XS[touching, params.i_d] - XR[touching, params.i_d]).max() < 1e-9
    assert XR[:, 1].max() > (0.5 if U_p == 20.0 else 2.5)  # it was kicked


def test_sampled_and_generic_waveforms_match_the_analytic_kick(params, stepper):
    x0 = mm.rest_state(params)
    w = kick(params, 20.0, t_start=0.0)

    class Generic:  # any object with voltage(t)
        end_time = w.end_time

        def voltage(self, t):
            return w.voltage(t)

    ref = simulate_stepper(params, x0, 5e-3, waveform=w, stepper=stepper)[1]
    for other, tol in ((SampledWaveform.from_kick(w, 1e-6), 2e-3), (Generic(), 2e-3)):
        X = simulate_stepper(params, x0, 5e-3, waveform=other, stepper=stepper)[1]
        assert X[-1, 1] == pytest.approx(ref[-1, 1], rel=tol)
        assert X[-1, 0] == pytest.approx(ref[-1, 0], rel=tol)


@pytest.mark.parametrize("dt", [1e-4, 2e-3])
def test_other_sample_periods_agree(params, stepper, dt):
    x0 = mm.rest_state(params)
    w = kick(params, 20.0, t_start=0.0)
    X0 = simulate_stepper(params, x0, 10e-3, waveform=w, stepper=stepper)[1]
    X1 = simulate_stepper(params, x0, 10e-3, waveform=w, dt=dt)[1]
    assert X1[-1, 0] == pytest.approx(X0[-1, 0], abs=1e-6)
    assert X1[-1, 1] == pytest.approx(X0[-1, 1], abs=1e-3)


# ----------------------------------------------------------------- robustness
def test_step_is_deterministic_and_memoryless(params, stepper):
    x0 = mm.rest_state(params)
    w = kick(params, 50.0, t_start=0.2e-3)
    a = stepper.step(0.0, x0, np.array([1.0, 2.0]), w)
    stepper.step(0.0, energy_scenarios(params)["bouncing on the cap"], np.zeros(2))
    b = stepper.step(0.0, x0, np.array([1.0, 2.0]), w)
    assert np.array_equal(a, b)
    assert a is not b


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises_stepper_error(params, stepper, bad):
    x0 = mm.rest_state(params)
    for k in (0, 1, 3, params.nx - 1):
        x = x0.copy()
        x[k] = bad
        with pytest.raises(StepperError):
            stepper.step(0.0, x, np.zeros(2))
    with pytest.raises(StepperError):
        stepper.step(0.0, x0, np.array([bad, 0.0]))
    with pytest.raises(StepperError):
        stepper.step(bad, x0, np.zeros(2))


def test_divergence_and_bad_shapes_raise_stepper_error(params, stepper):
    x = mm.equilibrium_state(2.5 * MM, params, refine=False)
    x[0] = 1.0  # far outside the force tables
    with pytest.raises(StepperError, match="force-table"):
        stepper.step(0.0, x, np.zeros(2))
    with pytest.raises(StepperError):
        stepper.step(0.0, np.zeros(3), np.zeros(2))
    with pytest.raises(StepperError):
        stepper.step(0.0, mm.rest_state(params), np.zeros(3))
    tiny = MagneticStepper(params, DT, max_substeps=3)
    with pytest.raises(StepperError, match="too many"):
        tiny.step(0.0, mm.rest_state(params), np.zeros(2), kick(params, 100.0, 0.0))
