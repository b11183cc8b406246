"""Exit holds in a real SUMO: a vehicle that crawled out of the recorded area is held where its route really ends,
on every kind of edge, and a refusal by SUMO reaches the command as one line."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import sumolib
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hctrl_sumo.dataset.tracks import FRAME_S
from hctrl_sumo.dataset.writer import tracks_from_rows
from hctrl_sumo.sim.matching import LaneIndex, match_recording
from hctrl_sumo.sim.reactive import ReactiveTraffic
from hctrl_sumo.sim.replay import vehicle_id
from hctrl_sumo.sim.session import SumoSession

LENGTH_M = 4.5

# Three edges in a row: E1 has two lanes drawn apart, so that its lanes differ in length once each has its own.
NODES = '<nodes><node id="n0" x="0" y="0"/><node id="n1" x="40" y="0"/><node id="n2" x="70" y="30"/>' \
        '<node id="n3" x="110" y="30"/></nodes>'
EDGES = """<edges>
  <edge id="E0" from="n0" to="n1" numLanes="1" speed="10"/>
  <edge id="E1" from="n1" to="n2" numLanes="2" speed="10" shape="40,0 52,2 62,10 68,20 70,30">
    <lane index="1" shape="40,3.2 50,6 58,13 64,22 66.8,30"/>
  </edge>
  <edge id="E2" from="n2" to="n3" numLanes="2" speed="10"/>
</edges>"""
ROUTES = [("E0",), ("E1",), ("E2",), ("E0", "E1"), ("E1", "E2")]


@pytest.fixture(scope="module")
def net_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The network, each lane with the length of its own shape, as SUMO measures positions along it (netconvert
    gives the lanes of an edge one length; a converted map's lanes need not share one)."""
    d = tmp_path_factory.mktemp("holds")
    (d / "n.nod.xml").write_text(NODES)
    (d / "n.edg.xml").write_text(EDGES)
    out = d / "n.net.xml"
    subprocess.run([sumolib.checkBinary("netconvert"), "-n", str(d / "n.nod.xml"), "-e", str(d / "n.edg.xml"),
                    "-o", str(out), "--no-turnarounds", "true", "--offset.disable-normalization", "true"],
                   check=True, capture_output=True)
    text = out.read_text()

    def own_length(m: re.Match[str]) -> str:
        pts = np.array([[float(v) for v in p.split(",")] for p in m.group(3).split()])
        return f'{m.group(1)}length="{np.hypot(*np.diff(pts, axis=0).T).sum():.2f}"{m.group(2)}shape="{m.group(3)}"'

    out.write_text(re.sub(r'(<lane id="E[^"]*"[^>]*?)length="[^"]*"([^>]*?)shape="([^"]*)"', own_length, text))
    lengths = {ln.getID(): ln.getLength() for e in sumolib.net.readNet(str(out)).getEdges() for ln in e.getLanes()}
    assert lengths["E1_0"] != lengths["E1_1"]
    return out


def _along(shape: np.ndarray, s: float) -> tuple[np.ndarray, float]:
    """The point ``s`` metres along a polyline (extended past its last point) and the heading there."""
    seg = np.diff(shape, axis=0)
    lens = np.hypot(seg[:, 0], seg[:, 1])
    k = min(int(np.searchsorted(np.cumsum(lens), s)), len(lens) - 1)
    u = seg[k] / lens[k]
    return shape[k] + u * (s - (np.cumsum(lens)[k] - lens[k])), float(np.arctan2(u[1], u[0]))


