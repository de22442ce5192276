"""Sphere action controller (Sections 4.2-5, eqs. 54-63): geometry, rotation-width network and
its inverse, learning, basic vs extended control on a synthetic and on the real discrete model.
"""
import dataclasses
import math

import numpy as np
import pytest

from kickcatch_ros.settings import PARAMS_DIR, SettingsError, load_param_file
from kickcatch_ros.sphere import action_control as ac
from kickcatch_ros.sphere import geometry as geo
from kickcatch_ros.sphere.action_control import ActionControlSettings, SphereActionController

D = math.pi / 180.0
KNOTS = ac.make_knots(3, 0.25, 1.0)
REF = np.array([0.01, 0.02, math.sqrt(1 - 0.0005)])          # Section 5 setpoint


def settings(**over):
    return ActionControlSettings.from_flat({f"sphere.controller.{k}": v for k, v in over.items()})


def ref_at(tilt, azimuth):
    return np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth),
                     math.cos(tilt)])


# --- synthetic discrete model: known directions (ideal + 12 deg) and width curve -----------------

TRUE_SIGMA = (ac.IDEAL_SIGMA + 12 * D) % (2 * math.pi)


def h_true(u):
    return 0.7 * D * max((u - 0.15) / 0.85, 0.0) ** 1.5


def synthetic_kick(n, a, u):
    return n + h_true(u) * np.array([math.cos(TRUE_SIGMA[a]), math.sin(TRUE_SIGMA[a])])


def tracking_ref(t, amp=0.1, period=150):
    th = 2 * math.pi * t / period                                  # eq. (64)'s shape
    return amp * math.cos(th) * np.array([math.cos(th), math.sin(th)])


@pytest.fixture(scope="module")
def prelearned():
    c = SphereActionController()
    r = ac.run_kicks(c, synthetic_kick, tracking_ref, (0.0, 0.0), 600)
    return c.state_dict(), r


# --- settings ------------------------------------------------------------------------------------

def test_settings_from_the_parameter_file_match_the_defaults():
    s = ActionControlSettings.from_flat(load_param_file(PARAMS_DIR / "sphere_actuator.yaml", "x"))
    d = ActionControlSettings.from_flat()
    assert s == dataclasses.replace(d, min_learning_motion_rad=s.min_learning_motion_rad)
    assert s.min_learning_motion_rad == pytest.approx(d.min_learning_motion_rad, rel=1e-12)
    assert s.learning_rate_direction == 0.9 and s.learning_rate_bias == 0.1      # Table A1
    assert s.alpha_w_si == pytest.approx(0.1 * D)
    with pytest.raises(SettingsError, match="u_k_min"):
        settings(u_k_min=0.8, u_k_max=0.5)
    with pytest.raises(SettingsError, match="mode"):
        settings(mode="fancy")
    with pytest.raises(SettingsError, match="n_segments"):
        settings(n_segments=0)


# --- geometry (54)-(58) --------------------------------------------------------------------------

@pytest.mark.parametrize("tilt_deg, az_deg", [(1.0, 30.0), (20.0, 135.0), (5.0, 300.0), (0.3, 180.0)])
def test_theta_and_phi_from_zero_rotation(tilt_deg, az_deg):
    theta, phi = ac.error_angles((0.0, 0.0), ref_at(tilt_deg * D, az_deg * D))
    assert theta == pytest.approx(az_deg * D, abs=1e-12)
    assert phi == pytest.approx(tilt_deg * D, abs=1e-12)


def test_theta_and_phi_hand_cases():
    # e_y < 0 branch of (56): Theta = 2 pi - acos(e_x / |e_xy|)
    n = (0.1, 0.1)
    theta, _ = ac.error_angles(n, geo.normal_3d((0.1, 0.05)))
    assert theta == pytest.approx(1.5 * math.pi)
    # Phi robust to rounding: identical normals give exactly 0, never NaN
    for n in [(0.0, 0.0), (0.3, -0.2), (1e-9, 0.0)]:
        theta, phi = ac.error_angles(n, geo.normal_3d(n))
        assert phi == 0.0 and 0.0 <= theta < 2 * math.pi
    assert ac.error_angles((0.0, 0.0), np.array([0.0, 0.0, 1.0 + 1e-16]))[1] == 0.0


