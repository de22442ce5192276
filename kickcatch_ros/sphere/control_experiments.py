"""Section 5 of the second paper: setpoint (Figs. 13-14) and tracking (Fig. 15) control, no rclpy.

Each run drives a :class:`~kickcatch_ros.sphere.kick_loop.KickLoop` (the
``sphere_controller`` node's core) against an in-process
:class:`~kickcatch_ros.sphere.plant.SpherePlant` sample by sample, exactly as
the ROS graph does in lock-step (:mod:`kickcatch_ros.ros.sphere_graph_run`
runs the same through the nodes). The plant is the discrete model (52) from
a primitive table with four intensities (the paper's "linearly interpolated
lookup table", Section 5) by default, or the full 28-state model.

Tables (built once, cached by parameter hash): ``setpoint`` 3 x 3 normals
in |x|, |y| <= 0.05 (the reference [0.01, 0.02] lies inside), u_K 0.25 ...
1: 24 simulated kicks, ~20 s; ``tracking`` 9 x 9 in |x|, |y| <= 0.45 (eq.
64 reaches 0.44): 180 kicks, ~1.5 min on two cores.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kickcatch_ros.settings import PARAMS_DIR, load_params
from kickcatch_ros.sphere import primitives as pr
from kickcatch_ros.sphere.action_control import (ActionControlSettings, SphereActionController,
                                                 angle_between)
from kickcatch_ros.sphere.kick_loop import (KickLoop, KickReport, LoopSettings, Reference,
                                            run_in_process)
from kickcatch_ros.sphere.params import SphereActuator
from kickcatch_ros.sphere.params import from_flat as sphere_from_flat
from kickcatch_ros.sphere.plant import SpherePlant, SpherePlantSettings

U_K = (0.25, 0.5, 0.75, 1.0)
TABLES = {
    "setpoint": pr.PrimitiveGrid(n_points=3, extent=0.05, u_k=U_K),
    "tracking": pr.PrimitiveGrid(n_points=9, extent=0.45, u_k=U_K),
}


def cache_dir() -> Path:
    """Where the tables live: the project cache (kickcatch_ros.rig.default_cache_dir) / sphere."""
    from kickcatch_ros.rig import default_cache_dir
    return default_cache_dir() / "sphere"


def control_table(p: SphereActuator, which: str = "setpoint", directory: str | Path | None = None,
                  workers: int = 2, progress: bool = False) -> Path:
    """Path of the primitive table ``which`` (TABLES), built on first use."""
    if which not in TABLES:
        raise ValueError(f"unknown table '{which}' (one of {sorted(TABLES)})")
    out = pr.build_primitives(p, TABLES[which], directory or cache_dir(), workers=workers,
                              progress=progress)
    if not out["complete"]:
        raise RuntimeError(f"primitive table '{which}' could not be built")
    return Path(out["npz"])


# --- one run ---------------------------------------------------------------------------------------

SETPOINT_REF = (0.01, 0.02, 0.9997)        # Section 5.1
CONTROLLER_FILES = ("sphere_controller.yaml", "sphere_actuator.yaml")
PLANT_FILES = ("plant_simulator.yaml", "sphere_actuator.yaml")


@dataclass
class RunSpec:
    """One closed-loop run. Angles in deg (as the paper quotes them), times in s (plant)."""

    label: str
    mode: str                       # basic | extended
    phi_min_deg: float
    mismatch_deg: float = 0.0
    duration_s: float = 3.0
    fidelity: str = "discrete"
    table: str = ""                 # primitive table (.npz) of the discrete fidelity
    seed: int = 1
    reference: Reference = field(default_factory=lambda: Reference(SETPOINT_REF))
    state: dict | None = None       # learned state to start from (pre-learned)

    def controller_params(self) -> dict[str, Any]:
        """The sphere_controller node's parameters that differ from its files."""
        return {"sphere.controller.mode": self.mode,
                "sphere.controller.phi_min_rad": math.radians(self.phi_min_deg)}

    def plant_params(self) -> dict[str, Any]:
        """The plant_simulator node's parameters that differ from its files."""
        out = {"actuator": "sphere", "sphere.fidelity": self.fidelity, "sphere.seed": self.seed,
               "sphere.mismatch.direction_deg": float(self.mismatch_deg)}
        if self.fidelity == "discrete":
            out["sphere.primitives_file"] = self.table
        return out


def node_flat(files: tuple[str, ...], node: str, over: dict[str, Any]) -> dict[str, Any]:
    """Flat parameters of ``node`` from the project's files plus overrides, as the node sees them."""
    return load_params([PARAMS_DIR / f for f in files], node) | over


