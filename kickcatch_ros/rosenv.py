"""Process environment for ROS 2 from the pip wheels (no rclpy import).

The wheels install a ROS prefix into the virtual environment but set no
``AMENT_PREFIX_PATH``; without it ament_index (and so rmw loading) fails.
DDS discovery stays on this host by default (``ROS_AUTOMATIC_DISCOVERY_RANGE
=LOCALHOST``); users open it for a rig on another host by setting the
variable themselves (see README). Tests, CI, the demo and the launcher also
take a ROS domain of their own so that concurrent runs never cross-talk.
"""
from __future__ import annotations

import fcntl
import os
import random
import sys
import tempfile
from pathlib import Path

_DOMAIN_LOCK = None  # keeps the domain lock file open for the process lifetime
DOMAIN_RANGE = range(1, 101)  # 0 is the ROS default; 1..100 are safe on Linux


def ensure_ros_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """Add this venv's prefix to AMENT_PREFIX_PATH and default discovery to localhost.

    Changes ``env`` (default: ``os.environ``) in place and returns it. Values
    the user set are kept; the prefix is prepended only if missing.
    """
    env = os.environ if env is None else env
    pfx = sys.prefix
    parts = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if pfx not in parts:
        env["AMENT_PREFIX_PATH"] = os.pathsep.join([pfx, *parts])
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


def claim_domain_id() -> int:
    """Reserve a ROS domain id no other run on this machine holds, for this process.

    Uses an advisory lock file per id in the temp directory; the lock lives
    as long as the process (children inherit the id through the environment).
    """
    global _DOMAIN_LOCK
    ids = list(DOMAIN_RANGE)
    random.Random(os.getpid()).shuffle(ids)
    lock_dir = Path(tempfile.gettempdir()) / "kickcatch_ros_domains"
    lock_dir.mkdir(exist_ok=True)
    for dom in ids:
        fh = open(lock_dir / f"{dom}.lock", "w")  # noqa: SIM115 - held open on purpose
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _DOMAIN_LOCK = fh
        return dom
    raise RuntimeError("no free ROS domain id in 1..100 on this machine")


def isolated_env(base: dict[str, str] | None = None, keep_domain: bool = False) -> dict[str, str]:
    """A copy of ``base`` with the ROS prefix, localhost discovery and a domain of its own.

    With ``keep_domain`` a ROS_DOMAIN_ID already in ``base`` is kept (a run
    inside a run); otherwise a free domain id is claimed for this process.
    """
    env = dict(os.environ if base is None else base)
    ensure_ros_env(env)
    if not (keep_domain and "ROS_DOMAIN_ID" in env):
        env["ROS_DOMAIN_ID"] = str(claim_domain_id())
    return env
