"""Pieces every rig's emulation shares (no rclpy, no actuator package).

:data:`SAMPLING_SPECS` are the parameters of a rig node's sampling (clock mode, lock-step
handshake, command delay, executor, diagnostics, pinning) that every simulator and driver
declares alike; the rate itself is the actuator's (its default in :mod:`contract`).
:class:`Status` is one diagnostic entry of a plant (the plant nodes publish a list of
them on /diagnostics); :func:`default_cache_dir` is where computed tables (force
tables, sphere primitives) are kept between runs.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from kickcatch_ros.contract import COMMAND_DELAY_SAMPLES
from kickcatch_ros.settings import PROCESS_SPECS, ParamSpec

SAMPLING_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("clock_mode", "str", "realtime or lockstep", choices=("realtime", "lockstep"),
              default="lockstep"),
    ParamSpec("command_delay_samples", "int", "samples from the sample a command answers to "
              "the sample it is applied from (realtime)", 1, 4, default=COMMAND_DELAY_SAMPLES),
    ParamSpec("lockstep.handshake_timeout_s", "float", "s wall, wait for a sample's command, "
              "then it is lost (the run is no longer reproducible)", 1e-3, 60.0, default=5.0),
    ParamSpec("lockstep.wait_for_first_command", "bool", "hold t = 0 until a first command",
              default=True),
    ParamSpec("lockstep.wait_for_subscribers", "int", "hold t = 0 until every sensor topic has "
              "this many subscribers (e.g. 2: the controller and a recorder, so a recording "
              "started with the graph has the run from its first sample); 0 = do not wait",
              0, 64, default=0),
    ParamSpec("publish_ground_truth", "bool", "publish the ground-truth state", default=True),
    ParamSpec("executor", "str", "rclpy executor: events (rclpy.experimental) or default",
              choices=("events", "default"), default="events"),
    ParamSpec("diagnostics_period_s", "float", "s, diagnostics period (plant time)", 1e-3,
              100.0, default=0.1),
    *PROCESS_SPECS,
)


@dataclass
class Status:
    """One diagnostic entry: level 0 OK, 1 WARN, 2 ERROR."""

    name: str
    level: int
    message: str
    values: dict[str, str] = field(default_factory=dict)


def default_cache_dir() -> Path:
    """$KICKCATCH_CACHE_DIR, else $XDG_CACHE_HOME/kickcatch_ros, else ~/.cache/kickcatch_ros."""
    if os.environ.get("KICKCATCH_CACHE_DIR"):
        return Path(os.environ["KICKCATCH_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "kickcatch_ros"
