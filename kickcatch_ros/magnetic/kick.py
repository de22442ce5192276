"""The piezo kick of a transition: one type for the whole core (no rclpy).

A transition from the rest on the piezo may begin with a kick (first paper, Section 2.2.1:
the double exponential of eq. 14 with peak voltage U_p, then T_kick with the coils off).
The core (planner, controller, closed loop, experiments) says which with a :class:`Kick`:

* :data:`NO_KICK` -- no kick, the coils lift the mass alone;
* ``Kick.volts(U_p)`` -- a kick of peak U_p volts (finite, > 0);
* :data:`OPTIMISE_KICK` -- the planner chooses U_p (a decision variable of its NLP). A plan
  (``PlanResult.kick``, ``Trajectory.kick``) always carries a resolved kick, none or volts;
  the controller fires only those.

Elsewhere a kick is spelled otherwise, and converted in one place each:

* ROS messages, in :mod:`kickcatch_ros.ros.convert`: MoveTo / MoveGoal ``kick_voltage``
  (NaN = as planned or optimised, 0 = no kick, else V); PlanTrajectory ``kick_voltage``
  (0 = no kick) and ``optimise_kick``; ReferenceTrajectory and the MoveTo result
  ``kick_voltage`` (0 = no kick). msg_schemas/ is the contract: these stay.
* ``Trajectory.meta["kick_voltage"]`` (library files, JSON): null = no kick, else V
  (:attr:`Kick.voltage` writes it, ``Trajectory.kick`` reads it).
* The planner CLI (``--kick-voltage V|optimise|none``), read by its option parser
  (``kickcatch_ros.app.magnetic_cli._kick_arg``).

Python callers pass a :class:`Kick`; anything else is a TypeError (:func:`require_kick`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

KINDS = ("none", "volts", "optimise")


@dataclass(frozen=True)
class Kick:
    """The kick of a transition: ``kind`` one of :data:`KINDS`; ``voltage`` the peak U_p in V
    when ``kind`` is "volts", else None. Use :data:`NO_KICK`, :data:`OPTIMISE_KICK` or
    :meth:`volts`."""

    kind: str = "none"
    voltage: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kick kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind != "volts":
            if self.voltage is not None:
                raise ValueError(f"a kick of kind {self.kind!r} has no voltage")
            return
        if isinstance(self.voltage, (str, bytes)):   # text is read at the boundary only
            raise ValueError(f"kick voltage must be a number, got {self.voltage!r}")
        try:
            v = float(self.voltage)
        except (TypeError, ValueError):
            raise ValueError(f"kick voltage must be a number, got {self.voltage!r}") from None
        if isinstance(self.voltage, bool) or not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"kick voltage must be finite and positive, got {self.voltage}")
        object.__setattr__(self, "voltage", v)

    @classmethod
    def volts(cls, U_p: float) -> Kick:
        """A kick of peak ``U_p`` V (finite, > 0; ValueError otherwise)."""
        return cls("volts", U_p)

    @property
    def is_none(self) -> bool:
        return self.kind == "none"

    @property
    def is_volts(self) -> bool:
        """A kick of a known voltage: the one the controller fires."""
        return self.kind == "volts"

    @property
    def is_optimise(self) -> bool:
        return self.kind == "optimise"

    def __str__(self) -> str:
        if self.is_volts:
            return f"{self.voltage:g} V kick"
        return "no kick" if self.is_none else "optimised kick"


NO_KICK = Kick()
OPTIMISE_KICK = Kick("optimise")


def require_kick(kick) -> Kick:
    """``kick`` if it is a :class:`Kick`; TypeError otherwise (the core takes no None, volts
    or strings for a kick: build one with NO_KICK, ``Kick.volts(U_p)`` or OPTIMISE_KICK)."""
    if not isinstance(kick, Kick):
        raise TypeError("kick must be a Kick (NO_KICK, Kick.volts(U_p) or OPTIMISE_KICK), "
                        f"got {kick!r}")
    return kick