def test_action_choice_picks_the_closest_direction_across_the_wrap():
    sig = ac.IDEAL_SIGMA                                         # 315, 225, 135, 45 deg
    assert ac.choose_action(350 * D, sig) == 0
    assert ac.choose_action(10 * D, sig) == 3
    assert ac.choose_action(180 * D, sig) == 1                   # tie 225/135 -> lower action
    assert ac.choose_action(140 * D, sig) == 2
    # a learned direction just below 2 pi is next to Theta just above 0
    assert ac.choose_action(1 * D, np.array([359, 90, 180, 270]) * D) == 0
    assert ac.choose_action(359 * D, np.array([1, 90, 180, 270]) * D) == 0


def test_rests_only_while_phi_is_within_phi_min():
    c = SphereActionController(settings(phi_min_rad=0.05 * D))
    for tilt, kick in [(0.049, False), (0.05, False), (0.051, True)]:
        d = c.decide((0.0, 0.0), ref_at(tilt * D, 0.7))
        assert d.kick is kick and 0 <= d.action <= 3
        assert c.settings.u_k_min <= d.u_k <= c.settings.u_k_max
    assert "rest" in c.decide((0.0, 0.0), ref_at(0.01 * D, 0.0)).reason


def test_references_beyond_the_workspace_are_clamped():
    c = SphereActionController()
    d = c.decide((0.0, 0.0), ref_at(50 * D, 1.0))
    assert d.ref_clamped
    assert math.acos(d.ref[2]) == pytest.approx(40 * D)
    assert math.atan2(d.ref[1], d.ref[0]) == pytest.approx(1.0)
    assert np.linalg.norm(d.ref) == pytest.approx(1.0)
    d2 = c.decide((0.0, 0.0), ref_at(39 * D, 1.0) * 3.0)         # any length, normalised
    assert not d2.ref_clamped and np.allclose(d2.ref, ref_at(39 * D, 1.0))
    d3 = c.decide((0.0, 0.0), (0.01, 0.02))                      # x, y part only
    assert np.allclose(d3.ref, REF) and not d3.ref_clamped


# --- Fig. 11 -------------------------------------------------------------------------------------

def test_kick_target_is_the_foot_of_the_perpendicular():
    n = np.array([0.05, -0.02])
    for sigma, ref_xy in [(45 * D, (0.07, 0.01)), (200 * D, (-0.1, -0.1)), (300 * D, (0.1, -0.2))]:
        ref = geo.normal_3d(ref_xy)
        n_star, psi, s = ac.kick_target(n, sigma, ref)
        d = np.array([math.cos(sigma), math.sin(sigma)])
        assert s > 0 and np.allclose(n_star, n + s * d)
        assert (np.asarray(ref_xy) - n_star) @ d == pytest.approx(0.0, abs=1e-15)
        line = n + np.linspace(0, 2 * s, 2001)[:, None] * d          # closest point of the line
        assert np.min(np.linalg.norm(line - ref_xy, axis=1)) >= np.linalg.norm(n_star - ref_xy) - 1e-15
        a3, b3 = geo.normal_3d(n), geo.normal_3d(n_star)
        assert psi == pytest.approx(math.acos(a3 @ b3), rel=1e-6)
    # a reference behind the kick line: a kick only goes forward (s clamped to 0)
    n_star, psi, s = ac.kick_target(n, 45 * D, geo.normal_3d((0.0, -0.07)))
    assert s == 0.0 and psi == 0.0 and np.array_equal(n_star, n)


# --- rotation-width network (59)-(60) ------------------------------------------------------------

def test_network_is_the_piecewise_linear_sum_of_ramps():
    w = np.array([0.01, -0.004, 0.002])
    for u in [0.25, 0.3, 0.5, 0.6, 0.75, 0.9, 1.0]:
        want = 0.001 + sum(wi * max(u - k, 0) for wi, k in zip(w, KNOTS))
        assert ac.width(u, 0.001, w, KNOTS) == pytest.approx(want)
    assert np.allclose(KNOTS, [0.25, 0.5, 0.75])
    assert ac.segment_slope(w, 1) == pytest.approx(0.006)
    c = SphereActionController()                                  # initial guess: (0.25, 0), (1, 0.54 deg)
    assert c.width(2, 0.25) == 0.0 and c.width(2, 1.0) == pytest.approx(0.54 * D)
    assert c.width(2, 0.625) == pytest.approx(0.27 * D)


