"""The main job, as separate processes over DDS (no rclpy here).

Default: the kick-and-catch tour. ``plant_simulator`` (lock-step),
``trajectory_planner`` and ``magnetic_controller`` are launched as a graph and
the ``tour`` client moves the proof mass rest -> 2.5 mm (kick) -> 5 mm ->
2.5 mm -> rest, printing a table and writing plots.

Then a short sphere setpoint run (Section 5.1) through ``plant_simulator``
(sphere, discrete model, 12 deg kick-direction error) and ``sphere_controller``
in lock-step: the extended controller learns the kick directions while it
drives the mirror normal to [0.01, 0.02, 0.9997]; a table of its kicks is
printed (``--no-sphere`` skips it). Its probe node is the only rclpy in
this process.

``--open-loop``: ``plant_simulator`` and ``open_loop_kick`` only; one kick with
the coils off, and where it landed the proof mass.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import time
from pathlib import Path

from kickcatch_ros.launch import Graph, LaunchError, share_dir
from kickcatch_ros.rosenv import isolated_env

LANDING_TOLERANCE_M = 50e-6


def run_demo(args: argparse.Namespace) -> int:
    return run_open_loop(args) if args.open_loop else run_tour(args)


def run_tour(args: argparse.Namespace) -> int:
    """Launch the magnetic graph in lock-step and run the tour client against it."""
    from kickcatch_ros.launch import node_args, start_graph

    env = isolated_env()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tour.json").unlink(missing_ok=True)
    lockstep = not args.realtime
    print(f"== demo: kick-and-catch tour through plant_simulator, trajectory_planner, "
          f"magnetic_controller and tour ({'lockstep' if lockstep else 'realtime'}), "
          f"each its own process; ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, discovery "
          f"{env['ROS_AUTOMATIC_DISCOVERY_RANGE']}", flush=True)
    t0 = time.monotonic()
    tour_args = node_args("magnetic", "tour.yaml", env, overrides=[
        f"use_sim_time:={'true' if lockstep else 'false'}", f"out_dir:={out.resolve()}"]
        + ([f"kick_voltage_v:={float(args.kick_voltage)}"] if args.kick_voltage is not None else []))
    bag = (out / "bag").resolve()
    if bag.exists():
        shutil.rmtree(bag)
    with Graph(env, echo=not args.quiet) as graph:
        # the recorder first: DDS discovery takes up to ~2 s here, and it must not miss sample 0
        recorder = graph.start("recorder", "recorder", ["--ros-args", "-p", f"output:={bag}",
                                                        "-p", f"use_sim_time:={str(lockstep).lower()}"])
        time.sleep(2.0)
        start_graph(graph, "magnetic", lockstep)
        tour = graph.start("tour", "tour", tour_args)
        try:
            rc = graph.wait(tour, timeout=1800)
            os.killpg(recorder.proc.pid, signal.SIGINT)   # closes the bag completely
            graph.wait(recorder, timeout=60)
        except LaunchError as exc:
            print(f"error: {exc}")
            return 1
    summary = out / "tour.json"
    if not summary.is_file():
        print(f"error: the tour exited with {rc} and wrote no summary")
        return 1
    doc = json.loads(summary.read_text())
    doc["wall_time_s"] = time.monotonic() - t0
    summary.write_text(json.dumps(doc, indent=2))
    from kickcatch_ros.magnetic.report import tour_table
    print("\n== kick-and-catch tour (measured by the tour client over DDS)")
    print(tour_table(doc["transitions"]))
    print(f"  plots: {', '.join(doc['plots'])}\n  summary: {summary}")
    print(f"  bag (rosbag2, MCAP): {bag}  -> kickcatch bag info {bag}")
    doc["bag"] = str(bag)
    print(f"  wall time {doc['wall_time_s']:.1f} s; {'all transitions succeeded' if doc['success'] else 'FAILED'}")
    ok = rc == 0 and doc["success"]
    if not getattr(args, "no_sphere", False):
        doc["sphere"] = run_sphere(out, env)
        ok = ok and doc["sphere"]["success"]
        summary.write_text(json.dumps(doc, indent=2))
    if args.json:
        print(json.dumps(doc))
    return 0 if ok else 1


def run_sphere(out: Path, env: dict[str, str], duration_s: float = 1.5,
               mismatch_deg: float = 12.0) -> dict:
    """The sphere part: extended setpoint control through the graph; prints its kick table."""
    from kickcatch_ros.ros.sphere_graph_run import run_graph
    from kickcatch_ros.sphere.control_experiments import RunSpec, control_table
    from kickcatch_ros.sphere.params import load_sphere

    print(f"\n== demo: sphere setpoint through plant_simulator (sphere, discrete model, "
          f"{mismatch_deg:g} deg kick-direction error) and sphere_controller (extended), lock-step",
          flush=True)
    table = str(control_table(load_sphere()))
    spec = RunSpec("extended", "extended", 0.05, mismatch_deg, duration_s, "discrete", table)
    r = run_graph(spec, env)
    r.pop("trace"), r.pop("sq_err")
    print(sphere_table(r["kicks"]))
    last = r["kicks"][-1]["phi_after_deg"] if r["kicks"] else float("nan")
    r["success"] = bool(r["kicks"]) and last <= spec.phi_min_deg and not r["rejected"]
    print(f"  {len(r['kicks'])} kicks, then at rest {last:.4f} deg from the reference "
          f"(Phi_min {spec.phi_min_deg:g} deg); graph wall time {r['wall_s']:.1f} s")
    (out / "sphere_setpoint.json").write_text(json.dumps(r, indent=2))
    return r


def sphere_table(kicks: list[dict]) -> str:
    """One line per kick: action, intensity, error before and after, widths (deg)."""
    lines = [" kick  action   u_K   Phi before  Phi after  Psi predicted  Psi achieved  (deg)"]
    for k in kicks:
        lines.append(f"{k['index']:5d}  {k['action']:6d}  {k['u_k']:.3f}  {k['phi_before_deg']:10.4f}"
                     f"  {k['phi_after_deg']:9.4f}  {k['psi_pred_deg']:13.4f}  "
                     f"{k['psi_achieved_deg']:12.4f}")
    return "\n".join(lines)


def run_open_loop(args: argparse.Namespace) -> int:
    from kickcatch_ros.magnetic.equilibria import report

    env = isolated_env()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary_file = out / "open_loop_kick.json"
    summary_file.unlink(missing_ok=True)
    params = share_dir(env) / "params"
    setup = "setup1"
    eq = report(setup)
    mode = "realtime" if args.realtime else "lockstep"
    # node file first: rclpy applies parameter sections in order of first appearance and
    # -p values join the '/**' section of the shared file, so -p overrides both files
    plant_args = ["--ros-args", "--params-file", str(params / "plant_simulator.yaml"),
                  "--params-file", str(params / "magnetic_actuator.yaml"),
                  "-p", f"clock_mode:={mode}", "-p", f"setup:={setup}"]
    cmd_args = ["--ros-args", "-p", f"coils:={len(eq.stable_m)}",
                "-p", f"summary_file:={summary_file}"]
    if args.kick_voltage is not None:
        cmd_args += ["-p", f"kick_voltage_v:={float(args.kick_voltage)}"]
    print(f"== demo: plant_simulator ({mode}, {setup}) and open_loop_kick as separate processes, "
          f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}")
    t0 = time.monotonic()
    with Graph(env) as graph:
        graph.start("plant_simulator", "plant_simulator", plant_args)
        commander = graph.start("open_loop_kick", "open_loop_kick", cmd_args)
        try:
            rc = graph.wait(commander, timeout=600)
        except LaunchError as exc:
            print(f"error: {exc}")
            return 1
    wall = time.monotonic() - t0
    if rc != 0 or not summary_file.is_file():
        print(f"error: open_loop_kick exited with {rc} and wrote no summary")
        return 1
    s = json.loads(summary_file.read_text())
    final = s["final_position_m"]
    nearest = min(eq.stable_m, key=lambda z: abs(z - final))
    landed = abs(final - nearest) < LANDING_TOLERANCE_M and final > 0.5e-3
    s.update({"setup": setup, "clock_mode": mode, "stable_equilibria_m": eq.stable_m,
              "nearest_equilibrium_m": nearest, "landed_in_upper_well": bool(landed),
              "wall_time_s": wall, "real_time_factor": s["t_end_s"] / wall})
    rows = [("kick voltage U_p", f"{s['kick_voltage_v']:.1f} V"),
            ("apex (measured)", f"{s['apex_m'] * 1e3:.3f} mm"),
            ("final position (measured)", f"{final * 1e3:.4f} mm"),
            ("final position (truth)", f"{s['final_truth_m'] * 1e3:.4f} mm"),
            ("stable equilibria", ", ".join(f"{z * 1e3:.3f} mm" for z in eq.stable_m)),
            ("landed in", f"{nearest * 1e3:.3f} mm well" if landed else "no upper well"),
            ("settle time (±20 µm band)", f"{s['settle_time_s'] * 1e3:.1f} ms"),
            ("max |coil current|", f"{s['max_abs_current_a'] * 1e3:.3f} mA (coils off)"),
            ("samples exchanged", f"{s['samples']} over {s['t_end_s']:.3f} s plant time"),
            ("lock-step loop", f"{s['samples'] / s['loop_wall_s']:.0f} samples/s, real-time factor "
                               f"{s['loop_real_time_factor']:.2f}"),
            ("wall time incl. start-up", f"{wall:.2f} s")]
    print("\n== open-loop kick summary")
    for k, v in rows:
        print(f"  {k:<30} {v}")
    (out / "summary.json").write_text(json.dumps(s, indent=2))
    print(f"  summary written to {out / 'summary.json'}")
    if args.json:
        print(json.dumps(s))
    return 0 if landed else 1
