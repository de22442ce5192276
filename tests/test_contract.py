"""The hardware contract as code (kickcatch_ros/contract.py) agrees with msg_schemas/README.md."""
import re
from pathlib import Path

import pytest

from kickcatch_ros import contract
from kickcatch_ros.magnetic.plant import PLANT_SPECS
from kickcatch_ros.settings import PARAMS_DIR, load_params

README = (Path(__file__).resolve().parent.parent / "msg_schemas" / "README.md").read_text()


def table_names(text: str) -> set[str]:
    """Every `name` in the first column of the README's tables."""
    return {m.group(1) for m in re.finditer(r"^\| `([^`]+)`", text, flags=re.M)}


@pytest.mark.parametrize("names", [contract.MAGNETIC, contract.SPHERE], ids=["magnetic", "sphere"])
def test_every_name_of_the_contract_is_documented(names):
    documented = table_names(README) | set(re.findall(r"`([a-z_/]+)`", README))
    missing = [n for n in names.values() if n not in documented]
    assert not missing, f"msg_schemas/README.md does not document {missing}"


def test_every_documented_rig_topic_is_in_the_contract():
    """A topic in the README's actuator tables that the module does not know is a name a
    driver could not import."""
    known = set(contract.MAGNETIC.values()) | set(contract.SPHERE.values())
    known |= {contract.CLOCK, contract.DIAGNOSTICS}
    rig = {n for n in table_names(README) if n.startswith(("magnetic/", "sphere/", "/"))}
    rig = {n.split(",")[0] for n in rig}
    assert rig <= known | {"/replayer/set_paused", "/replayer/toggle_paused"}, rig - known


def test_qos_and_timing_rules_are_the_documented_ones():
    assert contract.STREAM_QOS.depth == 1000 and "keep last 1000 (0.5 s" in README
    assert contract.LOOP_QOS.depth == 1 and "last **1**" in README
    assert contract.GOAL_QOS.transient_local and "(depth 10)" in README
    assert contract.REFERENCE_QOS.depth == 1 and contract.REFERENCE_QOS.transient_local
    assert contract.COMMAND_DELAY_SAMPLES == 3 and "default is D = 3" in README
    assert contract.FUTURE_TOLERANCE_SAMPLES == 1 and "at most one sample after" in README


def test_the_plant_defaults_are_the_contract_values():
    flat = load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")
    spec = {s.name: s.default for s in PLANT_SPECS}
    assert flat["command_delay_samples"] == spec["command_delay_samples"] == \
        contract.COMMAND_DELAY_SAMPLES
    assert flat["sample_rate_hz"] == contract.MAGNETIC_RATE_HZ
    assert flat["sphere.sample_rate_hz"] == contract.SPHERE_RATE_HZ
    ctrl = load_params([PARAMS_DIR / "magnetic_controller.yaml"], "magnetic_controller")
    assert ctrl["command_delay_samples"] == contract.COMMAND_DELAY_SAMPLES


def test_the_rate_has_one_owner():
    """The rig's params set the sample rate; the controller's file does not repeat it, its
    default is the contract's rate, and a different plant rate stops its loop (README)."""
    from kickcatch_ros.ros.controller_node import SPECS
    ctrl = load_params([PARAMS_DIR / "magnetic_controller.yaml"], "magnetic_controller")
    assert "sample_rate_hz" not in ctrl
    assert {s.name: s.default for s in SPECS}["sample_rate_hz"] == contract.MAGNETIC_RATE_HZ
    assert {s.name: s.default for s in PLANT_SPECS}["sample_rate_hz"] == contract.MAGNETIC_RATE_HZ


def test_sample_gap():
    assert contract.sample_gap(0, 500_000, 500_000) == 0
    assert contract.sample_gap(0, 2_000_000, 500_000) == 3
    assert contract.sample_gap(1_000_000, 1_000_000, 500_000) == -1
    assert contract.sample_gap(1_000_000, 0, 500_000) < -1


def test_controllers_take_names_from_the_contract_not_the_simulator():
    """No controller (or tool) imports a simulator module to learn a name."""
    root = Path(__file__).resolve().parent.parent / "kickcatch_ros" / "ros"
    for name in ("controller_node.py", "sphere_controller_node.py", "tour_node.py",
                 "open_loop_node.py", "sphere_graph_run.py", "planner_node.py"):
        text = (root / name).read_text()
        assert "plant_node import" not in text and "sphere_plant_node import" not in text, name
        assert "plant_base import" not in text, name
