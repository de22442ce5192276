"""argparse ``type=`` factories for the numeric options of ``kickcatch``.

    p.add_argument("--voltages", type=number(0, PIEZO_U_MAX_V, unit="V"), nargs="+")
    p.add_argument("--seed", type=number(0, SEED_MAX, integer=True))

A value that is not a number, NaN, infinite or outside its range raises
``argparse.ArgumentTypeError`` naming the allowed range and unit; with
:class:`Parser` (the class of every ``kickcatch`` parser and sub-parser) that
is one stderr line ``kickcatch ...: error: argument --voltages: ...`` and exit 2.
Light on purpose: the parser is built for ``--help`` too.
"""
from __future__ import annotations

import argparse
import math
from typing import Callable

# Limits shared by the CLIs; tests/app/test_cli_inputs.py checks them against their sources.
PIEZO_U_MAX_V = 100.0            # V, params/magnetic_actuator.yaml piezo.max_voltage_v (Table 3)
SPHERE_U_MAX_V = 80.0            # V, params/sphere_actuator.yaml max_voltage_v (Section 4.1)
TUBE_CAP_M = 14.0e-3             # m, params/magnetic_actuator.yaml contact.tube_cap_m
N_SIGMA_MIN, N_SIGMA_MAX = 1, 32  # kickcatch_ros.ros.planner_node MIN_N_SIGMA, MAX_N_SIGMA
SEED_MAX = 2**31 - 1             # the plants' 'seed' parameter range [0, 2**31 - 1]


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one stderr line (no usage block), exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _fmt(x: float) -> str:
    if isinstance(x, int) or (float(x).is_integer() and abs(x) < 1e15):
        return str(int(x))
    return f"{x:g}"


def number(lo: float, hi: float, *, integer: bool = False, lo_open: bool = False,
           hi_open: bool = False, unit: str = "") -> Callable[[str], float | int]:
    """A parser of one finite number in [lo, hi] (``lo_open``/``hi_open``: that end excluded).

    ``integer``: an int (decimal digits), else a float. ``unit`` (e.g. "V", "ms", "s",
    "m", "deg") only labels the error message: the value is returned as given.
    """
    kind = "an integer" if integer else "a number"
    span = (f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
            + (f" {unit}" if unit else ""))

    def parse(text: str):
        try:
            v = int(text) if integer else float(text)
        except ValueError:
            v = None
        if v is None or not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo) \
                or (hi_open and v == hi):
            raise argparse.ArgumentTypeError(f"expected {kind} in {span}, got {text!r}")
        return v

    parse.__name__ = f"number in {span}"
    return parse