def make_loop(spec: RunSpec) -> KickLoop:
    flat = node_flat(CONTROLLER_FILES, "sphere_controller", spec.controller_params())
    ctrl = SphereActionController(ActionControlSettings.from_flat(flat))
    if spec.state is not None:
        ctrl.load_state(spec.state)
    return KickLoop(ctrl, LoopSettings.from_flat(flat), spec.reference)


def make_plant(spec: RunSpec) -> SpherePlant:
    flat = node_flat(PLANT_FILES, "plant_simulator", spec.plant_params())
    return SpherePlant(sphere_from_flat(flat), SpherePlantSettings.from_flat(flat))


def kick_record(r: KickReport) -> dict:
    """A kick report as plain numbers: deg for angles, s for times, normals (2,)."""
    d = r.decision
    return {"index": r.index, "t_decision": r.t_decision, "t_settled": r.t_settled,
            "action": d.action, "u_k": d.u_k, "mode": d.mode,
            "phi_before_deg": math.degrees(d.phi), "phi_after_deg": math.degrees(r.phi_after),
            "psi_target_deg": math.degrees(d.psi_target), "psi_pred_deg": math.degrees(d.psi_pred),
            "psi_achieved_deg": math.degrees(r.psi_achieved), "n0": r.n0.tolist(),
            "n1": r.n1.tolist(), "ref": d.ref.tolist(), "learned": bool(r.learned.get("learned")),
            "timed_out": r.timed_out}


def run(spec: RunSpec, trace_every: int = 10) -> dict:
    """Run ``spec`` in-process (:func:`kick_loop.run_in_process`). Returns kicks
    (kick_record list), trace (t, n, ref every ``trace_every`` samples), sq_err
    (|n_xy - ref_xy|^2 per sample, measured normal), tracking_mse (its mean), dt (s per
    sample), samples, rejected, state (the learned state at the end), final_phi_deg,
    kick_running_at_end, wall_s."""
    wall = time.perf_counter()
    plant, loop = make_plant(spec), make_loop(spec)
    samples: list[tuple[int, np.ndarray]] = []
    out = run_in_process(plant, loop, duration_s=spec.duration_s - 1e-12,
                         on_sample=lambda t_ns, n: samples.append((t_ns, n)))
    res = tracking_result(spec, samples, trace_every)
    return res | {"kicks": [kick_record(r) for r in out["reports"]], "dt": plant.dt,
                  "rejected": out["rejected"], "state": loop.ctrl.state_dict(),
                  "kick_running_at_end": loop.pending is not None,
                  "wall_s": time.perf_counter() - wall}


def tracking_result(spec: RunSpec, samples: list[tuple[int, np.ndarray]],
                    trace_every: int = 10) -> dict:
    """From the measured normals [(t_ns, n (3,))] of a run: label, mode, phi_min_deg,
    mismatch_deg, fidelity, samples, trace, sq_err, tracking_mse, final_phi_deg (the last
    measured normal against the reference then). Shared by the in-process and graph runs."""
    sq = np.array([float(np.sum((n[:2] - spec.reference.at(ns * 1e-9)[:2]) ** 2))
                   for ns, n in samples])
    picked = samples[::trace_every]
    trace = {"t": [ns * 1e-9 for ns, _ in picked], "n": [n[:2].tolist() for _, n in picked],
             "ref": [spec.reference.at(ns * 1e-9)[:2].tolist() for ns, _ in picked]}
    final = math.nan
    if samples:
        ns, n = samples[-1]
        final = math.degrees(angle_between(n, spec.reference.at(ns * 1e-9)))
    return {"label": spec.label, "mode": spec.mode, "phi_min_deg": spec.phi_min_deg,
            "mismatch_deg": spec.mismatch_deg, "fidelity": spec.fidelity, "samples": len(samples),
            "trace": trace, "sq_err": sq, "tracking_mse": float(np.mean(sq)) if sq.size else math.nan,
            "final_phi_deg": final}


def converged_after(run_result: dict, phi_min_deg: float) -> int | None:
    """Kicks until the controller rests for good: the number of kicks if the error after the
    last one is within Phi_min and no kick runs at the end (it rested to the end); else None."""
    kicks = run_result["kicks"]
    if run_result.get("kick_running_at_end"):
        return None
    if not kicks:
        return 0
    return len(kicks) if kicks[-1]["phi_after_deg"] <= phi_min_deg + 1e-12 else None


# --- pre-learning ----------------------------------------------------------------------------------

