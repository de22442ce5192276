#!/usr/bin/env python3
"""Latency of the optimal trajectory planner (kickcatch_ros.magnetic.planner), cold vs warm.

For s = 4 and s = 20 free sigma parameters and two transitions of Setup 1
(2.5086 -> 5.0671 mm rest-to-rest, and rest -> 2.5086 mm after a 50 V kick) this
times:

* build  -- constructing the CasADi/IPOPT NLP (first plan of a problem shape);
* cold   -- a plan without initial guess (``n_starts`` IPOPT runs from the
            scanned nominal; ``cold-1`` is a single start);
* warm   -- the same request started from the cold solution;
* warm-nbr -- a neighbouring request (start 20 um higher / kick 45 V instead of
            50 V) started from the cold solution, i.e. replanning.

It prints IPOPT's own time (the solver calls, function evaluations included)
next to the wall time of the whole plan() call, iterations and costs.

    python bench/bench_planner.py [--sigmas 4 20] [--repeat 1] [--json]

With ``--json`` the last line is one JSON object with every row.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from kickcatch_ros.magnetic import planner as pl  # noqa: E402
from kickcatch_ros.magnetic.forces import load_forces  # noqa: E402
from kickcatch_ros.magnetic.kick import Kick  # noqa: E402
from kickcatch_ros.magnetic.model import ModelParams, equilibrium_state  # noqa: E402
from kickcatch_ros.magnetic.params import load_actuator  # noqa: E402

Z1, Z2 = 0.0025086, 0.0050671


def cases(act, forces):
    """{name: (request kwargs, neighbouring request kwargs)}."""
    z1 = equilibrium_state(Z1, ModelParams(act, forces))[0]
    return {
        "2.51->5.07 mm": (dict(start=Z1, goal=Z2), dict(start=[z1 + 2e-5, 0.0, 0.0], goal=Z2,
                                                       nominal="poly")),
        "rest->2.51 mm, 50 V kick": (dict(start="rest", goal=Z1, kick=Kick.volts(50.0)),
                                     dict(start="rest", goal=Z1, kick=Kick.volts(45.0))),
    }


def row(case, s, mode, res, build=None):
    return {"case": case, "s": s, "mode": mode, "success": res.success, "status": res.status,
            "iterations": res.iterations, "ipopt_s": res.ipopt_time_s, "wall_s": res.wall_time_s,
            "build_s": res.build_time_s if build is None else build, "cost": res.cost,
            "T_f_ms": res.T_f * 1e3}


def median_rows(rows):
    """Median over repeats of the timing fields, keyed by (case, s, mode)."""
    groups = {}
    for r in rows:
        groups.setdefault((r["case"], r["s"], r["mode"]), []).append(r)
    out = []
    for g in groups.values():
        m = dict(g[0])
        for k in ("ipopt_s", "wall_s", "build_s", "iterations"):
            m[k] = statistics.median(x[k] for x in g)
        out.append(m)
    return out


def bench(sigmas, repeat, n_starts):
    act = load_actuator("setup1")
    forces = load_forces(act)
    pl.kick_table(act, forces)  # simulated once per process, not part of the latency
    rows = []
    for s in sigmas:
        for case, (req, nbr) in cases(act, forces).items():
            for _ in range(repeat):
                pl.clear_cache()
                cold1 = pl.plan(act, forces, n_sigma=s, n_starts=1, **req)
                rows.append(row(case, s, "cold-1 (+build)", cold1))
                cold1 = pl.plan(act, forces, n_sigma=s, n_starts=1, **req)
                rows.append(row(case, s, "cold-1", cold1))
                cold = pl.plan(act, forces, n_sigma=s, n_starts=n_starts, **req)
                rows.append(row(case, s, f"cold-{n_starts}", cold))
                warm = pl.plan(act, forces, n_sigma=s, x0=cold, **req)
                rows.append(row(case, s, "warm", warm))
                wn = pl.plan(act, forces, n_sigma=s, x0=cold, **nbr)
                rows.append(row(case, s, "warm-nbr", wn))
                cn = pl.plan(act, forces, n_sigma=s, n_starts=1, **nbr)
                rows.append(row(case, s, "cold-1-nbr", cn))
    return median_rows(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sigmas", type=int, nargs="+", default=[4, 20])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--n-starts", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = bench(a.sigmas, a.repeat, a.n_starts)
    print(f"{'case':<26}{'s':>3} {'mode':<16}{'ok':>3}{'iter':>6}{'ipopt/s':>9}{'wall/s':>8}"
          f"{'build/s':>8}{'cost':>10}{'T_f/ms':>8}")
    for r in rows:
        print(f"{r['case']:<26}{r['s']:>3} {r['mode']:<16}{'y' if r['success'] else 'n':>3}"
              f"{r['iterations']:>6.0f}{r['ipopt_s']:>9.3f}{r['wall_s']:>8.3f}{r['build_s']:>8.3f}"
              f"{r['cost']:>10.5f}{r['T_f_ms']:>8.3f}")
    if a.json:
        print(json.dumps({"bench": "planner", "rows": rows}))


if __name__ == "__main__":
    main()
