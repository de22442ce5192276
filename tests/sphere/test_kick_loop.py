"""The sample-level core of the sphere controller node (KickLoop), no rclpy.

Settle detection on synthetic measurement streams, refused measurements, the
programs as primitives, the Reference, and closed-loop setpoint runs of the
basic and extended controller against the in-process plant (discrete with the
real four-intensity table, and a short full-fidelity smoke run).
"""
import math

import numpy as np
import pytest

from kickcatch_ros.settings import SettingsError
from kickcatch_ros.sphere import geometry as geo
from kickcatch_ros.sphere.action_control import (IDEAL_SIGMA, ActionControlSettings,
                                                 SphereActionController, wrap_angle)
from kickcatch_ros.sphere.kick_loop import (KickLoop, LoopSettings, Reference,
                                            primitive_program, run_in_process)
from kickcatch_ros.sphere.plant import SpherePlant, SpherePlantSettings, program_to_action

MS = 1_000_000                       # ns
NOISE = 1e-4                         # the plant's default sensor noise (1 sigma per component)
KICK_REF = [0.01, 0.02, 0.9997]      # a reference ~1.3 deg away from the vertical
PHI_MIN = math.radians(0.05)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def make_loop(reference=KICK_REF, loop=None, **ctrl):
    c = SphereActionController(ActionControlSettings.from_flat(
        {f"sphere.controller.{k}": v for k, v in ctrl.items()}))
    return KickLoop(c, LoopSettings.from_flat(loop), Reference(reference))


def noisy(normals, seed=0, noise=NOISE):
    """Measured normals: (k, 3) plus seeded Gaussian noise, renormalised (as the plant)."""
    rng = np.random.default_rng(seed)
    n = np.asarray(normals, float) + noise * rng.standard_normal((len(normals), 3))
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def resting(k, seed=0, normal=(0.0, 0.0, 1.0)):
    return noisy(np.tile(normal, (k, 1)), seed)


def feed(loop, normals, t0_ns=0, dt_ns=MS):
    """Step every normal at t0 + k dt; return [(t_ns, StepOutput)]."""
    out = []
    for k, n in enumerate(normals):
        t = t0_ns + k * dt_ns
        out.append((t, loop.step(t, n)))
    return out


def first_program(outs):
    return next((t for t, o in outs if o.program is not None), None)


# --- settle detection -----------------------------------------------------------------------------

@pytest.mark.parametrize("hold_s", [0.02, 0.05])
def test_a_resting_sphere_becomes_quiet_after_hold_s(hold_s):
    loop = make_loop(loop={"sphere.loop.settle.hold_s": hold_s})
    outs = feed(loop, resting(200, seed=3))
    t = first_program(outs)
    assert t is not None
    # the window must span (nearly) hold_s of samples, and not more than that is needed
    assert 0.9 * hold_s * 1e9 <= t <= hold_s * 1e9 + MS
    assert all(o.program is None and o.decision is None for tt, o in outs if tt < t)
    assert loop.rate_rad_s < loop.s.rate_rad_s
    assert loop.issue is None
    d = next(o.decision for tt, o in outs if tt == t)
    assert d.kick and d.phi > PHI_MIN


def test_a_slow_drift_is_rest_but_a_ramp_at_10_deg_per_s_never_is():
    t = np.arange(1000) * 1e-3                                 # 1 s at 1 kHz
    for rate_deg_s, quiet in ((2.0, True), (10.0, False)):
        ang = math.radians(rate_deg_s) * t
        loop = make_loop()
        outs = feed(loop, noisy(np.column_stack([np.sin(ang), 0 * ang, np.cos(ang)]), seed=4))
        assert (first_program(outs) is not None) is quiet, rate_deg_s
        if not quiet:
            assert all(o.decision is None and o.program is None for _, o in outs)
            assert loop.rate_rad_s == pytest.approx(math.radians(rate_deg_s), rel=0.1)


@pytest.mark.parametrize("phase", [0.0, 0.7, 1.9, 3.3, 4.4, 5.6])
def test_the_rocking_of_a_kick_never_counts_as_rest(phase):
    """23 ms period, amplitude 1e-3: in some phases its fitted rate is small; the band catches it."""
    t = np.arange(1000) * 1e-3
    x = 1e-3 * np.sin(2 * np.pi * t / 0.023 + phase)
    y = 0.5e-3 * np.cos(2 * np.pi * t / 0.023 + phase)
    loop = make_loop()
    outs = feed(loop, noisy(np.column_stack([x, y, np.sqrt(1 - x**2 - y**2)]), seed=5))
    assert all(o.decision is None and o.program is None and o.report is None for _, o in outs)