def prelearn_reference(radius: float, duration_s: float, hold_s: float = 0.4, seed: int = 7
                       ) -> Reference:
    """Piecewise-linear tour through seeded random normals within ``radius`` (a point per hold_s)."""
    rng = np.random.default_rng(seed)
    n = int(duration_s / hold_s) + 1
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    xy = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    return Reference(np.column_stack([xy, np.sqrt(1.0 - np.sum(xy**2, axis=1))]),
                     np.arange(n) * hold_s)


def prelearn(table: str, fidelity: str = "discrete", radius: float = 0.04, duration_s: float = 20.0,
             seed: int = 1) -> dict:
    """Learned state after ``duration_s`` of the extended controller on the ideal plant.

    Pre-learning runs on the model without mismatch (the paper's pre-learned
    controller then meets the 12 deg error with what the ideal model taught it).
    """
    spec = RunSpec("prelearn", "extended", 0.05, 0.0, duration_s, fidelity, table, seed + 100,
                   prelearn_reference(radius, duration_s))
    return run(spec, trace_every=1000)["state"]


# --- Figs. 13-14: setpoint -------------------------------------------------------------------------

def setpoint_study(table: str, *, phi_min_deg=(0.05, 0.25), mismatch_deg=(0.0, 12.0),
                   duration_s: float = 3.0, prelearn_s: float = 20.0, fidelity: str = "discrete",
                   seed: int = 1, runner=None, progress=None) -> dict:
    """Basic, extended and pre-learned extended from zero rotation to [0.01, 0.02, 0.9997].

    ``runner(spec) -> run result`` (default :func:`run`; the ROS graph's runner
    gives the same kicks in lock-step). Returns rows (one per run: label, mode,
    phi_min_deg, mismatch_deg, kicks (count), errors_deg (Phi after each kick),
    converged_after (kicks, None = never), final_phi_deg, rejected) and runs
    (full results, traces included).
    """
    runner = runner or run
    state = prelearn(table, fidelity, duration_s=prelearn_s, seed=seed)
    rows, runs = [], []
    for phi in phi_min_deg:
        for mis in mismatch_deg:
            for label, mode, st in (("basic", "basic", None), ("extended", "extended", None),
                                    ("pre-learned", "extended", state)):
                spec = RunSpec(label, mode, phi, mis, duration_s, fidelity, table, seed, state=st)
                r = runner(spec)
                runs.append(r)
                errs = [k["phi_after_deg"] for k in r["kicks"]]
                rows.append({"label": label, "mode": mode, "phi_min_deg": phi, "mismatch_deg": mis,
                             "kicks": len(errs), "errors_deg": errs,
                             "converged_after": converged_after(r, phi),
                             "final_phi_deg": r["final_phi_deg"], "rejected": len(r["rejected"])})
                if progress:
                    progress(rows[-1])
    return {"reference": list(SETPOINT_REF), "duration_s": duration_s, "prelearn_s": prelearn_s,
            "fidelity": fidelity, "rows": rows, "runs": runs}


# --- Fig. 15: tracking -----------------------------------------------------------------------------

def tracking_study(table: str, *, mismatch_deg: float = 33.0, duration_s: float = 50.0,
                   a_max: float = 0.44, f1: float = 0.02, basic_phi_min_deg=(0.05, 0.25, 0.5),
                   extended_phi_min_deg: float = 0.05, fidelity: str = "discrete", seed: int = 1,
                   skip_s: float = 5.0, runner=None, progress=None) -> dict:
    """Eq. (64) from zero rotation with a kick-direction mismatch; basic (best Phi_min) vs extended.

    Returns rows (label, mode, phi_min_deg, tracking_mse (mean over samples of
    |n_xy - ref_xy|^2, measured normal), tracking_mse_after (the same from
    ``skip_s`` on: without the approach from zero rotation to the reference's
    start at (A_max, 0)), kicks, rejected), best_basic, extended, mse_ratio
    (best basic / extended; the paper: ~5), mse_ratio_after, and runs.
    """
    runner = runner or run
    ref = Reference.eq64(a_max, f1, duration_s)
    specs = [RunSpec("basic", "basic", phi, mismatch_deg, duration_s, fidelity, table, seed, ref)
             for phi in basic_phi_min_deg]
    specs.append(RunSpec("extended", "extended", extended_phi_min_deg, mismatch_deg, duration_s,
                         fidelity, table, seed, ref))
    rows, runs = [], []
    for spec in specs:
        r = runner(spec)
        runs.append(r)
        sq = np.asarray(r["sq_err"])
        after = sq[int(round(skip_s / r["dt"])):]
        rows.append({"label": spec.label, "mode": spec.mode, "phi_min_deg": spec.phi_min_deg,
                     "tracking_mse": r["tracking_mse"],
                     "tracking_mse_after": float(np.mean(after)) if after.size else math.nan,
                     "kicks": len(r["kicks"]), "rejected": len(r["rejected"])})
        if progress:
            progress(rows[-1])
    basic = min((r for r in rows if r["mode"] == "basic"), key=lambda r: r["tracking_mse"])
    ext = rows[-1]
    return {"a_max": a_max, "f1_hz": f1, "mismatch_deg": mismatch_deg, "duration_s": duration_s,
            "fidelity": fidelity, "skip_s": skip_s, "rows": rows, "best_basic": basic,
            "extended": ext, "mse_ratio": basic["tracking_mse"] / ext["tracking_mse"],
            "mse_ratio_after": basic["tracking_mse_after"] / ext["tracking_mse_after"],
            "runs": runs}


