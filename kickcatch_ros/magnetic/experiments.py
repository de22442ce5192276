"""Section 3.2 simulation study of the magnetic actuator (Figs. 7-10), in-process, no rclpy.

Every experiment plans with :func:`~kickcatch_ros.magnetic.planner.plan` (CasADi/IPOPT)
and runs the plan through :class:`~kickcatch_ros.magnetic.plant.MagneticPlant` and
:class:`~kickcatch_ros.magnetic.controller.MagneticController` sample by sample with
:func:`~kickcatch_ros.magnetic.closed_loop.run_transition`: the same core the ROS graph
runs, without the middleware. It returns a JSON-ready dict (SI units; ``None`` where a
number does not exist, e.g. a failed plan) and writes PNG plots into ``out_dir``.

* :func:`kick_sweep` (Fig. 7): rest -> target with a fixed kick per voltage (0 V = no kick,
  lifted by the coils alone).
* :func:`kick_mismatch` (Fig. 8): one plan for one kick voltage, other voltages applied.
* :func:`sigma_sweep` (Figs. 9, 10): cost of the all-transitions tour over the number of
  sigma parameters s, against the time-optimised polynomial.

Settings are those of the ROS graph: plant from ``params/plant_simulator.yaml`` (sensor
noise, 2 % kick scatter, seed 1), controller from ``params/magnetic_controller.yaml``,
planner weights and limits from ``params/trajectory_planner.yaml`` (``max_wall_s``
capped at :data:`MAX_WALL_S`). Every executed run uses a fresh plant and controller with
that seed, so each run is reproducible on its own and independent of the others; with
kick scatter on, every run therefore draws the same scatter factor (reported as
``effective_kick_voltage_v``).

Local minima. The planner's NLP has many (module doc of the planner): e.g. a 50 V kick
to 5.07 mm ends at T_f = 8 or 46 ms depending on the start. Each plan here is therefore
the best of the planner's cold starts (``n_starts``), of single IPOPT runs from the
T_f guesses ``t_guesses`` (sigma = 0), and, with ``continuation``, of runs started from
the neighbouring solutions (adjacent kick voltages, adjacent s). ``plan_source`` says
which start won. Failed plans are reported with the planner's status.

Figures of merit: ``T_f_s`` planned tracking time (after T_kick = 1 ms for a kick);
``transition_time_s`` = T_kick + T_f; ``planned_int_iTi_A2s`` int i^T i dt of the plan's
currents; ``int_iTi_A2s`` the executed one (true coil currents over the whole run: kick,
tracking, settling, hold); ``final_error_m`` |z - z_goal| at the end of the hold after
the coils switched off; ``settle_time_s`` from the first sample (kick onset) to the
switch-off. A run succeeds when the plan succeeded, the controller settled (not timed
out), the coils are off and the final error is within ``tolerance_m`` (20 um, the tour's).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from kickcatch_ros.magnetic import planner as pl
from kickcatch_ros.magnetic.closed_loop import TransitionResult, run_transition
from kickcatch_ros.magnetic.controller import ControllerSettings, MagneticController
from kickcatch_ros.magnetic.forces import MagneticForces, load_forces
from kickcatch_ros.magnetic.kick import NO_KICK, Kick
from kickcatch_ros.magnetic.library import resting_positions
from kickcatch_ros.magnetic.params import MagneticActuator, load_actuator
from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings
from kickcatch_ros.settings import PARAMS_DIR, load_params

MAX_WALL_S = 10.0            # s, cap of one IPOPT run (the planner's own default)
T_GUESSES = (4e-3, 8e-3, 16e-3)  # s, extra single-run T_f starts (sigma = 0)
TOLERANCE_M = 20e-6          # m, final error a run must meet (params/tour.yaml)
HOLD_AFTER_S = 0.02          # s, coils off after the switch-off (the tour's dwell)
PRE_ROLL = 10                # samples the controller observes the plant before a move
PAPER = {"fig7_int_iTi_change": {"lower": -0.87, "upper": -0.82},
         "fig7_time_change_best": {"lower": -0.32, "upper": -0.11}}

Label = Any  # "rest" or a height in m


# ============================================================== context
@dataclass
class Context:
    """Actuator, forces and the graph's settings; ``planner_kw`` go to every plan call."""

    setup: str
    act: MagneticActuator
    forces: MagneticForces
    plant_flat: dict
    controller_settings: ControllerSettings
    planner_kw: dict
    stable: list
    progress: Callable[[str], None]

    def plant(self, start: Label = "rest", **overrides) -> MagneticPlant:
        """A fresh plant at ``start`` ('rest' or a stable height) with the graph's settings."""
        flat = dict(self.plant_flat)
        flat.update(overrides)
        flat["initial_state"] = "rest" if start == pl.REST else f"equilibrium{self.index(start)}"
        return MagneticPlant(self.act, self.forces, PlantSettings.from_flat(flat))

    def controller(self, dt: float) -> MagneticController:
        return MagneticController(self.act, self.forces, dt, self.controller_settings)

    def index(self, z: float) -> int:
        """Index of the stable equilibrium nearest to ``z`` (m)."""
        return int(np.argmin([abs(s - float(z)) for s in self.stable]))

    def level(self, z: Label) -> Label:
        """'rest' or the model's stable height nearest to ``z``."""
        return pl.REST if z == pl.REST else float(self.stable[self.index(z)])


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def make_context(setup: str = "setup1", *, n_starts: int = 3, max_wall_s: float | None = None,
                 q_min: int | None = None, plant_overrides: dict | None = None,
                 progress: bool | Callable[[str], None] = True) -> Context:
    """Load the actuator and the ROS graph's parameter files (see module doc)."""
    act = load_actuator(setup)
    forces = load_forces(act)
    flat = load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")
    flat["setup"] = setup
    flat.update(plant_overrides or {})
    ctl = ControllerSettings.from_flat(
        load_params([PARAMS_DIR / "magnetic_controller.yaml"], "magnetic_controller"))
    pp = load_params([PARAMS_DIR / "trajectory_planner.yaml"], "trajectory_planner")
    kw = {"w1": float(pp.get("w1", 1.0)), "max_iter": int(pp.get("max_iter", 300)),
          "n_starts": int(n_starts),
          "max_wall_s": float(max_wall_s if max_wall_s is not None
                              else min(float(pp.get("max_wall_s", MAX_WALL_S)), MAX_WALL_S))}
    if float(pp.get("w2", -1.0)) > 0:
        kw["w2"] = float(pp["w2"])
    if q_min is not None:
        kw["q_min"] = int(q_min)
    stable = list(resting_positions(act, forces)[1:])
    prog = progress if callable(progress) else (_stderr if progress else (lambda _m: None))
    return Context(setup, act, forces, flat, ctl, kw, stable, prog)


