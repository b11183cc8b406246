"""The ``hctrl`` command. Thin: it parses arguments and calls the stages.

Each sub-command is one ``_cmd_*`` function registered in :func:`build_parser`. A user's mistake
(:class:`~hctrl_sumo.errors.HctrlError`) becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from hctrl_sumo.errors import HctrlError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, as for every other user error
        self.exit(2, f"{self.prog}: error: {message}\n")


def _print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")


def _cmd_convert(args: argparse.Namespace) -> int:
    from hctrl_sumo.maps.convert import convert_map

    report = convert_map(args.map, args.out)
    if args.json:
        _print_json(report.to_json())
    else:
        r = report.to_json()
        sys.stdout.write(
            f"{report.net}: {r['lanelets_mapped']}/{r['lanelets']} lanelets mapped, "
            f"{r['successors_connected']}/{r['routing_successors']} successors connected, "
            f"max centreline deviation {r['max_centerline_deviation_m']:.3f} m\n"
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hctrl", description="Safe hierarchical behaviour planning in recorded traffic, on SUMO.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    # One block per sub-command: p = sub.add_parser(...); arguments; p.set_defaults(func=_cmd_name).
    p = sub.add_parser("convert", help="convert a Lanelet2 map into a SUMO network")
    p.add_argument("map", help="Lanelet2 .osm map (INTERACTION conventions)")
    p.add_argument("--out", required=True, help="output folder for <stem>.net.xml, plain XML and <stem>.lanes.json")
    p.add_argument("--json", action="store_true", help="print the conversion report as one JSON object")
    p.set_defaults(func=_cmd_convert)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HctrlError as exc:
        sys.stderr.write(f"hctrl: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("hctrl: interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