def test_inverse_is_exact_on_a_monotone_network():
    b, w = 0.0005, np.array([0.012, 0.004, -0.006])              # rising, slopes 12, 16, 10 mrad
    lo, hi = ac.width(0.25, b, w, KNOTS), ac.width(1.0, b, w, KNOTS)
    for psi in np.linspace(lo, hi, 37):
        u, _ = ac.inverse_width(psi, b, w, KNOTS, 1.0)
        assert ac.width(u, b, w, KNOTS) == pytest.approx(psi, abs=1e-15)
    assert ac.inverse_width(hi + 1.0, b, w, KNOTS, 1.0)[0] == 1.0      # above max: u of the max
    assert ac.inverse_width(lo - 1.0, b, w, KNOTS, 1.0)[0] == 0.25     # below min: u of the min
    assert ac.inverse_width(-1.0, -b, -w, KNOTS, 1.0)[0] == 1.0        # falling: min at u_max


def test_inverse_takes_the_least_intensity_on_a_non_injective_network():
    w = np.array([0.04, -0.08, 0.08])         # node values 0, 0.01, -0.0, 0.01: rise, fall, rise
    nodes = ac.width(np.array([0.25, 0.5, 0.75, 1.0]), 0.0, w, KNOTS)
    assert np.allclose(nodes, [0.0, 0.01, 0.0, 0.01])
    u, seg = ac.inverse_width(0.005, 0.0, w, KNOTS, 1.0)            # three solutions
    assert u == pytest.approx(0.375) and seg == 0
    assert ac.inverse_width(0.02, 0.0, w, KNOTS, 1.0)[0] == pytest.approx(0.5)   # max twice: least
    assert ac.inverse_width(-0.02, 0.0, w, KNOTS, 1.0)[0] == 0.25               # min twice: least
    flat = np.array([0.02, -0.02, 0.0])                           # flat after u = 0.5
    assert ac.inverse_width(0.005, 0.0, flat, KNOTS, 1.0)[0] == pytest.approx(0.5)


def test_inverse_stays_in_range_and_finds_the_least_solution_for_random_networks():
    rng = np.random.default_rng(3)
    grid = np.linspace(0.25, 1.0, 3001)
    for _ in range(200):
        b, w = rng.normal(0, 0.003), rng.normal(0, 0.02, 3)
        vals = ac.width(grid, b, w, KNOTS)
        psi = rng.uniform(vals.min() - 0.003, vals.max() + 0.003)
        u, _ = ac.inverse_width(psi, b, w, KNOTS, 1.0)
        assert 0.25 <= u <= 1.0
        if vals.min() <= psi <= vals.max():
            assert ac.width(u, b, w, KNOTS) == pytest.approx(psi, abs=1e-12)
            before = vals[grid < u - 1e-9] - psi                  # no solution at a lower u_K
            assert before.size == 0 or np.all(before > 0) or np.all(before < 0)
        else:
            target = vals.max() if psi > vals.max() else vals.min()
            assert ac.width(u, b, w, KNOTS) == pytest.approx(target, abs=1e-12)


@pytest.mark.parametrize("b, w, psi", [
    (0.0, [0.012, 0.0, 0.0], 0.002),
    (0.0, [0.012, 0.0, 0.0], 0.008),
    (0.0005, [0.012, 0.004, -0.006], 0.0045),
    (0.0005, [0.012, 0.004, -0.006], 0.009),
    (0.0, [0.04, -0.08, 0.08], 0.004),                            # first branch of a non-injective h
])
def test_derivative_of_the_inverse_matches_finite_differences(b, w, psi):
    w = np.asarray(w, float)
    g = ac.dinverse_dw(psi, b, w, KNOTS, 1.0)
    eps = 1e-7
    fd = np.array([(ac.inverse_width(psi, b, w + eps * e, KNOTS, 1.0)[0]
                    - ac.inverse_width(psi, b, w - eps * e, KNOTS, 1.0)[0]) / (2 * eps)
                   for e in np.eye(3)])
    assert np.allclose(g, fd, rtol=1e-5, atol=1e-6)
    assert np.any(g != 0)


