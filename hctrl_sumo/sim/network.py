"""Converted SUMO networks, cached so that an episode or a test does not re-run netconvert.

:func:`network_for` converts a Lanelet2 map with :func:`hctrl_sumo.maps.convert.convert_map` once and keeps the
result under a cache folder keyed by the map's bytes and the converter's source, so that editing either one
gives a fresh conversion. The cache folder is ``$HCTRL_CACHE_DIR/networks`` (default
``~/.cache/hctrl-sumo/networks``); each entry is written atomically (staged, then moved in).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

from hctrl_sumo.errors import MapError
from hctrl_sumo.fileio import atomic_write_json, check_input


@dataclass(frozen=True)
class NetworkFiles:
    """A converted map: the SUMO network and the lanelet id -> SUMO lane ids index.

    :param net: the ``.net.xml``. :param lanes: the ``.lanes.json``. :param osm: the map it came from.
    """

    net: Path
    lanes: Path
    osm: Path

    def lanelet_lanes(self) -> dict[int, list[str]]:
        """The lanelet id -> SUMO lane ids mapping."""
        with self.lanes.open(encoding="utf-8") as fh:
            return {int(k): list(v) for k, v in json.load(fh).items()}

    def extent(self) -> tuple[float, float, float, float]:
        """The bounding box (xmin, ymin, xmax, ymax) of the network's roads in the map's x/y, m: SUMO's
        ``convBoundary`` less its ``netOffset``, read from the ``<location>`` element near the file's top."""
        with self.net.open(encoding="utf-8") as fh:
            for line in fh:
                if "<location" in line:
                    attrs = dict(re.findall(r'(\w+)="([^"]*)"', line))
                    try:
                        dx, dy = (float(v) for v in attrs["netOffset"].split(","))
                        x0, y0, x1, y1 = (float(v) for v in attrs["convBoundary"].split(","))
                    except (KeyError, ValueError):
                        break
                    return x0 - dx, y0 - dy, x1 - dx, y1 - dy
        raise MapError(f"{self.net}: no <location> element with netOffset and convBoundary")


def cache_root() -> Path:
    """The folder holding cached networks."""
    base = os.environ.get("HCTRL_CACHE_DIR")
    root = Path(base) if base else Path.home() / ".cache" / "hctrl-sumo"
    return root / "networks"


@lru_cache(maxsize=1)
def _converter_digest() -> str:
    import hctrl_sumo.maps as maps_pkg

    h = hashlib.sha256()
    for src in sorted(Path(maps_pkg.__file__).parent.glob("*.py")):
        h.update(src.name.encode())
        h.update(src.read_bytes())
    return h.hexdigest()


def network_key(osm_path: str | os.PathLike[str]) -> str:
    """The cache key of a map: a digest of its bytes and of the converter's source files."""
    p = check_input(osm_path, MapError, "map file")
    h = hashlib.sha256(p.read_bytes())
    h.update(_converter_digest().encode())
    return h.hexdigest()[:20]


def network_for(osm_path: str | os.PathLike[str]) -> NetworkFiles:
    """The SUMO network of a Lanelet2 map, converted on first use and cached with its conversion report
    (``<stem>.report.json``).

    :param osm_path: the Lanelet2 ``.osm`` map.
    :raises MapError: the map is missing or cannot be converted, or its conversion misses one of the converter's
        guarantees (:attr:`~hctrl_sumo.maps.convert.ConversionReport.problems`: the map and the first one named).
    """
    from hctrl_sumo.maps.convert import ConversionReport, convert_map

    osm = Path(osm_path)
    stem = osm.stem.lstrip(".") or "map"
    folder = cache_root() / f"{stem}-{network_key(osm)}"
    files = NetworkFiles(folder / f"{stem}.net.xml", folder / f"{stem}.lanes.json", osm)
    saved = folder / f"{stem}.report.json"
    report = None
    if files.net.is_file() and files.lanes.is_file() and saved.is_file():
        try:
            data = json.loads(saved.read_text(encoding="utf-8"))
            report = ConversionReport(**{**data, "structure_warnings": tuple(data["structure_warnings"])})
        except (ValueError, TypeError, KeyError):  # unreadable: converted again
            report = None
    if report is None:
        report = convert_map(osm, folder)
        atomic_write_json(saved, asdict(report))
        files = NetworkFiles(Path(report.net), Path(report.lanes), osm)
    problems = report.problems
    if problems:
        more = f" (and {len(problems) - 1} more; `hctrl convert {osm}` lists them)" if len(problems) > 1 else ""
        raise MapError(f"{osm}: its SUMO network misses a guarantee of the conversion: {problems[0]}{more}")
    return files
