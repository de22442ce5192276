"""Sphere micromirror physics (second paper): parameters, geometry, fit, model, integration."""
import math
import textwrap

import numpy as np
import pytest
from scipy.integrate import quad

from kickcatch_ros.settings import SettingsError
from kickcatch_ros.sphere import capacitance, compiled, contact, kinematics, model
from kickcatch_ros.sphere.params import DEFAULT_FILE, load_sphere
from kickcatch_ros.sphere.simulate import RectPulses, default_atol, simulate

# Fig. 5 pattern: 35 V on beams 1-2, 80 V on beams 3-4, here 2 ms, simultaneous
KICK = RectPulses((35.0, 35.0, 80.0, 80.0), (0.0,) * 4, (2e-3,) * 4)


@pytest.fixture(scope="module")
def p():
    return load_sphere()


@pytest.fixture(scope="module")
def rest(p):
    return model.rest_state(p)


# --- parameters -------------------------------------------------------------------------------

def test_table_a1_values_and_unit_decisions(p):
    assert p.m_S == pytest.approx(30.973e-6) and p.r == 1e-3 and p.cut_angle == pytest.approx(math.pi / 2)
    assert p.k_z == 35.0                                  # "35 N" read as N/m
    # J_B = 0.2665 ug cm^2: the inertia about the suspension of the beam of Table A1
    # (50 um silicon: electrode L_ES x w_ES, lever (L_B - L_ES) x w_B), whose mass is m_B
    rho_si, t = 2330.0, 50e-6
    m1, m2 = rho_si * t * p.L_ES * p.w_ES, rho_si * t * (p.L_B - p.L_ES) * p.w_B
    assert m1 + m2 == pytest.approx(p.m_B, rel=1e-4)
    j_susp = m1 * p.L_ES ** 2 / 3 + m2 * (p.L_B ** 3 - p.L_ES ** 3) / (3 * (p.L_B - p.L_ES))
    assert j_susp == pytest.approx(p.J_B, rel=1e-3)
    assert p.d_v > 0 and p.mu_c > 0                        # magnitudes, friction opposes the slip


def _override(tmp_path, **values):
    f = tmp_path / "override.yaml"
    body = "\n".join(f"      {k}: {v}" for k, v in values.items())
    f.write_text(textwrap.dedent("/**:\n  ros__parameters:\n    sphere:\n") + body + "\n")
    return (DEFAULT_FILE, f)


def test_printed_friction_signs_are_a_clear_error(tmp_path):
    with pytest.raises(SettingsError, match="viscous_n_s_per_m.*-0.05.*eq. \\(50\\) convention"):
        load_sphere(_override(tmp_path, friction="{viscous_n_s_per_m: -0.05}"))


def test_inconsistent_cog_offset_is_rejected(tmp_path):
    with pytest.raises(SettingsError, match="cog_offset_m.*cut-sphere geometry"):
        load_sphere(_override(tmp_path, body="{cog_offset_m: 60.0e-6}"))


def test_friction_dissipates_and_eq48_as_printed_does_not(p):
    w = np.geomspace(1e-7, 1.0, 300)
    f_rest = p.m_S * p.g / 4                               # ~76 uN per tip at rest
    for f_n in (0.0, f_rest, 1e-2, 1.0):
        ours = [contact.friction_magnitude(v, f_n, 1.0, p.d_v, p.mu_c, p.v_c, p.mu_s, p.v_s) for v in w]
        assert min(ours) >= 0.0
    printed = [contact.friction_eq48_as_printed(v, f_rest, p.d_v, p.mu_c, p.v_c, p.mu_s, p.v_s)
               for v in w]
    assert min(printed) < 0.0                              # pushes along the slip at rest load


# --- geometry (A1-A7) -------------------------------------------------------------------------

