"""The magnetic actuator's ``kickcatch`` commands (registered by kickcatch_ros.actuators).

    kickcatch equilibria --setup N [--json]             equilibria of F_pm(z) - m g
    kickcatch plan-library --setup ... --out FILE       all transitions of a setup, planned once
    kickcatch experiment kick-sweep|kick-mismatch|sigma-sweep [--json]   Figs. 7-10

``experiment`` is shared with the sphere (kickcatch_ros.app.sphere_cli adds its
sphere-setpoint / sphere-tracking to it); its description is :data:`EXPERIMENT_DOC`.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import TYPE_CHECKING

from kickcatch_ros.app.parsers import command_group
from kickcatch_ros.cli_types import (N_SIGMA_MAX, N_SIGMA_MIN, PIEZO_U_MAX_V, SEED_MAX, TUBE_CAP_M,
                                     Parser, number)

if TYPE_CHECKING:       # annotation only: the commands import the magnetic modules lazily
    from kickcatch_ros.magnetic.kick import Kick

EXPERIMENT_DOC = """``kickcatch experiment ...``: the Section 3.2 simulation study (Figs. 7-10), in-process.

    kickcatch experiment kick-sweep    [--target M ...] [--voltages V ...]       Fig. 7
    kickcatch experiment kick-mismatch [--planned-voltage 50] [--applied V ...]  Fig. 8
    kickcatch experiment sigma-sweep   [--n-sigma S ...] [--transitions A:B ...] Figs. 9, 10
    kickcatch experiment sphere-setpoint | sphere-tracking   sphere paper Figs. 13-15
                                       (kickcatch_ros.app.sphere_cli)

