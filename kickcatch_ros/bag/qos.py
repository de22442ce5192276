"""QoS profiles as rosbag2 Jazzy stores them (metadata version 9), without rclpy.

A profile is a plain dict with rosbag2's keys::

    {history: keep_last, depth: 10, reliability: reliable, durability: volatile,
     deadline: {sec, nsec}, lifespan: {sec, nsec}, liveliness: automatic,
     liveliness_lease_duration: {sec, nsec}, avoid_ros_namespace_conventions: false}

Version 9 writes the policies by their rmw names (``rmw_qos_*_policy_to_str``)
and ``offered_qos_profiles`` as a YAML sequence in metadata.yaml; the MCAP
channel keeps the same sequence serialised as a YAML string (rosbag2_storage
qos.cpp and yaml.hpp). Durations are ``{sec, nsec}``; infinite is
RMW_DURATION_INFINITE = 2**63 - 1 ns = {9223372036, 854775807}.
"""
from __future__ import annotations

from typing import Any

import yaml

INFINITE_NS = 2**63 - 1
HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
LIVELINESS = ("system_default", "automatic", "_deprecated", "manual_by_topic", "unknown",
              "best_available")


def duration(ns: int) -> dict[str, int]:
    """Nanoseconds -> rosbag2 ``{sec, nsec}`` (infinite stays 2**63 - 1 ns)."""
    ns = min(int(ns), INFINITE_NS)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def duration_ns(d: dict[str, int]) -> int:
    return min(int(d["sec"]) * 1_000_000_000 + int(d["nsec"]), INFINITE_NS)


def profile(history: str = "keep_last", depth: int = 10, reliability: str = "reliable",
            durability: str = "volatile", deadline_ns: int = INFINITE_NS,
            lifespan_ns: int = INFINITE_NS, liveliness: str = "automatic",
            lease_ns: int = INFINITE_NS, avoid_ros_namespace_conventions: bool = False) -> dict:
    """One profile in rosbag2 v9 form (defaults: the project's contract QoS)."""
    return {"history": history, "depth": int(depth), "reliability": reliability,
            "durability": durability, "deadline": duration(deadline_ns),
            "lifespan": duration(lifespan_ns), "liveliness": liveliness,
            "liveliness_lease_duration": duration(lease_ns),
            "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions)}


def policy_name(table: tuple[str, ...], value: Any) -> str:
    """An rmw enum value (int, enum or name) -> its rosbag2 v9 name."""
    if isinstance(value, str):
        return value.lower()
    try:
        return table[int(value)]
    except (IndexError, ValueError, TypeError):
        return "unknown"


def normalized(p: dict) -> dict:
    """A profile read from any metadata version (ints or names) in v9 form."""
    return {"history": policy_name(HISTORY, p.get("history", 3)),
            "depth": int(p.get("depth", 0)),
            "reliability": policy_name(RELIABILITY, p.get("reliability", 3)),
            "durability": policy_name(DURABILITY, p.get("durability", 3)),
            "deadline": dict(p.get("deadline", duration(INFINITE_NS))),
            "lifespan": dict(p.get("lifespan", duration(INFINITE_NS))),
            "liveliness": policy_name(LIVELINESS, p.get("liveliness", 4)),
            "liveliness_lease_duration": dict(p.get("liveliness_lease_duration",
                                                    duration(INFINITE_NS))),
            "avoid_ros_namespace_conventions": bool(p.get("avoid_ros_namespace_conventions",
                                                          False))}


def to_yaml(profiles: list[dict]) -> str:
    """Profiles -> the YAML string of an MCAP channel's ``offered_qos_profiles``."""
    if not profiles:
        return ""
    return yaml.safe_dump([normalized(p) for p in profiles], sort_keys=False).strip()


def from_yaml(value: str | list | None) -> list[dict]:
    """``offered_qos_profiles`` (YAML string or sequence, v4..v9) -> v9 profiles."""
    if not value:
        return []
    items = yaml.safe_load(value) if isinstance(value, str) else value
    return [normalized(p) for p in (items or [])]


def request_for(offers: list[dict], depth: int) -> dict:
    """Subscription profile that matches every offer (rosbag2 adapt_request_to_offers).

    Reliable only if every publisher is reliable, transient-local only if all
    are; history keep-last ``depth`` (deep, so a slow moment drops nothing).
    """
    reliable = bool(offers) and all(o["reliability"] == "reliable" for o in offers)
    latched = bool(offers) and all(o["durability"] == "transient_local" for o in offers)
    return profile(depth=depth, reliability="reliable" if reliable or not offers else "best_effort",
                   durability="transient_local" if latched else "volatile")


def resubscribe_reason(request: dict, offers: list[dict], received: int) -> str | None:
    """Why a recording subscription must be made anew for the current offers, or None.

    ``best effort``: a best-effort publisher appeared under a reliable request (it would
    never match). ``transient local``: the topic was subscribed before any publisher was
    known (volatile) and every publisher is latched; resubscribing takes their history,
    which is only safe while nothing was received (else it would be written twice).
    """
    if request["reliability"] == "reliable" and any(o["reliability"] != "reliable" for o in offers):
        return "best effort"
    if (request["durability"] != "transient_local" and received == 0
            and request_for(offers, 1)["durability"] == "transient_local"):
        return "transient local"
    return None


def offer_for(recorded: list[dict], depth: int) -> dict:
    """Publisher profile for replay (rosbag2 adapt_offer_to_recorded_offers).

    The recorded reliability and durability if all publishers agreed on them,
    else the default; history keep-last ``depth`` (a recorded depth is
    usually 'unknown'/0: DDS does not tell a subscriber the writer's depth).
    """
    base = profile(depth=depth)
    if not recorded:
        return base
    first = recorded[0]
    same = all(o["reliability"] == first["reliability"] and o["durability"] == first["durability"]
               for o in recorded)
    if same:
        for key in ("reliability", "durability"):
            if first[key] not in ("unknown", "system_default", "best_available"):
                base[key] = first[key]
    base["depth"] = max(depth, first.get("depth", 0))
    return base
