"""Compute time of MagneticController.step per sample, by mode (tracking is the one that counts).

Runs 2.51 -> 5.07 mm and 5.07 -> 2.51 mm transitions (quintic references, 40 ms,
Setup 1, plant defaults: sensor noise on) in-process and times only the
controller call, as wall time (``perf_counter_ns``) and as this thread's CPU
time (``thread_time_ns``, which a loaded machine inflates less). Prints a table
and, as the last line with ``--json``, the same figures as JSON.

    .venv/bin/python bench/bench_controller.py [--repeats N] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from kickcatch_ros.magnetic.controller import MagneticController, flat_currents
from kickcatch_ros.magnetic.forces import load_forces
from kickcatch_ros.magnetic.params import load_actuator
from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings
from kickcatch_ros.magnetic.trajectory import Trajectory
from kickcatch_ros.settings import PARAMS_DIR, load_params

Z_LOW, Z_HIGH = 0.0025086, 0.0050671


def quintic(act, forces, z0: float, zf: float, T_f: float, h: float = 5e-4) -> Trajectory:
    """Rest-to-rest 5th-order polynomial z0 -> zf (m) in T_f s."""
    t = np.arange(0.0, T_f + h / 2, h)
    s, d = t / T_f, zf - z0
    z = z0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
    dz = d * (30 * s**2 - 60 * s**3 + 30 * s**4) / T_f
    ddz = d * (60 * s - 180 * s**2 + 120 * s**3) / T_f**2
    v = np.append(np.diff(ddz) / h, 0.0)
    return Trajectory(t, z, dz, ddz, v, flat_currents(np.c_[z, dz, ddz], forces, act))


def timed_step(ctl, m, times, cpu):
    """One controller step; its wall and CPU time (us) appended under its mode."""
    t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
    out = ctl.step(m.t, m.position, m.currents)
    c1, t1 = time.thread_time_ns(), time.perf_counter_ns()
    times[out.mode].append((t1 - t0) / 1e3)
    cpu[out.mode].append((c1 - c0) / 1e3)
    return out


def run(act, forces, start: str, zf: float, times: dict, cpu: dict) -> None:
    flat = load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")
    flat["initial_state"] = start
    plant = MagneticPlant(act, forces, PlantSettings.from_flat(flat))
    ctl = MagneticController(act, forces, plant.dt)
    for _ in range(20):   # rest before the start
        out = timed_step(ctl, plant.measure(), times, cpu)
        plant.command_coils(out.u_coil)
        plant.advance()
    ctl.start(quintic(act, forces, plant.x[0], zf, 0.04))
    while True:
        out = timed_step(ctl, plant.measure(), times, cpu)
        plant.command_coils(out.u_coil)
        plant.advance()
        if out.mode == "rest":
            break


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="transitions per direction")
    ap.add_argument("--json", action="store_true", help="print a JSON line last")
    args = ap.parse_args(argv)
    act = load_actuator("setup1")
    forces = load_forces(act)
    modes = ("rest", "track", "settle")
    times = {m: [] for m in modes}
    cpu = {m: [] for m in modes}
    run(act, forces, "equilibrium0", Z_HIGH, {m: [] for m in modes}, {m: [] for m in modes})
    for _ in range(args.repeats):
        run(act, forces, "equilibrium0", Z_HIGH, times, cpu)
        run(act, forces, "equilibrium1", Z_LOW, times, cpu)
    result = {"bench": "controller_step", "python": platform.python_version(), "unit": "us",
              "dt_us": 500.0, "load_avg_1min": round(os.getloadavg()[0], 2)}
    print(f"{'mode':<8}{'steps':>7}{'wall p50':>10}{'wall p99':>10}{'cpu p50':>9}{'cpu p99':>9}"
          "   (us per step)")
    for mode in modes:
        w, c = np.array(times[mode]), np.array(cpu[mode])
        if not w.size:
            continue
        row = {"steps": int(w.size)}
        for name, a in (("wall", w), ("cpu", c)):
            row[f"{name}_p50"] = round(float(np.percentile(a, 50)), 2)
            row[f"{name}_p99"] = round(float(np.percentile(a, 99)), 2)
        print(f"{mode:<8}{w.size:>7}{row['wall_p50']:>10.1f}{row['wall_p99']:>10.1f}"
              f"{row['cpu_p50']:>9.1f}{row['cpu_p99']:>9.1f}")
        result[mode] = row
    if args.json:
        print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
