"""The ``kickcatch`` command line.

    kickcatch run <exe> [--ros-args ...]     start a node as ros2run would
    kickcatch equilibria --setup N [--json]  equilibria of F_pm(z) - m g
    kickcatch plan-library --setup ... --out FILE   all transitions of a setup, planned once
    kickcatch launch magnetic|sphere [--lockstep|--hardware]   a node graph, a process per node
    kickcatch view [magnetic|sphere] [--port N] [--host H] [--print-layout]   live in Foxglove
    kickcatch demo                           the main job (see README)
    kickcatch env                            shell lines for ros2cli: eval "$(kickcatch env)"
    kickcatch experiment kick-sweep|kick-mismatch|sigma-sweep [--json]   Figs. 7-10
    kickcatch sphere pull-in|kick|optimise-pulses|offsets|width-curve|primitives [--json]
    kickcatch bag record|play|info|export|plot   rosbag2 (MCAP) bags
    kickcatch reproduce [--out DIR] [--quick] [--only NAME ...] [--json]   claims vs this model

With ``--json`` a command's last stdout line is one JSON object.
Heavy modules are imported inside each command so ``--help`` stays fast.
"""
from __future__ import annotations

import argparse
import os
import sys


def cmd_run(args: argparse.Namespace) -> int:
    from kickcatch_ros.launch import LaunchError, executable
    from kickcatch_ros.rosenv import ensure_ros_env

    env = ensure_ros_env(dict(os.environ))
    try:
        exe = executable(args.executable, env)
    except LaunchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    os.execve(str(exe), [str(exe), *args.args], env)
    return 1  # not reached


def cmd_launch(args: argparse.Namespace) -> int:
    from kickcatch_ros.launch import Graph, LaunchError, run_until_signal, start_graph
    from kickcatch_ros.rosenv import isolated_env

    env = isolated_env(keep_domain=args.keep_domain)
    print(f"[launch] graph '{args.graph}' ({'lockstep' if args.lockstep else 'realtime'}), "
          f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}",
          flush=True)
    if args.hardware:
        print(f"[launch] --hardware: no plant_simulator; the rig's driver takes its place "
              f"(it must offer the contract of msg_schemas/README.md on ROS_DOMAIN_ID="
              f"{env['ROS_DOMAIN_ID']})", flush=True)
    graph = Graph(env)
    try:
        start_graph(graph, args.graph, args.lockstep, args.params or (), args.param or (),
                    hardware=args.hardware)
    except LaunchError as exc:
        graph.stop()
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return run_until_signal(graph)


def cmd_view(args: argparse.Namespace) -> int:
    import signal
    import threading

    from kickcatch_ros.rosenv import ensure_ros_env

    if args.print_layout:
        if args.graph is None:
            print("kickcatch view: error: --print-layout needs a graph: magnetic or sphere",
                  file=sys.stderr)
            return 2
        from kickcatch_ros.ros.view_node import layout_path
        print(layout_path(args.graph))
        return 0
    stop = threading.Event()  # SIGINT/SIGTERM: stop between two spins, exit 0 (also mid-import)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    ensure_ros_env()  # this process joins ROS_DOMAIN_ID of the environment: no domain claimed
    from kickcatch_ros.ros.view_node import run

    return run(args.graph, args.host, args.port, stop)


def cmd_env(args: argparse.Namespace) -> int:
    from kickcatch_ros.bootstrap import prefix, setup_script

    print(setup_script(prefix()), end="")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from kickcatch_ros.app.demo import run_demo

    return run_demo(args)


