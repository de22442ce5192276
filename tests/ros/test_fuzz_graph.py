"""Fuzz the running magnetic graph: every input of every node, at least 10,000 times.

The graph is what `kickcatch launch magnetic` starts (real time, 2 kHz, plant, planner and
controller in their own processes). A separate rclpy process-side node sends generated
messages and requests, drawing each field from NaN, ±inf, ±1e308, subnormals, zeros,
plausible values, empty and huge arrays, random enums and random stamps (seeded: a failure
replays). Fuzzed messages carry ``frame_id`` "fuzz", so what the graph itself publishes can
be told apart. Then: no process died, nothing non-finite was published, every payload that
breaks the contract was counted as refused on /diagnostics, and the graph still moves.
"""
import json
import math
import os
import signal
import time

import numpy as np
import pytest

import rclpy
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray
from kickcatch_interfaces.action import MoveTo
from kickcatch_interfaces.msg import (CoilCurrents, CoilVoltageCommand, MagneticState,
                                      MoveGoal, PiezoKickCommand, ProofMassPosition)
from kickcatch_interfaces.srv import PlanTrajectory, ResetPlant
from rclpy.action import ActionClient
from rclpy.experimental import EventsExecutor
from ros_helpers import DEEP, Spinner, wait_until

from kickcatch_ros.bag import Bag
from kickcatch_ros.contract import MAGNETIC as TOPICS
from kickcatch_ros.launch import Graph, start_graph
from kickcatch_ros.magnetic import piezo
from kickcatch_ros.ros.convert import to_msg_time
from kickcatch_ros.ros.qos import GOAL as GOAL_QOS
from kickcatch_ros.ros.qos import STREAM as QOS

pytestmark = pytest.mark.ros
SEED = 20261218
FUZZ = "fuzz"
SPECIAL = (math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, 0.0, -0.0)
N_STREAM = 8000          # coil commands, kicks, positions, currents, goals
MAX_OPEN = 5             # requests a fuzzing client keeps open per service


