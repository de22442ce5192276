"""The sphere micromirror's hardware emulation: limits, watchdog, pulse programs, fidelities,
mismatch, sensor, safety. Full fidelity costs ~0.4 s CPU per 100 ms kick, ~0.13 ms per
sample at rest; the discrete tests use a small synthetic primitive table (no simulation).
"""
import dataclasses
import json
import math

import numpy as np
import pytest

from kickcatch_ros.settings import SettingsError
from kickcatch_ros.sphere import experiments as ex
from kickcatch_ros.sphere import plant as sp
from kickcatch_ros.sphere import primitives as pr
from kickcatch_ros.sphere.params import load_sphere
from kickcatch_ros.sphere.plant import SpherePlant, SpherePlantSettings, program_to_action
from kickcatch_ros.sphere.simulate import RectPulses, simulate

KICK = ([35.0, 35.0, 80.0, 80.0], [0.0] * 4, [2e-3] * 4)    # Fig. 5 pattern, action 0


@pytest.fixture(scope="module")
def p():
    return load_sphere()


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    """A synthetic primitive table (two intensities), written as build_primitives does."""
    grid = pr.PrimitiveGrid(n_points=5, extent=0.35, u_k=(0.5, 1.0))
    ax = grid.axis
    xx, yy = np.meshgrid(ax, ax, indexing="ij")
    delta = np.zeros((5, 5, 2, 2))
    for m, u in enumerate(grid.u_k):
        delta[:, :, m, 0] = u * (0.0078 + 0.01 * xx * yy - 0.004 * xx)
        delta[:, :, m, 1] = u * (-0.0078 + 0.006 * yy ** 2 + 0.003 * xx)
    settle = np.full((5, 5, 2), 60.0)
    settle[0, 0, :] = np.nan                                  # a kick that never settled
    path = tmp_path_factory.mktemp("table") / "table.npz"
    np.savez(path, axis=ax, u_k=np.asarray(grid.u_k), delta=delta, settle_ms=settle, key="test",
             grid=json.dumps(dataclasses.asdict(grid)))
    return path


def make(p, **over):
    flat = {f"sphere.{k}": v for k, v in over.items()}
    return SpherePlant(p, SpherePlantSettings.from_flat(flat))


def discrete(p, table, **over):
    return make(p, fidelity="discrete", primitives_file=str(table), **over)


def run(plant, n, u=None):
    """n samples (measure, optional setpoint, advance); every measurement a finite unit vector."""
    out = []
    for _ in range(n):
        m = plant.measure()
        assert np.all(np.isfinite(m.normal)) and abs(np.linalg.norm(m.normal) - 1.0) < 1e-12
        out.append(m)
        if u is not None:
            plant.command_voltages(u)
        plant.advance()
    return out


def nxy(plant):
    return plant.truth().normal[:2]


# --- rest, settings ---------------------------------------------------------------------------

def test_rest_stays_at_rest_in_both_fidelities(p, table):
    for plant in (make(p), discrete(p, table)):
        n0 = plant.truth().normal
        assert n0 == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)
        meas = run(plant, 200, u=[0.0] * 4)
        t = plant.truth()
        assert t.settled and np.all(t.voltage == 0.0) and plant.fault is None
        assert np.abs(t.normal - n0).max() < 1e-9
        assert t.x.shape == (28,) and t.angles == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
        assert plant.t == pytest.approx(0.2) and meas[-1].t == pytest.approx(0.199)
        assert np.std([m.normal[0] for m in meas]) == pytest.approx(1e-4, rel=0.25)  # normal_noise
        assert plant.status()[0].level == 0 and plant.stats.watchdog_trips == 0


def test_settings_defaults_and_validation(p):
    s = SpherePlantSettings.from_flat({})
    assert s.fidelity == "full" and s.dt_ns == 1_000_000 and s["sphere.max_voltage_v"] == 80.0
    with pytest.raises(SettingsError, match="initial_normal"):
        SpherePlantSettings.from_flat({"sphere.initial_normal": [1.0, 0.0, 0.1]})
    with pytest.raises(SettingsError, match="fidelity"):
        SpherePlantSettings.from_flat({"sphere.fidelity": "exact"})


