"""The sphere micromirror's ``kickcatch`` commands (registered by kickcatch_ros.actuators).

    kickcatch sphere pull-in|kick|optimise-pulses|offsets|width-curve|primitives [--json]
    kickcatch experiment sphere-setpoint|sphere-tracking [--json]   second paper, Section 5

The ``sphere`` studies are described by :data:`SPHERE_DOC`, the control experiments
(added to the ``experiment`` command the magnetic actuator shares) by :data:`CONTROL_DOC`.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from kickcatch_ros.app.parsers import command_group
from kickcatch_ros.cli_types import SEED_MAX, SPHERE_U_MAX_V, number

SPHERE_DOC = """``kickcatch sphere ...``: the Section 4.1 studies of the sphere micromirror.

    kickcatch sphere pull-in [--voltages V ...] [--width-ms 5]
    kickcatch sphere kick [--v-low 35 --v-high 80 --width 2 [2] --delay 0 --alpha 0 --beta 0]
    kickcatch sphere optimise-pulses [--maxiter 4 --popsize 4 --seed 1 --workers 2]
    kickcatch sphere offsets [--n-points 3 --extent-deg 20]
    kickcatch sphere width-curve [--alphas 0 20 35 --voltages 40 ... 80]
    kickcatch sphere primitives [--n-points 5 --extent 0.35 --u-k 1.0]

Times on the command line are in ms, angles in deg, voltages in V. Each
command prints a table and writes PNG plots into ``--out`` (default
out/sphere); with ``--json`` the last stdout line is one JSON object
(keys in each command's help). Progress bars go to stderr.
"""

CONTROL_DOC = """``kickcatch experiment sphere-setpoint|sphere-tracking``: Section 5 of the second paper.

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

PAPER = {"pull_in_v": "40-45", "width_deg": 0.54, "alpha_deg": 0.39, "settle_ms": 50}


def _params(args):
    from kickcatch_ros.sphere.params import DEFAULT_FILE, load_sphere
    return load_sphere(tuple(args.params or [DEFAULT_FILE]))


def _emit(args, out: dict) -> int:
    if args.json:
        print(json.dumps(out, default=_jsonable))
    return 0


def _jsonable(v):
    import numpy as np
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v)}")


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _table(header: list[str], rows: list[list]) -> str:
    cells = [header] + [[_fmt(v) for v in r] for r in rows]
    w = [max(len(c[i]) for c in cells) for i in range(len(header))]
    line = lambda c: "  ".join(s.rjust(n) for s, n in zip(c, w))  # noqa: E731
    return "\n".join([line(cells[0]), line(["-" * n for n in w])] + [line(c) for c in cells[1:]])


# --- commands -------------------------------------------------------------------------------------

def cmd_pull_in(args) -> int:
    from kickcatch_ros.sphere.experiments import pull_in_study

    out = pull_in_study(_params(args), args.voltages, args.width_ms * 1e-3, args.duration_ms * 1e-3,
                        args.tol, not args.no_alone, args.out)
    print(f"Fig. 4: {args.width_ms:g} ms symmetric pulses on all four beams")
    print(_table(["V", "pull-in", "t_pi ms", "lift um", "flight", "phi_max mrad"],
                 [[r["voltage_v"], r["pulled_in"], r["t_pull_in_ms"], r["lift_um"], r["flight"],
                   r["phi_max_mrad"]] for r in out["runs"]]))
    lo, hi = out["pull_in_bracket_v"]
    print(f"pull-in voltage with the sphere: {lo:.2f}-{hi:.2f} V (paper {PAPER['pull_in_v']} V)")
    if out["pull_in_alone_v"] is not None:
        lo, hi = out["pull_in_alone_bracket_v"]
        print(f"pull-in voltage of the beams alone: {lo:.2f}-{hi:.2f} V")
    return _emit(args, out)


