"""``kickcatch sphere ...``: the Section 4.1 studies of the sphere micromirror.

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
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from kickcatch_ros.cli_types import SEED_MAX, SPHERE_U_MAX_V, number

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
    """Add ``sphere`` with its subcommands to a ``kickcatch`` sub-parser set."""
    sphere = subparsers.add_parser("sphere", help="sphere micromirror studies (Section 4.1)",
                                   description=__doc__,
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