BAD = [[math.nan, 0.0, 1.0], [0.0, 0.0, math.inf], [0.0, 0.0, 1.0, 0.0], [0.0, 1.0], [],
       [0.0, 0.0, -1.0], [0.1, 0.0, -0.99], [1.0, 0.0, 0.0], [0.0, 0.0, 3.0], [0.0, 0.0, 0.1]]


@pytest.mark.parametrize("bad", BAD, ids=[str(b) for b in BAD])
def test_bad_measurements_are_refused_and_empty_the_window(bad):
    loop = make_loop()
    feed(loop, resting(15, seed=6))                            # 14 ms: not yet a full window
    assert len(loop.window) == 15
    out = loop.step(15 * MS, bad)
    assert out.program is None and out.decision is None and out.report is None
    assert loop.issue and loop.issue.startswith("measurement refused")
    assert len(loop.window) == 0
    # a stream of nothing but this measurement never leads to a kick
    outs = [loop.step(k * MS, bad) for k in range(16, 300)]
    assert all(o.program is None and o.decision is None for o in outs)
    assert loop.issue.startswith("measurement refused")
    # good data again: the issue clears, and a decision needs a fresh full window
    outs = feed(loop, resting(100, seed=7), t0_ns=300 * MS)
    assert loop.issue is None
    assert first_program(outs) >= 300 * MS + 0.9 * loop.s.hold_s * 1e9


def test_a_gap_or_time_jump_restarts_the_window():
    hold_ns = 0.9 * LoopSettings.from_flat().hold_s * 1e9
    ok = make_loop()
    feed(ok, resting(15, seed=8))
    outs = feed(ok, resting(30, seed=9), t0_ns=14 * MS + 5 * MS)   # a gap of exactly max_gap_s
    assert ok.issue is None
    assert first_program(outs) < 14 * MS + 5 * MS + hold_ns        # the window went on

    for gap_ns, word in ((6 * MS, "gap"), (0, "jump"), (-3 * MS, "jump")):
        loop = make_loop()
        feed(loop, resting(15, seed=8))
        t1 = 14 * MS + gap_ns
        out = loop.step(t1, [0.0, 0.0, 1.0])
        assert out.program is None and out.decision is None
        assert word in loop.issue and len(loop.window) == 1
        outs = feed(loop, resting(40, seed=9), t0_ns=t1 + MS)
        assert first_program(outs) >= t1 + hold_ns


