"""Hostile values of every numeric ``kickcatch`` option: one stderr line, exit 2, no run.

In-process through kickcatch_ros.app.cli.main with every command replaced by a stub that
fails the test if it is reached, so a value that slips through is a failure, not a
long run. A few subprocess checks through the installed ``kickcatch`` at the end.
"""
from __future__ import annotations

import argparse
import math
import subprocess
import sys
import types
from pathlib import Path

import pytest

from kickcatch_ros.app import cli
from kickcatch_ros import cli_types as ct

KICKCATCH = sys.prefix + "/bin/kickcatch"
# Every value below is refused by every numeric option (not a finite number in range).
GENERIC = ["nan", "NaN", "inf", "-inf", "1e300", "-1e300", "abc", ""]
SEED_OVER = str(2**31)

MAGNETIC_COMMON = [
    ("--n-starts", ["0", "-1", "101", "1.5"]),
    ("--t-guesses-ms", ["1.9", "100.5", "-5"]),
    ("--max-wall-s", ["0", "0.05", "601", "-1"]),
    ("--q-min", ["0", "-3", "10001", "2.5"]),
    ("--seed", ["-1", SEED_OVER, "1.5"]),
    ("--hold-after-ms", ["-1", "1001"]),
]
SPHERE_WINDOW = ("--window", ["0", "-1", "10001"])
SPHERE_WORKERS = ("--workers", ["0", "-1", "65", "1.5"])
SPHERE_CONTROL_COMMON = [
    ("--duration", ["0", "-1", "3601"]),
    ("--seed", ["-1", "2147483548", "1.5"]),
]

