"""Plant cost per sample: the emulated rig in-process vs the same rig across processes.

Measured side by side in one run:
- in-process ``MagneticPlant`` (sensors, limits, watchdog, physics) per sample,
  p50/p99 µs and real-time factor, at rest on the piezo, in flight and through a kick;
- the lock-step loop through DDS: plant_simulator and open_loop_kick as two
  processes (``kickcatch demo``), samples per second and real-time factor.

    .venv/bin/python bench/bench_plant.py [--json]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time

import numpy as np

from kickcatch_ros.magnetic.forces import load_forces
from kickcatch_ros.magnetic.params import load_actuator
from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings
from kickcatch_ros.settings import PARAMS_DIR, load_params


def per_sample_us(plant: MagneticPlant, n: int) -> np.ndarray:
    out = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        plant.measure()
        plant.command_coils([0.0] * plant.act.n_coils)
        plant.advance()
        out[k] = (time.perf_counter() - t0) * 1e6
    return out


def in_process() -> dict:
    act = load_actuator("setup1")
    flat = load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")
    plant = MagneticPlant(act, load_forces(act), PlantSettings.from_flat(flat))
    per_sample_us(plant, 5)  # compile / cache load
    rows = {}
    plant.reset_to("rest")
    rows["rest on piezo"] = per_sample_us(plant, 400)
    plant.reset_to("rest")
    plant.command_kick(peak_voltage=25.0, start_time=plant.t)
    rows["kick 25 V (first 5 ms)"] = per_sample_us(plant, 10)
    rows["flight (next 100 ms)"] = per_sample_us(plant, 200)
    dt_us = plant.dt * 1e6
    return {k: {"p50_us": float(np.percentile(v, 50)), "p99_us": float(np.percentile(v, 99)),
                "rtf": float(dt_us / np.mean(v))} for k, v in rows.items()}


def through_dds() -> dict:
    with tempfile.TemporaryDirectory() as out:
        proc = subprocess.run([sys.prefix + "/bin/kickcatch", "demo", "--open-loop", "--json",
                               "--out", out],
                              capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise SystemExit(f"demo failed: {proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"samples_per_s": s["samples"] / s["loop_wall_s"], "rtf": s["loop_real_time_factor"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows, dds = in_process(), through_dds()
    print("plant per sample (dt = 0.5 ms)     p50 us   p99 us      RTF")
    for k, r in rows.items():
        print(f"  in-process, {k:<24}{r['p50_us']:8.1f} {r['p99_us']:8.1f} {r['rtf']:8.1f}")
    print(f"  lock-step via DDS, 2 processes   {1e6 / dds['samples_per_s']:8.0f}  (mean)  "
          f"{dds['rtf']:8.2f}   ({dds['samples_per_s']:.0f} samples/s)")
    flight = rows["flight (next 100 ms)"]["rtf"]
    print(f"  ratio in-process flight / DDS lock-step RTF: {flight / dds['rtf']:.0f}x")
    if args.json:
        print(json.dumps({"in_process": rows, "lockstep_dds": dds}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
