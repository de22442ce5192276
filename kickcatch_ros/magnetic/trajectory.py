"""Reference trajectories for the flatness-based controller (no rclpy).

The planner produces a :class:`Trajectory`; the controller consumes it. The
flat output is the proof-mass height z (first paper, eqs. 20 and 25): the
linear state is xi = [z, z', z''] and the virtual input v = z'''.
Samples are uniform in time from ``t[0] = 0`` (the moment tracking starts,
T_kick after a kick) to ``t[-1] = T_f``; between samples the reference is
interpolated by :meth:`Trajectory.at`, which integrates v exactly (v is held
constant over each sample interval, as the planner's v_opt of eq. 36 is).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from kickcatch_ros.magnetic.kick import NO_KICK, Kick


@dataclass(frozen=True)
class Trajectory:
    """A planned transition, uniformly sampled.

    Shapes: ``t`` (N,) s; ``z`` (N,) m; ``dz`` (N,) m/s; ``ddz`` (N,) m/s^2;
    ``v`` (N,) m/s^3, the third derivative held over [t_k, t_k+1);
    ``i_pred`` (N, n) A, currents the plan predicts (eqs. 23-26).
    ``meta`` is free-form (start/goal, kick voltage, solver status, cost...); its
    ``"kick_voltage"`` (JSON: null = no kick, else U_p in V) is read by :attr:`kick`.
    """

    t: np.ndarray
    z: np.ndarray
    dz: np.ndarray
    ddz: np.ndarray
    v: np.ndarray
    i_pred: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in ("z", "dz", "ddz", "v"):
            if np.shape(getattr(self, name)) != (n,):
                raise ValueError(f"trajectory field {name} must have shape ({n},)")
        if np.ndim(self.i_pred) != 2 or len(self.i_pred) != n:
            raise ValueError("trajectory i_pred must have shape (N, n_coils)")
        if n < 2 or not np.all(np.diff(self.t) > 0):
            raise ValueError("trajectory needs at least two increasing sample times")
        for name in ("t", "z", "dz", "ddz", "v", "i_pred"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"trajectory field {name} is not finite")

    @property
    def T_f(self) -> float:
        """Transition time, s."""
        return float(self.t[-1] - self.t[0])

    @property
    def kick(self) -> Kick:
        """The kick this plan starts with: ``meta["kick_voltage"]`` None (or 0, absent) ->
        NO_KICK, else ``Kick.volts``; ValueError for a value that is no voltage."""
        volts = self.meta.get("kick_voltage")
        return NO_KICK if volts is None or volts == 0 else Kick.volts(volts)

    @property
    def xi_f(self) -> np.ndarray:
        """Final linear state [z, z', z''] (3,)."""
        return np.array([self.z[-1], self.dz[-1], self.ddz[-1]])

    def at(self, tq: float) -> tuple[np.ndarray, float]:
        """(xi_ref (3,), v) at time ``tq`` (s); after T_f the final state, v = 0."""
        if tq >= self.t[-1]:
            return self.xi_f, 0.0
        k = max(int(np.searchsorted(self.t, tq, side="right")) - 1, 0)
        h = tq - self.t[k]
        v = float(self.v[k])
        z = self.z[k] + self.dz[k] * h + self.ddz[k] * h**2 / 2 + v * h**3 / 6
        dz = self.dz[k] + self.ddz[k] * h + v * h**2 / 2
        ddz = self.ddz[k] + v * h
        return np.array([z, dz, ddz]), v

    def save(self, path: str | Path) -> None:
        """Write as .npz (arrays) with the meta dict as JSON."""
        arrays = {k: v for k, v in asdict(self).items() if k != "meta"}
        np.savez(path, meta=json.dumps(self.meta), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            return cls(*(f[k] for k in ("t", "z", "dz", "ddz", "v", "i_pred")), meta=meta)