def test_flat_segments_are_guarded():
    w = np.array([0.0, 0.0, 0.0])                                 # h = b: flat everywhere
    g = ac.dinverse_dw(0.003, 0.001, w, KNOTS, 1.0, min_slope=1e-3)
    assert np.all(np.isfinite(g))
    with pytest.raises(ValueError, match="min_slope"):
        ac.dinverse_dw(0.003, 0.001, w, KNOTS, 1.0)
    c = SphereActionController()
    c.load_state({**c.state_dict(), "weights_rad_per_u": np.zeros((4, 3)).tolist()})
    d = c.decide((0.0, 0.0), REF)
    before = c.width(d.action, d.u_k)
    n1 = synthetic_kick(np.zeros(2), d.action, d.u_k)
    out = c.learn(d, (0.0, 0.0), n1)
    assert np.all(np.isfinite(c.weights))
    assert abs(c.width(d.action, d.u_k) - out["psi_achieved"]) < abs(before - out["psi_achieved"])


# --- learning (61)-(63) --------------------------------------------------------------------------

def one_kick(c, n0=(0.0, 0.0), ref=REF, kick=synthetic_kick):
    d = c.decide(n0, ref)
    return d, kick(np.asarray(n0, float), d.action, d.u_k)


def test_printed_sign_of_eq63_diverges_and_ours_converges():
    for true_scale in (0.5, 1.6):                                 # prediction too high, too low
        c = SphereActionController()
        d = c.decide((0.0, 0.0), ref_at(0.3 * D, 50 * D))          # in range: psi* = h(u_K)
        a, u = d.action, d.u_k
        assert 0.25 < u < 1.0
        psi_ach = true_scale * d.psi_pred
        e = d.psi_pred - psi_ach
        b, w = c.bias[a], c.weights[a]
        g = ac.dinverse_dw(psi_ach, b, w, c.knots, 1.0, c.settings.min_slope_rad)
        alpha = c.settings.alpha_w_si
        printed = ac.width(u, b, w - alpha * e * g, c.knots)      # w <- w - alpha_w (Psi - Psi~) dh^-1/dw
        ours = ac.width(u, b, w + alpha * e * g, c.knots)
        assert abs(printed - psi_ach) > abs(e) > abs(ours - psi_ach)
        n1 = psi_ach * np.array([math.cos(d.sigma), math.sin(d.sigma)])
        out = c.learn(d, (0.0, 0.0), n1)
        assert out["psi_error"] == pytest.approx(e, rel=1e-3)
        assert abs(c.width(a, u) - psi_ach) < abs(e)


def test_alpha_w_in_rad_would_overshoot():
    # Table A1's 0.1 read in rad instead of deg: one update moves h(u_K) past Psi~ by more
    # than the original error (the reason for learning_rate_weights_unit_rad).
    c = SphereActionController(settings(learning_rate_weights_unit_rad=1.0))
    d = c.decide((0.0, 0.0), ref_at(1.0 * D, 50 * D))
    psi_ach = 0.9 * h_true(1.0)
    e = d.psi_pred - psi_ach
    c.learn(d, (0.0, 0.0), psi_ach * np.array([math.cos(d.sigma), math.sin(d.sigma)]))
    assert abs(c.width(d.action, d.u_k) - psi_ach) > abs(e)


def test_direction_learning_wraps_and_tiny_kicks_do_not_teach_sigma():
    c = SphereActionController(settings(learning_rate_direction=0.5))
    st = c.state_dict()
    st["sigma_rad"][3] = 359 * D
    c.load_state(st)
    d = c.decide((0.0, 0.0), ref_at(1 * D, 2 * D))
    assert d.action == 3
    out = c.learn(d, (0.0, 0.0), 0.01 * np.array([math.cos(5 * D), math.sin(5 * D)]))
    assert out["sigma_error"] == pytest.approx(-6 * D)              # wrap(359 - 5) deg
    assert c.sigma[3] == pytest.approx(2 * D)                        # halfway, across 0
    sigma_before = c.sigma
    out = c.learn(d, (0.0, 0.0), (1e-5, -2e-5))                      # hardly moved
    assert out["learned"] and not out["sigma_learned"] and out["sigma_error"] is None
    assert np.array_equal(c.sigma, sigma_before)
    assert out["psi_achieved"] == pytest.approx(math.hypot(1e-5, 2e-5), rel=1e-6)
    assert not c.learn(c.decide((0.0, 0.0), (0.0, 0.0)), (0, 0), (0, 0))["learned"]   # resting