# (command words, option, out-of-range values); GENERIC values are added to each.
CASES = [
    (("view",), "--port", ["-1", "65536", "1.5"]),
    (("demo",), "--kick-voltage", ["-5", "100.001", "-0.001"]),
    *[(("experiment", c), o, v) for c in ("kick-sweep", "kick-mismatch", "sigma-sweep")
      for o, v in MAGNETIC_COMMON],
    (("experiment", "kick-sweep"), "--target", ["-0.001", "0.0141", "1"]),
    (("experiment", "kick-sweep"), "--voltages", ["-5", "100.1", "1000"]),
    (("experiment", "kick-sweep"), "--n-sigma", ["0", "33", "-1", "2.5"]),
    (("experiment", "kick-sweep"), "--kick-scatter", ["-0.1", "1.1"]),
    (("experiment", "kick-mismatch"), "--target", ["-0.001", "0.02"]),
    (("experiment", "kick-mismatch"), "--planned-voltage", ["-5", "101", "0"]),
    (("experiment", "kick-mismatch"), "--applied", ["-5", "101", "0", "-0.001"]),
    (("experiment", "kick-mismatch"), "--n-sigma", ["0", "33"]),
    (("experiment", "kick-mismatch"), "--kick-scatter", ["-1.5", "2"]),
    (("experiment", "sigma-sweep"), "--n-sigma", ["0", "33", "1000", "-2"]),
    (("experiment", "sigma-sweep"), "--fig10", ["0", "33"]),
    (("experiment", "sigma-sweep"), "--transitions",
     ["rest:-1", "rest:0.02", "rest:nan", "0:inf", "rest", "rest:0:1", "x:0"]),
    *[(("experiment", c), o, v) for c in ("sphere-setpoint", "sphere-tracking")
      for o, v in SPHERE_CONTROL_COMMON],
    (("experiment", "sphere-setpoint"), "--phi-min", ["-0.1", "6"]),
    (("experiment", "sphere-setpoint"), "--mismatch", ["181", "-181"]),
    (("experiment", "sphere-setpoint"), "--prelearn", ["-5", "-0.001", "3601"]),
    (("experiment", "sphere-tracking"), "--mismatch", ["181"]),
    (("experiment", "sphere-tracking"), "--a-max", ["-0.1", "1"]),
    (("experiment", "sphere-tracking"), "--f1", ["-0.01", "11"]),
    (("experiment", "sphere-tracking"), "--basic-phi-min", ["-1", "10"]),
    (("experiment", "sphere-tracking"), "--extended-phi-min", ["-1", "10"]),
    (("experiment", "sphere-tracking"), "--skip", ["-1", "3601"]),
    *[(("sphere", c), *SPHERE_WINDOW) for c in
      ("pull-in", "kick", "optimise-pulses", "offsets", "width-curve", "primitives")],
    *[(("sphere", c), *SPHERE_WORKERS) for c in
      ("optimise-pulses", "offsets", "width-curve", "primitives")],
    (("sphere", "pull-in"), "--voltages", ["-1", "81"]),
    (("sphere", "pull-in"), "--width-ms", ["0", "-1", "1001"]),
    (("sphere", "pull-in"), "--duration-ms", ["0", "-1", "1001"]),
    (("sphere", "pull-in"), "--tol", ["0", "1e-4", "-1", "81"]),
    (("sphere", "kick"), "--v-low", ["-1", "80.5"]),
    (("sphere", "kick"), "--v-high", ["-1", "80.5"]),
    (("sphere", "kick"), "--width", ["0", "-2", "1001"]),
    (("sphere", "kick"), "--delay", ["-1001", "1001"]),
    (("sphere", "kick"), "--alpha", ["90", "-90", "1000"]),
    (("sphere", "kick"), "--beta", ["90", "-90"]),
    (("sphere", "kick"), "--v-off", ["-1", "81"]),
    (("sphere", "kick"), "--action", ["4", "-1", "1.5"]),
    (("sphere", "kick"), "--offset-beam", ["0", "3"]),
    (("sphere", "optimise-pulses"), "--maxiter", ["0", "-1", "1001"]),
    (("sphere", "optimise-pulses"), "--popsize", ["0", "101"]),
    (("sphere", "optimise-pulses"), "--seed", ["-1", SEED_OVER]),
    (("sphere", "optimise-pulses"), "--v-low", ["-1", "81"]),
    (("sphere", "optimise-pulses"), "--v-high", ["-1", "81"]),
    (("sphere", "offsets"), "--n-points", ["1", "0", "-3", "102", "2.5"]),
    (("sphere", "offsets"), "--extent-deg", ["0", "45", "-5", "90"]),
    (("sphere", "offsets"), "--scan", ["-1", "81"]),
    (("sphere", "width-curve"), "--alphas", ["90", "-91"]),
    (("sphere", "width-curve"), "--voltages", ["-1", "81"]),
    (("sphere", "primitives"), "--n-points", ["1", "102"]),
    (("sphere", "primitives"), "--extent", ["0", "0.71", "-0.1"]),
    (("sphere", "primitives"), "--u-k", ["-0.1", "1.1"]),
    (("sphere", "primitives"), "--stop-after", ["-1", "1000000001", "1.5"]),
    (("bag", "record"), "--max-bag-size", ["-1", str(2**62 + 1), "1.5"]),
    (("bag", "record"), "--max-bag-duration", ["-1", "1e10"]),
    (("bag", "record"), "--chunk-size", ["511", str(2**30 + 1), "1e6"]),
    (("bag", "record"), "--discovery-period", ["0", "61"]),
    (("bag", "record"), "--duration", ["-1", "1e10"]),
    (("bag", "play", "some_bag"), "--rate", ["0", "-1", "1001"]),
    (("bag", "play", "some_bag"), "--clock", ["-1", "10001"]),
    (("bag", "play", "some_bag"), "--lockstep-timeout", ["0", "601"]),
    (("bag", "play", "some_bag"), "--wait-for-subscribers", ["-1", "601"]),
    (("reproduce",), "--timeout-s", ["0", "-1", "86401"]),
    (("plan-library", "--out", "lib.npz"), "--n-sigma", ["0", "33", "-1", "2.5"]),
    (("plan-library", "--out", "lib.npz"), "--kick-voltage", ["0", "1", "-5", "101"]),
]
PARAMS = [pytest.param(words, opt, v, id=f"{' '.join(words[:2])} {opt} {v!r}")
          for words, opt, bad in CASES for v in [*bad, *GENERIC]]


def _stub(args):
    raise AssertionError(f"the command ran with {vars(args)}")


@pytest.fixture
def no_commands(monkeypatch):
    """Every command of the parser (and plan-library's planning) fails the test if reached."""
    real = cli.build_parser

    def build():
        parser = real()
        todo = [parser]
        while todo:
            p = todo.pop()
            if p.get_default("func") is not None:
                p.set_defaults(func=_stub)
            for a in p._actions:
                if isinstance(a, argparse._SubParsersAction):
                    todo.extend(a.choices.values())
        return parser
    monkeypatch.setattr(cli, "build_parser", build)
    from kickcatch_ros.magnetic import library
    monkeypatch.setattr(library, "build_library", lambda *a, **k: _stub(argparse.Namespace(**k)))


