"""Levitation equilibria of Setups 1-4 (Section 3.1, Table 2)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from kickcatch_ros.magnetic import equilibria as em
from kickcatch_ros.magnetic.forces import load_forces
from kickcatch_ros.magnetic.params import load_actuator

MM = 1e-3
SETUPS = ("setup1", "setup2", "setup3", "setup4")


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("force_cache_eq")


@pytest.fixture(scope="session")
def model(cache_dir):
    """{setup: (actuator, forces, equilibria)}."""
    out = {}
    for name in SETUPS:
        act = load_actuator(name)
        forces = load_forces(act, cache_dir)
        out[name] = (act, forces, em.find_equilibria(act, forces))
    return out


def test_setup1_verified_equilibria(model):
    # Model gives 2.5086 and 5.0671 mm (NOTES: 2.50 and "about 5.05" mm). The upper well is
    # shallow (-0.18 N/m): 1e-6 N, 0.3 % of the ring force, moves it by 6 um.
    act, _, eq = model["setup1"]
    assert len(eq.stable_m) == 2 and len(eq.unstable_m) == 2
    assert eq.stable_m[0] == pytest.approx(2.50 * MM, abs=0.015 * MM)
    assert eq.stable_m[1] == pytest.approx(5.05 * MM, abs=0.025 * MM)
    # Paper design heights (2.5, 5.0 mm), found with ANSYS: matched within 0.1 mm (2 %).
    np.testing.assert_allclose(eq.stable_m, act.design_equilibria, atol=0.1 * MM)


@pytest.mark.parametrize("name", SETUPS[1:])
def test_setups_2_to_4_design_heights(model, name):
    # Every design height has one stable point within 10 um (measured <= 3.9 um), and the
    # model has one extra stable point above the top ring (Setup 2: 8.35 mm, the paper's
    # "unintended" one above 7 mm; Setup 3: 10.87 mm; Setup 4: 13.42 mm).
    act, _, eq = model[name]
    design = np.array(act.design_equilibria)
    stable = np.array(eq.stable_m)
    assert len(stable) == len(design) + 1
    np.testing.assert_allclose(stable[:-1], design, atol=0.010 * MM)
    assert stable[-1] > max(act.ring_z) + 1.0 * MM
    assert len(eq.unstable_m) == len(act.ring_z)


@pytest.mark.parametrize("name", SETUPS)
def test_equilibria_are_zeros_and_alternate(model, name):
    act, forces, eq = model[name]
    weight = act.pm_mass * act.g
    points = sorted([(z, -1) for z in eq.stable_m] + [(z, +1) for z in eq.unstable_m])
    assert [s for _, s in points] == [+1, -1] * (len(points) // 2)  # unstable below each well
    for z, sign in points:
        assert 0.0 < z < act.tube_cap
        slope = eq.slope(z)
        assert abs(forces.F_pm(z) - weight) <= 0.51e-7 * abs(slope)  # z is rounded to 0.1 um
        assert np.sign(slope) == sign and slope == pytest.approx(forces.dF_pm(z), rel=1e-3)


def test_stable_wells_are_stiff_enough(model):
    # Setup 1 uses weak magnets (Table 2): much softer wells than Setups 2-4.
    slopes = {name: [eq.slope(z) for z in eq.stable_m] for name, (_, _, eq) in model.items()}
    assert all(-0.5 < s < -0.1 for s in slopes["setup1"])
    for name in SETUPS[1:]:
        assert all(-3.0 < s < -2.0 for s in slopes[name][:-1])


def test_to_json_format(model):
    _, _, eq = model["setup1"]
    doc = eq.to_json(1)
    assert list(doc) == ["setup", "stable_m", "unstable_m", "slope_N_per_m"]
    assert doc["setup"] == 1
    assert set(doc["slope_N_per_m"]) == {em.position_key(z) for z in eq.stable_m + eq.unstable_m}
    assert json.loads(json.dumps(doc)) == doc


def test_position_key():
    assert em.position_key(0.0025) == "0.0025"
    assert em.position_key(0.00506712) == "0.0050671"
    assert em.position_key(0.00506716) == "0.0050672"
    assert em.position_key(0.01) == "0.01"
    assert em.position_key(0.0) == "0.0"
    assert float(em.position_key(0.0050671)) == 0.0050671


def test_format_table(model):
    _, _, eq = model["setup1"]
    text = em.format_table(eq)
    assert "2.5086" in text and "0.0025086" in text
    assert text.count("unstable") == 2 and text.count(" stable") == 2


def test_report_uses_cache(cache_dir, monkeypatch, model):
    monkeypatch.setenv("KICKCATCH_CACHE_DIR", str(cache_dir))
    assert em.report("setup1") == model["setup1"][2]


def test_rbf_model_keeps_equilibria(model):
    # The eq. (37) fit (YAML: 60 centres, beta = 0.4 mm) moves no rest point by more than 0.5 um.
    from scipy.optimize import brentq

    act, forces, eq = model["setup1"]
    rbf, weight = forces.rbf(), act.pm_mass * act.g
    for z in eq.stable_m + eq.unstable_m:
        z_rbf = brentq(lambda x: rbf.F_pm(x) - weight, z - 0.1 * MM, z + 0.1 * MM)
        assert abs(z_rbf - z) < 0.5e-6