def test_cut_sphere_mass_cog_and_inertia_against_integration(p):
    r, zc = p.r, p.r * math.cos(0.5 * p.cut_angle)        # solid: x^2 + y^2 + z^2 <= r^2, z <= zc
    area = lambda z: math.pi * (r * r - z * z)            # noqa: E731 - slice area
    vol = quad(area, -r, zc, epsabs=0)[0]
    rho = p.m_S / vol
    assert rho == pytest.approx(7850.0, rel=1e-3)          # steel
    z_cog = quad(lambda z: z * area(z), -r, zc, epsabs=0)[0] / vol
    assert -z_cog == pytest.approx(p.d_cog, rel=1e-4)      # Table A1 d_cog = 49.7642 um
    # about the full-sphere centre: a disc of radius R at height z
    izz = rho * quad(lambda z: 0.5 * area(z) ** 2 / math.pi, -r, zc, epsabs=0)[0]
    ixx = rho * quad(lambda z: area(z) ** 2 / (4 * math.pi) + z * z * area(z), -r, zc, epsabs=0)[0]
    theta = kinematics.cut_sphere_theta(r, p.cut_angle) * rho
    assert theta == pytest.approx([ixx, ixx, izz], rel=1e-10)          # (A5)-(A6)
    j_s = p.inertia_body                                                  # (A7), about the cog
    assert j_s == pytest.approx([ixx - p.m_S * z_cog ** 2] * 2 + [izz], rel=1e-10)


def test_cardan_rates_match_the_rotation_matrix():
    rng = np.random.default_rng(3)
    for _ in range(5):
        psi, psid = rng.uniform(-0.7, 0.7, 3), rng.uniform(-2, 2, 3)
        h = 1e-6
        rot = kinematics.rotation_matrix
        a_dot = (rot(psi + h * psid) - rot(psi - h * psid)) / (2 * h)
        w_skew = kinematics.rotation_matrix(psi).T @ a_dot           # skew(omega_S)
        omega = np.array([w_skew[2, 1], w_skew[0, 2], w_skew[1, 0]])
        assert omega == pytest.approx(kinematics.omega_from_rates(psi) @ psid, abs=1e-8)   # (A2)
        assert kinematics.cardan_rates(psi, omega) == pytest.approx(psid, abs=1e-8)
        a = kinematics.rotation_matrix(psi)
        assert kinematics.cardan_from_matrix(a) == pytest.approx(psi, abs=1e-12)


# --- capacitance (8)-(12) ---------------------------------------------------------------------

def test_rbf_fit_of_the_capacitance(p):
    # away from phi = 0 (eq. 8 diverges), inside the centres less two spacings, gaps >= d_Iso
    err = capacitance.fit_errors(p)
    print(f"RBF fit errors against eq. (8): {err}")
    assert err["C"] < 3e-3 and err["dC/dz"] < 2e-2 and err["dC/dphi"] < 3e-2
    # smooth and finite through the singularity, parallel-plate limit within 5 %
    z = np.full(5, -2.2e-6)
    c, dz, dphi = capacitance.rbf(z, np.linspace(-5e-4, 5e-4, 5), p)
    assert np.all(np.isfinite(dphi)) and np.all(dz < 0)
    c_pp = p.eps0 * p.w_ES * p.L_ES / (z[0] - p.z_G)
    assert c == pytest.approx(c_pp, rel=0.05)
    # the compiled evaluation equals the numpy one
    cc, w = compiled.pack(p)
    one = capacitance.rbf_eval(-3e-6, -4e-3, cc[compiled.CZ0], cc[compiled.DCZ], cc[compiled.SZ],
                               cc[compiled.CP0], cc[compiled.DCP], cc[compiled.SP], w)
    ref = capacitance.rbf(-3e-6, -4e-3, p)
    assert np.array(one) == pytest.approx(np.array(ref)[:, 0], rel=1e-12)


# --- model ------------------------------------------------------------------------------------

