#!/usr/bin/env python3
"""Cost of the magnetic plant stepper per control sample, against the reference.

For each scenario (resting on the piezo, flight between the wells, a 20 V
and a 100 V kick from rest) this runs :class:`MagneticStepper` sample by
sample, timing every ``step`` call, and then the solve_ivp Radau reference
(rtol 1e-10) over the same horizon in the same process. It prints p50/p99/max
microseconds per sample, the real-time factor (simulated / wall time), the
reference's cost and the ratio, and the largest position difference.

    python bench/bench_magnetic_stepper.py [--dt 5e-4] [--json]

With ``--json`` the last line is one JSON object with every figure.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from kickcatch_ros.magnetic import model as mm  # noqa: E402
from kickcatch_ros.magnetic.equilibria import find_equilibria  # noqa: E402
from kickcatch_ros.magnetic.forces import load_forces  # noqa: E402
from kickcatch_ros.magnetic.params import load_actuator  # noqa: E402
from kickcatch_ros.magnetic.piezo import KickWaveform  # noqa: E402
from kickcatch_ros.magnetic.reference import simulate_reference  # noqa: E402
from kickcatch_ros.magnetic.stepper import MagneticStepper  # noqa: E402


def scenarios(params, horizon_ms):
    """{name: (x0, waveform, horizon s)}."""
    act = params.act
    rest = mm.rest_state(params)
    z_low = find_equilibria(act, params.forces).stable_m[0]
    flight = mm.equilibrium_state(z_low, params)
    flight[1] = 0.15  # m/s: over the saddle towards the upper well and back
    kick = lambda u: KickWaveform(u, act.tau1, act.tau2, 0.0)  # noqa: E731
    h = horizon_ms * 1e-3
    return {"rest on piezo": (rest, None, h), "flight": (flight, None, h),
            "kick 20 V": (rest, kick(20.0), h), "kick 100 V": (rest, kick(100.0), h)}


def run_stepper(stepper, x0, waveform, horizon):
    n = int(round(horizon / stepper.dt))
    u = np.zeros(stepper.params.n)
    X = np.empty((n + 1, x0.size))
    X[0] = x0
    cost = np.empty(n)
    subs = np.empty(n)
    for k in range(n):
        c = time.perf_counter_ns()
        X[k + 1] = stepper.step(k * stepper.dt, X[k], u, waveform)
        cost[k] = time.perf_counter_ns() - c
        subs[k] = sum(stepper.last_substeps)
    return X, cost * 1e-3, subs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setup", default="setup1")
    ap.add_argument("--dt", type=float, default=5e-4, help="control sample, s")
    ap.add_argument("--horizon-ms", type=float, default=10.0, help="per scenario, ms")
    ap.add_argument("--repeat", type=int, default=3, help="stepper runs per scenario")
    ap.add_argument("--no-reference", action="store_true", help="skip the solve_ivp reference")
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    args = ap.parse_args(argv)

    act = load_actuator(args.setup)
    params = mm.ModelParams(act, load_forces(act))
    c = time.perf_counter()
    stepper = MagneticStepper(params, args.dt)
    stepper.step(0.0, mm.rest_state(params), np.zeros(params.n))
    first_s = time.perf_counter() - c

    rows = []
    for name, (x0, wave, horizon) in scenarios(params, args.horizon_ms).items():
        runs = [run_stepper(stepper, x0, wave, horizon) for _ in range(max(1, args.repeat))]
        X, _, subs = runs[0]
        raw = np.stack([r[1] for r in runs])
        cost = raw.min(axis=0)
        row = {"scenario": name, "samples": len(cost), "horizon_s": horizon,
               "p50_us": float(np.percentile(cost, 50)), "p99_us": float(np.percentile(cost, 99)),
               "max_us": float(cost.max()), "raw_max_us": float(raw.max()),
               "substeps_mean": float(subs.mean()),
               "rtf": horizon / (cost.sum() * 1e-6)}
        if not args.no_reference:
            t = args.dt * np.arange(len(X))
            c = time.process_time()  # CPU time: immune to preemption by other processes
            _, XR = simulate_reference(params, x0, horizon, waveform=wave, t_eval=t)
            ref_s = time.process_time() - c
            row.update(ref_us_per_sample=ref_s / len(cost) * 1e6, ref_rtf=horizon / ref_s,
                       speedup=ref_s / (cost.sum() * 1e-6),
                       max_dz_um=float(np.abs(X[:, 0] - XR[:, 0]).max() * 1e6))
        rows.append(row)

    print(f"magnetic stepper, {args.setup}, dt = {args.dt * 1e3:g} ms, "
          f"{args.horizon_ms:g} ms per scenario, min of {args.repeat} runs per sample; "
          f"first step (compile/cache load) {first_s:.2f} s")
    head = (f"{'scenario':15s} {'p50 us':>8s} {'p99 us':>8s} {'max us':>8s} {'raw max':>8s} "
            f"{'subst':>6s} {'RTF':>7s}")
    if not args.no_reference:
        head += f" {'ref us/smp':>11s} {'ref RTF':>8s} {'speedup':>8s} {'max|dz| um':>11s}"
    print(head)
    for r in rows:
        line = (f"{r['scenario']:15s} {r['p50_us']:8.1f} {r['p99_us']:8.1f} {r['max_us']:8.1f} "
                f"{r['raw_max_us']:8.0f} {r['substeps_mean']:6.1f} {r['rtf']:7.1f}")
        if not args.no_reference:
            line += (f" {r['ref_us_per_sample']:11.0f} {r['ref_rtf']:8.3f} {r['speedup']:8.0f} "
                     f"{r['max_dz_um']:11.4f}")
        print(line)
    if args.json:
        print(json.dumps({"setup": args.setup, "dt_s": args.dt, "first_step_s": first_s,
                          "scenarios": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