# ============================================================== planning
def _guess(T_f: float, n_sigma: int) -> np.ndarray:
    """Condensed start vector [T_f / T_REF, sigma~ = 0 (s), U_p = 0]."""
    return np.r_[T_f / pl.T_REF, np.zeros(n_sigma), 0.0]


def _better(a: pl.PlanResult | None, b: pl.PlanResult | None) -> bool:
    """b is a successful plan with a lower cost than a (or a is missing/failed)."""
    if b is None or not b.success:
        return False
    return a is None or not a.success or b.cost < a.cost - 1e-12


def best_plan(ctx: Context, start: Label, goal: Label, *, kick: Kick = NO_KICK,
              n_sigma: int = 4, nominal: str = "auto", t_guesses: Sequence[float] = T_GUESSES,
              ) -> tuple[pl.PlanResult, str, float]:
    """(best plan, its source, wall s) over the cold starts and the ``t_guesses`` (s).

    ``kick`` a :class:`Kick`. A ValueError of the planner (e.g. a kick below its table)
    becomes a failed PlanResult with status ``refused: ...``.
    """
    t0 = time.perf_counter()
    try:
        kw = dict(ctx.planner_kw, kick=kick, n_sigma=n_sigma, nominal=nominal)
        best, source = pl.plan(ctx.act, ctx.forces, start, goal, **kw), "cold"
    except ValueError as exc:
        fail = pl.PlanResult(False, f"refused: {exc}", None, math.nan, math.nan,
                             kick, 0.0, 0.0, 0, n_sigma=n_sigma)
        return fail, "refused", time.perf_counter() - t0
    for T in t_guesses:
        res = pl.plan(ctx.act, ctx.forces, start, goal, x0=_guess(T, n_sigma), **kw)
        if _better(best, res):
            best, source = res, f"T_f guess {T * 1e3:g} ms"
    return best, source, time.perf_counter() - t0


def _from_neighbour(ctx: Context, start, goal, current: pl.PlanResult, neighbour: pl.PlanResult,
                    *, kick: Kick, n_sigma, nominal="auto"):
    """One IPOPT run from a neighbouring solution; the result if better than ``current``."""
    if not neighbour.success:
        return None
    x0 = (np.asarray(neighbour.x_opt, dtype=float) if neighbour.n_sigma == n_sigma
          and neighbour.x_opt is not None else _guess(neighbour.T_f, n_sigma))
    kw = dict(ctx.planner_kw, kick=kick, n_sigma=n_sigma, nominal=nominal)
    res = pl.plan(ctx.act, ctx.forces, start, goal, x0=x0, **kw)
    return res if _better(current, res) else None


def _continuation(ctx, plans: list, sources: list, labels: list, make_args: Callable) -> None:
    """Forward then backward pass: restart each entry from its neighbour's solution."""
    n = len(plans)
    for order in (range(1, n), range(n - 2, -1, -1)):
        for k in order:
            nb = k - 1 if order.step > 0 else k + 1
            start, goal, kw = make_args(k)
            res = _from_neighbour(ctx, start, goal, plans[k], plans[nb], **kw)
            if res is not None:
                plans[k], sources[k] = res, f"continued from {labels[nb]}"