def cmd_kick(args) -> int:
    from kickcatch_ros.sphere.experiments import Kick, kick_study

    if len(args.width) > 2:
        print("error: --width takes one or two values (low pair, high pair), ms", file=sys.stderr)
        return 2
    w_lo = args.width[0]
    w_hi = args.width[1] if len(args.width) > 1 else w_lo
    k = Kick(args.v_low, args.v_high, w_lo * 1e-3, w_hi * 1e-3, args.delay * 1e-3, args.v_off,
             args.offset_beam - 1, args.action)
    out = kick_study(_params(args), math.radians(args.alpha), math.radians(args.beta), k,
                     args.window * 1e-3, args.out)
    a1, b1, g1 = out["psi1_deg"]
    print(f"kick: V_low {k.v_low:g} V, V_high {k.v_high:g} V, widths {w_lo:g}/{w_hi:g} ms, "
          f"delay {args.delay:g} ms, action {k.action}, v_off {k.v_off:g} V on beam {args.offset_beam}")
    print(_table(["quantity", "value", "paper (from zero)"], [
        ["initial alpha, beta (deg)", f"{args.alpha:g}, {args.beta:g}", "0, 0"],
        ["final alpha, beta, gamma (deg)", f"{a1:.4f}, {b1:.4f}, {g1:.4f}", "0.39, 0.39, -"],
        ["rotation width Psi (deg)", out["width_deg"], PAPER["width_deg"]],
        ["normal change dn", "%.5f, %.5f" % tuple(out["dn"]), "along -45 deg"],
        ["direction of dn (deg)", out["direction_deg"], 315.0],
        ["direction error (deg)", out["direction_error_deg"], 0.0],
        ["drift without kick dn", "%.5f, %.5f" % tuple(out["drift_dn"]), "-"],
        ["settle time (ms, normal < 5 deg/s)", out["settle_ms"], PAPER["settle_ms"]],
        ["CPU (s)", out["cpu_s"], "-"]]))
    return _emit(args, out)


def cmd_optimise(args) -> int:
    from kickcatch_ros.sphere.experiments import optimise_pulses

    path = Path(args.output) if args.output else Path(args.out) / "optimise_pulses.json"
    out = optimise_pulses(_params(args), maxiter=args.maxiter, popsize=args.popsize, seed=args.seed,
                          workers=args.workers, v_low=args.v_low, v_high=args.v_high,
                          window=args.window * 1e-3, out_path=path, progress=not args.quiet)
    print("Pulse optimisation (differential evolution), action 0 from zero rotation")
    print(_table(["", "width_low ms", "width_high ms", "delay ms", "Psi deg"], [
        ["start (Fig. 5 kick)", 2.0, 2.0, 0.0, out["start_width_deg"]],
        ["best", out["width_low_ms"], out["width_high_ms"], out["delay_ms"], out["width_deg"]]]))
    print(f"{out['nfev']} evaluations, {out['nit']} generations, {out['wall_s']:.1f} s wall; "
          f"paper optimum {PAPER['width_deg']} deg; saved {path}")
    return _emit(args, out)


def cmd_offsets(args) -> int:
    from kickcatch_ros.sphere.experiments import offset_study

    out = offset_study(_params(args), args.n_points, math.sin(math.radians(args.extent_deg)),
                       args.scan, args.window * 1e-3, args.workers, not args.no_verify,
                       not args.quiet, args.out)
    print("Voltage offsets v_off on beam 1 for action 0 over the sector y_sn >= -x_sn (Fig. 8)")
    print(_table(["x_sn", "y_sn", "v_off V", "perp(0 V)", "perp(v_off)", "Psi deg", "converged"],
                 [[e["n0"][0], e["n0"][1], e["v_off"], e.get("perp0"), e.get("perp"),
                   e.get("width_deg"), e.get("converged", "on mirror line")] for e in out["points"]]))
    if out["symmetry"]:
        s = out["symmetry"]
        print(f"symmetry mapping (mirror + 3 turns, direct simulation): max |dn error| "
              f"{s['max_error']:.2e} ({100 * s['relative']:.3f} % of |dn|)")
    return _emit(args, out)


def cmd_width_curve(args) -> int:
    from kickcatch_ros.sphere.experiments import width_curve

    out = width_curve(_params(args), args.alphas, args.voltages, args.window * 1e-3, args.workers,
                      not args.quiet, args.out)
    print("Fig. 10: rotation width of action 0 along its direction, deg (Psi, direction error deg); "
          "V1 = V2 = 35 V")
    rows = [[v] + [f"{c['along_deg']:.3f} ({c['width_deg']:.3f}, {c['direction_error_deg']:.0f})"
                   for c in (out["curves"][f"{a:g}"][i] for a in args.alphas)]
            for i, v in enumerate(args.voltages)]
    print(_table(["V3=V4"] + [f"alpha {a:g}" for a in args.alphas], rows))
    return _emit(args, out)


