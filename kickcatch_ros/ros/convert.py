"""Conversions between core objects and kickcatch_interfaces messages."""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from kickcatch_interfaces.msg import ReferenceTrajectory

from kickcatch_ros.magnetic.trajectory import Trajectory


def to_msg_time(ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def from_msg_time(t: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def trajectory_to_msg(traj: Trajectory, kick_voltage: float | None) -> ReferenceTrajectory:
    """A planned :class:`Trajectory` as a ReferenceTrajectory message."""
    n = int(np.shape(traj.i_pred)[1])
    return ReferenceTrajectory(
        sample_period=float(traj.t[1] - traj.t[0]), time=traj.t.tolist(), position=traj.z.tolist(),
        velocity=traj.dz.tolist(), acceleration=traj.ddz.tolist(), jerk=traj.v.tolist(),
        n_coils=n, current=np.asarray(traj.i_pred, dtype=float).ravel().tolist(),
        kick_voltage=float(kick_voltage or 0.0))


def trajectory_from_msg(msg: ReferenceTrajectory, meta: dict | None = None) -> Trajectory:
    """The inverse of :func:`trajectory_to_msg`; raises ValueError on inconsistent fields."""
    n = int(msg.n_coils)
    cur = np.asarray(msg.current, dtype=float)
    if n < 1 or cur.size != n * len(msg.time):
        raise ValueError(f"trajectory has {cur.size} currents for {len(msg.time)} samples x {n} coils")
    return Trajectory(np.asarray(msg.time, float), np.asarray(msg.position, float),
                      np.asarray(msg.velocity, float), np.asarray(msg.acceleration, float),
                      np.asarray(msg.jerk, float), cur.reshape(len(msg.time), n),
                      meta=dict(meta or {}, kick_voltage=float(msg.kick_voltage)))
