"""Section 5 of the sphere paper: setpoint and tracking studies, in-process and through the graph.

The discrete plant runs on the small real 4-intensity table (control_table 'setpoint',
built once and cached, ~20 s). Behaviour asserted is the paper's: at Phi_min 0.05 deg the
basic controller oscillates, the extended ones come to rest in a few kicks, also against a
12 deg kick-direction error; under a 33 deg mismatch the extended controller tracks better.
"""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from kickcatch_ros.sphere import control_experiments as ce
from kickcatch_ros.sphere.kick_loop import Reference
from kickcatch_ros.sphere.params import load_sphere


@pytest.fixture(scope="module")
def table():
    return str(ce.control_table(load_sphere(), "setpoint"))


def test_setpoint_basic_oscillates_extended_rests_in_few_kicks(table):
    out = ce.setpoint_study(table, phi_min_deg=(0.05,), mismatch_deg=(0.0, 12.0), duration_s=1.5,
                            prelearn_s=4.0)
    rows = {(r["label"], r["mismatch_deg"]): r for r in out["rows"]}
    for mis in (0.0, 12.0):
        basic, ext, pre = (rows[(k, mis)] for k in ("basic", "extended", "pre-learned"))
        assert basic["converged_after"] is None and basic["kicks"] > 10       # oscillates
        assert ext["converged_after"] is not None and ext["converged_after"] <= 8
        assert pre["converged_after"] is not None and pre["converged_after"] <= ext["converged_after"]
        for r in (ext, pre):
            assert r["errors_deg"][-1] <= 0.05 and r["final_phi_deg"] < 0.1
        assert all(r["rejected"] == 0 for r in (basic, ext, pre))
    # the learner's directions moved towards the 12 deg-turned kicks
    run = next(r for r in out["runs"] if r["label"] == "extended" and r["mismatch_deg"] == 12.0)
    used = {k["action"] for k in run["kicks"]}
    ideal = np.radians([315.0, 225.0, 135.0, 45.0])
    sigma = np.asarray(run["state"]["sigma_rad"])
    turns = [math.degrees((sigma[a] - ideal[a] + math.pi) % (2 * math.pi) - math.pi) for a in used]
    # each learned direction turned the right way; on average by about the 12 deg (a kick's
    # real direction also depends on where the sphere stands, so single ones scatter)
    assert all(2.0 < t < 25.0 for t in turns) and 6.0 < np.mean(turns) < 18.0, turns


def test_tracking_extended_beats_basic_under_a_33_deg_mismatch(table):
    """Eq. (64) scaled into the small table (A_max 0.03 at 0.2 Hz), basic at its best Phi_min."""
    out = ce.tracking_study(table, a_max=0.03, f1=0.2, duration_s=6.0, skip_s=1.0,
                            basic_phi_min_deg=(0.05, 0.25))
    assert out["mse_ratio_after"] > 1.5, out["rows"]
    assert all(r["rejected"] == 0 for r in out["rows"])
    assert out["best_basic"]["tracking_mse_after"] == min(
        r["tracking_mse_after"] for r in out["rows"] if r["mode"] == "basic")


def test_reference_eq64_starts_at_a_max_and_closes_its_circle():
    ref = Reference.eq64(0.44, 0.02, 50.0)
    assert np.allclose(ref.at(0.0)[:2], [0.44, 0.0])
    assert np.allclose(ref.at(12.5)[:2], [0.0, 0.0], atol=1e-9)
    assert np.allclose(ref.at(25.0)[:2], [0.44, 0.0], atol=1e-9)
    xy = np.array([ref.at(t)[:2] for t in np.linspace(0, 25, 101)])
    assert np.allclose(np.hypot(xy[:, 0] - 0.22, xy[:, 1]), 0.22, atol=1e-3)   # circle


def test_setpoint_command_prints_json_and_writes_figures(tmp_path, table):
    res = subprocess.run([sys.executable, "-m", "kickcatch_ros.app.cli", "experiment", "sphere-setpoint",
                          "--duration", "1.0", "--prelearn", "2.0", "--phi-min", "0.05",
                          "--mismatch", "12", "--out", str(tmp_path), "--json", "--quiet"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads(res.stdout.strip().splitlines()[-1])
    assert {r["label"] for r in doc["rows"]} == {"basic", "extended", "pre-learned"}
    assert "runs" not in doc and (tmp_path / "sphere_setpoint_mismatch12.png").is_file()
    assert "Figs. 13-14" in res.stdout


@pytest.mark.ros
def test_graph_run_gives_the_same_kicks_as_the_in_process_run(table):
    """Lock-step through plant_simulator and sphere_controller processes: bit-identical kicks,
    with a time-varying reference sent on the latched topic and a pre-learned state file."""
    from kickcatch_ros.ros.sphere_graph_run import run_graph
    state = ce.prelearn(table, duration_s=2.0)
    spec = ce.RunSpec("pre-learned", "extended", 0.05, 12.0, 1.0, table=table,
                      reference=Reference.eq64(0.03, 1.0, 1.0), state=state)
    a, b = ce.run(spec), run_graph(spec)
    assert b["rejected"] == [] and a["rejected"] == []
    assert len(a["kicks"]) >= 5 and len(a["kicks"]) == len(b["kicks"])
    for x, y in zip(a["kicks"], b["kicks"]):
        for key in ("action", "u_k", "t_decision", "t_settled", "phi_after_deg", "psi_pred_deg"):
            assert x[key] == y[key], (key, x, y)
    assert a["samples"] == b["samples"] and a["tracking_mse"] == b["tracking_mse"]


def test_realtime_graph_run_kicks_about_as_often_as_lock_step(table):
    """Real time (plant on its wall-clock time base at 1 kHz, discrete fidelity, pinned as the
    launcher pins it): every pulse program the controller sends is accepted, and it rests at
    the setpoint with at most two kicks more than lock-step (measured: 5 against 4)."""
    from kickcatch_ros.ros.sphere_graph_run import run_graph
    spec = ce.RunSpec("extended", "extended", 0.05, 0.0, 1.5, table=table)
    lock, real = run_graph(spec), run_graph(spec, realtime=True)
    assert real["rejected"] == [] and real["stalls"] == []
    assert 1 <= len(real["kicks"]) <= len(lock["kicks"]) + 2, (len(real["kicks"]), len(lock["kicks"]))
    assert ce.converged_after(real, 0.05) is not None
    assert real["kicks"][-1]["phi_after_deg"] <= 0.05
    assert real["samples"] > 0.5 * 1.5 * 1000     # the probe saw the stream, not a trickle
