"""Section 4.1 studies, motion primitives and the discrete model (eq. 52), and the sphere CLI.

Costs on this shared 2-core machine: one 100 ms kick ~0.5 s CPU (the first
10 ms of impacts dominate); the default primitive grid 15 kicks on two
processes. The whole file takes ~35 s CPU (80 s wall at load 6 on 2 cores).
"""
import argparse
import dataclasses
import json
import math

import numpy as np
import pytest

from kickcatch_ros.app import sphere_cli as cli
from kickcatch_ros.sphere import experiments as ex
from kickcatch_ros.sphere import geometry as geo
from kickcatch_ros.sphere import primitives as pr
from kickcatch_ros.sphere.params import load_sphere


@pytest.fixture(scope="module")
def p():
    return load_sphere()


@pytest.fixture(scope="module")
def default_table(p, tmp_path_factory):
    """The default primitive grid, built once (its cache is reused by the CLI test)."""
    cache = tmp_path_factory.mktemp("primitives")
    out = pr.build_primitives(p, pr.PrimitiveGrid(), cache, workers=2, progress=False)
    return cache, out


# --- studies ------------------------------------------------------------------------------------

def test_pull_in_voltage_lies_in_the_models_band(p):
    # The model's own threshold for 5 ms pulses with the sphere on the beams is 32.8-33.0 V
    # (bisected to 0.2 V; the paper reports 40-45 V). Band: 32-34 V.
    assert not ex.pull_in_run(p, 31.0, duration=5e-3)["pulled_in"]
    above = ex.pull_in_run(p, 35.0, duration=5e-3)
    assert above["pulled_in"] and above["flight"] and above["lift_um"] > 5.0
    lo, hi, runs = ex.pull_in_voltage(p, 31.0, 35.0, tol=0.5)
    assert 32.0 <= lo < hi <= 34.0 and runs == 3


def test_kick_from_zero_turns_the_normal_along_its_diagonal(p):
    r0 = ex.run_kick(p, (0.0, 0.0), ex.Kick())
    r2 = ex.run_kick(p, (0.0, 0.0), ex.Kick(action=2))
    # action 0 (35 V on beams 1-2, 80 V on 3-4): the -45 deg line of Fig. 6a
    assert r0["direction_deg"] == pytest.approx(315.0, abs=0.1)
    assert r0["dn"][0] > 0 > r0["dn"][1]
    # paper 0.54 deg; the model 0.635 deg (README table), settled after 72 ms: pinned
    assert r0["width_deg"] == pytest.approx(0.635, rel=0.01)
    assert r0["settle_ms"] == pytest.approx(72.0, abs=2.0)
    # action 2 (half a turn): the opposite diagonal, same width
    assert r2["direction_deg"] == pytest.approx(135.0, abs=0.1)
    assert r2["dn"] == pytest.approx([-d for d in r0["dn"]], abs=1e-6)


def test_offset_symmetry_mapping_holds(p):
    n0 = (0.0, math.sin(math.radians(20.0)))               # alpha = -20 deg (Figs. 6b, 8)
    entry = ex.find_offset(p, n0, scan=(0.0, 6.0), window=0.02)
    assert entry["evals"] >= 2 and entry["perp0"] < 0      # drifts sideways, towards zero rotation
    sym = ex.verify_symmetry(p, entry, window=0.02, workers=2)
    print(f"offset symmetry: max |dn error| {sym['max_error']:.2e} ({sym['relative']:.2e} of |dn|)")
    # mirrored (offset on beam 2) and turned copies, simulated directly, agree to the
    # integration error (~1e-6 of normal units, against |dn| ~ 1e-2)
    assert sym["max_error"] < 1e-5 and len(sym["cases"]) == 4
    table = {"points": [entry]}
    v, beam = ex.offset_lookup(table, geo.mirror_normal(n0))
    assert (v, beam) == (entry["v_off"], 1)
    assert ex.offset_lookup(table, n0) == (entry["v_off"], 0)


