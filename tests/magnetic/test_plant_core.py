"""The hardware emulation around the physics: limits, watchdog, sensors, safety."""
import math

import numpy as np
import pytest

from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings
from kickcatch_ros.magnetic.stepper import StepperError
from kickcatch_ros.settings import PARAMS_DIR, load_params

BASE = load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")


def make_plant(setup1, forces1, **over):
    flat = dict(BASE)
    flat.update(over)
    return MagneticPlant(setup1, forces1, PlantSettings.from_flat(flat))


def run(plant, n, u=(0.0, 0.0)):
    out = []
    for _ in range(n):
        out.append(plant.measure())
        plant.command_coils(list(u))
        plant.advance()
    return out


def test_starts_at_rest_on_the_piezo_and_stays(setup1, forces1):
    p = make_plant(setup1, forces1)
    z0 = p.x[0]
    assert -1e-6 < z0 <= 0.0
    run(p, 200)
    assert abs(p.x[0] - z0) < 1e-9 and abs(p.x[1]) < 1e-6


def test_bad_commands_are_rejected_and_counted(setup1, forces1):
    p = make_plant(setup1, forces1)
    assert "expected 2" in p.command_coils([1.0, 2.0, 3.0])
    assert "non-finite" in p.command_coils([math.nan, 0.0])
    assert "non-finite" in p.command_coils([math.inf, 0.0])
    assert "stale" in p.command_coils([0.0, 0.0], age_s=1.0)
    assert p.stats.rejected == 4 and p.stats.accepted == 0
    assert np.all(p.u_cmd == 0.0)


def test_coil_voltage_saturates(setup1, forces1):
    p = make_plant(setup1, forces1)
    assert p.command_coils([1e3, -1e3]) is None
    assert p.u_cmd.tolist() == [setup1.coil_u_max, -setup1.coil_u_max]
    assert p.stats.saturated == 1


def test_watchdog_zeroes_the_coils_and_reports_error(setup1, forces1):
    p = make_plant(setup1, forces1, cmd_timeout_s=0.005)
    p.command_coils([5.0, 5.0])
    for _ in range(5):
        p.advance()
    assert p.u_applied.tolist() == [5.0, 5.0] and not p.watchdog_active
    for _ in range(20):  # 10 ms without a command
        p.advance()
    assert p.watchdog_active and p.u_applied.tolist() == [0.0, 0.0]
    assert p.stats.watchdog_trips == 1
    cmd = p.status()[0]
    assert cmd.level == 2 and "watchdog" in cmd.message
    # the currents decay once the coils are off
    assert np.all(np.abs(p.x[2:4]) < 1e-4)


def test_kick_voltage_is_saturated_to_the_piezo_range(setup1, forces1):
    p = make_plant(setup1, forces1, **{"kick.scatter_rel": 0.0})
    assert p.command_kick(peak_voltage=250.0) is None
    assert p.kick.U_p == pytest.approx(setup1.piezo_U_max)
    assert p.command_kick(samples=[-5.0, 50.0, 150.0], sample_period=1e-4) is None
    assert p.kick.array.tolist() == [0.0, 50.0, 100.0]
    assert p.stats.kicks_saturated == 2
    assert "invalid kick" in p.command_kick(samples=[1.0], sample_period=0.0)
    assert "invalid kick" in p.command_kick(samples=[math.nan], sample_period=1e-4)
    assert p.stats.kicks_rejected == 2


def test_same_seed_same_measurements_other_seed_differs(setup1, forces1):
    a, b, c = (make_plant(setup1, forces1, seed=s) for s in (7, 7, 8))
    for p in (a, b, c):
        p.command_kick(peak_voltage=20.0)
    ma, mb, mc = run(a, 60), run(b, 60), run(c, 60)
    assert [m.position for m in ma] == [m.position for m in mb]
    assert [m.position for m in ma] != [m.position for m in mc]


def test_noise_quantisation_and_latency(setup1, forces1):
    p = make_plant(setup1, forces1, **{"sensors.position_noise_m": 0.0,
                                       "sensors.position_resolution_m": 1e-5,
                                       "sensors.latency_samples": 3,
                                       "kick.scatter_rel": 0.0})
    p.command_kick(peak_voltage=30.0)
    zs, meas = [], []
    for _ in range(30):
        zs.append(p.x[0])
        meas.append(p.measure().position)
        p.command_coils([0.0, 0.0])
        p.advance()
    steps = np.asarray(meas) / 1e-5
    assert np.allclose(steps, np.round(steps))           # multiples of the resolution
    expect = np.round(np.asarray(zs[10:27]) / 1e-5) * 1e-5
    assert np.allclose(meas[13:30], expect)               # three samples late


def test_noise_has_the_configured_spread(setup1, forces1):
    p = make_plant(setup1, forces1, **{"sensors.position_resolution_m": 0.0})
    pos = np.array([m.position for m in run(p, 2000)])
    assert np.std(pos) == pytest.approx(2e-6, rel=0.1)


def test_integrator_failure_holds_a_safe_state(setup1, forces1, monkeypatch):
    p = make_plant(setup1, forces1)
    p.command_kick(peak_voltage=40.0)
    run(p, 10, u=(3.0, 3.0))

    def boom(*a, **k):
        raise StepperError("diverged")
    monkeypatch.setattr(p.stepper, "step", boom)
    run(p, 5, u=(3.0, 3.0))
    assert p.fault and "diverged" in p.fault
    assert p.u_applied.tolist() == [0.0, 0.0] and p.x[1] == 0.0
    assert np.all(np.isfinite(p.x)) and math.isfinite(p.measure().position)
    assert p.status()[1].level == 2
    p.reset_to("rest")
    assert p.fault is None


def test_reset_to_equilibria(setup1, forces1):
    p = make_plant(setup1, forces1)
    stable = p.stable_equilibria()
    for i, z in enumerate(stable):
        assert p.reset_to(f"equilibrium{i}") == pytest.approx(z, abs=1e-7)
        run(p, 100)
        assert abs(p.x[0] - z) < 1e-7            # rests there with the coils off
    with pytest.raises(ValueError, match="out of range"):
        p.reset_to(f"equilibrium{len(stable)}")
    with pytest.raises(ValueError, match="unknown"):
        p.reset_to("ceiling")


def test_20V_kick_lands_in_an_upper_well_with_coils_off(setup1, forces1):
    p = make_plant(setup1, forces1, **{"kick.scatter_rel": 0.0})
    p.command_kick(peak_voltage=20.0)
    run(p, 1200)
    assert min(abs(p.x[0] - z) for z in p.stable_equilibria()[1:]) < 2e-5
