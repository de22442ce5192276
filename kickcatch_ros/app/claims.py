"""The claims ``kickcatch reproduce`` checks: the papers' experiments, their claims, the
extractors that read this model's value from an experiment's JSON result, and the rules
that judge it (data only: the runner and the report are kickcatch_ros.app.reproduce).

Adding an experiment: append an :class:`Experiment` to :data:`EXPERIMENTS` (its
``kickcatch`` subcommand words, options for both profiles, and ``optional`` with a
reason if the command may not exist yet: it is then skipped and listed as skipped),
and its claims to :data:`CLAIMS`; a claim's ``measure`` turns the experiment's JSON
result into a :class:`Measured`, its ``rule`` judges the value. For example::

    Experiment("sphere-extra", "sphere", "Fig. 99", ("experiment", "sphere-extra"),
               quick=("--goals", "2"), optional="not written yet")
    Claim("sphere-setpoint", "sphere", "Fig. 13", "the set point is reached within 0.5°",
          lambda r: Measured(r["final_error_deg"], f"{r['final_error_deg']:.2f}°"),
          at_most(0.5, "°"), why="README '...': the reason, if it differs")

(``--goals`` and ``final_error_deg`` stand for whatever that command offers.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

PAPERS = {"magnetic": "Olbrich et al., Actuators 2021, 10, 183 (magnetic multistable actuator)",
          "sphere": "Olbrich et al., Actuators 2022, 11, 90 (rotating sphere micromirror)"}


# ====================================================================== registry types
@dataclass(frozen=True)
class Experiment:
    """One ``kickcatch <command> [options] --json [--out DIR/<name>]`` run.

    ``command``: subcommand words, e.g. ("experiment", "kick-sweep"); ``full`` / ``quick``
    options of the two profiles (``quick=None``: the same as ``full``); ``accepts_out``:
    the command takes ``--out``; ``optional``: non-empty = the reason the command may not
    exist yet, the entry is then skipped (and reported) instead of failing; ``tags``:
    extra ``--only`` selectors.
    """

    name: str
    paper: str
    reproduces: str
    command: tuple[str, ...]
    full: tuple[str, ...] = ()
    quick: tuple[str, ...] | None = None
    accepts_out: bool = True
    optional: str = ""
    tags: tuple[str, ...] = ()

    def options(self, quick: bool) -> tuple[str, ...]:
        """Options of the profile (``quick`` or full)."""
        return self.quick if quick and self.quick is not None else self.full

    def argv(self, quick: bool, out_dir: Path) -> list[str]:
        """The ``kickcatch`` arguments (without the program) of this run."""
        out = ["--out", str(out_dir)] if self.accepts_out else []
        return [*self.command, *self.options(quick), "--json", *out]

    def selected_by(self, selector: str) -> bool:
        """``--only`` matches the name, the paper or a tag."""
        return selector in (self.name, self.paper, *self.tags)


@dataclass(frozen=True)
class Measured:
    """This model's value for a claim.

    ``value`` what the rule judges (None: no value); ``text`` for the report;
    ``impossible``: the model cannot do what the claim describes (verdict ``differs``);
    ``note`` extra context for the report.
    """

    value: Any
    text: str
    impossible: bool = False
    note: str = ""


@dataclass(frozen=True)
class Rule:
    """A comparison: ``check(value) -> bool`` and its description for the report."""

    check: Callable[[Any], bool]
    text: str


def near(target: float, tol: float, unit: str = "", scale: float = 1.0) -> Rule:
    """|value - target| <= tol; the text shows ``scale`` x the numbers in ``unit``."""
    pts = " points" if unit == "%" else ""
    return Rule(lambda v: abs(v - target) <= tol,
                f"within ±{_q(tol, unit, scale)}{pts} of {_q(target, unit, scale)}")


def between(lo: float, hi: float, unit: str = "", scale: float = 1.0) -> Rule:
    """lo <= value <= hi."""
    return Rule(lambda v: lo <= v <= hi,
                f"in [{_q(lo, '', scale)}, {_q(hi, '', scale)}]{_q(None, unit)}")


def at_most(limit: float, unit: str = "", scale: float = 1.0) -> Rule:
    """value <= limit."""
    return Rule(lambda v: v <= limit, f"≤ {_q(limit, unit, scale)}")


def at_least(limit: float, unit: str = "", scale: float = 1.0) -> Rule:
    """value >= limit."""
    return Rule(lambda v: v >= limit, f"≥ {_q(limit, unit, scale)}")


def holds(text: str) -> Rule:
    """The value is True; ``text`` says what is checked."""
    return Rule(lambda v: bool(v), text)


def _q(x: float | None, unit: str, scale: float = 1.0) -> str:
    """'x unit' with a typographic minus ('x°' for degrees); x None: the unit alone."""
    num = "" if x is None else f"{x * scale:g}".replace("-", "−")
    return num + ("" if not unit or unit == "°" else " ") + unit


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims and how this model's value is obtained and judged.

    ``where``: figure, table or equation; ``claim``: the paper's statement with its
    number(s); ``measure``: experiment JSON result -> :class:`Measured`; ``why``: the
    known, explained reason (README section) shown when the verdict is ``differs``.
    """

    experiment: str
    paper: str
    where: str
    claim: str
    measure: Callable[[dict], Measured]
    rule: Rule
    why: str = ""