def test_normal_mappings_are_the_fig7_group():
    n = np.array([0.13, -0.04])
    assert geo.rotate_normal(geo.rotate_normal(n, 1), 3) == pytest.approx(n)
    assert geo.mirror_normal(geo.mirror_normal(n)) == pytest.approx(n)
    assert geo.in_sector(n) != geo.in_sector(geo.mirror_normal(n))
    for a in range(4):
        assert geo.action_sigma_deg(a) == pytest.approx((315.0 - 90.0 * a) % 360.0)
    assert ex.surface_normal_xy(np.array([*geo.angles_from_normal(n), 0.0])) == pytest.approx(n)


# --- primitives and the discrete model ------------------------------------------------------------

def _cell_estimate(delta: np.ndarray) -> float:
    """(max|D2x| + max|D2y|) / 8: linear-interpolation error estimate from second differences."""
    d2x = np.abs(delta[2:] - 2 * delta[1:-1] + delta[:-2]).max()
    d2y = np.abs(delta[:, 2:] - 2 * delta[:, 1:-1] + delta[:, :-2]).max()
    return float(d2x + d2y) / 8.0


def test_discrete_model_agrees_with_the_full_model_off_the_grid(p, default_table):
    _, out = default_table
    assert out["complete"] and out["total"] == 15
    model = pr.DiscreteSphereModel.from_file(out["npz"])
    grid = pr.PrimitiveGrid()
    # off-grid states, every action, also states whose action-0 image lies outside the
    # sector (mirrored table entries); all inside the central cells |q| < 0.175, where the
    # outcome is smooth (a regime change sits near alpha = +18 deg, in an outer cell)
    cases = [((0.10, 0.05), 0), ((-0.12, -0.15), 0), ((0.08, -0.15), 1), ((-0.15, 0.10), 3),
             ((0.05, 0.12), 2)]
    jobs = [(n, dataclasses.replace(grid.kick(1.0), action=a)) for n, a in cases]
    full = ex.map_kicks(p, jobs, grid.window, workers=2, progress=False)
    # Bound: bilinear interpolation of a C2 field errs by at most (h^2/8)(|f_xx| + |f_yy|);
    # the table's own second differences estimate h^2 f''. Twice that estimate covers a
    # curvature peak between grid points and the residual rocking at the window end
    # (~1e-4). With this table it is ~1.5e-3 (0.09 deg, 14 % of the 0.011 kick from rest).
    bound = 2.0 * _cell_estimate(model.delta)
    assert 1e-4 < bound < 2e-3
    errs = []
    for (n, a), r in zip(cases, full):
        assert np.asarray(r["n0"]) == pytest.approx(n, abs=1e-4)       # the resting state asked for
        pred = model.step(n, a, 1.0)
        errs.append(float(np.linalg.norm(pred - np.asarray(r["n1"]))))
    print(f"discrete vs full model: errors {np.round(errs, 6)}, bound {bound:.2e}")
    assert max(errs) < bound
    # and on the grid the table is the full model
    i, j = 3, 3
    assert model.delta_n((model.axis[i], model.axis[j]), 0, 1.0) == pytest.approx(model.delta[i, j, 0])


def test_discrete_model_interpolates_linear_tables_exactly():
    axis, u = np.linspace(-0.3, 0.3, 4), np.array([0.0, 0.5, 1.0])
    xx, yy, uu = np.meshgrid(axis, axis, u, indexing="ij")
    delta = np.stack([0.01 * uu + 0.02 * xx, -0.01 * uu + 0.03 * yy], axis=-1)
    m = pr.DiscreteSphereModel(axis, u, delta)
    n, uk = np.array([0.11, -0.07]), 0.8
    assert m.delta_n(n, 0, uk) == pytest.approx([0.01 * uk + 0.02 * n[0], -0.01 * uk + 0.03 * n[1]])
    q = geo.rotate_normal(n, -1)                              # action 1 = action 0 turned
    d0 = [0.01 * uk + 0.02 * q[0], -0.01 * uk + 0.03 * q[1]]
    assert m.delta_n(n, 1, uk) == pytest.approx(geo.rotate_normal(d0, 1))
    ab = m.step(geo.angles_from_normal(n), 1, uk, angles=True)
    assert ex.surface_normal_xy(np.array([*ab, 0.0])) == pytest.approx(m.step(n, 1, uk))


