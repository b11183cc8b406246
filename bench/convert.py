"""Conversion speed: the whole Lanelet2 -> SUMO conversion of each map beside netconvert's own time on the same
plain XML (the conversion's ``.nod/.edg/.con.xml``, measured in the same run), and their ratio.

    python bench/convert.py [--dataset-dir D] [--repeat 5] [--json] [MAP.osm ...]

Without maps: the bundled maps and every ``.osm`` of ``D/maps`` (``D`` defaults to ``HCTRL_INTERACTION_DIR``).
Times are medians over ``--repeat`` runs. The last line printed is one JSON object: ``maps``, a list of
``{map, lanelets, convert_s, netconvert_s, ratio_convert_vs_netconvert}``, and the totals ``convert_s``,
``netconvert_s``, ``ratio_convert_vs_netconvert``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from hctrl_sumo.fileio import json_text
from hctrl_sumo.maps.convert import convert_map
from hctrl_sumo.maps.sumo_plain import run_netconvert
from hctrl_sumo.paths import MAPS_DIR


def _maps(args: argparse.Namespace) -> list[Path]:
    if args.maps:
        return [Path(m) for m in args.maps]
    found = sorted(MAPS_DIR.glob("*.osm"))
    dataset = args.dataset_dir or os.environ.get("HCTRL_INTERACTION_DIR")
    if dataset and (Path(dataset) / "maps").is_dir():
        found += sorted(p for p in (Path(dataset) / "maps").glob("*.osm") if p.is_file())
    return found


def bench_map(osm: Path, repeat: int) -> dict:
    """Median wall times of converting ``osm`` and of netconvert alone on the plain XML it writes.

    :param osm: the map.
    :param repeat: runs of each.
    """
    convert, plain = [], []
    with tempfile.TemporaryDirectory() as d:
        for k in range(repeat):
            out = Path(d) / f"run{k}"
            t0 = time.perf_counter()
            report = convert_map(osm, out)
            convert.append(time.perf_counter() - t0)
            stem = Path(report.net).name[: -len(".net.xml")]
            nod, edg, con = (out / f"{stem}.{kind}.xml" for kind in ("nod", "edg", "con"))
            t0 = time.perf_counter()
            ok, messages = run_netconvert(nod, edg, con, Path(d) / f"again{k}.net.xml")
            plain.append(time.perf_counter() - t0)
            if not ok:
                raise RuntimeError(f"{osm}: netconvert failed on the plain XML again: {messages[-200:]}")
    c, n = statistics.median(convert), statistics.median(plain)
    return {"map": osm.name, "lanelets": report.lanelets, "convert_s": round(c, 3), "netconvert_s": round(n, 3),
            "ratio_convert_vs_netconvert": round(c / n, 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="*", help="maps to time (default: bundled ones and those of the dataset)")
    ap.add_argument("--dataset-dir", help="INTERACTION dataset folder (its maps/ are timed too)")
    ap.add_argument("--repeat", type=int, default=5, help="runs of each; medians are reported (default 5)")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    rows = [bench_map(osm, args.repeat) for osm in _maps(args)]
    total_c = sum(r["convert_s"] for r in rows)
    total_n = sum(r["netconvert_s"] for r in rows)
    if not args.json:
        for r in rows:
            sys.stdout.write(f"{r['map']}: convert {r['convert_s']} s, netconvert {r['netconvert_s']} s "
                             f"(x{r['ratio_convert_vs_netconvert']})\n")
    sys.stdout.write(json_text({"maps": rows, "repeat": args.repeat, "convert_s": round(total_c, 3),
                                 "netconvert_s": round(total_n, 3),
                                 "ratio_convert_vs_netconvert": round(total_c / total_n, 3)}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