Plans with the CasADi/IPOPT planner and runs every plan through the plant and the
controller in one process (the ROS graph's core and parameter files, no middleware).
Heights in m, voltages in V, times on the command line in ms. Each command prints a
table and writes PNG plots into ``--out`` (default out/experiments); with ``--json`` the
last stdout line is one JSON object (its keys: the docstrings of
kickcatch_ros.magnetic.experiments.kick_sweep / kick_mismatch / sigma_sweep). Progress
goes to stderr. IPOPT solves take seconds each: a full sigma sweep takes minutes.
"""

# Option values (cli_types.number: finite, in range, else one usage-error line, exit 2).
N_SIGMA = number(N_SIGMA_MIN, N_SIGMA_MAX, integer=True)    # the planner service's bounds
KICK_V = number(0, PIEZO_U_MAX_V, unit="V")                  # piezo U_p, Table 3 U_max; 0 = none
FIRED_V = number(0, PIEZO_U_MAX_V, lo_open=True, unit="V")   # a kick that is fired: U_p > 0
HEIGHT_M = number(0, TUBE_CAP_M, unit="m")                   # inside the tube, as the planner
T_F_MS = number(2, 100, unit="ms")                           # the planner's T_min..T_max


def _setup_name(value: str) -> str:
    """'1' or 'setup1' -> 'setup1'."""
    return f"setup{value}" if value.isdigit() else value


# ------------------------------------------------------------------ equilibria, plan-library
def cmd_equilibria(args: argparse.Namespace) -> int:
    from kickcatch_ros.magnetic.equilibria import format_table, report
    from kickcatch_ros.settings import SettingsError

    name = _setup_name(args.setup)
    try:
        eq = report(name)
    except SettingsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"Equilibria of F_pm(z) - m g, {name} (z = proof-mass centre height, "
          "0 = resting on the undeformed piezo)")
    print(format_table(eq))
    if args.json:
        print(json.dumps(eq.to_json(int(name.removeprefix("setup")))))
    return 0


def _kick_arg(s: str) -> Kick:
    """--kick-voltage: 'none' -> NO_KICK, 'optimise' -> OPTIMISE_KICK, or a peak voltage in
    [KICK_U_MIN, U_max] V (the planner's U_p table, 2..100 V) -> Kick.volts; else an
    argparse.ArgumentTypeError (one usage-error line, exit 2)."""
    from kickcatch_ros.magnetic.kick import NO_KICK, OPTIMISE_KICK, Kick
    from kickcatch_ros.magnetic.planner import KICK_U_MIN

    if s.lower() == "none":
        return NO_KICK
    if s == "optimise":
        return OPTIMISE_KICK
    try:
        return Kick.volts(number(KICK_U_MIN, PIEZO_U_MAX_V, unit="V")(s))
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected 'optimise', 'none' or a number in [{KICK_U_MIN:g}, {PIEZO_U_MAX_V:g}] V, "
            f"got {s!r}") from None


def library_parser() -> Parser:
    """The parser of ``kickcatch plan-library`` (its own: options and --help included)."""
    from kickcatch_ros.magnetic.planner import KICK_U_MIN

    ap = Parser(prog="kickcatch plan-library",
                description="Build the kick-and-catch trajectory library.")
    ap.add_argument("--setup", default="setup1")
    ap.add_argument("--out", required=True, help="output .npz file")
    ap.add_argument("--n-sigma", type=number(N_SIGMA_MIN, N_SIGMA_MAX, integer=True), default=4,
                    help=f"sigma parameters, {N_SIGMA_MIN}..{N_SIGMA_MAX} (default 4)")
    ap.add_argument("--kick-voltage", type=_kick_arg, default="optimise",
                    help=f"'optimise' (default), a peak voltage {KICK_U_MIN:g}..{PIEZO_U_MAX_V:g} "
                         "V, or 'none'")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main_library(argv=None) -> int:
    """``kickcatch plan-library ...``: plan and save the trajectory library of a setup.

    ``argv``: the command's arguments (None: sys.argv[1:]). Prints one row per transition
    (T_f in ms, cost J in s, U_p in V, status) and the file written; returns 0, or 1 if a
    transition failed (a usage error exits 2 through the parser).
    """
    from kickcatch_ros.magnetic.library import build_library, key_to_json

    a = library_parser().parse_args(argv)
    res = build_library(a.setup, a.out, a.n_sigma, progress=not a.no_progress,
                        kick=a.kick_voltage)
    print(f"{'start':>10} {'goal':>10} {'ok':>3} {'T_f/ms':>8} {'cost':>9} {'U_p/V':>6}  status")
    for (s, g), r in res.items():
        u = "-" if r.kick.voltage is None else f"{r.kick.voltage:.1f}"
        print(f"{key_to_json(s):>10} {key_to_json(g):>10} {'y' if r.success else 'n':>3} "
              f"{r.T_f * 1e3:8.3f} {r.cost:9.5f} {u:>6}  {r.status}")
    print(f"saved {a.out}")
    return 0 if all(r.success for r in res.values()) else 1


def cmd_plan_library(args: argparse.Namespace) -> int:
    return main_library(args.args)


def _num(v, scale=1.0, fmt="{:.3f}"):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
        else fmt.format(v * scale)


def _table(header: list[str], rows: list[list[str]]) -> str:
    cells = [header] + rows
    w = [max(len(c[i]) for c in cells) for i in range(len(header))]
    line = lambda c: "  ".join(s.rjust(n) for s, n in zip(c, w))  # noqa: E731
    return "\n".join([line(header), line(["-" * n for n in w])] + [line(c) for c in rows])


def _context(args):
    from kickcatch_ros.magnetic.experiments import make_context

    over = {"seed": args.seed} if args.seed is not None else {}
    return make_context(_setup_name(args.setup), n_starts=args.n_starts,
                        max_wall_s=args.max_wall_s, q_min=args.q_min, plant_overrides=over,
                        progress=not args.quiet)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--setup", default="1", help="Table 2 setup: 1..4 or setupN (default 1)")
    p.add_argument("--out", default="out/experiments", help="directory for the PNG plots")
    p.add_argument("--json", action="store_true", help="last stdout line: one JSON object")
    p.add_argument("--n-starts", type=number(1, 100, integer=True), default=3,
                   help="planner cold starts per plan (default 3)")
    p.add_argument("--t-guesses-ms", type=T_F_MS, nargs="*", default=[4.0, 8.0, 16.0],
                   help="extra single IPOPT runs from these T_f guesses, ms (default 4 8 16; "
                        "none: give the option without values)")
    p.add_argument("--no-continuation", action="store_true",
                   help="do not restart plans from the neighbouring solutions")
    p.add_argument("--max-wall-s", type=number(0.1, 600, unit="s"), default=None,
                   help="s wall per IPOPT run (default: trajectory_planner.yaml, at most 10)")
    p.add_argument("--q-min", type=number(1, 10000, integer=True), default=None,
                   help="minimum planner sample intervals (default: the planner's, 80)")
    p.add_argument("--seed", type=number(0, SEED_MAX, integer=True), default=None,
                   help="plant seed of sensor noise and kick scatter (default: plant_simulator.yaml)")
    p.add_argument("--hold-after-ms", type=number(0, 1000, unit="ms"), default=20.0,
                   help="ms of coils off watched after each switch-off (default 20)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def _emit(args, out: dict) -> int:
    if out.get("plots"):
        print("plots: " + ", ".join(out["plots"]))
    print(f"wall time {out['wall_time_s']:.1f} s")
    if args.json:
        print(json.dumps(out, allow_nan=False))
    return 0


# ------------------------------------------------------------------ kick-sweep
def cmd_kick_sweep(args) -> int:
    from kickcatch_ros.magnetic.experiments import kick_sweep

    ctx = _context(args)
    if args.kick_scatter is not None:
        ctx.plant_flat["kick.scatter_rel"] = args.kick_scatter
    out = kick_sweep(ctx, args.target, args.voltages, n_sigma=args.n_sigma,
                     t_guesses=[t * 1e-3 for t in args.t_guesses_ms],
                     continuation=not args.no_continuation, hold_after=args.hold_after_ms * 1e-3,
                     out_dir=args.out)
    for tg in out["targets"]:
        print(f"Fig. 7: rest -> {tg['target_m'] * 1e3:.4f} mm, s = {out['n_sigma']}, kick scatter "
              f"{out['kick_scatter_rel']:g} (seed {out['seed']})")
        rows = [[_num(r["kick_voltage_v"], fmt="{:g}"), "yes" if r["plan_success"] else "NO",
                 _num(r["T_f_s"], 1e3, "{:.2f}"), _num(r["transition_time_s"], 1e3, "{:.2f}"),
                 _num(r["cost"], 1e3, "{:.3f}"), _num(r["planned_int_iTi_A2s"], 1, "{:.3e}"),
                 _num(r["int_iTi_A2s"], 1, "{:.3e}"), _num(r["max_abs_i_A"], 1e3, "{:.1f}"),
                 _num(r["final_error_m"], 1e6, "{:.2f}"), _num(r["settle_time_s"], 1e3, "{:.1f}"),
                 _num(r["max_track_error_m"], 1e6, "{:.0f}"), "yes" if r["success"] else "NO",
                 r["plan_source"] if r["plan_success"] else r["plan_status"][:40]]
                for r in tg["runs"]]
        print(_table(["U_p V", "plan", "T_f ms", "t_tr ms", "J ms", "plan ∫iᵀi A²s",
                      "run ∫iᵀi A²s", "max|i| mA", "error µm", "settle ms", "track µm", "ok",
                      "plan source / status"], rows))
        s = tg["summary"]
        pct = lambda v: "-" if v is None else f"{v * 100:+.0f} %"  # noqa: E731
        print(f"  no kick -> {s['full_kick_voltage_v']} V (highest that succeeded): ∫iᵀi "
              f"{pct(s['int_iTi_change_full'])} (planned {pct(s['planned_int_iTi_change_full'])}), "
              f"transition time {pct(s['time_change_full'])}; best ∫iᵀi "
              f"{pct(s['int_iTi_change_best'])} at {s['best_int_iTi_voltage_v']} V, best time "
              f"{pct(s['time_change_best'])}; failed: {s['failed_voltages_v']}")
    print("paper: ∫iᵀi −87 % (2.5 mm), −82 % (5 mm) from 0 to 100 V; time up to −32 %, −11 %")
    return _emit(args, out)


# --------------------------------------------------------------- kick-mismatch
def cmd_kick_mismatch(args) -> int:
    from kickcatch_ros.magnetic.experiments import kick_mismatch

    ctx = _context(args)
    out = kick_mismatch(ctx, args.target, args.planned_voltage, args.applied,
                        n_sigma=args.n_sigma, t_guesses=[t * 1e-3 for t in args.t_guesses_ms],
                        kick_scatter=None if args.kick_scatter < 0 else args.kick_scatter,
                        hold_after=args.hold_after_ms * 1e-3, out_dir=args.out)
    p = out["plan"]
    print(f"Fig. 8: plan rest -> {out['target_m'] * 1e3:.4f} mm for {out['planned_voltage_v']:g} V: "
          f"{'ok' if p['plan_success'] else 'FAILED ' + p['plan_status']}, T_f "
          f"{_num(p['T_f_s'], 1e3, '{:.2f}')} ms ({p['plan_source']}); kick scatter "
          f"{out['kick_scatter_rel']:g}; settle tolerance {out['settle_tol_m'] * 1e6:g} µm")
    rows = []
    for r in out["runs"]:
        fr = r["error_at_fraction_m"]
        rows.append([f"{r['applied_voltage_v']:g}", _num(r["initial_error_m"], 1e6, "{:.1f}"),
                     _num(r["initial_speed_error_m_per_s"], 1, "{:+.3f}"),
                     _num(r["max_track_error_m"], 1e6, "{:.0f}"),
                     *[_num(fr[k], 1e6, "{:.1f}") for k in ("0.25", "0.5", "0.75", "1.0")],
                     _num(r["t_within_tol_s"], 1e3, "{:.1f}"),
                     _num(r["final_error_m"], 1e6, "{:.2f}"),
                     _num(r["settle_time_s"], 1e3, "{:.1f}"),
                     "yes" if r["converged"] else "NO"])
    print(_table(["U_p V", "e0 µm", "ė0 m/s", "max|e| µm", "|e| T/4", "T/2", "3T/4", "T_f",
                  "in tol from ms", "final µm", "settle ms", "converged"], rows))
    print(f"all converged: {out['all_converged']}")
    return _emit(args, out)


# ----------------------------------------------------------------- sigma-sweep
def _transition(s: str):
    """'rest:0' -> ('rest', index 0); heights may be given in m instead of indices."""
    parts = s.split(":")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected START:GOAL, got '{s}'")

    def one(p):
        p = p.strip()
        if p == "rest":
            return "rest"
        if p.isdigit():
            return "index", int(p)
        try:
            return HEIGHT_M(p)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"expected 'rest', a stable-equilibrium index or a height in "
                f"[0, {TUBE_CAP_M:g}] m, got '{p}' in '{s}'") from None
    return one(parts[0]), one(parts[1])


def cmd_sigma_sweep(args) -> int:
    from kickcatch_ros.magnetic.experiments import sigma_sweep

    ctx = _context(args)
    trans = None
    bad = [p[1] for t in args.transitions or () for p in t
           if isinstance(p, tuple) and p[1] >= len(ctx.stable)]
    if bad:
        from kickcatch_ros.settings import SettingsError
        raise SettingsError(f"argument --transitions: index {bad[0]} is not a stable "
                            f"equilibrium of {ctx.setup} (0..{len(ctx.stable) - 1})")
    if args.transitions:
        res = lambda p: ctx.stable[p[1]] if isinstance(p, tuple) else p  # noqa: E731
        trans = [(res(a), res(b)) for a, b in args.transitions]
    out = sigma_sweep(ctx, args.n_sigma, transitions=trans, polynomial=not args.no_polynomial,
                      run=not args.no_run, fig10=args.fig10,
                      t_guesses=[t * 1e-3 for t in args.t_guesses_ms],
                      continuation=not args.no_continuation,
                      hold_after=args.hold_after_ms * 1e-3, out_dir=args.out)
    lab = lambda z: z if z == "rest" else f"{z * 1e3:.3f}"  # noqa: E731
    print("Fig. 9: tour " + " | ".join(f"{lab(a)} -> {lab(b)}" for a, b in out["transitions"])
          + " (no kick)")
    ents = ([out["polynomial"]] if out["polynomial"] else []) + out["sweep"]
    rows = [["poly" if e["kind"] == "polynomial" else str(e["n_sigma"]),
             _num(e["cost"], 1e3, "{:.3f}"),
             _num(out["cost_ratio_to_polynomial"].get(str(e["n_sigma"]))
                  if e["kind"] == "sigma" else (1.0 if e["cost"] else None), 1, "{:.3f}"),
             _num(e["T_f_total_s"], 1e3, "{:.2f}"), _num(e["planned_int_iTi_A2s"], 1, "{:.3e}"),
             _num(e["executed_int_iTi_A2s"], 1, "{:.3e}"),
             _num(e["executed_int_iTi_plan_window_A2s"], 1, "{:.3e}"),
             "yes" if e["all_success"] else "NO"] for e in ents]
    print(_table(["s", "J ms", "J / J_poly", "ΣT_f ms", "plan ∫iᵀi A²s", "run ∫iᵀi A²s",
                  "run ∫iᵀi [0,T_f]", "ok"], rows))
    for e in ents:
        bad = [f"{lab(r['start'])} -> {lab(r['goal'])}: {r['plan_status']}"
               for r in e["transitions"] if not r.get("success", r["plan_success"])]
        if bad:
            print(f"  s = {e['n_sigma']}: failed " + "; ".join(bad))
    print(f"best s: {out['best_n_sigma']}; paper: s = 1 costs more than the polynomial, s > 1 "
          "less, oscillating / slightly rising above 10")
    return _emit(args, out)


# --------------------------------------------------------------------- parser
def add_subcommands(subparsers) -> None:
    """Add the magnetic actuator's commands to a ``kickcatch`` sub-parser set: ``equilibria``,
    ``plan-library`` and ``experiment {kick-sweep, kick-mismatch, sigma-sweep}``."""
    eq = subparsers.add_parser("equilibria", help="stable and unstable equilibria of a magnet setup")
    eq.add_argument("--setup", required=True, help="Table 2 setup: 1..4 or setupN")
    eq.add_argument("--json", action="store_true", help="last line: one JSON object")
    eq.set_defaults(func=cmd_equilibria)

    # own_main: kickcatch_ros.app.cli hands it the command's whole argv (its own parser)
    lib = subparsers.add_parser("plan-library", add_help=False,
                                help="plan every transition of a setup once and save the library")
    lib.add_argument("args", nargs=argparse.REMAINDER,
                     help="--setup setupN --out FILE.npz [--n-sigma S] [--kick-voltage V|optimise|none]")
    lib.set_defaults(func=cmd_plan_library, own_main=main_library)

    sub = command_group(subparsers, "experiment", "experiment",
                        help="Section 3.2 simulation study (Figs. 7-10); "
                             "sphere-setpoint / sphere-tracking: the sphere's Section 5",
                        description=EXPERIMENT_DOC,
                        formatter_class=argparse.RawDescriptionHelpFormatter)

    ks = sub.add_parser("kick-sweep", help="Fig. 7: fixed kick per voltage, rest -> target",
                        description="Fig. 7. JSON keys: see kickcatch_ros.magnetic.experiments."
                                    "kick_sweep (targets[].runs[], targets[].summary).")
    _common(ks)
    ks.add_argument("--target", type=HEIGHT_M, nargs="+", default=None, metavar="M",
                    help="target height(s) in m (default: every stable equilibrium)")
    ks.add_argument("--voltages", type=KICK_V, nargs="+", default=[0, 10, 20, 30, 50, 100],
                    metavar="V", help="kick voltages, 0 = no kick (default 0 10 20 30 50 100)")
    ks.add_argument("--n-sigma", type=N_SIGMA, default=4, help="sigma parameters (paper: 4)")
    ks.add_argument("--kick-scatter", type=number(0, 1), default=None,
                    help="relative kick scatter (default: plant_simulator.yaml, 0.02)")
    ks.set_defaults(func=cmd_kick_sweep)

    km = sub.add_parser("kick-mismatch", help="Fig. 8: one plan, other kick voltages applied",
                        description="Fig. 8. JSON keys: see kickcatch_ros.magnetic.experiments."
                                    "kick_mismatch (plan, runs[], all_converged).")
    _common(km)
    km.add_argument("--target", type=HEIGHT_M, default=None, metavar="M",
                    help="target height in m (default: the highest stable equilibrium)")
    km.add_argument("--planned-voltage", type=FIRED_V, default=50.0,
                    help=f"kick voltage of the plan, (0, {PIEZO_U_MAX_V:g}] V (paper: 50)")
    km.add_argument("--applied", type=FIRED_V, nargs="+", default=[40, 45, 50, 55, 60],
                    metavar="V", help=f"voltages fired, (0, {PIEZO_U_MAX_V:g}] V (the planned "
                                      "one is always added)")
    km.add_argument("--n-sigma", type=N_SIGMA, default=4)
    km.add_argument("--kick-scatter", type=number(-1, 1), default=0.0,
                    help="relative kick scatter on top (default 0; negative: the plant's 0.02)")
    km.set_defaults(func=cmd_kick_mismatch)

    ss = sub.add_parser("sigma-sweep", help="Figs. 9, 10: tour cost over s, and the polynomial",
                        description="Figs. 9, 10. JSON keys: see kickcatch_ros.magnetic."
                                    "experiments.sigma_sweep (polynomial, sweep[], "
                                    "cost_ratio_to_polynomial).")
    _common(ss)
    ss.add_argument("--n-sigma", type=N_SIGMA, nargs="+", default=[1, 2, 4, 10, 20], metavar="S",
                    help="numbers of sigma parameters (default 1 2 4 10 20)")
    ss.add_argument("--transitions", type=_transition, nargs="+", default=None,
                    metavar="A:B", help="transitions, 'rest' or a stable-equilibrium index "
                                        "(0 = lowest) or a height in m, e.g. rest:0 0:1 "
                                        "(default: every transition, as one tour)")
    ss.add_argument("--no-polynomial", action="store_true", help="skip the polynomial baseline")
    ss.add_argument("--no-run", action="store_true",
                    help="plan only, do not run the plans through plant and controller")
    ss.add_argument("--fig10", type=N_SIGMA, nargs="*", default=[2, 20], metavar="S",
                    help="s values shown in Fig. 10 next to the polynomial (default 2 20)")
    ss.set_defaults(func=cmd_sigma_sweep)


def main(argv=None) -> int:
    """Standalone entry (``python -m kickcatch_ros.app.magnetic_cli experiment ...``)."""
    parser = Parser(prog="kickcatch")
    add_subcommands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
