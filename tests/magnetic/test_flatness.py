"""One definition of each idea (issue 12): the flatness module (kickcatch_ros.magnetic.flatness)
against its users -- numpy and CasADi backends, the controller's compiled kernels -- and the
kick type (kickcatch_ros.magnetic.kick) with its wire conversions (kickcatch_ros.ros.convert).
"""
from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from kickcatch_ros.magnetic import controller_kernels as kernels
from kickcatch_ros.magnetic import flatness as fl
from kickcatch_ros.magnetic.controller import MagneticController
from kickcatch_ros.magnetic.kick import NO_KICK, OPTIMISE_KICK, Kick, require_kick
from kickcatch_ros.magnetic.trajectory import Trajectory

T = 5e-4


@pytest.fixture(scope="module")
def xi_samples():
    """(60, 3) flat states [z, z', z''] over the tube, moving and accelerating."""
    rng = np.random.default_rng(12)
    return np.c_[rng.uniform(0.5e-3, 6.5e-3, 60), rng.uniform(-0.3, 0.3, 60),
                 rng.uniform(-40.0, 40.0, 60)]


@pytest.fixture(scope="module")
def ctl(setup1, forces1):
    """A controller: its packed kernel constants (C, M, tab) and its discrete design."""
    return MagneticController(setup1, forces1, T)


def _bits_equal(a, b) -> bool:
    a, b = np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


# ------------------------------------------------------------------------ numpy
def test_flat_currents_invert_eq7_rows_and_arrays_alike(setup1, forces1, xi_samples):
    i = fl.flat_currents(xi_samples, forces1, setup1)
    assert i.shape == (len(xi_samples), setup1.n_coils)
    rows = np.array([fl.flat_currents(x, forces1, setup1) for x in xi_samples])
    assert _bits_equal(rows, i)            # scalar spline path = array path, bit for bit
    for x, cur in zip(xi_samples, i):
        f = forces1.f_em(float(x[0]))
        assert fl.model_acceleration(x[0], x[1], cur, forces1, setup1) == pytest.approx(
            x[2], rel=1e-12, abs=1e-12)                       # forward(inverse) = identity
        np.testing.assert_allclose(cur, f * (cur @ f) / (f @ f), rtol=1e-12)  # along f_em
    F = fl.flat_force(xi_samples[:, 1], xi_samples[:, 2], forces1.F_pm(xi_samples[:, 0]), setup1)
    assert _bits_equal(fl.distribute(F, xi_samples[:, 0], forces1), i)


def test_mirrored_currents_are_those_of_the_reversed_speed(setup1, forces1, xi_samples):
    flipped = xi_samples * [1.0, -1.0, 1.0]
    assert _bits_equal(fl.flat_currents(xi_samples, forces1, setup1, cf_sign=-1.0),
                       fl.flat_currents(flipped, forces1, setup1))


# ----------------------------------------------------------------------- CasADi
class _RbfModel:
    """The RBF fits of eq. (37) as a numpy force model (the NUMPY backend's interface)."""

    def __init__(self, rbf):
        self.rbf = rbf

    def F_pm(self, z):
        return self.rbf.F_pm(z)

    def f_em(self, z):
        return np.array([f(z) for f in self.rbf.f_em])


def test_numpy_and_casadi_backends_are_one_formula(setup1, forces1, xi_samples):
    import casadi as ca

    from kickcatch_ros.magnetic import planner as pl

    rbf = forces1.rbf()
    z, dz, ddz, s = (ca.SX.sym(n) for n in ("z", "dz", "ddz", "s"))
    fn = ca.Function("i", [z, dz, ddz, s], [fl.flat_currents_casadi(z, dz, ddz, rbf, setup1, s)])
    nlp_fn = pl._currents_function(setup1, forces1)   # what the planner's NLP evaluates
    for sign in (1.0, -1.0):
        ref = fl.flat_currents(xi_samples, _RbfModel(rbf), setup1, cf_sign=sign)
        got = np.array([np.asarray(fn(*x, sign)).ravel() for x in xi_samples])
        nlp = np.array([np.asarray(nlp_fn(*x, sign)).ravel() for x in xi_samples])
        assert _bits_equal(nlp, got)
        scale = np.max(np.abs(ref), axis=1, keepdims=True)
        assert np.max(np.abs(got - ref) / scale) < 1e-12


# ---------------------------------------------------------- the compiled kernels
def _state(z, dz, b):
    return np.array([z, dz, b], dtype=float)


