"""The kick-and-catch tour in-process with sensor noise on: the main job's physics and control."""
import pytest

from kickcatch_ros.magnetic.closed_loop import run_transition
from kickcatch_ros.magnetic.controller import ControllerSettings, MagneticController
from kickcatch_ros.magnetic.kick import NO_KICK, OPTIMISE_KICK
from kickcatch_ros.magnetic.plant import MagneticPlant, PlantSettings
from kickcatch_ros.magnetic.planner import plan
from kickcatch_ros.settings import PARAMS_DIR, load_params

TOLERANCE_M = 20e-6   # the demo's success criterion (params/tour.yaml)


def test_tour_with_noise_succeeds_and_the_coils_are_off_at_rest(setup1, forces1):
    plant = MagneticPlant(setup1, forces1, PlantSettings.from_flat(
        load_params([PARAMS_DIR / "plant_simulator.yaml"], "plant_simulator")))
    assert plant.settings["sensors.position_noise_m"] > 0 and plant.settings["kick.scatter_rel"] > 0
    ctrl = MagneticController(setup1, forces1, plant.dt, ControllerSettings.from_flat(
        load_params([PARAMS_DIR / "magnetic_controller.yaml"], "magnetic_controller")))
    low, high = plant.stable_equilibria()
    tour = [("rest", low, OPTIMISE_KICK), (low, high, NO_KICK), (high, low, NO_KICK),
            (low, "rest", NO_KICK)]
    for start, goal, kick in tour:
        res = plan(setup1, forces1, start, goal, kick=kick, n_sigma=4)
        assert res.success, (start, goal, res.status)
        r = run_transition(plant, ctrl, res.trajectory, res.kick, t_max=1.0,
                           hold_after=0.05)
        goal_z = 0.0 if goal == "rest" else goal
        assert r.settled and r.coils_off, (start, goal)
        assert abs(r.z_true[-1] - goal_z) < TOLERANCE_M, (start, goal, r.z_true[-1])
        # multistability: 50 ms after the switch-off the coils still draw nothing, mass stays
        assert abs(r.currents[-1]).max() < 1e-6
