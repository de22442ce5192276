#!/usr/bin/env python3
"""Cost of the sphere model: one kick, and motion-primitive generation.

1. One full-model kick (35/35/80/80 V for 2 ms from rest) over ``--sim-ms``
   (default 50 ms) simulated: wall and CPU time of the default integration
   (LSODA, rtol 1e-6, 1e-11 m) and of the reference (Radau, rtol 1e-8,
   1e-13 m), their real-time factors (simulated / wall time) and the
   difference of the final surface normal. The default solver runs
   ``--repeat`` times (median).
2. Primitive generation throughput: the same small grid of kicks (sector of
   a ``--grid``-point square, full intensity, 100 ms windows, each from a
   presettled sphere) built on one process and on two, in kicks per second
   (wall) and CPU seconds per kick. Other load on the machine shows as wall
   time above CPU time.

    python bench/bench_sphere.py [--sim-ms 50] [--repeat 3] [--grid 4] [--json]

With ``--json`` the last line is one JSON object with every figure.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from kickcatch_ros.sphere import experiments as ex  # noqa: E402
from kickcatch_ros.sphere import primitives as pr  # noqa: E402
from kickcatch_ros.sphere.params import load_sphere  # noqa: E402
from kickcatch_ros.sphere.simulate import default_atol, simulate  # noqa: E402

SOLVERS = {"default (LSODA 1e-6)": {},
           "reference (Radau 1e-8)": {"method": "Radau", "rtol": 1e-8, "atol": default_atol(1e-13)}}


def time_kick(p, sim_s: float, repeat: int, kw: dict) -> dict:
    x0, pulses = ex.rest(p), ex.Kick().pulses()
    walls, cpus = [], []
    for _ in range(repeat):
        c, w = time.process_time(), time.perf_counter()
        sim = simulate(p, x0, sim_s, pulses, **kw)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    wall = float(np.median(walls))
    return {"wall_s": wall, "cpu_s": float(np.median(cpus)), "realtime_factor": sim_s / wall,
            "nfev": sim.nfev, "n_steps": len(sim.t) - 1, "normal": ex.normal_of(sim.x[-1]).tolist()}


def time_primitives(p, n_points: int, workers: int) -> dict:
    grid = pr.PrimitiveGrid(n_points=n_points, extent=0.3)
    with tempfile.TemporaryDirectory() as d:
        out = pr.build_primitives(p, grid, d, workers=workers, progress=False)
    return {"workers": workers, "kicks": len(out["computed"]), "wall_s": out["wall_s"],
            "kicks_per_s": out["kicks_per_s"], "cpu_s_per_kick": out["cpu_s_per_kick"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim-ms", type=float, default=50.0, help="simulated time of the kick, ms")
    ap.add_argument("--repeat", type=int, default=3, help="runs of the default solver")
    ap.add_argument("--grid", type=int, default=4, help="grid points per axis for the throughput run")
    ap.add_argument("--no-reference", action="store_true", help="skip the Radau reference (~10 s)")
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    args = ap.parse_args(argv)

    p = load_sphere()
    c = time.perf_counter()
    ex.warm(p)
    first_s = time.perf_counter() - c
    sim_s = args.sim_ms * 1e-3
    kicks = {}
    for name, kw in SOLVERS.items():
        if kw and args.no_reference:
            continue
        kicks[name] = time_kick(p, sim_s, args.repeat if not kw else 1, kw)
    ref = kicks.get("reference (Radau 1e-8)")
    if ref:
        for k in kicks.values():
            k["normal_error_deg"] = float(np.degrees(np.linalg.norm(np.subtract(k["normal"], ref["normal"]))))
    prim = [time_primitives(p, args.grid, w) for w in (1, 2)]
    speedup = prim[1]["kicks_per_s"] / prim[0]["kicks_per_s"]

    print(f"One kick, {args.sim_ms:g} ms simulated (model load {first_s:.1f} s)")
    print(f"{'solver':<24} {'wall s':>8} {'CPU s':>8} {'RT factor':>10} {'nfev':>8} {'normal err deg':>15}")
    for name, k in kicks.items():
        err = k.get("normal_error_deg")
        print(f"{name:<24} {k['wall_s']:8.3f} {k['cpu_s']:8.3f} {k['realtime_factor']:10.4f} "
              f"{k['nfev']:8d} {('-' if err is None else f'{err:.2e}'):>15}")
    print(f"\nPrimitive generation ({prim[0]['kicks']} kicks of 100 ms, grid {args.grid}x{args.grid} sector)")
    print(f"{'processes':>9} {'wall s':>8} {'kicks/s':>8} {'CPU s/kick':>10}")
    for r in prim:
        print(f"{r['workers']:9d} {r['wall_s']:8.2f} {r['kicks_per_s']:8.3f} {r['cpu_s_per_kick']:10.3f}")
    print(f"speed-up on two processes: {speedup:.2f}x")
    if args.json:
        print(json.dumps({"sim_ms": args.sim_ms, "model_load_s": first_s, "kick": kicks,
                          "primitives": prim, "speedup_2_vs_1": speedup}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
