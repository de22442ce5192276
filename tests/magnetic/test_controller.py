"""Flatness-based cascade controller: design, observer, sequencer, closed loop with the plant."""
import math

import numpy as np
import pytest

from kickcatch_ros.magnetic.closed_loop import run_transition, simulate_continuous
from kickcatch_ros.magnetic.controller import (
    TABLE4_POLES_I, TABLE4_POLES_Z, ControllerSettings, MagneticController, ReferenceSampler,
    continuous_design, discrete_design)
from kickcatch_ros.magnetic.flatness import distribute, flat_currents, model_acceleration
from kickcatch_ros.magnetic.kick import NO_KICK, Kick
from kickcatch_ros.magnetic.model import ModelParams
from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings
from kickcatch_ros.magnetic.stepper import MagneticStepper
from kickcatch_ros.magnetic.trajectory import Trajectory
from kickcatch_ros.settings import PARAMS_DIR, load_params

BASE = load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")
T = 5e-4
Z_LOW, Z_HIGH = 0.0025086, 0.0050671   # stable equilibria of Setup 1 (test_equilibria)
NOISE_OFF = {"sensors.position_noise_m": 0.0, "sensors.current_noise_a": 0.0,
             "sensors.position_resolution_m": 0.0, "sensors.current_resolution_a": 0.0}


def make_plant(act, forces, **over):
    flat = dict(BASE)
    flat.update(over)
    return MagneticPlant(act, forces, PlantSettings.from_flat(flat))


def quintic(act, forces, z0, zf, T_f, dz0=0.0, ddz0=0.0, h=T):
    """5th-order polynomial from (z0, dz0, ddz0) to (zf, 0, 0) in T_f s, sampled every h s."""
    A = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                  [1, T_f, T_f**2, T_f**3, T_f**4, T_f**5],
                  [0, 1, 2 * T_f, 3 * T_f**2, 4 * T_f**3, 5 * T_f**4],
                  [0, 0, 2, 6 * T_f, 12 * T_f**2, 20 * T_f**3]])
    c = np.polynomial.Polynomial(np.linalg.solve(A, [z0, dz0, ddz0, zf, 0.0, 0.0]))
    t = np.arange(0.0, T_f + h / 2, h)
    z, dz, ddz = c(t), c.deriv(1)(t), c.deriv(2)(t)
    v = np.append(np.diff(ddz) / h, 0.0)  # held z''' that joins the samples' z''
    i_pred = flat_currents(np.c_[z, dz, ddz], forces, act)
    return Trajectory(t, z, dz, ddz, v, i_pred, {"kind": "quintic"})


@pytest.fixture(scope="module")
def design(setup1):
    return discrete_design(setup1, T)


# ----------------------------------------------------------------- flatness
def test_distribution_is_eq22_exactly_and_minimum_norm(setup1, forces1):
    rng = np.random.default_rng(3)
    z = rng.uniform(0.0, 7e-3, 50)
    F = rng.uniform(-2e-4, 2e-4, 50)
    i = distribute(F, z, forces1)
    f = forces1.f_em(z).T                                  # (50, n)
    assert i.shape == (50, setup1.n_coils)
    np.testing.assert_allclose(np.sum(i * f, axis=1), F, rtol=1e-13, atol=1e-22)  # eq. (22)
    for k in range(50):
        lsq = np.linalg.lstsq(f[k][None, :], [F[k]], rcond=None)[0]    # minimum-norm solution
        np.testing.assert_allclose(i[k], lsq, rtol=1e-10, atol=1e-18)
        np.testing.assert_allclose(distribute(F[k], float(z[k]), forces1), i[k], rtol=1e-13)


