"""Shared test pieces for the ROS tests: a controller stand-in and process helpers."""
from __future__ import annotations

import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from kickcatch_interfaces.msg import (CoilCurrents, CoilVoltageCommand, MagneticState,
                                      PiezoKickCommand, ProofMassPosition)
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.ros.qos import STREAM as QOS

# Deep test queues: a test reads everything afterwards, nothing may be dropped first.
DEEP = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)


class Responder:
    """A controller stand-in: answers each position with a coil command of the same stamp.

    ``voltage`` may be changed between samples; ``answer=False`` stops answering
    (the plant's watchdog should then fire). ``kick_at_ns`` schedules one kick
    (start time, plant clock) when the first position arrives.
    """

    def __init__(self, ctx, voltage=(0.0, 0.0), kick_at_ns=None, kick_voltage=20.0, every=1):
        self.node = rclpy.create_node("responder", context=ctx)
        self.voltage = list(voltage)
        self.kick_at_ns = kick_at_ns
        self.kick_voltage = kick_voltage
        self.answer = True
        self.every = every          # answer every n-th position only
        self.pos, self.cur, self.truth, self.clock, self.diag = [], [], [], [], []
        n = self.node
        self.pub = n.create_publisher(CoilVoltageCommand, TOPICS["coil_cmd"], QOS)
        self.kick = n.create_publisher(PiezoKickCommand, TOPICS["kick_cmd"], QOS)
        n.create_subscription(ProofMassPosition, TOPICS["position"], self.on_pos, DEEP)
        n.create_subscription(CoilCurrents, TOPICS["currents"], self.cur.append, DEEP)
        n.create_subscription(MagneticState, TOPICS["truth"], self.truth.append, DEEP)
        n.create_subscription(Clock, "/clock", self.clock.append, DEEP)
        n.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, DEEP)

    def on_pos(self, msg):
        self.pos.append(msg)
        if self.kick_at_ns is not None:
            k = PiezoKickCommand(shape=PiezoKickCommand.SHAPE_DOUBLE_EXPONENTIAL,
                                 peak_voltage=self.kick_voltage, tau1=1e-4, tau2=2.5e-3)
            k.start_time.sec = self.kick_at_ns // 1_000_000_000
            k.start_time.nanosec = self.kick_at_ns % 1_000_000_000
            self.kick.publish(k)
            self.kick_at_ns = None
        if self.answer and len(self.pos) % self.every == 0:
            self.send(self.voltage, msg.header.stamp)

    def send(self, voltage, stamp):
        cmd = CoilVoltageCommand(voltage=list(voltage))
        cmd.header.stamp = stamp
        self.pub.publish(cmd)

    def statuses(self, name):
        """All diagnostic statuses called ``name`` received so far."""
        return [s for arr in self.diag for s in arr.status if s.name == name]


class Spinner:
    """Spin an executor in a background thread until stopped."""

    def __init__(self, executor):
        self.executor = executor
        self._stop = threading.Event()
        self.lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            with self.lock:
                self.executor.spin_once(timeout_sec=0.01)

    def call(self, fn, *args, **kwargs):
        """``fn(*args)`` between two spins: rclpy's ActionClient registers a request after
        sending it, so an answer handled in the spinning thread meanwhile is dropped
        ("Ignoring unexpected goal response") unless the send holds the executor off."""
        with self.lock:
            return fn(*args, **kwargs)

    def stop(self):
        self._stop.set()
        self._thread.join(5.0)


def wait_until(pred, timeout, poll=0.01):
    """Poll ``pred`` until true or ``timeout`` s; return its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll)
    return pred()