def test_learned_directions_and_widths_converge_on_a_synthetic_model(prelearned):
    state, r = prelearned
    c = SphereActionController()
    c.load_state(state)
    assert np.all(np.bincount(r["action"][r["kick"]], minlength=4) > 50)
    for a in range(4):
        assert abs(ac.wrap_angle(c.sigma[a] - TRUE_SIGMA[a])) < 1 * D
    kicked = r["kick"]
    initial = SphereActionController()
    for a in range(4):                  # the intensities this action used in the second half
        used = kicked & (r["action"] == a) & (np.arange(len(kicked)) >= 300)
        for u in np.quantile(r["u_k"][used], [0.25, 0.5, 0.75]):
            assert c.width(a, u) == pytest.approx(h_true(u), abs=0.015 * D)
        err = [[abs(m.width(a, u) - h_true(u)) for u in r["u_k"][used]] for m in (c, initial)]
        assert np.mean(err[0]) < 0.5 * np.mean(err[1])      # slow: alpha_w of Table A1
    err = (r["psi_pred"] - r["psi_achieved"])[kicked]
    assert np.median(np.abs(err[-100:])) < 0.015 * D < np.median(np.abs(err[:20]))


# --- setpoint control (Section 5.1, Figs. 13-14) -------------------------------------------------

def test_extended_reaches_the_setpoint_and_basic_oscillates(prelearned):
    runs = {}
    for name, mode in (("basic", "basic"), ("extended", "extended"), ("pre", "extended")):
        c = SphereActionController(settings(mode=mode, phi_min_rad=0.05 * D))
        if name == "pre":
            c.load_state(prelearned[0])
        runs[name] = ac.run_kicks(c, synthetic_kick, REF, (0.0, 0.0), 30)
    for name in ("extended", "pre"):
        r = runs[name]
        first_rest = int(np.argmin(r["kick"]))
        assert not r["kick"][first_rest] and first_rest <= 6
        assert not np.any(r["kick"][first_rest:])                     # stays at rest
        assert r["phi"][-1] <= 0.05 * D
    assert np.argmin(runs["pre"]["kick"]) <= np.argmin(runs["extended"]["kick"])
    basic = runs["basic"]
    assert np.all(basic["kick"]) and np.all(basic["phi"][5:] > 0.05 * D)  # never rests
    assert np.all(basic["u_k"] == 1.0) and np.allclose(basic["sigma"], ac.IDEAL_SIGMA)


def test_switching_mode_keeps_the_learned_state(prelearned):
    c = SphereActionController()
    c.load_state(prelearned[0])
    learned = c.state_dict()
    c.mode = "basic"
    d = c.decide((0.0, 0.0), REF)
    assert d.mode == "basic" and d.u_k == 1.0 and d.sigma == pytest.approx(ac.IDEAL_SIGMA[d.action])
    assert not c.learn(d, (0.0, 0.0), synthetic_kick(np.zeros(2), d.action, 1.0))["learned"]
    c.mode = "extended"
    assert c.state_dict() == learned
    assert c.decide((0.0, 0.0), REF).sigma == pytest.approx(c.sigma[d.action])
    with pytest.raises(ValueError, match="mode"):
        c.mode = "other"
    c.reset()
    assert np.allclose(c.sigma, ac.IDEAL_SIGMA) and c.state_dict() != learned


# --- the real discrete model with a 12 deg direction mismatch ------------------------------------

@pytest.fixture(scope="module")
def table_model(tmp_path_factory):
    from kickcatch_ros.sphere.params import load_sphere
    from kickcatch_ros.sphere.primitives import default_table
    return default_table(load_sphere(), tmp_path_factory.mktemp("primitives")).model


