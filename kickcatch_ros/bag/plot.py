"""Paper-style figures from a bag (matplotlib, Agg backend).

- Magnetic actuator, laid out as Figure 7 of Olbrich et al. 2021: top panel the
  measured proof-mass position z (mm) over time (ms), bottom panel the sum of
  squared coil currents sum_k i_k^2 (mA^2), from ``magnetic/position`` and
  ``magnetic/currents`` (any namespace). Time is the sample stamp
  (``header.stamp``), relative to the first sample.
- Rotating sphere: the sphere is not part of the graph yet; without topics
  under ``sphere/`` the figure says so, with them each numeric field of those
  topics is drawn over time.

Each figure is written as PDF and PNG (300 dpi), single-column size.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from kickcatch_ros.bag.export import flatten  # noqa: E402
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
        ax_z.set_ylabel(r"position $z$ / mm")
        ax_i.set_ylabel(r"$\sum_k i_k^2$ / mA$^2$")
        ax_i.set_xlabel(r"time $t$ / ms")
        fig.align_ylabels()
        files = _save(fig, out_dir, "magnetic_actuator")
    return {"status": "plotted", "files": files, "samples": int(n),
            "topics": [t for t in (pos, cur) if t]}


def plot_sphere(bag: Bag, out_dir: Path) -> dict:
    """Numeric fields of ``sphere/`` topics, or a placeholder saying there are none."""
    topics = sorted(t for t in bag.topics() if "/sphere/" in t or t.startswith("sphere/"))
    if not topics:
        return _placeholder(out_dir, "sphere", "no sphere topics in this bag")
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(len(topics), 1, sharex=True, squeeze=False,
                                 figsize=(SIZE[0], 1.4 * len(topics)))
        for ax, topic in zip(axes[:, 0], topics):
            rows = [(m.log_time_ns * 1e-9, flatten(bag.decode(m))) for m in bag.messages([topic])]
            keys = [k for k, v in rows[0][1].items()
                    if isinstance(v, (int, float)) and "stamp" not in k] if rows else []
            t = np.array([r[0] for r in rows])
            for k in keys:
                ax.plot(t - t[0], [r[1].get(k, np.nan) for r in rows], label=k)
            ax.set_title(topic, fontsize=7)
            if keys:
                ax.legend(loc="best")
        axes[-1, 0].set_xlabel(r"time $t$ / s")
        files = _save(fig, out_dir, "sphere")
    return {"status": "plotted", "files": files, "topics": topics}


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
