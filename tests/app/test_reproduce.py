"""``kickcatch reproduce``: claim extraction and verdicts, the report, failures, one real run."""
import json
import subprocess
import sys

import pytest

from kickcatch_ros.app import claims as cl
from kickcatch_ros.app import reproduce as rp
from kickcatch_ros.app.cli import build_parser

KICKCATCH = sys.prefix + "/bin/kickcatch"


def claims_of(experiment: str) -> list[cl.Claim]:
    return [c for c in cl.CLAIMS if c.experiment == experiment]


def judged(experiment: str, result: dict) -> list[rp.Row]:
    exp = next(e for e in cl.EXPERIMENTS if e.name == experiment)
    return rp.judge_all(claims_of(experiment), {experiment: rp.Run(exp, "ok", result=result)})


# ------------------------------------------------------------------ canned results
def sweep_run(volts, int_iTi=None, t_tr=None, plan_ok=True):
    """One kick-sweep row (A²s, s); a failed plan has no numbers."""
    ok = plan_ok and int_iTi is not None
    return {"kick_voltage_v": volts, "plan_success": plan_ok, "success": ok,
            "plan_status": "Solve_Succeeded" if plan_ok else "Infeasible_Problem_Detected",
            "int_iTi_A2s": int_iTi, "transition_time_s": t_tr}


def sweep_target(z, runs):
    ok = [r for r in runs if r["success"] and r["kick_voltage_v"] > 0]
    ref = runs[0]["int_iTi_A2s"]
    best = min(ok, key=lambda r: r["int_iTi_A2s"]) if ok else None
    return {"target_m": z, "runs": runs, "summary": {
        "int_iTi_change_best": best["int_iTi_A2s"] / ref - 1 if best else None,
        "best_int_iTi_voltage_v": best["kick_voltage_v"] if best else None}}


def this_model_sweep():
    """Like the model: 100 V cannot be caught, 30 V costs more than 20 V."""
    runs = [sweep_run(0, 3.0e-5, 16.7e-3), sweep_run(20, 9.3e-6, 7.5e-3),
            sweep_run(30, 2.2e-5, 5.8e-3), sweep_run(100, plan_ok=False)]
    return {"targets": [sweep_target(2.5086e-3, runs), sweep_target(5.0671e-3, runs)]}


def paper_like_sweep():
    """Like the paper: 100 V caught, -87 % / -82 %, time -32 % / -11 %."""
    lo = [sweep_run(0, 1e-4, 20e-3), sweep_run(50, 5e-5, 16e-3), sweep_run(100, 1.3e-5, 13.6e-3)]
    hi = [sweep_run(0, 1e-4, 20e-3), sweep_run(50, 5e-5, 19e-3), sweep_run(100, 1.8e-5, 17.8e-3)]
    return {"targets": [sweep_target(2.5e-3, lo), sweep_target(5e-3, hi)]}


def sigma_result(ratios, n_sigmas=None):
    return {"n_sigmas": n_sigmas or sorted(int(s) for s in ratios),
            "cost_ratio_to_polynomial": ratios, "polynomial": {"cost": 0.13}}


# ------------------------------------------------------------------ extraction and verdicts
def test_setup1_upper_well_differs_and_points_to_the_readme():
    heights, count = judged("equilibria-setup1", {"stable_m": [0.0025086, 0.0050671]})
    assert heights.verdict == rp.DIFFERS and "67.1 µm" in heights.model
    assert "README" in heights.note and "≤ 10 µm" in heights.note
    assert count.verdict == rp.AGREES and "2 stable" in count.model


def test_setup2_design_heights_and_the_unintended_third_agree():
    rows = judged("equilibria-setup2", {"stable_m": [0.0024982, 0.004999, 0.0083466]})
    assert [r.verdict for r in rows] == [rp.AGREES, rp.AGREES]
    assert "8.347" in rows[1].model


