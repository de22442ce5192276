"""Motion primitives and the discrete sphere model x_{t+1} = f(x_t, a_t) of eq. (52), no rclpy.

State x_t: the surface normal n = (x_sn, y_sn) of eq. (53) (or Cardan
angles alpha, beta in rad). Actions a = 0..3 and the symmetry of Fig. 7 are
those of :mod:`kickcatch_ros.sphere.geometry`: action 0 puts v_low on
beams 1-2 and the high voltage ``u_k_to_voltage(u_K)`` on beams 3-4, for
``width_low``/``width_high`` s after ``delay``; action a is that turned by
a x (-90 deg).

Generation (:func:`build_primitives`): for the square grid
``linspace(-extent, extent, n_points)^2`` of normals and the intensities
``u_k``, only action 0 from the sector y_sn >= -x_sn is simulated (full
model, one kick of ``window`` s from a resting sphere); the rest of the
square follows by mirroring, the other actions by turning. Points run on
``workers`` processes; each finished point is appended to
``sphere_primitives_<hash>.jsonl`` at once, so an interrupted build resumes
where it stopped. The hash covers every model parameter and the grid and
pulse settings. When all points are done the table is written to
``sphere_primitives_<hash>.npz`` for :meth:`DiscreteSphereModel.from_file`.

The discrete model interpolates the normal change dn (2,) linearly over
(x_sn, y_sn, u_K) with ``scipy.interpolate.RegularGridInterpolator``, as the
paper's "linearly interpolated lookup table" (Section 5); queries outside the
grid are clipped to it. A table of one intensity ignores u_K.

Loading (the plant's discrete fidelity): :func:`load_table` reads a table
once per process and file version into a :class:`PrimitiveTable` (the
discrete model, its grid and the interpolated settle times);
:func:`default_table` builds the default grid's table on first use.
"""
from __future__ import annotations

import dataclasses
import json
import time
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from kickcatch_ros.sphere import experiments as ex
from kickcatch_ros.sphere import geometry as geo
from kickcatch_ros.sphere.kinematics import surface_normal_xy
from kickcatch_ros.sphere.params import SphereActuator

N_ACTIONS = 4


@dataclass(frozen=True)
class PrimitiveGrid:
    """Grid and kick settings of a primitive table. Normals unitless, s, V.

    The default is small: 15 sector points at full intensity, ~8 s CPU (a
    grid spacing of 0.175, 10 deg). Section 5's workspace |n| <= 0.44 and the
    rotation width control need e.g. ``n_points`` 9, ``extent`` 0.45 and
    ``u_k`` (0.25, 0.5, 0.75, 1.0): 164 kicks, ~90 s CPU.
    """

    n_points: int = 5
    extent: float = 0.35
    u_k: tuple[float, ...] = (1.0,)
    window: float = ex.WINDOW_S
    presettle: float = ex.PRESETTLE_S
    v_low: float = ex.V_LOW
    v_max: float = ex.V_HIGH
    width_low: float = 2e-3
    width_high: float = 2e-3
    delay: float = 0.0

    @property
    def axis(self) -> np.ndarray:
        """Grid values of x_sn and of y_sn, shape (n_points,)."""
        return np.linspace(-self.extent, self.extent, self.n_points)

    def points(self) -> list[tuple[int, int, int]]:
        """(i, j, m) of the sector points: x_sn = axis[i], y_sn = axis[j], u_K = u_k[m]."""
        a = self.axis
        return [(i, j, m) for i in range(self.n_points) for j in range(self.n_points)
                if geo.in_sector((a[i], a[j])) for m in range(len(self.u_k))]

    def kick(self, u_k: float, v_off: float = 0.0) -> ex.Kick:
        """Action-0 kick of intensity u_K with v_off (V) on beam 1."""
        return ex.Kick(self.v_low, ex.u_k_to_voltage(u_k, self.v_low, self.v_max), self.width_low,
                       self.width_high, self.delay, v_off, 0, 0)


def cache_key(p: SphereActuator, grid: PrimitiveGrid, offsets: dict | None = None) -> str:
    """Hash of the parameters, the grid and the offsets (their sector points) in use."""
    off = None if offsets is None else [[e["n0"], e["v_off"]] for e in offsets["points"]]
    return ex.params_hash(p, {"grid": dataclasses.asdict(grid), "offsets": off})


def cache_paths(cache_dir: str | Path, key: str) -> tuple[Path, Path]:
    """(progress .jsonl, finished .npz) of a key."""
    base = Path(cache_dir) / f"sphere_primitives_{key}"
    return base.with_suffix(".jsonl"), base.with_suffix(".npz")


