"""``kickcatch reproduce``: run the papers' experiments, compare their claims with this model.

    kickcatch reproduce [--out DIR] [--quick] [--only NAME ...] [--json] [--list]

Every experiment of :data:`EXPERIMENTS` runs as its own ``kickcatch ... --json``
subprocess (a crash stays contained) with its figures in ``DIR/<experiment>/``,
its stdout and stderr kept there as ``stdout.txt`` and ``stderr.txt``. Each claim
of :data:`CLAIMS` then extracts this model's value from its experiment's JSON
result and judges it against the paper's number with a stated criterion:

* ``agrees`` / ``differs``: the criterion holds / does not; ``differs`` also when the
  model cannot do what the claim describes (e.g. a plan that fails);
* ``not measured``: the experiment ran, but this profile has no value for the claim
  (e.g. the quick profile's grid lacks the voltage);
* ``not run``: the experiment failed or was skipped;
* ``extraction failed``: the JSON lacks a key the claim reads (a bug; exit code 1).

Known, explained differences carry a ``why`` pointer to the README section. Nothing
is tuned to agree. ``DIR/REPORT.md`` holds the table of claims, the experiments with
their wall times, failures (stderr tail), skipped entries with the reason, the
figures, settings and versions; ``DIR/results.json`` every raw JSON result.

Profiles: the default ("full") uses each command's defaults, which are the papers'
settings where the paper gives them (about 6 min on two cores, 3.5 of them the sigma
sweep); ``--quick`` uses small grids, few voltages and one planner start (about 3 min).

Adding an experiment or a claim: :mod:`kickcatch_ros.app.claims` says how.
"""
# This docstring is the help of ``kickcatch reproduce``. The registry it names (EXPERIMENTS,
# CLAIMS, Experiment, Claim, Measured, the rules and the extractors) is
# kickcatch_ros.app.claims; this module runs the experiments, judges the claims and writes
# the report.
from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import resource
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Sequence

from kickcatch_ros.app.claims import CLAIMS, EXPERIMENTS, PAPERS, Claim, Experiment

STDERR_TAIL = 30               # lines of a failed experiment's stderr in the report
AGREES, DIFFERS = "agrees", "differs"
NOT_MEASURED, NOT_RUN, EXTRACTION_FAILED = "not measured", "not run", "extraction failed"
VERDICTS = (AGREES, DIFFERS, NOT_MEASURED, NOT_RUN, EXTRACTION_FAILED)


# ====================================================================== running
@dataclass
class Run:
    """Outcome of one experiment: status ok | failed | skipped; wall and CPU s."""

    experiment: Experiment
    status: str
    argv: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    cpu_s: float = 0.0
    returncode: int | None = None
    result: dict | None = None
    reason: str = ""
    figures: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        """JSON-ready record for results.json."""
        return {"status": self.status, "command": "kickcatch " + shlex.join(self.argv),
                "wall_s": round(self.wall_s, 2), "cpu_s": round(self.cpu_s, 2),
                "returncode": self.returncode, "reason": self.reason, "figures": self.figures,
                "result": self.result}