def test_kick_sweep_of_this_model_differs_where_100_v_is_not_caught():
    rows = {r.claim.claim: r for r in judged("kick-sweep", this_model_sweep())}
    full = [r for c, r in rows.items() if "100 V" in c]
    assert len(full) == 2 and all(r.verdict == rp.DIFFERS for r in full)
    assert all("100 V not caught (Infeasible_Problem_Detected)" in r.model for r in full)
    assert "best −69 % at 20 V" in full[0].model
    brake = next(r for c, r in rows.items() if "second current peak" in c)
    assert brake.verdict == rp.AGREES and "30 V costs" in brake.model
    time_lo = next(r for c, r in rows.items() if "32 %" in c)
    assert time_lo.verdict == rp.DIFFERS and "−65 %" in time_lo.model


def test_kick_sweep_with_the_papers_numbers_agrees():
    rows = judged("kick-sweep", paper_like_sweep())
    verdicts = {r.claim.claim: r.verdict for r in rows}
    assert all(v == rp.AGREES for c, v in verdicts.items() if "second current peak" not in c)
    assert "−87 % at 100 V" in rows[0].model


def test_kick_sweep_without_a_100_v_run_is_not_measured():
    res = this_model_sweep()
    for tg in res["targets"]:
        tg["runs"] = tg["runs"][:3]
    assert judged("kick-sweep", res)[0].verdict == rp.NOT_MEASURED


def test_sigma_claims_not_measured_without_two_large_s_and_differ_on_a_failed_plan():
    rows = judged("sigma-sweep", sigma_result({"1": 1.003, "2": 0.91, "4": 0.8}))
    by = {r.claim.claim: r.verdict for r in rows}
    assert by["s = 1 costs more than the polynomial"] == rp.AGREES
    assert by["every s > 1 costs less than the polynomial (fast decrease)"] == rp.AGREES
    assert by["above 10 parameters the cost oscillates and rises slightly"] == rp.NOT_MEASURED
    failed = judged("sigma-sweep", sigma_result({"1": 1.003, "20": 0.6}, n_sigmas=[1, 2, 20]))
    assert failed[1].verdict == rp.DIFFERS and "no tour cost for s = [2]" in failed[1].model


def test_sphere_claims_on_canned_results():
    pull = judged("sphere-pull-in", {"pull_in_v": 32.9, "pull_in_bracket_v": [32.8, 33.0],
                                     "pull_in_alone_v": 38.4})
    assert [r.verdict for r in pull] == [rp.DIFFERS, rp.DIFFERS]
    assert pull[0].model == "32.8–33.0 V" and "in [40, 45] V" in pull[0].note
    curves = {"0": [{"voltage_v": v, "along_deg": w} for v, w in ((40, 0.1), (80, 0.54))],
              "35": [{"voltage_v": v, "along_deg": w} for v, w in ((40, 0.09), (80, 0.5))]}
    width = judged("sphere-width-curve", {"curves": curves})
    assert [r.verdict for r in width] == [rp.AGREES, rp.AGREES]


def test_offsets_claim_reads_the_alpha_minus_20_point():
    pts = [{"n0": [0.0, 0.3420201433256687], "v_off": 6.0, "perp": -0.001, "perp0": -0.0067},
           {"n0": [0.342, 0.0], "v_off": 8.0, "perp": -0.0059, "perp0": -0.006}]
    rows = judged("sphere-offsets", {"points": pts, "scan_v": [0, 4, 8], "symmetry": None})
    assert rows[0].verdict == rp.NOT_MEASURED
    assert rows[1].verdict == rp.AGREES and "best v_off 6 V" in rows[1].model


def test_failed_run_is_not_run_and_a_missing_key_is_an_extraction_failure():
    claim = claims_of("sphere-kick")[0]
    exp = next(e for e in cl.EXPERIMENTS if e.name == "sphere-kick")
    assert rp.judge(claim, rp.Run(exp, "failed")).verdict == rp.NOT_RUN
    row = rp.judge(claim, rp.Run(exp, "ok", result={"width_deg": 0.6}))
    assert row.verdict == rp.EXTRACTION_FAILED and "KeyError" in row.model