# --- figures ---------------------------------------------------------------------------------------

COLOURS = {"basic": "tab:red", "extended": "tab:blue", "pre-learned": "black"}


def plot_setpoint(result: dict, out_dir: str | Path | None) -> list[str]:
    """Figs. 13-14: per mismatch, rows Phi_min: trajectories (kick ends) and squared error per kick."""
    from kickcatch_ros.sphere.experiments import _plt, _savefig
    plt = _plt()
    paths = []
    runs = result["runs"]
    for mis in sorted({r["mismatch_deg"] for r in runs}):
        phis = sorted({r["phi_min_deg"] for r in runs})
        fig, axes = plt.subplots(len(phis), 2, figsize=(10, 4 * len(phis)), squeeze=False)
        for row, phi in zip(axes, phis):
            for r in (r for r in runs if r["mismatch_deg"] == mis and r["phi_min_deg"] == phi):
                pts = np.array([[0.0, 0.0]] + [k["n1"] for k in r["kicks"]])
                c = COLOURS[r["label"]]
                row[0].plot(pts[:, 0], pts[:, 1], "o-", ms=3, color=c, label=r["label"])
                err = [math.radians(k["phi_after_deg"]) ** 2 for k in r["kicks"]]
                row[1].semilogy(range(1, len(err) + 1), err, "o-", ms=3, color=c, label=r["label"])
            row[0].plot(*result["reference"][:2], "o", color="0.6", ms=10, alpha=0.6)
            row[0].plot(0, 0, "ko", mfc="none", ms=10)
            row[0].set(xlabel="x_sn", ylabel="y_sn", title=f"Phi_min = {phi:g} deg")
            row[0].set_aspect("equal")
            row[1].set(xlabel="kick", ylabel="Phi^2 after the kick (rad^2)",
                       title=f"mismatch {mis:g} deg")
            row[0].legend(fontsize=8)
        fig.suptitle(f"Setpoint control ({'Fig. 13' if mis == 0 else 'Fig. 14'}), "
                     f"{result['fidelity']} model")
        paths.append(_savefig(fig, out_dir, f"sphere_setpoint_mismatch{mis:g}.png"))
    return [p for p in paths if p]


def plot_tracking(result: dict, out_dir: str | Path | None) -> str | None:
    """Fig. 15: best basic and extended against eq. (64), and their squared error over time."""
    from kickcatch_ros.sphere.experiments import _plt, _savefig
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    keep = {id(result["runs"][result["rows"].index(result["best_basic"])]), id(result["runs"][-1])}
    for i, r in enumerate(r for r in result["runs"] if id(r) in keep):
        n, ref, t = (np.array(r["trace"][k]) for k in ("n", "ref", "t"))
        ax[i].plot(ref[:, 0], ref[:, 1], "--", color="0.5", label="reference (64)")
        ax[i].plot(n[:, 0], n[:, 1], color=COLOURS[r["label"]], lw=0.8, label=r["label"])
        ax[i].set(xlabel="x_sn", ylabel="y_sn", title=f"{r['label']}, Phi_min {r['phi_min_deg']:g} deg")
        ax[i].set_aspect("equal")
        ax[i].legend(fontsize=8)
        ax[2].semilogy(t, np.sum((n - ref) ** 2, axis=1), color=COLOURS[r["label"]], lw=0.6,
                       label=f"{r['label']}: mean {r['tracking_mse']:.2e}")
    ax[2].set(xlabel="t (s)", ylabel="|n_xy - ref_xy|^2", title=f"ratio {result['mse_ratio']:.2f}")
    ax[2].legend(fontsize=8)
    fig.suptitle(f"Tracking (Fig. 15), mismatch {result['mismatch_deg']:g} deg, "
                 f"{result['fidelity']} model")
    return _savefig(fig, out_dir, "sphere_tracking.png")
