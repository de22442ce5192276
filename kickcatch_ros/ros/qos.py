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


def sensor_subscription(sim_time: bool) -> QoSProfile:
    """A control loop's sensor subscription: keep last 1 in real time (the newest sample
    only), the writers' depth under sim time (lock-step: every sample is a handshake, and
    after a lost one the controller still answers each sample in order, as a replay does)."""
    return STREAM if sim_time else LOOP
GOAL = profile(contract.GOAL_QOS)
REFERENCE = profile(contract.REFERENCE_QOS)