def test_primitive_cache_resumes_without_recomputing(p, tmp_path):
    grid = pr.PrimitiveGrid(n_points=2, extent=0.2, u_k=(0.5, 1.0), window=0.004, presettle=0.01)
    first = pr.build_primitives(p, grid, tmp_path, workers=2, progress=False, stop_after=2)
    assert not first["complete"] and first["npz"] is None and len(first["computed"]) == 2
    jsonl = tmp_path / f"sphere_primitives_{first['key']}.jsonl"
    kept = jsonl.read_text()
    with jsonl.open("a") as fh:
        fh.write('{"ijm": [1, 1, 1], "dn": [0.0')          # a write torn by a kill
    second = pr.build_primitives(p, grid, tmp_path, workers=2, progress=False)
    assert second["complete"] and second["skipped"] == 2 and second["total"] == 6
    done_first = {tuple(c) for c in first["computed"]}
    assert len(second["computed"]) == 4 and not done_first & {tuple(c) for c in second["computed"]}
    assert jsonl.read_text().startswith(kept)               # finished records untouched
    third = pr.build_primitives(p, grid, tmp_path, workers=2, progress=False)
    assert third["computed"] == [] and third["skipped"] == 6
    m = pr.DiscreteSphereModel.from_file(third["npz"])
    # outside the sector the table holds the mirrored sector result (Fig. 7a)
    assert m.delta[0, 0, 1] == pytest.approx(geo.mirror_normal(m.delta[1, 1, 1]))
    assert not np.isnan(m.delta).any()


# --- CLI ----------------------------------------------------------------------------------------

def _run(capsys, *argv) -> dict:
    parser = argparse.ArgumentParser(prog="kickcatch")
    cli.add_subcommands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["sphere", *argv, "--json"])
    assert args.func(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) > 1                                  # a table before the JSON
    return json.loads(lines[-1])


def test_cli_subcommands_print_a_table_and_json(p, capsys, tmp_path, default_table):
    o = ["--out", str(tmp_path)]
    out = _run(capsys, "pull-in", "--voltages", "31", "35", "--tol", "4", "--no-alone",
               "--duration-ms", "6", *o)
    assert 31.0 <= out["pull_in_v"] <= 35.0 and out["pull_in_alone_v"] is None
    out = _run(capsys, "kick", "--width", "2", "2", "--delay", "0", "--window", "3", *o)
    assert out["window_ms"] == 3.0 and len(out["dn"]) == 2 and "settle_ms" in out
    out = _run(capsys, "optimise-pulses", "--maxiter", "1", "--popsize", "1", "--window", "3", *o)
    assert out["nit"] == 1 and out["width_deg"] >= out["start_width_deg"] - 1e-12
    assert json.loads((tmp_path / "optimise_pulses.json").read_text())["seed"] == 1
    out = _run(capsys, "offsets", "--n-points", "2", "--scan", "0", "--window", "3", "--workers", "1",
               "--quiet", *o)
    assert len(out["points"]) == 3 and out["symmetry"]["max_error"] < 1e-5
    out = _run(capsys, "width-curve", "--alphas", "0", "--voltages", "40", "80", "--window", "3",
               "--workers", "1", "--quiet", *o)
    assert [c["voltage_v"] for c in out["curves"]["0"]] == [40.0, 80.0]
    cache, built = default_table
    out = _run(capsys, "primitives", "--cache-dir", str(cache), "--quiet", *o)
    assert out["key"] == built["key"] and out["skipped"] == 15 and out["computed"] == []
    names = {f.name for f in tmp_path.iterdir()}
    assert {"pull_in.png", "kick.png", "kick_normal.png", "offsets.png", "width_curve.png",
            "primitives.png"} <= names
