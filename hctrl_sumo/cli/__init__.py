"""The ``hctrl`` command. Thin: it parses arguments and calls the stages.

One module per sub-command (``hctrl_sumo/cli/<command>.py``), each with its entry function and a ``register`` that adds
its parser; :mod:`hctrl_sumo.cli.args` holds the parser class and the option value types they share. A user's mistake
(:class:`~hctrl_sumo.errors.HctrlError`) becomes one line on stderr and exit status 2.

May import every stage; nothing imports it (the console script ``hctrl`` calls :func:`main`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hctrl_sumo.cli import benchmark, convert, demo, evaluate, plot, render, replay, scenarios, sweep, train
from hctrl_sumo.cli.args import Parser, one_line
from hctrl_sumo.errors import EnvironmentCrash, HctrlError, SimulatorFault

COMMANDS = (convert, train, evaluate, sweep, benchmark, demo, replay, scenarios, plot, render)
"""The sub-command modules, in the order ``hctrl --help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    from hctrl_sumo import __version__

    parser = Parser(prog="hctrl", description="Safe hierarchical behaviour planning in recorded traffic, on SUMO."
                     "\n\nexample:\n  hctrl demo --episodes 20 --out demo",
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"hctrl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HctrlError as exc:
        sys.stderr.write(f"hctrl: error: {one_line(exc)}\n")
        return 2
    except EnvironmentCrash as exc:  # a bug inside an environment's process: its cause, not its traceback
        sys.stderr.write(f"hctrl: internal error: {one_line(exc)}\n")
        return 1
    except SimulatorFault as exc:  # SUMO refused valid input: a defect, said in one line with SUMO's own words
        sys.stderr.write(f"hctrl: simulator error: {one_line(exc)}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("hctrl: interrupted\n")
        return 130