def test_flat_currents_invert_the_model_and_vectorise(setup1, forces1):
    xi = np.array([[2.6e-3, 0.05, 3.0], [4.0e-3, -0.1, -8.0], [5.0671e-3, 0.0, 0.0]])
    i = flat_currents(xi, forces1, setup1)
    assert i.shape == (3, setup1.n_coils)
    for row, cur in zip(xi, i):
        np.testing.assert_allclose(flat_currents(row, forces1, setup1), cur, rtol=1e-13)
        assert model_acceleration(row[0], row[1], cur, forces1, setup1) == pytest.approx(
            row[2], abs=1e-9)
    assert np.max(np.abs(i[2])) < 1e-5   # at an equilibrium at rest: (almost) no current


# ------------------------------------------------------------------ design
def test_continuous_design_reproduces_table4(setup1):
    cd = continuous_design(setup1)
    # Table 4 K_i = [-280.3, 1.19; 0.41, -279.8]: off-diagonals exact; the diagonal is
    # (L M)_ii - R, and the paper's resistance from Table 3's wire (281.55 Ohm, printed
    # 281) shifts it by 0.55: -279.64 - 0.55 = -280.19, -279.24 - 0.55 = -279.79.
    np.testing.assert_allclose(cd.K_i, [[-279.64, 1.19], [0.41, -279.24]], atol=1e-9)
    np.testing.assert_allclose(cd.K_i - 0.55 * np.eye(2), [[-280.3, 1.19], [0.41, -279.8]],
                               atol=0.12)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(cd.A_cl)),
                               np.sort_complex(TABLE4_POLES_I), atol=1e-9)
    # Table 4 K_z = [7500, 110, 0.5] x 10^3; the exact third gain is 550 = -sum(p_z).
    np.testing.assert_allclose(cd.K_z, [7.5e6, 1.1e5, 550.0], rtol=1e-12)
    # scipy's place_poles gives another gain with the same poles (coil indices swapped)
    cp = continuous_design(setup1, method="place")
    np.testing.assert_allclose(cp.K_i, cd.K_i[::-1, ::-1], atol=1e-6)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(cp.A_cl)),
                               np.sort_complex(TABLE4_POLES_I), atol=1e-6)
    # S_i = K_i + R gives unit DC gain (R + K_i)^-1 S_i; eq. (19) as printed does not
    R = setup1.resistance_ohm
    np.testing.assert_allclose(np.linalg.solve(R + cd.K_i, cd.S_i), np.eye(2), atol=1e-12)
    assert np.max(np.abs(np.linalg.solve(R + cd.K_i, cd.S_i_eq19) - np.eye(2))) > 0.2


def test_discrete_poles_are_the_sampled_table4_poles(setup1, design):
    np.testing.assert_allclose(np.sort_complex(design.inner_poles),
                               np.sort_complex(np.exp(np.array(TABLE4_POLES_I) * T)), atol=1e-12)
    np.testing.assert_allclose(np.sort_complex(design.outer_poles),
                               np.sort_complex(np.exp(np.array(TABLE4_POLES_Z) * T)), atol=1e-9)
    # the continuous K_i run naively at 2 kHz: poles near 1 (-6 and -16 1/s), not exp(p_i T)
    naive = np.linalg.eigvals(design.Phi - design.Gamma @ design.continuous.K_i)
    assert np.all(np.abs(naive) > 0.99)


def test_sampled_coil_loop_follows_the_design_on_the_plant_stepper(setup1, forces1, design):
    """Exact-ZOH plant stepper + discrete inner law: i_k+1 = A_d i_k + (I - A_d) w.

    Back-EMF off here, so that the coil loop is exactly the linear system (17) the
    design is for (the closed-loop runs below have it on, compensated).
    """
    import dataclasses

    from kickcatch_ros.magnetic.model import equilibrium_state
    params = ModelParams(dataclasses.replace(setup1, back_emf=False), forces1)
    stepper = MagneticStepper(params, T)
    x = equilibrium_state(Z_LOW, params)
    w = np.array([2e-3, -1e-3])   # A, held reference currents
    i_des = x[2:4].copy()
    for k in range(16):
        x = stepper.step(k * T, x, -design.K_d @ x[2:4] + design.S_d @ w)
        i_des = design.A_d @ i_des + (np.eye(2) - design.A_d) @ w
        np.testing.assert_allclose(x[2:4], i_des, rtol=1e-9, atol=1e-15)
    assert np.max(np.abs(i_des - w)) < 0.06 * np.max(np.abs(w))   # |0.8187|^16 = 0.041