def test_reset_to_a_tilted_rest(p, table):
    n = np.array([0.1, -0.2, 0.97])
    n /= np.linalg.norm(n)
    full, disc = make(p), discrete(p, table)
    assert full.reset_to_normal(n) == pytest.approx(n, abs=2e-4)   # placement after 60 ms
    assert disc.reset_to_normal(n) == pytest.approx(n, abs=1e-15)
    run(full, 20)
    # no static friction in the model: a turned sphere creeps towards zero rotation (~1 deg/s)
    t = full.truth()
    assert t.settled and np.abs(t.normal - n).max() < 1e-3
    assert np.linalg.norm(t.normal[:2]) < np.linalg.norm(n[:2])
    for bad in ([0.0, 0.0, 0.0], [1.0, 0.0, 0.5], [math.nan, 0.0, 1.0], [0.0, 1.0]):
        with pytest.raises(ValueError):
            full.reset_to_normal(bad)
    with pytest.raises(ValueError, match="unknown"):
        full.reset_to("ceiling")
    assert full.reset_to("rest") == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)


# --- commands ---------------------------------------------------------------------------------

def test_bad_setpoints_are_rejected_and_voltages_saturate(p, table):
    pl = make(p)
    assert "expected 4" in pl.command_voltages([1.0, 2.0, 3.0])
    assert "non-finite" in pl.command_voltages([math.nan, 0.0, 0.0, 0.0])
    assert "non-finite" in pl.command_voltages([math.inf, 0.0, 0.0, 0.0])
    assert "stale" in pl.command_voltages([0.0] * 4, age_s=1.0)
    assert pl.stats.rejected == 4 and pl.stats.accepted == 0 and np.all(pl.u_cmd == 0.0)
    assert pl.command_voltages([100.0, -5.0, 10.0, 0.0]) is None
    assert pl.u_cmd.tolist() == [80.0, 0.0, 10.0, 0.0] and pl.stats.saturated == 1
    assert pl.status()[0].level == 1
    d = discrete(p, table)
    assert "not a primitive" in d.command_voltages([10.0, 0.0, 0.0, 0.0])
    assert d.command_voltages([0.0] * 4) is None and d.stats.rejected_not_primitive == 1


def test_bad_programs_are_rejected_and_amplitudes_saturate(p):
    pl = make(p)
    st = pl.stats
    assert "expected 4" in pl.command_pulses([1.0] * 3, [0.0] * 4, [1e-3] * 4)
    assert "non-finite" in pl.command_pulses([math.nan, 0, 0, 0], [0.0] * 4, [1e-3] * 4)
    assert "non-finite" in pl.command_pulses([1.0] * 4, [0.0] * 4, [1e-3] * 4, start_time=math.inf)
    assert "negative" in pl.command_pulses([1.0] * 4, [0.0] * 4, [1e-3, -1e-3, 0.0, 0.0])
    assert "negative" in pl.command_pulses([1.0] * 4, [-1e-3, 0.0, 0.0, 0.0], [1e-3] * 4)
    assert "longer" in pl.command_pulses([1.0] * 4, [0.0] * 4, [0.5] * 4)
    assert (st.programs_rejected_length, st.programs_rejected_nonfinite, st.programs_rejected_negative,
            st.programs_rejected_too_long) == (1, 2, 2, 1)
    assert st.programs_rejected == 6 and pl.program is None
    assert pl.command_pulses([120.0, -3.0, 35.0, 35.0], [0.0] * 4, [1e-3] * 4) is None
    assert pl.program.pulses.amplitude == (80.0, 0.0, 35.0, 35.0) and st.programs_saturated == 1


def test_program_to_action_maps_the_papers_kicks():
    grid = pr.PrimitiveGrid(u_k=(0.5, 1.0))
    for a in range(4):
        for u in (0.5, 0.8, 1.0):
            k = ex.Kick(v_high=ex.u_k_to_voltage(u), action=a).pulses()
            act, u_k, why = program_to_action(k.amplitude, np.array(k.start) + 3e-3, k.width, grid)
            assert (act, why) == (a, None) and u_k == pytest.approx(u, abs=1e-12)
    assert program_to_action([0.0] * 4, [0.0] * 4, [1e-3] * 4, grid) == (None, None, None)
    for prog, msg in ((([30.0, 35, 80, 80], [0.0] * 4, [2e-3] * 4), "not a primitive"),
                      (([35.0, 35, 80, 60], [0.0] * 4, [2e-3] * 4), "unequal"),
                      (([35.0, 35, 80, 80], [0.0] * 4, [2e-3, 2e-3, 3e-3, 3e-3]), "widths"),
                      (([35.0, 35, 80, 80], [0.0, 0.0, 1e-3, 1e-3], [2e-3] * 4), "delays"),
                      (([35.0] * 4, [0.0] * 4, [2e-3] * 4), "ambiguous")):
        act, _, why = program_to_action(*prog, grid)
        assert act is None and msg in why, why


