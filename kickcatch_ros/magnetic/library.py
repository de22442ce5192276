"""The trajectory library: every transition of a setup planned once, and its .npz file (no rclpy).

:func:`build_library` plans (with :func:`kickcatch_ros.magnetic.planner.plan`) every
transition between the resting positions of a setup (:func:`resting_positions`: the rest on
the piezo and the stable equilibria) and writes them with :func:`save_library`;
:func:`load_library` reads them back for the controller. The command line is
``kickcatch plan-library`` (:mod:`kickcatch_ros.app.magnetic_cli`).

File format (one ``.npz``, no pickles):

* ``index``: a JSON string ``{"setup": str, "entries": [...]}``, one entry per planned
  transition with ``start``/``goal`` ("rest" or the height's :func:`position_key`, a
  string in m), ``success``, ``status`` (IPOPT's or the planner's), ``kick_voltage``
  (U_p in V, null = no kick), ``cost`` (J of eq. 28, s) and ``T_f`` (s), both null on
  failure; a successful entry also has ``id`` ("tr<j>") and ``meta`` (the trajectory's
  meta dictionary);
* per successful entry ``<id>_t`` (N,) s, ``<id>_z`` (N,) m, ``<id>_dz`` (N,) m/s,
  ``<id>_ddz`` (N,) m/s^2, ``<id>_v`` (N,) m/s^3 and ``<id>_i_pred`` (N, n) A: the
  fields of :class:`~kickcatch_ros.magnetic.trajectory.Trajectory`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kickcatch_ros.magnetic.equilibria import find_equilibria, position_key
from kickcatch_ros.magnetic.forces import MagneticForces, load_forces
from kickcatch_ros.magnetic.kick import NO_KICK, OPTIMISE_KICK, Kick, require_kick
from kickcatch_ros.magnetic.params import MagneticActuator, load_actuator
from kickcatch_ros.magnetic.planner import REST, PlanResult, plan
from kickcatch_ros.magnetic.trajectory import Trajectory

TRAJECTORY_FIELDS = ("t", "z", "dz", "ddz", "v", "i_pred")  # arrays stored per entry


def resting_positions(act: MagneticActuator, forces: MagneticForces) -> list:
    """['rest', z_1, z_2, ...]: the rest on the piezo and the stable equilibria (m, ascending)."""
    return [REST] + list(find_equilibria(act, forces).stable_m)


def key_to_json(k) -> str:
    """File form of a resting position: 'rest' stays, a height in m becomes its position_key."""
    return k if isinstance(k, str) else position_key(k)


def key_from_json(k):
    """Python form of a file key: 'rest' stays, a position_key string becomes a float (m)."""
    return k if k == REST else float(k)


def build_library(setup: str, path: str | Path, n_sigma: int = 4, progress: bool = True,
                  kick: Kick = OPTIMISE_KICK,
                  act: MagneticActuator | None = None, forces: MagneticForces | None = None,
                  **plan_kw) -> dict[tuple, PlanResult]:
    """Plan every transition between the resting positions of ``setup`` and save to ``path`` (.npz).

    ``setup``: a Table 2 setup name ("setup1"); ``act``/``forces`` default to its
    parameter files. Upward transitions from rest use ``kick`` (a :class:`Kick`), all
    others no kick; ``n_sigma`` and ``plan_kw`` go to
    :func:`~kickcatch_ros.magnetic.planner.plan`. ``progress``: a tqdm bar on stderr.
    Returns {(start, goal): PlanResult}, start/goal 'rest' or heights in m. Failed
    transitions are listed in the file's index without a trajectory.
    """
    from tqdm import tqdm

    require_kick(kick)
    act = act or load_actuator(setup)
    forces = forces or load_forces(act)
    levels = resting_positions(act, forces)
    pairs = [(a, b) for a in levels for b in levels if a != b]
    results = {}
    for a, b in tqdm(pairs, desc=f"library {setup}", disable=not progress):
        results[(a, b)] = plan(act, forces, a, b, kick=kick if a == REST else NO_KICK,
                               n_sigma=n_sigma, **plan_kw)
    save_library(path, results, setup)
    return results


def save_library(path: str | Path, results: dict[tuple, PlanResult], setup: str = "") -> None:
    """Write {(start, goal): PlanResult} to one .npz at ``path`` (parent directories made).

    Arrays ``tr<j>_<field>`` of each successful trajectory and a JSON ``index``
    ({start, goal, success, status, kick_voltage, cost, T_f, id, meta}); see the module doc.
    """
    arrays, index = {}, []
    for j, ((a, b), res) in enumerate(results.items()):
        entry = {"start": key_to_json(a), "goal": key_to_json(b), "success": res.success,
                 "status": res.status, "kick_voltage": res.kick.voltage,
                 "cost": res.cost if res.success else None, "T_f": res.T_f if res.success else None}
        if res.success:
            tr = res.trajectory
            entry["id"] = f"tr{j}"
            entry["meta"] = tr.meta
            for name in TRAJECTORY_FIELDS:
                arrays[f"tr{j}_{name}"] = getattr(tr, name)
        index.append(entry)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        np.savez(fh, index=json.dumps({"setup": setup, "entries": index}, default=float), **arrays)


def load_library(path: str | Path) -> dict[tuple, Trajectory]:
    """{(start, goal): Trajectory} of a saved library; start/goal are 'rest' or heights in m.

    Only the successful entries; failed ones (no trajectory in the file) are skipped.
    """
    out = {}
    with np.load(Path(path), allow_pickle=False) as f:
        index = json.loads(str(f["index"]))
        for e in index["entries"]:
            if not e["success"]:
                continue
            arrs = [f[f"{e['id']}_{n}"] for n in TRAJECTORY_FIELDS]
            out[(key_from_json(e["start"]), key_from_json(e["goal"]))] = Trajectory(*arrs,
                                                                                    meta=e["meta"])
    return out