def _read_progress(path: Path, key: str) -> dict[tuple[int, int, int], dict]:
    """Finished records of a progress file; drops a torn last line so appends stay valid."""
    if not path.exists():
        return {}
    text = path.read_text()
    lines = text.split("\n")
    done, good = {}, []
    for ln in lines:
        try:
            rec = json.loads(ln)
        except json.JSONDecodeError:
            continue
        if rec.get("kind") == "header":
            if rec.get("key") != key:
                raise ValueError(f"{path} belongs to key {rec.get('key')}, not {key}")
        else:
            done[tuple(rec["ijm"])] = rec
        good.append(ln)
    clean = "".join(g + "\n" for g in good)
    if clean != text:
        path.write_text(clean)
    return done


def _task(args) -> tuple[tuple[int, int, int], dict]:
    p, grid, ijm, n0, kick = args
    r = ex.run_kick(p, n0, kick, grid.window, presettle=grid.presettle)
    return ijm, {"ijm": list(ijm), "n0_target": list(n0), "n0": r["n0"], "dn": r["dn"],
                 "v_off": kick.v_off, "width_deg": r["width_deg"], "settle_ms": r["settle_ms"],
                 "cpu_s": r["cpu_s"]}


def build_primitives(p: SphereActuator, grid: PrimitiveGrid = PrimitiveGrid(),
                     cache_dir: str | Path = "out/sphere", *, workers: int = 2,
                     offsets: dict | None = None, progress: bool = True,
                     stop_after: int | None = None) -> dict:
    """Simulate the missing sector points of ``grid``; write the .npz when all are done.

    ``offsets``: an :func:`experiments.offset_study` table; its v_off (at
    the nearest computed sector point) is added to beam 1. ``stop_after``:
    stop once this many new points are finished (an interruption, for
    tests). Returns key, jsonl, npz (None until complete), total, skipped
    (found in the cache), computed (list of [i, j, m] simulated now),
    complete, wall_s, kicks_per_s (computed / wall_s), cpu_s_per_kick
    (in the workers), workers.
    """
    from tqdm import tqdm

    key = cache_key(p, grid, offsets)
    jsonl, npz = cache_paths(cache_dir, key)
    jsonl.parent.mkdir(parents=True, exist_ok=True)
    done = _read_progress(jsonl, key)
    if not jsonl.exists():
        jsonl.write_text(json.dumps({"kind": "header", "key": key, "grid": dataclasses.asdict(grid),
                                     "params": ex.params_hash(p)}) + "\n")
    pts = grid.points()
    todo = [ijm for ijm in pts if ijm not in done]
    a = grid.axis
    args = []
    for i, j, m in todo:
        v_off = ex.offset_lookup(offsets, (a[i], a[j]))[0] if offsets else 0.0
        args.append((p, grid, (i, j, m), (float(a[i]), float(a[j])), grid.kick(grid.u_k[m], v_off)))
    computed: list[list[int]] = []
    cpu: list[float] = []
    wall = time.perf_counter()
    with jsonl.open("a") as fh, tqdm(total=len(pts), initial=len(done), desc="primitives",
                                     disable=not progress) as bar:
        def keep(ijm, rec):
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            done[ijm] = rec
            computed.append(list(ijm))
            cpu.append(rec["cpu_s"])
            bar.update(1)

        if workers <= 1:
            for a_ in args:
                if stop_after is not None and len(computed) >= stop_after:
                    break
                keep(*_task(a_))
        else:
            _run_pool(p, args, workers, keep, stop_after, computed)
    wall = time.perf_counter() - wall
    complete = all(ijm in done for ijm in pts)
    if complete:
        _write_table(npz, grid, key, done)
    return {"key": key, "jsonl": str(jsonl), "npz": str(npz) if complete else None, "total": len(pts),
            "skipped": len(pts) - len(todo), "computed": computed, "complete": complete,
            "wall_s": wall, "kicks_per_s": len(computed) / wall if computed else None,
            "cpu_s_per_kick": float(np.mean(cpu)) if cpu else None, "workers": workers}


def _run_pool(p, args, workers, keep, stop_after, computed) -> None:
    """Keep ``workers`` tasks in flight; hand each result to ``keep`` as it finishes."""
    with ex.pool(p, workers) as pool:
        queue = list(args)
        running = set()
        try:
            while queue or running:
                while queue and len(running) < workers:
                    running.add(pool.submit(_task, queue.pop(0)))
                finished, running = wait(running, return_when=FIRST_COMPLETED)
                for f in finished:
                    keep(*f.result())
                if stop_after is not None and len(computed) >= stop_after:
                    break
        finally:
            for f in running:
                f.cancel()