# ---------------------------------------------------------- closed loop runs
def test_sampled_loop_tracks_like_the_continuous_design(setup1, forces1):
    """Noise-free plant + discrete controller against the ideal continuous controller.

    Bound 1.5 um: the continuous loop (true state, exact feedback linearisation) tracks
    to 0.3 um; the sampled loop is exact at the samples up to the intra-sample change
    of the magnet forces, whose compensation (jerk correction) leaves about 0.4 um,
    and the observer (0.5 um quantised sensor) adds 0.1-0.2 um. Without the jerk
    correction the sampled loop lags by 4 um, so the bound also guards it.
    """
    params = ModelParams(setup1, forces1)
    for start, zf in (("equilibrium0", Z_HIGH), ("equilibrium1", Z_LOW)):
        plant = make_plant(setup1, forces1, initial_state=start, **NOISE_OFF)
        x0 = plant.x.copy()
        traj = quintic(setup1, forces1, x0[0], zf, 0.04)
        res = run_transition(plant, MagneticController(setup1, forces1, T), traj, t_max=0.05,
                             hold_after=0.0)
        tc, Xc = simulate_continuous(params, traj, x0, 0.05, t_eval=res.t - res.t[0])
        z_ref = np.array([traj.at(t)[0][0] for t in tc])
        assert np.max(np.abs(Xc[:, 0] - z_ref)) < 0.5e-6
        assert np.max(np.abs(res.z_true[:len(tc)] - Xc[:, 0])) < 1.5e-6


@pytest.fixture(scope="module")
def noisy_runs(setup1, forces1):
    """2.51 -> 5.07 mm and 5.07 -> 2.51 mm in 40 ms, plant defaults (sensor noise on)."""
    out = {}
    for start, zf in (("equilibrium0", Z_HIGH), ("equilibrium1", Z_LOW)):
        plant = make_plant(setup1, forces1, initial_state=start)
        traj = quintic(setup1, forces1, plant.x[0], zf, 0.04)
        out[start] = run_transition(plant, MagneticController(setup1, forces1, T), traj,
                                    t_max=1.0, hold_after=0.2)
    return out


@pytest.mark.parametrize("start", ["equilibrium0", "equilibrium1"])
def test_transition_with_noise_settles_switches_off_and_stays(setup1, noisy_runs, start):
    res = noisy_runs[start]
    assert res.settled and res.coils_off
    assert res.max_track_error < 15e-6     # 3.4-7.9 um over seeds 1-10 (sensor: 2 um)
    assert res.settle_time <= 0.04 + 0.03             # T_f + dwell (10 ms) + margin
    off = np.flatnonzero(res.mode == "rest")
    assert res.t[off[-1]] - res.t[off[0]] >= 0.2 - 1e-9
    assert np.all(res.u[off] == 0.0)
    assert np.max(np.abs(res.currents[off[1:]])) < 1e-6      # no energy at rest
    assert np.max(np.abs(res.z_true[off] - res.z_goal)) < 10e-6   # stays in its well
    assert res.final_error < 2e-6
    assert np.max(np.abs(res.u)) <= setup1.coil_u_max


@pytest.mark.parametrize("start", ["equilibrium0", "equilibrium1"])
def test_observer_velocity_error_is_bounded_with_noise(noisy_runs, start):
    res = noisy_runs[start]
    err = res.dz_hat - res.dz_true
    assert np.sqrt(np.mean(err**2)) < 1.5e-3          # m/s rms
    assert np.max(np.abs(err)) < 5e-3                 # m/s
    assert np.sqrt(np.mean((res.z_hat - res.z_true) ** 2)) < 2e-6   # better than the sensor