def _main(argv, capsys) -> tuple[int, str, str]:
    try:
        rc = cli.main(list(argv))
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(err: str) -> None:
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("kickcatch") and ": error: " in err and "Traceback" not in err, err


@pytest.mark.parametrize("words,opt,value", PARAMS)
def test_hostile_value_is_one_usage_error_line(no_commands, capsys, words, opt, value):
    rc, out, err = _main([*words, opt, value], capsys)
    assert rc == 2, (rc, out, err)
    _one_line(err)
    # argparse reads "-inf", "-1e300" as an option: then the error names that instead
    assert opt in err or (value.startswith("-") and value in err), err
    assert out == ""


def test_every_numeric_option_is_covered():
    """Each option of the parsers with a type (other than str) appears in CASES."""
    covered = {(w[:2] if w[0] != "plan-library" else ("plan-library",), o) for w, o, _ in CASES}
    parser = cli.build_parser()
    found = set()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    todo = [((name,), p) for name, p in sub.choices.items()]
    while todo:
        words, p = todo.pop()
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                todo.extend((words + (n,), c) for n, c in a.choices.items())
            elif a.type is not None and a.option_strings:
                found.add((words, a.option_strings[-1]))
    found |= {(("plan-library",), "--n-sigma"), (("plan-library",), "--kick-voltage")}
    assert found - covered == set()


@pytest.mark.parametrize("argv", [
    ["experiment", "kick-sweep", "--voltages", "0", "2", "100", "--target", "0", "0.014",
     "--n-sigma", "1", "--kick-scatter", "0", "--seed", "0", "--t-guesses-ms",
     "--max-wall-s", "600", "--q-min", "10000", "--hold-after-ms", "0"],
    ["experiment", "kick-mismatch", "--kick-scatter", "-1", "--applied", "0.001", "100",
     "--planned-voltage", "0.5"],
    ["experiment", "sigma-sweep", "--n-sigma", "32", "--transitions", "rest:0", "0:0.005",
     "--fig10"],
    ["experiment", "sphere-setpoint", "--prelearn", "0", "--mismatch", "-180", "180",
     "--phi-min", "0", "5.7", "--seed", str(2**31 - 101)],
    ["experiment", "sphere-tracking", "--a-max", "0", "--f1", "10", "--skip", "0"],
    ["sphere", "kick", "--delay", "-3", "--alpha", "-89.9", "--v-off", "80", "--width", "2", "3"],
    ["sphere", "primitives", "--n-points", "2", "--extent", "0.7", "--u-k", "0", "1",
     "--stop-after", "0"],
    ["bag", "record", "--chunk-size", "512", "--max-bag-size", str(2**62)],
    ["reproduce", "--timeout-s", "86400"],
    ["demo", "--kick-voltage", "0"],
])
def test_valid_values_still_reach_the_command(no_commands, capsys, argv):
    with pytest.raises(AssertionError, match="the command ran"):
        cli.main(argv)


def test_defaults_and_the_reproduce_profiles_still_parse():
    """The registry's argv (papers' settings and --quick) parse; defaults keep their values."""
    from kickcatch_ros.app.claims import EXPERIMENTS
    parser = cli.build_parser()
    for e in EXPERIMENTS:
        for quick in (False, True):
            parser.parse_args(e.argv(quick, Path("out")))
    a = parser.parse_args(["experiment", "kick-sweep"])
    assert a.voltages == [0, 10, 20, 30, 50, 100] and a.n_sigma == 4 and a.seed is None
    assert a.t_guesses_ms == [4.0, 8.0, 16.0] and a.hold_after_ms == 20.0
    a = parser.parse_args(["experiment", "kick-sweep", "--voltages", "20", "--seed", "7"])
    assert a.voltages == [20.0] and type(a.voltages[0]) is float and a.seed == 7


def test_number_bounds_and_message():
    f = ct.number(0, 100, unit="V")
    assert f("0") == 0.0 and f("100") == 100.0 and f("1e1") == 10.0
    with pytest.raises(argparse.ArgumentTypeError, match=r"expected a number in \[0, 100\] V"):
        f("nan")
    g = ct.number(0, 1, lo_open=True, hi_open=True)
    with pytest.raises(argparse.ArgumentTypeError, match=r"\(0, 1\)"):
        g("0")
    with pytest.raises(argparse.ArgumentTypeError):
        g("1")
    assert g("0.5") == 0.5
    n = ct.number(1, 32, integer=True)
    assert n("32") == 32 and type(n("5")) is int
    for bad in ("33", "0", "4.0", "1e1", "9" * 5000):
        with pytest.raises(argparse.ArgumentTypeError, match="expected an integer"):
            n(bad)