def _write_table(path: Path, grid: PrimitiveGrid, key: str, done: dict) -> None:
    n, m = grid.n_points, len(grid.u_k)
    delta = np.full((n, n, m, 2), np.nan)
    settle = np.full((n, n, m), np.nan)
    for (i, j, k), rec in done.items():
        delta[i, j, k] = rec["dn"]
        settle[i, j, k] = np.nan if rec["settle_ms"] is None else rec["settle_ms"]
    for i in range(n):
        for j in range(n):
            if np.isnan(delta[i, j, 0, 0]):          # outside the sector: Fig. 7a mirror
                delta[i, j] = [geo.mirror_normal(d) for d in delta[n - 1 - j, n - 1 - i]]
                settle[i, j] = settle[n - 1 - j, n - 1 - i]
    np.savez(path, axis=grid.axis, u_k=np.asarray(grid.u_k, float), delta=delta, settle_ms=settle,
             key=key, grid=json.dumps(dataclasses.asdict(grid)))


class DiscreteSphereModel:
    """x_{t+1} = x_t + dn(x_t, a, u_K) (eq. 52) from a primitive table.

    ``axis`` (n,) grid of x_sn and y_sn, ``u_k`` (m,) intensities, ``delta``
    (n, n, m, 2) normal change of action 0 at (axis[i], axis[j], u_k[k]).
    """

    def __init__(self, axis: np.ndarray, u_k: np.ndarray, delta: np.ndarray, meta: dict | None = None):
        from scipy.interpolate import RegularGridInterpolator

        self.axis, self.u_k, self.delta = np.asarray(axis), np.asarray(u_k), np.asarray(delta)
        self.meta = meta or {}
        if len(self.u_k) == 1:
            self._interp = RegularGridInterpolator((self.axis, self.axis), self.delta[:, :, 0])
        else:
            self._interp = RegularGridInterpolator((self.axis, self.axis, self.u_k), self.delta)

    @classmethod
    def from_file(cls, path: str | Path) -> "DiscreteSphereModel":
        """Load a table written by :func:`build_primitives` (.npz)."""
        with np.load(path) as z:
            meta = {"key": str(z["key"]), "grid": json.loads(str(z["grid"]))}
            return cls(z["axis"], z["u_k"], z["delta"], meta)

    @staticmethod
    def sigma_deg(action: int) -> float:
        """Ideal kick direction sigma_a, deg (eq. 58)."""
        return geo.action_sigma_deg(action)

    def delta_n(self, n: Sequence[float], action: int, u_k: float) -> np.ndarray:
        """Normal change (2,) of ``action`` (0..3) with intensity u_K from normal n (2,)."""
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"action must be 0..{N_ACTIONS - 1}, got {action}")
        q = geo.rotate_normal(n, -action)                   # into the action-0 frame
        lim = self.axis[-1]
        q = np.clip(q, -lim, lim)
        u = float(np.clip(u_k, self.u_k[0], self.u_k[-1]))
        d = self._interp(np.array([*q, u] if len(self.u_k) > 1 else q))[0]
        return geo.rotate_normal(d, action)

    def step(self, x: Sequence[float], action: int, u_k: float = 1.0, *, angles: bool = False) -> np.ndarray:
        """x_{t+1} (2,): the normal after one kick, or (alpha, beta) rad if ``angles``."""
        n = surface_normal_xy(np.array([x[0], x[1], 0.0])) if angles else np.asarray(x, float)
        n1 = n + self.delta_n(n, action, u_k)
        return np.array(geo.angles_from_normal(n1)) if angles else n1

    def rotation_width_deg(self, n: Sequence[float], action: int, u_k: float = 1.0) -> float:
        """Psi (deg, signed) of one kick from n (2,)."""
        return geo.rotation_width_deg(n, n + self.delta_n(n, action, u_k), action)


# --- loaded tables ------------------------------------------------------------------------------