# ====================================================================== experiments
FIG_OF_SETUP = {1: "Fig. 4a", 2: "Fig. 4b", 3: "Fig. 5a", 4: "Fig. 5b"}


def _eq(n: int) -> Experiment:
    return Experiment(f"equilibria-setup{n}", "magnetic", f"Table 2, {FIG_OF_SETUP[n]}",
                      ("equilibria", "--setup", str(n)), accepts_out=False, tags=("equilibria",))


EXPERIMENTS: list[Experiment] = [
    *[_eq(n) for n in (1, 2, 3, 4)],
    Experiment("kick-sweep", "magnetic", "Fig. 7", ("experiment", "kick-sweep"),
               quick=("--voltages", "0", "20", "30", "100", "--n-starts", "1",
                      "--no-continuation")),
    Experiment("kick-mismatch", "magnetic", "Fig. 8", ("experiment", "kick-mismatch"),
               quick=("--applied", "40", "60", "--n-starts", "1")),
    Experiment("sigma-sweep", "magnetic", "Figs. 9, 10", ("experiment", "sigma-sweep"),
               quick=("--n-sigma", "1", "2", "10", "20", "--n-starts", "1",
                      "--t-guesses-ms", "8", "--no-continuation")),
    Experiment("sphere-pull-in", "sphere", "Fig. 4", ("sphere", "pull-in"),
               quick=("--voltages", "30", "40", "50", "60", "70")),
    Experiment("sphere-kick", "sphere", "Figs. 5, 6a", ("sphere", "kick")),
    Experiment("sphere-kick-alpha20", "sphere", "Fig. 6b", ("sphere", "kick"),
               full=("--alpha", "-20")),
    Experiment("sphere-optimise-pulses", "sphere", "Section 4.1 (genetic algorithm)",
               ("sphere", "optimise-pulses"), full=("--quiet",),
               quick=("--quiet", "--maxiter", "1", "--popsize", "2")),
    Experiment("sphere-offsets", "sphere", "Figs. 7, 8", ("sphere", "offsets"),
               full=("--quiet", "--n-points", "5"), quick=("--quiet",)),
    Experiment("sphere-width-curve", "sphere", "Fig. 10", ("sphere", "width-curve"),
               full=("--quiet",), quick=("--quiet", "--voltages", "40", "60", "80")),
    Experiment("sphere-primitives", "sphere", "eq. (52) table (figure only)",
               ("sphere", "primitives"), full=("--quiet",), quick=("--quiet", "--n-points", "3")),
    Experiment("sphere-setpoint", "sphere", "Figs. 13, 14", ("experiment", "sphere-setpoint"),
               full=("--quiet",), quick=("--quiet", "--duration", "1.5", "--prelearn", "5")),
    Experiment("sphere-tracking", "sphere", "Fig. 15", ("experiment", "sphere-tracking"),
               full=("--quiet",), quick=("--quiet", "--duration", "15")),
]


# ====================================================================== formatting
def _pct(frac: float | None, digits: int = 0) -> str:
    """Signed fraction as a percentage, e.g. -0.693 -> '−69 %'."""
    return "–" if frac is None else f"{frac * 100:+.{digits}f} %".replace("-", "−")


def _signed(x: float, fmt: str = "{:+.2f}") -> str:
    """A signed number with a typographic minus, e.g. -0.5 -> '−0.50'; -0.001 -> '0.00'."""
    s = fmt.format(x)
    return s.lstrip("+-") if float(s) == 0 else s.replace("-", "−")


def _mm(z_m: float) -> str:
    return f"{z_m * 1e3:.3f}"


def _span(vals: Sequence[float], fmt: str = "{:.2g}") -> str:
    """'a–b' of the smallest and largest value (one value: 'a')."""
    lo, hi = min(vals), max(vals)
    return fmt.format(lo) if lo == hi else f"{fmt.format(lo)}–{fmt.format(hi)}"


# ====================================================================== magnetic claims
def design_deviation(result: dict, design_mm: Sequence[float]) -> Measured:
    """Largest distance (µm) of a design height (mm) to the nearest stable equilibrium."""
    stable = result["stable_m"]
    dev = max(min(abs(z - d * 1e-3) for z in stable) for d in design_mm) * 1e6
    return Measured(dev, f"stable at {', '.join(_mm(z) for z in stable)} mm: "
                         f"largest deviation {dev:.1f} µm")


