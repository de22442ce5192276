"""The compiled controller computes what the numpy original computed, sample by sample.

``tests/_controller_reference.py`` is the frozen original (numpy on n-element
arrays). Both controllers get the same measurements -- the plant is driven by the
reference's commands -- and must agree on every sample to rounding: u_coil,
z_hat, dz_hat within 1e-9 relative / 1e-12 absolute; the other numeric diagnostics
and the observer state (P normalised by its standard deviations) within 1e-9 of
the largest value of the quantity so far; mode, kick requests, flags and the
diagnostics' keys exactly. ``python tests/magnetic/test_controller_speed.py`` prints the
largest deviations of every scenario. The deviations come from the matrix
products (numpy's BLAS fuses and orders them its own way), amplified by the loop
gains and the ill-conditioned covariance update: 1e-14 .. 1e-11 V on u_coil.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from _controller_reference import MagneticController as ReferenceController
from test_controller import NOISE_OFF, T, Z_HIGH, Z_LOW, make_plant, quintic

from kickcatch_ros.magnetic.controller import MagneticController, model_acceleration
from kickcatch_ros.magnetic.kick import NO_KICK, Kick

RTOL, ATOL = 1e-9, 1e-12
STRICT = ("u_coil", "z_hat", "dz_hat")   # the rest: 1e-9 of the largest value seen so far
SETUP4_MOVES = (0.0049998, 0.0024997)   # m: equilibrium 0 -> 1 -> 0 of Setup 4
EXACT = ("valid", "saturated", "settled", "settle_timed_out", "tau")


def _kick(k):
    """A kick request as plain numbers (the two modules have their own KickRequest)."""
    return None if k is None else (k.peak_voltage, k.start_time)


class Pair:
    """The reference and the new controller side by side; keeps the largest deviations."""

    def __init__(self, act, forces, command_delay: int = 0):
        self.ref = ReferenceController(act, forces, T, command_delay=command_delay)
        self.new = MagneticController(act, forces, T, command_delay=command_delay)
        self.n, self.delay = act.n_coils, command_delay
        self.dev: dict[str, list[float]] = {}   # name -> see _close
        self.modes: set[str] = set()
        self.steps = self.invalid = self.missed_samples = 0
        self.saturated = False

    def start(self, traj, kick: Kick = NO_KICK) -> None:
        self.ref.start(traj, kick.voltage)   # the frozen reference takes V or None
        self.new.start(traj, kick)

    def step(self, t, position, currents):
        a = self.ref.step(t, position, currents)
        b = self.new.step(t, position, currents)
        assert (b.mode, _kick(b.kick)) == (a.mode, _kick(a.kick))
        assert list(b.diagnostics) == list(a.diagnostics)
        assert type(b.u_coil) is np.ndarray and b.u_coil.shape == (self.n,)
        self._close("u_coil", b.u_coil, a.u_coil)
        for key, va in a.diagnostics.items():
            vb = b.diagnostics[key]
            if key in EXACT:
                assert vb == va, key
            else:
                self._close(key, vb, va, strict=key in STRICT)
        if "xi_ref" in a.diagnostics:
            assert np.shape(b.diagnostics["xi_ref"]) == (3,)
        self._observers()
        self.modes.add(a.mode)
        self.steps += 1
        self.invalid += not a.diagnostics["valid"]
        self.saturated |= a.diagnostics.get("saturated", False)
        return a

    def missed(self, t) -> None:
        self.ref.missed(t)
        self.new.missed(t)
        self._observers()
        self.missed_samples += 1

    def _observers(self) -> None:
        ra, rb = self.ref.observer, self.new.observer
        assert rb.ready == ra.ready
        if ra.ready:
            self._close("observer z, z'", rb.s[:2], ra.s[:2])
            self._close("observer b", rb.s[2], ra.s[2], strict=False)
            d = np.sqrt(np.maximum(np.diag(ra.P), 1e-300))
            self._close("observer P / (s_i s_j)", rb.P / np.outer(d, d), ra.P / np.outer(d, d),
                        strict=False)
        assert (self.new.mode, self.new.settled, self.new.settle_timed_out, self.new.busy) == (
            self.ref.mode, self.ref.settled, self.ref.settle_timed_out, self.ref.busy)

    def _close(self, name, new, ref, strict=True) -> None:
        """``strict``: within RTOL of the value + ATOL; else within RTOL of the largest
        |value| of this quantity so far (a bias, say, is a small difference of large
        accelerations and carries their rounding)."""
        new, ref = np.asarray(new, dtype=float), np.asarray(ref, dtype=float)
        # max |d|, max rel, max |ref|, max share of the tolerance used
        cur = self.dev.setdefault(name, [0.0, 0.0, 0.0, 0.0])
        cur[2] = max(cur[2], float(np.max(np.abs(ref), initial=0.0)))
        if strict:
            np.testing.assert_allclose(new, ref, rtol=RTOL, atol=ATOL, err_msg=name)
            tol = ATOL + RTOL * np.abs(ref)
        else:
            np.testing.assert_allclose(new, ref, rtol=0.0, atol=RTOL * cur[2], err_msg=name)
            tol = RTOL * cur[2] + np.zeros_like(ref)
        d = np.abs(new - ref)
        cur[3] = max(cur[3], float(np.max(np.where(tol > 0, d / np.where(tol > 0, tol, 1.0),
                                                   0.0), initial=0.0)))
        rel = np.where(ref != 0.0, d / np.where(ref != 0.0, np.abs(ref), 1.0), 0.0)
        cur[0] = max(cur[0], float(np.max(d, initial=0.0)))
        cur[1] = max(cur[1], float(np.max(rel, initial=0.0)))

    def report(self, title: str) -> str:
        rows = [f"{title}: {self.steps} steps ({self.invalid} invalid, {self.missed_samples} "
                f"missed), modes {sorted(self.modes)}"]
        for k in STRICT:
            if k in self.dev:
                a, r, _, used = self.dev[k]
                rows.append(f"    {k:<11} max |d| {a:.2e}   max rel {r:.2e}   "
                            f"tolerance used {used:.1%}")
        return "\n".join(rows)


def drive(pair: Pair, plant, n_max: int, lose=None, after_rest: int = 10) -> Pair:
    """Sample the plant into both controllers; the plant applies the reference's commands
    ``pair.delay`` samples late (as run_transition does). ``lose(k, m)`` may return
    'missed' or a (position, currents) pair to send instead of the measurement. Stops
    ``after_rest`` samples after a started transition has ended."""
    pending = [np.zeros(pair.n)] * pair.delay
    u, rest_for = np.zeros(pair.n), 0
    for k in range(n_max):
        m = plant.measure()
        what = lose(k, m) if lose else None
        if what == "missed":   # no answer: the plant holds the newest command it has
            pair.missed(m.t)
        else:
            position, currents = (m.position, m.currents) if what is None else what
            out = pair.step(m.t, position, currents)
            u = out.u_coil
            if out.kick is not None:
                plant.command_kick(peak_voltage=out.kick.peak_voltage,
                                   start_time=out.kick.start_time)
        pending.append(u)
        plant.command_coils(pending.pop(0))
        plant.advance()
        rest_for = rest_for + 1 if not pair.ref.busy else 0
        if rest_for > after_rest and len(pair.modes) > 1:
            break
    return pair


def transition(act, forces, start, zf, delay, T_f=0.04, n_max=800) -> Pair:
    """From the equilibrium ``start`` to each height of ``zf`` (m, or a list) in turn."""
    plant = make_plant(act, forces, initial_state=start)
    pair = Pair(act, forces, delay)
    drive(pair, plant, 10)                     # at rest before the start
    for goal in np.atleast_1d(zf):
        pair.start(quintic(act, forces, plant.x[0], float(goal), T_f))
        drive(pair, plant, n_max)
    return pair


# ----------------------------------------------------------------- scenarios
def noisy_transition(setup1, forces1, start, delay):
    zf = Z_HIGH if start == "equilibrium0" else Z_LOW
    return transition(setup1, forces1, start, zf, delay)


def kick_from_rest(setup1, forces1, delay):
    """test_kick_then_catch_from_the_piezo (delay 0) / ..._with_the_real_time_delay (1)."""
    volts = 20.0
    ballistic = make_plant(setup1, forces1, **NOISE_OFF, **{"kick.scatter_rel": 0.0})
    ballistic.command_kick(peak_voltage=volts, start_time=delay * T)
    for _ in range(2 + delay):               # T_kick = 1 ms = 2 samples, coils off
        ballistic.command_coils([0.0, 0.0])
        ballistic.advance()
    z0, dz0 = ballistic.x[0], ballistic.x[1]
    ddz0 = model_acceleration(z0, dz0, np.zeros(2), forces1, setup1)
    traj = quintic(setup1, forces1, z0, Z_LOW, 0.04, dz0, ddz0)
    plant = make_plant(setup1, forces1)      # on the piezo; noise and kick scatter on
    pair = Pair(setup1, forces1, delay)
    drive(pair, plant, 6)
    pair.start(traj, Kick.volts(volts))
    return drive(pair, plant, 800)


def lossy_transition(setup1, forces1, delay):
    """Samples lost (missed) and invalid (NaN, inf, None, misshaped), also before the
    observer starts; currents as lists, tuples and read-only arrays."""
    bad = [(math.nan, None), (None, "cur"), ("pos", [math.nan, 0.0]), ("pos", [0.0, math.inf]),
           ("pos", [0.0]), (math.inf, "cur"), ("pos", None)]

    def lose(k, m):
        if k % 10 == 5:
            return "missed"
        if k % 7 == 3:
            p, c = bad[(k // 7) % len(bad)]
            return (m.position if p == "pos" else p), (m.currents if c == "cur" else c)
        if k % 3 == 1:
            ro = np.array(m.currents)
            ro.flags.writeable = False
            return m.position, [list(m.currents), tuple(m.currents), ro][(k // 3) % 3]
        return None

    plant = make_plant(setup1, forces1, initial_state="equilibrium0")
    pair = Pair(setup1, forces1, delay)
    pair.step(plant.t, math.nan, plant.measure().currents)   # invalid before the observer
    pair.missed(plant.t)                                      # missed before the observer
    drive(pair, plant, 10, lose)
    pair.start(quintic(setup1, forces1, plant.x[0], Z_HIGH, 0.04))
    return drive(pair, plant, 800, lose)


@pytest.mark.parametrize("delay", [0, 1, 2])
@pytest.mark.parametrize("start", ["equilibrium0", "equilibrium1"])
def test_noisy_transition_matches_the_reference(setup1, forces1, start, delay):
    pair = noisy_transition(setup1, forces1, start, delay)
    assert {"rest", "track", "settle"} <= pair.modes and pair.steps > 100


@pytest.mark.parametrize("delay", [0, 1])
def test_kick_from_rest_matches_the_reference(setup1, forces1, delay):
    pair = kick_from_rest(setup1, forces1, delay)
    assert {"rest", "kick", "track", "settle"} <= pair.modes


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_lost_and_invalid_samples_match_the_reference(setup1, forces1, delay):
    pair = lossy_transition(setup1, forces1, delay)
    assert pair.invalid > 10 and pair.missed_samples > 10 and "track" in pair.modes


def test_saturated_move_matches_the_reference(setup1, forces1):
    """An 8 ms move needs far more than the coils' 24 V: the voltages clip."""
    pair = transition(setup1, forces1, "equilibrium0", Z_HIGH, 1, T_f=0.008, n_max=120)
    assert pair.saturated and "track" in pair.modes


