"""Section 4.1 studies of the sphere micromirror (Figs. 4-8, 10), no rclpy.

Every study returns a JSON-ready dict (SI inputs; angles in the dicts in
degrees, times in ms, as the keys say) and can write PNG plots.

Conventions used throughout (normals n (2,), actions a, sigma_a, the sector
and the rotation width Psi as in :mod:`kickcatch_ros.sphere.geometry`):

* Kick action 0 is the paper's kick "from the hind left" (V1 = V2 = 35 V,
  V3 = V4 = 80 V); it turns the normal along the -45 deg line.
* Symmetry (Fig. 7): states in the sector (y_sn >= -x_sn) are computed, the
  others are mirrored (the offset of Section 4.1 moves from beam 1 to beam 2),
  other actions are rotated.
* Initial rotation: the sphere turned to (alpha, beta) about its full-sphere
  centre, which stays where it rests at zero rotation, then left without
  voltage for ``PRESETTLE_S`` so the rocking from that placement dies out
  (the placement is corrected once so that n ends on the requested value).
  Without static friction in the model (eqs. 46-48 vanish at zero slip),
  a turned sphere creeps back towards zero rotation; the kick dicts report
  that ``drift`` next to the kick's own change.
* Settle time: the last time the mirror normal turns faster than
  ``SETTLE_RATE_DEG_S`` (5 deg/s, a residual rocking of 0.02 deg at the
  model's ~23 ms rocking period; the creep of a sphere at 35 deg stays below
  it), measured from the first voltage edge.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import numpy as np

from kickcatch_ros.sphere import model
from kickcatch_ros.sphere.geometry import (action_direction, action_sigma_deg, angles_from_normal,
                                           in_sector, mirror_normal, rotate_normal,
                                           rotation_width_deg)
from kickcatch_ros.sphere.kinematics import rotation_matrix, surface_normal_xy
from kickcatch_ros.sphere.params import SphereActuator
from kickcatch_ros.sphere.simulate import RectPulses, simulate

WINDOW_S = 0.1             # s simulated per kick: the model settles in ~70 ms
PRESETTLE_S = 0.06         # s without voltage before a kick from a turned sphere
SETTLE_RATE_DEG_S = 5.0    # deg/s of the mirror normal, see module doc
DT_EVAL_S = 2e-4           # s between stored samples
V_LOW, V_HIGH = 35.0, 80.0 # V, Section 4.1 pulse amplitudes


def params_hash(p: SphereActuator, extra: dict | None = None) -> str:
    """16 hex digits of sha256 over all parameters (and ``extra``, JSON-ready)."""
    blob = json.dumps({"params": dataclasses.asdict(p), "extra": extra or {}}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --- states and pulses -----------------------------------------------------------------------

@lru_cache(maxsize=4)
def rest(p: SphereActuator) -> np.ndarray:
    """x (28,) at zero rotation (cached :func:`model.rest_state`); do not modify."""
    x = model.rest_state(p)
    x.flags.writeable = False
    return x


def placed_state(p: SphereActuator, n: Sequence[float]) -> np.ndarray:
    """x (28,): the rest state with the sphere turned to normal n (2,) about its full-sphere centre.

    The tips then touch the sphere as at rest, so all forces balance except
    the gravity torque of the centre of gravity, d_cog below the centre.
    """
    x = rest(p).copy()
    psi = np.array([*angles_from_normal(n), 0.0])
    centre = x[model.XI] + np.array([0.0, 0.0, p.d_cog])
    x[model.XI] = centre - rotation_matrix(psi) @ np.array([0.0, 0.0, p.d_cog])
    x[model.PSI] = psi
    return x


@lru_cache(maxsize=256)
def _initial_cached(p: SphereActuator, n: tuple[float, float], presettle: float) -> np.ndarray:
    if n == (0.0, 0.0) or presettle <= 0.0:
        return placed_state(p, n)
    target = np.array(n)
    place = target.copy()
    for _ in range(2):                      # one fixed-point correction of the placement
        x = simulate(p, placed_state(p, place), presettle).x[-1]
        err = target - normal_of(x)
        place = place + err
    x.flags.writeable = False
    return x


def initial_state(p: SphereActuator, n: Sequence[float], presettle: float = PRESETTLE_S) -> np.ndarray:
    """x (28,) of a sphere resting (creeping) at normal n (2,); see module doc. Read-only."""
    return _initial_cached(p, (float(n[0]), float(n[1])), float(presettle))


def normal_of(x: np.ndarray) -> np.ndarray:
    """n (2,) of state x (28,)."""
    return surface_normal_xy(x[model.PSI])


def normal_rate_deg_s(x: np.ndarray) -> float:
    """|d n_3d / dt| of state x (28,), deg/s: how fast the mirror normal turns."""
    a = rotation_matrix(x[model.PSI])
    w = a @ x[model.OMEGA]
    return math.degrees(float(np.linalg.norm(np.cross(w, a[:, 2]))))


@dataclass(frozen=True)
class Kick:
    """Rectangular kick of Section 4.1 for ``action`` (see module doc).

    Voltages in V, times in s. The low pair starts at max(0, -delay), the
    high pair at max(0, delay): ``delay`` is the time from the low pair's
    rising edge to the high pair's. ``v_off`` is added to beam 1 of the
    action-0 frame (``offset_beam`` 0) or beam 2 (``offset_beam`` 1).
    """

    v_low: float = V_LOW
    v_high: float = V_HIGH
    width_low: float = 2e-3
    width_high: float = 2e-3
    delay: float = 0.0
    v_off: float = 0.0
    offset_beam: int = 0
    action: int = 0

    def pulses(self) -> RectPulses:
        amp = np.array([self.v_low, self.v_low, self.v_high, self.v_high])
        amp[self.offset_beam] += self.v_off
        s_lo, s_hi = max(0.0, -self.delay), max(0.0, self.delay)
        start = np.array([s_lo, s_lo, s_hi, s_hi])
        width = np.array([self.width_low, self.width_low, self.width_high, self.width_high])
        return RectPulses(*(tuple(model.rotate_inputs(v, self.action).tolist())
                            for v in (amp, start, width)))


def u_k_to_voltage(u_k: float, v_low: float = V_LOW, v_max: float = V_HIGH) -> float:
    """High-pair voltage, V, for kick intensity u_K in [0, 1] (Section 4.2): v_low + u_K (v_max - v_low)."""
    return v_low + float(u_k) * (v_max - v_low)


# --- one kick ---------------------------------------------------------------------------------

def run_kick(p: SphereActuator, n0: Sequence[float], kick: Kick, window: float = WINDOW_S, *,
             presettle: float = PRESETTLE_S, trace: bool = False, drift: bool = False) -> dict:
    """Kick a sphere resting at normal n0 (2,) and follow it for ``window`` s.

    Returns n0, n1 (final normal), dn, width_deg (signed Psi), along_deg
    (|Psi| cos(direction error): the rotation along the action's direction),
    direction_deg (polar angle of dn), direction_error_deg (against the
    action's sigma), perp (dn across the action direction, normal units,
    positive to its left: towards the sector for action 0), psi1_deg
    (final alpha, beta, gamma), settle_ms (None if still moving at the
    window end), cpu_s; with ``drift``
    also drift_dn, the change of n over the same window without voltage;
    with ``trace`` a 'trace' dict of arrays t (s), x (n, 28), u (n, 4) V.
    """
    cpu = time.process_time()
    x0 = initial_state(p, n0, presettle)
    pulses = kick.pulses()
    te = np.linspace(0.0, window, int(round(window / DT_EVAL_S)) + 1)
    sim = simulate(p, x0, window, pulses, t_eval=te)
    out = _outcome(x0, sim.t, sim.x, kick)
    if drift:
        rest_run = simulate(p, x0, window).x[-1]
        out["drift_dn"] = (normal_of(rest_run) - normal_of(x0)).tolist()
    out["cpu_s"] = time.process_time() - cpu
    if trace:
        out["trace"] = {"t": sim.t, "x": sim.x, "u": np.array([pulses(t) for t in sim.t])}
    return out


def _outcome(x0: np.ndarray, t: np.ndarray, x: np.ndarray, kick: Kick) -> dict:
    n0, n1 = normal_of(x0), normal_of(x[-1])
    dn = n1 - n0
    d = action_direction(kick.action)
    direction = math.degrees(math.atan2(dn[1], dn[0])) % 360.0
    err = (direction - action_sigma_deg(kick.action) + 180.0) % 360.0 - 180.0
    rate = np.array([normal_rate_deg_s(xi) for xi in x])
    moving = np.nonzero(rate > SETTLE_RATE_DEG_S)[0]
    settle = None
    if moving.size == 0:
        settle = 0.0
    elif moving[-1] < len(t) - 1:
        settle = float(1e3 * t[moving[-1] + 1])
    width = rotation_width_deg(n0, n1, kick.action)
    return {"n0": n0.tolist(), "n1": n1.tolist(), "dn": dn.tolist(), "width_deg": width,
            "along_deg": abs(width) * math.cos(math.radians(err)), "direction_deg": direction,
            "direction_error_deg": err, "perp": float(dn @ np.array([-d[1], d[0]])),
            "psi1_deg": np.degrees(x[-1, model.PSI]).tolist(), "settle_ms": settle}


# --- parallel kicks ---------------------------------------------------------------------------

def _kick_task(args: tuple) -> dict:
    p, n0, kick, window, kw = args
    out = run_kick(p, n0, kick, window, **kw)
    out.pop("trace", None)
    return out


def warm(p: SphereActuator) -> None:
    """Load the compiled model and p's caches, so that forked workers inherit them."""
    simulate(p, rest(p), 1e-5)


def pool(p: SphereActuator, workers: int):
    """ProcessPoolExecutor of ``workers`` forked processes that inherit p's compiled model."""
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp

    warm(p)
    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork"))


def map_kicks(p: SphereActuator, jobs: Sequence[tuple], window: float = WINDOW_S, workers: int = 2,
              progress: bool = True, desc: str = "kicks", **kw) -> list[dict]:
    """:func:`run_kick` for each (n0, Kick) in ``jobs``, over ``workers`` processes, in order."""
    from tqdm import tqdm

    args = [(p, n0, k, window, kw) for n0, k in jobs]
    if workers <= 1:
        return [_kick_task(a) for a in tqdm(args, desc=desc, disable=not progress)]
    with pool(p, workers) as ex:
        return list(tqdm(ex.map(_kick_task, args), total=len(args), desc=desc, disable=not progress))


def _savefig(fig, out_dir: str | Path | None, name: str) -> str | None:
    import matplotlib.pyplot as plt

    path = None
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        path = str(Path(out_dir) / name)
        fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


# --- Fig. 4: pull-in ----------------------------------------------------------------------------

def beams_alone(p: SphereActuator, settle: float = 0.02) -> np.ndarray:
    """x (28,): the beams at rest with the sphere lifted 10 cm away (it never comes back in time)."""
    x = rest(p).copy()
    x[model.XI.start + 2] += 0.1
    x[model.XID] = 0.0
    x = simulate(p, x, settle).x[-1]
    x[model.XI], x[model.XID] = rest(p)[model.XI] + [0.0, 0.0, 0.1], 0.0
    return x


def pull_in_run(p: SphereActuator, volt: float, width: float = 5e-3, duration: float = 10e-3,
                with_sphere: bool = True, trace: bool = False) -> dict:
    """The same rectangular pulse ``volt`` (V) for ``width`` s on all beams (Fig. 4).

    Pull-in: a beam's rear end reaches the insulated ground plate (s_R <= 0,
    eq. 23) while the voltage is on. Returns pulled_in, t_pull_in_ms, the
    largest sphere lift lift_um (above rest), flight (all tips off the
    sphere at some time), phi_max_mrad; with ``trace`` the arrays t (s),
    phi (n, 4) rad, z (n, 4) m, sphere_z (n,) m.
    """
    x0 = rest(p) if with_sphere else beams_alone(p)
    te = np.linspace(0.0, duration, int(round(duration / 2e-5)) + 1)
    sim = simulate(p, x0, duration, RectPulses.same(volt, width), t_eval=te)
    bottom = p.z_G + p.d_iso
    on = sim.t < width
    hit = np.nonzero(on & (sim.x[:, model.Z].min(axis=1) <= bottom))[0]
    out = {"voltage_v": float(volt), "pulled_in": bool(hit.size), "t_pull_in_ms":
           float(1e3 * sim.t[hit[0]]) if hit.size else None,
           "phi_max_mrad": float(1e3 * sim.x[:, model.PHI].max())}
    if with_sphere:
        zs = sim.x[:, model.XI.start + 2] - x0[model.XI.start + 2]
        s = np.array([model.sphere_overlaps(x, p) for x in sim.x])
        out.update(lift_um=float(1e6 * zs.max()), flight=bool(np.any(np.all(s > 0, axis=1))))
    if trace:
        out["trace"] = {"t": sim.t, "phi": sim.x[:, model.PHI], "z": sim.x[:, model.Z],
                        "sphere_z": sim.x[:, model.XI.start + 2] - x0[model.XI.start + 2]}
    return out


def pull_in_voltage(p: SphereActuator, lo: float, hi: float, tol: float = 0.25, width: float = 5e-3,
                    with_sphere: bool = True) -> tuple[float, float, int]:
    """Bisection of the pull-in voltage in [lo, hi] V (lo must not pull in, hi must): (lo, hi, runs).

    Each run stops at the end of the pulse, when pull-in can no longer start.
    """
    runs = 0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        runs += 1
        if pull_in_run(p, mid, width, width, with_sphere)["pulled_in"]:
            hi = mid
        else:
            lo = mid
    return lo, hi, runs


def pull_in_study(p: SphereActuator, voltages: Sequence[float] = (30, 35, 40, 45, 50, 55, 60, 65, 70),
                  width: float = 5e-3, duration: float = 10e-3, tol: float = 0.25,
                  without_sphere: bool = True, out_dir: str | Path | None = None) -> dict:
    """Fig. 4 sweep plus the bisected pull-in voltage, V, with (and without) the sphere.

    Returns runs (one dict per voltage, see :func:`pull_in_run`),
    pull_in_v (midpoint), pull_in_bracket_v [lo, hi], the same for the beams
    alone (pull_in_alone_v, pull_in_alone_bracket_v, or None), figures.
    """
    runs = [pull_in_run(p, v, width, duration, trace=True) for v in voltages]
    out: dict = {"width_ms": 1e3 * width, "runs": [{k: v for k, v in r.items() if k != "trace"}
                                                   for r in runs]}
    out["pull_in_bracket_v"] = list(_bracket_and_bisect(p, voltages, runs, width, tol, True))
    out["pull_in_v"] = float(np.mean(out["pull_in_bracket_v"]))
    out["pull_in_alone_bracket_v"] = out["pull_in_alone_v"] = None
    if without_sphere:
        alone = [pull_in_run(p, v, width, width, with_sphere=False) for v in voltages]
        out["pull_in_alone_bracket_v"] = list(_bracket_and_bisect(p, voltages, alone, width, tol, False))
        out["pull_in_alone_v"] = float(np.mean(out["pull_in_alone_bracket_v"]))
    out["figures"] = [_plot_pull_in(runs, width, out_dir)]
    return out


def _bracket_and_bisect(p, voltages, runs, width, tol, with_sphere) -> tuple[float, float]:
    below = [v for v, r in zip(voltages, runs) if not r["pulled_in"]]
    above = [v for v, r in zip(voltages, runs) if r["pulled_in"]]
    pulls = lambda v: pull_in_run(p, v, width, width, with_sphere)["pulled_in"]  # noqa: E731
    lo = max(below) if below else min(voltages)
    while not below and lo > 0.0:                  # widen the bracket downwards ...
        lo = max(0.0, lo - 5.0)
        below = [] if pulls(lo) else [lo]
    hi = min(above) if above else max(voltages)
    while not above and hi < 400.0:                # ... or upwards
        hi += 10.0
        above = [hi] if pulls(hi) else []
    if not below or not above or lo > hi:
        raise RuntimeError(f"no single pull-in threshold near {list(voltages)} V")
    lo, hi, _ = pull_in_voltage(p, lo, hi, tol, width, with_sphere)
    return lo, hi


def _plot_pull_in(runs: list[dict], width: float, out_dir) -> str | None:
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    for r in runs:
        tr, lab = r["trace"], f"{r['voltage_v']:g} V"
        ax[0].plot(1e3 * tr["t"], 1e6 * tr["z"][:, 0], label=lab)
        ax[1].plot(1e3 * tr["t"], 1e3 * tr["phi"][:, 0], label=lab)
        ax[2].plot(1e3 * tr["t"], 1e6 * tr["sphere_z"], label=lab)
    ax[0].set_ylabel("beam rear z_S (um)")
    ax[1].set_ylabel("beam angle phi (mrad)")
    ax[2].set_ylabel("sphere height - rest (um)")
    ax[2].set_xlabel("t (ms)")
    for a in ax:
        a.axvline(1e3 * width, color="0.6", lw=0.8, ls="--")
    ax[0].legend(fontsize=7, ncol=3)
    ax[0].set_title("Fig. 4: symmetric rectangular pulses on all beams")
    return _savefig(fig, out_dir, "pull_in.png")


# --- Figs. 5-6: one kick ----------------------------------------------------------------------

def kick_study(p: SphereActuator, alpha: float = 0.0, beta: float = 0.0, kick: Kick = Kick(),
               window: float = WINDOW_S, out_dir: str | Path | None = None) -> dict:
    """One kick from initial rotation (alpha, beta) rad (Figs. 5-6).

    Returns the :func:`run_kick` dict (drift included) plus alpha0_deg,
    beta0_deg, kick (its parameters, s and V), window_ms and figures.
    """
    n0 = surface_normal_xy(np.array([alpha, beta, 0.0]))
    r = run_kick(p, n0, kick, window, trace=True, drift=True)
    tr = r.pop("trace")
    r.update(alpha0_deg=math.degrees(alpha), beta0_deg=math.degrees(beta),
             kick=dataclasses.asdict(kick), window_ms=1e3 * window)
    r["figures"] = [_plot_kick(tr, r, out_dir), _plot_normal(tr, r, kick.action, out_dir)]
    return r


def _plot_kick(tr: dict, r: dict, out_dir) -> str | None:
    plt = _plt()
    t, x = 1e3 * tr["t"], tr["x"]
    fig, ax = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    ax[0].plot(t, np.degrees(x[:, model.PSI][:, :2]))
    ax[0].legend(["alpha", "beta"], fontsize=7)
    ax[0].set_ylabel("rotation (deg)")
    ax[1].plot(t, 1e6 * (x[:, model.XI] - x[0, model.XI]))
    ax[1].legend(["x", "y", "z"], fontsize=7)
    ax[1].set_ylabel("sphere position (um)")
    ax[2].plot(t, 1e3 * x[:, model.PHI])
    ax[2].set_ylabel("beam angle (mrad)")
    ax[3].plot(t, tr["u"])
    ax[3].legend([f"V{k + 1}" for k in range(4)], fontsize=7)
    ax[3].set_ylabel("voltage (V)")
    ax[3].set_xlabel("t (ms)")
    if r["settle_ms"] is not None:
        ax[0].axvline(r["settle_ms"], color="0.5", ls="--", lw=0.8)
    settle = "not settled" if r["settle_ms"] is None else f"settles at {r['settle_ms']:.1f} ms"
    ax[0].set_title(f"Fig. 5: one kick, Psi {r['width_deg']:.3f} deg, {settle}")
    return _savefig(fig, out_dir, "kick.png")


def _plot_normal(tr: dict, r: dict, action: int, out_dir) -> str | None:
    plt = _plt()
    n = np.array([normal_of(x) for x in tr["x"]])
    n0, d = np.array(r["n0"]), action_direction(action)
    fig, ax = plt.subplots(figsize=(5, 5))
    span = max(0.012, 1.3 * np.abs(n - n0).max())
    ax.plot(*np.array([n0 - span * d, n0 + span * d]).T, "k--", lw=0.8, label="ideal direction")
    ax.plot(n[:, 0], n[:, 1], lw=0.9, label="normal")
    ax.plot(*n0, "bo", label="start")
    ax.plot(*r["n1"], "ro", label="end")
    if "drift_dn" in r:
        ax.plot(*(n0 + r["drift_dn"]), "gx", label="no kick (drift)")
    ax.set_xlabel("x_sn")
    ax.set_ylabel("y_sn")
    ax.set_aspect("equal")
    ax.legend(fontsize=7)
    ax.set_title("Fig. 6: surface normal (eq. 53)")
    return _savefig(fig, out_dir, "kick_normal.png")


# --- pulse optimisation (the paper's genetic algorithm) -----------------------------------------

PULSE_BOUNDS = ((0.5e-3, 5e-3), (0.5e-3, 5e-3), (-3e-3, 3e-3))   # s: width_low, width_high, delay


@dataclass(frozen=True)
class RotationObjective:
    """-Psi (deg) of action 0 from zero rotation for z = (width_low, width_high, delay) in s."""

    p: SphereActuator
    v_low: float = V_LOW
    v_high: float = V_HIGH
    window: float = WINDOW_S

    def __call__(self, z: np.ndarray) -> float:
        k = Kick(self.v_low, self.v_high, float(z[0]), float(z[1]), float(z[2]))
        return -run_kick(self.p, (0.0, 0.0), k, self.window)["width_deg"]


def optimise_pulses(p: SphereActuator, *, maxiter: int = 4, popsize: int = 4, seed: int = 1,
                    workers: int = 2, v_low: float = V_LOW, v_high: float = V_HIGH,
                    window: float = WINDOW_S, bounds=PULSE_BOUNDS, out_path: str | Path | None = None,
                    progress: bool = True) -> dict:
    """Maximise the rotation width from zero rotation over (width_low, width_high, delay).

    ``scipy.optimize.differential_evolution`` stands in for the paper's
    genetic algorithm: seeded, ``workers`` processes with deferred updating,
    no polishing (the objective jumps where a pull-in starts or stops).
    Evaluations: popsize x 3 x (maxiter + 1) at most, ~0.5 s CPU each.
    Returns width_low_ms, width_high_ms, delay_ms, width_deg (best Psi),
    start_width_deg (the 2/2/0 ms kick), nfev, nit, history_deg (best per
    generation), seed, maxiter, popsize, wall_s, params_hash, out (JSON file).
    """
    from scipy.optimize import differential_evolution
    from tqdm import tqdm

    warm(p)
    obj = RotationObjective(p, v_low, v_high, window)
    history: list[float] = []
    bar = tqdm(total=maxiter, desc="optimise-pulses", disable=not progress)

    def callback(intermediate_result):
        history.append(-float(intermediate_result.fun))
        bar.update(1)
        bar.set_postfix(width_deg=f"{history[-1]:.4f}")

    wall = time.perf_counter()
    x0 = np.array([2e-3, 2e-3, 0.0])
    res = differential_evolution(obj, bounds, maxiter=maxiter, popsize=popsize, seed=seed,
                                 workers=workers, updating="deferred", polish=False, x0=x0,
                                 callback=callback, tol=0.0)
    bar.close()
    out = {"width_low_ms": 1e3 * res.x[0], "width_high_ms": 1e3 * res.x[1], "delay_ms": 1e3 * res.x[2],
           "width_deg": -float(res.fun), "start_width_deg": -obj(x0), "nfev": int(res.nfev),
           "nit": int(res.nit), "history_deg": history, "seed": seed, "maxiter": maxiter,
           "popsize": popsize, "v_low": v_low, "v_high": v_high, "window_ms": 1e3 * window,
           "bounds_ms": (1e3 * np.asarray(bounds)).tolist(), "wall_s": time.perf_counter() - wall,
           "params_hash": params_hash(p)}
    if out_path is not None:
        Path(out_path).parent.mkdir(parents=True, exist_ok=True)
        Path(out_path).write_text(json.dumps(out, indent=1))
        out["out"] = str(out_path)
    return out


# --- Figs. 7-8: voltage offsets ----------------------------------------------------------------

def sector_grid(n_points: int, extent: float, strict: bool = False) -> list[tuple[float, float]]:
    """Normals (x_sn, y_sn) of the square grid linspace(-extent, extent, n_points)^2 in the sector.

    ``strict`` drops the points on the mirror line y = -x.
    """
    g = np.linspace(-extent, extent, n_points)
    pts = [(float(x), float(y)) for x in g for y in g if in_sector((x, y))]
    return [q for q in pts if not (strict and abs(q[0] + q[1]) < 1e-12)]


def find_offset(p: SphereActuator, n0: Sequence[float], scan: Sequence[float] = (0.0, 4.0, 8.0, 12.0),
                window: float = WINDOW_S, tol_v: float = 0.1, max_refine: int = 4) -> dict:
    """v_off (V) on beam 1 that zeroes the kick's sideways error at a sector state n0 (2,).

    Scans ``scan`` (V), then bisects the first sign change of ``perp`` down
    to ``tol_v``. The outcome jumps where a beam's pull-in starts earlier or
    later, so a sign change may be a jump: the answer is the evaluated
    offset with the smallest |perp|, ``converged`` if that is below 10 % of
    |perp| at 0 V. Returns n0, v_off, perp, perp0, width_deg, converged, evals.
    """
    evals: list[tuple[float, dict]] = []

    def f(v: float) -> float:
        r = run_kick(p, n0, Kick(v_off=v), window)
        evals.append((v, r))
        return r["perp"]

    vals = [f(v) for v in scan]
    for (a, fa), (b, fb) in zip(zip(scan, vals), zip(scan[1:], vals[1:])):
        if fa * fb < 0:
            for _ in range(max_refine):
                if b - a <= tol_v:
                    break
                m = 0.5 * (a + b)
                fm = f(m)
                (a, fa), (b, fb) = ((a, fa), (m, fm)) if fa * fm < 0 else ((m, fm), (b, fb))
            break
    v, best = min(evals, key=lambda e: abs(e[1]["perp"]))
    perp0 = evals[0][1]["perp"]
    return {"n0": [float(n0[0]), float(n0[1])], "v_off": float(v), "perp": best["perp"],
            "perp0": perp0, "width_deg": best["width_deg"], "dn": best["dn"],
            "converged": bool(abs(best["perp"]) <= 0.1 * abs(perp0)), "evals": len(evals)}


def _offset_task(args):
    p, n0, scan, window = args
    return find_offset(p, n0, scan, window)


def offset_lookup(table: dict, n: Sequence[float]) -> tuple[float, int]:
    """(v_off V, offset_beam 0/1) for action 0 at any normal n (2,) from a sector table (Fig. 7a).

    Nearest computed sector point after mirroring into the sector; beam 2
    (index 1) takes the offset when n lies outside the sector.
    """
    beam = 0 if in_sector(n) else 1
    q = np.asarray(n if beam == 0 else mirror_normal(n))
    pts = np.array([e["n0"] for e in table["points"]])
    i = int(np.argmin(np.sum((pts - q) ** 2, axis=1)))
    return float(table["points"][i]["v_off"]), beam


def map_offset_outcome(n0: Sequence[float], dn: Sequence[float], mirror: bool, turns: int
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The state and normal change that Fig. 7 predicts from a computed sector result (n0, dn).

    Mirror at y = -x first (offset moves beam 1 -> 2), then turn by turns x
    (-90 deg) (the action and the offset beam roll with it).
    """
    n0, dn = np.asarray(n0, float), np.asarray(dn, float)
    if mirror:
        n0, dn = mirror_normal(n0), mirror_normal(dn)
    return rotate_normal(n0, turns), rotate_normal(dn, turns)


def verify_symmetry(p: SphereActuator, entry: dict, window: float = WINDOW_S, workers: int = 2,
                    cases: Sequence[tuple[bool, int]] = ((True, 0), (False, 1), (True, 2), (False, 3)),
                    progress: bool = False) -> dict:
    """Simulate mapped copies of one sector result directly and compare with the mapping.

    ``entry``: a :func:`find_offset` dict. For each (mirror, turns) case the
    state and the kick (action ``turns``, offset on beam 2 when mirrored,
    rolled) are mapped and simulated; returns max_error (largest |dn
    simulated - dn mapped|, normal units), relative (over |dn|), cases.
    """
    jobs, expect = [], []
    for mirror, turns in cases:
        n0, dn = map_offset_outcome(entry["n0"], entry["dn"], mirror, turns)
        jobs.append((tuple(n0), Kick(v_off=entry["v_off"], offset_beam=int(mirror), action=turns)))
        expect.append(dn)
    got = map_kicks(p, jobs, window, workers, progress, desc="symmetry")
    errs = [float(np.linalg.norm(np.array(g["dn"]) - e)) for g, e in zip(got, expect)]
    return {"max_error": max(errs), "relative": max(errs) / float(np.linalg.norm(entry["dn"])),
            "cases": [{"mirror": m, "turns": t, "error": e} for (m, t), e in zip(cases, errs)]}


def offset_study(p: SphereActuator, n_points: int = 3, extent: float = math.sin(math.radians(20.0)),
                 scan: Sequence[float] = (0.0, 4.0, 8.0, 12.0), window: float = WINDOW_S,
                 workers: int = 2, verify: bool = True, progress: bool = True,
                 out_dir: str | Path | None = None) -> dict:
    """Lookup table v_off over the sector of a square grid of normals (Figs. 7-8).

    Points on the mirror line get v_off = 0 without simulation (the kick is
    symmetric there). Returns points (one :func:`find_offset` dict each),
    grid (n_points, extent), table_full (v_off, beam on the whole square,
    mapped), symmetry (:func:`verify_symmetry` on the first point with the
    largest |perp0|, if ``verify``), figures, and offsets.json in out_dir.
    """
    pts = sector_grid(n_points, extent, strict=True)
    args = [(p, q, tuple(scan), window) for q in pts]
    if workers > 1 and len(args) > 1:
        from tqdm import tqdm
        with pool(p, workers) as ex:
            found = list(tqdm(ex.map(_offset_task, args), total=len(args), desc="offsets",
                              disable=not progress))
    else:
        found = [_offset_task(a) for a in args]
    line = [{"n0": list(q), "v_off": 0.0, "on_mirror_line": True}
            for q in sector_grid(n_points, extent) if abs(q[0] + q[1]) < 1e-12]
    table = {"points": found + line, "grid": {"n_points": n_points, "extent": extent},
             "window_ms": 1e3 * window, "scan_v": list(scan), "params_hash": params_hash(p)}
    g = np.linspace(-extent, extent, n_points)
    table["table_full"] = [[list(offset_lookup(table, (x, y))) for x in g] for y in g]
    table["symmetry"] = None
    if verify and found:
        probe = max(found, key=lambda e: abs(e["perp0"]))
        table["symmetry"] = verify_symmetry(p, probe, window, workers)
    table["figures"] = [_plot_offsets(table, g, out_dir)]
    if out_dir is not None:
        (Path(out_dir) / "offsets.json").write_text(json.dumps(table, indent=1))
        table["out"] = str(Path(out_dir) / "offsets.json")
    return table


def _plot_offsets(table: dict, g: np.ndarray, out_dir) -> str | None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for row, y in zip(table["table_full"], g):
        for (v, beam), x in zip(row, g):
            ax.plot(x, y, "o" if beam == 0 else "s", color="C0" if beam == 0 else "C1")
            ax.annotate(f"{v:.1f}", (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    for e in table["points"]:
        if "dn" in e:
            ax.arrow(*e["n0"], *(10 * np.array(e["dn"])), width=0.002, color="C3")
    ax.plot([-g[-1], g[-1]], [g[-1], -g[-1]], "k--", lw=0.8)
    ax.set_xlabel("x_sn")
    ax.set_ylabel("y_sn")
    ax.set_aspect("equal")
    ax.set_title("v_off (V): o beam 1, s beam 2 (mirrored); arrows 10 x dn")
    return _savefig(fig, out_dir, "offsets.png")


# --- Fig. 10: rotation width against voltage ----------------------------------------------------

def width_curve(p: SphereActuator, alphas_deg: Sequence[float] = (0.0, 20.0, 35.0),
                voltages: Sequence[float] = (40, 45, 50, 55, 60, 65, 70, 75, 80),
                window: float = WINDOW_S, workers: int = 2, progress: bool = True,
                out_dir: str | Path | None = None) -> dict:
    """Rotation of action 0 for V3 = V4 in ``voltages`` (V) from alpha in ``alphas_deg`` (deg).

    The plotted width is along_deg, the rotation along the kick direction
    (Psi cos(direction error)): from a turned sphere much of the motion is
    sideways (drift towards zero rotation), where the sign of Psi says little.
    Returns curves: {alpha: [{voltage_v, along_deg, width_deg,
    direction_error_deg, settle_ms}, ...]}, window_ms, figures.
    """
    jobs = [(tuple(surface_normal_xy(np.array([math.radians(a), 0.0, 0.0]))), Kick(v_high=float(v)))
            for a in alphas_deg for v in voltages]
    res = map_kicks(p, jobs, window, workers, progress, desc="width-curve")
    curves: dict[str, list] = {}
    for (a, v), r in zip([(a, v) for a in alphas_deg for v in voltages], res):
        curves.setdefault(f"{a:g}", []).append(
            {"voltage_v": float(v), "along_deg": r["along_deg"], "width_deg": r["width_deg"],
             "direction_error_deg": r["direction_error_deg"], "settle_ms": r["settle_ms"]})
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for a, rows in curves.items():
        ax.plot([r["voltage_v"] for r in rows], [r["along_deg"] for r in rows], "o-",
                label=f"alpha = {a} deg")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("V3 = V4 (V)")
    ax.set_ylabel("rotation along the kick direction (deg)")
    ax.legend()
    ax.set_title("Fig. 10: rotation width of one kick (V1 = V2 = 35 V)")
    return {"curves": curves, "window_ms": 1e3 * window,
            "figures": [_savefig(fig, out_dir, "width_curve.png")]}
