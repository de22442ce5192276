"""Action controller of the sphere micromirror (Sections 4.2-5, eqs. 54-63, Figs. 9-12), no rclpy.

State: the surface normal n = (x_sn, y_sn) of eq. (53), unitless (2,); its
3-D normal is (x, y, sqrt(1 - x^2 - y^2)). Angles in rad. Actions a = 0..3
and their ideal directions sigma_a are those of
:mod:`kickcatch_ros.sphere.geometry` (-45 deg - a 90 deg, mod 360).

One step per kick: :meth:`SphereActionController.decide` maps (n, reference)
to a :class:`Decision` (action, intensity u_K); after the kick
:meth:`~SphereActionController.learn` updates the adaptive parameters from
the measured normals before and after.

Readings of the paper implemented here:

* Resting (Section 4.2): the text says "apply (58) only when Phi is smaller
  than Phi_min", an obvious slip; the sphere is kicked only when
  Phi > Phi_min and rests otherwise.
* (58) uses the wrapped angular distance |wrap(sigma_i - Theta)|, so that
  directions near 0 and 2 pi are neighbours.
* Network (59)-(60): knots u_K,i = u_min + (i - 1)(u_max - u_min)/n_K, so the
  n_K segments tile [u_min, u_max] (u_K never leaves this range). Initial
  guess: h linear through (u_min, 0) and (u_max, ``initial_width_rad``),
  Section 4.1's 0.54 deg.
* Inverse (Section 4.2 rules), exact on the piecewise-linear h: Psi* above
  max h -> the (least) u_K of the maximum, below min h -> of the minimum,
  several solutions -> the least u_K.
* Fig. 11: n* = n + s [cos sigma, sin sigma] with s >= 0, the foot of the
  perpendicular from the reference; a kick only moves forward, so a
  reference behind the kick line gives n* = n, Psi* = 0 (the least width).
  Psi* is the angle between the 3-D normals of n and n* (>= 0, along sigma).
* Achieved kick (61)-(63): sigma~ is the polar angle of n1 - n0 and Psi~ the
  angle between the 3-D normals of n0 and n1 (>= 0). The pair (sigma_a, h_a)
  thus models the kick as a vector of direction sigma_a and length h_a; a
  kick that runs backwards turns sigma_a instead of making h_a negative.
  Kicks with Psi~ < ``min_learning_motion_rad`` leave sigma alone (sigma~ is
  noise) but still teach h (the width at that u_K is ~0).
* (61) with sigma - sigma~ wrapped to (-pi, pi]; (62) as printed.
* (63): with u~ = h^-1(Psi~), dh^-1/dw_i = -zeta_i(u~)/h'(u~) (implicit
  function theorem). As printed, w <- w - alpha_w (Psi - Psi~) dh^-1/dw changes
  h(u_K) by +alpha_w (Psi - Psi~) sum_i zeta_i(u~) zeta_i(u_K) / h'(u~): for a
  rising h it moves the prediction AWAY from Psi~ and diverges. We use the
  convergent sign, w <- w + alpha_w (Psi - Psi~) dh^-1/dw. h'(u~) is the
  slope of the segment the inverse used (one-sided at knots and ends, also
  when Psi~ lies outside h's range), floored at ``min_slope_rad`` so a flat
  or falling segment still moves h(u_K) towards Psi~ with a bounded step.
* Units of (63): alpha_w has the unit angle/u_K^3 (the update is not
  unit-free, unlike (61)-(62)). Table A1's 0.1 is read in the paper's
  degrees: alpha_w,SI = learning_rate_weights * learning_rate_weights_unit_rad
  (pi/180). Read in rad, one step in h(u_K) would be up to ~7x the error (divergent).
* Basic mode: ideal sigma, u_K = u_max, no learning. Extended: learned
  sigma, u_K = h^-1(Psi*), learning after each kick. Switching keeps the state.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from kickcatch_ros.settings import ParamSpec, SettingsError, validated
from kickcatch_ros.sphere import geometry as geo

N_ACTIONS = 4
MODES = ("basic", "extended")
TWO_PI = 2.0 * math.pi
_P = "sphere.controller."
_DEG = math.pi / 180.0

CONTROLLER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(_P + "mode", "str", "basic (fixed sigma and u_K) or extended (Fig. 9 grey part)",
              choices=MODES, default="extended"),
    ParamSpec(_P + "phi_min_rad", "float", "rad, resting angle Phi_min (Section 4.2; Fig. 13: "
              "0.05 and 0.25 deg)", 0.0, 0.1, default=0.05 * _DEG),
    ParamSpec(_P + "learning_rate_direction", "float", "Table A1 alpha_sigma of eq. (61)", 0.0, 1.0,
              default=0.9),
    ParamSpec(_P + "learning_rate_bias", "float", "Table A1 alpha_b of eq. (62)", 0.0, 1.0,
              default=0.1),
    ParamSpec(_P + "learning_rate_weights", "float", "Table A1 alpha_w of eq. (63), in units of "
              "learning_rate_weights_unit_rad", 0.0, 1.0, default=0.1),
    ParamSpec(_P + "learning_rate_weights_unit_rad", "float", "rad, angle unit of alpha_w "
              "(eq. 63 is not unit-free; the paper's deg = pi/180)", 1e-6, 1.0, default=_DEG),
    ParamSpec(_P + "n_segments", "int", "n_K of eqs. (59)-(60)", 1, 64, default=3),
    ParamSpec(_P + "u_k_min", "float", "least kick intensity u_K (first knot)", 0.0, 1.0,
              default=0.25),
    ParamSpec(_P + "u_k_max", "float", "largest kick intensity u_K", 0.0, 1.0, default=1.0),
    ParamSpec(_P + "initial_width_rad", "float", "rad, initial h(u_max) (Section 4.1: 0.54 deg)",
              1e-6, 0.2, default=0.54 * _DEG),
    ParamSpec(_P + "min_slope_rad", "float", "rad per unit u_K, floor of h' in dh^-1/dw (eq. 63)",
              1e-9, 1.0, default=1e-3),
    ParamSpec(_P + "min_learning_motion_rad", "float", "rad, least Psi~ that teaches sigma (61)",
              0.0, 0.1, default=0.02 * _DEG),
    ParamSpec(_P + "max_reference_tilt_rad", "float", "rad, references beyond are clamped onto "
              "this cone (Section 5 workspace: 40 deg)", 1e-3, 1.5, default=40.0 * _DEG),
)


@dataclass(frozen=True)
class ActionControlSettings:
    """Validated controller settings (names in CONTROLLER_SPECS without the prefix), SI units."""

    mode: str
    phi_min_rad: float
    learning_rate_direction: float
    learning_rate_bias: float
    learning_rate_weights: float
    learning_rate_weights_unit_rad: float
    n_segments: int
    u_k_min: float
    u_k_max: float
    initial_width_rad: float
    min_slope_rad: float
    min_learning_motion_rad: float
    max_reference_tilt_rad: float

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any] | None = None) -> ActionControlSettings:
        """From flat dotted parameters (the whole sphere file may be passed); defaults fill gaps."""
        v = validated(flat or {}, CONTROLLER_SPECS)
        s = cls(**{k[len(_P):]: val for k, val in v.items()})
        if not s.u_k_min < s.u_k_max:
            raise SettingsError(f"parameter '{_P}u_k_min' ({s.u_k_min}) must be below "
                                f"'{_P}u_k_max' ({s.u_k_max})")
        return s

    @property
    def alpha_w_si(self) -> float:
        """alpha_w of eq. (63) in rad / u_K^3."""
        return self.learning_rate_weights * self.learning_rate_weights_unit_rad


# --- geometry (54)-(58), Fig. 11 ----------------------------------------------------------------

def wrap_angle(x: float) -> float:
    """x (rad) wrapped to (-pi, pi]."""
    r = math.remainder(x, TWO_PI)
    return math.pi if r == -math.pi else r


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad, [0, pi]) between 3-D vectors, accurate for tiny angles."""
    cx = a[1] * b[2] - a[2] * b[1]          # the cross product by hand: np.cross costs ~30 us
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), float(a @ b))