def test_learned_directions_follow_the_real_discrete_model(table_model):
    rot = np.array([[math.cos(12 * D), -math.sin(12 * D)], [math.sin(12 * D), math.cos(12 * D)]])

    def kick(n, a, u):
        return n + rot @ table_model.delta_n(n, a, u)

    def true_sigma(n, a):
        dn = rot @ table_model.delta_n(n, a, 1.0)
        return math.atan2(dn[1], dn[0])

    c = SphereActionController()
    circle = lambda t: 0.03 * np.array([math.cos(2 * math.pi * t / 40), math.sin(2 * math.pi * t / 40)])
    r = ac.run_kicks(c, kick, circle, (0.0, 0.0), 80)
    for a in range(4):
        idx = np.where(r["kick"] & (r["action"] == a))[0]
        assert len(idx) >= 10
        # the learned direction is the kick's true one where it last kicked ...
        assert abs(ac.wrap_angle(c.sigma[a] - true_sigma(r["n"][idx[-1]], a))) < 1 * D
        # ... which near zero rotation is the ideal one turned by the mismatch
        assert abs(ac.wrap_angle(c.sigma[a] - ac.IDEAL_SIGMA[a] - 12 * D)) < 5 * D
        # and it predicts the next kick's direction far better than the ideal one
        pred = [abs(ac.wrap_angle(r["sigma"][i - 1, a] - true_sigma(r["n"][i], a))) for i in idx[3:]]
        assert np.mean(pred) < 3 * D


# --- persistence and bad input -------------------------------------------------------------------

def test_save_and_load_reproduce_the_decisions(prelearned, tmp_path):
    c = SphereActionController()
    c.load_state(prelearned[0])
    path = tmp_path / "controller.json"
    c.save(path)
    c2 = SphereActionController()
    c2.load(path)
    rng = np.random.default_rng(0)
    for _ in range(50):
        n, ref = rng.uniform(-0.2, 0.2, 2), rng.uniform(-0.2, 0.2, 2)
        d1, d2 = c.decide(n, ref), c2.decide(n, ref)
        for f in dataclasses.fields(d1):
            assert np.all(np.asarray(getattr(d1, f.name)) == np.asarray(getattr(d2, f.name))), f.name
    other = SphereActionController(settings(n_segments=4))
    with pytest.raises(ValueError, match="n_segments"):
        other.load(path)
    bad = c.state_dict()
    bad["bias_rad"] = [0.0, math.nan, 0.0, 0.0]
    with pytest.raises(ValueError, match="finite"):
        c.load_state(bad)
    with pytest.raises(ValueError, match="shape"):
        c.load_state({**c.state_dict(), "sigma_rad": [0.0, 1.0]})


@pytest.mark.parametrize("n, ref, match", [
    ((math.nan, 0.0), REF, "finite"),
    ((0.0, 0.0), (0.0, math.inf, 1.0), "finite"),
    ((0.0, 0.0, 0.0), REF, "shape"),
    ((0.0, 0.0), (0.0, 0.0, 1.0, 0.0), "shape"),
    ((0.8, 0.8), REF, "unit normal"),
    ((0.0, 0.0), (0.1, 0.0, -0.9), "upwards"),
    ((0.0, 0.0), (0.0, 0.0, 0.0), "upwards"),
    (("a", 0.0), REF, "numeric"),
    ([[0.0, 0.0]], REF, "shape"),
])
def test_bad_input_raises(n, ref, match):
    c = SphereActionController()
    with pytest.raises(ValueError, match=match):
        c.decide(n, ref)


def test_decisions_stay_in_range_for_any_state():
    rng = np.random.default_rng(7)
    c = SphereActionController()
    for _ in range(300):
        st = c.state_dict()
        st["sigma_rad"] = rng.uniform(-10, 10, 4).tolist()
        st["bias_rad"] = rng.normal(0, 0.01, 4).tolist()
        st["weights_rad_per_u"] = rng.normal(0, 0.03, (4, 3)).tolist()
        c.load_state(st)
        c.mode = str(rng.choice(ac.MODES))
        d = c.decide(rng.uniform(-0.5, 0.5, 2), ref_at(rng.uniform(0, 60 * D), rng.uniform(0, 7)))
        assert d.action in range(4) and 0.25 <= d.u_k <= 1.0
        assert 0 <= d.theta < 2 * math.pi and 0 <= d.phi <= math.pi and np.all(np.isfinite(d.n_target))
        out = c.learn(d, (0.0, 0.0), rng.uniform(-0.02, 0.02, 2))
        assert np.all(np.isfinite(c.weights)) and np.all(np.isfinite(c.sigma))
        assert out["reason"]