def test_interrupt_prevents_an_immediate_decision():
    ref = make_loop()
    t = first_program(feed(ref, resting(40, seed=10)))
    assert t is not None
    loop = make_loop()
    feed(loop, resting(t // MS, seed=10))                    # every sample before the decision
    loop.interrupt("no measurement for 0.060 s")
    assert loop.issue == "no measurement for 0.060 s" and len(loop.window) == 0
    outs = feed(loop, resting(40, seed=11), t0_ns=t)
    assert first_program(outs) >= t + 0.9 * loop.s.hold_s * 1e9


def test_a_kick_is_reported_when_the_sphere_rests_again_or_times_out():
    loop = make_loop()
    outs = feed(loop, resting(400, seed=12))                 # nothing moves: the kick is ~0
    t0 = first_program(outs)
    reports = [(t, o.report) for t, o in outs if o.report is not None]
    t1, r = reports[0]
    assert r.t_decision == pytest.approx(t0 * 1e-9) and not r.timed_out
    assert t1 - t0 >= loop.s.min_wait_s * 1e9 + 0.9 * loop.s.hold_s * 1e9
    assert r.learned["learned"] and r.psi_achieved < math.radians(0.02)
    # a sphere that never comes to rest after a kick: reported as timed out, not learned from
    loop = make_loop()
    outs = feed(loop, resting(25, seed=13))
    t0 = first_program(outs)
    tt = np.arange(400) * 1e-3
    ang = math.radians(10.0) * tt
    outs = feed(loop, noisy(np.column_stack([np.sin(ang), 0 * ang, np.cos(ang)]), seed=14),
                t0_ns=25 * MS)
    reports = [(t, o.report) for t, o in outs if o.report is not None]
    assert len(reports) == 1
    t1, r = reports[0]
    assert r.timed_out and not r.learned["learned"]
    assert t1 - t0 > loop.s.kick_timeout_s * 1e9
    assert all(o.program is None for _, o in outs)           # no kick while it moves


# --- programs are primitives ----------------------------------------------------------------------

@pytest.mark.parametrize("grid", [{}, {"sphere.loop.grid.v_low_v": 30.0, "sphere.loop.grid.v_max_v": 70.0,
                                       "sphere.loop.grid.width_low_s": 1e-3,
                                       "sphere.loop.grid.delay_s": 5e-4}])
def test_primitive_programs_map_back_to_their_action_and_intensity(grid):
    g = LoopSettings.from_flat(grid).grid
    for a in range(4):
        for u in np.linspace(0.05, 1.0, 20):
            p = primitive_program(g, a, float(u), 123 * MS)
            assert p.start_ns == 123 * MS
            assert all(0.0 <= v <= 80.0 for v in p.amplitude)
            act, uk, why = program_to_action(p.amplitude, p.delay, p.width, g)
            assert why is None and act == a and uk == pytest.approx(u, abs=1e-12), (a, u, why)
    if not grid:
        # u_K = 0 of the symmetric default grid is the same program for every action (not
        # identifiable; the controller's u_K never goes below sphere.controller.u_k_min)
        p = primitive_program(g, 2, 0.0, 0)
        assert set(p.amplitude) == {g.v_low}
        assert program_to_action(p.amplitude, p.delay, p.width, g)[0] is None
    for a, u in ((4, 0.5), (-1, 0.5), (0, 1.01), (0, -0.01)):
        with pytest.raises(ValueError):
            primitive_program(g, a, u, 0)
    with pytest.raises(SettingsError):
        LoopSettings.from_flat({"sphere.loop.grid.v_low_v": 50.0, "sphere.loop.grid.v_max_v": 40.0})


@pytest.fixture(scope="module")
def table():
    from kickcatch_ros.sphere.control_experiments import control_table
    from kickcatch_ros.sphere.params import load_sphere
    return str(control_table(load_sphere(), "setpoint"))


@pytest.fixture(scope="module")
def sphere():
    from kickcatch_ros.sphere.params import load_sphere
    return load_sphere()


def discrete_plant(sphere, table, mismatch_deg=0.0, seed=7):
    return SpherePlant(sphere, SpherePlantSettings.from_flat({
        "sphere.fidelity": "discrete", "sphere.primitives_file": table,
        "sphere.mismatch.direction_deg": mismatch_deg, "sphere.seed": seed}))


def recording(loop):
    """Wrap loop.step to keep every decision and program it produces."""
    seen = {"decisions": [], "programs": []}
    step = loop.step

    def wrapped(t_ns, n):
        out = step(t_ns, n)
        if out.decision is not None:
            seen["decisions"].append(out.decision)
        if out.program is not None:
            seen["programs"].append((out.program, out.decision))
        return out

    loop.step = wrapped
    return seen


def test_a_long_extended_run_sends_only_primitives_the_plant_accepts(sphere, table):
    """Time-varying reference, partly beyond the 40 deg workspace (clamped)."""
    tilt = lambda deg, az=0.0: [math.sin(math.radians(deg)) * math.cos(math.radians(az)),  # noqa: E731
                                math.sin(math.radians(deg)) * math.sin(math.radians(az)),
                                math.cos(math.radians(deg))]
    ref = Reference([[0, 0, 1], [0.03, 0.02, 0.9993], tilt(60.0), tilt(45.0, 45.0),
                     [-0.02, 0.03, 0.9991], [0.01, -0.01, 0.9999]],
                    [0.0, 0.6, 1.0, 1.4, 2.0, 2.6])
    plant = discrete_plant(sphere, table, mismatch_deg=12.0)
    loop = KickLoop(SphereActionController(), reference=ref)
    seen = recording(loop)
    out = run_in_process(plant, loop, duration_s=3.5)
    assert out["rejected"] == [] and plant.stats.programs_rejected == 0
    s = loop.ctrl.settings
    assert seen["decisions"] and len(seen["programs"]) >= 20
    for d in seen["decisions"]:
        assert d.action in range(4) and s.u_k_min <= d.u_k <= s.u_k_max
        tilt_deg = math.degrees(math.acos(min(1.0, d.ref[2])))
        assert tilt_deg <= 40.0 + 1e-9
        if d.ref_clamped:
            assert tilt_deg == pytest.approx(40.0, abs=1e-9)
    assert any(d.ref_clamped for d in seen["decisions"])
    assert any(not d.ref_clamped for d in seen["decisions"])
    for p, d in seen["programs"]:
        assert all(0.0 <= v <= 80.0 for v in p.amplitude)
        act, uk, why = program_to_action(p.amplitude, p.delay, p.width, plant.grid)
        assert why is None and act == d.action and uk == pytest.approx(d.u_k, abs=1e-9)
    assert not any(r.timed_out for r in out["reports"])
    assert plant.stats.kicks == loop.kicks


# --- Reference ------------------------------------------------------------------------------------

def test_reference_constant_interpolated_and_held():
    c = Reference([0.0, 0.1, 2.0])
    for t in (-5.0, 0.0, 3.0, 1e6):
        assert np.allclose(c.at(t), unit([0.0, 0.1, 2.0]))
    assert np.allclose(Reference([[0.0, 0.0, 1.0]], []).at(1.0), [0, 0, 1])

    n0, n1 = unit([0.0, 0.0, 1.0]), unit([0.1, -0.2, 1.0])
    r = Reference([n0, n1], [1.0, 3.0], start_s=10.0)
    assert np.allclose(r.at(0.0), n0) and np.allclose(r.at(11.0), n0)     # before: first value
    assert np.allclose(r.at(13.0), n1) and np.allclose(r.at(99.0), n1)    # after: last value
    mid = r.at(12.0)
    assert np.allclose(mid[:2], 0.5 * (n0[:2] + n1[:2])) and np.linalg.norm(mid) == pytest.approx(1.0)
    assert mid[2] > 0.0


def test_reference_eq64():
    a, f1 = 0.44, 0.02
    r = Reference.eq64(a_max=a, f1=f1, duration_s=50.0, rate_hz=20.0)
    assert len(r.times) == 1001 and r.times[-1] == pytest.approx(50.0)
    for t in (0.0, 3.05, 12.5, 20.0, 37.5, 50.0):
        c = a * math.cos(2 * math.pi * f1 * t)
        want = [c * math.cos(2 * math.pi * f1 * t), c * math.sin(2 * math.pi * f1 * t)]
        assert np.allclose(r.at(t)[:2], want, atol=1e-12), t
        assert np.linalg.norm(r.at(t)) == pytest.approx(1.0)
    assert np.allclose(r.at(0.0)[:2], [a, 0.0])
    assert np.allclose(r.at(12.5)[:2], [0.0, 0.0], atol=1e-12)   # 2 pi f1 t = pi / 2
    late = Reference.eq64(start_s=5.0)
    assert np.allclose(late.at(5.0), r.at(0.0)) and np.allclose(late.at(0.0), r.at(0.0))


@pytest.mark.parametrize("normals,times,start", [
    ([0.0, 1.0], None, 0.0),                                     # (2,) is not a normal
    ([[0, 0, 1], [0, 0.1, 1]], [0.0], 0.0),                      # times and normals disagree
    ([[0, 0, 1], [0, 0.1, 1]], [0.0, 0.0], 0.0),                 # not increasing
    ([[0, 0, 1], [0, 0.1, 1]], [1.0, 0.5], 0.0),                 # decreasing
    ([0.0, 0.0, -1.0], None, 0.0),                               # downwards
    ([0.1, 0.0, 0.0], None, 0.0),                                # horizontal
    ([math.nan, 0.0, 1.0], None, 0.0),
    ([[0, 0, 1], [0, 0.1, 1]], [0.0, math.inf], 0.0),
    ([0.0, 0.0, 1.0], None, math.nan),
    (np.zeros((0, 3)), None, 0.0),
])
def test_bad_references_raise(normals, times, start):
    with pytest.raises(ValueError):
        Reference(normals, times, start)


# --- closed loop against the discrete plant (real primitive table) ---------------------------------

@pytest.mark.parametrize("mismatch_deg", [0.0, 12.0])
def test_extended_controller_reaches_phi_min_and_rests(sphere, table, mismatch_deg):
    plant = discrete_plant(sphere, table, mismatch_deg)
    loop = make_loop(mode="extended")
    seen = recording(loop)
    out = run_in_process(plant, loop, duration_s=2.0)
    reps = out["reports"]
    assert out["rejected"] == []
    assert 2 <= len(reps) <= 10 and loop.kicks == len(reps)        # no kick after the rest
    assert loop.resting is not None and not loop.resting.kick
    assert reps[-1].phi_after < PHI_MIN < reps[0].phi_after
    assert loop.resting.phi <= PHI_MIN
    assert all(r.learned["learned"] and not r.timed_out for r in reps)
    assert all(d.mode == "extended" for d in seen["decisions"])
    # the report's outcome is the plant's (noise only: the window mean of 20 samples)
    n_true = geo.normal_3d(plant.n)
    assert math.acos(min(1.0, float(geo.normal_3d(reps[-1].n1) @ n_true))) < math.radians(0.01)


@pytest.mark.parametrize("mismatch_deg", [0.0, 12.0])
def test_basic_controller_with_phi_min_0_05_deg_keeps_kicking(sphere, table, mismatch_deg):
    plant = discrete_plant(sphere, table, mismatch_deg)
    loop = make_loop(mode="basic", phi_min_rad=PHI_MIN)
    out = run_in_process(plant, loop, n_kicks=15, duration_s=5.0)
    reps = out["reports"]
    assert out["rejected"] == [] and len(reps) == 15 and loop.resting is None
    assert all(r.decision.mode == "basic" and r.decision.u_k == 1.0 for r in reps)
    assert all(not r.learned["learned"] for r in reps)
    assert np.array_equal(loop.ctrl.sigma, IDEAL_SIGMA)
    # full kicks of ~0.6 deg overshoot: the error stays well above Phi_min, the actions alternate
    phi = [math.degrees(r.phi_after) for r in reps]
    assert min(phi) > 0.05 and max(phi[-5:]) > 0.1
    acts = {r.decision.action for r in reps[-10:]}
    assert any((a + 2) % 4 in acts for a in acts)


def test_learned_sigma_moves_towards_the_mismatched_direction(sphere, table):
    """12 deg mismatch: the kicks run 12 deg counter-clockwise of the model; sigma follows."""
    after2 = {}
    for mis in (0.0, 12.0):
        plant = discrete_plant(sphere, table, mis)
        loop = make_loop()
        true_dir = {}

        def on_report(r, plant=plant, loop=loop, true_dir=true_dir, mis=mis):
            k = plant.last_kick
            dn = k.n1 - k.n0
            true_dir[r.decision.action] = math.atan2(dn[1], dn[0])
            if len(true_dir) and r.index == 2:
                after2[mis] = loop.ctrl.sigma

        out = run_in_process(plant, loop, duration_s=2.0, on_report=on_report)
        reps = out["reports"]
        # the first two kicks: action 3 at u_K = 1, where the table's direction is the ideal one
        assert [(r.decision.action, r.decision.u_k) for r in reps[:2]] == [(3, 1.0), (3, 1.0)]
        used = [a for a in range(4) if loop.ctrl.state_dict()["kicks_learned"][a] > 0]
        assert 3 in used and len(used) >= 2
        for a in used:   # sigma ends near the true direction of its last kick (noise ~1 deg)
            assert abs(math.degrees(wrap_angle(loop.ctrl.sigma[a] - true_dir[a]))) < 3.0, (mis, a)
            if mis:
                assert wrap_angle(loop.ctrl.sigma[a] - IDEAL_SIGMA[a]) > 0.0, a
    assert math.degrees(wrap_angle(after2[0.0][3] - IDEAL_SIGMA[3])) == pytest.approx(0.0, abs=1.5)
    assert math.degrees(wrap_angle(after2[12.0][3] - IDEAL_SIGMA[3])) == pytest.approx(12.0, abs=1.5)


# --- full fidelity ----------------------------------------------------------------------------------

def test_full_fidelity_smoke(sphere):
    """~0.4 s CPU per kick: three kicks of the extended controller against the 28-state model."""
    plant = SpherePlant(sphere, SpherePlantSettings.from_flat(
        {"sphere.fidelity": "full", "sphere.seed": 7}))
    loop = make_loop()
    seen = recording(loop)
    out = run_in_process(plant, loop, n_kicks=3, duration_s=2.0)
    reps = out["reports"]
    assert len(reps) == 3 and out["rejected"] == [] and plant.stats.programs_rejected == 0
    assert all(not r.timed_out and r.learned["learned"] for r in reps)
    assert plant.fault is None
    for p, d in seen["programs"]:
        act, uk, why = program_to_action(p.amplitude, p.delay, p.width, plant.grid)
        assert why is None and act == d.action and uk == pytest.approx(d.u_k, abs=1e-9)
    assert reps[-1].phi_after < reps[0].phi_after
    assert plant.stats.kicks == loop.kicks