def error_angles(n: Sequence[float], ref: np.ndarray) -> tuple[float, float]:
    """(Theta, Phi), rad, of eqs. (54)-(57) for normal n (2,) and unit reference (3,).

    Theta in [0, 2 pi): polar angle of (e_x, e_y) (0 when they vanish); Phi in
    [0, pi]: angle between the 3-D normals (55), robust to rounding.
    """
    zn = geo.normal_3d(n)
    e = np.asarray(ref, float) - zn
    theta = math.atan2(e[1], e[0]) % TWO_PI if (e[0] or e[1]) else 0.0
    return theta, angle_between(zn, np.asarray(ref, float))


def choose_action(theta: float, sigma: Sequence[float]) -> int:
    """Eq. (58): argmin_i |wrap(sigma_i - Theta)|, rad; ties go to the lower action."""
    return int(np.argmin([abs(wrap_angle(s - theta)) for s in sigma]))


def kick_target(n: Sequence[float], sigma: float, ref: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Fig. 11: (n* (2,), Psi* rad, s) for a kick from n (2,) along sigma (rad) towards ref (3,).

    n* = n + s [cos sigma, sin sigma] is the point of the kick line closest to
    ref's (x, y), with s >= 0 (a kick goes forward). Psi* >= 0 is the angle
    between the 3-D normals of n and n*.
    """
    n = np.asarray(n, float)
    d = np.array([math.cos(sigma), math.sin(sigma)])
    s = max(0.0, float((np.asarray(ref, float)[:2] - n) @ d))
    n_star = n + s * d
    return n_star, angle_between(geo.normal_3d(n), geo.normal_3d(n_star)), s


# --- rotation-width network (59)-(60) and its inverse -------------------------------------------

def make_knots(n_segments: int, u_min: float, u_max: float) -> np.ndarray:
    """Knots u_K,i (n_K,) evenly spaced from u_min; segment j spans [knot_j, knot_j+1 or u_max]."""
    return u_min + (u_max - u_min) * np.arange(n_segments) / n_segments


def activations(u: float, knots: np.ndarray) -> np.ndarray:
    """zeta_i(u_K) = max(u_K - u_K,i, 0) of eq. (60), shape (n_K,)."""
    return np.maximum(u - knots, 0.0)


def width(u: float | np.ndarray, b: float, w: np.ndarray, knots: np.ndarray) -> float | np.ndarray:
    """h(u_K) = b + sum_i w_i zeta_i(u_K) of eq. (59), rad; u scalar or (m,)."""
    u_arr = np.asarray(u, float)
    out = b + np.maximum(u_arr[..., None] - knots, 0.0) @ np.asarray(w, float)
    return float(out) if out.ndim == 0 else out


def inverse_width(psi: float, b: float, w: np.ndarray, knots: np.ndarray, u_max: float
                  ) -> tuple[float, int]:
    """(u_K, segment) with h(u_K) = psi by the Section 4.2 rules, u_K in [knots[0], u_max].

    Exact on the piecewise-linear h (node values, no root finder): psi above
    max h -> least u_K of the maximum; below min h -> least u_K of the
    minimum; else the least solution. ``segment`` (0..n_K-1) is the one whose
    slope holds at u_K (right-hand at knots, the last one at u_max).
    """
    nodes = np.append(knots, u_max)
    vals = width(nodes, b, w, knots)
    last = len(knots) - 1
    if psi >= vals.max() or psi <= vals.min():
        j = int(np.argmax(vals) if psi >= vals.max() else np.argmin(vals))
        return float(nodes[j]), min(j, last)
    for j in range(len(knots)):
        lo, hi = vals[j], vals[j + 1]
        if min(lo, hi) <= psi <= max(lo, hi):
            if hi == lo:
                return float(nodes[j]), j
            u = nodes[j] + (psi - lo) / (hi - lo) * (nodes[j + 1] - nodes[j])
            return float(np.clip(u, nodes[j], nodes[j + 1])), j
    raise AssertionError("unreachable: psi lies between min and max of a continuous h")


def segment_slope(w: np.ndarray, segment: int) -> float:
    """h' on ``segment`` (rad per unit u_K): sum of w_i with knot_i at or left of it."""
    return float(np.sum(np.asarray(w, float)[:segment + 1]))


def dinverse_dw(psi: float, b: float, w: np.ndarray, knots: np.ndarray, u_max: float,
                min_slope: float = 0.0) -> np.ndarray:
    """d h^-1(psi)/dw (n_K,) = -zeta(u~)/h'(u~), u~ = h^-1(psi) (implicit function theorem).

    Exact where u~ lies inside a segment with slope > min_slope and psi
    inside h's range; otherwise h' is the segment's slope floored at
    ``min_slope`` (> 0) so the result stays finite (see module doc).
    """
    u, seg = inverse_width(psi, b, w, knots, u_max)
    slope = max(segment_slope(w, seg), min_slope)
    if slope <= 0.0:
        raise ValueError("flat or falling segment: need min_slope > 0")
    return -activations(u, knots) / slope


# --- the controller -----------------------------------------------------------------------------

@dataclass
class Decision:
    """One decision. Angles in rad; normals unitless."""

    kick: bool
    action: int                 # 0..3 (the closest action also when resting)
    u_k: float                  # kick intensity, in [u_k_min, u_k_max]
    theta: float                # eq. (56), [0, 2 pi)
    phi: float                  # eq. (55), [0, pi]
    sigma: float                # kick direction used, [0, 2 pi)
    psi_target: float           # Psi* of Fig. 11
    psi_pred: float             # h_a(u_K): the width the controller expects
    n_target: np.ndarray        # (2,) n* of Fig. 11
    ref: np.ndarray             # (3,) unit reference after clamping
    ref_clamped: bool           # the reference lay beyond max_reference_tilt_rad
    reason: str
    mode: str = "extended"


def _vector(name: str, v: Any, sizes: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {v!r}") from exc
    if a.ndim != 1 or a.shape[0] not in sizes:
        raise ValueError(f"{name} must have shape {' or '.join(f'({s},)' for s in sizes)}, "
                         f"got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def check_normal(name: str, n: Any) -> np.ndarray:
    """n (2,) finite with |n| < 1, else ValueError."""
    a = _vector(name, n, (2,))
    if a @ a >= 1.0:
        raise ValueError(f"{name} = {a.tolist()} is not the horizontal part of a unit normal")
    return a


def check_reference(ref: Any, max_tilt: float) -> tuple[np.ndarray, bool]:
    """(unit ref (3,), clamped) from a 3-D normal (z > 0) or its horizontal part (2,)."""
    a = _vector("ref", ref, (2, 3))
    if a.shape[0] == 2:
        a = geo.normal_3d(check_normal("ref", a))
    norm = float(np.linalg.norm(a))
    if norm == 0.0 or a[2] <= 0.0:
        raise ValueError(f"ref = {a.tolist()} must point upwards (z > 0)")
    a = a / norm
    if math.acos(min(1.0, a[2])) <= max_tilt:
        return a, False
    xy = a[:2] / np.linalg.norm(a[:2]) * math.sin(max_tilt)
    return np.array([xy[0], xy[1], math.cos(max_tilt)]), True


IDEAL_SIGMA = np.array([math.radians(geo.action_sigma_deg(a)) for a in range(N_ACTIONS)])


@dataclass
class _State:
    sigma: np.ndarray           # (4,) rad
    b: np.ndarray               # (4,) rad
    w: np.ndarray               # (4, n_K) rad per unit u_K
    kicks_learned: np.ndarray = field(default_factory=lambda: np.zeros(N_ACTIONS, int))


class SphereActionController:
    """Basic or extended action controller (Figs. 9, 12); one decide/learn pair per kick."""

    def __init__(self, settings: ActionControlSettings | None = None):
        self.settings = settings or ActionControlSettings.from_flat()
        s = self.settings
        self.knots = make_knots(s.n_segments, s.u_k_min, s.u_k_max)
        self._mode = s.mode
        self.reset()

    @property
    def mode(self) -> str:
        return self._mode

    @mode.setter
    def mode(self, value: str) -> None:
        if value not in MODES:
            raise ValueError(f"mode must be one of {list(MODES)}, got {value!r}")
        self._mode = value

    @property
    def sigma(self) -> np.ndarray:
        """Learned kick directions (4,), rad in [0, 2 pi)."""
        return self._st.sigma.copy()

    @property
    def bias(self) -> np.ndarray:
        return self._st.b.copy()

    @property
    def weights(self) -> np.ndarray:
        return self._st.w.copy()

    def reset(self) -> None:
        """Initial parameters: sigma ideal, h linear through (u_min, 0), (u_max, initial width)."""
        s = self.settings
        w = np.zeros((N_ACTIONS, s.n_segments))
        w[:, 0] = s.initial_width_rad / (s.u_k_max - s.u_k_min)
        self._st = _State(IDEAL_SIGMA.copy(), np.zeros(N_ACTIONS), w)

    def width(self, action: int, u_k: float) -> float:
        """h_a(u_K), rad (eq. 59)."""
        return width(u_k, self._st.b[action], self._st.w[action], self.knots)

    def inverse(self, action: int, psi: float) -> float:
        """h_a^-1(Psi), u_K in [u_k_min, u_k_max] (Section 4.2 rules)."""
        return inverse_width(psi, self._st.b[action], self._st.w[action], self.knots,
                             self.settings.u_k_max)[0]

    def decide(self, n: Sequence[float], ref: Sequence[float]) -> Decision:
        """Decision for normal n (2,) and reference ref (3,) unit normal or (2,) its x, y part."""
        s = self.settings
        n = check_normal("n", n)
        ref, clamped = check_reference(ref, s.max_reference_tilt_rad)
        theta, phi = error_angles(n, ref)
        sigmas = IDEAL_SIGMA if self._mode == "basic" else self._st.sigma
        a = choose_action(theta, sigmas)
        n_star, psi_star, _ = kick_target(n, sigmas[a], ref)
        if self._mode == "basic":
            u, why = s.u_k_max, "kick, basic: u_k_max"
        else:
            u = self.inverse(a, psi_star)
            nodes = width(np.append(self.knots, s.u_k_max), self._st.b[a], self._st.w[a], self.knots)
            why = ("kick, psi* above max h" if psi_star > nodes.max() else
                   "kick, psi* below min h" if psi_star < nodes.min() else "kick, psi* = h(u_k)")
        kick = phi > s.phi_min_rad
        if not kick:
            u, why = s.u_k_min, "rest: phi <= phi_min"
        u = float(np.clip(u, s.u_k_min, s.u_k_max))
        return Decision(kick, a, u, theta, phi, float(sigmas[a]), psi_star, self.width(a, u),
                        n_star, ref, clamped, why, self._mode)

    def learn(self, decision: Decision, n0: Sequence[float], n1: Sequence[float]) -> dict:
        """Eqs. (61)-(63) from the kick of ``decision`` that moved n0 (2,) to n1 (2,), measured.

        Returns learned (bool), reason, action, u_k, sigma_achieved, psi_achieved,
        psi_predicted (h_a(u_K) before the update), psi_error (Psi - Psi~),
        sigma_error (wrap(sigma - sigma~), None if not learned), sigma_learned,
        and the new sigma, bias, weights of the action (rad).
        """
        n0, n1 = check_normal("n0", n0), check_normal("n1", n1)
        if decision.action not in range(N_ACTIONS) or not (
                self.settings.u_k_min <= decision.u_k <= self.settings.u_k_max):
            raise ValueError(f"decision has action {decision.action}, u_k {decision.u_k}: not ours")
        out: dict[str, Any] = {"learned": False, "action": decision.action, "u_k": decision.u_k}
        if not decision.kick:
            return {**out, "reason": "no kick"}
        if self._mode == "basic":
            return {**out, "reason": "basic mode does not learn"}
        s, st, a, u = self.settings, self._st, decision.action, decision.u_k
        dn = n1 - n0
        psi_ach = angle_between(geo.normal_3d(n0), geo.normal_3d(n1))
        sigma_ach = math.atan2(dn[1], dn[0]) % TWO_PI if dn.any() else None
        psi_pred = self.width(a, u)
        e = psi_pred - psi_ach
        sig_err = None
        if sigma_ach is not None and psi_ach >= s.min_learning_motion_rad:
            sig_err = wrap_angle(st.sigma[a] - sigma_ach)
            st.sigma[a] = (st.sigma[a] - s.learning_rate_direction * sig_err) % TWO_PI   # (61)
        grad = dinverse_dw(psi_ach, st.b[a], st.w[a], self.knots, s.u_k_max, s.min_slope_rad)
        st.w[a] = st.w[a] + s.alpha_w_si * e * grad          # (63), convergent sign
        st.b[a] -= s.learning_rate_bias * e                  # (62)
        st.kicks_learned[a] += 1
        return {**out, "learned": True, "reason": "learned" if sig_err is not None else
                "learned width only: kick hardly moved", "sigma_achieved": sigma_ach,
                "psi_achieved": psi_ach, "psi_predicted": psi_pred, "psi_error": e,
                "sigma_error": sig_err, "sigma_learned": sig_err is not None,
                "sigma": float(st.sigma[a]), "bias": float(st.b[a]), "weights": st.w[a].tolist()}

    # --- persistence ----------------------------------------------------------------------------

    def state_dict(self) -> dict:
        """JSON-ready learned state (rad) with the knot layout it belongs to."""
        s, st = self.settings, self._st
        return {"version": 1, "n_segments": s.n_segments, "u_k_min": s.u_k_min, "u_k_max": s.u_k_max,
                "sigma_rad": st.sigma.tolist(), "bias_rad": st.b.tolist(),
                "weights_rad_per_u": st.w.tolist(), "kicks_learned": st.kicks_learned.tolist()}

    def load_state(self, d: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict`; ValueError if it does not fit these settings."""
        s = self.settings
        for k in ("n_segments", "u_k_min", "u_k_max"):
            if k not in d or not math.isclose(float(d[k]), float(getattr(s, k)), abs_tol=1e-12):
                raise ValueError(f"state has {k} = {d.get(k)!r}, settings {getattr(s, k)!r}")
        try:
            sig = np.asarray(d["sigma_rad"], float)
            b = np.asarray(d["bias_rad"], float)
            w = np.asarray(d["weights_rad_per_u"], float)
            kl = np.asarray(d.get("kicks_learned", [0] * N_ACTIONS), int)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"bad controller state: {exc}") from exc
        if sig.shape != (N_ACTIONS,) or b.shape != (N_ACTIONS,) or kl.shape != (N_ACTIONS,) \
                or w.shape != (N_ACTIONS, s.n_segments):
            raise ValueError("controller state has the wrong shapes")
        if not (np.all(np.isfinite(sig)) and np.all(np.isfinite(b)) and np.all(np.isfinite(w))):
            raise ValueError("controller state is not finite")
        self._st = _State(sig % TWO_PI, b, w, kl)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.state_dict(), indent=1))

    def load(self, path: str | Path) -> None:
        self.load_state(json.loads(Path(path).read_text()))


def run_kicks(controller: SphereActionController, kick_fn: Callable[[np.ndarray, int, float], Any],
              ref_fn: Callable[[int], Any] | Sequence[float], n0: Sequence[float], n_kicks: int,
              learn: bool = True) -> dict[str, np.ndarray]:
    """Kick-level loop: ``n_kicks`` decisions, kicks and (optional) learning, in process.

    kick_fn(n (2,), action, u_K) -> n1 (2,); ref_fn(t) -> ref for decision t
    (or one constant ref). Returns n (n_kicks + 1, 2), and per decision: ref
    (3,), kick, action, u_k, phi, theta, psi_target, psi_pred, psi_achieved
    (NaN without kick), sigma (4,) and bias (4,) after learning.
    """
    n = check_normal("n0", n0)
    rec: dict[str, list] = {k: [] for k in ("ref", "kick", "action", "u_k", "phi", "theta",
                                            "psi_target", "psi_pred", "psi_achieved", "sigma", "bias")}
    ns = [n]
    for t in range(n_kicks):
        d = controller.decide(n, ref_fn(t) if callable(ref_fn) else ref_fn)
        psi = math.nan
        if d.kick:
            n1 = check_normal("kick_fn result", kick_fn(n.copy(), d.action, d.u_k))
            psi = angle_between(geo.normal_3d(n), geo.normal_3d(n1))
            if learn:
                controller.learn(d, n, n1)
            n = n1
        ns.append(n)
        for k, v in (("ref", d.ref), ("kick", d.kick), ("action", d.action), ("u_k", d.u_k),
                     ("phi", d.phi), ("theta", d.theta), ("psi_target", d.psi_target),
                     ("psi_pred", d.psi_pred), ("psi_achieved", psi), ("sigma", controller.sigma),
                     ("bias", controller.bias)):
            rec[k].append(v)
    return {"n": np.array(ns), **{k: np.array(v) for k, v in rec.items()}}


__all__ = ["ActionControlSettings", "CONTROLLER_SPECS", "Decision", "SphereActionController",
           "IDEAL_SIGMA", "activations", "angle_between", "choose_action", "dinverse_dw",
           "error_angles", "inverse_width", "kick_target", "make_knots", "run_kicks",
           "segment_slope", "width", "wrap_angle", "check_normal", "check_reference"]
