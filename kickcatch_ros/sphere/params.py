"""Parameters of the rotating sphere micromirror (second paper, Table A1).

Values come from ``params/sphere_actuator.yaml`` (ROS 2 form, wildcard node
``/**``) and are checked against :data:`SPHERE_SPECS`. SI units throughout.

Decisions on Table A1 values (the YAML repeats them beside each value):

* ``J_B`` = 0.2665 "g cm^2" is read as 0.2665 ug cm^2 = 2.665e-14 kg m^2: it
  equals, to four digits, the inertia about the suspension of the beam the
  table describes (50 um silicon, electrode 500 x 1300 um + lever 900 x 200 um,
  which also reproduces m_B = 96.695 ug). As printed the beam's rotation mode
  would be at 4 Hz and no 5 ms kick (Fig. 4) could happen.
* ``k_z`` = 35 "N" is 35 N/m (eq. 5 needs a stiffness).
* ``d_v`` = -0.05 and ``mu_c`` = -2 carry the paper's sign convention
  Q = +F^D d|v_t|/dq_dot (eq. 50); we store magnitudes and let friction oppose
  the slip. Eq. (48)'s ``d_v v_s_hat`` term is dropped (it makes friction
  push at low slip under the resting load); see :mod:`kickcatch_ros.sphere.contact`.
* Eq. (13) damps velocities, not positions; eqs. (14)-(15) are integrated as
  printed (centre of gravity at ``cog_lever_fraction * L_cog``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from kickcatch_ros.settings import PARAMS_DIR, ParamSpec, SettingsError, load_param_file, validated

DEFAULT_FILE = PARAMS_DIR / "sphere_actuator.yaml"

_P = "sphere."
_SIGN = "Table A1's minus sign is the paper's eq. (50) convention: store the magnitude"
SPHERE_SPECS: tuple[ParamSpec, ...] = tuple(ParamSpec(_P + n, k, d, lo, hi) for n, k, d, lo, hi in (
    ("gravity_m_per_s2", "float", "m/s^2, standard gravity", 0.0, 20.0),
    ("max_voltage_v", "float", "V, Section 4.1 maximum beam voltage", 0.0, 1000.0),
    ("beam.suspension_rest_m", "float", "m, Table A1 z_0", -1e-3, 1e-3),
    ("beam.tip_distance_m", "float", "m, Table A1 d_B", 1e-6, 1e-2),
    ("beam.length_m", "float", "m, Table A1 L_B", 1e-6, 1e-2),
    ("beam.width_m", "float", "m, Table A1 w_B", 1e-7, 1e-2),
    ("beam.mass_kg", "float", "kg, Table A1 m_B", 1e-12, 1e-3),
    ("beam.inertia_kg_m2", "float", "kg m^2, Table A1 J_B read as 0.2665 ug cm^2", 1e-20, 1e-9),
    ("beam.cog_distance_m", "float", "m, Table A1 L_cog", 0.0, 1e-2),
    ("beam.cog_lever_fraction", "float", "a / L_cog in eqs. (14)-(15) (0.5 as printed)", 0.0, 1.0),
    ("beam.stiffness_z_n_per_m", "float", "N/m, Table A1 k_z (printed 'N')", 1e-6, 1e6),
    ("beam.stiffness_phi_n_m_per_rad", "float", "N m/rad, Table A1 k_phi", 1e-12, 1.0),
    ("beam.damping_z_n_s_per_m", "float", "N s/m, Table A1 d_B,z of eq. (13)", 0.0, 1.0),
    ("beam.damping_phi_n_m_s", "float", "N m s, Table A1 d_B,phi of eq. (13)", 0.0, 1.0),
    ("beam.direction_rad", "float[]", "rad, delta_k of eqs. (2)-(3), four beams", -7.0, 7.0),
    ("electrode.length_m", "float", "m, Table A1 L_ES", 1e-6, 1e-2),
    ("electrode.width_m", "float", "m, Table A1 w_ES", 1e-6, 1e-2),
    ("electrode.permittivity_f_per_m", "float", "F/m, epsilon_0 of eq. (8)", 1e-12, 1e-9),
    ("ground.position_m", "float", "m, Table A1 z_G", -1e-3, 1e-3),
    ("ground.length_m", "float", "m, Table A1 L_G of eq. (24)", 1e-6, 1e-2),
    ("ground.virtual_insulation_m", "float", "m, Table A1 d_Iso of eqs. (23)-(24)", 0.0, 1e-4),
    ("body.radius_m", "float", "m, Table A1 r", 1e-6, 1e-1),
    ("body.cut_angle_rad", "float", "rad, Table A1 cutting angle phi of eqs. (A3)-(A6)", 1e-3, math.pi),
    ("body.mass_kg", "float", "kg, Table A1 m_S", 1e-12, 1.0),
    ("body.cog_offset_m", "float", "m, Table A1 d_cog of eq. (30)", 0.0, 1e-1),
    ("body.damping_rot_n_m_s", "float", "N m s, Table A1 d_omega of eq. (22)", 0.0, 1.0),
    ("body.damping_trans_n_s_per_m", "float", "N s/m, Table A1 d_xi of eq. (22)", 0.0, 10.0),
    ("contact.stiffness_n_per_m", "float", "N/m, Table A1 k_c of eq. (26)", 1.0, 1e12),
    ("contact.transition_force_n", "float", "N, Table A1 C of eq. (26)", 1e-12, 1e6),
    ("contact.damping_s_per_m", "float", "s/m, Table A1 r_d of eq. (27)", 1e-6, 1e6),
    ("friction.viscous_n_s_per_m", "float", f"N s/m, |d_v| of eq. (46); {_SIGN}", 0.0, 10.0),
    ("friction.coulomb_coefficient", "float", f"|mu_c| of eq. (47); {_SIGN}", 0.0, 100.0),
    ("friction.coulomb_velocity_m_per_s", "float", "m/s, Table A1 v_c of eq. (47)", 1e-9, 10.0),
    ("friction.stribeck_coefficient", "float", "Table A1 mu_s of eq. (48)", 0.0, 100.0),
    ("friction.stribeck_velocity_m_per_s", "float", "m/s, Table A1 v_s_hat of eq. (48)", 1e-9, 10.0),
    ("friction.abs_epsilon_m2_per_s2", "float", "m^2/s^2, epsilon of eq. (51)", 1e-30, 1.0),
    ("friction.viscous_activation_m", "float", "m, penetration that switches viscous friction on",
     1e-15, 1e-6),
    ("capacitance.rbf_z_range_m", "float[]", "m, [first, last] c_z,i of eq. (12)", -1e-3, 1e-3),
    ("capacitance.rbf_phi_range_rad", "float[]", "rad, [first, last] c_phi,j of eq. (12)", -1.0, 1.0),
    ("capacitance.rbf_count_z", "int", "n_z of eq. (12)", 2, 200),
    ("capacitance.rbf_count_phi", "int", "n_phi of eq. (12)", 2, 200),
    ("capacitance.rbf_width_z_m", "float", "m, sigma_z of eq. (12)", 1e-9, 1e-3),
    ("capacitance.rbf_width_phi_rad", "float", "rad, sigma_phi of eq. (12)", 1e-6, 1.0),
    ("capacitance.fit_oversampling", "int", "fit samples per centre spacing", 1, 20),
    ("capacitance.fit_margin", "float", "fit data stop this many centre spacings inside", 0.0, 5.0),
    ("capacitance.fit_min_gap_m", "float", "m, smallest electrode gap in the fit data", 1e-9, 1e-4),
    ("capacitance.fit_exclude_rad", "float", "rad, |phi| band left out of the fit data", 0.0, 0.1),
    ("capacitance.fit_ridge", "float", "relative Tikhonov weight of the fit", 0.0, 1.0),
    ("controller.learning_rate_direction", "float", "Table A1 alpha_sigma of eq. (61)", 0.0, 1.0),
    ("controller.learning_rate_bias", "float", "Table A1 alpha_b of eq. (62)", 0.0, 1.0),
    ("controller.learning_rate_weights", "float", "Table A1 alpha_w of eq. (63)", 0.0, 1.0),
))


@dataclass(frozen=True)
class SphereActuator:
    """All physical parameters of the sphere micromirror, SI units (Table A1).

    Symbols follow the paper. ``delta`` has one entry per beam (four);
    ``rbf_z``/``rbf_phi`` are (first, last) centres of eq. (12).
    """

    g: float
    u_max: float
    z0: float
    d_B: float
    L_B: float
    w_B: float
    m_B: float
    J_B: float
    L_cog: float
    cog_fraction: float
    k_z: float
    k_phi: float
    d_Bz: float
    d_Bphi: float
    delta: tuple[float, ...]
    L_ES: float
    w_ES: float
    eps0: float
    z_G: float
    L_G: float
    d_iso: float
    r: float
    cut_angle: float
    m_S: float
    d_cog: float
    d_omega: float
    d_xi: float
    k_c: float
    C: float
    r_d: float
    d_v: float
    mu_c: float
    v_c: float
    mu_s: float
    v_s: float
    eps_abs: float
    s_visc: float
    rbf_z: tuple[float, float]
    rbf_phi: tuple[float, float]
    n_z: int
    n_phi: int
    sigma_z: float
    sigma_phi: float
    fit_oversampling: int
    fit_margin: float
    fit_min_gap: float
    fit_exclude: float
    fit_ridge: float
    alpha_sigma: float
    alpha_b: float
    alpha_w: float

    @property
    def n_beams(self) -> int:
        return len(self.delta)

    @property
    def a_cog(self) -> float:
        """Lever of the beam's centre of gravity in eqs. (14)-(15), m."""
        return self.cog_fraction * self.L_cog

    @property
    def rbf_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres c_z (n_z,) in m and c_phi (n_phi,) in rad of eq. (12)."""
        return (np.linspace(*self.rbf_z, self.n_z), np.linspace(*self.rbf_phi, self.n_phi))

    @property
    def inertia_body(self) -> np.ndarray:
        """Diagonal of _S J_S about the centre of gravity (A4)-(A7), kg m^2, shape (3,)."""
        from kickcatch_ros.sphere.kinematics import cut_sphere_inertia
        return cut_sphere_inertia(self.r, self.cut_angle, self.m_S, self.d_cog)


def from_flat(flat: Mapping[str, Any]) -> SphereActuator:
    """Build the sphere actuator from flat, dotted parameters (validated)."""
    v = validated(flat, SPHERE_SPECS)
    q = lambda n: v[_P + n]  # noqa: E731 - short local accessor
    pair = lambda n: _pair(_P + n, q(n))  # noqa: E731
    act = SphereActuator(
        g=q("gravity_m_per_s2"), u_max=q("max_voltage_v"),
        z0=q("beam.suspension_rest_m"), d_B=q("beam.tip_distance_m"), L_B=q("beam.length_m"),
        w_B=q("beam.width_m"), m_B=q("beam.mass_kg"), J_B=q("beam.inertia_kg_m2"),
        L_cog=q("beam.cog_distance_m"), cog_fraction=q("beam.cog_lever_fraction"),
        k_z=q("beam.stiffness_z_n_per_m"), k_phi=q("beam.stiffness_phi_n_m_per_rad"),
        d_Bz=q("beam.damping_z_n_s_per_m"), d_Bphi=q("beam.damping_phi_n_m_s"),
        delta=q("beam.direction_rad"),
        L_ES=q("electrode.length_m"), w_ES=q("electrode.width_m"),
        eps0=q("electrode.permittivity_f_per_m"),
        z_G=q("ground.position_m"), L_G=q("ground.length_m"), d_iso=q("ground.virtual_insulation_m"),
        r=q("body.radius_m"), cut_angle=q("body.cut_angle_rad"), m_S=q("body.mass_kg"),
        d_cog=q("body.cog_offset_m"), d_omega=q("body.damping_rot_n_m_s"),
        d_xi=q("body.damping_trans_n_s_per_m"),
        k_c=q("contact.stiffness_n_per_m"), C=q("contact.transition_force_n"),
        r_d=q("contact.damping_s_per_m"),
        d_v=q("friction.viscous_n_s_per_m"), mu_c=q("friction.coulomb_coefficient"),
        v_c=q("friction.coulomb_velocity_m_per_s"), mu_s=q("friction.stribeck_coefficient"),
        v_s=q("friction.stribeck_velocity_m_per_s"), eps_abs=q("friction.abs_epsilon_m2_per_s2"),
        s_visc=q("friction.viscous_activation_m"),
        rbf_z=pair("capacitance.rbf_z_range_m"), rbf_phi=pair("capacitance.rbf_phi_range_rad"),
        n_z=q("capacitance.rbf_count_z"), n_phi=q("capacitance.rbf_count_phi"),
        sigma_z=q("capacitance.rbf_width_z_m"), sigma_phi=q("capacitance.rbf_width_phi_rad"),
        fit_oversampling=q("capacitance.fit_oversampling"),
        fit_margin=q("capacitance.fit_margin"), fit_min_gap=q("capacitance.fit_min_gap_m"),
        fit_exclude=q("capacitance.fit_exclude_rad"),
        fit_ridge=q("capacitance.fit_ridge"),
        alpha_sigma=q("controller.learning_rate_direction"),
        alpha_b=q("controller.learning_rate_bias"), alpha_w=q("controller.learning_rate_weights"),
    )
    _check_consistent(act)
    return act


def _pair(name: str, value: tuple[float, ...]) -> tuple[float, float]:
    if len(value) != 2 or not value[0] < value[1]:
        raise SettingsError(f"parameter '{name}' must be [first, last] with first < last, got {list(value)}")
    return (value[0], value[1])


def _check_consistent(a: SphereActuator) -> None:
    from kickcatch_ros.sphere.contact import friction_is_dissipative
    from kickcatch_ros.sphere.kinematics import cut_sphere_cog_offset

    if a.n_beams != 4:
        raise SettingsError(f"sphere.beam.direction_rad needs four beams (Fig. 2b), got {a.n_beams}")
    if not a.L_ES < a.L_G < a.L_B:
        raise SettingsError("need electrode length < ground plate length < beam length (Fig. 2a)")
    if not a.z0 - a.z_G > a.d_iso:
        raise SettingsError("the virtual insulation layer must be thinner than the rest gap z_0 - z_G")
    if a.L_cog > a.L_B:
        raise SettingsError("beam centre of gravity lies beyond the beam length")
    if a.d_B / 2 >= a.r:
        raise SettingsError("the beam tips (d_B/2 from the centre) must lie under the sphere radius")
    d_geom = cut_sphere_cog_offset(a.r, a.cut_angle)
    if abs(a.d_cog - d_geom) > 0.01 * d_geom:
        raise SettingsError(
            f"sphere.body.cog_offset_m = {a.d_cog:.6g} m disagrees with the cut-sphere geometry "
            f"({d_geom:.6g} m for r = {a.r} m, cut angle {a.cut_angle} rad) by more than 1 %")
    if not friction_is_dissipative(a.mu_c, a.v_c, a.mu_s, a.v_s):
        raise SettingsError(
            "friction of eqs. (46)-(48) would push along the slip for some speed: need "
            "mu_c tanh(v/v_c) + (mu_s - mu_c tanh(v_s/v_c)) (v/v_s) exp(0.5 - 0.5 (v/v_s)^2) >= 0")
    for name, (lo, hi), c, s in (("z", a.rbf_z, a.n_z, a.sigma_z),
                                 ("phi", a.rbf_phi, a.n_phi, a.sigma_phi)):
        if s > 3 * (hi - lo) / (c - 1):
            raise SettingsError(f"RBF width sigma_{name} is over 3 centre spacings: ill-conditioned fit")


def load_sphere(files: tuple[str | Path, ...] = (DEFAULT_FILE,),
                node_name: str = "kickcatch") -> SphereActuator:
    """Load and validate the sphere actuator from parameter files (later files override)."""
    flat: dict[str, Any] = {}
    for f in files:
        flat.update(load_param_file(f, node_name))
    return from_flat(flat)