def test_watchdog_zeroes_the_beams_and_reports_error(p):
    pl = make(p, cmd_timeout_s=0.005)
    pl.command_voltages([10.0] * 4)
    for _ in range(5):
        pl.advance()
    assert pl.truth().voltage.tolist() == [10.0] * 4 and not pl.watchdog_active
    for _ in range(3):
        pl.advance()
    assert pl.watchdog_active and pl.truth().voltage.tolist() == [0.0] * 4
    assert pl.stats.watchdog_trips == 1
    cmd = pl.status()[0]
    assert cmd.level == 2 and "watchdog" in cmd.message
    # a pulse program counts as a command for its duration, then the timeout runs again
    pl.command_voltages([10.0] * 4)
    assert not pl.watchdog_active
    assert pl.command_pulses([20.0] * 4, [0.0] * 4, [0.02] * 4) is None
    for _ in range(24):
        pl.advance()
    assert pl.stats.watchdog_trips == 1 and pl.truth().voltage.tolist() == [10.0] * 4
    for _ in range(3):                                # expires 5 ms after the last edge
        pl.advance()
    assert pl.stats.watchdog_trips == 2 and pl.watchdog_active
    # a held 0 V setpoint (or pulse-only control) never trips it
    pl.command_voltages([0.0] * 4)
    for _ in range(30):
        pl.advance()
    assert pl.stats.watchdog_trips == 2 and not pl.watchdog_active


# --- kicks ------------------------------------------------------------------------------------

def test_full_fidelity_kick_is_the_models_kick(p):
    ref = ex.run_kick(p, (0.0, 0.0), ex.Kick(), window=0.1)
    pl = make(p, normal_noise=0.0)
    assert pl.command_pulses(*KICK) is None
    run(pl, 100)
    # the same model; only the solver's dense output at the samples differs (~2e-8 measured)
    assert np.linalg.norm(nxy(pl) - ref["n1"]) < 1e-6
    k = pl.last_kick
    assert (k.action, k.u_k) == (0, 1.0) and pl.truth().settled
    assert 0.07 < k.t_settled < 0.1                          # settle_ms 72 + 15 ms hold
    assert np.all(pl.truth().voltage == 0.0) and pl.stats.kicks == 1
    # the solver restarted every sample instead of kept between edges: same kick (1e-6 measured)
    rs = make(p, normal_noise=0.0, **{"integrator.keep_solver": False})
    rs.command_pulses(*KICK)
    run(rs, 100)
    assert np.linalg.norm(nxy(rs) - ref["n1"]) < 5e-6


def test_pulse_edges_between_samples_are_integrated_exactly(p):
    # edges at 0.3, 0.7, 2.3 and 2.7 ms: none on a sample boundary
    amp, start, width = (35.0, 35.0, 80.0, 80.0), (3e-4, 3e-4, 7e-4, 7e-4), (2e-3,) * 4
    ref = simulate(p, ex.rest(p), 0.03, RectPulses(amp, start, width), t_eval=np.array([0.03])).x[-1]
    pl = make(p, normal_noise=0.0)
    assert pl.command_pulses(amp, [0.0, 0.0, 4e-4, 4e-4], width, start_time=3e-4) is None
    run(pl, 1)
    assert pl.truth().voltage.tolist() == list(amp)
    run(pl, 29)
    err = np.linalg.norm(nxy(pl) - ex.normal_of(ref))
    print(f"sub-sample edges: |n - n_simulate| = {err:.1e} at 30 ms (|dn| {np.linalg.norm(nxy(pl)):.4f})")
    assert err < 1e-6 and pl.last_kick is None and pl.kick is not None   # still rocking


