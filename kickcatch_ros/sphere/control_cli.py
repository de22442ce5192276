"""``kickcatch experiment sphere-setpoint|sphere-tracking``: Section 5 of the second paper.

    kickcatch experiment sphere-setpoint [--duration 3] [--phi-min 0.05 0.25] [--mismatch 0 12]
    kickcatch experiment sphere-tracking [--duration 50] [--mismatch 33] [--basic-phi-min ...]

In-process on the discrete model (52) by default (``--fidelity full``: the
28-state model); ``--ros`` runs every run through the ROS graph instead
(plant_simulator and sphere_controller processes in lock-step), which gives
the same kicks. Angles on the command line in deg, times in s (plant).
Prints a table, writes PNG plots into ``--out`` (default out/sphere_control);
with ``--json`` the last stdout line is one JSON object (rows and summary;
keys in kickcatch_ros.sphere.control_experiments.setpoint_study /
tracking_study, without the per-sample traces).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

from kickcatch_ros.cli_types import SEED_MAX, number

# Option values (cli_types.number: finite, in range, else one usage-error line, exit 2).
DURATION_S = number(0, 3600, lo_open=True, unit="s")       # plant time per run
PHI_MIN_DEG = number(0, 5.7, unit="deg")   # sphere_controller phi_min_rad 0..0.1 rad (5.73 deg)
MISMATCH_DEG = number(-180, 180, unit="deg")                # kick-direction error


def _table(header: list[str], rows: list[list[str]]) -> str:
    w = [max(len(c[i]) for c in [header] + rows) for i in range(len(header))]
    line = lambda c: "  ".join(s.rjust(n) for s, n in zip(c, w))  # noqa: E731
    return "\n".join([line(header), line(["-" * n for n in w])] + [line(c) for c in rows])


def _runner(args):
    if not args.ros:
        return None
    from kickcatch_ros.ros.sphere_graph_run import run_graph
    return run_graph


def _table_path(args, which: str) -> str:
    from kickcatch_ros.sphere.control_experiments import control_table
    from kickcatch_ros.sphere.params import load_sphere
    if args.fidelity == "full":
        return ""
    return str(control_table(load_sphere(), which, progress=not args.quiet))


def _progress(args):
    if args.quiet:
        return None
    return lambda row: print(f"  {row['label']:>11} Phi_min {row['phi_min_deg']:g} deg: "
                             f"{row['kicks']} kicks", file=sys.stderr, flush=True)


def _emit(args, out: dict, plots: list[str], wall: float) -> int:
    print("plots: " + ", ".join(p for p in plots if p))
    print(f"wall time {wall:.1f} s")
    if args.json:
        slim = {k: v for k, v in out.items() if k != "runs"}
        print(json.dumps(slim | {"plots": plots, "wall_time_s": wall}, allow_nan=False,
                         default=lambda x: None))
    return 0


def _fmt(v, f="{:.4f}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f.format(v)


def cmd_setpoint(args) -> int:
    from kickcatch_ros.sphere.control_experiments import plot_setpoint, setpoint_study
    wall = time.perf_counter()
    out = setpoint_study(_table_path(args, "setpoint"), phi_min_deg=args.phi_min,
                         mismatch_deg=args.mismatch, duration_s=args.duration,
                         prelearn_s=args.prelearn, fidelity=args.fidelity, seed=args.seed,
                         runner=_runner(args), progress=_progress(args))
    rows = [[r["label"], f"{r['phi_min_deg']:g}", f"{r['mismatch_deg']:g}", str(r["kicks"]),
             "never" if r["converged_after"] is None else str(r["converged_after"]),
             " ".join(f"{e:.3f}" for e in r["errors_deg"][:6]) + (" ..." if r["kicks"] > 6 else ""),
             _fmt(r["final_phi_deg"]), str(r["rejected"])] for r in out["rows"]]
    print(f"Figs. 13-14: zero rotation -> {out['reference']}, {out['duration_s']:g} s, "
          f"{out['fidelity']} model{' through the ROS graph' if args.ros else ''}")
    print(_table(["controller", "Phi_min deg", "mismatch deg", "kicks", "rests after",
                  "Phi after kicks 1.. (deg)", "final Phi deg", "rejected"], rows))
    print("paper: basic oscillates at Phi_min 0.05 deg; the extended controllers reach high "
          "accuracy in a few kicks and adapt to a 12 deg error; at 0.25 deg all end alike")
    return _emit(args, out, plot_setpoint(out, args.out), time.perf_counter() - wall)


def cmd_tracking(args) -> int:
    if args.skip >= args.duration:   # no samples left for the second error (NaN in the JSON)
        from kickcatch_ros.settings import SettingsError
        raise SettingsError(f"argument --skip: {args.skip:g} s must be below --duration "
                            f"({args.duration:g} s)")
    from kickcatch_ros.sphere.control_experiments import plot_tracking, tracking_study
    wall = time.perf_counter()
    out = tracking_study(_table_path(args, "tracking"), mismatch_deg=args.mismatch,
                         duration_s=args.duration, a_max=args.a_max, f1=args.f1,
                         basic_phi_min_deg=args.basic_phi_min,
                         extended_phi_min_deg=args.extended_phi_min, fidelity=args.fidelity,
                         seed=args.seed, skip_s=args.skip, runner=_runner(args),
                         progress=_progress(args))
    rows = [[r["label"], f"{r['phi_min_deg']:g}", f"{r['tracking_mse']:.3e}",
             f"{r['tracking_mse_after']:.3e}", str(r["kicks"]), str(r["rejected"])]
            for r in out["rows"]]
    print(f"Fig. 15: eq. (64), A_max {out['a_max']:g}, f1 {out['f1_hz']:g} Hz, mismatch "
          f"{out['mismatch_deg']:g} deg, {out['duration_s']:g} s, {out['fidelity']} model"
          f"{' through the ROS graph' if args.ros else ''}")
    print(_table(["controller", "Phi_min deg", "mean |e_xy|^2",
                  f"from {out['skip_s']:g} s", "kicks", "rejected"], rows))
    print(f"best basic / extended: {out['mse_ratio']:.2f}, from {out['skip_s']:g} s on "
          f"{out['mse_ratio_after']:.2f} (paper: about 5)")
    return _emit(args, out, [plot_tracking(out, args.out)], time.perf_counter() - wall)


def _common(p: argparse.ArgumentParser, duration: float) -> None:
    p.add_argument("--duration", type=DURATION_S, default=duration, help=f"s plant time per run "
                   f"(default {duration:g})")
    p.add_argument("--fidelity", choices=("discrete", "full"), default="discrete",
                   help="plant model (default discrete: the eq. 52 table)")
    p.add_argument("--ros", action="store_true",
                   help="run through the ROS graph (plant and controller processes, lock-step)")
    # pre-learning runs with seed + 100, within the plant's seed range
    p.add_argument("--seed", type=number(0, SEED_MAX - 100, integer=True), default=1,
                   help="plant seed (sensor noise)")
    p.add_argument("--out", default="out/sphere_control", help="directory for the PNG plots")
    p.add_argument("--json", action="store_true", help="last stdout line: one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def add_experiments(sub) -> None:
    """Add sphere-setpoint and sphere-tracking to the ``experiment`` subparsers."""
    sp = sub.add_parser("sphere-setpoint", help="sphere Figs. 13-14: setpoint control",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(sp, 3.0)
    sp.add_argument("--phi-min", type=PHI_MIN_DEG, nargs="+", default=[0.05, 0.25], metavar="DEG",
                    help="resting angles Phi_min, deg (paper: 0.05 0.25)")
    sp.add_argument("--mismatch", type=MISMATCH_DEG, nargs="+", default=[0.0, 12.0], metavar="DEG",
                    help="kick-direction errors, deg (paper: 0 and 12)")
    sp.add_argument("--prelearn", type=number(0, 3600, unit="s"), default=20.0,
                    help="s of pre-learning on the ideal model (default 20)")
    sp.set_defaults(func=cmd_setpoint)
    tr = sub.add_parser("sphere-tracking", help="sphere Fig. 15: tracking eq. (64)",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(tr, 50.0)
    tr.add_argument("--mismatch", type=MISMATCH_DEG, default=33.0, help="kick-direction error, deg")
    tr.add_argument("--a-max", type=number(0, 1, hi_open=True), default=0.44,
                    help="A_max of eq. (64), |n_xy| of the reference circle, < 1")
    tr.add_argument("--f1", type=number(0, 10, unit="Hz"), default=0.02,
                    help="f_1 of eq. (64), Hz (the reference is sampled at 20 Hz)")
    tr.add_argument("--basic-phi-min", type=PHI_MIN_DEG, nargs="+", default=[0.05, 0.25, 0.5],
                    metavar="DEG", help="Phi_min of the basic runs; the best is compared")
    tr.add_argument("--extended-phi-min", type=PHI_MIN_DEG, default=0.05, help="deg")
    tr.add_argument("--skip", type=number(0, 3600, unit="s"), default=5.0,
                    help="s of the start left out of the second error (the approach from zero)")
    tr.set_defaults(func=cmd_tracking)
