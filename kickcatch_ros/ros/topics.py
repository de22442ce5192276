"""Topics as the recorder, the replayer and the Foxglove bridge meet them.

Names from a comma-separated list, message classes from type names, QoS between rclpy
profiles and the rosbag2 (v9) form the bags store, and the time of a raw /clock message.
"""
from __future__ import annotations

import importlib
import struct

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

from kickcatch_ros.bag import qos as bagqos

ACTION_PARTS = ("_FeedbackMessage", "_Feedback", "_Goal", "_Result")
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE,
               "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def topic_names(csv: str) -> set[str]:
    """'a, /b' -> {'/a', '/b'}: absolute topic names of a comma-separated list."""
    return {n if n.startswith("/") else "/" + n for n in (s.strip() for s in csv.split(",")) if n}


def message_class(type_name: str):
    """'pkg/msg/Type' (or an action's 'pkg/action/X_FeedbackMessage') -> the rclpy class."""
    pkg, kind, name = type_name.split("/")
    module = importlib.import_module(f"{pkg}.{kind}")
    if hasattr(module, name):
        return getattr(module, name)
    for part in ACTION_PARTS:
        action = getattr(module, name[:-len(part)], None) if name.endswith(part) else None
        if action is not None:
            impl = part.removeprefix("_")
            return getattr(action.Impl, impl, None) or getattr(action, impl)
    raise AttributeError(f"no message class {type_name}")


def qos_dict(p: QoSProfile) -> dict:
    """rclpy QoSProfile (e.g. of a discovered publisher) -> rosbag2 v9 profile dict."""
    return bagqos.profile(
        history=bagqos.policy_name(bagqos.HISTORY, int(p.history)), depth=p.depth,
        reliability=bagqos.policy_name(bagqos.RELIABILITY, int(p.reliability)),
        durability=bagqos.policy_name(bagqos.DURABILITY, int(p.durability)),
        deadline_ns=p.deadline.nanoseconds, lifespan_ns=p.lifespan.nanoseconds,
        liveliness=bagqos.policy_name(bagqos.LIVELINESS, int(p.liveliness)),
        lease_ns=p.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=p.avoid_ros_namespace_conventions)


def qos_profile(d: dict) -> QoSProfile:
    """rosbag2 profile dict (a request) -> rclpy QoSProfile."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=d["depth"],
                      reliability=_RELIABILITY[d["reliability"]],
                      durability=_DURABILITY[d["durability"]],
                      liveliness=LivelinessPolicy.SYSTEM_DEFAULT)


def first_time_ns(data: bytes) -> int:
    """The first field of a serialized message as a time, ns: header.stamp of a message
    that starts with a std_msgs/Header, the time of a rosgraph_msgs/Clock (CDR: 4-byte
    encapsulation header, then int32 sec, uint32 nanosec)."""
    sec, nsec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nsec


clock_ns = header_stamp_ns = first_time_ns
