"""hctrl convert: a Lanelet2 map, or every map of a folder, into SUMO networks."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hctrl_sumo.cli.args import add_command, json_arg, one_line, print_json


def _cmd_convert(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hctrl_sumo.errors import MapError
    from hctrl_sumo.fileio import check_folder
    from hctrl_sumo.maps.convert import convert_folder, convert_map

    check_folder(args.out)  # before the first map: an --out that cannot be written is said at once
    if Path(args.map).is_dir():
        return _convert_folder(convert_folder(args.map, args.out), args.json)
    report = convert_map(args.map, args.out)
    if args.json:
        print_json(report.to_json())
    else:
        r = report.to_json()
        sys.stdout.write(
            f"{report.net}: {r['lanelets_mapped']}/{r['lanelets']} lanelets mapped, "
            f"{r['successors_connected']}/{r['routing_successors']} successors connected, "
            f"max centreline deviation {r['max_centerline_deviation_m']:.3f} m\n"
        )
    if report.problems:
        raise MapError(f"{args.map}: converted into {report.net}, but {'; '.join(report.problems)}")
    return 0


_CONVERT_COLUMNS = ("map", "lanelets", "mapped", "successors", "connected", "deviation", "seconds", "status")


def _convert_folder(results: Any, as_json: bool) -> int:
    """Print a row (or a JSON object) per map as it is converted; a MapError naming the failed ones at the end."""
    from hctrl_sumo.errors import MapError

    failed = []
    if not as_json:
        sys.stdout.write(("{:40s} {:>8s} {:>6s} {:>10s} {:>9s} {:>9s} {:>7s}  {}\n").format(*_CONVERT_COLUMNS))
    for osm, result in results:
        if isinstance(result, MapError):
            failed.append(osm.name)
            row = {"map": str(osm), "status": "failed", "error": one_line(result)}
            cells = [osm.name, "-", "-", "-", "-", "-", "-", f"failed: {one_line(result)}"]
        else:
            r = result.to_json()
            row = {**r, "status": "failed" if result.problems else "ok"}
            if result.problems:
                failed.append(osm.name)
            cells = [osm.name, r["lanelets"], r["lanelets_mapped"], r["routing_successors"], r["successors_connected"],
                     f"{r['max_centerline_deviation_m']:.3f}", f"{r['seconds']:.2f}",
                     "failed: " + "; ".join(result.problems) if result.problems else "ok"]
        if as_json:
            print_json(row)
        else:
            sys.stdout.write("{:40s} {:>8} {:>6} {:>10} {:>9} {:>9} {:>7}  {}\n".format(*cells))
        sys.stdout.flush()
    if failed:
        raise MapError(f"{len(failed)} map(s) failed to convert: {', '.join(failed)}")
    return 0


def register(sub: Any) -> None:
    """Add the command to the ``hctrl`` parser's sub-commands."""
    p = add_command(sub, "convert", "Convert a Lanelet2 map, or every map of a folder, into SUMO networks in the map's x/y.",
             "hctrl convert maps/hctrl_roundabout.osm --out nets/")
    p.add_argument("map", help="Lanelet2 .osm map (INTERACTION conventions), or a folder: each of its .osm maps")
    p.add_argument("--out", required=True, help="output folder for <stem>.net.xml, plain XML and <stem>.lanes.json")
    json_arg(p, "the conversion report as one JSON object (a folder: one per map, one a line)")
    p.set_defaults(func=_cmd_convert)
