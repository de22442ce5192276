"""Compute time of MagneticController.step per sample, by mode, new against the reference.

Runs 2.51 -> 5.07 mm and 5.07 -> 2.51 mm transitions (quintic references, 40 ms,
Setup 1, plant defaults: sensor noise on) in-process, for ``command_delay`` 0 and 1
(the plant applies each command that many samples late, as in
``closed_loop.run_transition``), and times only the controller call, as wall time
(``perf_counter_ns``) and as this thread's CPU time (``thread_time_ns``, which a
loaded machine inflates less). Each transition is run with the present controller
("new", :mod:`kickcatch_ros.magnetic.controller`) and with the frozen original
("ref", ``tests/_controller_reference.py``: numpy on n-element arrays, no numba),
alternating, so that both see the same machine load. The plant steps between two
controller calls, as it does in the graph, so the controller runs with the caches
the plant left (a controller called in a tight loop is ~2x faster). 'track' is
the figure that counts. Prints a table and, as the last line with ``--json``, the
same figures as JSON.

    .venv/bin/python bench/bench_controller.py [--repeats N] [--delays 0 1] [--json]
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from kickcatch_ros.magnetic.controller import MagneticController
from kickcatch_ros.magnetic.flatness import flat_currents
from kickcatch_ros.magnetic.forces import load_forces
from kickcatch_ros.magnetic.params import load_actuator
from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings
from kickcatch_ros.magnetic.trajectory import Trajectory
from kickcatch_ros.settings import PARAMS_DIR, load_params

Z_LOW, Z_HIGH = 0.0025086, 0.0050671
MODES = ("rest", "track", "settle")
REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "_controller_reference.py"


def reference_controller():
    """MagneticController of the frozen reference implementation, or None if it is absent."""
    if not REFERENCE.exists():
        return None
    spec = importlib.util.spec_from_file_location("_controller_reference", REFERENCE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod   # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod.MagneticController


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


def run(act, forces, cls, delay: int, start: str, zf: float, times: dict, cpu: dict) -> None:
    """One transition from ``start`` to ``zf`` (m) with controller class ``cls``."""
    flat = load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")
    flat["initial_state"] = start
    plant = MagneticPlant(act, forces, PlantSettings.from_flat(flat))
    ctl = cls(act, forces, plant.dt, command_delay=delay)
    pending = [np.zeros(act.n_coils)] * delay       # sent, not yet applied

    def sample():
        out = timed_step(ctl, plant.measure(), times, cpu)
        pending.append(out.u_coil)
        plant.command_coils(pending.pop(0))
        plant.advance()
        return out

    for _ in range(20):   # rest before the start
        sample()
    ctl.start(quintic(act, forces, plant.x[0], zf, 0.04))
    while sample().mode != "rest" or ctl.busy:
        pass


def stats(w, c) -> dict:
    w, c = np.asarray(w), np.asarray(c)
    row = {"steps": int(w.size)}
    for name, a in (("wall", w), ("cpu", c)):
        row[f"{name}_p50"] = round(float(np.percentile(a, 50)), 2)
        row[f"{name}_p99"] = round(float(np.percentile(a, 99)), 2)
    return row


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="transitions per direction")
    ap.add_argument("--delays", type=int, nargs="+", default=[0, 1], help="command delays")
    ap.add_argument("--no-reference", action="store_true", help="time the new one only")
    ap.add_argument("--json", action="store_true", help="print a JSON line last")
    args = ap.parse_args(argv)
    act = load_actuator("setup1")
    forces = load_forces(act)
    impls = {"new": MagneticController}
    ref = None if args.no_reference else reference_controller()
    if ref is not None:
        impls["ref"] = ref
    elif not args.no_reference:
        print(f"(no reference implementation at {REFERENCE}: timing the new one only)")
    keys = [(name, d) for d in args.delays for name in impls]
    times = {k: {m: [] for m in MODES} for k in keys}
    cpu = {k: {m: [] for m in MODES} for k in keys}
    for name, d in keys:   # warm-up: imports, numba cache, plant stepper
        run(act, forces, impls[name], d, "equilibrium0", Z_HIGH, {m: [] for m in MODES},
            {m: [] for m in MODES})
    for _ in range(args.repeats):
        for name, d in keys:   # interleaved, so both implementations see the same load
            run(act, forces, impls[name], d, "equilibrium0", Z_HIGH, times[name, d],
                cpu[name, d])
            run(act, forces, impls[name], d, "equilibrium1", Z_LOW, times[name, d],
                cpu[name, d])
    result = {"bench": "controller_step", "python": platform.python_version(), "unit": "us",
              "dt_us": 500.0, "load_avg_1min": round(os.getloadavg()[0], 2), "runs": {}}
    print(f"{'impl':<5}{'delay':>6} {'mode':<8}{'steps':>7}{'wall p50':>10}{'wall p99':>10}"
          f"{'cpu p50':>9}{'cpu p99':>9}   (us per step)")
    for name, d in keys:
        rows = {}
        for mode in MODES:
            if not times[name, d][mode]:
                continue
            row = rows[mode] = stats(times[name, d][mode], cpu[name, d][mode])
            print(f"{name:<5}{d:>6} {mode:<8}{row['steps']:>7}{row['wall_p50']:>10.1f}"
                  f"{row['wall_p99']:>10.1f}{row['cpu_p50']:>9.1f}{row['cpu_p99']:>9.1f}")
        result["runs"][f"{name}_delay{d}"] = rows
    if "ref" in impls:
        for d in args.delays:
            new, old = result["runs"][f"new_delay{d}"], result["runs"][f"ref_delay{d}"]
            if "track" in new and "track" in old:
                print(f"delay {d}: track p50 {old['track']['wall_p50']:.1f} -> "
                      f"{new['track']['wall_p50']:.1f} us wall "
                      f"({old['track']['wall_p50'] / new['track']['wall_p50']:.1f}x), "
                      f"{old['track']['cpu_p50']:.1f} -> {new['track']['cpu_p50']:.1f} us cpu")
    if args.json:
        print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
