"""argparse helpers of the ``kickcatch`` command line shared by the actuators' commands."""
from __future__ import annotations

import argparse


def command_group(subparsers, name: str, dest: str, **parser_kwargs):
    """The sub-parser set of command ``name`` in ``subparsers``, made on first use.

    Several actuators add subcommands under one command (``kickcatch experiment ...``):
    the first call creates ``name`` with ``parser_kwargs`` (help, description, ...) and
    its sub-parser set (``dest``, required); later calls return that set unchanged.
    """
    parser = subparsers.choices.get(name)
    if parser is None:
        parser = subparsers.add_parser(name, **parser_kwargs)
        return parser.add_subparsers(dest=dest, required=True)
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
