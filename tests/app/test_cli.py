"""The kickcatch command line: equilibria and the demo, as a user runs them."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

KICKCATCH = sys.prefix + "/bin/kickcatch"


def run(*args, timeout=300):
    return subprocess.run([KICKCATCH, *args], capture_output=True, text=True, timeout=timeout)


def test_equilibria_setup1_json_reports_the_design_heights():
    proc = run("equilibria", "--setup", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(doc) == {"setup", "stable_m", "unstable_m", "slope_N_per_m"}
    assert doc["setup"] == 1
    stable = doc["stable_m"]
    assert len(stable) == 2
    assert stable[0] == pytest.approx(2.5e-3, abs=2e-5)     # paper: 2.5 mm
    assert stable[1] == pytest.approx(5.0e-3, abs=1e-4)     # paper: 5 mm (model 5.067 mm)
    slopes = {float(k): v for k, v in doc["slope_N_per_m"].items()}
    assert set(slopes) == set(stable) | set(doc["unstable_m"])
    assert all(slopes[z] < 0 for z in stable) and all(slopes[z] > 0 for z in doc["unstable_m"])


@pytest.mark.parametrize("setup,n_design", [(2, 2), (3, 3), (4, 4)])
def test_equilibria_other_setups_run(setup, n_design):
    proc = run("equilibria", "--setup", str(setup), "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(doc["stable_m"]) >= n_design


def test_unknown_setup_is_a_clear_error():
    proc = run("equilibria", "--setup", "9")
    assert proc.returncode == 2 and "unknown setup 'setup9'" in proc.stderr


@pytest.mark.ros
def test_demo_runs_the_plant_open_loop_across_processes(tmp_path):
    proc = run("demo", "--open-loop", "--out", str(tmp_path), "--json", timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    assert doc["landed_in_upper_well"] and doc["clock_mode"] == "lockstep"
    assert doc["nearest_equilibrium_m"] > 3e-3                 # the upper (5 mm) well
    assert doc["max_abs_current_a"] < 1e-3                      # coils off: noise only
    assert (tmp_path / "summary.json").is_file()


@pytest.mark.ros
def test_the_main_job_runs_the_tour_and_the_sphere_through_processes(tmp_path):
    """`make demo` as the README gives it (`kickcatch demo`): the magnetic graph in lock-step,
    plans from the planner service (the kick voltage optimised, sensor noise on), the tour
    rest -> 0 -> 1 -> 0 -> rest over the MoveTo action, a bag of the run; then the sphere
    setpoint through its graph. Checks the table the README shows."""
    from kickcatch_ros.bag import Bag

    proc = run("demo", "--out", str(tmp_path), "--json", "--quiet", timeout=1200)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    rows = doc["transitions"]
    assert doc["success"] and [r["transition"] for r in rows] == [
        "rest -> 0", "0 -> 1", "1 -> 0", "0 -> rest"]
    for r in rows:
        assert r["success"] and abs(r["final_error_m"]) <= 20e-6, r
        assert r["rest_current_max_a"] < 1e-4, r        # coils off: sensor noise only
        assert 0.0 < r["t_final_s"] < 0.1 and 0.0 < r["max_current_a"] < 0.1, r
    assert 0.0 < rows[0]["kick_voltage_v"] <= 100.0       # the planner chose a kick
    assert all(r["kick_voltage_v"] == 0.0 for r in rows[1:])
    assert "rest -> 0" in proc.stdout and "kick-and-catch tour" in proc.stdout
    for plot in doc["plots"]:
        assert Path(plot).is_file()
    bag = Bag(Path(doc["bag"]))
    counts = {name: t.message_count for name, t in bag.topics().items()}
    assert counts.get("/magnetic/position", 0) > 1000 and counts.get("/magnetic/cmd/coil_voltage", 0) > 1000
    assert counts.get("/magnetic/controller/plan") == 4      # each executed plan, for the plots
    from kickcatch_ros.bag.plot import plot_bag
    figs = plot_bag(bag, tmp_path / "bag_plots")["magnetic"]    # the plan beside the measured
    assert figs["status"] == "plotted" and figs["plans"] == 4 and figs["samples"] > 1000
    if shutil.which("node") and shutil.which("npm"):     # (test_bag_foxglove says when not)
        from kickcatch_ros.bag import metadata as bagmeta
        from test_bag_foxglove import _npm_install
        where = _npm_install()
        info = bagmeta.read(bag.path)
        files = [str(bag.path / f) for f in info["relative_file_paths"]]
        res = subprocess.run(["node", str(where / "decode.mjs"), *files], cwd=where,
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr[-3000:]
        report = json.loads(res.stdout)      # Foxglove's readers decode the whole demo bag
        assert {t: r["errors"] for t, r in report["topics"].items() if r["failed"]} == {}
        assert sum(r["decoded"] for r in report["topics"].values()) == info["message_count"]
    sphere = doc["sphere"]
    assert sphere["success"] and sphere["kicks"] and not sphere["rejected"]
    assert sphere["kicks"][-1]["phi_after_deg"] <= 0.05