def stable_count(result: dict) -> Measured:
    """Number of stable equilibria and their heights."""
    stable = result["stable_m"]
    return Measured(len(stable), f"{len(stable)} stable ({', '.join(_mm(z) for z in stable)} mm)")


def setup2_extra(result: dict) -> Measured:
    """Setup 2: exactly one stable point besides 2.5 and 5 mm, and it lies above 7 mm."""
    extra = [z for z in result["stable_m"] if min(abs(z - 2.5e-3), abs(z - 5e-3)) > 0.5e-3]
    ok = len(extra) == 1 and extra[0] > 7e-3
    return Measured(ok, f"besides the design heights: {', '.join(_mm(z) for z in extra) or 'none'} mm")


def _target(result: dict, z_m: float) -> dict:
    """The kick-sweep target entry nearest to ``z_m`` (m)."""
    return min(result["targets"], key=lambda t: abs(t["target_m"] - z_m))


def _kicked_ok(target: dict) -> list[dict]:
    return [r for r in target["runs"] if r["kick_voltage_v"] > 0 and r["success"]]


def _ref_run(target: dict) -> dict | None:
    ref = [r for r in target["runs"] if r["kick_voltage_v"] == 0]
    return ref[0] if ref and ref[0]["success"] else None


def _best_text(target: dict) -> str:
    s = target["summary"]
    if s["int_iTi_change_best"] is None:
        return "no kicked run caught"
    return f"best {_pct(s['int_iTi_change_best'])} at {s['best_int_iTi_voltage_v']:g} V"


def full_kick_saving(result: dict, z_m: float, volts: float = 100.0) -> Measured:
    """Executed ∫iᵀi dt change no kick -> ``volts`` V kick, rest -> ``z_m`` (fraction)."""
    tg = _target(result, z_m)
    ref = _ref_run(tg)
    if ref is None:
        return Measured(None, "the no-kick reference run failed", impossible=True)
    full = next((r for r in tg["runs"] if r["kick_voltage_v"] == volts), None)
    if full is None:
        return Measured(None, f"no {volts:g} V run in this profile; {_best_text(tg)}")
    if not full["success"]:
        why = full["plan_status"] if not full["plan_success"] else "run failed"
        return Measured(None, f"{volts:g} V not caught ({why}); {_best_text(tg)}",
                        impossible=True)
    change = full["int_iTi_A2s"] / ref["int_iTi_A2s"] - 1.0
    return Measured(change, f"{_pct(change)} at {volts:g} V; {_best_text(tg)}")


def time_saving(result: dict, z_m: float) -> Measured:
    """Largest reduction of the transition time (T_kick + T_f) by a caught kick (fraction)."""
    tg = _target(result, z_m)
    ref, kicked = _ref_run(tg), _kicked_ok(tg)
    if ref is None or not kicked:
        return Measured(None, "no caught kick to compare with", impossible=True)
    best = min(kicked, key=lambda r: r["transition_time_s"])
    change = best["transition_time_s"] / ref["transition_time_s"] - 1.0
    return Measured(change, f"up to {_pct(change)} (at {best['kick_voltage_v']:g} V: "
                            f"{best['transition_time_s'] * 1e3:.1f} against "
                            f"{ref['transition_time_s'] * 1e3:.1f} ms)")


def stronger_kick_costs_more(result: dict) -> Measured:
    """Some caught kick stronger than the cheapest one costs more ∫iᵀi dt (either target)."""
    found, compared = [], False
    for tg in result["targets"]:
        kicked = _kicked_ok(tg)
        if len(kicked) < 2:
            continue
        compared = True
        best = min(kicked, key=lambda r: r["int_iTi_A2s"])
        worse = [r for r in kicked if r["kick_voltage_v"] > best["kick_voltage_v"]]
        found += [f"to {_mm(tg['target_m'])} mm: {r['kick_voltage_v']:g} V costs "
                  f"{r['int_iTi_A2s']:.2g} A²s against {best['int_iTi_A2s']:.2g} at "
                  f"{best['kick_voltage_v']:g} V" for r in worse[:1]]
    if not compared:
        return Measured(None, "fewer than two caught kicks per target")
    return Measured(bool(found), "; ".join(found) or "∫iᵀi falls with every stronger caught kick")


def _mismatch_others(result: dict) -> list[dict]:
    return [r for r in result["runs"] if r["applied_voltage_v"] != result["planned_voltage_v"]]


def _mismatch_failed(result: dict) -> Measured | None:
    if not result["plan"]["plan_success"]:
        return Measured(None, f"the {result['planned_voltage_v']:g} V plan failed "
                              f"({result['plan']['plan_status']})", impossible=True)
    if not _mismatch_others(result):
        return Measured(None, "no voltage other than the planned one was applied")
    return None