def test_shared_limits_match_their_sources():
    from kickcatch_ros.magnetic.plant import PLANT_SPECS
    from kickcatch_ros.ros import planner_node
    from kickcatch_ros.settings import PARAMS_DIR, load_param_file
    mag = load_param_file(PARAMS_DIR / "magnetic_actuator.yaml", "x")
    sph = load_param_file(PARAMS_DIR / "sphere_actuator.yaml", "x")
    assert mag["magnetic.piezo.max_voltage_v"] == ct.PIEZO_U_MAX_V
    assert mag["magnetic.contact.tube_cap_m"] == ct.TUBE_CAP_M
    assert sph["sphere.max_voltage_v"] == ct.SPHERE_U_MAX_V
    assert (planner_node.MIN_N_SIGMA, planner_node.MAX_N_SIGMA) == (ct.N_SIGMA_MIN,
                                                                   ct.N_SIGMA_MAX)
    seed = next(s for s in PLANT_SPECS if s.name == "seed")
    assert seed.hi == ct.SEED_MAX and seed.lo == 0
    assert math.isclose(math.degrees(0.1), 5.7, rel_tol=0.01)   # --phi-min hi vs phi_min_rad


def test_tracking_skip_beyond_duration_is_one_line(monkeypatch, capsys):
    fake = types.ModuleType("kickcatch_ros.sphere.control_experiments")
    fake.plot_tracking = fake.tracking_study = lambda *a, **k: _stub(argparse.Namespace())
    monkeypatch.setitem(sys.modules, fake.__name__, fake)
    rc, _, err = _main(["experiment", "sphere-tracking", "--duration", "3", "--skip", "5"],
                       capsys)
    assert rc == 2
    _one_line(err)
    assert "--skip" in err and "--duration" in err


def test_transition_index_beyond_the_equilibria_is_one_line(monkeypatch, capsys):
    fake = types.ModuleType("kickcatch_ros.magnetic.experiments")
    fake.make_context = lambda setup, **k: types.SimpleNamespace(setup=setup,
                                                                 stable=[2.5e-3, 5e-3])
    fake.sigma_sweep = lambda *a, **k: _stub(argparse.Namespace())
    monkeypatch.setitem(sys.modules, fake.__name__, fake)
    rc, _, err = _main(["experiment", "sigma-sweep", "--transitions", "rest:0", "0:7"], capsys)
    assert rc == 2
    _one_line(err)
    assert "--transitions" in err and "index 7" in err


def test_reproduce_out_is_a_file_is_one_line(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("")
    rc, out, err = _main(["reproduce", "--quiet", "--out", str(f / "sub"),
                          "--only", "equilibria-setup1"], capsys)
    assert rc in (1, 2) and out == ""
    _one_line(err)
    assert err.startswith("kickcatch reproduce: error: ")


# ------------------------------------------------------------------ the installed command
@pytest.mark.parametrize("argv,option", [
    (["experiment", "sphere-setpoint", "--prelearn", "-5"], "--prelearn"),
    (["experiment", "kick-sweep", "--voltages", "nan"], "--voltages"),
    (["experiment", "kick-sweep", "--voltages", "-5"], "--voltages"),
    (["plan-library", "--out", "lib.npz", "--kick-voltage", "inf"], "--kick-voltage"),
])
def test_installed_kickcatch_refuses_in_one_line(tmp_path, argv, option):
    proc = subprocess.run([KICKCATCH, *argv], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    _one_line(proc.stderr)
    assert option in proc.stderr and proc.stdout == ""


def test_installed_kickcatch_reproduce_unwritable_out(tmp_path):
    proc = subprocess.run([KICKCATCH, "reproduce", "--out", "/proc/x", "--only",
                           "equilibria-setup1"], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert proc.returncode in (1, 2), proc.stderr[-2000:]
    _one_line(proc.stderr)
    assert proc.stderr.startswith("kickcatch reproduce: error: ") and "/proc/x" in proc.stderr