def _states_near_rest(rest, rng, n):
    out = []
    for i in range(n):
        x = rest.copy()
        x[model.Z] += rng.normal(0, 0.3e-6, 4)
        x[model.PHI] += rng.normal(0, 0.3e-3, 4)
        x[model.XI] += rng.normal(0, [0.5e-6, 0.5e-6, 2e-9])
        x[model.PSI] = rng.normal(0, 0.01, 3)
        x[model.PSI][:2] = 0.0 if i % 2 else x[model.PSI][:2]
        x[14:] = rng.normal(0, 1, 14) * np.array([1e-3] * 4 + [1.0] * 4 + [1e-3] * 3 + [3.0] * 3)
        if i % 3 == 0:                                    # rear and front on the ground plate
            x[model.Z.start + i % 4] = -8.55e-6
            x[model.PHI.start + i % 4] = 1e-5
        out.append(x)
    return out


def test_compiled_rhs_equals_numpy_rhs(p, rest):
    rng = np.random.default_rng(7)
    contacts = 0
    for x in _states_near_rest(rest, rng, 24):
        u = rng.uniform(0, 80, 4) * (rng.random(4) < 0.6)
        contacts += int(np.sum(model.sphere_overlaps(x, p) < 0))
        a, b = compiled.rhs(0.0, x, u, p), model.rhs_numpy(0.0, x, u, p)
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9 * np.max(np.abs(b)))
        assert model.rhs(0.0, x, u, p) == pytest.approx(a, rel=0, abs=0)
    assert contacts > 40                                  # the comparison exercised the contacts
    jac = compiled.jacobian(0.0, x, u, p)
    h = 1e-12
    e0 = h * np.eye(28)[0]
    col = (compiled.rhs(0, x + e0, u, p) - compiled.rhs(0, x - e0, u, p)) / (2 * h)
    assert jac[:, 0] == pytest.approx(col, rel=1e-3, abs=1e-6 * np.max(np.abs(col)))


def test_sphere_rests_on_the_four_tips(p, rest):
    s = model.sphere_overlaps(rest, p)
    assert np.all(s < 0) and np.all(s > -10e-9)           # nm penetration of every tip
    assert np.all(rest[model.Z] < 0) and np.all(rest[model.PHI] < 0)   # tips pressed down
    assert np.max(np.abs(model.rhs(0.0, rest, np.zeros(4), p)[14:])) < 1e-3
    sim = simulate(p, rest, 0.05)
    drift = np.abs(sim.x - rest).max(axis=0)
    assert drift[model.Z].max() < 1e-13 and drift[model.XI].max() < 1e-13      # m
    assert drift[model.PHI].max() < 1e-10 and drift[model.PSI].max() < 1e-10  # rad


def test_energy_never_increases_without_voltage(p, rest):
    x0 = rest.copy()                                       # dropped, shifted, tilted and spinning
    x0[model.XI] += [2e-6, -1e-6, 5e-6]
    x0[model.PSI] = np.radians([0.5, -0.3, 1.0])
    x0[model.OMEGA] = [3.0, -2.0, 1.0]
    x0[model.XID] = [1e-3, 0.0, 0.0]
    x0[model.PHID] = [5.0, 0.0, -5.0, 0.0]
    sim = simulate(p, x0, 0.02)
    e = np.array([model.energy(x, p) for x in sim.x])
    excess = e[0] - model.energy(rest, p)
    assert np.max(np.diff(e)) <= 1e-6 * excess
    assert e[-1] - model.energy(rest, p) < 0.01 * excess  # and it settles