class Draw:
    """Seeded field generators."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def pick(self, seq):
        return seq[int(self.rng.integers(len(seq)))]

    def real(self, typical=1.0):
        r = self.rng.random()
        if r < 0.5:
            return float(self.pick(SPECIAL))
        return float(typical * self.rng.standard_normal() * 10.0 ** int(self.rng.integers(-3, 4)))

    def array(self, n_typical=2):
        n = int(self.pick((0, 1, n_typical, n_typical, n_typical, 3, 7, 100_001 if
                           self.rng.random() < 0.02 else 5)))
        return [self.real() for _ in range(n)] if n < 1000 else [1.0] * n

    def stamp_ns(self):
        now = time.time_ns()
        return int(self.pick((0, now, now - 10**6, now + 10**6, now + 3600 * 10**9,
                              now - 10**9, int(self.rng.integers(0, 2**62)))))

    def int32(self):
        return int(self.pick((-2**31, -2, -1, 0, 1, 2, 7, 2**31 - 1)))


def stamped(msg, d):
    msg.header.stamp = to_msg_time(max(d.stamp_ns(), 0) % (2**31 * 10**9))
    msg.header.frame_id = FUZZ
    return msg


def bad_coil(v):
    return len(v) != 2 or not all(math.isfinite(x) for x in v)


def bad_kick(k):
    lo, hi = piezo.TIME_RANGE_S
    if k.shape == PiezoKickCommand.SHAPE_DOUBLE_EXPONENTIAL:
        vals = (k.peak_voltage, k.tau1, k.tau2)
        return (not all(math.isfinite(v) for v in vals) or not lo <= k.tau1 <= hi
                or not lo <= k.tau2 <= hi or k.tau2 < piezo.MIN_TAU_RATIO * k.tau1)
    if k.shape == PiezoKickCommand.SHAPE_SAMPLES:
        return (len(k.samples) > piezo.MAX_SAMPLES or not lo <= k.sample_period <= hi
                or not all(math.isfinite(v) for v in k.samples)
                or len(k.samples) * k.sample_period > piezo.MAX_SAMPLED_S)
    return True


class Fuzzer:
    def __init__(self, ctx):
        self.node = n = rclpy.create_node("fuzzer", context=ctx)
        self.d = Draw(SEED)
        self.pub = {"cmd": n.create_publisher(CoilVoltageCommand, TOPICS["coil_cmd"], QOS),
                    "kick": n.create_publisher(PiezoKickCommand, TOPICS["kick_cmd"], QOS),
                    "pos": n.create_publisher(ProofMassPosition, TOPICS["position"], QOS),
                    "cur": n.create_publisher(CoilCurrents, TOPICS["currents"], QOS),
                    "goal": n.create_publisher(MoveGoal, TOPICS["goal"], GOAL_QOS)}
        self.reset = n.create_client(ResetPlant, TOPICS["reset"])
        self.plan = n.create_client(PlanTrajectory, TOPICS["plan"])
        self.action = ActionClient(n, MoveTo, TOPICS["move_to"])
        self.seen = {k: [] for k in ("cmd", "kick", "pos", "cur", "truth", "diag")}
        for key, typ, topic in (("cmd", CoilVoltageCommand, TOPICS["coil_cmd"]),
                                ("kick", PiezoKickCommand, TOPICS["kick_cmd"]),
                                ("pos", ProofMassPosition, TOPICS["position"]),
                                ("cur", CoilCurrents, TOPICS["currents"]),
                                ("truth", MagneticState, TOPICS["truth"]),
                                ("diag", DiagnosticArray, "/diagnostics")):
            n.create_subscription(typ, topic, self.seen[key].append, DEEP)
        self.sent = dict.fromkeys(("cmd", "kick", "pos", "cur", "goal", "reset", "plan",
                                   "move_to", "cancel"), 0)
        self.bad = dict.fromkeys(("cmd", "kick", "reset", "plan", "move_to"), 0)
        self.reset_futures, self.plan_futures, self.handles = [], [], []

    @staticmethod
    def open_requests(futures):
        return sum(not f.done() for f in futures[-MAX_OPEN:])

    # ----------------------------------------------------------- one message each
    def coil(self):
        v = self.d.array()
        self.bad["cmd"] += bad_coil(v)
        self.pub["cmd"].publish(stamped(CoilVoltageCommand(voltage=v), self.d))

    def kick(self):
        d = self.d
        k = PiezoKickCommand(shape=int(d.pick((0, 0, 1, 1, 2, 255))), peak_voltage=d.real(50.0),
                             tau1=abs(d.real(1e-4)), tau2=abs(d.real(2.5e-3)),
                             sample_period=abs(d.real(1e-4)), samples=d.array(20))
        if d.rng.random() < 0.5:
            k.start_time = to_msg_time(max(d.stamp_ns(), 0) % (2**31 * 10**9))
        self.bad["kick"] += bad_kick(k)
        self.pub["kick"].publish(stamped(k, d))

    def sensors(self):
        d = self.d
        pos = stamped(ProofMassPosition(position=d.real(2.5e-3)), d)
        cur = stamped(CoilCurrents(current=d.array()), d)
        if d.rng.random() < 0.5:
            cur.header.stamp = pos.header.stamp      # a pair the controller may take
        self.pub["pos"].publish(pos)
        self.pub["cur"].publish(cur)

    def goal_msg(self):
        d = self.d
        g = stamped(MoveGoal(goal_index=d.int32(), kick_voltage=d.real(20.0)), d)
        g.start_time = to_msg_time(max(d.stamp_ns(), 0) % (2**31 * 10**9))
        self.pub["goal"].publish(g)

    def reset_request(self):
        d = self.d
        r = ResetPlant.Request(mode=int(d.pick((0, 1, 1, 2, 7, 255))),
                               equilibrium_index=int(d.pick((0, 1, 2, 9, 2**32 - 1))))
        self.bad["reset"] += r.mode not in (0, 1) or (r.mode == 1 and r.equilibrium_index > 1)
        self.reset_futures.append(self.reset.call_async(r))

    def plan_request(self):
        """Only requests that break the documented bounds: a valid one costs seconds of IPOPT."""
        d = self.d
        while True:
            r = PlanTrajectory.Request(
                start_index=d.int32(), goal_index=d.int32(), start_height=d.real(1e-3),
                goal_height=d.real(1e-3), has_initial_state=bool(d.rng.random() < 0.3),
                initial_position=d.real(1e-3), initial_velocity=d.real(), kick_voltage=d.real(50),
                initial_acceleration=d.real(), optimise_kick=bool(d.rng.random() < 0.2),
                n_sigma=int(d.pick((33, 1000, 2**32 - 1))), w1=d.real(), w2=d.real())
            self.bad["plan"] += 1
            self.plan_futures.append(self.plan.call_async(r))
            return

    def move_goal(self, spin):
        d = self.d
        g = MoveTo.Goal(goal_index=d.int32(), kick_voltage=d.real(20.0))
        v = g.kick_voltage
        self.bad["move_to"] += (g.goal_index not in (-1, 0, 1)
                                or not (math.isnan(v) or v == 0.0 or 0 < v <= 100.0))
        self.handles.append(spin.call(self.action.send_goal_async, g))

    def cancel_some(self, spin):
        for fut in self.handles[-5:]:
            if fut.done() and fut.result() is not None and fut.result().accepted:
                spin.call(fut.result().cancel_goal_async)
                self.sent["cancel"] += 1

    # ----------------------------------------------------------------- the run
    def run(self, spin):
        """Stream messages at about 1000/s and requests between them."""
        streams = ((self.coil, "cmd", 3), (self.kick, "kick", 1), (self.sensors, "pos", 2),
                   (self.goal_msg, "goal", 1))
        weights = np.array([w for *_, w in streams], float)
        for i in range(N_STREAM):
            fn, key, _ = streams[int(self.d.rng.choice(len(streams), p=weights / weights.sum()))]
            fn()
            self.sent[key] += 1
            if key == "pos":
                self.sent["cur"] += 1
            if i % 4 == 0:
                self.requests(spin, 1)
            if i % 20 == 0:
                time.sleep(0.02)

    def requests(self, spin, n):
        """A client keeps a few requests open per service (below the services' keep-last
        10: a request beyond that is dropped by DDS before any node sees it)."""
        for _ in range(n):
            r = self.d.rng.random()
            if r < 0.55:
                if self.open_requests(self.reset_futures) < MAX_OPEN:
                    self.reset_request()
                    self.sent["reset"] += 1
            elif r < 0.6:
                if self.open_requests(self.plan_futures) < MAX_OPEN:
                    self.plan_request()
                    self.sent["plan"] += 1
            elif r < 0.95:
                self.move_goal(spin)
                self.sent["move_to"] += 1
            else:
                self.cancel_some(spin)

    def status(self, name):
        st = [s for a in self.seen["diag"] for s in a.status if s.name == name]
        return {kv.key: kv.value for kv in st[-1].values} if st else {}


def graph_own(msgs):
    return [m for m in msgs if m.header.frame_id != FUZZ]


def finite(values):
    return all(math.isfinite(float(v)) for v in values)


def test_fuzzing_every_input_crashes_nothing_publishes_no_nan_and_counts_every_refusal(tmp_path):
    """... with a recorder of every topic beside the graph: it too takes the fuzz, and
    its bag holds every message it received."""
    env = dict(os.environ)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    fz = Fuzzer(ctx)
    ex = EventsExecutor(context=ctx)
    ex.add_node(fz.node)
    spin = Spinner(ex)
    try:
        with Graph(env, echo=False) as g:
            rec = g.start("recorder", "recorder", ["--ros-args", "-p",
                                                   f"output:={tmp_path / 'bag'}"])
            start_graph(g, "magnetic", lockstep=False)
            assert fz.action.wait_for_server(timeout_sec=90.0)
            assert fz.reset.wait_for_service(timeout_sec=60.0)
            assert fz.plan.wait_for_service(timeout_sec=60.0)
            assert wait_until(lambda: all(p.get_subscription_count() > 0
                                          for p in fz.pub.values()), 60.0)
            assert wait_until(lambda: fz.status("plant_simulator: commands")
                              and fz.status("magnetic_controller: loop")
                              and fz.status("trajectory_planner: requests"), 60.0)
            plant0 = counts(fz.status("plant_simulator: commands"))
            ctl0 = counts(fz.status("magnetic_controller: loop"))
            plan0 = counts(fz.status("trajectory_planner: requests"))
            fz.run(spin)
            total = sum(fz.sent.values())
            assert total >= 10_000, fz.sent

            def refused_all():
                p = delta(fz.status("plant_simulator: commands"), plant0)
                c = delta(fz.status("magnetic_controller: loop"), ctl0)
                q = delta(fz.status("trajectory_planner: requests"), plan0)
                return (p.get("rejected_length", 0) + p.get("rejected_nonfinite", 0)
                        + p.get("rejected_stale", 0) >= fz.bad["cmd"]
                        and p.get("kicks_rejected", 0) >= fz.bad["kick"]
                        and p.get("requests_refused", 0) >= fz.bad["reset"]
                        and q.get("refused", 0) >= fz.bad["plan"]
                        and c.get("rejected_goals", 0) >= fz.bad["move_to"])
            assert wait_until(refused_all, 120.0), (
                fz.sent, fz.bad, delta(fz.status("plant_simulator: commands"), plant0),
                delta(fz.status("magnetic_controller: loop"), ctl0),
                delta(fz.status("trajectory_planner: requests"), plan0))
            print("fuzz:", fz.sent, "contract-breaking:", fz.bad,
                  "plant:", delta(fz.status("plant_simulator: commands"), plant0),
                  "controller:", delta(fz.status("magnetic_controller: loop"), ctl0),
                  "planner:", delta(fz.status("trajectory_planner: requests"), plan0))
            assert all(n.proc.poll() is None for n in g.nodes), \
                [(n.name, n.lines[-5:]) for n in g.nodes if n.proc.poll() is not None]
            # every service request was answered
            assert wait_until(lambda: all(f.done() for f in fz.reset_futures + fz.plan_futures),
                              120.0)
            # nothing non-finite from the graph itself
            cmds = graph_own(fz.seen["cmd"])
            assert len(cmds) > 1000
            assert all(len(c.voltage) == 2 and finite(c.voltage) for c in cmds)
            assert all(finite((k.peak_voltage, k.tau1, k.tau2)) for k in graph_own(fz.seen["kick"]))
            assert all(finite([m.position]) for m in graph_own(fz.seen["pos"]))
            assert all(len(m.current) == 2 and finite(m.current) for m in graph_own(fz.seen["cur"]))
            assert len(fz.seen["truth"]) > 1000
            assert all(finite([t.position, t.velocity, t.piezo_voltage, *t.current,
                               *t.coil_voltage]) for t in fz.seen["truth"])
            assert all(0.0 <= t.piezo_voltage <= 100.0 for t in fz.seen["truth"])
            # and the graph still works: a planned move from the lower well to the rest. An
            # attempt may abort only for a natural stall of this 2-core machine over the
            # controller's stale_timeout_s (issue 10; the clean-clone CI met one): then the
            # plant is reset and it tries again
            reasons = []
            for _ in range(3):
                assert settle_in_well(fz, spin, 0)
                fut = spin.call(fz.action.send_goal_async,
                                MoveTo.Goal(goal_index=MoveTo.Goal.REST, kick_voltage=math.nan))
                assert wait_until(fut.done, 30.0) and fut.result().accepted
                res = spin.call(fut.result().get_result_async)
                assert wait_until(res.done, 180.0)
                message = res.result().result.message
                if res.result().status == GoalStatus.STATUS_SUCCEEDED:
                    break
                assert "stale" in message or "gap" in message, message
                reasons.append(message)
            assert res.result().status == GoalStatus.STATUS_SUCCEEDED, reasons
            print("fuzzed graph: moves aborted by natural stalls:", reasons)
            os.killpg(rec.proc.pid, signal.SIGINT)
            assert rec.proc.wait(60) == 0, rec.lines[-10:]
            summary = json.loads(next(ln for ln in reversed(rec.lines) if ln.startswith("{")))
        bag = Bag(tmp_path / "bag")
        assert all(c["received"] == c["written"] for c in summary["topics"].values()), summary
        n = 0
        for m in bag.messages(list(bag.topics())):     # every message decodes
            bag.decode(m)
            n += 1
        assert n == summary["message_count"] > 10_000
        replay_under_fuzzed_pauses(fz, spin, bag, env)
    finally:
        spin.stop()
        fz.node.destroy_node()
        ctx.shutdown()


def replay_under_fuzzed_pauses(fz, spin, bag, env):
    """The replayer plays the fuzzed bag while its pause services get random requests; it
    ends, exit 0, with every message published once."""
    from std_srvs.srv import SetBool, Trigger
    set_paused = fz.node.create_client(SetBool, "/replayer/set_paused")
    toggle = fz.node.create_client(Trigger, "/replayer/toggle_paused")
    with Graph(env, echo=False) as g:
        rep = g.start("replayer", "replayer", ["--ros-args", "-p", f"bag:={bag.path}",
                                               "-p", "rate:=5.0", "-p", "start_paused:=true",
                                               "-p", "wait_for_subscribers_s:=0.0"])
        assert set_paused.wait_for_service(timeout_sec=30.0) and toggle.wait_for_service(30.0)
        futs = {"set": [], "toggle": []}
        for i in range(300):
            # at most MAX_OPEN requests open per service: beyond the service's keep-last
            # 10, DDS drops a request before the replayer sees it (found when the
            # replayer, busy publishing, answered slower than 5 ms)
            key = "set" if i % 2 else "toggle"
            assert wait_until(lambda: Fuzzer.open_requests(futs[key]) < MAX_OPEN, 30.0)
            if key == "set":
                req = SetBool.Request(data=bool(fz.d.rng.random() < 0.5))
                futs[key].append(spin.call(set_paused.call_async, req))
            else:
                futs[key].append(spin.call(toggle.call_async, Trigger.Request()))
            time.sleep(0.005)
            assert rep.proc.poll() is None, "the replayer ended while paused requests were open"
        assert wait_until(lambda: all(f.done() for f in futs["set"] + futs["toggle"]), 60.0)
        while rep.proc.poll() is None:        # play it out
            spin.call(set_paused.call_async, SetBool.Request(data=False))
            time.sleep(0.5)
        assert rep.proc.returncode == 0, rep.lines[-10:]
        out = json.loads(next(ln for ln in reversed(rep.lines) if ln.startswith("{")))
    assert out["message_count"] == sum(1 for _ in bag.messages(list(bag.topics())))


def settle_in_well(fz, spin, index):
    """Reset the plant into well ``index`` once no fuzzed goal runs any more."""
    for fut in fz.handles:
        if fut.done() and fut.result() is not None and fut.result().accepted:
            spin.call(fut.result().cancel_goal_async)
    end = time.monotonic() + 120.0
    while time.monotonic() < end:
        if fz.status("magnetic_controller: loop").get("mode") == "rest":
            break
        time.sleep(0.2)
    fut = fz.reset.call_async(ResetPlant.Request(mode=1, equilibrium_index=index))
    if not (wait_until(fut.done, 30.0) and fut.result().success):
        return False
    time.sleep(1.0)                  # the observer converges on the new state
    return True


def counts(values):
    return {k: int(v) for k, v in values.items() if v.lstrip("-").isdigit()}


def delta(now, before):
    return {k: v - before.get(k, 0) for k, v in counts(now).items()}


# ------------------------------------------------------------------ the sphere graph
N_SPHERE = 10_000


def bad_beam(v):
    return len(v) != 4 or not all(math.isfinite(x) for x in v)


def bad_program(p):
    arrays = (p.amplitude, p.delay, p.width)
    return (any(len(a) != 4 for a in arrays)
            or not all(math.isfinite(x) for a in arrays for x in a)
            or any(x < 0 for a in (p.delay, p.width) for x in a))


def bad_normal(v):
    n = np.array([v.x, v.y, v.z])
    return not np.all(np.isfinite(n)) or abs(np.linalg.norm(n) - 1.0) > 1e-3 or n[2] <= 0


class SphereFuzzer:
    def __init__(self, ctx):
        from geometry_msgs.msg import Vector3, Vector3Stamped
        from kickcatch_interfaces.msg import BeamVoltageCommand, PulseProgram, SphereReference
        from kickcatch_interfaces.msg import SphereState
        from kickcatch_interfaces.srv import SetControllerMode
        from std_srvs.srv import Trigger

        from kickcatch_ros.contract import SPHERE
        from kickcatch_ros.ros.qos import REFERENCE
        self.types = dict(V3=Vector3, V3S=Vector3Stamped, Beam=BeamVoltageCommand,
                          Prog=PulseProgram, Ref=SphereReference, Mode=SetControllerMode,
                          Trigger=Trigger)
        self.node = n = rclpy.create_node("sphere_fuzzer", context=ctx)
        self.d = Draw(SEED + 1)
        self.pub = {"beam": n.create_publisher(BeamVoltageCommand, SPHERE["beam_cmd"], QOS),
                    "prog": n.create_publisher(PulseProgram, SPHERE["pulse_cmd"], QOS),
                    "normal": n.create_publisher(Vector3Stamped, SPHERE["normal"], QOS),
                    "ref": n.create_publisher(SphereReference, SPHERE["reference"], REFERENCE)}
        self.reset = n.create_client(Trigger, SPHERE["reset"])
        self.mode = n.create_client(SetControllerMode, "/sphere_controller/set_mode")
        self.forget = n.create_client(Trigger, "/sphere_controller/reset_state")
        self.seen = {k: [] for k in ("beam", "prog", "normal", "truth", "diag")}
        for key, typ, topic in (("beam", BeamVoltageCommand, SPHERE["beam_cmd"]),
                                ("prog", PulseProgram, SPHERE["pulse_cmd"]),
                                ("normal", Vector3Stamped, SPHERE["normal"]),
                                ("truth", SphereState, SPHERE["truth"]),
                                ("diag", DiagnosticArray, "/diagnostics")):
            n.create_subscription(typ, topic, self.seen[key].append, DEEP)
        self.sent = dict.fromkeys(("beam", "prog", "normal", "ref", "reset", "mode", "forget"), 0)
        self.bad = dict.fromkeys(("beam", "prog", "normal", "ref", "mode"), 0)
        self.futures = {"reset": [], "mode": [], "forget": []}
        self.spin = None    # the Spinner: requests are sent between two spins

    def vector(self):
        d = self.d
        if d.rng.random() < 0.3:       # a plausible unit normal now and then
            v = np.array([d.rng.normal(0, 0.01), d.rng.normal(0, 0.01), 1.0])
            v /= np.linalg.norm(v)
            return self.types["V3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))
        return self.types["V3"](x=d.real(), y=d.real(), z=d.real())

    def one(self):
        d, T = self.d, self.types
        r = d.rng.random()
        if r < 0.3:
            msg = stamped(T["Beam"](voltage=d.array(4)), d)
            self.bad["beam"] += bad_beam(msg.voltage)
            self.pub["beam"].publish(msg)
            self.sent["beam"] += 1
        elif r < 0.55:
            msg = stamped(T["Prog"](amplitude=d.array(4), delay=[abs(d.real(1e-3)) if
                                                                  d.rng.random() < .7 else
                                                                  d.real() for _ in range(4)],
                                    width=d.array(4)), d)
            if d.rng.random() < 0.5:
                msg.start_time = to_msg_time(max(d.stamp_ns(), 0) % (2**31 * 10**9))
            self.bad["prog"] += bad_program(msg)
            self.pub["prog"].publish(msg)
            self.sent["prog"] += 1
        elif r < 0.85:
            msg = stamped(T["V3S"](vector=self.vector()), d)
            self.bad["normal"] += bad_normal(msg.vector)
            self.pub["normal"].publish(msg)
            self.sent["normal"] += 1
        elif r < 0.9:
            k = int(d.pick((0, 1, 1, 2, 5)))
            msg = stamped(T["Ref"](normal=[self.vector() for _ in range(k)],
                                   t=d.array(k) if d.rng.random() < 0.5 else []), d)
            msg.start_time = to_msg_time(max(d.stamp_ns(), 0) % (2**31 * 10**9))
            self.pub["ref"].publish(msg)
            self.sent["ref"] += 1
        else:
            self.request()

    def request(self):
        d, T = self.d, self.types
        key = d.pick(("reset", "mode", "mode", "forget"))
        futs = self.futures[key]
        if sum(not f.done() for f in futs[-MAX_OPEN:]) >= MAX_OPEN:
            return
        if key == "mode":
            mode = d.pick(("basic", "extended", "", "EXTENDED", "x" * 10_000, "\u00e9\u0000?"))
            self.bad["mode"] += mode not in ("basic", "extended")
            futs.append(self.spin.call(self.mode.call_async, T["Mode"].Request(mode=mode)))
        else:
            client = self.reset if key == "reset" else self.forget
            futs.append(self.spin.call(client.call_async, T["Trigger"].Request()))
        self.sent[key] += 1

    def status(self, name):
        st = [s for a in self.seen["diag"] for s in a.status if s.name == name]
        return {kv.key: kv.value for kv in st[-1].values} if st else {}


def test_fuzzing_the_sphere_graph_crashes_nothing_publishes_no_nan_and_counts_every_refusal():
    env = dict(os.environ)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    fz = SphereFuzzer(ctx)
    ex = EventsExecutor(context=ctx)
    ex.add_node(fz.node)
    spin = fz.spin = Spinner(ex)
    plant, ctl = "plant_simulator: commands", "sphere_controller: loop"
    try:
        with Graph(env, echo=False) as g:
            start_graph(g, "sphere", lockstep=False)
            assert fz.reset.wait_for_service(timeout_sec=90.0)
            assert fz.mode.wait_for_service(timeout_sec=60.0)
            assert wait_until(lambda: all(p.get_subscription_count() > 0
                                          for p in fz.pub.values()), 60.0)
            assert wait_until(lambda: fz.status(plant) and fz.status(ctl), 60.0)
            p0, c0 = counts(fz.status(plant)), counts(fz.status(ctl))
            i = 0
            while sum(fz.sent.values()) < N_SPHERE:   # a request skipped while 5 are open
                fz.one()
                i += 1
                if i % 20 == 0:
                    time.sleep(0.02)
            assert sum(fz.sent.values()) >= 10_000, fz.sent

            def refused_all():
                p, c = delta(fz.status(plant), p0), delta(fz.status(ctl), c0)
                beam = sum(v for k, v in p.items() if k.startswith("rejected_"))
                progs = sum(v for k, v in p.items() if k.startswith("programs_rejected_"))
                return (beam >= fz.bad["beam"]
                        and progs + p.get("programs_accepted", 0) >= fz.sent["prog"]
                        and progs >= fz.bad["prog"]
                        and c.get("refused_requests", 0) >= fz.bad["mode"])
            assert all(n.proc.poll() is None for n in g.nodes), \
                [(n.name, n.lines[-8:]) for n in g.nodes if n.proc.poll() is not None]
            assert wait_until(lambda: all(f.done() for fs in fz.futures.values() for f in fs),
                              120.0), {k: sum(not f.done() for f in v) for k, v in fz.futures.items()}
            ok = wait_until(refused_all, 60.0)
            answers = [f.result().success for f in fz.futures["mode"] if f.done()]
            assert ok, (f"sent {fz.sent} bad {fz.bad} plant {delta(fz.status(plant), p0)} "
                        f"controller {delta(fz.status(ctl), c0)} mode answers: "
                        f"{len(answers)}, refused {answers.count(False)}")
            c = delta(fz.status(ctl), c0)
            print("sphere fuzz:", fz.sent, "contract-breaking:", fz.bad,
                  "plant:", delta(fz.status(plant), p0), "controller:", c)
            # bad normals and references are refused by the controller (some never reach a
            # check: a normal stamped like one already seen, a reference after the newest)
            assert c.get("refused_samples", 0) > 0 and c.get("rejected_references", 0) > 0
            assert all(n.proc.poll() is None for n in g.nodes), \
                [(n.name, n.lines[-5:]) for n in g.nodes if n.proc.poll() is not None]
            own = [m for m in fz.seen["normal"] if m.header.frame_id != FUZZ]
            assert len(own) > 1000
            assert all(finite([m.vector.x, m.vector.y, m.vector.z]) for m in own)
            assert all(len(m.voltage) == 4 and finite(m.voltage)
                       for m in fz.seen["beam"] if m.header.frame_id != FUZZ)
            assert all(finite([*m.amplitude, *m.delay, *m.width])
                       for m in fz.seen["prog"] if m.header.frame_id != FUZZ)
            assert len(fz.seen["truth"]) > 1000
    finally:
        spin.stop()
        fz.node.destroy_node()
        ctx.shutdown()


# ------------------------------------------------------------ the clients' sensor inputs
N_CLIENT = 3000


def test_fuzzing_open_loop_kicks_sensor_inputs_neither_ends_nor_corrupts_its_run(tmp_path):
    """open_loop_kick (a lock-step client) between the plant's real samples gets 3000
    generated sensor messages: NaN, ±inf, huge and subnormal positions, currents of any
    length, stamps from zero to far ahead. It answers every real sample with a finite 0 V
    command, ignores and counts the rest (a spoofed far-future stamp used to end its run),
    and ends after the real samples' duration with a finite summary, exit 0."""
    env = dict(os.environ)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("client_fuzzer", context=ctx)
    d = Draw(SEED + 1)
    pos_pub = node.create_publisher(ProofMassPosition, TOPICS["position"], QOS)
    cur_pub = node.create_publisher(CoilCurrents, TOPICS["currents"], QOS)
    cmds = []
    node.create_subscription(CoilVoltageCommand, TOPICS["coil_cmd"], cmds.append, DEEP)
    ex = EventsExecutor(context=ctx)
    ex.add_node(node)
    spin = Spinner(ex)
    summary = tmp_path / "summary.json"
    dt_ns, n_real = 500_000, 200                       # 0.1 s of plant time at 2 kHz
    try:
        with Graph(env, echo=False) as g:
            olk = g.start("open_loop_kick", "open_loop_kick", [
                "--ros-args", "-p", "duration_s:=0.0995", "-p", f"summary_file:={summary}"])
            assert wait_until(lambda: pos_pub.get_subscription_count() > 0
                              and node.count_publishers(TOPICS["coil_cmd"]) > 0, 60.0)
            time.sleep(1.0)
            implausible = 0
            for k in range(n_real):
                real = ProofMassPosition(position=2.5e-3)
                real.header.stamp = to_msg_time(k * dt_ns)
                cur = CoilCurrents(current=[0.0, 0.0])
                cur.header.stamp = real.header.stamp
                for _ in range(N_CLIENT // n_real):      # hostile messages between samples
                    p = stamped(ProofMassPosition(position=d.real(2.5e-3)), d)
                    p.header.stamp = to_msg_time(d.pick((0, (k - 3) * dt_ns if k > 3 else 0,
                                                         k * dt_ns + 10**9 + 1, 2**62 % (2**31 * 10**9))))
                    implausible += 1
                    pos_pub.publish(p)
                    cur_pub.publish(stamped(CoilCurrents(current=d.array()), d))
                pos_pub.publish(real)
                cur_pub.publish(cur)
                # lock-step: the next real sample once this one is answered
                assert wait_until(lambda: any(c.header.stamp == real.header.stamp for c in cmds),
                                  10.0), (k, olk.lines[-5:])
            assert olk.proc.wait(60) == 0, olk.lines[-10:]
        out = json.loads(summary.read_text())
        assert out["samples"] == n_real and out["t_end_s"] == pytest.approx((n_real - 1) * dt_ns * 1e-9)
        measured = {k: v for k, v in out.items() if k != "final_truth_m"}   # no truth here: NaN
        assert all(math.isfinite(v) for v in measured.values() if isinstance(v, float)), out
        assert out["final_position_m"] == pytest.approx(2.5e-3)
        assert out["ignored_messages"] >= implausible * 0.9     # the rest: a repeated stamp, answered
        assert all(len(c.voltage) == 2 and c.voltage.tolist() == [0.0, 0.0] for c in cmds)
    finally:
        spin.stop()
        ctx.shutdown()


def test_the_tours_record_keeps_only_plausible_sensor_messages():
    """The tour client's sensor callbacks (called in-process: over DDS its MoveTo would need
    the whole graph) drop non-finite positions and currents of another length or
    non-finite, so its dwell check and plots never meet a ragged or NaN record."""
    from kickcatch_ros.ros.tour_node import Tour
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        tour = Tour(context=ctx)
        d = Draw(SEED + 2)
        bad = 0
        for k in range(2000):
            pos = ProofMassPosition(position=d.real(2.5e-3) if k % 2 else 2.5e-3)
            cur = CoilCurrents(current=d.array() if k % 2 else [1e-3, -1e-3])
            pos.header.stamp = cur.header.stamp = to_msg_time(k * 500_000)
            tour.on_pos(pos)
            tour.on_cur(cur)
            bad += (not math.isfinite(pos.position)) + bad_coil(list(cur.current))
        assert bad > 500 and tour.ignored == bad
        assert all(math.isfinite(z) for z in tour.z)
        assert all(len(i) == 2 and all(map(math.isfinite, i)) for i in tour.i)
        assert math.isfinite(tour.dwell(None, 0.1, 0.5))  # all samples in: no spin needed
        tour.destroy_node()
    finally:
        ctx.shutdown()
