"""The rig contract (msg_schemas/README.md), passed by the plant simulator and by the
magnetic driver over a scripted fake device alike (issue 12: the simulator can be swapped
for the rig).

Each rig runs as its own OS process from its executable, at its defaults (2 kHz,
stale_command_s 5 ms, cmd_timeout_s 10 ms, command_delay_samples 3), and is driven from
this process over real rclpy/Fast DDS: topics, types and offered QoS; the sample rate
against this process's wall clock; stamps that are true times; valid commands applied;
NaN, wrong-length, stale, future and backwards commands rejected and counted on
/diagnostics; the watchdog's 0 V when commands stop. The same assertions for both rigs.

The rate: a real-time rig publishes one sample per period, and a late tick publishes only
its newest sample and reports each skipped one as an overrun (README, "Real-time mode").
So every sample period of a window is either a sample that arrived here or a reported
overrun, and that sum is asserted; how many were skipped is the machine's load (Python at
2 kHz on two shared cores: README, "Real time at 2 kHz"), printed, not asserted.
"""
import math
import os
import subprocess
import time
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import rclpy  # ROS is no option here: a missing rclpy fails the suite
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from kickcatch_interfaces.msg import CoilCurrents, CoilVoltageCommand, ProofMassPosition  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy  # noqa: E402

import fake_device  # noqa: E402
from ros_helpers import DEEP, Spinner, wait_until  # noqa: E402

from kickcatch_ros import contract  # noqa: E402
from kickcatch_ros.contract import MAGNETIC as TOPICS  # noqa: E402
from kickcatch_ros.launch import Graph, executable, share_dir  # noqa: E402
from kickcatch_ros.ros.convert import from_msg_time, to_msg_time  # noqa: E402
from kickcatch_ros.ros.qos import STREAM as QOS  # noqa: E402
from kickcatch_ros.settings import PARAMS_DIR, load_params  # noqa: E402

pytestmark = pytest.mark.ros

TESTS = Path(__file__).resolve().parents[1]   # tests/: fake_device.py
RATE_HZ = contract.MAGNETIC_RATE_HZ
T_NS = round(1e9 / RATE_HZ)
WINDOW_S = 2.0            # wall s over which the rate is measured
RATE_TOL = 0.05           # relative
VOLTS = (3.0, 3.0)        # the valid command: 10.7 mA through 281 ohm
I_ON, I_OFF = VOLTS[0] / fake_device.R_OHM, 1e-4   # A: coils on, and "off" (noise 10 uA)

