"""A scripted magnetic rig I/O board for the driver's tests (a MagneticDevice).

The position follows a fixed script of the read index, the way a test rig would replay
one: the proof mass rests on the piezo (z = 0) for REST_READS reads, then flies a
ballistic hop from the rest position and rests again, once every PERIOD_READS reads.
The coil currents are those of ideal resistive coils (R_OHM) at the voltages written
last, so they respond to commands as the simulator's do (its L/R is 14 us). Every write
and kick is recorded in memory and, with a ``config`` path, as lines of a text file that
another process (the test) reads while the driver runs:

    w <time_ns> <reads> <u_1> ... <u_n>        write_coils
    k <time_ns> <reads> <peak_v> <duration_s>  fire_kick
    c <time_ns> <reads>                        close

Started by the driver in its own process: ``-p device:=fake_device:FakeDevice`` with this
directory on PYTHONPATH, ``-p device_config:=<record file>``.
"""
from __future__ import annotations

import time
from array import array

import numpy as np

R_OHM = 281.0             # Table 3 coil resistance
SCRIPT_DT = 5e-4          # s per read in the script (the contract's 2 kHz)
REST_READS = 1000         # 0.5 s at rest on the piezo, then a hop
PERIOD_READS = 2000       # the script repeats every 1 s of reads
HOP_V0 = 0.3              # m/s take-off speed: apex 4.6 mm, 61 ms of flight
G = 9.81
FLUSH_S = 0.02            # s wall between flushes of the record file


def scripted_position(n: int) -> float:
    """Proof-mass height (m) of read ``n``."""
    tau = ((n % PERIOD_READS) - REST_READS) * SCRIPT_DT
    return max(0.0, HOP_V0 * tau - 0.5 * G * tau * tau) if tau > 0.0 else 0.0


def read_record(path) -> dict[str, list[tuple]]:
    """The complete lines of a record file by kind: w, k, c -> [(time_ns, reads, *values)]."""
    out: dict[str, list[tuple]] = {"w": [], "k": [], "c": []}
    try:
        text = open(path).read()
    except FileNotFoundError:
        return out
    for line in text.split("\n")[:-1]:          # the last piece may be a partial line
        kind, t, reads, *vals = line.split()
        out[kind].append((int(t), int(reads), *map(float, vals)))
    return out


class FakeDevice:
    """A MagneticDevice with a scripted position trace; records every write and kick."""

    n_coils = 2
    max_voltage_v = 24.0          # Setup 1's coil driver rail
    max_kick_voltage_v = 100.0    # the piezo's U_max

    def __init__(self, config: str = ""):
        self.reads = 0
        # every write as (reads before it, u_1 .. u_n), flat: no object per write, so a
        # long run gives the driver's garbage collector nothing to walk (a list of tuples
        # did: full collections of milliseconds, late ticks)
        self._writes = array("d")
        self.kicks: list[tuple[int, float, float]] = []      # (reads before it, V, s)
        self.closed = False
        self._u = np.zeros(self.n_coils)
        self._file = open(config, "w") if config else None  # noqa: SIM115 - kept open
        self._next_flush = 0.0

    def read(self) -> tuple[float, np.ndarray]:
        z = scripted_position(self.reads)
        self.reads += 1
        return z, self._u / R_OHM

    @property
    def writes(self) -> list[tuple[int, list[float]]]:
        """Every write so far: (reads before it, volts)."""
        w = np.frombuffer(self._writes, dtype=float).reshape(-1, 1 + self.n_coils)
        return [(int(row[0]), row[1:].tolist()) for row in w]

    def write_coils(self, u) -> None:
        self._u = np.array(u, dtype=float)
        self._writes.append(self.reads)
        self._writes.extend(self._u)
        self._record("w", *self._u)

    def fire_kick(self, peak_voltage: float, duration_s: float) -> None:
        self.kicks.append((self.reads, float(peak_voltage), float(duration_s)))
        self._record("k", peak_voltage, duration_s, flush=True)

    def close(self) -> None:
        self.closed = True
        self._u = np.zeros(self.n_coils)
        self._record("c", flush=True)
        if self._file is not None:
            self._file.close()
            self._file = None

    def _record(self, kind: str, *values: float, flush: bool = False) -> None:
        if self._file is None:
            return
        self._file.write(" ".join([kind, str(time.time_ns()), str(self.reads),
                                   *(repr(float(v)) for v in values)]) + "\n")
        now = time.monotonic()
        if flush or now >= self._next_flush:
            self._file.flush()
            self._next_flush = now + FLUSH_S