def command_exists(words: Sequence[str], parser: argparse.ArgumentParser) -> bool:
    """Whether ``kickcatch <words...>`` names an existing (sub)command of ``parser`` (the
    ``kickcatch`` parser: kickcatch_ros.app.cli.build_parser)."""
    for w in words:
        if w.startswith("-"):
            break
        sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None or w not in sub.choices:
            return False
        parser = sub.choices[w]
    return True


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def last_json_line(text: str) -> dict | None:
    """The JSON object on the last non-empty line of ``text``, or None."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        return None
    try:
        doc = json.loads(lines[-1])
    except json.JSONDecodeError:
        return None
    return doc if isinstance(doc, dict) else None


def _tail(path: Path, n: int = STDERR_TAIL) -> str:
    """The last ``n`` non-empty lines of a log (progress-bar redraws split at carriage returns)."""
    lines = path.read_text(errors="replace").replace("\r", "\n").splitlines()
    return "\n".join([ln for ln in lines if ln.strip()][-n:])


def run_experiment(exp: Experiment, out: Path, quick: bool, parser: argparse.ArgumentParser,
                   timeout_s: float | None = None) -> Run:
    """Run one experiment as a subprocess; figures, stdout.txt, stderr.txt in out/<name>.

    ``parser``: the ``kickcatch`` parser, which tells whether an optional command exists.
    """
    d = out / exp.name
    argv = exp.argv(quick, d)
    if exp.optional and not command_exists(exp.command, parser):
        return Run(exp, "skipped", argv, reason=f"'kickcatch {' '.join(exp.command)}' does not "
                                                f"exist yet ({exp.optional})")
    d.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    t0, cpu0, started = time.perf_counter(), _children_cpu_s(), time.time()
    with open(d / "stdout.txt", "w") as so, open(d / "stderr.txt", "w") as se:
        try:
            proc = subprocess.run([sys.executable, "-m", "kickcatch_ros.app.cli", *argv], stdout=so,
                                  stderr=se, env=env, timeout=timeout_s)
            rc = proc.returncode
        except subprocess.TimeoutExpired:
            rc = None
    run = Run(exp, "failed", argv, time.perf_counter() - t0, _children_cpu_s() - cpu0, rc)
    run.figures = sorted(str(p.relative_to(out)) for p in d.glob("*.png")
                         if p.stat().st_mtime >= started - 1.0)
    run.result = last_json_line((d / "stdout.txt").read_text(errors="replace"))
    if rc == 0 and run.result is not None:
        run.status = "ok"
    else:
        why = (f"timed out after {timeout_s:g} s" if rc is None else f"exit code {rc}"
               if rc != 0 else "no JSON object on the last stdout line")
        run.reason = f"{why}\n{_tail(d / 'stderr.txt')}"
    return run


def select(experiments: Sequence[Experiment], only: Sequence[str] | None) -> list[Experiment]:
    """The experiments ``--only`` selects (all without it); unknown selectors raise ValueError."""
    if not only:
        return list(experiments)
    unknown = [s for s in only if not any(e.selected_by(s) for e in experiments)]
    if unknown:
        raise ValueError(f"unknown experiment(s) {unknown}; choose from "
                         f"{[e.name for e in experiments]} or a tag "
                         f"{sorted({t for e in experiments for t in (e.paper, *e.tags)})}")
    return [e for e in experiments if any(e.selected_by(s) for s in only)]


# ====================================================================== judging
@dataclass
class Row:
    """One evaluated claim for the report."""

    claim: Claim
    verdict: str
    model: str
    note: str = ""


def judge(claim: Claim, run: Run | None) -> Row:
    """Extract this model's value from ``run`` and apply the claim's rule."""
    crit = f"criterion: {claim.rule.text}"
    if run is None or run.status != "ok":
        why = "not selected" if run is None else f"experiment {run.status}"
        return Row(claim, NOT_RUN, f"– ({why})", crit)
    try:
        m = claim.measure(run.result)
    except (KeyError, IndexError, TypeError, ValueError, ZeroDivisionError) as exc:
        return Row(claim, EXTRACTION_FAILED, f"– ({type(exc).__name__}: {exc})", crit)
    if m.value is None:
        verdict = DIFFERS if m.impossible else NOT_MEASURED
    else:
        verdict = AGREES if claim.rule.check(m.value) else DIFFERS
    notes = [crit, m.note] + ([claim.why] if verdict == DIFFERS and claim.why else [])
    return Row(claim, verdict, m.text, "; ".join(n for n in notes if n))


def judge_all(claims: Sequence[Claim], runs: dict[str, Run]) -> list[Row]:
    """Rows of the claims whose experiment was selected, in registry order."""
    return [judge(c, runs[c.experiment]) for c in claims if c.experiment in runs]


def counts(rows: Sequence[Row]) -> dict[str, int]:
    """Number of rows per verdict."""
    return {v: sum(r.verdict == v for r in rows) for v in VERDICTS}


# ====================================================================== report
def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", "<br>")


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]


def versions() -> dict[str, str]:
    """git describe of the checkout and the versions of Python and the main packages."""
    from importlib.metadata import PackageNotFoundError, version

    root = Path(__file__).resolve().parents[2]
    try:
        git = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], cwd=root,
                             capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        git = ""
    out = {"git": git or "unknown", "python": platform.python_version(),
           "platform": platform.platform()}
    for pkg in ("kickcatch_ros", "numpy", "scipy", "numba", "casadi", "magpylib", "matplotlib"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def report_markdown(rows: Sequence[Row], runs: Sequence[Run], settings: dict) -> str:
    """REPORT.md: claims table, experiments, failures, skips, figures, settings, versions."""
    n = counts(rows)
    lines = ["# Reproduction of the papers' claims", "",
             f"Profile **{settings['profile']}**; {len(rows)} claims: {n[AGREES]} agree, "
             f"{n[DIFFERS]} differ, {n[NOT_MEASURED]} not measured, {n[NOT_RUN]} not run"
             + (f", {n[EXTRACTION_FAILED]} extraction failed" if n[EXTRACTION_FAILED] else "")
             + ". Nothing is tuned to agree; known differences point to the README section "
               "that explains them.", ""]
    lines += [f"- **{k}**: {v}" for k, v in PAPERS.items()] + [""]
    if settings["profile"] == "quick":
        lines += ["Quick profile: small grids, few voltages and one planner start; run without "
                  "`--quick` for the papers' settings.", ""]
    lines += ["## Claims", ""]
    lines += _table(["paper", "where", "paper's claim", "this model", "verdict", "note"],
                    [[r.claim.paper, r.claim.where, r.claim.claim, r.model,
                      f"**{r.verdict}**" if r.verdict in (AGREES, DIFFERS) else r.verdict,
                      r.note] for r in rows])
    lines += ["", "## Experiments", ""] + _experiment_lines(runs, rows)
    lines += ["", "## Figures", ""] + _figure_lines(runs)
    lines += ["", "## Settings and versions", ""]
    lines += [f"- {k}: {v}" for k, v in settings.items()]
    lines += [f"- {k}: {v}" for k, v in versions().items()]
    return "\n".join(lines) + "\n"


def _experiment_lines(runs: Sequence[Run], rows: Sequence[Row]) -> list[str]:
    n_claims = {r.experiment.name: sum(x.claim.experiment == r.experiment.name for x in rows)
                for r in runs}
    lines = _table(["experiment", "reproduces", "status", "claims", "wall s", "CPU s", "command"],
                   [[r.experiment.name, r.experiment.reproduces, r.status,
                     n_claims[r.experiment.name], f"{r.wall_s:.1f}", f"{r.cpu_s:.1f}",
                     f"`kickcatch {shlex.join(r.argv)}`"] for r in runs])
    for r in runs:
        if r.status == "failed":
            lines += ["", f"### Failed: {r.experiment.name}", "", "```", r.reason, "```"]
    skipped = [r for r in runs if r.status == "skipped"]
    if skipped:
        lines += ["", "### Skipped", ""] + [f"- {r.experiment.name}: {r.reason}" for r in skipped]
    return lines


def _figure_lines(runs: Sequence[Run]) -> list[str]:
    lines = []
    for r in runs:
        if r.figures:
            links = ", ".join(f"[{Path(f).name}]({f})" for f in r.figures)
            lines.append(f"- {r.experiment.name} ({r.experiment.reproduces}): {links}")
    return lines or ["(none)"]


def write_outputs(out: Path, rows: Sequence[Row], runs: Sequence[Run], settings: dict) -> None:
    """Write DIR/REPORT.md and DIR/results.json."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "REPORT.md").write_text(report_markdown(rows, runs, settings))
    doc = {"settings": settings, "experiments": {r.experiment.name: r.to_json() for r in runs},
           "claims": [{"experiment": r.claim.experiment, "paper": r.claim.paper,
                       "where": r.claim.where, "claim": r.claim.claim, "model": r.model,
                       "verdict": r.verdict, "note": r.note} for r in rows]}
    (out / "results.json").write_text(json.dumps(doc, indent=1, allow_nan=True))


