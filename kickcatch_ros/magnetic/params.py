"""Parameters of the magnetic multistable actuator (first paper, Tables 1-3).

Values come from ``params/magnetic_actuator.yaml`` (ROS 2 form, wildcard
node ``/**``) and are checked against :data:`ACTUATOR_SPECS`. SI units
throughout; ``z`` is the proof-mass centre height with z = 0 resting on the
undeformed piezo (see the YAML header).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from kickcatch_ros.settings import PARAMS_DIR, ParamSpec, SettingsError, load_param_file, validated

DEFAULT_FILE = PARAMS_DIR / "magnetic_actuator.yaml"

_P = "magnetic."
ACTUATOR_SPECS: tuple[ParamSpec, ...] = tuple(ParamSpec(_P + n, k, d, lo, hi) for n, k, d, lo, hi in (
    ("gravity_m_per_s2", "float", "m/s^2, standard gravity", 0.0, 20.0),
    ("proof_mass.height_m", "float", "m, Table 1", 1e-5, 1e-2),
    ("proof_mass.radius_m", "float", "m, Table 1", 1e-5, 1e-2),
    ("proof_mass.mass_kg", "float", "kg, Table 1", 1e-9, 1e-2),
    ("proof_mass.friction_n_s_per_m", "float", "N s/m, Table 3 c_f of eq. (7)", 0.0, 1.0),
    ("ring_magnet.height_m", "float", "m, Table 1", 1e-5, 1e-2),
    ("ring_magnet.inner_radius_m", "float", "m, Table 1", 1e-5, 1e-2),
    ("ring_magnet.outer_radius_m", "float", "m, Table 1", 1e-5, 1e-2),
    ("solenoid.inner_radius_m", "float", "m, Table 3", 1e-5, 1e-2),
    ("solenoid.outer_radius_m", "float", "m, Table 3", 1e-5, 1e-2),
    ("solenoid.height_m", "float", "m, Table 3", 1e-5, 1e-2),
    ("solenoid.turns", "int", "turns, Table 3", 1, 100000),
    ("solenoid.resistance_ohm", "float", "ohm, Table 3 R_k of eq. (1)", 1e-3, 1e6),
    ("solenoid.self_inductance_h", "float", "H, Table 3 L_k of eq. (1)", 1e-9, 1.0),
    ("solenoid.mutual_inductance_h", "float", "H, Table 3 L_jk of eq. (2)", 0.0, 1.0),
    ("solenoid.max_voltage_v", "float", "V, coil driver limit (not in the paper)", 0.0, 1000.0),
    ("solenoid.back_emf", "bool", "back-EMF -f_em(z) z_dot in eq. (1) (not in the paper)", None, None),
    ("piezo.blocking_force_n", "float", "N, Table 3 F_max of eq. (6)", 0.0, 1e5),
    ("piezo.max_voltage_v", "float", "V, Table 3 U_max of eq. (6)", 1e-3, 1e4),
    ("piezo.stiffness_n_per_m", "float", "N/m, Table 3 k_A of eq. (3)", 1.0, 1e10),
    ("piezo.mass_kg", "float", "kg, Table 3 M of eq. (3)", 1e-9, 1.0),
    ("piezo.damping_n_s_per_m", "float", "N s/m, Table 3 c_A of eq. (3)", 0.0, 1e6),
    ("piezo.tau1_s", "float", "s, tau_1 of eq. (14)", 1e-7, 1.0),
    ("piezo.tau2_s", "float", "s, tau_2 of eq. (14)", 1e-7, 1.0),
    ("contact.stiffness_n_per_m", "float", "N/m, Table 3 k_c of eq. (12)", 1.0, 1e10),
    ("contact.transition_force_n", "float", "N, Table 3 F* of eq. (12); -1 = m g", -1.0, 1e3),
    ("contact.damping_s_per_m", "float", "s/m, Table 3 r_d of eq. (11)", 1e-6, 1e6),
    ("contact.tube_cap_m", "float", "m, proof-mass centre height at the tube cap", 1e-4, 1.0),
    ("forces.z_min_m", "float", "m, force table lower end", -1.0, 1.0),
    ("forces.z_max_m", "float", "m, force table upper end", -1.0, 1.0),
    ("forces.z_step_m", "float", "m, force table spacing", 1e-7, 1e-3),
    ("forces.rbf_centres", "int", "eta of eq. (37)", 3, 2000),
    ("forces.rbf_width_m", "float", "m, beta of eq. (37)", 1e-7, 1e-1),
    ("setups.names", "str[]", "names of the Table 2 setups", None, None),
))


def setup_specs(name: str) -> tuple[ParamSpec, ...]:
    """Specs of one Table 2 setup named ``name``."""
    p = f"{_P}setups.{name}."
    return (
        ParamSpec(p + "proof_mass_remanence_t", "float", "T, Table 2 B_r,p", 0.0, 2.0),
        ParamSpec(p + "ring_remanence_t", "float[]", "T, Table 2 B_r,pm,k", -2.0, 2.0),
        ParamSpec(p + "ring_position_m", "float[]", "m, Table 2 ring centres", -1.0, 1.0),
        ParamSpec(p + "solenoid_position_m", "float[]", "m, Table 3 solenoid centres", -1.0, 1.0),
        ParamSpec(p + "design_equilibria_m", "float[]", "m, Section 3.1 design heights", -1.0, 1.0),
    )


@dataclass(frozen=True)
class MagneticActuator:
    """All physical parameters of one actuator setup, SI units.

    Arrays: ``ring_*`` have length m (ring magnets), ``solenoid_position_m``
    length n (solenoids); :attr:`inductance_h` is n x n (eqs. 1, 2, 17).
    """

    setup: str
    g: float
    pm_height: float
    pm_radius: float
    pm_mass: float
    c_f: float
    ring_height: float
    ring_r_in: float
    ring_r_out: float
    coil_r_in: float
    coil_r_out: float
    coil_height: float
    coil_turns: int
    coil_R: float
    coil_L: float
    coil_M: float
    coil_u_max: float
    back_emf: bool
    piezo_F_max: float
    piezo_U_max: float
    k_A: float
    M: float
    c_A: float
    tau1: float
    tau2: float
    k_c: float
    F_star: float
    r_d: float
    tube_cap: float
    z_min: float
    z_max: float
    z_step: float
    rbf_centres: int
    rbf_width: float
    B_p: float
    ring_B: tuple[float, ...]
    ring_z: tuple[float, ...]
    coil_z: tuple[float, ...]
    design_equilibria: tuple[float, ...]

    @property
    def n_coils(self) -> int:
        return len(self.coil_z)

    @property
    def inductance_h(self) -> np.ndarray:
        """L of eq. (17): self inductance on the diagonal, mutual between neighbours."""
        n = self.n_coils
        L = np.eye(n) * self.coil_L
        for k in range(n - 1):
            L[k, k + 1] = L[k + 1, k] = self.coil_M
        return L

    @property
    def resistance_ohm(self) -> np.ndarray:
        """Diagonal R of eq. (17), shape (n, n)."""
        return np.eye(self.n_coils) * self.coil_R

    @property
    def piezo_gain_n_per_v(self) -> float:
        """F_max / U_max of eqs. (5)-(6)."""
        return self.piezo_F_max / self.piezo_U_max

    def magnet_key(self) -> str:
        """Hash of everything the magnetic force tables depend on (cache key)."""
        fields = ("pm_height", "pm_radius", "ring_height", "ring_r_in", "ring_r_out", "coil_r_in",
                  "coil_r_out", "coil_height", "coil_turns", "z_min", "z_max", "z_step", "B_p",
                  "ring_B", "ring_z", "coil_z")
        blob = json.dumps({k: asdict(self)[k] for k in fields}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def from_flat(flat: Mapping[str, Any], setup: str) -> MagneticActuator:
    """Build the actuator of ``setup`` from flat, dotted parameters."""
    v = validated(flat, ACTUATOR_SPECS)
    names = v[_P + "setups.names"]
    if setup not in names:
        raise SettingsError(f"unknown setup '{setup}', expected one of {list(names)}")
    s = validated(flat, setup_specs(setup))
    p = f"{_P}setups.{setup}."
    ring_B, ring_z = s[p + "ring_remanence_t"], s[p + "ring_position_m"]
    if len(ring_B) != len(ring_z):
        raise SettingsError(f"setup '{setup}': {len(ring_B)} remanences for {len(ring_z)} rings")
    q = lambda n: v[_P + n]  # noqa: E731 - short local accessor
    mass, g = q("proof_mass.mass_kg"), q("gravity_m_per_s2")
    f_star = q("contact.transition_force_n")
    act = MagneticActuator(
        setup=setup, g=g, pm_height=q("proof_mass.height_m"), pm_radius=q("proof_mass.radius_m"),
        pm_mass=mass, c_f=q("proof_mass.friction_n_s_per_m"),
        ring_height=q("ring_magnet.height_m"), ring_r_in=q("ring_magnet.inner_radius_m"),
        ring_r_out=q("ring_magnet.outer_radius_m"),
        coil_r_in=q("solenoid.inner_radius_m"), coil_r_out=q("solenoid.outer_radius_m"),
        coil_height=q("solenoid.height_m"), coil_turns=q("solenoid.turns"),
        coil_R=q("solenoid.resistance_ohm"), coil_L=q("solenoid.self_inductance_h"),
        coil_M=q("solenoid.mutual_inductance_h"), coil_u_max=q("solenoid.max_voltage_v"),
        back_emf=q("solenoid.back_emf"),
        piezo_F_max=q("piezo.blocking_force_n"), piezo_U_max=q("piezo.max_voltage_v"),
        k_A=q("piezo.stiffness_n_per_m"), M=q("piezo.mass_kg"), c_A=q("piezo.damping_n_s_per_m"),
        tau1=q("piezo.tau1_s"), tau2=q("piezo.tau2_s"),
        k_c=q("contact.stiffness_n_per_m"), F_star=mass * g if f_star < 0 else f_star,
        r_d=q("contact.damping_s_per_m"), tube_cap=q("contact.tube_cap_m"),
        z_min=q("forces.z_min_m"), z_max=q("forces.z_max_m"), z_step=q("forces.z_step_m"),
        rbf_centres=q("forces.rbf_centres"), rbf_width=q("forces.rbf_width_m"),
        B_p=s[p + "proof_mass_remanence_t"], ring_B=ring_B, ring_z=ring_z,
        coil_z=s[p + "solenoid_position_m"], design_equilibria=s[p + "design_equilibria_m"],
    )
    _check_consistent(act)
    return act


def _check_consistent(a: MagneticActuator) -> None:
    if a.ring_r_in >= a.ring_r_out or a.coil_r_in >= a.coil_r_out:
        raise SettingsError("inner radius must be below outer radius")
    if a.pm_radius >= min(a.ring_r_in, a.coil_r_in):
        raise SettingsError("the proof mass does not fit inside the rings and solenoids")
    if not a.z_min < 0.0 < a.tube_cap <= a.z_max:
        raise SettingsError("force table must span [z_min < 0 < tube_cap <= z_max]")
    if a.tau1 >= a.tau2:
        raise SettingsError("eq. (14) needs tau1 < tau2 (steep rise, slow decay)")
    if np.any(np.linalg.eigvalsh(a.inductance_h) <= 0):
        raise SettingsError("inductance matrix of eq. (17) is not positive definite")


def load_actuator(setup: str = "setup1", files: tuple[str | Path, ...] = (DEFAULT_FILE,),
                  node_name: str = "kickcatch") -> MagneticActuator:
    """Load and validate one setup from parameter files (later files override)."""
    flat: dict[str, Any] = {}
    for f in files:
        flat.update(load_param_file(f, node_name))
    return from_flat(flat, setup)
