"""rclpy QoS profiles of the contract's :class:`~kickcatch_ros.contract.QosSpec` values."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from kickcatch_ros import contract


def profile(spec: contract.QosSpec) -> QoSProfile:
    """The rclpy profile of ``spec`` (keep last)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                    else DurabilityPolicy.VOLATILE))


STREAM = profile(contract.STREAM_QOS)
LOOP = profile(contract.LOOP_QOS)
GOAL = profile(contract.GOAL_QOS)
REFERENCE = profile(contract.REFERENCE_QOS)
