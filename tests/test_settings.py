"""Parameter files: ROS 2 form, rcl number rules, validation, paper values."""
import textwrap

import pytest

from kickcatch_ros.magnetic.params import from_flat, load_actuator
from kickcatch_ros.magnetic.plant import PlantSettings
from kickcatch_ros.settings import (PARAMS_DIR, ParamSpec, SettingsError, load_param_file,
                                    load_params, validated)


def test_every_params_file_is_ros2_form():
    files = sorted(PARAMS_DIR.glob("*.yaml"))
    assert files
    for f in files:
        import yaml
        doc = yaml.safe_load(f.read_text())
        for node, section in doc.items():
            assert "ros__parameters" in section, f"{f.name}: {node}"


def test_wildcard_then_node_section_and_rcl_numbers(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(textwrap.dedent("""
        /**:
          ros__parameters:
            a: 1.1e6
            nested: {b: 2}
        mynode:
          ros__parameters:
            nested: {b: 3}
    """))
    flat = load_param_file(f, "mynode")
    assert flat == {"a": 1.1e6, "nested.b": 3}
    assert load_param_file(f, "other") == {"a": 1.1e6, "nested.b": 2}


def test_paper_values_of_setup1(setup1):
    a = setup1
    assert a.pm_mass == pytest.approx(3.77e-6)          # Table 1
    assert a.coil_R == 281.0 and a.coil_turns == 1222    # Table 3
    assert a.k_A == 1.1e6 and a.piezo_F_max == 360.0     # Table 3
    assert a.F_star == pytest.approx(a.pm_mass * a.g)    # Table 3, F* = m g
    assert a.ring_B == (0.12, 0.1) and a.ring_z == (1.592e-3, 3.296e-3)  # Table 2
    assert a.coil_z == (2.2e-3, 4.7e-3)                  # Table 3
    assert a.inductance_h.tolist() == [[3.9e-3, 2.0e-3], [2.0e-3, 3.9e-3]]


@pytest.mark.parametrize("setup,rings,coils", [("setup2", 3, 2), ("setup3", 4, 3),
                                               ("setup4", 5, 4)])
def test_other_setups_load(setup, rings, coils):
    a = load_actuator(setup)
    assert len(a.ring_B) == rings and a.n_coils == coils


def test_unknown_setup_name_is_a_clear_error():
    with pytest.raises(SettingsError, match="unknown setup 'setup9'.*setup1"):
        load_actuator("setup9")


def _flat():
    return load_params([PARAMS_DIR / "magnetic_actuator.yaml"], "x")


@pytest.mark.parametrize("name,value,match", [
    ("magnetic.piezo.stiffness_n_per_m", -5.0, "outside"),
    ("magnetic.piezo.mass_kg", float("nan"), "finite"),
    ("magnetic.solenoid.turns", 12.5, "integer"),
    ("magnetic.solenoid.back_emf", "yes", "true or false"),
    ("magnetic.setups.setup1.ring_position_m", [1e-3], "2 remanences for 1 rings"),
])
def test_bad_values_are_rejected(name, value, match):
    flat = _flat()
    flat[name] = value
    with pytest.raises(SettingsError, match=match):
        from_flat(flat, "setup1")


def test_missing_value_is_named():
    flat = _flat()
    del flat["magnetic.piezo.mass_kg"]
    with pytest.raises(SettingsError, match="magnetic.piezo.mass_kg.*missing"):
        from_flat(flat, "setup1")


def test_plant_settings_defaults_and_checks():
    s = PlantSettings.from_flat(load_params([PARAMS_DIR / "plant_simulator.yaml"],
                                            "plant_simulator"))
    assert s["sample_rate_hz"] == 2000.0 and s.dt_ns == 500_000
    with pytest.raises(SettingsError, match="clock_mode"):
        PlantSettings.from_flat({"clock_mode": "fast"})
    with pytest.raises(SettingsError, match="initial_state"):
        PlantSettings.from_flat({"initial_state": "top"})


def test_spec_choices_and_arrays():
    spec = ParamSpec("v", "float[]", "m", 0.0, 1.0)
    assert spec.check([0.1, 0.2]) == (0.1, 0.2)
    with pytest.raises(SettingsError):
        spec.check([0.1, 2.0])
    assert validated({}, [ParamSpec("d", "int", "", 0, 5, default=3)]) == {"d": 3}