@pytest.fixture(scope="module")
def setup4():
    from kickcatch_ros.magnetic.forces import load_forces
    from kickcatch_ros.magnetic.params import load_actuator
    act = load_actuator("setup4")
    return act, load_forces(act)


@pytest.mark.parametrize("delay", [0, 1])
def test_four_coils_match_the_reference(setup4, delay):
    act, forces = setup4
    pair = transition(act, forces, "equilibrium0", SETUP4_MOVES, delay, n_max=300)
    assert act.n_coils == 4 and pair.steps >= 200 and {"track", "settle"} <= pair.modes


if __name__ == "__main__":
    from kickcatch_ros.magnetic.forces import load_forces
    from kickcatch_ros.magnetic.params import load_actuator

    s1 = load_actuator("setup1")
    f1 = load_forces(s1)
    s4 = load_actuator("setup4")
    f4 = load_forces(s4)
    total: dict[str, list[float]] = {}
    runs = [(f"transition {st} delay {d}", lambda st=st, d=d: noisy_transition(s1, f1, st, d))
            for st in ("equilibrium0", "equilibrium1") for d in (0, 1, 2)]
    runs += [(f"kick from rest delay {d}", lambda d=d: kick_from_rest(s1, f1, d)) for d in (0, 1)]
    runs += [(f"lost/invalid delay {d}", lambda d=d: lossy_transition(s1, f1, d))
             for d in (0, 1, 2)]
    runs += [("saturated move delay 1",
              lambda: transition(s1, f1, "equilibrium0", Z_HIGH, 1, T_f=0.008, n_max=120))]
    runs += [(f"setup4 delay {d}", lambda d=d: transition(s4, f4, "equilibrium0", SETUP4_MOVES,
                                                          d, n_max=300)) for d in (0, 1)]
    for title, fn in runs:
        pair = fn()
        print(pair.report(title))
        for k, vals in pair.dev.items():
            cur = total.setdefault(k, [0.0] * 4)
            cur[:] = np.maximum(cur, vals)
    print("overall (max |d|, max relative, max |value|, max share of the tolerance):")
    for k, (a, r, v, used) in sorted(total.items()):
        print(f"    {k:<24} {a:.2e}  {r:.2e}  {v:.2e}  {used:.1%}")
