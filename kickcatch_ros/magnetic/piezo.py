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
        if not (0.0 < self.tau1 < self.tau2) or not all(
                math.isfinite(v) for v in (self.U_p, self.tau1, self.tau2, self.t_start)):
            raise ValueError(f"kick needs finite U_p and 0 < tau1 < tau2, got {self}")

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
        object.__setattr__(self, "samples", tuple(float(s) for s in np.ravel(self.samples)))
        if not self.dt > 0.0 or not all(math.isfinite(s) for s in self.samples):
            raise ValueError("sampled waveform needs dt > 0 and finite samples")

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