def cmd_primitives(args) -> int:
    from kickcatch_ros.sphere import primitives as pr

    offsets = json.loads(Path(args.offsets).read_text()) if args.offsets else None
    grid = pr.PrimitiveGrid(args.n_points, args.extent, tuple(args.u_k), args.window * 1e-3)
    out = pr.build_primitives(_params(args), grid, args.cache_dir or args.out, workers=args.workers,
                              offsets=offsets, progress=not args.quiet, stop_after=args.stop_after)
    print(f"Motion primitives: {out['total']} sector points, {out['skipped']} from the cache, "
          f"{len(out['computed'])} simulated in {out['wall_s']:.1f} s on {args.workers} process(es)")
    out["figures"] = []
    if out["complete"]:
        model = pr.DiscreteSphereModel.from_file(out["npz"])
        rows = []
        for u in grid.u_k:
            for a in range(pr.N_ACTIONS):
                rows.append([a, model.sigma_deg(a), u, model.rotation_width_deg((0.0, 0.0), a, u),
                             model.rotation_width_deg((0.0, 0.5 * grid.extent), a, u)])
        print(_table(["action", "sigma deg", "u_K", "Psi at n=0", f"Psi at n=(0,{0.5 * grid.extent:g})"],
                     rows))
        out["figures"] = [pr.plot_table(model, args.out)]
        print(f"table: {out['npz']}")
    else:
        print(f"stopped early; progress kept in {out['jsonl']}")
    return _emit(args, out)


# --- parser ---------------------------------------------------------------------------------------

# Option values (cli_types.number: finite, in range, else one usage-error line, exit 2).
BEAM_V = number(0, SPHERE_U_MAX_V, unit="V")              # Section 4.1 maximum beam voltage
PULSE_MS = number(0, 1000, lo_open=True, unit="ms")       # pulse width
ANGLE_DEG = number(-90, 90, lo_open=True, hi_open=True, unit="deg")   # initial rotation
# grid points per normal axis: one point only has no sector point off the mirror line
N_POINTS = number(2, 101, integer=True)
WORKERS = number(1, 64, integer=True)

def _common(p: argparse.ArgumentParser, keys: str, workers: bool = False) -> None:
    p.add_argument("--params", nargs="+", metavar="YAML",
                   help="sphere parameter files, later ones override (default params/sphere_actuator.yaml)")
    p.add_argument("--out", default="out/sphere", help="directory for PNG plots and files")
    p.add_argument("--json", action="store_true", help=f"last stdout line: one JSON object with {keys}")
    p.add_argument("--window", type=number(0, 10000, lo_open=True, unit="ms"), default=100.0,
                   help="ms simulated per kick (default 100)")
    if workers:
        p.add_argument("--workers", type=WORKERS, default=2, help="processes (default 2)")
        p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_subcommands(subparsers) -> None:
    """Add the sphere's commands to a ``kickcatch`` sub-parser set: ``sphere ...`` and
    ``experiment sphere-setpoint|sphere-tracking``."""
    add_studies(subparsers)
    add_experiments(subparsers)