def mismatch_converges(result: dict) -> Measured:
    """Every wrong kick voltage settles on the goal (final error within the settle tolerance)."""
    bad = _mismatch_failed(result)
    if bad:
        return bad
    runs = _mismatch_others(result)
    volts = ", ".join(f"{r['applied_voltage_v']:g}" for r in runs)
    fin = [r["final_error_m"] * 1e6 for r in runs if r["final_error_m"] is not None]
    text = (f"{volts} V against the {result['planned_voltage_v']:g} V plan: converged "
            f"{sum(r['converged'] for r in runs)} of {len(runs)}"
            + (f", final errors {_span(fin)} µm" if fin else ""))
    return Measured(all(r["converged"] for r in runs), text)


def mismatch_within_tf(result: dict) -> Measured:
    """Every wrong kick voltage is compensated by the end of the planned T_f."""
    bad = _mismatch_failed(result)
    if bad:
        return bad
    runs = _mismatch_others(result)
    tol_um = result["settle_tol_m"] * 1e6
    e_tf = [r["track_error_at_T_f_m"] * 1e6 for r in runs]
    t_in = [r["t_within_tol_s"] * 1e3 for r in runs if r["t_within_tol_s"] is not None]
    text = (f"|e(T_f)| {_span(e_tf, '{:.0f}')} µm at T_f = {result['plan']['T_f_s'] * 1e3:.1f} ms"
            + (f"; within {tol_um:g} µm after {_span(t_in, '{:.0f}')} ms" if t_in else ""))
    return Measured(all(r["converged_by_T_f"] for r in runs), text)


def _ratios(result: dict) -> dict[int, float]:
    return {int(s): r for s, r in result["cost_ratio_to_polynomial"].items()}


def _ratio_text(ratios: dict[int, float], keys) -> str:
    return ", ".join(f"s = {s}: {_pct(ratios[s] - 1)}" for s in keys)


def _sigma_missing(result: dict, wanted: Sequence[int], what: str) -> Measured | None:
    """Not measured (not in the profile) or impossible (a plan failed) for the ``wanted`` s."""
    if not wanted:
        return Measured(None, f"no {what} in this profile (s = {result['n_sigmas']})")
    ratios = _ratios(result)
    failed = [s for s in wanted if s not in ratios]
    if failed:
        poly = result["polynomial"] and result["polynomial"]["cost"] is not None
        return Measured(None, f"no tour cost for s = {failed}" + ("" if poly else
                              " (polynomial plans failed)"), impossible=True)
    return None


def s1_costs_more(result: dict) -> Measured:
    """J(s = 1) / J(polynomial) of the tour."""
    bad = _sigma_missing(result, [s for s in result["n_sigmas"] if s == 1], "s = 1")
    if bad:
        return bad
    r = _ratios(result)[1]
    return Measured(r, f"J(s = 1) / J_poly = {r:.4f} ({_pct(r - 1, 1)})")


def s_above_1_cost_less(result: dict) -> Measured:
    """Largest J(s) / J(polynomial) over s > 1."""
    wanted = [s for s in result["n_sigmas"] if s > 1]
    bad = _sigma_missing(result, wanted, "s > 1")
    if bad:
        return bad
    ratios = _ratios(result)
    return Measured(max(ratios[s] for s in wanted), "against the polynomial: "
                    + _ratio_text(ratios, wanted))


def cost_turns_above_10(result: dict) -> Measured:
    """Whether J(s) rises somewhere between consecutive s >= 10 (no further monotone fall)."""
    wanted = sorted(s for s in result["n_sigmas"] if s >= 10)
    bad = _sigma_missing(result, wanted if len(wanted) >= 2 else [], "two values s >= 10")
    if bad:
        return bad
    ratios = _ratios(result)
    rises = any(ratios[b] > ratios[a] for a, b in zip(wanted, wanted[1:]))
    return Measured(rises, _ratio_text(ratios, wanted) + ("" if rises else ": still falling"))


def s20_cheapest_of_fig10(result: dict) -> Measured:
    """Fig. 10's three trajectories: s = 20 below both s = 2 and the polynomial."""
    wanted = [2, 20] if {2, 20} <= set(result["n_sigmas"]) else []
    bad = _sigma_missing(result, wanted, "s = 2 and s = 20")
    if bad:
        return bad
    r = _ratios(result)
    return Measured(r[20] < min(r[2], 1.0), f"J / J_poly: s = 2 {r[2]:.3f}, s = 20 {r[20]:.3f}")


# ====================================================================== sphere claims
def pull_in(result: dict) -> Measured:
    """Bisected pull-in voltage (V) with the sphere on the beams."""
    lo, hi = result["pull_in_bracket_v"]
    return Measured(result["pull_in_v"], f"{lo:.1f}–{hi:.1f} V")


