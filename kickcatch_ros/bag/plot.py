"""Paper-style figures from a bag (matplotlib, Agg backend).

- Magnetic actuator, laid out as Figure 7 of Olbrich et al. 2021: top panel the
  measured proof-mass position z (mm) over time (ms), bottom panel the sum of
  squared coil currents sum_k i_k^2 (mA^2), from ``magnetic/position`` and
  ``magnetic/currents`` (any namespace), dashed beside them each plan the
  controller executed (``magnetic/controller/plan``: its position and predicted
  currents from the stamp at which tracking started). Time is the sample stamp
  (``header.stamp``), relative to the first sample.
- Rotating sphere, laid out as Figures 13-15 of Olbrich et al. 2022: top the
  measured mirror normal's (x_sn, y_sn) path (``sphere/normal``) with the rest
  after each kick and the reference (``sphere/controller/kick``), bottom the
  squared error angle Phi^2 after each kick.

Each figure is written as PDF and PNG (300 dpi), single-column size.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from kickcatch_ros.bag.reader import Bag  # noqa: E402

STYLE = {"font.family": "serif", "font.size": 8, "axes.labelsize": 8, "legend.fontsize": 7,
         "xtick.labelsize": 7, "ytick.labelsize": 7, "lines.linewidth": 0.9,
         "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.5,
         "savefig.bbox": "tight", "savefig.dpi": 300}
SIZE = (3.5, 3.2)  # inches: one journal column


def _find(topics, suffix: str) -> str | None:
    return next((t for t in sorted(topics) if t.endswith("/" + suffix) or t == suffix), None)


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _series(bag: Bag, topic: str, value) -> tuple[np.ndarray, np.ndarray]:
    """(t in s, value) per sample, first message of each stamp (lock-step repeats dropped)."""
    seen: dict[float, float] = {}
    for m in bag.messages([topic]):
        msg = bag.decode(m)
        seen.setdefault(_stamp_s(msg), value(msg))
    t = np.array(sorted(seen))
    return t, np.array([seen[k] for k in t])


def _save(fig, out_dir: Path, stem: str) -> list[str]:
    paths = [out_dir / f"{stem}.pdf", out_dir / f"{stem}.png"]
    for p in paths:
        fig.savefig(p)
    plt.close(fig)
    return [str(p) for p in paths]


def plot_magnetic(bag: Bag, out_dir: Path) -> dict:
    """Position and sum of squared currents over time; {status, files, samples}."""
    topics = bag.topics()
    pos, cur = _find(topics, "magnetic/position"), _find(topics, "magnetic/currents")
    if pos is None and cur is None:
        return _placeholder(out_dir, "magnetic_actuator", "no magnetic actuator topics "
                            "(magnetic/position, magnetic/currents) in this bag")
    with plt.rc_context(STYLE):
        fig, (ax_z, ax_i) = plt.subplots(2, 1, sharex=True, figsize=SIZE)
        t0, n = None, 0
        if pos is not None:
            t, z = _series(bag, pos, lambda m: m.position)
            t0 = t[0] if t.size else 0.0
            ax_z.plot((t - t0) * 1e3, z * 1e3, color="k")
            n = t.size
        if cur is not None:
            t, i2 = _series(bag, cur, lambda m: float(np.sum(np.square(m.current))))
            t0 = t[0] if t0 is None and t.size else (t0 or 0.0)
            ax_i.plot((t - t0) * 1e3, i2 * 1e6, color="k")
        plans = _plans(bag, _find(topics, "magnetic/controller/plan"))
        for t_track, traj in plans:
            tp = (t_track + traj.t - (t0 or 0.0)) * 1e3
            ax_z.plot(tp, traj.z * 1e3, "--", color="tab:orange")
            ax_i.plot(tp, np.sum(np.square(traj.i_pred), axis=1) * 1e6, "--", color="tab:orange")
        if plans:
            ax_z.plot([], [], "--", color="tab:orange", label="plan")
            ax_z.plot([], [], color="k", label="measured")
            ax_z.legend(loc="best")
        ax_z.set_ylabel(r"position $z$ / mm")
        ax_i.set_ylabel(r"$\sum_k i_k^2$ / mA$^2$")
        ax_i.set_xlabel(r"time $t$ / ms")
        fig.align_ylabels()
        files = _save(fig, out_dir, "magnetic_actuator")
    return {"status": "plotted", "files": files, "samples": int(n), "plans": len(plans),
            "topics": [t for t in (pos, cur) if t]}


class _Plan(NamedTuple):
    """What the figure draws of a ReferenceTrajectory: times s, positions m, currents A."""

    t: np.ndarray          # (N,)
    z: np.ndarray          # (N,)
    i_pred: np.ndarray     # (N, n_coils)


def _plan_from_msg(msg) -> _Plan:
    """A decoded kickcatch_interfaces/ReferenceTrajectory as arrays; ValueError if the fields
    do not make a trajectory (the checks of kickcatch_ros.magnetic.trajectory.Trajectory)."""
    n_coils = int(msg.n_coils)
    t = np.asarray(msg.time, dtype=float)
    cur = np.asarray(msg.current, dtype=float)
    if n_coils < 1 or cur.size != n_coils * len(t):
        raise ValueError(f"trajectory has {cur.size} currents for {len(t)} samples x "
                         f"{n_coils} coils")
    fields = {k: np.asarray(getattr(msg, k), dtype=float)
              for k in ("position", "velocity", "acceleration", "jerk")}
    if any(np.shape(v) != t.shape for v in fields.values()):
        raise ValueError(f"trajectory fields must have {len(t)} samples")
    if len(t) < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("trajectory needs at least two increasing sample times")
    if not all(np.all(np.isfinite(v)) for v in (t, cur, *fields.values())):
        raise ValueError("trajectory fields are not finite")
    return _Plan(t, fields["position"], cur.reshape(len(t), n_coils))


def _plans(bag: Bag, topic: str | None) -> list:
    """[(t_track s, _Plan)] of each executed plan in the bag (none without the topic)."""
    if topic is None:
        return []
    out = []
    for m in bag.messages([topic]):
        msg = bag.decode(m)
        try:
            out.append((_stamp_s(msg), _plan_from_msg(msg)))
        except ValueError:
            continue            # a malformed plan is left out of the figure, not fatal
    return out


def plot_sphere(bag: Bag, out_dir: Path) -> dict:
    """Figs. 13-15 style: the measured normal's (x_sn, y_sn) path with the kicks' rests and the
    reference, and the squared error angle after each kick; {status, files, samples, kicks}."""
    topics = bag.topics()
    normal, kick = _find(topics, "sphere/normal"), _find(topics, "sphere/controller/kick")
    if normal is None and kick is None:
        return _placeholder(out_dir, "sphere", "no sphere topics (sphere/normal, "
                            "sphere/controller/kick) in this bag")
    kicks = [bag.decode(m) for m in bag.messages([kick])] if kick else []
    kicks = [k for k in kicks if k.kick]
    with plt.rc_context(STYLE):
        fig, (ax_n, ax_e) = plt.subplots(2, 1, figsize=(SIZE[0], 2 * SIZE[1]))
        n = 0
        if normal is not None:
            _, xy = _series(bag, normal, lambda m: (m.vector.x, m.vector.y))
            n = len(xy)
            if n:
                xy = np.stack(xy)
                ax_n.plot(xy[:, 0], xy[:, 1], color="0.55", lw=0.5, label="measured normal")
        if kicks:
            rest = np.array([[k.normal_after.x, k.normal_after.y] for k in kicks])
            ref = np.array([[k.reference.x, k.reference.y] for k in kicks])
            ax_n.plot(rest[:, 0], rest[:, 1], "o", color="tab:blue", ms=2, label="rest after a kick")
            ax_n.plot(ref[:, 0], ref[:, 1], "x--", color="k", lw=0.7, ms=5, label="reference")
            ax_e.semilogy(np.arange(1, len(kicks) + 1), [k.phi_after ** 2 for k in kicks], "o-",
                          color="tab:blue", ms=2)
        ax_n.set(xlabel=r"$x_{sn}$", ylabel=r"$y_{sn}$")
        ax_n.set_aspect("equal", adjustable="datalim")
        ax_n.legend(loc="best")
        ax_e.set(xlabel="kick", ylabel=r"$\Phi^2$ after the kick / rad$^2$")
        files = _save(fig, out_dir, "sphere")
    return {"status": "plotted", "files": files, "samples": int(n), "kicks": len(kicks),
            "topics": [t for t in (normal, kick) if t]}


def _placeholder(out_dir: Path, stem: str, text: str) -> dict:
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(SIZE[0], 1.2))
        ax.axis("off")
        ax.text(0.5, 0.5, text, ha="center", va="center")
        files = _save(fig, out_dir, stem)
    return {"status": "absent", "files": files, "message": text}


def plot_bag(bag: Bag, out_dir: str | Path) -> dict:
    """Both figures into ``out_dir``; {magnetic: ..., sphere: ...}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return {"magnetic": plot_magnetic(bag, out_dir), "sphere": plot_sphere(bag, out_dir)}