# msg_schemas/README.md, "Magnetic actuator": what every magnetic rig publishes and takes
OFFERED = {TOPICS["position"]: "kickcatch_interfaces/msg/ProofMassPosition",
           TOPICS["currents"]: "kickcatch_interfaces/msg/CoilCurrents",
           contract.DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray"}
TAKEN = {TOPICS["coil_cmd"]: "kickcatch_interfaces/msg/CoilVoltageCommand",
         TOPICS["kick_cmd"]: "kickcatch_interfaces/msg/PiezoKickCommand"}


@dataclass(frozen=True)
class Rig:
    exe: str
    files: tuple[str, ...]        # params files, the node's own first
    overrides: tuple[str, ...]    # -p values ({record}: the fake device's record file)


RIGS = {
    "plant_simulator": Rig("plant_simulator", ("plant_simulator.yaml", "magnetic_actuator.yaml"),
                           ("clock_mode:=realtime",)),
    "magnetic_driver": Rig("magnetic_driver", ("magnetic_driver.yaml",),
                           ("device:=fake_device:FakeDevice", "device_config:={record}")),
}


def rig_args(rig: Rig, record: Path) -> list[str]:
    args = ["--ros-args"]
    for f in rig.files:
        args += ["--params-file", str(share_dir() / "params" / f)]
    for o in rig.overrides:
        args += ["-p", o.format(record=record)]
    return args


def rig_env() -> dict[str, str]:
    """This run's ROS environment, with tests/ on PYTHONPATH (the driver imports the fake
    device from there by its ``device`` parameter)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(TESTS), env.get("PYTHONPATH")) if p)
    return env


def full(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


class Client:
    """A controller stand-in: answers each position with VOLTS stamped like it while
    ``answer``; keeps every arrival and the rig's diagnostics by their stamps.

    Samples are kept in flat arrays, not as objects: 4000 messages a second would give
    this process's garbage collector more to walk with every second, and its pauses
    would make the answers late (stale at the rig). Readers copy them by slicing (under
    the GIL) before numpy sees them: an array exporting its buffer cannot grow."""

    def __init__(self, ctx):
        self.node = rclpy.create_node("contract_client", context=ctx)
        self.answer = True
        self.status_names: set[str] = set()
        self._arr = array("q")          # per position: stamp, wall ns, monotonic ns
        self._pos = array("d")          # m
        self._cur_t = array("q")        # per currents message: stamp
        self._cur_i = array("d")        # A, two per message
        self.commands: list[tuple[int, object]] = []      # (stamp, '<rig>: commands' status)
        self.timing: list[tuple[int, dict[str, str]]] = []
        self.sent_ns: int | None = None       # stamp of the newest answer sent
        self.pub = self.node.create_publisher(CoilVoltageCommand, TOPICS["coil_cmd"], QOS)
        self.node.create_subscription(ProofMassPosition, TOPICS["position"], self.on_pos, DEEP)
        self.node.create_subscription(CoilCurrents, TOPICS["currents"], self.on_cur, DEEP)
        self.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS, self.on_diag, DEEP)

    def on_pos(self, msg: ProofMassPosition) -> None:
        wall, mono = time.time_ns(), time.monotonic_ns()
        stamp = from_msg_time(msg.header.stamp)
        self._arr.extend((stamp, wall, mono))
        self._pos.append(msg.position)
        if self.answer:
            self.send(VOLTS, stamp)
            self.sent_ns = stamp

    def on_cur(self, msg: CoilCurrents) -> None:
        if len(msg.current) == 2:
            self._cur_t.append(from_msg_time(msg.header.stamp))
            self._cur_i.extend(msg.current)

    def arrivals(self) -> np.ndarray:
        """(n, 3) int64: stamp, wall ns and monotonic ns at arrival of every position."""
        return np.array(self._arr[:], dtype=np.int64).reshape(-1, 3)

    def positions(self) -> np.ndarray:
        return np.array(self._pos[:])

    def last_stamp(self) -> int:
        return self._arr[-3] if self._arr else 0

    def currents(self) -> tuple[np.ndarray, np.ndarray]:
        """Stamps (n,) and the larger |current| (n,) of every currents message."""
        t, i = self._cur_t[:], self._cur_i[:]
        n = min(len(t), len(i) // 2)
        t = np.array(t, dtype=np.int64)[:n]
        return t, np.abs(np.array(i)[:2 * n].reshape(-1, 2)).max(axis=1)

    def last_currents(self) -> tuple[float, ...]:
        return tuple(self._cur_i[-2:]) if self._cur_i else ()

    def on_diag(self, arr: DiagnosticArray) -> None:
        # a rig names its statuses '<node name>: ...' (plant_simulator, magnetic_driver)
        stamp = from_msg_time(arr.header.stamp)
        for st in arr.status:
            self.status_names.add(st.name)
            if st.name.endswith(": commands"):
                self.commands.append((stamp, st))
            elif st.name.endswith(": timing"):
                self.timing.append((stamp, {kv.key: kv.value for kv in st.values}))

    def send(self, voltage, stamp_ns: int) -> None:
        cmd = CoilVoltageCommand(voltage=[float(v) for v in voltage])
        cmd.header.stamp = to_msg_time(stamp_ns)
        self.pub.publish(cmd)

    def commands_status(self, since_ns: int = 0):
        """The newest commands status if stamped at or after ``since_ns`` (else None: this
        process may read the diagnostics late)."""
        return self.commands[-1][1] if self.commands and self.commands[-1][0] >= since_ns \
            else None

    def counters(self, since_ns: int = 0) -> dict[str, int]:
        st = self.commands_status(since_ns)
        return {kv.key: int(kv.value) for kv in st.values} if st else {}

    def timing_after(self, since_ns: int):
        """(stamp, values) of the first timing status stamped at or after ``since_ns``."""
        return next(((s, v) for s, v in list(self.timing) if s >= since_ns), None)


def _endpoints(spin, node, kind: str, topic: str, rig: str):
    infos = spin.call(getattr(node, f"get_{kind}_info_by_topic"), full(topic))
    return [i for i in infos if i.node_name == rig]


@pytest.mark.parametrize("rig_name", list(RIGS))
def test_the_rig_offers_the_contract(rig_name, ros_context, tmp_path):
    rig = RIGS[rig_name]
    # the defaults under test are the contract's (no default loosened to pass)
    own = load_params([PARAMS_DIR / f for f in rig.files], rig_name)
    assert (own["sample_rate_hz"], own["stale_command_s"], own["cmd_timeout_s"],
            own["command_delay_samples"]) == (RATE_HZ, 0.005, 0.01,
                                              contract.COMMAND_DELAY_SAMPLES)
    timeout_s, stale_s, delay = own["cmd_timeout_s"], own["stale_command_s"], \
        own["command_delay_samples"]
    record = tmp_path / "device_record.txt"
    driver = rig_name == "magnetic_driver"
    figures: dict[str, float] = {}
    with Graph(rig_env(), echo=False) as graph:
        proc = graph.start(rig_name, rig.exe, rig_args(rig, record))
        client = Client(ros_context)
        ex = EventsExecutor(context=ros_context)
        ex.add_node(client.node)
        spin = Spinner(ex)
        try:
            # ---- topics, types and offered QoS
            def discovered():
                return all(_endpoints(spin, client.node, "publishers", t, rig_name)
                           for t in OFFERED) and \
                    all(_endpoints(spin, client.node, "subscriptions", t, rig_name)
                        for t in TAKEN)
            assert wait_until(discovered, 60.0), proc.lines[-5:]
            for kind, table in (("publishers", OFFERED), ("subscriptions", TAKEN)):
                for topic, msg_type in table.items():
                    eps = _endpoints(spin, client.node, kind, topic, rig_name)
                    assert [e.topic_type for e in eps] == [msg_type], (kind, topic)
                    qos = eps[0].qos_profile
                    assert qos.reliability == ReliabilityPolicy.RELIABLE, (kind, topic, qos)
                    assert qos.durability == DurabilityPolicy.VOLATILE, (kind, topic, qos)
                    if qos.history != HistoryPolicy.UNKNOWN:   # DDS discovery carries no depth
                        assert qos.depth == contract.STREAM_QOS.depth, (kind, topic, qos)
            if driver:   # simulator-only names are not offered by a rig
                for topic in (TOPICS["truth"], contract.CLOCK):
                    assert not _endpoints(spin, client.node, "publishers", topic, rig_name)

            # ---- a valid command is applied: the coil currents follow it (R^-1 u)
            def coils_on():
                cur = client.last_currents()
                return cur and all(abs(i - I_ON) < 1e-4 for i in cur)
            assert wait_until(coils_on, 30.0), (client.last_currents(), proc.lines[-5:])
            # this process has worked off its start-up backlog: the newest sample is recent
            assert wait_until(lambda: 0 <= time.time_ns() - client.last_stamp() < 50e6, 10.0)

            # ---- the rate against this process's wall clock; stamps are true times
            w0, m0 = time.time_ns(), time.monotonic_ns()
            time.sleep(WINDOW_S)
            m1 = time.monotonic_ns()
            # the window [a, b) between two timing statuses (their stamps are true times)
            assert wait_until(lambda: client.timing_after(w0 + round(WINDOW_S * 1e9)), 5.0)
            (a, ta), (b, tb) = client.timing_after(w0), client.timing_after(w0 + WINDOW_S * 1e9)
            assert wait_until(lambda: client.last_stamp() >= b, 5.0)
            arr = client.arrivals()
            got = arr[(arr[:, 0] >= a) & (arr[:, 0] < b)]
            published = int(tb["published"]) - int(ta["published"])
            overruns = int(tb["overruns"]) - int(ta["overruns"])
            periods = (b - a) / T_NS
            ages = (got[:, 1] - got[:, 0]) * 1e-9
            p50, p99 = np.percentile(ages, (50, 99))
            in_window = arr[(arr[:, 2] >= m0) & (arr[:, 2] < m1)]
            figures.update(
                arrivals_per_s=len(in_window) / ((m1 - m0) * 1e-9),
                published_share=published / periods, overruns=overruns,
                age_p50_ms=p50 * 1e3, age_p99_ms=p99 * 1e3, age_min_ms=ages.min() * 1e3,
                age_max_ms=ages.max() * 1e3)
            # each period of the window: a sample that arrived here, or a reported overrun
            assert len(got) == published, (len(got), published, figures)
            assert abs((len(got) + overruns) * 1e9 / (b - a) - RATE_HZ) <= RATE_TOL * RATE_HZ, \
                figures
            assert tb["resyncs"] == ta["resyncs"], (ta, tb)
            # the stamps are true times: a sample's age on arrival (this process's wall clock
            # minus its stamp) is never negative and typically a fraction of a sample; its
            # tail is this process's own latency on a loaded machine (printed)
            assert ages.min() > -1e-3 and p50 < 5e-3, figures
            steps = np.diff(arr[:, 0])
            assert np.all(steps > 0) and np.all(steps % T_NS == 0)   # on the sample grid
            assert wait_until(lambda: client.counters().get("accepted", 0) > 1000, 5.0)
            # its diagnostics name the rig's node
            assert {f"{rig_name}: commands", f"{rig_name}: timing"} <= client.status_names
            c = client.counters()
            figures.update(accepted=c["accepted"], rejected_stale=c["rejected_stale"],
                           watchdog_trips=c["watchdog_trips"])
            if driver:    # the device got the command's voltages; its readings were published
                assert any(w[2:] == VOLTS for w in fake_device.read_record(record)["w"])
                script = {fake_device.scripted_position(n)
                          for n in range(fake_device.PERIOD_READS)}
                positions = client.positions()
                assert set(np.unique(positions).tolist()) <= script and positions.max() > 1e-3

            # ---- the watchdog: commands stop -> 0 V within cmd_timeout_s
            # (stopped while this process keeps up and the coils are on: the answers just
            # before the stop are on time, not rejected as stale)
            assert wait_until(lambda: coils_on() and
                              time.time_ns() - client.last_stamp() < 2e6, 10.0)
            client.answer = False
            time.sleep(0.05)
            last_ns = client.sent_ns
            st = lambda: client.commands_status()  # noqa: E731
            assert wait_until(lambda: st().level == b"\x02" and "watchdog" in st().message,
                              5.0), st()
            assert wait_until(lambda: client.currents()[0][-1] > last_ns + 0.05e9, 5.0)
            # the command answering sample j is applied from j + D (or, late, up to
            # stale_command_s after it); 0 V from cmd_timeout_s after that, read a sample on
            # (a late tick publishes only its newest sample: the first one seen at 0 V may
            # come later, but no sample stamped after the bound shows the coils on)
            bound_ns = (timeout_s + stale_s + (delay + 2) * T_NS * 1e-9) * 1e9
            cur_t, cur_i = client.currents()
            after = [(s - last_ns, i) for s, i in zip(cur_t.tolist(), cur_i.tolist())
                     if s > last_ns]
            on = [ds for ds, i in after if i >= I_OFF]
            off = [ds for ds, i in after if i < I_OFF]
            assert off and (not on or max(on) < bound_ns), (
                [(ds * 1e-6, i) for ds, i in after[:60]], client.timing[-1:])
            figures["last_on_ms"] = max(on, default=0) * 1e-6
            figures["first_off_ms"] = off[0] * 1e-6
            if driver:   # the device held the command, then got 0 V at every sample
                writes = fake_device.read_record(record)["w"]
                last_on = max(n for n, w in enumerate(writes) if any(w[2:]))
                assert writes[last_on][2:] == VOLTS and len(writes) > last_on + 20

            # ---- bad commands: rejected by kind, counted, the coils stay at 0 V
            quiet = time.time_ns() + 50_000_000     # counters once no answer is in flight
            assert wait_until(lambda: client.counters(quiet), 5.0)
            before = client.counters(quiet)
            now = time.time_ns()
            client.send([math.nan, 0.0], now - 2_000_000)          # non-finite
            client.send([1.0, 2.0, 3.0], now - 2_000_000)          # wrong length
            client.send([1.0, 1.0], now - 20_000_000)              # stale: 20 ms old
            client.send([1.0, 1.0], now + 20_000_000)              # 20 ms in the future
            client.send([1.0, 1.0], last_ns - T_NS)                # older than the newest accepted
            expected = dict(before, rejected_nonfinite=before["rejected_nonfinite"] + 1,
                            rejected_length=before["rejected_length"] + 1,
                            rejected_stale=before["rejected_stale"] + 3)
            assert wait_until(lambda: client.counters(now) == expected, 5.0), (
                before, client.counters())
            time.sleep(0.05)
            assert client.counters(now) == expected              # and nothing else counted
            assert st().level == b"\x02" and max(map(abs, client.last_currents())) < I_OFF
            if driver:   # nothing of the rejected commands reached the device
                writes = fake_device.read_record(record)["w"]
                assert max(n for n, w in enumerate(writes) if any(w[2:])) == last_on
        finally:
            spin.stop()
            client.node.destroy_node()   # else it stays in the DDS graph of later tests
        codes = graph.stop()
    print(f"\n{rig_name}: " + ", ".join(f"{k} {v:.3f}" for k, v in figures.items()))
    assert codes[rig_name] == 0, proc.lines[-10:]          # SIGINT: a clean exit
    if driver:   # and the driver left the coils at 0 V and released the device
        rec = fake_device.read_record(record)
        assert rec["c"] and rec["w"][-1][2:] == (0.0, 0.0)


# ------------------------------------------------------------- the driver alone
@pytest.mark.parametrize("override, says", [
    ("clock_mode:=lockstep", "parameter 'clock_mode' is 'lockstep': the magnetic driver runs "
                             "in real time only"),
    ("device:=no_such_module:Board", "cannot import module 'no_such_module'"),
    ("device:=fake_device:NoSuchBoard", "module 'fake_device' has no class 'NoSuchBoard'"),
])
def test_the_driver_refuses_a_bad_start_with_one_line_and_exit_2(override, says):
    args = ["--ros-args", "--params-file", str(share_dir() / "params" / "magnetic_driver.yaml"),
            "-p", "device:=fake_device:FakeDevice", "-p", override]     # the last -p wins
    proc = subprocess.run([str(executable("magnetic_driver")), *args],
                          env=rig_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("magnetic_driver: error: parameter '"), lines
    assert says in lines[0], lines


def test_the_device_core_keeps_the_simulators_rules():
    """In-process, no ROS: DeviceCore checks commands with MagneticPlant's own rules, writes
    the held command once per sample, 0 V from the watchdog and after a device fault, fires
    a kick at its start sample, and leaves the coils at 0 V when closed."""
    from kickcatch_ros.magnetic.device import DeviceCore, DriverSettings
    from kickcatch_ros.magnetic.piezo import KickWaveform
    from kickcatch_ros.magnetic.plant import CommandRules, MagneticPlant

    for rule in ("check_coils", "apply_coils", "_watchdog", "command_kick", "command_status"):
        assert getattr(DeviceCore, rule) is getattr(MagneticPlant, rule) \
            is getattr(CommandRules, rule)
    flat = load_params([PARAMS_DIR / "magnetic_driver.yaml"], "magnetic_driver")
    settings = DriverSettings.from_flat(flat | {"device": "fake_device:FakeDevice"})
    dev = fake_device.FakeDevice()
    core = DeviceCore(dev, settings)
    assert "expected 2" in core.command_coils([1.0, 2.0, 3.0])
    assert "non-finite" in core.command_coils([math.nan, 0.0])
    assert "stale" in core.command_coils([0.0, 0.0], age_s=0.006)
    assert core.command_coils([30.0, -1.0]) is None and core.stats.saturated == 1
    assert core.stats.rejected == 3 and core.stats.accepted == 1
    for _ in range(5):
        core.measure()
        core.advance()
    assert [w for _, w in dev.writes] == [[24.0, -1.0]] * 5
    assert core.measure().currents.tolist() == [24.0 / 281.0, -1.0 / 281.0]
    for _ in range(20):   # 10 ms more without a command: the watchdog writes 0 V
        core.advance()
    assert dev.writes[-1][1] == [0.0, 0.0] and core.watchdog_active
    assert core.status()[0].level == 2 and core.stats.watchdog_trips == 1
    # a kick fires once, at the sample nearest its start: peak and duration (20 tau2)
    start = core.t + 3 * core.dt
    assert core.command_kick(KickWaveform(150.0, 1e-4, 2.5e-3, start)) is None
    assert core.stats.kicks_saturated == 1
    for _ in range(6):
        n = dev.reads
        core.measure()
        core.advance()
        if dev.kicks:
            break
    assert len(dev.kicks) == 1 and dev.kicks[0][1:] == (100.0, pytest.approx(0.05))
    assert abs(core.t - core.dt - start) < core.dt and dev.kicks[0][0] == n + 1
    assert "peak and duration" in core.command_kick(samples=[1.0], sample_period=1e-4)
    assert "no default kick shape" in core.command_kick(peak_voltage=20.0)
    # a failing read: not published (NaN), 0 V held, an ERROR until restarted
    dev.read = lambda: (_ for _ in ()).throw(OSError("board unplugged"))
    assert math.isnan(core.measure().position)
    core.command_coils([5.0, 5.0])
    core.advance()
    assert dev.writes[-1][1] == [0.0, 0.0]
    assert core.status()[1].level == 2 and "board unplugged" in core.status()[1].message
    core.close()
    core.close()
    assert dev.closed and dev.writes[-1][1] == [0.0, 0.0]