@dataclass
class PrimitiveTable:
    """A loaded primitive table: the discrete model, its grid and settle times."""

    model: DiscreteSphereModel
    grid: PrimitiveGrid
    settle_ms: np.ndarray | None        # (n, n, m) or None
    path: str

    def __post_init__(self):
        from scipy.interpolate import RegularGridInterpolator

        self._settle = None
        if self.settle_ms is not None:
            s = np.where(np.isfinite(self.settle_ms), self.settle_ms, 1e3 * self.grid.window)
            ax, u = self.model.axis, self.model.u_k
            self._settle = (RegularGridInterpolator((ax, ax), s[:, :, 0]) if len(u) == 1 else
                            RegularGridInterpolator((ax, ax, u), s))

    def settle_s(self, n: Sequence[float], action: int, u_k: float) -> float:
        """Settle time (s) of a kick: the table's, interpolated like dn; else its window."""
        if self._settle is None:
            return self.grid.window
        lim = self.model.axis[-1]
        q = np.clip(geo.rotate_normal(n, -action), -lim, lim)
        u = float(np.clip(u_k, self.model.u_k[0], self.model.u_k[-1]))
        val = float(self._settle(np.array([*q, u] if len(self.model.u_k) > 1 else q))[0])
        return min(max(1e-3 * val, 0.0), self.grid.window)

    def covers(self, n: Sequence[float], action: int) -> bool:
        q = geo.rotate_normal(n, -action)
        return bool(np.all(np.abs(q) <= self.model.axis[-1] + 1e-12))


_TABLES: dict[tuple[str, float], PrimitiveTable] = {}


def load_table(path: str | Path) -> PrimitiveTable:
    """Load (once per process and file version) a primitive table written by build_primitives."""
    path = Path(path).resolve()
    key = (str(path), path.stat().st_mtime)
    if key not in _TABLES:
        m = DiscreteSphereModel.from_file(path)
        g = dict(m.meta.get("grid", {}))
        if "u_k" in g:
            g["u_k"] = tuple(g["u_k"])
        with np.load(path) as z:
            settle = np.asarray(z["settle_ms"], float) if "settle_ms" in z.files else None
        _TABLES[key] = PrimitiveTable(m, PrimitiveGrid(**g), settle, str(path))
    return _TABLES[key]


def default_table(p: SphereActuator, cache_dir: str | Path) -> PrimitiveTable:
    """The default PrimitiveGrid table in ``cache_dir``, built on first use (~8 s CPU)."""
    grid = PrimitiveGrid()
    _, npz = cache_paths(cache_dir, cache_key(p, grid))
    if not npz.exists():
        out = build_primitives(p, grid, cache_dir, workers=2, progress=False)
        if not out["complete"]:
            raise RuntimeError(f"primitive table {npz} could not be built")
    return load_table(npz)


def plot_table(model: DiscreteSphereModel, out_dir: str | Path | None,
               u_k: float | None = None) -> str | None:
    """Arrows of dn (x 10) of all four actions over the grid at intensity u_K (default: largest)."""
    plt = ex._plt()
    u = model.u_k[-1] if u_k is None else u_k
    fig, ax = plt.subplots(figsize=(6, 6))
    g = model.axis
    for a in range(N_ACTIONS):
        d = np.array([[model.delta_n((x, y), a, u) for x in g] for y in g])
        xx, yy = np.meshgrid(g, g)
        ax.quiver(xx, yy, d[..., 0], d[..., 1], color=f"C{a}", angles="xy", scale_units="xy",
                  scale=0.1, width=0.004, label=f"action {a} (sigma {geo.action_sigma_deg(a):.0f} deg)")
    ax.plot([g[0], g[-1]], [g[-1], g[0]], "k--", lw=0.6)
    ax.set_xlabel("x_sn")
    ax.set_ylabel("y_sn")
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(f"Discrete model (52): dn x 10, u_K = {u:g}")
    return ex._savefig(fig, out_dir, "primitives.png")


def full_model_step(p: SphereActuator, n: Sequence[float], action: int, u_k: float,
                    grid: PrimitiveGrid = PrimitiveGrid(), offsets: dict | None = None) -> np.ndarray:
    """The normal (2,) after one kick of the full model from a resting sphere at n (2,), no table."""
    v_off, beam = ex.offset_lookup(offsets, geo.rotate_normal(n, -action)) if offsets else (0.0, 0)
    k = dataclasses.replace(grid.kick(u_k, v_off), offset_beam=beam, action=action)
    r = ex.run_kick(p, n, k, grid.window, presettle=grid.presettle)
    return np.asarray(r["n1"])


__all__ = ["PrimitiveGrid", "DiscreteSphereModel", "PrimitiveTable", "build_primitives", "cache_key",
           "cache_paths", "default_table", "full_model_step", "load_table", "plot_table", "N_ACTIONS"]
