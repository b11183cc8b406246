"""SUMO plain XML (.nod.xml, .edg.xml, .con.xml) from a topology, and netconvert of the eclipse-sumo package."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from hctrl_sumo.errors import MapError
from hctrl_sumo.fileio import atomic_write_text
from hctrl_sumo.maps.curve_speed import curve_speed
from hctrl_sumo.maps.sumo_topology import Topology

#: netconvert options: keep the map's x/y (no offset, no projection), build exactly the given connections
#: and shapes (no joined junctions, no guessed turnarounds, ramps or traffic lights, no geometry simplification).
NETCONVERT_OPTIONS = (
    "--offset.disable-normalization", "true",
    "--no-turnarounds", "true",
    "--junctions.join", "false",
    "--geometry.remove", "false",
    "--edges.join", "false",
    "--ramps.guess", "false",
    "--tls.guess", "false",
    "--roundabouts.guess", "false",
    "--junctions.corner-detail", "5",
    "--junctions.limit-turn-speed", "-1",
    "--rectangular-lane-cut", "false",
    "--check-lane-foes.all", "true",
    "--default.junctions.radius", "0",
    "--junctions.small-radius", "0",
)


def _shape(points: np.ndarray) -> str:
    return quoteattr(" ".join(f"{x:.3f},{y:.3f}" for x, y in points))


def write_plain(topo: Topology, folder: Path, stem: str) -> tuple[Path, Path, Path]:
    """Write ``stem.nod.xml``, ``stem.edg.xml`` and ``stem.con.xml`` into ``folder``.

    :returns: the three paths.
    """
    nod, edg, con = (folder / f"{stem}.{kind}.xml" for kind in ("nod", "edg", "con"))
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<nodes>"]
    for node in topo.nodes.values():
        kind = topo.stops.node_types.get(node.id, "priority") if node.incoming and node.outgoing else "dead_end"
        lines.append(
            f'    <node id="{node.id}" x="{node.x:.3f}" y="{node.y:.3f}" type="{kind}" shape={_shape(node.shape())}/>'
        )
    lines.append("</nodes>")
    atomic_write_text(nod, "\n".join(lines) + "\n")

    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<edges>"]
    for e in topo.edges.values():
        middle = e.lanes[len(e.lanes) // 2].centerline
        lines.append(
            f'    <edge id={quoteattr(e.id)} from="{e.from_node}" to="{e.to_node}" priority="{e.priority}" '
            f'numLanes="{len(e.lanes)}" speed="{e.speed:.3f}" spreadType="center" shape={_shape(middle)}>'
        )
        for p in e.lanes:
            allow = "" if topo.lanelets[p.lanelet].vehicles else ' allow="pedestrian bicycle"'
            speed = curve_speed(np.round(p.centerline, 3), topo.lanelets[p.lanelet].speed)  # the shape as written
            lane = (f'        <lane index="{p.lane}" width="{p.width:.3f}" speed="{speed:.3f}"{allow} '
                    f'shape={_shape(p.centerline)}')
            offset = topo.stops.stop_offsets.get((e.id, p.lane))
            if offset is None:
                lines.append(lane + "/>")
            else:  # where the lane's vehicles stop: its stop line, this far before the lane's end
                lines.extend((lane + ">", f'            <stopOffset value="{offset:.3f}"/>', "        </lane>"))
        lines.append("    </edge>")
    lines.append("</edges>")
    atomic_write_text(edg, "\n".join(lines) + "\n")

    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<connections>"]
    for c in topo.connections:
        # A way from one lane straight into the next (a plain node) has no shape of its own: netconvert's is a point.
        shape = f" shape={_shape(c.shape)}" if len(c.shape) >= 2 else ""
        seen = topo.stops.visibility(c.from_edge, c.from_lane)
        shape += f' visibility="{seen:.3f}"' if seen is not None else ""
        speed = curve_speed(np.round(c.shape, 3), min(topo.lanelets[lid].speed for lid in c.lanelets))
        lines.append(
            f"    <connection from={quoteattr(c.from_edge)} to={quoteattr(c.to_edge)} fromLane=\"{c.from_lane}\" "
            f'toLane="{c.to_lane}" speed="{speed:.3f}"{shape}/>'
        )
    written = set()
    for a, b in topo.prohibitions:
        key = (f"{a.from_edge}->{a.to_edge}", f"{b.from_edge}->{b.to_edge}")
        if key not in written:
            written.add(key)
            lines.append(f"    <prohibition prohibitor={quoteattr(key[0])} prohibited={quoteattr(key[1])}/>")
    lines.append("</connections>")
    atomic_write_text(con, "\n".join(lines) + "\n")
    return nod, edg, con


def netconvert_binary() -> str:
    """The netconvert of the eclipse-sumo package (``sumo.SUMO_HOME/bin``), else the one on ``PATH``.

    :raises MapError: when none is installed.
    """
    try:
        import sumo  # the eclipse-sumo wheel

        candidate = Path(sumo.SUMO_HOME) / "bin" / "netconvert"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    except ImportError:
        pass
    found = shutil.which("netconvert")
    if found is None:
        raise MapError("netconvert not found: install the eclipse-sumo package")
    return found


def run_netconvert(nod: Path, edg: Path, con: Path, net: Path, timeout_s: float = 300.0) -> tuple[bool, str]:
    """Build ``net`` from the plain files with netconvert.

    :returns: (success, netconvert's messages).
    """
    cmd = [
        netconvert_binary(),
        "--node-files", str(nod),
        "--edge-files", str(edg),
        "--connection-files", str(con),
        "--output-file", str(net),
        *NETCONVERT_OPTIONS,
    ]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        return False, f"Error: netconvert did not finish within {timeout_s:.0f} s"
    messages = (proc.stdout + proc.stderr).strip()
    return proc.returncode == 0 and net.is_file(), messages
