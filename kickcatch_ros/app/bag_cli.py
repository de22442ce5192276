"""``kickcatch bag ...``: record, play, info, export, plot.

    kickcatch bag record -o out/run1 --use-sim-time [--topics T ...] [--max-bag-duration S]
    kickcatch bag play out/run1 [--rate R] [--clock HZ] [--remap /a:=/b] [--lockstep-topic T]
    kickcatch bag info out/run1 [--recover [--rebuild-metadata]] [--json]
    kickcatch bag export out/run1 --csv out/run1_csv [--topics T ...] [--json]
    kickcatch bag plot out/run1 [-o out/run1_plots] [--json]

``record`` and ``play`` replace this process with the node executable
(``recorder``, ``replayer``), as ``kickcatch run`` does; their last stdout
line is a JSON summary (per-topic counters). The other commands print a
report; with ``--json`` the last stdout line is one JSON object. A damaged
bag is an error naming the file and the problem, one stderr line
``kickcatch bag: error: ...``: exit 2 if metadata.yaml is not valid rosbag2
metadata (not UTF-8 YAML, a field of the wrong type), else exit 1;
``--recover`` reads what is readable instead (a corrupt metadata.yaml is
then ignored: topics and counts come from the MCAP splits).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from kickcatch_ros.cli_types import number


def _ros_args(params: dict, extra: list[str] = ()) -> list[str]:
    args = ["--ros-args"]
    for k, v in params.items():
        if v == "":
            continue  # rcl reads 'name:=' as no value; the node's default ('') applies
        if isinstance(v, bool):
            v = "true" if v else "false"
        args += ["-p", f"{k}:={v}"]
    return args + list(extra)


def _exec_node(name: str, args: list[str]) -> int:
    from kickcatch_ros.launch import LaunchError, executable
    from kickcatch_ros.rosenv import ensure_ros_env

    env = ensure_ros_env(dict(os.environ))
    try:
        exe = executable(name, env)
    except LaunchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    os.execve(str(exe), [str(exe), *args], env)
    return 1  # not reached


def cmd_record(a: argparse.Namespace) -> int:
    params = {"output": a.output or "", "topics": ",".join(a.topics or []),
              "exclude": ",".join(a.exclude or []), "use_sim_time": a.use_sim_time,
              "max_bag_size_bytes": a.max_bag_size, "max_bag_duration_s": a.max_bag_duration,
              "chunk_size_bytes": a.chunk_size, "compression": a.compression,
              "discovery_period_s": a.discovery_period, "max_duration_s": a.duration}
    return _exec_node("recorder", _ros_args(params, a.ros_args))


def cmd_play(a: argparse.Namespace) -> int:
    params = {"bag": os.path.abspath(a.bag), "rate": a.rate, "topics": ",".join(a.topics or []),
              "exclude": ",".join(a.exclude or []), "clock_hz": a.clock,
              "start_paused": a.start_paused, "lockstep_topic": a.lockstep_topic or "",
              "lockstep_timeout_s": a.lockstep_timeout,
              "wait_for_subscribers_s": a.wait_for_subscribers, "recover": a.recover}
    remaps = [x for r in a.remap or [] for x in ("-r", r)]
    return _exec_node("replayer", _ros_args(params, remaps + a.ros_args))


def _open(a: argparse.Namespace):
    from kickcatch_ros.bag import Bag

    return Bag(a.bag, recover=a.recover)


def _fail(exc: Exception) -> int:
    """Report ``exc`` in one line; exit 2 for an invalid metadata.yaml, else 1."""
    from kickcatch_ros.bag.reader import BagMetadataError

    print(f"kickcatch bag: error: {exc}", file=sys.stderr)
    return 2 if isinstance(exc, BagMetadataError) else 1


def cmd_info(a: argparse.Namespace) -> int:
    from kickcatch_ros.bag import BagError, rebuild
    from kickcatch_ros.bag.reader import format_info

    if a.rebuild_metadata and not a.recover:
        return _fail(ValueError("--rebuild-metadata needs --recover"))
    try:
        info = _open(a).info()
        if a.rebuild_metadata:
            info["rebuilt"] = rebuild(a.bag)
    except BagError as exc:
        return _fail(exc)
    print(format_info(info))
    if a.rebuild_metadata:
        r = info["rebuilt"]
        print(f"Rebuilt {r['bag']}/metadata.yaml: {r['message_count']} messages in "
              f"{len(r['files'])} files; recovered copies: "
              f"{[f['to'] for f in r['recovered_files']] or 'none needed'}; old metadata.yaml "
              f"kept as {r['old_metadata'] or '(none)'}")
    if a.json:
        print(json.dumps(info))
    return 0


def cmd_export(a: argparse.Namespace) -> int:
    from kickcatch_ros.bag import BagError
    from kickcatch_ros.bag.export import export_csv

    try:
        report = export_csv(_open(a), a.csv, a.topics)
    except BagError as exc:
        return _fail(exc)
    for topic, r in report.items():
        print(f"{topic}: {r['rows']} rows, {r['columns']} columns -> {r['file']}")
    if a.json:
        print(json.dumps({"bag": a.bag, "csv_dir": a.csv, "topics": report}))
    return 0


def cmd_plot(a: argparse.Namespace) -> int:
    from kickcatch_ros.bag import BagError
    from kickcatch_ros.bag.plot import plot_bag

    out = a.out or os.path.join(os.path.dirname(os.path.abspath(a.bag)),
                                os.path.basename(os.path.normpath(a.bag)) + "_plots")
    try:
        report = plot_bag(_open(a), out)
    except BagError as exc:
        return _fail(exc)
    for name, r in report.items():
        print(f"{name}: {r['status']} -> {', '.join(r['files'])}"
              + (f" ({r['message']})" if "message" in r else ""))
    if a.json:
        print(json.dumps({"bag": a.bag, "out": out, "figures": report}))
    return 0


def _reading(p: argparse.ArgumentParser, json_flag: bool = True) -> None:
    p.add_argument("bag", help="bag directory (or one .mcap file)")
    p.add_argument("--recover", action="store_true",
                   help="read what a damaged bag still holds (killed recorder, truncated file)")
    if json_flag:
        p.add_argument("--json", action="store_true", help="last line: one JSON object")


def add_subcommands(subparsers) -> None:
    """Add ``bag`` with its subcommands to a ``kickcatch`` sub-parser set.

    Numeric options take the ranges of the recorder's and replayer's parameters
    (kickcatch_ros.ros.recorder_node / replayer_node SPECS), checked here already.
    """
    bag = subparsers.add_parser("bag", help="record, play, inspect, export and plot rosbag2 bags",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = bag.add_subparsers(dest="bag_command", required=True)

    rec = sub.add_parser("record", help="record topics into a bag (the recorder node)")
    rec.add_argument("-o", "--output", help="bag directory to create (default rosbag2_<time>)")
    rec.add_argument("--topics", nargs="+", help="topics to record (default: all)")
    rec.add_argument("--exclude", nargs="+", help="topics never recorded")
    rec.add_argument("--use-sim-time", action="store_true",
                     help="stamp records with /clock (lock-step runs); nothing before it")
    rec.add_argument("--max-bag-size", type=number(0, 2**62, integer=True, unit="bytes"), default=0,
                     help="bytes per split (0 = no limit)")
    rec.add_argument("--max-bag-duration", type=number(0, 1e9, unit="s"), default=0.0,
                     help="s of record time per split (0 = no limit)")
    rec.add_argument("--chunk-size", type=number(512, 2**30, integer=True, unit="bytes"),
                     default=256 * 1024, help="MCAP chunk bytes")
    rec.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    rec.add_argument("--discovery-period", type=number(0.01, 60, unit="s"), default=0.1,
                     help="s between searches for new topics")
    rec.add_argument("--duration", type=number(0, 1e9, unit="s"), default=0.0,
                     help="s wall to record, then close, counted from the first message "
                          "written (the recorder is subscribed and a message came; with "
                          "--use-sim-time the first after /clock); messages that reach the "
                          "recorder later are not written (0 = until Ctrl-C / SIGTERM)")
    rec.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[], dest="ros_args",
                     help="more ROS arguments, last, e.g. --ros-args -p qos_depth:=5000")
    rec.set_defaults(func=cmd_record)

    play = sub.add_parser("play", help="publish a bag again (the replayer node)")
    play.add_argument("bag", help="bag directory")
    play.add_argument("--rate", type=number(1e-3, 1e3), default=1.0, help="rate factor")
    play.add_argument("--topics", nargs="+", help="topics to play (default: all)")
    play.add_argument("--exclude", nargs="+", help="topics not played")
    play.add_argument("--clock", type=number(0, 1e4, unit="Hz"), default=0.0, metavar="HZ",
                      help="publish /clock from bag time at HZ (like ros2 bag play --clock)")
    play.add_argument("--remap", action="append", metavar="FROM:=TO", help="rename a topic")
    play.add_argument("--start-paused", action="store_true",
                      help="wait for ~/set_paused false (std_srvs/SetBool)")
    play.add_argument("--lockstep-topic", help="lock-step replay: wait for this answer topic "
                      "stamped with each sample's time (e.g. magnetic/cmd/coil_voltage)")
    play.add_argument("--lockstep-timeout", type=number(1e-3, 600, unit="s"), default=0.5,
                      help="s per answer")
    play.add_argument("--wait-for-subscribers", type=number(0, 600, unit="s"), default=2.0,
                      help="s to wait for subscribers before playing")
    play.add_argument("--recover", action="store_true", help="play a damaged bag's readable part")
    play.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[], dest="ros_args",
                      help="more ROS arguments, last, e.g. --ros-args -p qos_depth:=100")
    play.set_defaults(func=cmd_play)

    info = sub.add_parser("info", help="topics, types, counts, duration, splits")
    _reading(info)
    info.add_argument("--rebuild-metadata", action="store_true",
                      help="with --recover: write complete copies of damaged splits and a new "
                           "metadata.yaml")
    info.set_defaults(func=cmd_info)

    exp = sub.add_parser("export", help="one CSV per topic with flattened fields")
    _reading(exp)
    exp.add_argument("--csv", required=True, metavar="DIR", help="output directory")
    exp.add_argument("--topics", nargs="+", help="topics to export (default: all)")
    exp.set_defaults(func=cmd_export)

    plot = sub.add_parser("plot", help="paper-style figures (PDF and PNG)")
    _reading(plot)
    plot.add_argument("-o", "--out", help="output directory (default <bag>_plots)")
    plot.set_defaults(func=cmd_plot)