def build_parser() -> argparse.ArgumentParser:
    from kickcatch_ros import actuators
    from kickcatch_ros.cli_types import PIEZO_U_MAX_V, Parser, number

    # Parser: a usage error is one stderr line, exit 2; sub-parsers inherit the class.
    parser = Parser(prog="kickcatch", description=__doc__,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a node executable of kickcatch_ros (like ros2 run)")
    run.add_argument("executable")
    run.add_argument("args", nargs=argparse.REMAINDER, help="passed on, e.g. --ros-args -p x:=1")
    run.set_defaults(func=cmd_run)

    launch = sub.add_parser("launch", help="start a node graph, each node in its own process")
    launch.add_argument("graph", choices=actuators.names())
    mode = launch.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="sim time, the plant publishes /clock")
    mode.add_argument("--realtime", action="store_true", help="wall clock (default)")
    mode.add_argument("--hardware", action="store_true",
                      help="real time without plant_simulator: a rig driver speaking the "
                           "contract (msg_schemas/README.md) takes its place")
    launch.add_argument("--params", action="append", metavar="FILE",
                        help="extra ROS 2 parameter file for every node (repeatable)")
    launch.add_argument("-p", "--param", action="append", metavar="NAME:=VALUE",
                        help="parameter override for every node (repeatable)")
    launch.add_argument("--keep-domain", action="store_true",
                        help="use ROS_DOMAIN_ID from the environment instead of a fresh one")
    launch.set_defaults(func=cmd_launch)

    view = sub.add_parser("view", help="bridge the running graph's topics to Foxglove "
                          "(Foxglove WebSocket protocol; joins ROS_DOMAIN_ID)")
    view.add_argument("graph", nargs="?", choices=actuators.names(),
                      help="the graph whose Foxglove layout to name (every topic is bridged)")
    view.add_argument("--host", default="127.0.0.1",
                      help="address to listen on (default: 127.0.0.1, this machine only)")
    view.add_argument("--port", type=number(0, 65535, integer=True), default=8765,
                      help="TCP port (default: 8765; 0 = any free port, printed at start)")
    view.add_argument("--print-layout", action="store_true",
                      help="print the path of the graph's Foxglove layout (JSON) and exit")
    view.set_defaults(func=cmd_view)

    env = sub.add_parser("env", help="print the shell lines ROS tools need for this venv "
                         "(eval \"$(kickcatch env)\", or source .venv/setup.bash)")
    env.set_defaults(func=cmd_env)

    demo = sub.add_parser("demo", help="the main job: plant and commander as separate processes")
    demo.add_argument("--open-loop", action="store_true",
                      help="plant and open_loop_kick only: one kick with the coils off")
    demo.add_argument("--kick-voltage", type=number(0, PIEZO_U_MAX_V, unit="V"), default=None,
                      help=f"piezo peak voltage U_p for moves from rest, 0..{PIEZO_U_MAX_V:g} V "
                           "(default: as planned)")
    demo.add_argument("--quiet", action="store_true", help="do not echo the nodes' logs")
    demo.add_argument("--no-sphere", action="store_true",
                      help="skip the sphere setpoint run after the tour")
    demo.add_argument("--realtime", action="store_true", help="wall-clock mode instead of lockstep")
    demo.add_argument("--out", default="out/demo", help="directory for the summary JSON")
    demo.add_argument("--json", action="store_true", help="last line: one JSON object")
    demo.set_defaults(func=cmd_demo)
    from kickcatch_ros.app.bag_cli import add_subcommands as add_bag
    add_bag(sub)
    # each actuator's commands (equilibria, plan-library, experiment ..., sphere ...)
    from kickcatch_ros.actuators import ACTUATORS, load
    for actuator in ACTUATORS.values():
        load(actuator.cli)(sub)
    from kickcatch_ros.app.reproduce import add_subcommand as add_reproduce
    add_reproduce(sub, parser)      # it checks its commands against this parser
    return parser


def _own_parser(parser: argparse.ArgumentParser, argv: list[str]):
    """The ``own_main(argv)`` of the command ``argv[0]`` if it parses its own options
    (``plan-library``: options and --help included), else None."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    command = sub.choices.get(argv[0]) if argv else None
    return None if command is None else command.get_default("own_main")


def main(argv: list[str] | None = None) -> int:
    from kickcatch_ros.settings import SettingsError

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = build_parser()
        own_main = _own_parser(parser, argv)
        if own_main is not None:        # its own parser, options and --help included
            return own_main(argv[1:])
        args = parser.parse_args(argv)
        return args.func(args)
    except SettingsError as exc:        # a bad option value deep in a command: one line
        print(f"kickcatch {argv[0] if argv else ''}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