def pull_in_alone_lower(result: dict) -> Measured:
    """Whether the beams alone pull in at a lower voltage than with the sphere."""
    alone, with_sphere = result["pull_in_alone_v"], result["pull_in_v"]
    if alone is None:
        return Measured(None, "beams-alone threshold not computed")
    return Measured(alone < with_sphere, f"beams alone {alone:.1f} V, with the sphere "
                                         f"{with_sphere:.1f} V")


def kick_direction_error(result: dict) -> Measured:
    """|direction error| (deg) of the normal's change against the action's −45° line."""
    err = result["direction_error_deg"]
    return Measured(abs(err), f"{_signed(err)}° off the −45° line (Ψ = {result['width_deg']:.3f}°)")


def kick_width(result: dict) -> Measured:
    """Rotation width Ψ (deg), with the final α, β."""
    a, b, _ = result["psi1_deg"]
    k = result["kick"]
    return Measured(result["width_deg"], f"Ψ = {result['width_deg']:.3f}°, α = {a:.3f}°, "
                                         f"β = {b:.3f}°",
                    note=f"pulses {k['width_low'] * 1e3:g}/{k['width_high'] * 1e3:g} ms, delay "
                         f"{k['delay'] * 1e3:g} ms (the paper's optimised widths are not given)")


def kick_settle(result: dict) -> Measured:
    """Settle time (ms) of the mirror normal (< 5 deg/s)."""
    if result["settle_ms"] is None:
        return Measured(None, f"still moving after {result['window_ms']:g} ms", impossible=True)
    return Measured(result["settle_ms"], f"{result['settle_ms']:.0f} ms (normal < 5°/s)")


def optimised_width(result: dict) -> Measured:
    """Best rotation width (deg) of the pulse optimisation."""
    return Measured(result["width_deg"],
                    f"Ψ = {result['width_deg']:.3f}° (widths {result['width_low_ms']:.2f}/"
                    f"{result['width_high_ms']:.2f} ms, delay {result['delay_ms']:.2f} ms; "
                    f"2/2/0 ms start {result['start_width_deg']:.3f}°)",
                    note=f"differential evolution, {result['nfev']} evaluations, seed "
                         f"{result['seed']}")


def symmetry_error(result: dict) -> Measured:
    """Relative error of the Fig. 7 mapping against direct simulation (fraction of |dn|)."""
    s = result["symmetry"]
    if not s:
        return Measured(None, "symmetry check not run")
    return Measured(s["relative"], f"mapped against simulated: {100 * s['relative']:.3f} % of "
                                   f"|dn| ({len(s['cases'])} cases)")


ALPHA20_NORMAL = (0.0, math.sin(math.radians(20.0)))   # n of alpha = -20 deg (sphere kick)


def _reduction(e: dict) -> float:
    return 1.0 - abs(e["perp"]) / abs(e["perp0"]) if e["perp0"] else 0.0


def offset_at_alpha20(result: dict) -> Measured:
    """Fraction by which the best offset reduces the sideways error at alpha = −20°."""
    pts = [e for e in result["points"] if "perp0" in e]
    hits = [e for e in pts if math.dist(e["n0"], ALPHA20_NORMAL) < 1e-3]
    if not hits:
        return Measured(None, "the grid has no point at α = −20°")
    e, top = hits[0], max(pts, key=_reduction)
    return Measured(_reduction(e), f"α = −20°: best v_off {e['v_off']:g} V (scan "
                                   f"{'/'.join(f'{v:g}' for v in result['scan_v'])} V) cuts the "
                                   f"sideways error by {100 * _reduction(e):.1f} %; best on the grid "
                                   f"{100 * _reduction(top):.1f} % ({top['v_off']:g} V)")


def _along(result: dict, alpha: str) -> list[tuple[float, float]]:
    return [(c["voltage_v"], c["along_deg"]) for c in result["curves"][alpha]]


def width_grows_with_voltage(result: dict) -> Measured:
    """Whether the rotation along the kick grows with V3 = V4 at alpha = 0."""
    curve = _along(result, "0")
    grows = all(b[1] > a[1] for a, b in zip(curve, curve[1:]))
    return Measured(grows, "α = 0°: " + " / ".join(_signed(w, "{:.2f}") for _, w in curve) + "° at "
                           + "/".join(f"{v:g}" for v, _ in curve) + " V")


def width_ratio_over_alpha(result: dict) -> Measured:
    """Width at the largest alpha over the width at alpha = 0, at the highest voltage."""
    alphas = sorted(result["curves"], key=float)
    ends = [_along(result, a)[-1] for a in alphas]
    ratio = ends[-1][1] / ends[0][1]
    return Measured(ratio, f"at {ends[0][0]:g} V: " + " / ".join(_signed(w, "{:.2f}") for _, w in ends)
                           + f"° at α = {'/'.join(alphas)}° ({_pct(ratio - 1)})")


