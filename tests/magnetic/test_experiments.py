"""Section 3.2 experiments (kickcatch_ros.magnetic.experiments) through their CLI parser.

Tiny configurations (one IPOPT start, q_min = 40, few voltages / s values), in-process,
so the planner's built NLPs are shared between the tests.
"""
from __future__ import annotations

import argparse
import json

import pytest

from kickcatch_ros.magnetic.experiments import tour_transitions
from kickcatch_ros.app.magnetic_cli import add_subcommands

Z1, Z2 = 0.0025086, 0.0050671  # m, Setup 1 stable equilibria
FAST = ["--n-starts", "1", "--q-min", "40", "--quiet", "--json"]


def run_cli(capsys, tmp_path, *argv) -> dict:
    parser = argparse.ArgumentParser(prog="kickcatch")
    add_subcommands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["experiment", *argv, "--out", str(tmp_path), *FAST])
    assert args.func(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    doc = json.loads(lines[-1])
    assert doc["plots"] and all((tmp_path / p.split("/")[-1]).is_file() for p in doc["plots"])
    assert doc["wall_time_s"] > 0
    return doc


def test_tour_visits_every_transition_once():
    pairs = tour_transitions(["rest", Z1, Z2])
    assert pairs == [("rest", Z1), (Z1, Z2), (Z2, Z1), (Z1, "rest"), ("rest", Z2), (Z2, "rest")]
    four = tour_transitions(["rest", 1, 2, 3])
    assert len(four) == len(set(four)) == 12
    assert all(a[1] == b[0] for a, b in zip(four[:-1], four[1:])) and four[0][0] == four[-1][1]


def test_kick_sweep_kick_reduces_the_currents(capsys, tmp_path):
    # 20 V clears both unstable points (ballistically it lands in the 5.07 mm well)
    doc = run_cli(capsys, tmp_path, "kick-sweep", "--target", str(Z2), "--voltages", "0", "20",
                  "--t-guesses-ms", "8")
    assert doc["experiment"] == "kick-sweep" and doc["voltages_v"] == [0.0, 20.0]
    (tg,) = doc["targets"]
    assert tg["target_m"] == pytest.approx(Z2, abs=1e-7)
    no_kick, kick = tg["runs"]
    for r in (no_kick, kick):
        assert r["success"] and r["plan_success"] and r["settled"] and r["coils_off"]
        assert r["final_error_m"] <= doc["tolerance_m"]
        assert 0 < r["max_abs_i_A"] <= 24.0 / 281.0 * 1.02
        assert 2e-3 <= r["T_f_s"] <= 0.1 and r["settle_time_s"] > r["transition_time_s"]
        assert r["int_iTi_A2s"] > 0 and r["planned_int_iTi_A2s"] > 0
    assert kick["transition_time_s"] == pytest.approx(kick["T_f_s"] + 1e-3)
    assert kick["effective_kick_voltage_v"] == pytest.approx(20.0, rel=0.1)   # 2 % scatter
    assert no_kick["effective_kick_voltage_v"] is None
    # the kick takes most of the lift off the coils: planned and executed
    assert kick["planned_int_iTi_A2s"] < 0.6 * no_kick["planned_int_iTi_A2s"]
    assert kick["int_iTi_A2s"] < 0.6 * no_kick["int_iTi_A2s"]
    s = tg["summary"]
    assert s["full_kick_voltage_v"] == 20.0 and s["failed_voltages_v"] == []
    assert s["int_iTi_change_full"] == pytest.approx(
        kick["int_iTi_A2s"] / no_kick["int_iTi_A2s"] - 1)
    assert s["int_iTi_change_full"] < -0.4 and s["time_change_full"] < 0


def test_kick_mismatch_feedback_converges(capsys, tmp_path):
    doc = run_cli(capsys, tmp_path, "kick-mismatch", "--applied", "45", "55",
                  "--t-guesses-ms", "8")
    assert doc["experiment"] == "kick-mismatch" and doc["planned_voltage_v"] == 50.0
    assert doc["target_m"] == pytest.approx(Z2, abs=1e-7) and doc["kick_scatter_rel"] == 0.0
    assert doc["plan"]["plan_success"]
    runs = {r["applied_voltage_v"]: r for r in doc["runs"]}
    assert sorted(runs) == [45.0, 50.0, 55.0]
    tol = doc["settle_tol_m"]
    for v, r in runs.items():
        assert r["effective_kick_voltage_v"] == pytest.approx(v)
        assert r["settled"] and r["converged"] and r["final_error_m"] <= tol
        e = r["error_series"]["e_m"]
        assert len(e) == len(r["error_series"]["t_s"]) > 5
        assert abs(e[-1]) < 0.1 * r["max_track_error_m"]          # the error dies out
        assert r["t_within_tol_s"] is not None
    assert abs(runs[50.0]["initial_error_m"]) < 5e-6          # the planned kick starts on the plan
    for v in (45.0, 55.0):                                    # the others do not
        assert abs(runs[v]["initial_error_m"]) > 50e-6
        assert (runs[v]["initial_speed_error_m_per_s"] > 0) == (v > 50)
    assert doc["all_converged"]


EFFORT_RATIO = {0: 2.07, 1: 1.70, 2: 1.10}   # n_sigma -> executed / planned int i^T i


def test_sigma_sweep_against_the_polynomial(capsys, tmp_path):
    doc = run_cli(capsys, tmp_path, "sigma-sweep", "--n-sigma", "1", "2", "--transitions", "0:1",
                  "--t-guesses-ms")
    assert doc["experiment"] == "sigma-sweep" and doc["n_sigmas"] == [1, 2]
    assert doc["transitions"] == [[Z1, Z2]]
    poly, sweep = doc["polynomial"], doc["sweep"]
    assert poly["kind"] == "polynomial" and poly["n_sigma"] == 0
    assert [e["n_sigma"] for e in sweep] == [1, 2]
    i_max = 24.0 / 281.55
    for e in [poly, *sweep]:
        assert e["all_success"]
        (tr,) = e["transitions"]
        assert tr["success"] and tr["final_error_m"] <= doc["tolerance_m"]
        # J = T_f + int i^T i / i_max^2 (the planner's default weights)
        assert e["cost"] == pytest.approx(e["T_f_total_s"] + e["planned_int_iTi_A2s"] / i_max**2,
                                          rel=0.02)
        # executed over planned current effort in the plan's window (measured: 2.07 for the
        # polynomial, 1.70 and 1.10 for 1 and 2 sigmas; the observer's start and the catch
        # add effort): pinned, so a controller or planner that changes it shows here
        ratio = e["executed_int_iTi_plan_window_A2s"] / e["planned_int_iTi_A2s"]
        assert ratio == pytest.approx(EFFORT_RATIO[e["n_sigma"]], rel=0.03)
        assert e["executed_int_iTi_A2s"] >= e["executed_int_iTi_plan_window_A2s"]
    assert set(doc["cost_ratio_to_polynomial"]) == {"1", "2"}
    assert doc["cost_ratio_to_polynomial"]["2"] == pytest.approx(sweep[1]["cost"] / poly["cost"])
    # 2 sigmas cost 31 % less than the polynomial, 1 sigma 13 % less (measured 0.690, 0.875)
    assert doc["cost_ratio_to_polynomial"]["1"] == pytest.approx(0.875, rel=0.02)
    assert doc["cost_ratio_to_polynomial"]["2"] == pytest.approx(0.690, rel=0.02)
    assert doc["best_n_sigma"] == 2