def test_kernel_flat_force_is_flatness_flat_force(setup1, ctl):
    """voltages' F_des: eq. (7) solved for the coil force with the sample-mean forces."""
    rng = np.random.default_rng(5)
    n = setup1.n_coils
    for _ in range(50):
        s = _state(rng.uniform(1e-3, 6e-3), rng.uniform(-0.2, 0.2), rng.uniform(-3, 3))
        a_cmd, jerk = rng.uniform(-30, 30), rng.uniform(-1e4, 1e4)
        i_k = rng.uniform(-0.05, 0.05, n)
        wk = np.empty((9, n))
        _, dz_mid, F_bar, _ = kernels.nodes(s, ctl._C, ctl._tab, a_cmd, jerk, wk)
        F_des, _, _ = kernels.voltages(s, 0.0, i_k, a_cmd, jerk, ctl._C, ctl._M, ctl._tab,
                                       np.empty(n))
        assert F_des == pytest.approx(fl.flat_force(dz_mid, a_cmd - s[2], F_bar, setup1),
                                      rel=1e-12, abs=1e-18)


@pytest.fixture(scope="module")
def steady(setup1, forces1, ctl):
    """Static samples (z' = 0, no jerk; z'' carried by the bias b = -z''): the kernel's
    answer to the flat currents of [z, 0, z''] and those currents."""
    rng = np.random.default_rng(8)
    n, out = setup1.n_coils, []
    for _ in range(40):
        z, ddz = rng.uniform(1.5e-3, 6e-3), rng.uniform(-5.0, 5.0)
        i0 = fl.flat_currents([z, 0.0, ddz], forces1, setup1)
        u = np.empty(n)
        F_des, r, saturated = kernels.voltages(_state(z, 0.0, -ddz), 0.0, i0, 0.0, 0.0,
                                               ctl._C, ctl._M, ctl._tab, u)
        if not saturated:
            out.append((z, ddz, i0, u, F_des, r))
    assert len(out) > 20
    return out


def test_kernel_voltages_hold_the_flat_currents(setup1, forces1, ctl, steady):
    """Discrete eq. (26) and law (18) at rest: u = R i with i the flatness inverse."""
    for z, ddz, i0, u, F_des, r in steady:
        F = fl.flat_force(0.0, ddz, forces1.F_pm(z), setup1)
        assert F_des == pytest.approx(F, rel=1e-12)
        f = forces1.f_em(z)
        assert r == pytest.approx(F / (f @ f), rel=1e-12)
        i_ss = ctl.design.R_inv @ u
        assert np.max(np.abs(i_ss - i0)) <= 1e-12 * np.max(np.abs(i0))


def test_kernel_model_acceleration_is_flatness_acceleration(setup1, forces1, ctl, steady):
    """hold_prediction's sample-mean model acceleration for those voltages = eq. (7) = z''."""
    n = setup1.n_coils
    for z, ddz, i0, u, _, _ in steady:
        s, P = _state(z, 0.0, -ddz), np.eye(3) * 1e-12
        acc, _ = kernels.hold_prediction(s, P, 0.0, i0, u, 0.0, 0.0, False, 0.0, ctl._C,
                                         ctl._M, ctl._tab, np.empty(n))
        want = fl.model_acceleration(z, 0.0, i0, forces1, setup1)
        assert want == pytest.approx(ddz, rel=1e-12, abs=1e-12)
        assert acc == pytest.approx(want, rel=1e-12, abs=1e-12)


# ------------------------------------------------------------------------ the kick
def test_kick_values_and_no_other_python_spelling():
    assert NO_KICK.is_none and OPTIMISE_KICK.is_optimise and Kick.volts(20).is_volts
    assert Kick.volts(20).voltage == 20.0 and isinstance(Kick.volts(np.float32(20)).voltage, float)
    assert NO_KICK.voltage is None and OPTIMISE_KICK.voltage is None
    assert [str(k) for k in (NO_KICK, Kick.volts(20), OPTIMISE_KICK)] == [
        "no kick", "20 V kick", "optimised kick"]
    for bad in (0.0, -1.0, math.nan, math.inf, True, "20", b"20", None):
        with pytest.raises(ValueError):
            Kick.volts(bad)
    for kind, volts in (("fixed", 2.0), ("none", 3.0), ("optimise", 1.0)):
        with pytest.raises(ValueError):
            Kick(kind, volts)
    for kick in (NO_KICK, Kick.volts(3), OPTIMISE_KICK):
        assert require_kick(kick) is kick
    for other in (None, 20.0, 0, math.nan, "optimise", "none"):   # read at the boundary only
        with pytest.raises(TypeError, match="kick must be a Kick"):
            require_kick(other)