def test_discrete_fidelity_kick_is_the_tables_step(p, table):
    model = pr.DiscreteSphereModel.from_file(table)
    n = np.array([0.05, 0.12, 1.0])
    pl = discrete(p, table, normal_noise=0.0)
    pl.reset_to_normal(n)
    n0 = pl.truth().normal[:2].copy()
    v = ex.u_k_to_voltage(0.75)
    amp = np.roll([35.0, 35.0, v, v], 1)                              # action 1, u_K 0.75
    assert pl.command_pulses(amp, [1e-3] * 4, [2e-3] * 4, start_time=0.0105) is None
    assert "in progress" in pl.command_pulses(*KICK)
    run(pl, 11)
    assert np.array_equal(nxy(pl), n0) and not pl.truth().settled      # T0 = 11.5 ms
    assert pl.truth().voltage.tolist() == [0.0] * 4
    run(pl, 2)
    assert np.all(pl.truth().voltage > 30.0)                           # the program's pulses
    path = [nxy(pl).copy()]
    for _ in range(80):
        run(pl, 1)
        path.append(nxy(pl).copy())
    k = pl.last_kick
    assert (k.action, k.u_k) == (1, pytest.approx(0.75)) and k.settle_s == pytest.approx(0.06)
    assert np.array_equal(nxy(pl), model.step(n0, 1, k.u_k))           # exactly eq. (52)
    assert pl.truth().settled and k.t_settled == pytest.approx(0.0115 + 0.06, abs=1e-3)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() < 2.0 * np.linalg.norm(k.dn) / 60 and steps[-1] < 1e-12   # smooth, done
    assert "discrete fidelity: not a primitive" in pl.command_pulses([30.0, 35, 80, 80], *KICK[1:])
    assert "outside the table's intensities" in pl.command_pulses([35.0, 35, 50, 50], *KICK[1:])
    assert pl.stats.programs_rejected_busy == 1 and pl.stats.programs_rejected_not_primitive == 2


def test_discrete_mismatch_turns_and_scales_the_outcome_exactly(p, table):
    model = pr.DiscreteSphereModel.from_file(table)
    pl = discrete(p, table, normal_noise=0.0, **{"mismatch.direction_deg": 12.0,
                                                  "mismatch.width_scale": 0.8})
    n0 = np.array([0.0, 0.0])
    pl.command_pulses(*KICK)
    run(pl, 70)
    dn, dn_model = pl.last_kick.dn, model.delta_n(n0, 0, 1.0)
    c, s = math.cos(math.radians(12.0)), math.sin(math.radians(12.0))
    assert np.array_equal(dn, 0.8 * np.array([[c, -s], [s, c]]) @ dn_model)
    turn = math.degrees(math.atan2(dn[1], dn[0]) - math.atan2(dn_model[1], dn_model[0]))
    assert turn == pytest.approx(12.0, abs=1e-9)
    assert np.linalg.norm(dn) / np.linalg.norm(dn_model) == pytest.approx(0.8, abs=1e-12)


def test_full_mismatch_turns_and_scales_the_kick(p):
    ideal = make(p, normal_noise=0.0)
    bent = make(p, normal_noise=0.0, **{"mismatch.direction_deg": 12.0, "mismatch.width_scale": 0.8})
    m = 0.8 * np.array([[math.cos(math.radians(12)), -math.sin(math.radians(12))],
                        [math.sin(math.radians(12)), math.cos(math.radians(12))]])
    for pl in (ideal, bent):
        pl.command_pulses(*KICK)
    mid_err, settle_err = [], None
    for _ in range(150):
        for pl in (ideal, bent):
            pl.advance()
        if bent.kick is not None:                     # during the kick: the model's motion, mapped
            mid_err.append(np.linalg.norm(nxy(bent) - m @ nxy(ideal)))
        elif settle_err is None:                      # the sample it settled and was re-based
            settle_err = np.linalg.norm(nxy(bent) - m @ nxy(ideal))
    assert max(mid_err) < 1e-15 and settle_err < 1e-12           # to rounding
    assert bent.last_kick.t_settled == ideal.last_kick.t_settled
    # 63 ms after the re-base: only the residual rocking (< 5 deg/s) differs, unmapped in `bent`
    dn_i, dn_b = nxy(ideal), nxy(bent)
    print(f"full mismatch: |dn - M dn_ideal| = {np.linalg.norm(dn_b - m @ dn_i):.2e} "
          f"(|dn| {np.linalg.norm(dn_b):.4f})")
    assert np.linalg.norm(dn_b - m @ dn_i) < 5e-5                     # 4e-6 measured
    turn = math.degrees(math.atan2(dn_b[1], dn_b[0]) - math.atan2(dn_i[1], dn_i[0]))
    assert turn == pytest.approx(12.0, abs=0.5)
    assert np.linalg.norm(dn_b) / np.linalg.norm(dn_i) == pytest.approx(0.8, abs=0.01)
    assert bent.truth().settled and bent.fault is None


