"""The SUMO session (libsumo) and the pose conversions between INTERACTION and SUMO."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sumolib
from hypothesis import given
from hypothesis import strategies as st

from hctrl_sumo.errors import SimulationError
from hctrl_sumo.sim.coords import centre_to_front, front_to_centre, psi_to_sumo_angle, sumo_angle_to_psi
from hctrl_sumo.sim.session import SumoSession


@pytest.fixture(scope="module")
def grid_net(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3x3 grid of 100 m two-lane roads (A0..C2), made by SUMO's netgenerate."""
    out = tmp_path_factory.mktemp("net") / "grid.net.xml"
    subprocess.run(
        [sumolib.checkBinary("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "100",
         "--default.lanenumber", "2", "--no-turnarounds", "true", "-o", str(out)],
        check=True, capture_output=True,
    )
    return out


def test_angle_conventions() -> None:
    # East, north, west, south in INTERACTION (CCW from x) are 90, 0, 270, 180 in SUMO (CW from north).
    psi = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
    assert psi_to_sumo_angle(psi).tolist() == pytest.approx([90.0, 0.0, 270.0, 180.0])
    assert sumo_angle_to_psi([90.0, 0.0, 270.0, 180.0]).tolist() == pytest.approx([0.0, np.pi / 2, -np.pi, -np.pi / 2])


def test_front_bumper_of_a_car_heading_north_east() -> None:
    xf, yf = centre_to_front(10.0, 20.0, np.pi / 4, 4.0)
    assert (float(xf), float(yf)) == pytest.approx((10.0 + np.sqrt(2), 20.0 + np.sqrt(2)))


@given(
    x=st.floats(-1e4, 1e4), y=st.floats(-1e4, 1e4), psi=st.floats(-10, 10), length=st.floats(0.5, 20),
)
def test_pose_round_trip(x: float, y: float, psi: float, length: float) -> None:
    xf, yf = centre_to_front(x, y, psi, length)
    angle = psi_to_sumo_angle(psi)
    assert 0.0 <= float(angle) < 360.0
    xc, yc = front_to_centre(xf, yf, angle, length)
    assert float(xc) == pytest.approx(x, abs=1e-7) and float(yc) == pytest.approx(y, abs=1e-7)
    back = float(sumo_angle_to_psi(angle))
    assert np.cos(back - psi) == pytest.approx(1.0, abs=1e-9)


def test_command_line_has_the_fixed_settings(grid_net: Path) -> None:
    cmd = SumoSession(grid_net, seed=7).command()
    joined = " ".join(cmd)
    for opt in ("--step-length 0.1", "--seed 7", "--collision.action warn", "--collision.check-junctions true",
                "--time-to-teleport -1", "--no-step-log true"):
        assert opt in joined
    assert Path(cmd[0]).name.startswith("sumo") and "gui" not in Path(cmd[0]).name
    assert "gui" in Path(SumoSession(grid_net, gui=True).command()[0]).name


def test_missing_network_and_second_session(tmp_path: Path, grid_net: Path) -> None:
    with pytest.raises(SimulationError, match="SUMO network not found"):
        SumoSession(tmp_path / "none.net.xml").start()
    import libsumo

    with SumoSession(grid_net) as first:
        # libsumo holds one simulation per process: a second one runs its own SUMO through traci.
        with SumoSession(grid_net, begin=5.0) as second:
            assert first.api is libsumo and second.api is not libsumo
            assert first.step() == pytest.approx(0.1) and second.step() == pytest.approx(5.1)
    with SumoSession(grid_net) as sim:  # closing frees libsumo for the next session
        assert sim.api is libsumo and sim.step() == pytest.approx(0.1)


def test_move_to_xy_places_the_front_bumper_exactly(grid_net: Path) -> None:
    with SumoSession(grid_net) as sim:
        sim.add_route("r", ["A0B0"])
        sim.add_vehicle("v", "r", length=4.5, width=1.9, depart_speed=5.0)
        sim.move_to_xy("v", 30.0, -4.3, 92.0, speed=5.0)
        sim.step()
        for k in range(1, 20):
            sim.move_to_xy("v", 30.0 + 0.5 * k, -4.3 + 0.01 * k, 92.0, speed=5.0)
            sim.step()
            x, y, angle, speed = sim.poses(["v"])[0]
            assert (x, y, angle, speed) == pytest.approx((30.0 + 0.5 * k, -4.3 + 0.01 * k, 92.0, 5.0), abs=1e-9)
        assert sim.lane_of("v")[0] == "A0B0_0"


def test_driving_arrives_and_seed_makes_it_repeatable(grid_net: Path) -> None:
    def run(seed: int) -> list[float]:
        with SumoSession(grid_net, seed=seed) as sim:
            sim.add_route("r", ["A0B0", "B0C0", "C0C1"])
            for i in range(4):
                sim.add_vehicle(f"v{i}", "r", depart=i * 2.0, driver={"sigma": 0.9, "speedFactor": 1.0 + 0.05 * i})
            xs, arrived = [], []
            while sim.expected_number() > 0 and sim.time < 200:
                sim.step()
                arrived += sim.arrived_ids()
                if "v0" in sim.vehicle_ids():
                    xs.append(float(sim.poses(["v0"])[0, 0]))
            assert sorted(arrived) == ["v0", "v1", "v2", "v3"]
            return xs

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_overlap_is_reported_as_a_collision_and_nothing_teleports(grid_net: Path) -> None:
    with SumoSession(grid_net) as sim:
        sim.add_route("r", ["A0B0"])
        sim.add_vehicle("lead", "r", depart_pos="50", depart_lane="0")
        sim.add_vehicle("follow", "r", depart_pos="20", depart_lane="0")
        sim.step()
        sim.api.vehicle.setSpeedMode("lead", 0)
        sim.api.vehicle.setSpeed("lead", 0.0)
        # Follower ignores its safe speed and drives into the stopped leader.
        sim.api.vehicle.setSpeedMode("follow", 0)
        sim.api.vehicle.setSpeed("follow", 10.0)
        seen = []
        for _ in range(60):
            sim.step()
            seen += sim.collisions()
            assert not sim.teleported_ids()
        assert seen and {seen[0].collider, seen[0].victim} == {"lead", "follow"}
        assert set(sim.vehicle_ids()) == {"lead", "follow"}  # 'warn': both stay in the simulation


def test_blocked_vehicle_waits_instead_of_teleporting(grid_net: Path) -> None:
    with SumoSession(grid_net) as sim:
        sim.add_route("r", ["A0B0", "B0C0"])
        sim.add_vehicle("stopper", "r", depart_pos="60", depart_lane="0")
        sim.add_vehicle("waiter", "r", depart_pos="10", depart_lane="0")
        sim.step()
        sim.api.vehicle.setLaneChangeMode("waiter", 0)
        sim.api.vehicle.setSpeed("stopper", 0.0)
        teleports = 0
        for _ in range(4000):  # 400 s > SUMO's default 300 s teleport time
            sim.step()
            teleports += len(sim.teleported_ids())
        assert teleports == 0
        assert "waiter" in sim.vehicle_ids() and sim.lane_of("waiter")[0] == "A0B0_0"


def test_several_simulations_in_one_process_print_nothing(grid_net: Path) -> None:
    """The second and third simulations run through traci: neither traci's " Retrying in 1 seconds" nor
    libsumo's import-time notices reach the user's terminal, and a SUMO that refuses to start says why."""
    code = (
        "import sys\n"
        "from hctrl_sumo.errors import SimulationError\n"
        "from hctrl_sumo.sim.session import SumoSession\n"
        f"sims = [SumoSession({str(grid_net)!r}).start() for _ in range(3)]\n"
        "assert [s.step() for s in sims] == [0.1, 0.1, 0.1]\n"
        f"try:\n    SumoSession({str(grid_net)!r}, extra_args=['--no-such-option']).start()\n"
        "except SimulationError as exc:\n    sys.exit(str(exc))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert proc.stdout == ""
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1, proc.stderr
    assert "SUMO failed to start (Error: On processing option '--no-such-option':" in proc.stderr