@pytest.mark.parametrize("start", ["equilibrium0", "equilibrium1"])
def test_one_sample_command_delay_is_compensated(setup1, forces1, noisy_runs, start):
    """Real time: each command is applied one sample late (contract). With command_delay=1
    the loop tracks as well as the lock-step loop; the delay-blind controller does not."""
    zf = Z_HIGH if start == "equilibrium0" else Z_LOW

    def run(command_delay):
        plant = make_plant(setup1, forces1, initial_state=start)
        traj = quintic(setup1, forces1, plant.x[0], zf, 0.04)
        ctl = MagneticController(setup1, forces1, T, command_delay=command_delay)
        return run_transition(plant, ctl, traj, t_max=1.0, hold_after=0.2, plant_delay=1)

    res, blind = run(1), run(0)
    assert res.settled and res.coils_off and res.final_error < 2e-6
    # the same bound as the delay-free loop, and within 2 um of its error (4.6 / 3.4 um)
    assert res.max_track_error < 15e-6
    assert res.max_track_error < noisy_runs[start].max_track_error + 2e-6
    assert blind.max_track_error > 100e-6          # 245-524 um: the delay matters


def test_kick_then_catch_with_the_real_time_delay(setup1, forces1):
    """A kick keeps its start time; the catch works with the one-sample command delay."""
    plant = make_plant(setup1, forces1)
    ctl = MagneticController(setup1, forces1, T, command_delay=1)
    traj = quintic(setup1, forces1, 0.0, Z_LOW, 0.04)   # lift without kick, then the kick run
    res = run_transition(plant, ctl, traj, t_max=0.5, hold_after=0.05)
    assert res.settled and res.coils_off
    volts = 20.0
    plant = make_plant(setup1, forces1)
    ballistic = make_plant(setup1, forces1, **NOISE_OFF, **{"kick.scatter_rel": 0.0})
    ballistic.command_kick(peak_voltage=volts, start_time=T)   # the delayed controller kicks at t + T
    for _ in range(3):
        ballistic.command_coils([0.0, 0.0])
        ballistic.advance()
    z0, dz0 = ballistic.x[0], ballistic.x[1]
    ddz0 = model_acceleration(z0, dz0, np.zeros(2), forces1, setup1)
    traj = quintic(setup1, forces1, z0, Z_LOW, 0.04, dz0, ddz0)
    ctl = MagneticController(setup1, forces1, T, command_delay=1)
    res = run_transition(plant, ctl, traj, Kick.volts(volts), t_max=0.5, hold_after=0.1)
    assert plant.stats.kicks_accepted == 1 and plant.kick.t_start == pytest.approx(T)
    assert res.settled and res.coils_off
    assert np.max(np.abs(res.z_true[res.mode == "rest"] - Z_LOW)) < 10e-6
    assert res.max_track_error < 250e-6


def _lossy_move(setup1, forces1, lost):
    """2.51 -> 5.07 mm in 40 ms, commands one sample late, every tenth sample lost:
    ``lost`` is 'missed' (ctl.missed) or 'invalid' (a step without data: 0 V)."""
    plant = make_plant(setup1, forces1, initial_state="equilibrium0")
    traj = quintic(setup1, forces1, plant.x[0], Z_HIGH, 0.04)
    ctl = MagneticController(setup1, forces1, T, command_delay=1)
    ctl.start(traj, NO_KICK)
    held, est, track = np.zeros(2), [], []
    for k in range(300):
        m = plant.measure()
        z_hat = None
        if k % 10 == 5 and lost == "missed":
            ctl.missed(m.t)
        elif k % 10 == 5:
            out = ctl.step(m.t, None, None)
        else:
            out = ctl.step(m.t, m.position, m.currents)
            z_hat = out.diagnostics["z_hat"]  # the estimate for t + T (command_delay 1)
            if "xi_ref" in out.diagnostics:
                track.append(abs(out.diagnostics["xi_ref"][0] - z_hat))
        plant.command_coils(held)             # applied one sample late
        held = out.u_coil
        plant.advance()
        if z_hat is not None:
            est.append(abs(z_hat - plant.x[0]))
    return max(est), max(track), abs(plant.x[0] - Z_HIGH)


