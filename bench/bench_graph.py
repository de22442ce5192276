"""The magnetic graph: real-time factor of one tour, in-process against lock-step.

Measured side by side in one run: the same tour (rest -> 2.5 mm with a kick -> 5 mm ->
2.5 mm -> rest, trajectories from one library planned beforehand) in-process (plant +
controller core in one Python process) against lock-step across processes (plant_simulator,
magnetic_controller and tour over Fast DDS). Planning is excluded from both. The real-time
loop (2 kHz, wall clock) is measured by bench/bench_realtime.py.

    .venv/bin/python bench/bench_graph.py [--repeats N] [--json]

One tour is only ~0.23 s of plant time, so single runs scatter (lock-step RTF 0.4-0.8 in
eight runs on this machine); the median of N runs per side is reported with its range.
"""
from __future__ import annotations

import argparse
import json

import sys
import tempfile
import time
from pathlib import Path

import numpy as np


from kickcatch_ros.launch import Graph, node_args, start_graph
from kickcatch_ros.magnetic.closed_loop import run_transition
from kickcatch_ros.magnetic.controller import ControllerSettings, MagneticController
from kickcatch_ros.magnetic.forces import load_forces
from kickcatch_ros.magnetic.params import load_actuator
from kickcatch_ros.magnetic.library import build_library, load_library
from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings
from kickcatch_ros.rosenv import isolated_env
from kickcatch_ros.settings import PARAMS_DIR, load_params

TOUR = ["0", "1", "0", "rest"]


def library(path: Path) -> dict:
    if not path.is_file():
        build_library("setup1", path, n_sigma=4, progress=True)
    return load_library(path)


def in_process(lib: dict) -> dict:
    act = load_actuator("setup1")
    forces = load_forces(act)
    plant = MagneticPlant(act, forces, PlantSettings.from_flat(
        load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")))
    ctrl = MagneticController(act, forces, plant.dt, ControllerSettings.from_flat(
        load_params([PARAMS_DIR / "magnetic_controller.yaml"], "magnetic_controller")))
    levels = {"rest": "rest", **{str(i): z for i, z in enumerate(plant.stable_equilibria())}}
    here, sim, wall = "rest", 0.0, 0.0
    for goal in TOUR:
        key = next(k for k in lib if _same(k[0], levels[here]) and _same(k[1], levels[goal]))
        traj = lib[key]
        t0, w0 = plant.t, time.perf_counter()
        run_transition(plant, ctrl, traj, traj.kick, hold_after=0.02)
        wall += time.perf_counter() - w0
        sim += plant.t - t0
        here = goal
    return {"plant_s": sim, "wall_s": wall, "rtf": sim / wall}


def through_graph(lib_path: Path, repeats: int) -> list[dict]:
    """``repeats`` tours, one after the other, through one lock-step graph."""
    env = isolated_env()
    runs = []
    with tempfile.TemporaryDirectory() as out, Graph(env, echo=False) as g:
        start_graph(g, "magnetic", True, overrides=[f"library_file:={lib_path}"])
        for k in range(repeats):
            tour = g.start("tour", "tour", node_args("magnetic", "tour.yaml", env, overrides=[
                "use_sim_time:=true", f"out_dir:={out}/{k}"]))
            g.wait(tour, timeout=1800)
            doc = json.loads((Path(out) / str(k) / "tour.json").read_text())
            rows = doc["transitions"]
            sim = sum(r["settle_time_s"] + 0.02 for r in rows)   # each move plus the 20 ms dwell
            wall = sum(r["wall_s"] for r in rows)
            runs.append({"plant_s": sim, "wall_s": wall, "rtf": sim / wall,
                         "success": doc["success"]})
    return runs


def summary(runs: list[dict]) -> dict:
    rtf = sorted(r["rtf"] for r in runs)
    return {"plant_s": float(np.median([r["plant_s"] for r in runs])),
            "wall_s": float(np.median([r["wall_s"] for r in runs])),
            "rtf": float(np.median(rtf)), "rtf_min": rtf[0], "rtf_max": rtf[-1],
            "runs": len(runs), "success": all(r.get("success", True) for r in runs)}


def _same(a, b) -> bool:
    return a == b if isinstance(a, str) or isinstance(b, str) else abs(a - b) < 1e-6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--library", default="out/bench/library_setup1.npz")
    ap.add_argument("--repeats", type=int, default=7, help="tours per side (median reported)")
    args = ap.parse_args()
    lib_path = Path(args.library).resolve()
    lib_path.parent.mkdir(parents=True, exist_ok=True)
    lib = library(lib_path)
    rtf = {"in_process": summary([in_process(lib) for _ in range(args.repeats)]),
           "lockstep_graph": summary(through_graph(lib_path, args.repeats))}
    print(f"tour (4 transitions, plans from the library), median of {args.repeats} runs")
    print("                               plant s   wall s   RTF median (min-max)  all succeeded")
    for k, r in rtf.items():
        print(f"  {k:<28}{r['plant_s']:8.3f} {r['wall_s']:8.3f} {r['rtf']:8.3f} "
              f"({r['rtf_min']:.3f}-{r['rtf_max']:.3f})  {r['success']}")
    print(f"  in-process / lock-step graph: {rtf['in_process']['rtf'] / rtf['lockstep_graph']['rtf']:.1f}x")
    if args.json:
        print(json.dumps({"rtf": rtf}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