# ============================================================== execution
def execute(ctx: Context, start: Label, traj, kick: Kick = NO_KICK,
            hold_after: float = HOLD_AFTER_S, plant_overrides: dict | None = None
            ) -> tuple[TransitionResult, MagneticPlant]:
    """Run ``traj`` (and the ``kick``, NO_KICK or ``Kick.volts``) through a fresh plant and
    controller.

    The controller first observes the plant at rest for PRE_ROLL samples (as in the
    graph, where it sees sensor data before the first goal). Result times start at the
    first sample of the move.
    """
    plant = ctx.plant(start, **(plant_overrides or {}))
    ctl = ctx.controller(plant.dt)
    for _ in range(PRE_ROLL):
        m = plant.measure()
        plant.command_coils(ctl.step(m.t, m.position, m.currents).u_coil)
        plant.advance()
    s = ctl.settings
    t_max = s.t_kick + traj.T_f + s.settle_timeout + hold_after + 0.05
    res = run_transition(plant, ctl, traj, kick, t_max=t_max, hold_after=hold_after)
    return res, plant


def _window_energy(res: TransitionResult, t_end: float) -> float:
    """int i^T i dt (A^2 s) of the true currents over [start, start + t_end]."""
    sel = res.t - res.t[0] < t_end - 1e-12
    dt = float(res.t[1] - res.t[0]) if len(res.t) > 1 else 0.0
    return float(np.sum(res.currents[sel] ** 2) * dt)