def test_missed_samples_are_predicted_with_the_held_command(setup1, forces1):
    """Samples that never reach the controller (real time, late ticks): the observer
    predicts across them with the command the plant held. The plant holds a command over
    two samples then, a disturbance the loop removes; treating the gap as a step without
    data (0 V predicted) instead loses the estimate's consistency with what was applied."""
    est, track, final = _lossy_move(setup1, forces1, "missed")
    assert est < 8e-6                 # 5.2 um (3.7 um with no sample lost; sensor 2 um)
    assert track < 250e-6 and final < 20e-6          # 158 um peak, then settles
    _, track_invalid, _ = _lossy_move(setup1, forces1, "invalid")
    assert track_invalid > 2 * track                 # 710 um


def test_kick_then_catch_from_the_piezo(setup1, forces1):
    """Rest -> 20 V kick -> coils off for T_kick -> track to 2.51 mm -> settle -> off."""
    volts = 20.0
    ballistic = make_plant(setup1, forces1, **NOISE_OFF, **{"kick.scatter_rel": 0.0})
    ballistic.command_kick(peak_voltage=volts, start_time=0.0)
    for _ in range(2):                       # T_kick = 1 ms = 2 samples, coils off
        ballistic.command_coils([0.0, 0.0])
        ballistic.advance()
    z0, dz0 = ballistic.x[0], ballistic.x[1]
    ddz0 = model_acceleration(z0, dz0, np.zeros(2), forces1, setup1)
    traj = quintic(setup1, forces1, z0, Z_LOW, 0.04, dz0, ddz0)

    plant = make_plant(setup1, forces1)      # noise and 2 % kick scatter on
    ctl = MagneticController(setup1, forces1, T)
    for _ in range(4):                       # at rest: nothing happens without a start
        m = plant.measure()
        out = ctl.step(m.t, m.position, m.currents)
        assert out.mode == "rest" and out.kick is None and np.all(out.u_coil == 0.0)
        plant.advance()
    res = run_transition(plant, ctl, traj, Kick.volts(volts), t_max=0.5, hold_after=0.1)
    assert list(res.mode[:3]) == ["kick", "kick", "track"] and np.all(res.u[:2] == 0.0)
    assert plant.stats.kicks_accepted == 1 and plant.kick.t_start == pytest.approx(res.t[0])
    assert res.settled and res.coils_off
    assert np.max(np.abs(res.z_true[res.mode == "rest"] - Z_LOW)) < 10e-6
    # the 2 % (1 sigma) kick scatter shifts the launch; feedback removes it (40-115 um
    # peak over seeds 1-8)
    assert res.max_track_error < 250e-6
    assert np.max(np.abs(res.u)) <= setup1.coil_u_max


def test_lift_off_the_piezo_without_kick(setup1, forces1):
    plant = make_plant(setup1, forces1)
    ctl = MagneticController(setup1, forces1, T)
    for _ in range(20):      # 10 ms at rest on the piezo: the observer must stay put
        m = plant.measure()
        out = ctl.step(m.t, m.position, m.currents)
        plant.command_coils(out.u_coil)
        plant.advance()
    d = out.diagnostics
    assert abs(d["z_hat"] - plant.x[0]) < 3e-6 and abs(d["dz_hat"]) < 1e-3
    traj = quintic(setup1, forces1, plant.x[0], Z_LOW, 0.05)
    res = run_transition(plant, ctl, traj, t_max=0.5, hold_after=0.05)
    assert res.settled and res.coils_off and res.max_track_error < 20e-6   # 3-11 um, seeds 1-8