# ====================================================================== claims
README_EQ = "README 'The model and the paper'"
README_SIM = "README 'The paper's simulation study (Section 3.2)'"
README_SPHERE = "README 'The sphere micromirror and the paper'"
WHY_SETUP1 = (f"{README_EQ}: Setup 1's upper well has a force slope of only −0.18 N/m, so 1 µN "
              "of force difference against the paper's FEM moves it by 6 µm")
WHY_EXTRA = f"{README_EQ}: each of Setups 2–4 has one more stable point above its top ring"
WHY_KICK = (f"{README_SIM}: Table 3's piezo launches hard in this model (≈ 19.2 V clears the "
            "first saddle), so stronger kicks must be braked and cannot be caught within 85 mA")
WHY_TF = (f"{README_SIM}: the outer loop's poles (−150 … −200 s⁻¹) need 20–30 ms to remove an "
          "error, so errors at T_f persist into the settle phase")
WHY_SIGMA = (f"{README_SIM}: IPOPT has many local minima (multi-start finds lower ones, no "
             "oscillation over s); the weights w1, w2 are ours")
WHY_PULL = (f"{README_SPHERE}: the sphere's weight lowers the beams' rear end by 2.2 µm (gap "
            "6.3 µm instead of 8.5 µm) and the beams stay clear of the ground plate")
WHY_UNTUNED = (f"{README_SPHERE}, first table: reported as measured, no parameter is tuned to "
               "the paper's angles and times")
WHY_OFFSET = (f"{README_SPHERE}: with 35 V already above this model's pull-in the offset "
              "changes the sideways error by under 3 %")
WHY_CREEP = (f"{README_SPHERE}: no static friction, a tilted sphere creeps back (≈ 1.5°/s at "
             "20°), so the widths fall faster with α")
QUICK_SIGMA = (f"{README_SIM}: IPOPT has many local minima; a single planner start "
               "(--quick) can miss the lower ones")


def _heights(n: int, design: Sequence[float], where: str, why: str = "") -> Claim:
    return Claim(f"equilibria-setup{n}", "magnetic", where,
                 f"Setup {n}: stable equilibria at the design heights "
                 f"{', '.join(f'{d:g}' for d in design)} mm",
                 lambda r: design_deviation(r, design), at_most(10.0, "µm"), why)


def _count(n: int, expected: int, where: str, claim: str, why: str = "") -> Claim:
    return Claim(f"equilibria-setup{n}", "magnetic", where, claim, stable_count,
                 Rule(lambda v: v == expected, f"= {expected}"), why)


# ====================================================================== sphere control claims
WHY_TRACKING = ("README 'Sphere action control': the model's kicks shrink to ~0.02° at 35° tilt "
                "(Fig. 10 row), so neither controller can follow eq. (64) far from the centre")


def _row(r: dict, label: str, phi: float, mis: float) -> dict | None:
    return next((x for x in r["rows"] if x["label"] == label and x["phi_min_deg"] == phi
                 and x["mismatch_deg"] == mis), None)


def _never_rests(r: dict, label: str, phi: float, mis: float) -> Measured:
    x = _row(r, label, phi, mis)
    if x is None:
        return Measured(None, f"no {label} run at Φ_min {phi:g}°, {mis:g}°")
    tail = ", ".join(f"{e:.3f}" for e in x["errors_deg"][-4:])
    return Measured(x["converged_after"] is None, f"{x['kicks']} kicks in {r['duration_s']:g} s, "
                    f"{'never at rest' if x['converged_after'] is None else 'at rest'}; last Φ {tail}°")


def _rest_kicks(r: dict, label: str, phi: float, mis: float) -> Measured:
    x = _row(r, label, phi, mis)
    if x is None or x["converged_after"] is None:
        return Measured(None, "never came to rest", impossible=x is not None)
    return Measured(x["converged_after"], f"at rest after {x['converged_after']} kicks, "
                    f"Φ = {x['errors_deg'][-1]:.3f}°")


def _fewer(r: dict, phi: float, mis: float) -> Measured:
    e, p = _row(r, "extended", phi, mis), _row(r, "pre-learned", phi, mis)
    if e is None or p is None or e["converged_after"] is None or p["converged_after"] is None:
        return Measured(None, "a run did not come to rest", impossible=True)
    return Measured(p["converged_after"] <= e["converged_after"],
                    f"pre-learned {p['converged_after']}, extended {e['converged_after']} kicks")