def add_studies(subparsers) -> None:
    """Add ``sphere`` with its subcommands (Section 4.1) to a ``kickcatch`` sub-parser set."""
    sphere = subparsers.add_parser("sphere", help="sphere micromirror studies (Section 4.1)",
                                   description=SPHERE_DOC,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = sphere.add_subparsers(dest="sphere_command", required=True)

    pi = sub.add_parser("pull-in", help="Fig. 4: symmetric pulses, pull-in voltage")
    _common(pi, "pull_in_v, pull_in_bracket_v [lo, hi] V, pull_in_alone_v, pull_in_alone_bracket_v "
                "(beams without sphere), width_ms, runs [{voltage_v, pulled_in, t_pull_in_ms, lift_um, "
                "flight, phi_max_mrad}], figures")
    pi.add_argument("--voltages", type=BEAM_V, nargs="+", default=[30, 35, 40, 45, 50, 55, 60, 65, 70])
    pi.add_argument("--width-ms", type=PULSE_MS, default=5.0, help="pulse width, ms")
    pi.add_argument("--duration-ms", type=number(0, 1000, lo_open=True, unit="ms"), default=10.0,
                    help="simulated time per trace, ms")
    # the bisection stops at hi - lo <= tol: a tolerance below float resolution never ends
    pi.add_argument("--tol", type=number(1e-3, SPHERE_U_MAX_V, unit="V"), default=0.25,
                    help="bisection tolerance, V")
    pi.add_argument("--no-alone", action="store_true", help="skip the beams-without-sphere threshold")
    pi.set_defaults(func=cmd_pull_in)

    k = sub.add_parser("kick", help="Figs. 5-6: one kick from an initial rotation")
    _common(k, "n0, n1, dn (surface normal, eq. 53), width_deg (signed Psi), along_deg, direction_deg, "
               "direction_error_deg, perp, psi1_deg [alpha, beta, gamma], settle_ms, drift_dn, cpu_s, "
               "alpha0_deg, beta0_deg, kick {...}, window_ms, figures")
    k.add_argument("--v-low", type=BEAM_V, default=35.0, help="V on the low pair (beams 1-2 for action 0)")
    k.add_argument("--v-high", type=BEAM_V, default=80.0, help="V on the high pair (beams 3-4)")
    k.add_argument("--width", type=PULSE_MS, nargs="+", default=[2.0], metavar="MS",
                   help="pulse width of the low pair [and of the high pair], ms")
    k.add_argument("--delay", type=number(-1000, 1000, unit="ms"), default=0.0, help="high-pair rising edge after the low pair's, ms")
    k.add_argument("--alpha", type=ANGLE_DEG, default=0.0, help="initial alpha, deg")
    k.add_argument("--beta", type=ANGLE_DEG, default=0.0, help="initial beta, deg")
    k.add_argument("--action", type=int, default=0, choices=range(4), help="kick action 0..3")
    k.add_argument("--v-off", type=BEAM_V, default=0.0, help="offset on beam --offset-beam, V")
    k.add_argument("--offset-beam", type=int, default=1, choices=(1, 2), help="beam 1 or 2 (action-0 frame)")
    k.set_defaults(func=cmd_kick)

    o = sub.add_parser("optimise-pulses", help="the paper's genetic algorithm over widths and delay")
    _common(o, "width_low_ms, width_high_ms, delay_ms, width_deg (best Psi), start_width_deg, nfev, nit, "
               "history_deg, seed, maxiter, popsize, v_low, v_high, window_ms, bounds_ms, wall_s, "
               "params_hash, out", workers=True)
    o.add_argument("--maxiter", type=number(1, 1000, integer=True), default=4, help="generations (default 4, a few minutes)")
    o.add_argument("--popsize", type=number(1, 100, integer=True), default=4, help="population = popsize x 3")
    o.add_argument("--seed", type=number(0, SEED_MAX, integer=True), default=1)
    o.add_argument("--v-low", type=BEAM_V, default=35.0)
    o.add_argument("--v-high", type=BEAM_V, default=80.0)
    o.add_argument("--output", help="result JSON (default OUT/optimise_pulses.json)")
    o.set_defaults(func=cmd_optimise)

    off = sub.add_parser("offsets", help="Figs. 7-8: v_off lookup table with the symmetry mapping")
    _common(off, "points [{n0, v_off, perp0, perp, width_deg, dn, converged, evals}], grid, "
                 "table_full [[v_off, beam] per y row, x column], symmetry {max_error, relative, "
                 "cases}, window_ms, scan_v, params_hash, figures, out", workers=True)
    off.add_argument("--n-points", type=N_POINTS, default=3, help="grid points per normal axis")
    # the grid's corners (sin e, sin e) must be normals: e < 45 deg
    off.add_argument("--extent-deg", type=number(0, 45, lo_open=True, hi_open=True, unit="deg"),
                     default=20.0, help="grid half-width, deg of tilt")
    off.add_argument("--scan", type=BEAM_V, nargs="+", default=[0.0, 4.0, 8.0, 12.0], help="v_off scan, V")
    off.add_argument("--no-verify", action="store_true", help="skip the direct symmetry check")
    off.set_defaults(func=cmd_offsets)

    wc = sub.add_parser("width-curve", help="Fig. 10: rotation width against V3 = V4")
    _common(wc, "curves {alpha: [{voltage_v, along_deg, width_deg, direction_error_deg, settle_ms}]}, "
                "window_ms, "
                "figures", workers=True)
    wc.add_argument("--alphas", type=ANGLE_DEG, nargs="+", default=[0.0, 20.0, 35.0], help="deg")
    wc.add_argument("--voltages", type=BEAM_V, nargs="+", default=[40, 45, 50, 55, 60, 65, 70, 75, 80])
    wc.set_defaults(func=cmd_width_curve)

    pr = sub.add_parser("primitives", help="eq. (52): kick outcomes on a grid, discrete model table")
    _common(pr, "key, jsonl, npz, total, skipped, computed [[i, j, m]], complete, wall_s, kicks_per_s, "
                "workers, figures", workers=True)
    pr.add_argument("--n-points", type=N_POINTS, default=5, help="grid points per normal axis")
    # the grid's corners (e, e) must be normals: e < 1/sqrt(2)
    pr.add_argument("--extent", type=number(0, 0.7, lo_open=True), default=0.35,
                    help="grid half-width in x_sn, y_sn")
    pr.add_argument("--u-k", type=number(0, 1), nargs="+", default=[1.0],
                    help="kick intensities in [0, 1]: V_high = 35 + u_K 45 V (default 1.0)")
    pr.add_argument("--cache-dir", help="cache directory (default --out)")
    pr.add_argument("--offsets", help="offsets.json of 'sphere offsets' to add v_off on beam 1")
    pr.add_argument("--stop-after", type=number(0, 10**9, integer=True), help="stop after this many new points (resume later)")
    pr.set_defaults(func=cmd_primitives)


# ==================================================================================================
# ``kickcatch experiment sphere-setpoint|sphere-tracking``: Section 5 of the second paper

# Option values (cli_types.number: finite, in range, else one usage-error line, exit 2).
DURATION_S = number(0, 3600, lo_open=True, unit="s")       # plant time per run
PHI_MIN_DEG = number(0, 5.7, unit="deg")   # sphere_controller phi_min_rad 0..0.1 rad (5.73 deg)
MISMATCH_DEG = number(-180, 180, unit="deg")                # kick-direction error


def _control_table(header: list[str], rows: list[list[str]]) -> str:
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


def _control_emit(args, out: dict, plots: list[str], wall: float) -> int:
    print("plots: " + ", ".join(p for p in plots if p))
    print(f"wall time {wall:.1f} s")
    if args.json:
        slim = {k: v for k, v in out.items() if k != "runs"}
        print(json.dumps(slim | {"plots": plots, "wall_time_s": wall}, allow_nan=False,
                         default=lambda x: None))
    return 0


def _control_fmt(v, f="{:.4f}") -> str:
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
             _control_fmt(r["final_phi_deg"]), str(r["rejected"])] for r in out["rows"]]
    print(f"Figs. 13-14: zero rotation -> {out['reference']}, {out['duration_s']:g} s, "
          f"{out['fidelity']} model{' through the ROS graph' if args.ros else ''}")
    print(_control_table(["controller", "Phi_min deg", "mismatch deg", "kicks", "rests after",
                  "Phi after kicks 1.. (deg)", "final Phi deg", "rejected"], rows))
    print("paper: basic oscillates at Phi_min 0.05 deg; the extended controllers reach high "
          "accuracy in a few kicks and adapt to a 12 deg error; at 0.25 deg all end alike")
    return _control_emit(args, out, plot_setpoint(out, args.out), time.perf_counter() - wall)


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
    print(_control_table(["controller", "Phi_min deg", "mean |e_xy|^2",
                  f"from {out['skip_s']:g} s", "kicks", "rejected"], rows))
    print(f"best basic / extended: {out['mse_ratio']:.2f}, from {out['skip_s']:g} s on "
          f"{out['mse_ratio_after']:.2f} (paper: about 5)")
    return _control_emit(args, out, [plot_tracking(out, args.out)], time.perf_counter() - wall)


