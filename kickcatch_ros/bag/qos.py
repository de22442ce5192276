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

from kickcatch_ros.bag import yamlout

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


class QosError(ValueError):
    """An ``offered_qos_profiles`` value that is not a list of QoS profiles."""


def shown(value: Any) -> str:
    """A value for an error message: its repr, at most 40 characters."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def yaml_problem(exc: yaml.YAMLError) -> str:
    """A YAML error in one line: the problem and where (line, column from 1)."""
    mark = getattr(exc, "problem_mark", None)
    if getattr(exc, "problem", None) and mark is not None:
        return f"{exc.problem} at line {mark.line + 1}, column {mark.column + 1}"
    return " ".join(str(exc).split())


def _int(p: dict, key: str, default: int) -> int:
    value = p.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise QosError(f"{key} is {shown(value)}, not an integer")
    return value


def _duration(p: dict, key: str) -> dict[str, int]:
    """A ``{sec, nsec}`` duration of profile ``p`` (infinite if absent), checked."""
    d = p.get(key, duration(INFINITE_NS))
    if not isinstance(d, dict):
        raise QosError(f"{key} is {shown(d)}, not a {{sec, nsec}} mapping")
    return {"sec": _int(d, "sec", 0), "nsec": _int(d, "nsec", 0)}


def normalized(p: dict) -> dict:
    """A profile read from any metadata version (ints or names) in v9 form.

    Raises :class:`QosError` if ``p`` is not a mapping or its depth or a
    duration is not made of integers.
    """
    if not isinstance(p, dict):
        raise QosError(f"{shown(p)} is not a QoS profile mapping")
    return {"history": policy_name(HISTORY, p.get("history", 3)),
            "depth": _int(p, "depth", 0),
            "reliability": policy_name(RELIABILITY, p.get("reliability", 3)),
            "durability": policy_name(DURABILITY, p.get("durability", 3)),
            "deadline": _duration(p, "deadline"),
            "lifespan": _duration(p, "lifespan"),
            "liveliness": policy_name(LIVELINESS, p.get("liveliness", 4)),
            "liveliness_lease_duration": _duration(p, "liveliness_lease_duration"),
            "avoid_ros_namespace_conventions": bool(p.get("avoid_ros_namespace_conventions",
                                                          False))}


def to_yaml(profiles: list[dict]) -> str:
    """Profiles -> the YAML string of an MCAP channel's ``offered_qos_profiles``.

    As rosbag2's ``serialize_rclcpp_qos_vector`` (rosbag2_storage/src/
    rosbag2_storage/qos.cpp) writes it: yaml-cpp's dump of the v9 sequence,
    ``[]`` when there is no offer.
    """
    return yamlout.dump([normalized(p) for p in profiles])


def from_yaml(value: str | list | None) -> list[dict]:
    """``offered_qos_profiles`` (YAML string or sequence, v4..v9) -> v9 profiles.

    Raises :class:`QosError` (one line, what is wrong) for unparsable YAML,
    anything but a sequence, or an item that is not a profile mapping.
    """
    if value is None or value == "":
        return []
    items = value
    if isinstance(value, str):
        try:
            items = yaml.safe_load(value)
        except (yaml.YAMLError, RecursionError) as exc:
            problem = yaml_problem(exc) if isinstance(exc, yaml.YAMLError) else "nested too deep"
            raise QosError(f"not valid YAML ({problem})") from None
    if items is None:
        return []
    if not isinstance(items, list):
        raise QosError(f"is {shown(items)}, not a list of QoS profiles")
    out = []
    for i, p in enumerate(items):
        try:
            out.append(normalized(p))
        except QosError as exc:
            raise QosError(f"profile {i}: {exc}") from None
    return out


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