# ------------------------------------------------------------------ registry and report
def test_registry_is_consistent():
    names = [e.name for e in cl.EXPERIMENTS]
    assert len(names) == len(set(names))
    assert {c.experiment for c in cl.CLAIMS} <= set(names)
    parser = build_parser()
    for e in cl.EXPERIMENTS:
        assert e.optional or rp.command_exists(e.command, parser), e.name
    assert not rp.command_exists(("experiment", "no-such-experiment"), parser)
    assert len(rp.select(cl.EXPERIMENTS, ["equilibria"])) == 4
    assert all(e.paper == "sphere" for e in rp.select(cl.EXPERIMENTS, ["sphere"]))
    with pytest.raises(ValueError, match="unknown experiment"):
        rp.select(cl.EXPERIMENTS, ["bogus"])


def test_report_has_a_row_for_every_claim():
    runs = {e.name: rp.Run(e, "failed", ["x"], reason="exit code 1\nboom") for e in cl.EXPERIMENTS}
    rows = rp.judge_all(cl.CLAIMS, runs)
    md = rp.report_markdown(rows, list(runs.values()), {"profile": "quick"})
    table = md.split("## Claims")[1].split("## Experiments")[0]
    body = [ln for ln in table.splitlines() if ln.startswith("| ") and "paper's claim" not in ln]
    assert len(body) == len(cl.CLAIMS)
    for c in cl.CLAIMS:
        assert rp._cell(c.claim) in table and rp._cell(c.where) in table
    assert md.count("### Failed:") == len(cl.EXPERIMENTS) and "boom" in md


def test_failing_experiment_is_reported_and_the_others_still_run(tmp_path):
    good = next(e for e in cl.EXPERIMENTS if e.name == "equilibria-setup1")
    broken = cl.Experiment("broken", "magnetic", "nothing", ("experiment", "no-such-experiment"))
    later = cl.Experiment("later", "sphere", "Figs. 13-15", ("experiment", "not-written-yet"),
                          optional="Figs. 13-15, not written yet")
    rc, summary = rp.reproduce(tmp_path, build_parser(), experiments=[broken, good, later],
                               claims=claims_of("equilibria-setup1"), progress=False)
    assert rc == 1
    assert summary["experiments"] == {"run": ["equilibria-setup1"], "failed": ["broken"],
                                      "skipped": ["later"]}
    md = (tmp_path / "REPORT.md").read_text()
    assert "### Failed: broken" in md and "invalid choice" in md and "exit code 2" in md
    assert "- later: 'kickcatch experiment not-written-yet' does not exist yet (Figs. 13-15" in md
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["experiments"]["equilibria-setup1"]["result"]["setup"] == 1
    assert doc["experiments"]["broken"]["status"] == "failed"
    assert [c["verdict"] for c in doc["claims"]] == [rp.DIFFERS, rp.AGREES]


# ------------------------------------------------------------------ end to end
def test_quick_reproduce_through_the_cli(tmp_path):
    out = tmp_path / "rep"
    proc = subprocess.run([KICKCATCH, "reproduce", "--quick", "--only", "equilibria-setup1",
                           "sphere-kick", "--out", str(out), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    n = len(claims_of("equilibria-setup1") + claims_of("sphere-kick"))
    assert summary["claims"] == n and summary["agree"] + summary["differ"] == n
    assert summary["experiments"]["run"] == ["equilibria-setup1", "sphere-kick"]
    md = (out / "REPORT.md").read_text()
    assert "| sphere | Fig. 6a |" in md and "(sphere-kick/kick.png)" in md
    assert (out / "sphere-kick" / "kick.png").stat().st_size > 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["experiments"]["sphere-kick"]["result"]["width_deg"] > 0
    assert doc["settings"]["profile"] == "quick"


def test_unknown_only_is_a_usage_error(tmp_path):
    proc = subprocess.run([KICKCATCH, "reproduce", "--only", "bogus", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "unknown experiment" in proc.stderr
    assert not (tmp_path / "REPORT.md").exists()