def test_output_saturates_at_the_coil_limit(setup1, forces1):
    plant = make_plant(setup1, forces1, initial_state="equilibrium0")
    traj = quintic(setup1, forces1, plant.x[0], Z_HIGH, 0.008)   # needs far more than 24 V
    ctl = MagneticController(setup1, forces1, T)
    ctl.start(traj)
    saturated = False
    for _ in range(60):
        m = plant.measure()
        out = ctl.step(m.t, m.position, m.currents)
        assert np.max(np.abs(out.u_coil)) <= setup1.coil_u_max
        saturated |= out.diagnostics.get("saturated", False)
        plant.command_coils(out.u_coil)
        plant.advance()
    assert saturated and plant.stats.saturated == 0   # the plant never had to clip


def test_invalid_measurement_gives_zero_volts(setup1, forces1):
    plant = make_plant(setup1, forces1, initial_state="equilibrium0")
    ctl = MagneticController(setup1, forces1, T)
    ctl.start(quintic(setup1, forces1, plant.x[0], Z_HIGH, 0.04))
    for _ in range(10):
        m = plant.measure()
        out = ctl.step(m.t, m.position, m.currents)
        plant.command_coils(out.u_coil)
        plant.advance()
    assert out.mode == "track" and np.any(out.u_coil != 0.0)
    for pos, cur in ((math.nan, m.currents), (m.position, [math.nan, 0.0]),
                     (m.position, [0.0, math.inf]), (m.position, [0.0]), (math.inf, m.currents),
                     (None, m.currents), (m.position, None)):
        bad = ctl.step(plant.t, pos, cur)
        assert np.all(bad.u_coil == 0.0) and bad.diagnostics["valid"] is False
        assert bad.kick is None and bad.mode == "track"
    m = plant.measure()
    assert ctl.step(m.t, m.position, m.currents).diagnostics["valid"] is True


def test_step_is_deterministic(setup1, forces1):
    traj = quintic(setup1, forces1, Z_LOW, Z_HIGH, 0.04)
    outs = []
    for _ in range(2):
        ctl = MagneticController(setup1, forces1, T)
        ctl.start(traj)
        r = np.random.default_rng(7)
        outs.append([ctl.step(k * T, Z_LOW + 2e-6 * r.standard_normal(),
                              1e-5 * r.standard_normal(2)).u_coil for k in range(30)])
    np.testing.assert_array_equal(np.array(outs[0]), np.array(outs[1]))


def test_reference_sampler_matches_trajectory_at(setup1, forces1):
    traj = quintic(setup1, forces1, Z_LOW, Z_HIGH, 0.04, h=1e-3)
    ref = ReferenceSampler(traj)
    for tq in np.r_[np.linspace(-1e-3, 0.045, 97), 0.04]:
        xi, v = traj.at(tq)
        np.testing.assert_allclose(ref.at(tq), [*xi, v], rtol=1e-12, atol=1e-18)


def test_settle_timeout_switches_off_and_says_so(setup1, forces1):
    plant = make_plant(setup1, forces1, initial_state="equilibrium0")
    strict = ControllerSettings(settle_pos_tol=1e-7, settle_timeout=0.02)   # unreachable
    ctl = MagneticController(setup1, forces1, T, strict)
    res = run_transition(plant, ctl, quintic(setup1, forces1, plant.x[0], Z_HIGH, 0.04),
                         t_max=0.2, hold_after=0.01)
    assert not res.settled and ctl.settle_timed_out and res.coils_off
    assert res.settle_time == pytest.approx(0.04 + 0.02, abs=1e-3)


def test_settings_from_parameters():
    assert ControllerSettings.from_flat({}) == ControllerSettings()
    assert ControllerSettings().poles_z == TABLE4_POLES_Z
    s = ControllerSettings.from_flat({"controller.settle_dwell_s": 0.02,
                                      "controller.inner_design": "place"})
    assert s.settle_dwell == 0.02 and s.inner_design == "place"
