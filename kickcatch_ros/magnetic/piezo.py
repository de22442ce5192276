"""Piezo kick voltage u_A(t) of eqs. (14)-(15) (first paper, Section 2.2.1).

Eq. (14) as printed, U_p/Û (exp(-t/tau1) - exp(-t/tau2)), is negative for
tau1 < tau2. The normalising factor (15) equals the peak of the *swapped*
difference, so this module implements the reading

    u_A(t) = U_p / Û * (exp(-t/tau2) - exp(-t/tau1))   for t >= 0,  0 before,

which rises with tau1 (the steep 0.1 ms edge), decays with tau2 and peaks at
exactly U_p at t* = tau1 tau2 ln(tau2/tau1) / (tau2 - tau1).

Both waveform classes map times (s, scalar or array) to volts with the same
shape and have an ``end_time`` (s) from which the voltage is exactly zero.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The analytic kick is cut to zero after this many tau2; the jump left there
#: is exp(-20) = 2e-9 of U_p (0.2 uV at 100 V), far below any physical effect.
END_TAUS = 20.0
#: Time constants and sample spacings a kick may have, s (the range of the piezo.tau*_s
#: parameters); below 0.1 µs the edge is no physics the plant integrates.
TIME_RANGE_S = (1e-7, 1.0)
#: tau2 / tau1 at least: as they meet, eq. (15)'s Û is 0/0 and the kick is ill-defined.
MIN_TAU_RATIO = 1.01
#: A sampled kick lasts at most this long, s, and has at most this many samples.
MAX_SAMPLED_S = 1.0
MAX_SAMPLES = 100_000


def u_hat(tau1: float, tau2: float) -> float:
    """Normalising factor Û of eq. (15) (dimensionless)."""
    r = tau2 / tau1
    return r ** (tau1 / (tau1 - tau2)) - r ** (tau2 / (tau1 - tau2))


def peak_time(tau1: float, tau2: float) -> float:
    """Time after the start at which the kick peaks, s."""
    return tau1 * tau2 * math.log(tau2 / tau1) / (tau2 - tau1)


@dataclass(frozen=True)
class KickWaveform:
    """Analytic kick of eqs. (14)-(15) (swapped reading, see module doc).

    ``U_p`` peak voltage (V), ``tau1`` < ``tau2`` time constants (s),
    ``t_start`` onset time (s).
    """

    U_p: float
    tau1: float
    tau2: float
    t_start: float = 0.0

    def __post_init__(self) -> None:
        lo, hi = TIME_RANGE_S
        if not all(math.isfinite(v) for v in (self.U_p, self.tau1, self.tau2, self.t_start)):
            raise ValueError(f"kick needs finite values, got {self}")
        if not (lo <= self.tau1 <= hi and lo <= self.tau2 <= hi
                and self.tau2 >= MIN_TAU_RATIO * self.tau1):
            raise ValueError(f"kick needs {lo:g} s <= tau1, tau2 <= {hi:g} s and tau2 >= "
                             f"{MIN_TAU_RATIO:g} tau1, got tau1 = {self.tau1:g} s, "
                             f"tau2 = {self.tau2:g} s")

    @property
    def amplitude(self) -> float:
        """U_p / Û, V."""
        return self.U_p / u_hat(self.tau1, self.tau2)

    @property
    def end_time(self) -> float:
        """Time (s) from which the voltage is exactly zero."""
        return self.t_start + END_TAUS * self.tau2

    @property
    def t_peak(self) -> float:
        """Absolute time of the peak U_p, s."""
        return self.t_start + peak_time(self.tau1, self.tau2)

    def voltage(self, t):
        """u_A(t) in V; ``t`` scalar or array (s), result of the same shape."""
        t = np.asarray(t, dtype=float)
        tau = t - self.t_start
        on = (tau >= 0.0) & (t < self.end_time)
        ts = np.where(on, tau, 0.0)
        v = np.where(on, self.amplitude * (np.exp(-ts / self.tau2) - np.exp(-ts / self.tau1)), 0.0)
        return float(v) if v.ndim == 0 else v

    def rate(self, t):
        """du_A/dt in V/s (zero outside the kick); same shapes as :meth:`voltage`."""
        t = np.asarray(t, dtype=float)
        tau = t - self.t_start
        on = (tau >= 0.0) & (t < self.end_time)
        ts = np.where(on, tau, 0.0)
        v = np.where(on, self.amplitude * (np.exp(-ts / self.tau1) / self.tau1
                                           - np.exp(-ts / self.tau2) / self.tau2), 0.0)
        return float(v) if v.ndim == 0 else v


@dataclass(frozen=True)
class SampledWaveform:
    """Zero-order hold of ``samples`` (V), one every ``dt`` (s) from ``t_start`` (s).

    The voltage is ``samples[k]`` on [t_start + k dt, t_start + (k+1) dt) and
    zero before t_start and from :attr:`end_time` on.
    """

    samples: tuple[float, ...]
    dt: float
    t_start: float = 0.0

    def __post_init__(self) -> None:
        if np.size(self.samples) > MAX_SAMPLES:
            raise ValueError(f"sampled waveform has {np.size(self.samples)} samples "
                             f"(at most {MAX_SAMPLES})")
        object.__setattr__(self, "samples", tuple(float(s) for s in np.ravel(self.samples)))
        lo, hi = TIME_RANGE_S
        if not (lo <= self.dt <= hi) or not all(math.isfinite(s) for s in self.samples):
            raise ValueError(f"sampled waveform needs {lo:g} s <= dt <= {hi:g} s and finite "
                             f"samples, got dt = {self.dt:g} s")
        if len(self.samples) * self.dt > MAX_SAMPLED_S or not math.isfinite(self.t_start):
            raise ValueError(f"sampled waveform lasts {len(self.samples) * self.dt:g} s "
                             f"(at most {MAX_SAMPLED_S:g} s) or starts at no finite time")

    @classmethod
    def from_kick(cls, kick: KickWaveform, dt: float) -> "SampledWaveform":
        """Sample ``kick`` every ``dt`` (value at each interval start) up to its end."""
        n = int(math.ceil((kick.end_time - kick.t_start) / dt))
        return cls(tuple(kick.voltage(kick.t_start + dt * np.arange(n))), dt, kick.t_start)

    @property
    def end_time(self) -> float:
        """Time (s) from which the voltage is exactly zero."""
        return self.t_start + len(self.samples) * self.dt

    @property
    def array(self) -> np.ndarray:
        """The samples as a float array, V."""
        return np.asarray(self.samples, dtype=float)

    def voltage(self, t):
        """Held sample at ``t`` (s, scalar or array), V, same shape as ``t``."""
        t = np.asarray(t, dtype=float)
        on = (t >= self.t_start) & (t < self.end_time)
        if not self.samples:
            on = np.zeros_like(on)
        k = np.clip(np.floor((t - self.t_start) / self.dt), 0, max(len(self.samples) - 1, 0))
        v = np.where(on, self.array[k.astype(int)] if self.samples else 0.0, 0.0)
        return float(v) if v.ndim == 0 else v