# ====================================================================== entry
def reproduce(out: Path, parser: argparse.ArgumentParser, *, quick: bool = False,
              only: Sequence[str] | None = None, experiments: Sequence[Experiment] = EXPERIMENTS,
              claims: Sequence[Claim] = CLAIMS, timeout_s: float | None = None,
              progress: bool = True) -> tuple[int, dict]:
    """Run the selected experiments, judge the claims, write the outputs.

    ``parser``: the ``kickcatch`` parser (kickcatch_ros.app.cli.build_parser), against
    which optional experiments are checked. Returns (exit code, summary dict): 1 if an experiment failed or a claim could not
    be extracted, 130 when interrupted, else 0.
    """
    from tqdm import tqdm

    chosen = select(experiments, only)
    t0 = time.perf_counter()
    settings = {"profile": "quick" if quick else "full", "out": str(out),
                "selected": " ".join(e.name for e in chosen),
                "started_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
                "cpus": os.cpu_count(), "cache": os.environ.get("KICKCATCH_CACHE_DIR",
                                                                "~/.cache/kickcatch_ros")}
    runs, interrupted = {}, False
    bar = tqdm(chosen, desc="reproduce", unit="exp", file=sys.stderr, disable=not progress)
    for exp in bar:
        bar.set_postfix_str(exp.name)
        try:
            runs[exp.name] = run_experiment(exp, out, quick, parser, timeout_s)
        except KeyboardInterrupt:
            runs[exp.name] = Run(exp, "failed", exp.argv(quick, out / exp.name),
                                 reason="interrupted")
            interrupted = True
            break
        r = runs[exp.name]
        bar.write(f"[reproduce] {exp.name}: {r.status} ({r.wall_s:.1f} s)", file=sys.stderr)
    bar.close()
    settings["total_wall_s"] = round(time.perf_counter() - t0, 1)
    rows = judge_all(claims, runs)
    write_outputs(out, rows, list(runs.values()), settings)
    summary = _summary(out, rows, list(runs.values()), settings)
    bad = summary["experiments"]["failed"] or counts(rows)[EXTRACTION_FAILED]
    return (130 if interrupted else 1 if bad else 0), summary