def _alike(r: dict, phi: float, mis: float) -> Measured:
    xs = [_row(r, k, phi, mis) for k in ("basic", "extended", "pre-learned")]
    if any(x is None for x in xs):
        return Measured(None, f"no runs at Φ_min {phi:g}°")
    fin = [x["final_phi_deg"] for x in xs]
    text = "final Φ " + " / ".join(f"{f:.3f}" for f in fin) + "° (basic / extended / pre-learned)"
    return Measured(max(fin) - min(fin), text + f"; spread {max(fin) - min(fin):.3f}°")


def _adapt(r: dict) -> Measured:
    e0, e12 = _row(r, "extended", 0.05, 0.0), _row(r, "extended", 0.05, 12.0)
    if e0 is None or e12 is None or e12["converged_after"] is None or e0["converged_after"] is None:
        return Measured(None, "an extended run did not come to rest", impossible=True)
    return Measured(e12["converged_after"] - e0["converged_after"],
                    f"{e12['converged_after']} kicks with the 12° error, {e0['converged_after']} "
                    f"without; final Φ {e12['errors_deg'][-1]:.3f}°")


CLAIMS: list[Claim] = [
    _heights(1, (2.5, 5.0), "Table 2, Fig. 4a", WHY_SETUP1),
    _count(1, 2, "Fig. 4a", "Setup 1: two ring magnets give two stable equilibria"),
    _heights(2, (2.5, 5.0), "Table 2, Fig. 4b"),
    Claim("equilibria-setup2", "magnetic", "Fig. 4b",
          "Setup 2: one more, unintended stable equilibrium above 7 mm", setup2_extra,
          holds("exactly one extra stable point, above 7 mm")),
    _heights(3, (2.5, 5.0, 7.5), "Table 2, Fig. 5a"),
    _count(3, 3, "Fig. 5a", "Setup 3: three stable equilibria from four ring magnets", WHY_EXTRA),
    _heights(4, (2.5, 5.0, 7.5, 10.0), "Table 2, Fig. 5b"),
    _count(4, 4, "Fig. 5b", "Setup 4: four stable equilibria from five ring magnets", WHY_EXTRA),
    Claim("kick-sweep", "magnetic", "Fig. 7a, Section 3.2",
          "rest → 2.5 mm: a full (100 V) kick lowers ∫iᵀi dt by 87 % against no kick",
          lambda r: full_kick_saving(r, 2.5e-3), near(-0.87, 0.05, "%", 100), WHY_KICK),
    Claim("kick-sweep", "magnetic", "Fig. 7b, Section 3.2",
          "rest → 5 mm: a full (100 V) kick lowers ∫iᵀi dt by 82 % against no kick",
          lambda r: full_kick_saving(r, 5e-3), near(-0.82, 0.05, "%", 100), WHY_KICK),
    Claim("kick-sweep", "magnetic", "Fig. 7a, Section 3.2",
          "rest → 2.5 mm: the kick shortens the transition time by up to 32 %",
          lambda r: time_saving(r, 2.5e-3), near(-0.32, 0.05, "%", 100), WHY_KICK),
    Claim("kick-sweep", "magnetic", "Fig. 7b, Section 3.2",
          "rest → 5 mm: the kick shortens the transition time by up to 11 %",
          lambda r: time_saving(r, 5e-3), near(-0.11, 0.05, "%", 100), WHY_KICK),
    Claim("kick-sweep", "magnetic", "Fig. 7b",
          "a second current peak brakes the mass: stronger kicks may cost more current",
          stronger_kick_costs_more, holds("a caught kick above the cheapest costs more")),
    Claim("kick-mismatch", "magnetic", "Fig. 8",
          "higher and lower kick voltages fired on a 50 V plan (to 5 mm): the motion "
          "converges asymptotically to the planned one",
          mismatch_converges, holds("every wrong voltage settles within the settle tolerance")),
    Claim("kick-mismatch", "magnetic", "Fig. 8, Section 3.2",
          "the controller compensates the wrong kick within the transition time",
          mismatch_within_tf, holds("|e(T_f)| within the settle tolerance for every wrong "
                                    "voltage"), WHY_TF),
    Claim("sigma-sweep", "magnetic", "Fig. 9", "s = 1 costs more than the polynomial",
          s1_costs_more, Rule(lambda v: v > 1.0, "J(s = 1) / J_poly > 1")),
    Claim("sigma-sweep", "magnetic", "Fig. 9",
          "every s > 1 costs less than the polynomial (fast decrease)", s_above_1_cost_less,
          Rule(lambda v: v < 1.0, "J(s) / J_poly < 1 for every s > 1"), QUICK_SIGMA),
    Claim("sigma-sweep", "magnetic", "Fig. 9",
          "above 10 parameters the cost oscillates and rises slightly", cost_turns_above_10,
          holds("J rises between some consecutive s ≥ 10"), WHY_SIGMA),
    Claim("sigma-sweep", "magnetic", "Fig. 10",
          "of the polynomial, s = 2 and s = 20, s = 20 has the lowest cost", s20_cheapest_of_fig10,
          holds("J(20) < J(2) and J(20) < J_poly"), QUICK_SIGMA),
    Claim("sphere-pull-in", "sphere", "Fig. 4",
          "5 ms pulses on all beams: the pull-in (kick) sets in between 40 and 45 V", pull_in,
          between(40.0, 45.0, "V"), WHY_PULL),
    Claim("sphere-pull-in", "sphere", "Section 4.1",
          "without the sphere the pull-in voltage changes: lower forces move the beams "
          "(a lower voltage)", pull_in_alone_lower, holds("beams alone pull in below the "
                                                          "voltage with the sphere"), WHY_PULL),
    Claim("sphere-kick", "sphere", "Fig. 6a",
          "from zero rotation the kick turns the normal along the −45° line", kick_direction_error,
          at_most(1.0, "°")),
    Claim("sphere-kick", "sphere", "Figs. 5, 6a",
          "35/35/80/80 V kick from zero rotation: α = β = 0.39°, Ψ = 0.54° diagonal", kick_width,
          near(0.54, 0.05, "°"), WHY_UNTUNED),
    Claim("sphere-kick", "sphere", "Fig. 5", "the sphere settles after ≈ 50 ms", kick_settle,
          near(50.0, 10.0, "ms"), WHY_UNTUNED),
    Claim("sphere-kick-alpha20", "sphere", "Fig. 6b",
          "the same kick from α = −20° adds motion perpendicular to the −45° line",
          kick_direction_error, at_least(5.0, "°")),
    Claim("sphere-optimise-pulses", "sphere", "Section 4.1, Fig. 5",
          "the genetic algorithm over widths and delay reaches Ψ = 0.54°", optimised_width,
          near(0.54, 0.05, "°"), WHY_UNTUNED),
    Claim("sphere-offsets", "sphere", "Fig. 7",
          "mirrored and turned states give the same motion (symmetry)", symmetry_error,
          at_most(0.01, "%", 100)),
    Claim("sphere-offsets", "sphere", "Fig. 8",
          "at α = −20° an offset of 5.5–6.2 V on beam 1 reduces the direction error",
          offset_at_alpha20, at_least(0.5, "% cut of the sideways error", 100), WHY_OFFSET),
    Claim("sphere-width-curve", "sphere", "Fig. 10",
          "lower V3 = V4 give smaller rotation widths (α = 0)", width_grows_with_voltage,
          holds("width grows with every voltage step")),
    Claim("sphere-width-curve", "sphere", "Fig. 10",
          "the rotation width decreases slightly with the initial rotation α = 0, 20, 35°",
          width_ratio_over_alpha, between(0.7, 1.0, "× the α = 0 width"), WHY_CREEP),
    Claim("sphere-setpoint", "sphere", "Fig. 13a, b",
          "at Φ_min = 0.05° the basic controller oscillates (never comes to rest)",
          lambda r: _never_rests(r, "basic", 0.05, 0.0), holds("the basic run never rests")),
    Claim("sphere-setpoint", "sphere", "Fig. 13a, b",
          "the extended controller reaches high accuracy in a few kicks",
          lambda r: _rest_kicks(r, "extended", 0.05, 0.0), at_most(6, "kicks")),
    Claim("sphere-setpoint", "sphere", "Fig. 13a, b",
          "pre-learned, it needs no more kicks than from its initial parameters",
          lambda r: _fewer(r, 0.05, 0.0), holds("pre-learned kicks ≤ extended kicks")),
    Claim("sphere-setpoint", "sphere", "Fig. 13c, d",
          "at Φ_min = 0.25° all controllers end alike (steady-state errors, no oscillation)",
          lambda r: _alike(r, 0.25, 0.0), at_most(0.25, "°")),
    Claim("sphere-setpoint", "sphere", "Fig. 14",
          "with a 12° kick-direction error the basic controller oscillates",
          lambda r: _never_rests(r, "basic", 0.05, 12.0), holds("the basic run never rests")),
    Claim("sphere-setpoint", "sphere", "Fig. 14",
          "the extended controllers adapt to the 12° error and need a similar number of kicks",
          lambda r: _adapt(r), at_most(3, "kicks more than without the error")),
    Claim("sphere-tracking", "sphere", "Fig. 15",
          "under a 33° mismatch the extended controller tracks eq. (64) with about a fifth "
          "of the basic controller's squared error (ratio ≈ 5)",
          lambda r: Measured(r["mse_ratio"], f"best basic / extended {r['mse_ratio']:.2f} "
                             f"(from {r['skip_s']:g} s on: {r['mse_ratio_after']:.2f})"),
          between(3.0, 8.0), WHY_TRACKING),
]