def test_quarter_turn_symmetry(p, rest):
    x0 = rest.copy()
    x0[model.XI] += [1.5e-6, -0.5e-6, 0.0]
    x0[model.PSI] = np.radians([0.3, -0.2, 10.0])
    x0[model.OMEGA] = [0.5, 0.0, 0.2]
    kick = RectPulses((80.0, 50.0, 0.0, 20.0), (0.0, 0.5e-3, 0.0, 0.0), (2e-3, 2e-3, 0.0, 3e-3))
    turned = RectPulses(*(tuple(model.rotate_inputs(np.array(v), 1)) for v in
                          (kick.amplitude, kick.start, kick.width)))
    tight = dict(rtol=1e-8, atol=default_atol(1e-13))
    a = simulate(p, x0, 4e-3, kick, **tight).x[-1]
    b = simulate(p, model.rotate_quarter(x0, 1), 4e-3, turned, **tight).x[-1]
    assert np.linalg.norm(a[model.XI] - x0[model.XI]) > 5e-6           # it did move (12 um)
    expect = model.rotate_quarter(a, 1)
    # equal within the integration error
    assert b[model.XI] == pytest.approx(expect[model.XI], abs=1e-10)
    assert b[model.PSI] == pytest.approx(expect[model.PSI], abs=1e-7)
    assert b[model.Z] == pytest.approx(expect[model.Z], abs=1e-10)
    assert b[model.OMEGA] == pytest.approx(expect[model.OMEGA], abs=1e-5 * np.max(np.abs(a[model.OMEGA])))


def test_integration_agrees_with_tight_reference(p, rest):
    te = np.linspace(0.0, 10e-3, 41)
    ref = simulate(p, rest, 10e-3, KICK, t_eval=te, rtol=1e-8, atol=default_atol(1e-13),
                   method="Radau")
    run = simulate(p, rest, 10e-3, KICK, t_eval=te)        # defaults: LSODA, rtol 1e-6, 1e-11 m
    d = run.x - ref.x
    print(f"default vs tight: xi {np.abs(d[:, model.XI]).max():.2e} m, "
          f"psi {np.degrees(np.abs(d[:, model.PSI]).max()):.2e} deg, wall {run.wall_s:.2f} s "
          f"vs {ref.wall_s:.2f} s")
    assert np.abs(d[:, model.XI]).max() < 1e-9            # 1 nm over a 25 um flight
    assert np.degrees(np.abs(d[:, model.PSI]).max()) < 1e-5
    assert np.abs(d[:, model.Z]).max() < 1e-9


def test_symmetric_pulses_lift_the_sphere_above_pull_in(p, rest):
    lift, rear = {}, {}
    for volt in (30.0, 45.0):
        sim = simulate(p, rest, 8e-3, RectPulses.same(volt, 5e-3))
        lift[volt] = sim.x[:, model.XI.start + 2].max() - rest[model.XI.start + 2]
        rear[volt] = sim.x[:, model.Z].min()
        assert np.abs(sim.x[:, model.PSI]).max() < 1e-9    # straight up, no rotation
        assert np.abs(sim.x[:, model.XI.start:model.XI.start + 2]).max() < 1e-12
    print(f"sphere lift: 30 V {lift[30.0] * 1e6:.2f} um, 45 V {lift[45.0] * 1e6:.2f} um")
    bottom = p.z_G + p.d_iso
    assert rear[30.0] > bottom + 2e-6 and lift[30.0] < 1e-6     # below pull-in: a small push
    assert rear[45.0] < bottom and lift[45.0] > 10e-6           # pulled in: a flight (Fig. 4b)


def test_one_kick_turns_the_sphere_along_the_diagonal(p, rest):
    te = np.linspace(0.0, 0.06, 61)
    sim = simulate(p, rest, 0.06, KICK, t_eval=te)
    alpha, beta, gamma = np.degrees(sim.x[-1, model.PSI])
    sn = kinematics.surface_normal_xy(sim.x[-1, model.PSI])
    print(f"one kick: alpha {alpha:.3f}, beta {beta:.3f}, |.| {math.hypot(alpha, beta):.3f} deg "
          f"(paper 0.39, 0.39, 0.54), wall {sim.wall_s:.2f} s")
    assert alpha == pytest.approx(beta, abs=1e-3) and abs(gamma) < 0.01
    # paper 0.54 deg; the model 0.656 deg at 60 ms (README: "The sphere micromirror and the
    # paper"): pinned to 1 %
    assert math.hypot(alpha, beta) == pytest.approx(0.656, rel=0.01)
    assert sn[0] > 0 > sn[1]                               # towards the -45 deg line (Fig. 6a)