def _crawl_out(net: sumolib.net.Net, route: tuple[str, ...], lane: int, start_m: float, past_end_m: float,
               speed: float):
    """Track 1 crawls at ``speed`` along lane ``lane`` of ``route`` from ``start_m`` on its first edge to
    ``past_end_m`` beyond its last lane's end (into the node, where the recorded area ends); track 2, far off the
    network, keeps the recording going 20 s longer."""
    shape = np.concatenate([np.array(net.getEdge(e).getLanes()[min(lane, len(net.getEdge(e).getLanes()) - 1)]
                                     .getShape()) for e in route])
    total = float(np.hypot(*np.diff(shape, axis=0).T).sum())
    s = np.arange(start_m, total + past_end_m, speed * FRAME_S)
    rows = []
    for k, sk in enumerate(s):
        front, psi = _along(shape, sk)
        c = front - 0.5 * LENGTH_M * np.array([np.cos(psi), np.sin(psi)])
        rows.append((1, 1 + k, c[0], c[1], speed * np.cos(psi), speed * np.sin(psi), psi))
    rows += [(2, f, 500.0, 500.0, 0.0, 0.0, 0.0) for f in range(1, len(s) + 200)]
    a = np.array(rows)
    n = a.shape[0]
    return tracks_from_rows("crawl.csv", a[:, 0], a[:, 1], np.full(n, "car"), a[:, 2], a[:, 3], a[:, 4], a[:, 5],
                            a[:, 6], np.full(n, LENGTH_M), np.full(n, 1.8))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(route=st.sampled_from(ROUTES), lane=st.integers(0, 1), start=st.floats(0.0, 6.0),
       past_end=st.floats(-0.3, 1.5), speed=st.floats(0.4, 2.8))
def test_a_vehicle_that_crawled_out_is_held_where_its_route_ends(net_file: Path, route: tuple[str, ...], lane: int,
                                                                 start: float, past_end: float, speed: float) -> None:
    net = sumolib.net.readNet(str(net_file))
    tracks = _crawl_out(net, route, lane, start, past_end, speed)
    index = LaneIndex(net, net_file=None)
    routes = match_recording(index, tracks)
    assume(routes[1] is not None)
    with SumoSession(net_file) as sim:
        traffic = ReactiveTraffic(sim, tracks, index, routes=routes, drivers={})
        dep = next(d for ds in traffic.departures.values() for d in ds if d.track_id == 1)
        assume(dep.exit_s is not None)
        # On the lane where the route ends, inside that lane's length as SUMO measures it.
        assert dep.exit_pos <= sim.api.lane.getLength(f"{dep.edges[-1]}_{dep.exit_lane}")
        for frame in range(tracks.first_frame, tracks.last_frame + 1):
            traffic.apply(frame)
            sim.step()
            traffic.observe()
    # SUMO accepted the hold, and the vehicle left when the recorded one did, not before.
    assert dep.exit_s - FRAME_S <= traffic.arrived_at[vehicle_id(1)] <= dep.exit_s + 1.0


def test_sumo_refusing_valid_input_is_one_line_and_exit_1(monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """A stop SUMO refuses (past a lane's end, the position the exit hold once had) reaches ``hctrl`` as one
    line naming the vehicle, the recording, the frame and SUMO's own message, with exit status 1."""
    from hctrl_sumo.cli import main

    original = SumoSession.add_vehicle

    def add_and_stop_past_the_end(self: SumoSession, veh_id: str, route_id: str, **kw: object) -> None:
        original(self, veh_id, route_id, **kw)
        edge = self.api.route.getEdges(route_id)[-1]
        self.api.vehicle.setStop(veh_id, edge, self.api.lane.getLength(f"{edge}_0") + 0.01, 0, duration=0.0,
                                 until=1e4)

    monkeypatch.setattr(SumoSession, "add_vehicle", add_and_stop_past_the_end)
    assert main(["replay", "--scenario", "roundabout", "--track-file", "0", "--agents", "reactive",
                 "--frames", "1:50", "--json"]) == 1
    out, err = capsys.readouterr()
    assert out == ""
    assert re.fullmatch(r"hctrl: simulator error: SUMO failed on vehicle rec\d+ of recording vehicle_tracks_000\.csv, "
                        r"frame \d+: stop for vehicle 'rec\d+' on lane '[^']+' has an invalid position\.\n", err), err