def _summary(out: Path, rows: Sequence[Row], runs: Sequence[Run], settings: dict) -> dict:
    n = counts(rows)
    by = lambda s: [r.experiment.name for r in runs if r.status == s]  # noqa: E731
    return {"out": str(out), "report": str(out / "REPORT.md"), "results": str(out / "results.json"),
            "profile": settings["profile"], "claims": len(rows), "agree": n[AGREES],
            "differ": n[DIFFERS], "not_measured": n[NOT_MEASURED], "not_run": n[NOT_RUN],
            "extraction_failed": n[EXTRACTION_FAILED],
            "experiments": {"run": by("ok"), "failed": by("failed"), "skipped": by("skipped")},
            "wall_s": {r.experiment.name: round(r.wall_s, 1) for r in runs},
            "total_wall_s": settings["total_wall_s"]}


def list_registry(quick: bool) -> str:
    """Human-readable list of the experiments (with their commands) and claim counts."""
    lines = []
    for e in EXPERIMENTS:
        n = sum(c.experiment == e.name for c in CLAIMS)
        opt = f"  [optional: {e.optional}]" if e.optional else ""
        lines.append(f"{e.name:24s} {e.reproduces:32s} {n:2d} claims  kickcatch "
                     f"{shlex.join(e.argv(quick, Path('DIR') / e.name))}{opt}")
    return "\n".join(lines)


def cmd_reproduce(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``kickcatch reproduce``: see the module doc; ``parser``: the ``kickcatch`` parser."""
    if args.list:
        print(list_registry(args.quick))
        return 0
    try:
        select(EXPERIMENTS, args.only)            # unknown names, before any output
        Path(args.out).mkdir(parents=True, exist_ok=True)
        rc, summary = reproduce(Path(args.out), parser, quick=args.quick, only=args.only,
                                timeout_s=args.timeout_s, progress=not args.quiet)
    except ValueError as exc:
        print(f"kickcatch reproduce: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:                        # --out not writable, disk full, ...
        print(f"kickcatch reproduce: error: {exc}", file=sys.stderr)
        return 1
    e = summary["experiments"]
    print(f"{summary['claims']} claims: {summary['agree']} agree, {summary['differ']} differ, "
          f"{summary['not_measured']} not measured, {summary['not_run']} not run; experiments "
          f"run {len(e['run'])}, failed {e['failed'] or 0}, skipped {e['skipped'] or 0}; "
          f"{summary['total_wall_s']:.1f} s wall")
    print(f"report: {summary['report']}")
    if args.json:
        print(json.dumps(summary))
    return rc


def add_subcommand(subparsers, parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``reproduce`` to a ``kickcatch`` sub-parser set; ``parser``: the ``kickcatch``
    parser that set belongs to (the command checks its experiments' commands against it,
    so this module needs no import of kickcatch_ros.app.cli)."""
    from kickcatch_ros.cli_types import number

    p = subparsers.add_parser("reproduce", help="run the papers' experiments; REPORT.md of "
                                                "the claims against this model",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/reproduce", help="output directory (default out/reproduce)")
    p.add_argument("--quick", action="store_true", help="small grids: a few minutes on 2 cores")
    p.add_argument("--only", nargs="+", metavar="NAME",
                   help="experiments by name, paper (magnetic, sphere) or tag (equilibria)")
    p.add_argument("--timeout-s", type=number(0, 86400, lo_open=True, unit="s"), default=None,
                   help="s wall per experiment")
    p.add_argument("--json", action="store_true", help="last stdout line: one JSON summary")
    p.add_argument("--list", action="store_true", help="list the experiments and exit")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=functools.partial(cmd_reproduce, parser=parser))
    return p