def _control_common(p: argparse.ArgumentParser, duration: float) -> None:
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


def add_experiments(subparsers) -> None:
    """Add sphere-setpoint and sphere-tracking to ``kickcatch experiment`` (made if missing)."""
    sub = command_group(subparsers, "experiment", "experiment",
                        help="simulation studies; sphere-setpoint / sphere-tracking: the "
                             "sphere's Section 5", description=CONTROL_DOC,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sp = sub.add_parser("sphere-setpoint", help="sphere Figs. 13-14: setpoint control",
                        description=CONTROL_DOC,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    _control_common(sp, 3.0)
    sp.add_argument("--phi-min", type=PHI_MIN_DEG, nargs="+", default=[0.05, 0.25], metavar="DEG",
                    help="resting angles Phi_min, deg (paper: 0.05 0.25)")
    sp.add_argument("--mismatch", type=MISMATCH_DEG, nargs="+", default=[0.0, 12.0], metavar="DEG",
                    help="kick-direction errors, deg (paper: 0 and 12)")
    sp.add_argument("--prelearn", type=number(0, 3600, unit="s"), default=20.0,
                    help="s of pre-learning on the ideal model (default 20)")
    sp.set_defaults(func=cmd_setpoint)
    tr = sub.add_parser("sphere-tracking", help="sphere Fig. 15: tracking eq. (64)",
                        description=CONTROL_DOC, formatter_class=argparse.RawDescriptionHelpFormatter)
    _control_common(tr, 50.0)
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