# --- determinism, safety ----------------------------------------------------------------------

def test_same_seed_same_measurements_other_seed_differs(p, table):
    kw = {"kick.scatter_rel": 0.1, "kick.scatter_direction_deg": 5.0}
    a, b, c = (discrete(p, table, seed=s, **kw) for s in (7, 7, 8))
    for pl in (a, b, c):
        pl.command_pulses(*KICK)
    ma, mb, mc = run(a, 80), run(b, 80), run(c, 80)
    assert all(np.array_equal(x.normal, y.normal) for x, y in zip(ma, mb))
    assert np.array_equal(a.last_kick.dn, b.last_kick.dn)
    assert not np.array_equal(a.last_kick.dn, c.last_kick.dn)         # kick scatter
    assert not all(np.array_equal(x.normal, y.normal) for x, y in zip(ma, mc))
    f1, f2 = make(p, seed=3), make(p, seed=3)
    for pl in (f1, f2):
        pl.command_pulses(*KICK)
    assert all(np.array_equal(x.normal, y.normal) for x, y in zip(run(f1, 30), run(f2, 30)))
    assert np.array_equal(f1.x, f2.x)


def test_integrator_failure_holds_a_safe_state(p, monkeypatch):
    pl = make(p)
    pl.command_pulses(*KICK)
    run(pl, 10)
    n_before = pl.truth().normal

    def boom(*a, **k):
        raise sp.SphereStepperError("diverged")
    monkeypatch.setattr(pl.stepper, "step", boom)
    pl.command_voltages([50.0] * 4)
    run(pl, 1)
    assert pl.fault and "diverged" in pl.fault
    t = pl.truth()
    assert t.voltage.tolist() == [0.0] * 4 and np.all(t.x[14:] == 0.0)          # at rest
    assert np.abs(t.normal - n_before).max() < 1e-12                           # same orientation
    run(pl, 5, u=[50.0] * 4)
    assert np.array_equal(pl.truth().x, t.x) and pl.status()[1].level == 2     # frozen, ERROR
    monkeypatch.undo()
    pl.reset_to("rest")
    assert pl.fault is None and pl.status()[1].level == 0


def test_discrete_failure_holds_a_safe_state(p, table, monkeypatch):
    pl = discrete(p, table)
    monkeypatch.setattr(pl.table.model, "delta_n", lambda *a: np.array([math.nan, 0.0]))
    pl.command_pulses(*KICK)
    run(pl, 3)
    assert pl.fault and "not a normal" in pl.fault and pl.status()[1].level == 2
    assert np.array_equal(nxy(pl), [0.0, 0.0]) and pl.truth().voltage.tolist() == [0.0] * 4


def test_default_table_is_built_once_and_cached(p, table, tmp_path, monkeypatch):
    calls = []
    grid = pr.PrimitiveGrid()

    def fake_build(p_, grid_, cache_dir, **kw):
        calls.append(cache_dir)
        _, npz = pr.cache_paths(cache_dir, pr.cache_key(p_, grid_))
        with np.load(table) as z:
            np.savez(npz, **{k: z[k] for k in z.files})
        return {"complete": True, "npz": str(npz)}
    monkeypatch.setattr(pr, "build_primitives", fake_build)
    for _ in range(2):
        pl = make(p, fidelity="discrete", primitives_cache_dir=str(tmp_path))
    assert len(calls) == 1 and pl.table.path.endswith(f"{pr.cache_key(p, grid)}.npz")
    with pytest.raises(FileNotFoundError, match="primitives"):
        make(p, fidelity="discrete", primitives_file=str(tmp_path / "missing.npz"))