def test_the_core_takes_a_kick_and_nothing_else(setup1, forces1, ctl):
    """plan, build_library, run_transition and the controller: no older keyword, no None/V."""
    from kickcatch_ros.magnetic import planner as pl
    from kickcatch_ros.magnetic.closed_loop import run_transition
    from kickcatch_ros.magnetic.library import build_library

    for fn in (pl.plan, build_library, run_transition):
        assert "kick_voltage" not in inspect.signature(fn).parameters, fn.__name__
    with pytest.raises(TypeError, match="kick_voltage"):
        pl.plan(setup1, forces1, "rest", 2.5e-3, kick_voltage=20.0)
    for other in (None, 20.0, "optimise"):
        with pytest.raises(TypeError, match="kick must be a Kick"):
            pl.plan(setup1, forces1, "rest", 2.5e-3, kick=other)
        with pytest.raises(TypeError, match="kick must be a Kick"):
            build_library("setup1", "unused.npz", kick=other, act=setup1, forces=forces1)
        with pytest.raises(TypeError, match="kick must be a Kick"):
            ctl.start(_traj({}), other)


def test_plan_results_carry_a_kick_and_its_voltage():
    from kickcatch_ros.magnetic.planner import PlanResult

    def result(kick):
        return PlanResult(True, "test", None, 0.01, 0.01, kick, 0.0, 0.0, 0)

    assert result(Kick.volts(20)).kick_voltage == 20.0
    assert result(OPTIMISE_KICK).kick_voltage is None          # a failed optimised plan
    assert result(NO_KICK).kick is NO_KICK and result(NO_KICK).kick_voltage is None
    for other in (None, 30.0, "optimise"):                     # no other spelling
        with pytest.raises(TypeError, match="kick must be a Kick"):
            result(other)


def _traj(meta):
    t = np.arange(3) * T
    return Trajectory(t, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((3, 2)),
                      meta)


def test_trajectory_kick_reads_the_library_meta():
    assert _traj({}).kick is NO_KICK and _traj({"kick_voltage": None}).kick is NO_KICK
    assert _traj({"kick_voltage": 0.0}).kick is NO_KICK
    assert _traj({"kick_voltage": 30.0}).kick == Kick.volts(30)
    with pytest.raises(ValueError):
        _traj({"kick_voltage": math.nan}).kick


def test_wire_conversions_keep_the_message_conventions():
    from kickcatch_interfaces.srv import PlanTrajectory

    from kickcatch_ros.ros import convert as cv

    # MoveTo / MoveGoal: NaN = as planned, 0 = no kick, (0, U_max] V, else refused
    assert cv.kick_from_goal(math.nan, 100.0) is OPTIMISE_KICK
    assert cv.kick_from_goal(0.0, 100.0) is NO_KICK
    assert cv.kick_from_goal(100.0, 100.0) == Kick.volts(100)
    for bad in (-1.0, 100.5, math.inf, -math.inf):
        with pytest.raises(ValueError, match=r"NaN \(as planned\), 0 \(no kick\)"):
            cv.kick_from_goal(bad, 100.0)
    # PlanTrajectory: kick_voltage (0 = none) and optimise_kick, both ways
    for kick in (NO_KICK, Kick.volts(42.5), OPTIMISE_KICK):
        req = PlanTrajectory.Request(kick_voltage=7.0)
        cv.kick_to_plan_request(kick, req)
        assert cv.kick_from_plan_request(req, 100.0) == kick
    assert PlanTrajectory.Request().optimise_kick is False       # the defaults: no kick
    assert cv.kick_from_plan_request(PlanTrajectory.Request(), 100.0) is NO_KICK
    for bad in (-1.0, math.nan, 150.0):
        with pytest.raises(ValueError, match="outside"):
            cv.kick_from_plan_request(PlanTrajectory.Request(kick_voltage=bad), 100.0)
    # ReferenceTrajectory (and the MoveTo result): V, 0 = no kick, always resolved
    assert cv.kick_to_field(NO_KICK) == 0.0 and cv.kick_to_field(Kick.volts(20)) == 20.0
    with pytest.raises(ValueError):
        cv.kick_to_field(OPTIMISE_KICK)
    for kick in (NO_KICK, Kick.volts(20)):
        msg = cv.trajectory_to_msg(_traj({}), kick)
        assert msg.kick_voltage == cv.kick_to_field(kick)
        back = cv.trajectory_from_msg(msg)
        assert back.kick == kick and back.meta["kick_voltage"] == kick.voltage
