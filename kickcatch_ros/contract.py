"""The hardware contract: every name, QoS, rate and timing rule a rig offers (no rclpy).

The plant simulator implements this contract and a hardware driver will
implement it too; controllers, the recorder, the replayer and tools import it
from here, never from a simulator module. msg_schemas/README.md documents the
same contract for people; ``tests/test_contract.py`` checks that the two agree.
Names are relative, so a node namespace or a remap moves a whole rig.

QoS is given as plain data (:class:`QosSpec`); ``kickcatch_ros.ros.qos``
turns it into rclpy profiles.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as data: keep-last ``depth``, reliability and durability."""

    depth: int
    reliable: bool = True
    transient_local: bool = False


# Writers of sensor streams and commands keep 1000 samples (0.5 s at 2 kHz): a reliable
# reader starved of CPU for a moment (a recorder on a loaded machine) still gets each one.
STREAM_QOS = QosSpec(depth=1000)
# A control loop reads only the newest sample: keep last 1, so it never works off a
# backlog (older samples are replaced in the reader's history and counted as dropped).
LOOP_QOS = QosSpec(depth=1)
# Inputs of a run that a late subscriber (or a recorder) must still get: latched.
GOAL_QOS = QosSpec(depth=10, transient_local=True)
REFERENCE_QOS = QosSpec(depth=1, transient_local=True)

CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"

MAGNETIC = {
    "position": "magnetic/position",          # ProofMassPosition, m, one per sample
    "currents": "magnetic/currents",          # CoilCurrents, A, one per sample
    "truth": "magnetic/ground_truth",         # MagneticState, simulator only
    "coil_cmd": "magnetic/cmd/coil_voltage",  # CoilVoltageCommand, V, one per sample
    "kick_cmd": "magnetic/cmd/piezo_kick",    # PiezoKickCommand, V, s, event
    "reset": "magnetic/reset",                # service ResetPlant, simulator only
    "plan": "magnetic/plan",                  # service PlanTrajectory (trajectory_planner)
    "move_to": "magnetic/move_to",            # action MoveTo (magnetic_controller)
    "goal": "magnetic/goal",                  # MoveGoal, latched (GOAL_QOS)
    # ReferenceTrajectory the controller executes, latched (REFERENCE_QOS); stamp = plant
    # time at which tracking starts (time 0 of the plan), one per move
    "executed_plan": "magnetic/controller/plan",
}
SPHERE = {
    "normal": "sphere/normal",                # geometry_msgs/Vector3Stamped, one per sample
    "truth": "sphere/ground_truth",           # SphereState, simulator only
    "beam_cmd": "sphere/cmd/beam_voltage",    # BeamVoltageCommand, V, one per sample
    "pulse_cmd": "sphere/cmd/pulse_program",  # PulseProgram, V, s, event
    "reset": "sphere/reset",                  # service std_srvs/Trigger, simulator only
    "reference": "sphere/reference",          # SphereReference, latched (REFERENCE_QOS)
    "kick": "sphere/controller/kick",         # SphereKick, per kick (sphere_controller)
}

# Sample rates the rigs run at by default, Hz (the plant's ``sample_rate_hz`` and
# ``sphere.sample_rate_hz`` own the value; a controller checks the stamp spacing).
MAGNETIC_RATE_HZ = 2000.0
SPHERE_RATE_HZ = 1000.0

# Real-time timing rules (msg_schemas/README.md, "Real-time mode"):
# - sample k is stamped t0 + k T in ROS time, its true time, so now - stamp is its age;
# - a command answering sample k is applied from sample k + D on, D = the plant's
#   command_delay_samples. 3 (1.5 ms at 2 kHz) covers the round trip of two rclpy processes
#   measured on a two-core machine (p50 ~1 ms, p99 ~2 ms): the controller, which predicts
#   across D, then sees the delay it expects. A rig driver states its own D (1 for a DAC
#   that updates at the next sample and a fast enough controller);
# - a command stamped more than FUTURE_TOLERANCE_SAMPLES samples after the plant's now
#   is rejected; so is one older than the newest accepted command (going backwards).
COMMAND_DELAY_SAMPLES = 3
FUTURE_TOLERANCE_SAMPLES = 1
# A kick (a piezo kick or a sphere pulse program: events, not streams) may be scheduled at
# most this far ahead of the plant's time, s.
KICK_MAX_LEAD_S = 1.0


def sample_gap(prev_ns: int, stamp_ns: int, dt_ns: int) -> int:
    """Samples missing between two consecutive stamps (ns), 0 when they are one period apart.

    Negative when the stamps go backwards or repeat (-1 for a repeat).
    """
    return round((stamp_ns - prev_ns) / dt_ns) - 1
