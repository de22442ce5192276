"""Conversions between core objects and kickcatch_interfaces messages.

The kick (:class:`~kickcatch_ros.magnetic.kick.Kick` in the core) has one wire spelling per
field, all converted here (msg_schemas/ is the contract):

* MoveTo / MoveGoal goal ``kick_voltage``: NaN = as planned (the library's kick, or the
  planner optimises it) -> OPTIMISE_KICK, 0 = no kick, else (0, U_max] V
  (:func:`kick_from_goal`);
* PlanTrajectory request ``kick_voltage`` (0 = no kick, else V) and ``optimise_kick``
  (:func:`kick_from_plan_request`, :func:`kick_to_plan_request`);
* ReferenceTrajectory and the MoveTo result ``kick_voltage``: 0 = no kick, else V, always
  resolved (:func:`kick_to_field`, :func:`kick_from_field`).
"""
from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from kickcatch_interfaces.msg import ReferenceTrajectory

from kickcatch_ros.magnetic.kick import NO_KICK, OPTIMISE_KICK, Kick
from kickcatch_ros.magnetic.trajectory import Trajectory


def to_msg_time(ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def from_msg_time(t: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def kick_from_goal(volts: float, u_max: float) -> Kick:
    """A MoveTo / MoveGoal ``kick_voltage`` (V): NaN -> OPTIMISE_KICK (as planned), 0 ->
    NO_KICK, (0, ``u_max``] -> ``Kick.volts``; ValueError (the refusal's text) otherwise."""
    if math.isnan(volts):
        return OPTIMISE_KICK
    if volts == 0.0:
        return NO_KICK
    if 0.0 < volts <= u_max:
        return Kick.volts(volts)
    raise ValueError(f"kick_voltage {volts} V: NaN (as planned), 0 (no kick) or in "
                     f"(0, {u_max:g}] V")


def kick_from_plan_request(req, u_max: float) -> Kick:
    """The kick of a PlanTrajectory request: ``optimise_kick`` -> OPTIMISE_KICK, else
    ``kick_voltage`` 0 -> NO_KICK, (0, ``u_max``] V -> ``Kick.volts``; ValueError otherwise."""
    if req.optimise_kick:
        return OPTIMISE_KICK
    volts = req.kick_voltage
    if volts == 0.0:
        return NO_KICK
    if not 0.0 < volts <= u_max:
        raise ValueError(f"kick voltage {volts} V outside (0, {u_max}] V")
    return Kick.volts(volts)


def kick_to_plan_request(kick: Kick, req) -> None:
    """Write ``kick`` into a PlanTrajectory request (``kick_voltage``, ``optimise_kick``)."""
    req.optimise_kick = kick.is_optimise
    req.kick_voltage = kick.voltage if kick.is_volts else 0.0


def kick_to_field(kick: Kick) -> float:
    """``kick_voltage`` of a ReferenceTrajectory or a MoveTo result: V, 0 = no kick. A kick
    still to be optimised has no such value (ValueError)."""
    if kick.is_optimise:
        raise ValueError("an optimised kick has no voltage yet: plan it first")
    return kick.voltage if kick.is_volts else 0.0


def kick_from_field(volts: float) -> Kick:
    """The inverse of :func:`kick_to_field`: 0 -> NO_KICK, V > 0 -> ``Kick.volts``."""
    return NO_KICK if volts == 0.0 else Kick.volts(volts)


def trajectory_to_msg(traj: Trajectory, kick: Kick) -> ReferenceTrajectory:
    """A planned :class:`Trajectory` and its kick (none or volts) as a ReferenceTrajectory."""
    n = int(np.shape(traj.i_pred)[1])
    return ReferenceTrajectory(
        sample_period=float(traj.t[1] - traj.t[0]), time=traj.t.tolist(), position=traj.z.tolist(),
        velocity=traj.dz.tolist(), acceleration=traj.ddz.tolist(), jerk=traj.v.tolist(),
        n_coils=n, current=np.asarray(traj.i_pred, dtype=float).ravel().tolist(),
        kick_voltage=float(kick_to_field(kick)))


def trajectory_from_msg(msg: ReferenceTrajectory, meta: dict | None = None) -> Trajectory:
    """The inverse of :func:`trajectory_to_msg` (its kick: ``Trajectory.kick``, from meta
    ``kick_voltage`` None or V); raises ValueError on inconsistent fields."""
    n = int(msg.n_coils)
    cur = np.asarray(msg.current, dtype=float)
    if n < 1 or cur.size != n * len(msg.time):
        raise ValueError(f"trajectory has {cur.size} currents for {len(msg.time)} samples x {n} coils")
    kick = kick_from_field(msg.kick_voltage)
    return Trajectory(np.asarray(msg.time, float), np.asarray(msg.position, float),
                      np.asarray(msg.velocity, float), np.asarray(msg.acceleration, float),
                      np.asarray(msg.jerk, float), cur.reshape(len(msg.time), n),
                      meta=dict(meta or {}, kick_voltage=kick.voltage))
