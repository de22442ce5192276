"""Geometry of the mirror normal and of the four kick actions (eqs. 52-53, 58, Fig. 7), no model.

Plain functions of normals and angles; nothing here knows the 28-state model
(the normal of a model state is :func:`kickcatch_ros.sphere.experiments.normal_of`).

Conventions:

* Surface normal n = (x_sn, y_sn) of eq. (53), shape (2,): the horizontal
  part of the unit mirror normal (unitless, |n| = sin of the tilt); its 3-D
  normal, shape (3,), is (x_sn, y_sn, sqrt(1 - x_sn^2 - y_sn^2))
  (:func:`normal_3d`).
* Kick action a (0..3, eq. 52): the low voltage on beams a+1, a+2 (Fig. 2b
  numbering, mod 4) and the high voltage on the other two. Action 0 turns
  the normal along the -45 deg line; action a is action 0 turned by
  a x (-90 deg) about the vertical (as
  :func:`~kickcatch_ros.sphere.model.rotate_quarter`), so its ideal direction
  is sigma_a = -45 deg - a 90 deg (:func:`action_sigma_deg`, eq. 58).
* Symmetry (Fig. 7): action 0 is mirror-symmetric about the line y = -x
  (beams 1 <-> 2, 3 <-> 4, :func:`mirror_normal`); the "sector" y_sn >= -x_sn
  (:func:`in_sector`) is one half of it; the other actions are rotated
  (:func:`rotate_normal`).
* Rotation width Psi: angle between the initial and the final normal, deg,
  signed positive when the normal moves along the action's direction
  (:func:`rotation_width_deg`, Fig. 10).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def rotate_normal(n: Sequence[float], turns: int) -> np.ndarray:
    """n (2,) turned by turns x (-90 deg) about the vertical, as :func:`model.rotate_quarter`."""
    th = -0.5 * math.pi * (turns % 4)
    c, s = round(math.cos(th)), round(math.sin(th))
    return np.array([c * n[0] - s * n[1], s * n[0] + c * n[1]])


def planar_rotation(theta_rad: float) -> np.ndarray:
    """R(theta), shape (2, 2): turns a horizontal vector by theta (rad), counter-clockwise
    seen from above."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


def mirror_normal(n: Sequence[float]) -> np.ndarray:
    """n (2,) mirrored at the line y = -x, the symmetry axis of action 0."""
    return np.array([-n[1], -n[0]])


def in_sector(n: Sequence[float], tol: float = 1e-12) -> bool:
    """True if y_sn >= -x_sn: the half-plane computed for action 0 (Fig. 7a)."""
    return n[1] + n[0] >= -tol


def action_direction(action: int) -> np.ndarray:
    """Unit vector (2,) of the ideal normal change of ``action``."""
    return rotate_normal(np.array([1.0, -1.0]) / math.sqrt(2.0), action)


def action_sigma_deg(action: int) -> float:
    """sigma_a of eq. (58): polar angle of the ideal kick direction, deg in [0, 360)."""
    d = action_direction(action)
    return math.degrees(math.atan2(d[1], d[0])) % 360.0


def angles_from_normal(n: Sequence[float]) -> tuple[float, float]:
    """(alpha, beta) rad with gamma = 0 giving the normal n (2,) of eq. (53)."""
    beta = math.asin(n[0])
    return math.asin(-n[1] / math.cos(beta)), beta


def normal_3d(n: Sequence[float]) -> np.ndarray:
    """Unit normal (3,) with horizontal part n (2,)."""
    return np.array([n[0], n[1], math.sqrt(max(0.0, 1.0 - n[0] ** 2 - n[1] ** 2))])


def rotation_width_deg(n0: Sequence[float], n1: Sequence[float], action: int = 0) -> float:
    """Psi, deg: angle between the normals, signed by the motion along ``action``'s direction."""
    a, b = normal_3d(n0), normal_3d(n1)
    psi = math.degrees(math.atan2(np.linalg.norm(np.cross(a, b)), a @ b))
    return psi if (np.asarray(n1) - n0) @ action_direction(action) >= 0 else -psi
