"""Levitation equilibria of the proof mass (Section 3.1): zeros of F_pm(z) - m g.

Only coil-free rest points above the piezo are listed: z in (0, tube_cap);
the rest on the piezo (z <= 0, contact region) is not a zero of F_pm - m g
and is excluded. A zero is stable when dF_pm/dz < 0 there.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from kickcatch_ros.magnetic.forces import MagneticForces, load_forces
from kickcatch_ros.magnetic.params import MagneticActuator, load_actuator

DECIMALS = 7  # positions are reported to 0.1 um


def position_key(z_m: float) -> str:
    """Key of a position in m: rounded to 0.1 um, fixed-point, trailing zeros removed.

    ``position_key(0.0025) == "0.0025"``, ``position_key(0.00506712) == "0.0050671"``.
    """
    s = f"{z_m:.{DECIMALS}f}".rstrip("0")
    return s + "0" if s.endswith(".") else s


@dataclass
class Equilibria:
    """Rest points in m (rounded to 0.1 um, ascending) and slope dF_pm/dz in N/m by position key."""

    stable_m: list[float]
    unstable_m: list[float]
    slope_n_per_m: dict[str, float]

    def to_json(self, setup_number: int) -> dict:
        """``{"setup": N, "stable_m": [...], "unstable_m": [...], "slope_N_per_m": {...}}``."""
        return {"setup": int(setup_number), "stable_m": list(self.stable_m),
                "unstable_m": list(self.unstable_m), "slope_N_per_m": dict(self.slope_n_per_m)}

    def slope(self, z_m: float) -> float:
        """dF_pm/dz in N/m at the listed position z_m."""
        return self.slope_n_per_m[position_key(z_m)]


def find_equilibria(act: MagneticActuator, forces: MagneticForces) -> Equilibria:
    """Zeros of F_pm(z) - m g over (0, act.tube_cap), bracketed on the table grid, refined by brentq."""
    weight = act.pm_mass * act.g
    net = lambda z: forces.F_pm(z) - weight  # noqa: E731
    z = forces.z_grid[(forces.z_grid > 0.0) & (forces.z_grid < act.tube_cap)]
    z = np.concatenate([[np.nextafter(0.0, 1.0)], z, [act.tube_cap]])
    v = forces.F_pm(z) - weight
    stable, unstable, slopes = [], [], {}
    for i in np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0):
        root = brentq(net, z[i], z[i + 1], xtol=1e-12, rtol=1e-12)
        slope = float(forces.dF_pm(root))
        key = position_key(root)
        (stable if slope < 0 else unstable).append(float(key))
        slopes[key] = slope
    return Equilibria(stable, unstable, slopes)


def format_table(eq: Equilibria) -> str:
    """Human-readable table: position in mm and m, slope in N/m, stable/unstable."""
    rows = sorted([(z, "stable") for z in eq.stable_m] + [(z, "unstable") for z in eq.unstable_m])
    lines = [f"{'z / mm':>9} {'z / m':>11} {'dF/dz / (N/m)':>14}  kind"]
    lines += [f"{z * 1e3:9.4f} {position_key(z):>11} {eq.slope(z):14.4f}  {kind}" for z, kind in rows]
    return "\n".join(lines)


def report(setup_name: str) -> Equilibria:
    """Equilibria of one setup from the default parameters and the (cached) force tables."""
    act = load_actuator(setup_name)
    return find_equilibria(act, load_forces(act))


def main(argv: list[str] | None = None) -> None:
    """Print the equilibrium table of each setup named on the command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("setups", nargs="*", default=["setup1", "setup2", "setup3", "setup4"])
    for name in parser.parse_args(argv).setups:
        print(f"{name}:\n{format_table(report(name))}\n")


if __name__ == "__main__":
    main()