def _f(x) -> float | None:
    """JSON number or None (NaN, inf, None)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _label(z: Label):
    return z if z == pl.REST else round(float(z), 7)


def _plan_row(res: pl.PlanResult, source: str, wall: float, t_kick: float) -> dict:
    ok = bool(res.success)
    tr = res.trajectory
    return {"plan_success": ok, "plan_status": str(res.status), "plan_source": source,
            "plan_wall_s": round(wall, 2),
            "T_f_s": _f(res.T_f) if ok else None,
            "transition_time_s": _f(res.T_f + t_kick) if ok else None,
            "cost": _f(res.cost) if ok else None,
            "planned_int_iTi_A2s": _f(tr.meta.get("int_iTi_A2s")) if ok else None,
            "planned_max_abs_i_A": _f(np.max(np.abs(tr.i_pred))) if ok else None}


def _exec_row(res: TransitionResult | None, plant: MagneticPlant | None, tolerance: float,
              plan_ok: bool) -> dict:
    if res is None:
        return {"int_iTi_A2s": None, "max_abs_i_A": None, "final_error_m": None,
                "settle_time_s": None, "max_track_error_m": None, "settled": False,
                "coils_off": False, "effective_kick_voltage_v": None, "success": False}
    kick = getattr(plant.kick, "U_p", None) if plant is not None else None
    return {"int_iTi_A2s": _f(res.energy_i2), "max_abs_i_A": _f(res.max_abs_i),
            "final_error_m": _f(res.final_error), "settle_time_s": _f(res.settle_time),
            "max_track_error_m": _f(res.max_track_error), "settled": bool(res.settled),
            "coils_off": bool(res.coils_off), "effective_kick_voltage_v": _f(kick),
            "success": bool(plan_ok and res.settled and res.coils_off
                            and res.final_error <= tolerance)}


def _change(new, ref):
    """Signed relative change new / ref - 1 (None if either is missing)."""
    if new is None or ref is None or ref == 0:
        return None
    return new / ref - 1.0


# ============================================================== plotting
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _colors(n: int):
    plt = _plt()
    return plt.cm.viridis(np.linspace(0.0, 0.9, max(n, 1)))


def _mm_tag(z: float) -> str:
    return f"{z * 1e3:.2f}mm".replace(".", "p")


# ============================================================== Fig. 7
def kick_sweep(ctx: Context, targets: Sequence[float] | None = None,
               voltages: Sequence[float] = (0, 10, 20, 30, 50, 100), *, n_sigma: int = 4,
               t_guesses: Sequence[float] = T_GUESSES, continuation: bool = True,
               tolerance: float = TOLERANCE_M, hold_after: float = HOLD_AFTER_S,
               out_dir: str | Path | None = "out/experiments") -> dict:
    """Fig. 7: rest -> target with a fixed kick per voltage, planned and executed.

    ``targets`` heights in m (default: every stable equilibrium), ``voltages`` V (0 = no
    kick). Returns ``{"experiment": "kick-sweep", "setup", "n_sigma", "voltages_v",
    "tolerance_m", "kick_scatter_rel", "seed", "targets": [{"target_m", "runs": [row per
    voltage: kick_voltage_v, plan_success, plan_status, plan_source, plan_wall_s, T_f_s,
    transition_time_s, cost, planned_int_iTi_A2s, planned_max_abs_i_A, int_iTi_A2s,
    max_abs_i_A, final_error_m, settle_time_s, max_track_error_m, settled, coils_off,
    effective_kick_voltage_v, success], "summary": {...}}], "paper", "plots",
    "continuation_wall_s" (with ``continuation``), "wall_time_s"}``. Summary per target (changes are signed fractions, new / no kick - 1,
    executed unless ``planned_``): reference_voltage_v (the lowest voltage, normally 0),
    full_kick_voltage_v (the highest voltage that succeeded), int_iTi_change_full,
    planned_int_iTi_change_full, time_change_full (transition_time_s), best_int_iTi_voltage_v,
    int_iTi_change_best, time_change_best (most negative over the successful voltages),
    failed_voltages_v.
    """
    t_start = time.perf_counter()
    targets = list(ctx.stable) if not targets else [ctx.level(z) for z in targets]
    volts = sorted(float(v) for v in voltages)
    t_kick = ctx.controller_settings.t_kick
    out = {"experiment": "kick-sweep", "setup": ctx.setup, "n_sigma": int(n_sigma),
           "voltages_v": volts, "tolerance_m": tolerance,
           "kick_scatter_rel": float(ctx.plant_flat["kick.scatter_rel"]),
           "seed": int(ctx.plant_flat["seed"]), "targets": [], "paper": PAPER, "plots": []}
    series = {}
    for z in targets:
        kicks = [NO_KICK if v <= 0 else Kick.volts(v) for v in volts]
        plans, sources, walls = [], [], []
        for v, k in zip(volts, kicks):
            ctx.progress(f"kick-sweep {z * 1e3:.3f} mm: plan {v:g} V")
            p, s, w = best_plan(ctx, pl.REST, z, kick=k, n_sigma=n_sigma, t_guesses=t_guesses)
            plans.append(p), sources.append(s), walls.append(w)
        if continuation and len(volts) > 1:
            ctx.progress(f"kick-sweep {z * 1e3:.3f} mm: continuation over the voltages")
            t_c = time.perf_counter()
            refused = [s == "refused" for s in sources]
            idx = [k for k in range(len(volts)) if not refused[k]]
            sub_p, sub_s = [plans[k] for k in idx], [sources[k] for k in idx]
            _continuation(ctx, sub_p, sub_s, [f"{volts[k]:g} V" for k in idx],
                          lambda j: (pl.REST, z, {"kick": kicks[idx[j]], "n_sigma": n_sigma}))
            for j, k in enumerate(idx):
                plans[k], sources[k] = sub_p[j], sub_s[j]
            out.setdefault("continuation_wall_s", 0.0)
            out["continuation_wall_s"] += round(time.perf_counter() - t_c, 2)
        rows, runs = [], []
        for v, k, p, s, w in zip(volts, kicks, plans, sources, walls):
            res = plant = None
            if p.success:
                ctx.progress(f"kick-sweep {z * 1e3:.3f} mm: run {v:g} V")
                res, plant = execute(ctx, pl.REST, p.trajectory, k, hold_after)
            row = {"kick_voltage_v": v, **_plan_row(p, s, w, t_kick if k.is_volts else 0.0),
                   **_exec_row(res, plant, tolerance, p.success)}
            rows.append(row)
            runs.append((v, p, res))
        out["targets"].append({"target_m": _label(z), "runs": rows,
                               "summary": _sweep_summary(rows)})
        series[z] = runs
    if out_dir is not None:
        out["plots"] = _plot_kick_sweep(series, Path(out_dir))
    out["wall_time_s"] = round(time.perf_counter() - t_start, 1)
    return out


def _sweep_summary(rows: list[dict]) -> dict:
    ref = rows[0]
    ok = [r for r in rows if r["success"]]
    s = {"reference_voltage_v": ref["kick_voltage_v"],
         "failed_voltages_v": [r["kick_voltage_v"] for r in rows if not r["success"]],
         "full_kick_voltage_v": None, "int_iTi_change_full": None,
         "planned_int_iTi_change_full": None, "time_change_full": None,
         "best_int_iTi_voltage_v": None, "int_iTi_change_best": None, "time_change_best": None}
    if not ref["success"]:
        return s
    kicked = [r for r in ok if r is not ref]
    if not kicked:
        return s
    full = kicked[-1]
    s.update(full_kick_voltage_v=full["kick_voltage_v"],
             int_iTi_change_full=_change(full["int_iTi_A2s"], ref["int_iTi_A2s"]),
             planned_int_iTi_change_full=_change(full["planned_int_iTi_A2s"],
                                                 ref["planned_int_iTi_A2s"]),
             time_change_full=_change(full["transition_time_s"], ref["transition_time_s"]))
    best = min(kicked, key=lambda r: r["int_iTi_A2s"])
    s.update(best_int_iTi_voltage_v=best["kick_voltage_v"],
             int_iTi_change_best=_change(best["int_iTi_A2s"], ref["int_iTi_A2s"]),
             time_change_best=min(_change(r["transition_time_s"], ref["transition_time_s"])
                                  for r in kicked))
    return s


def _plot_kick_sweep(series: dict, out: Path) -> list[str]:
    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for z, runs in series.items():
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for (v, p, res), c in zip(runs, _colors(len(runs))):
            if res is None:
                continue
            t = (res.t - res.t[0]) * 1e3
            lab = "no kick" if v <= 0 else f"{v:g} V"
            ax1.plot(t, res.z_true * 1e3, color=c, lw=1.0, label=lab)
            ax2.plot(t, np.sum(res.currents ** 2, axis=1) * 1e6, color=c, lw=1.0)
        ax1.axhline(z * 1e3, color="k", ls="--", lw=0.7)
        ax1.set(ylabel="z / mm", title=f"Fig. 7: kick and catch to {z * 1e3:.3f} mm "
                                       "(executed, plant + controller)")
        ax1.legend(fontsize=7, ncol=3)
        ax2.set(xlabel="t / ms (from the kick)", ylabel="Σ i² / mA²")
        for a in (ax1, ax2):
            a.grid(alpha=0.3)
        t_end = max((res.settle_time for _, _, res in runs
                     if res is not None and math.isfinite(res.settle_time)), default=None)
        if t_end:
            ax2.set_xlim(0, t_end * 1e3 * 1.05)
        fig.tight_layout()
        f = out / f"kick_sweep_{_mm_tag(z)}.png"
        fig.savefig(f, dpi=120)
        plt.close(fig)
        files.append(str(f))
    return files


# ============================================================== Fig. 8
def kick_mismatch(ctx: Context, target: float | None = None, planned_voltage: float = 50.0,
                  applied: Sequence[float] = (40, 45, 50, 55, 60), *, n_sigma: int = 4,
                  t_guesses: Sequence[float] = T_GUESSES, kick_scatter: float | None = 0.0,
                  hold_after: float = HOLD_AFTER_S, series_step: float = 1e-3,
                  out_dir: str | Path | None = "out/experiments") -> dict:
    """Fig. 8: plan rest -> ``target`` for ``planned_voltage``; fire each ``applied`` voltage.

    The controller follows the same plan every time. ``planned_voltage`` and ``applied`` are
    kick voltages > 0 V (``Kick.volts``; ValueError before any planning otherwise; the
    CLI refuses them at its options). ``target`` m (default: the highest
    stable equilibrium); ``kick_scatter`` overrides the plant's relative kick scatter (default
    0, so that the applied voltage is the only mismatch; None keeps the plant's 2 %).
    Returns ``{"experiment": "kick-mismatch", "setup", "target_m", "planned_voltage_v",
    "kick_scatter_rel", "seed", "settle_tol_m", "plan": {plan_success, plan_status,
    plan_source, plan_wall_s, T_f_s, transition_time_s, cost, planned_int_iTi_A2s,
    planned_max_abs_i_A}, "runs": [per applied voltage: applied_voltage_v,
    effective_kick_voltage_v, initial_error_m, initial_speed_error_m_per_s (true state minus
    reference at the first tracking sample), max_track_error_m, track_error_at_T_f_m,
    error_at_fraction_m {"0.1", "0.25", "0.5", "0.75", "1.0": |e| at that fraction of T_f},
    t_within_tol_s (tracking time from which |e| stays <= settle_tol_m, None if never),
    final_error_m, settled, settle_time_s, int_iTi_A2s, converged (settled and final error
    <= settle_tol_m), converged_by_T_f (|e(T_f)| <= settle_tol_m), error_series {"t_s",
    "e_m"} (e = z_true - z_ref every ``series_step`` s of tracking time)}], "all_converged",
    "plots", "wall_time_s"}``. Tracking time 0 is the first tracking sample (T_kick after
    the kick onset).
    """
    t_start = time.perf_counter()
    planned = Kick.volts(planned_voltage)
    fired = {v: Kick.volts(v) for v in sorted({float(u) for u in applied} | {planned.voltage})}
    z = ctx.stable[-1] if target is None else ctx.level(target)
    t_kick = ctx.controller_settings.t_kick
    tol = ctx.controller_settings.settle_pos_tol
    over = {} if kick_scatter is None else {"kick.scatter_rel": float(kick_scatter)}
    ctx.progress(f"kick-mismatch: plan {planned_voltage:g} V to {z * 1e3:.3f} mm")
    # the planner refuses a kick below its table (best_plan: a failed plan, "refused")
    p, src, wall = best_plan(ctx, pl.REST, z, kick=planned, n_sigma=n_sigma,
                             t_guesses=t_guesses)
    out = {"experiment": "kick-mismatch", "setup": ctx.setup, "target_m": _label(z),
           "planned_voltage_v": float(planned_voltage),
           "kick_scatter_rel": float(over.get("kick.scatter_rel",
                                              ctx.plant_flat["kick.scatter_rel"])),
           "seed": int(ctx.plant_flat["seed"]), "settle_tol_m": tol,
           "plan": _plan_row(p, src, wall, t_kick), "runs": [], "all_converged": False,
           "plots": []}
    if not p.success:
        out["wall_time_s"] = round(time.perf_counter() - t_start, 1)
        return out
    traj = p.trajectory
    results = []
    for v, kick in fired.items():
        ctx.progress(f"kick-mismatch: run {v:g} V")
        res, plant = execute(ctx, pl.REST, traj, kick, hold_after, over)
        results.append((v, res))
        out["runs"].append(_mismatch_row(v, res, plant, traj, t_kick, tol, series_step))
    out["all_converged"] = all(r["converged"] for r in out["runs"])
    if out_dir is not None:
        out["plots"] = _plot_mismatch(results, traj, planned_voltage, t_kick, Path(out_dir))
    out["wall_time_s"] = round(time.perf_counter() - t_start, 1)
    return out


def _mismatch_row(v, res: TransitionResult, plant, traj, t_kick, tol, step) -> dict:
    e = res.z_true - res.z_ref
    tr = np.isfinite(e)
    tau = res.t - res.t[0] - t_kick
    tt, ee = tau[tr], e[tr]
    k0 = int(np.flatnonzero(tr)[0]) if tr.any() else None
    T_f = traj.T_f
    at = lambda x: _f(abs(np.interp(x, tt, ee))) if tt.size else None  # noqa: E731
    outside = np.flatnonzero(np.abs(ee) > tol)
    if not tt.size:
        t_in = None
    elif outside.size == 0:
        t_in = float(tt[0])
    elif outside[-1] + 1 < tt.size:
        t_in = float(tt[outside[-1] + 1])
    else:
        t_in = None
    grid = np.arange(0.0, tt[-1] + 1e-12, step) if tt.size else np.array([])
    e_T = at(T_f)
    return {"applied_voltage_v": v, "effective_kick_voltage_v": _f(getattr(plant.kick, "U_p", None)),
            "initial_error_m": _f(e[k0]) if k0 is not None else None,
            "initial_speed_error_m_per_s": _f(res.dz_true[k0] - traj.dz[0]) if k0 is not None
            else None,
            "max_track_error_m": _f(res.max_track_error), "track_error_at_T_f_m": e_T,
            "error_at_fraction_m": {str(fr): at(fr * T_f) for fr in (0.1, 0.25, 0.5, 0.75, 1.0)},
            "t_within_tol_s": t_in, "final_error_m": _f(res.final_error),
            "settled": bool(res.settled), "settle_time_s": _f(res.settle_time),
            "int_iTi_A2s": _f(res.energy_i2),
            "converged": bool(res.settled and res.final_error <= tol),
            "converged_by_T_f": bool(e_T is not None and e_T <= tol),
            "error_series": {"t_s": [round(float(x), 6) for x in grid],
                             "e_m": [round(float(np.interp(x, tt, ee)), 9) for x in grid]}}


def _plot_mismatch(results, traj, planned, t_kick, out: Path) -> list[str]:
    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for (v, res), c in zip(results, _colors(len(results))):
        t = (res.t - res.t[0]) * 1e3
        ax1.plot(t, res.z_true * 1e3, color=c, lw=1.0, label=f"{v:g} V")
        e = res.z_true - res.z_ref
        ok = np.isfinite(e)
        ax2.semilogy(t[ok], np.maximum(np.abs(e[ok]), 1e-8) * 1e6, color=c, lw=1.0)
    ax1.plot((traj.t + t_kick) * 1e3, traj.z * 1e3, "k--", lw=1.2, label=f"reference ({planned:g} V)")
    ax1.set(ylabel="z / mm", title="Fig. 8: one plan, other kick voltages (executed)")
    ax1.legend(fontsize=7, ncol=3)
    ax2.set(xlabel="t / ms (from the kick)", ylabel="|z − z_ref| / µm")
    ax2.axvline((traj.T_f + t_kick) * 1e3, color="k", lw=0.6, ls=":")
    for a in (ax1, ax2):
        a.grid(alpha=0.3)
    t_end = max(res.settle_time for _, res in results if math.isfinite(res.settle_time)) \
        if any(math.isfinite(r.settle_time) for _, r in results) else None
    if t_end:
        ax2.set_xlim(0, t_end * 1e3 * 1.05)
    fig.tight_layout()
    f = out / "kick_mismatch.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    return [str(f)]


# ============================================================== Figs. 9, 10
def tour_transitions(levels: Sequence[Label]) -> list[tuple[Label, Label]]:
    """Every ordered pair of ``levels`` once, as one closed tour from levels[0] (Hierholzer).

    For [rest, z1, z2]: rest -> z1 -> z2 -> z1 -> rest -> z2 -> rest.
    """
    n = len(levels)
    # the next level up first, back to rest last: rest -> z1 -> z2 -> z1 -> rest -> z2 -> rest
    adj = {a: sorted((b for b in range(n) if b != a), key=lambda b: (b == 0, b)) for a in range(n)}
    stack, path = [0], []
    while stack:
        a = stack[-1]
        if adj[a]:
            stack.append(adj[a].pop(0))
        else:
            path.append(stack.pop())
    path = path[::-1]
    return [(levels[a], levels[b]) for a, b in zip(path[:-1], path[1:])]


def sigma_sweep(ctx: Context, n_sigmas: Sequence[int] = (1, 2, 4, 10, 20), *,
                transitions: Sequence[tuple[Label, Label]] | None = None,
                polynomial: bool = True, run: bool = True,
                fig10: Sequence[int] = (2, 20), t_guesses: Sequence[float] = T_GUESSES,
                continuation: bool = True, tolerance: float = TOLERANCE_M,
                hold_after: float = HOLD_AFTER_S,
                out_dir: str | Path | None = "out/experiments") -> dict:
    """Figs. 9, 10: tour cost over the number of sigma parameters s, without kick.

    ``transitions``: (start, goal) pairs ('rest' or heights in m); default every transition
    between the resting positions as one closed tour (:func:`tour_transitions`).
    ``polynomial`` adds the baseline (time-optimised quintic, s = 0); ``run`` executes each
    plan through plant + controller. Returns ``{"experiment": "sigma-sweep", "setup",
    "n_sigmas", "transitions": [[start, goal], ...], "tolerance_m", "polynomial": entry or
    None, "sweep": [entry per s], "cost_ratio_to_polynomial": {"s": J_s / J_poly},
    "best_n_sigma", "plots", "wall_time_s"}`` with entry = {n_sigma (0 = polynomial), kind
    ("polynomial" | "sigma"), all_success (every plan succeeded, and with ``run`` every run
    too), cost (sum of J over the tour, None unless every plan succeeded), T_f_total_s,
    planned_int_iTi_A2s, executed_int_iTi_A2s (whole runs), executed_int_iTi_plan_window_A2s
    (each run over [0, T_f]), transitions: [{start, goal, plan_success, plan_status,
    plan_source, plan_wall_s, T_f_s, cost, planned_int_iTi_A2s, planned_max_abs_i_A,
    int_iTi_A2s, int_iTi_plan_window_A2s, max_abs_i_A, final_error_m, settle_time_s,
    max_track_error_m, settled, coils_off, success}]}.
    """
    t_start = time.perf_counter()
    levels = [pl.REST] + list(ctx.stable)
    pairs = (tour_transitions(levels) if not transitions else
             [(ctx.level(a), ctx.level(b)) for a, b in transitions])
    configs = ([(0, "poly")] if polynomial else []) + [(int(s), "auto") for s in sorted(set(n_sigmas))]
    plans: dict[tuple[int, int], tuple] = {}
    for j, (a, b) in enumerate(pairs):
        for s, nom in configs:
            ctx.progress(f"sigma-sweep {_label(a)} -> {_label(b)}: plan s = {s}"
                         f"{' (polynomial)' if nom == 'poly' else ''}")
            plans[(j, s)] = best_plan(ctx, a, b, n_sigma=s, nominal=nom, t_guesses=t_guesses)
        sig = [(s, nom) for s, nom in configs if nom != "poly"]
        if continuation and len(sig) > 1:
            ctx.progress(f"sigma-sweep {_label(a)} -> {_label(b)}: continuation over s")
            pp = [list(plans[(j, s)]) for s, _ in sig]
            ps, ss = [x[0] for x in pp], [x[1] for x in pp]
            _continuation(ctx, ps, ss, [f"s = {s}" for s, _ in sig],
                          lambda k: (a, b, {"kick": NO_KICK, "n_sigma": sig[k][0]}))
            for k, (s, _) in enumerate(sig):
                plans[(j, s)] = (ps[k], ss[k], plans[(j, s)][2])
    entries, trajs = {}, {}
    for s, nom in configs:
        rows, tr_list = [], []
        for j, (a, b) in enumerate(pairs):
            p, src, wall = plans[(j, s)]
            res = None
            if run and p.success:
                ctx.progress(f"sigma-sweep {_label(a)} -> {_label(b)}: run s = {s}")
                res, _ = execute(ctx, a, p.trajectory, NO_KICK, hold_after)
            row = {"start": _label(a), "goal": _label(b), **_plan_row(p, src, wall, 0.0)}
            if run:
                row.update(_exec_row(res, None, tolerance, p.success))
                row.pop("effective_kick_voltage_v")
                row["int_iTi_plan_window_A2s"] = (_window_energy(res, p.T_f)
                                                  if res is not None else None)
            rows.append(row)
            tr_list.append(p.trajectory if p.success else None)
        entries[s] = _sigma_entry(s, nom, rows, run)
        trajs[s] = tr_list
    poly = entries.get(0) if polynomial else None
    sweep = [entries[s] for s, nom in configs if nom != "poly"]
    ratio = {str(e["n_sigma"]): (e["cost"] / poly["cost"]) for e in sweep
             if poly and poly["cost"] and e["cost"] is not None}
    done = [e for e in sweep if e["cost"] is not None]
    out = {"experiment": "sigma-sweep", "setup": ctx.setup,
           "n_sigmas": [s for s, nom in configs if nom != "poly"],
           "transitions": [[_label(a), _label(b)] for a, b in pairs], "tolerance_m": tolerance,
           "polynomial": poly, "sweep": sweep, "cost_ratio_to_polynomial": ratio,
           "best_n_sigma": min(done, key=lambda e: e["cost"])["n_sigma"] if done else None,
           "plots": []}
    if out_dir is not None:
        out["plots"] = _plot_sigma(out, trajs, pairs, fig10, Path(out_dir))
    out["wall_time_s"] = round(time.perf_counter() - t_start, 1)
    return out


def _sigma_entry(s: int, nom: str, rows: list[dict], run: bool) -> dict:
    ok = all(r["plan_success"] for r in rows)
    tot = lambda k: (sum(r[k] for r in rows) if all(r.get(k) is not None for r in rows)  # noqa: E731
                     else None)
    e = {"n_sigma": s, "kind": "polynomial" if nom == "poly" else "sigma",
         "all_success": ok and (not run or all(r["success"] for r in rows)),
         "cost": tot("cost") if ok else None, "T_f_total_s": tot("T_f_s") if ok else None,
         "planned_int_iTi_A2s": tot("planned_int_iTi_A2s") if ok else None,
         "executed_int_iTi_A2s": tot("int_iTi_A2s") if run and ok else None,
         "executed_int_iTi_plan_window_A2s": tot("int_iTi_plan_window_A2s") if run and ok
         else None,
         "transitions": rows}
    return e


def _plot_sigma(out: dict, trajs: dict, pairs, fig10, d: Path) -> list[str]:
    plt = _plt()
    d.mkdir(parents=True, exist_ok=True)
    files = []
    # Fig. 9
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    sw = [e for e in out["sweep"] if e["cost"] is not None]
    s_vals = [e["n_sigma"] for e in sw]
    ax1.plot(s_vals, [e["cost"] * 1e3 for e in sw], "o-", color="tab:blue", label="optimised")
    poly = out["polynomial"]
    if poly and poly["cost"] is not None:
        ax1.plot([0], [poly["cost"] * 1e3], "o", color="tab:red", ms=8, label="polynomial")
        ax1.axhline(poly["cost"] * 1e3, color="tab:red", ls=":", lw=0.8)
    ax1.set(xlabel="number of parameters s", ylabel="tour cost J / ms",
            title="Fig. 9: cost of the all-transitions tour")
    ax1.legend(fontsize=8)
    allent = ([poly] if poly and poly["cost"] is not None else []) + sw
    xs = [e["n_sigma"] for e in allent]
    ax2.plot(xs, [e["planned_int_iTi_A2s"] * 1e6 for e in allent], "o-", label="planned")
    if all(e["executed_int_iTi_A2s"] is not None for e in allent) and allent:
        ax2.plot(xs, [e["executed_int_iTi_A2s"] * 1e6 for e in allent], "s--", label="executed")
    ax2.set(xlabel="s (0 = polynomial)", ylabel="∫iᵀi dt / mA² s", title="current integral")
    ax2.legend(fontsize=8)
    for a in (ax1, ax2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    f = d / "sigma_sweep_cost.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    files.append(str(f))
    # Fig. 10
    have = [s for s, tl in trajs.items() if s > 0 and all(t is not None for t in tl)]
    show = [s for s in fig10 if s in have]
    if not show and have:
        show = sorted({min(have), max(have)})
    sel = ([0] if 0 in trajs and all(t is not None for t in trajs[0]) else []) + show
    if not sel:
        return files
    fig, axes = plt.subplots(len(sel) + 1, 1, figsize=(9, 2.1 * (len(sel) + 1)), sharex=True)
    for ax, s, c in zip(axes, sel, _colors(len(sel))):
        t0 = 0.0
        for (a, b), tr in zip(pairs, trajs[s]):
            ax.plot((t0 + tr.t) * 1e3, tr.z * 1e3, color=c, lw=1.0)
            ax.hlines(tr.z[-1] * 1e3, t0 * 1e3, (t0 + tr.T_f) * 1e3, colors="k", linestyles="--",
                      lw=0.6)
            axes[-1].plot((t0 + tr.t) * 1e3, np.sum(tr.i_pred ** 2, axis=1) * 1e6, color=c,
                          lw=0.9, label=("polynomial" if s == 0 else f"s = {s}") if t0 == 0 else None)
            t0 += tr.T_f
        ax.set(ylabel="z / mm", title="polynomial" if s == 0 else f"s = {s}")
        ax.grid(alpha=0.3)
    axes[-1].set(xlabel="tour time / ms (planned)", ylabel="Σ i² / mA²")
    axes[-1].legend(fontsize=8)
    axes[-1].grid(alpha=0.3)
    fig.tight_layout()
    f = d / "sigma_sweep_trajectories.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    files.append(str(f))
    return files
