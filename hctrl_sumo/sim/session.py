"""One SUMO simulation, owned by one small class: the only module of the project that touches libsumo.

:class:`SumoSession` starts SUMO on a network with the project's fixed settings (0.1 s steps, collision checks
on junctions too with action ``warn``, no teleporting, no step log, a deterministic seed), steps it, closes it,
and offers the few calls the rest of the project needs: vehicle types and routes, adding, moving
(``moveToXY``), removing vehicles, reading their poses, collisions and arrivals.

libsumo runs SUMO inside this process (one simulation per process; parallel environments are separate
processes). ``gui=True`` runs ``sumo-gui`` through traci instead, which has the same API.

Poses are in SUMO's reference (front bumper, degrees clockwise from north); :mod:`hctrl_sumo.sim.coords`
converts to and from INTERACTION's centre and heading.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from traci import constants as tc  # variable ids shared by libsumo and traci

from hctrl_sumo.errors import SimulationError

STEP_LENGTH_S = 0.1
"""Simulation step (s): the INTERACTION frame period."""
SUMO_SEED_LIMIT = 2**31
"""SUMO's ``--seed`` is a signed 32-bit integer: seeds are drawn from ``[0, SUMO_SEED_LIMIT)``."""

_lock = threading.Lock()
_libsumo_owner: SumoSession | None = None


@dataclass(frozen=True)
class Collision:
    """One collision SUMO reported in the last step.

    :param collider: the vehicle that ran into the other. :param victim: the other vehicle.
    :param kind: SUMO's collision type (``collision``, ``frontal``, ``junction``, ...).
    :param lane: the lane (or junction-internal lane) it happened on.
    """

    collider: str
    victim: str
    kind: str
    lane: str
    time: float


class SumoSession:
    """A SUMO simulation on one network.

    Use as a context manager, or call :meth:`start` and :meth:`close`::

        with SumoSession("net.net.xml", seed=1) as sim:
            sim.add_route("r0", ["E0", "E1"])
            sim.add_vehicle("v0", "r0", depart_speed=5.0)
            for _ in range(100):
                sim.step()

    :param net_file: the SUMO network (``.net.xml``).
    :param step_length: seconds per step (default 0.1, the INTERACTION frame period).
    :param seed: SUMO's random seed (driver imperfection, speed factors, ...); same seed, same run.
    :param gui: run ``sumo-gui`` through traci instead of libsumo.
    :param route_files: route/demand files to load (``--route-files``).
    :param begin: simulation start time (s, default 0).
    :param extra_args: further SUMO command-line options, appended last.
    """

    def __init__(
        self,
        net_file: str | os.PathLike[str],
        *,
        step_length: float = STEP_LENGTH_S,
        seed: int = 0,
        gui: bool = False,
        route_files: Sequence[str | os.PathLike[str]] = (),
        begin: float = 0.0,
        extra_args: Sequence[str] = (),
    ) -> None:
        self.net_file = Path(net_file)
        self.step_length = float(step_length)
        self.seed = int(seed)
        self.gui = bool(gui)
        self.route_files = tuple(Path(r) for r in route_files)
        self.begin = float(begin)
        self.extra_args = tuple(extra_args)
        self._api: Any = None
        self._label = f"hctrl-{id(self)}"
        self._subscribed: set[str] = set()

    # -- life cycle -------------------------------------------------------------------------------------
    def command(self) -> list[str]:
        """The SUMO command line this session runs (binary first)."""
        import sumolib

        binary = sumolib.checkBinary("sumo-gui" if self.gui else "sumo")
        cmd = [
            binary, "--net-file", str(self.net_file), "--step-length", repr(self.step_length),
            "--begin", repr(self.begin), "--seed", str(self.seed),
            "--collision.action", "warn", "--collision.check-junctions", "true", "--collision.mingap-factor", "0",
            "--time-to-teleport", "-1", "--time-to-teleport.disconnected", "-1",
            "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
        ]
        if self.route_files:
            cmd += ["--route-files", ",".join(str(r) for r in self.route_files)]
        if self.gui:
            cmd += ["--start", "true", "--quit-on-end", "true"]
        return cmd + list(self.extra_args)

    def start(self) -> SumoSession:
        """Start SUMO. Raises :class:`SimulationError` if the network is missing or SUMO refuses to start."""
        global _libsumo_owner
        if self._api is not None:
            return self
        if not self.net_file.is_file():
            raise SimulationError(f"{self.net_file}: SUMO network not found")
        cmd = self.command()
        if not self.gui:
            libsumo = _libsumo()
            with _lock:
                free = _libsumo_owner is None
                if free:
                    try:
                        libsumo.start(cmd)
                    except libsumo.TraCIException as exc:
                        raise SimulationError(f"{self.net_file}: SUMO failed to start ({exc})") from None
                    _libsumo_owner = self
            if free:
                self._api = libsumo
                return self
        # sumo-gui, or a second simulation in this process (libsumo holds one): its own SUMO process via traci
        self._api = _traci_start(cmd, self._label, f"{self.net_file}: {'sumo-gui' if self.gui else 'SUMO'}")
        return self

    def close(self) -> None:
        """Stop SUMO (idempotent)."""
        global _libsumo_owner
        if self._api is None:
            return
        api, self._api = self._api, None
        self._subscribed.clear()
        api.close()
        with _lock:
            if _libsumo_owner is self:
                _libsumo_owner = None

    def __enter__(self) -> SumoSession:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    @property
    def running(self) -> bool:
        """Whether SUMO is started."""
        return self._api is not None

    @property
    def api(self) -> Any:
        """The libsumo (or traci connection) module-like object, for calls this class does not wrap."""
        if self._api is None:
            raise SimulationError("the SUMO session is not started")
        return self._api

    def step(self) -> float:
        """Advance one step; returns the new simulation time (s)."""
        api = self.api
        api.simulationStep()
        return float(api.simulation.getTime())

    @property
    def time(self) -> float:
        """Current simulation time (s)."""
        return float(self.api.simulation.getTime())

    # -- demand -----------------------------------------------------------------------------------------
    def add_route(self, route_id: str, edges: Sequence[str]) -> None:
        """Define a route (a connected edge sequence)."""
        try:
            self.api.route.add(route_id, list(edges))
        except sumo_errors() as exc:
            raise SimulationError(f"route {route_id}: {exc}") from None

    def has_route(self, route_id: str) -> bool:
        """Whether a route of that id exists."""
        return route_id in self.api.route.getIDList()

    def add_vehicle(
        self,
        veh_id: str,
        route_id: str,
        *,
        type_id: str = "DEFAULT_VEHTYPE",
        depart: str | float = "now",
        depart_lane: str | int = "best",
        depart_pos: str | float = "base",
        depart_speed: str | float = "0",
        arrival_pos: str | float = "max",
        length: float | None = None,
        width: float | None = None,
        driver: dict[str, float] | None = None,
    ) -> None:
        """Add a vehicle on route ``route_id``.

        :param depart: departure time (s) or ``"now"`` (default). :param depart_lane: lane index or keyword (``"best"``).
        :param depart_pos: front-bumper position on the first edge (m) or keyword (default ``"base"``).
        :param depart_speed: m/s or keyword (default ``"0"``).
        :param arrival_pos: front-bumper position on the last edge where it arrives (m), default the edge's end.
        :param length: vehicle length (m); default the type's. :param width: vehicle width (m); default the type's.
        :param driver: per-vehicle model parameters among ``sigma``, ``tau`` (s), ``accel``, ``decel`` (m/s^2),
            ``speedFactor``, ``maxSpeed`` (m/s), ``minGap`` (m).
        """
        api = self.api
        try:
            api.vehicle.add(veh_id, route_id, typeID=type_id, depart=str(depart), departLane=str(depart_lane),
                            departPos=str(depart_pos), departSpeed=str(depart_speed),
                            arrivalPos=str(arrival_pos))
            if length is not None:
                api.vehicle.setLength(veh_id, float(length))
            if width is not None:
                api.vehicle.setWidth(veh_id, float(width))
        except sumo_errors() as exc:
            raise SimulationError(f"vehicle {veh_id}: {exc}") from None
        self.set_driver(veh_id, driver or {})

    def set_driver(self, veh_id: str, driver: dict[str, float]) -> None:
        """Set a vehicle's own model parameters (named as :meth:`add_vehicle`'s ``driver``; SimulationError if not)."""
        try:
            for key, value in driver.items():
                setter = _DRIVER_SETTERS.get(key)
                if setter is None:
                    raise SimulationError(f"vehicle {veh_id}: unknown driver parameter '{key}' (expected one of: {', '.join(_DRIVER_SETTERS)})")
                getattr(self.api.vehicle, setter)(veh_id, float(value))
        except sumo_errors() as exc:
            raise SimulationError(f"vehicle {veh_id}: {exc}") from None

    def remove_vehicle(self, veh_id: str, missing_ok: bool = False) -> None:
        """Remove a vehicle (inserted or still waiting to be inserted).

        :param missing_ok: do nothing if SUMO has no such vehicle (e.g. it already arrived); default raise.
        """
        try:
            if veh_id in self._subscribed:
                # a subscription to a vehicle removed from outside would fail SUMO's next step
                self.api.vehicle.unsubscribe(veh_id)
                self._subscribed.discard(veh_id)
            self.api.vehicle.remove(veh_id)
        except sumo_errors() as exc:
            if not missing_ok:
                raise SimulationError(f"vehicle {veh_id}: {exc}") from None

    def move_to_xy(
        self,
        veh_id: str,
        x: float,
        y: float,
        angle_deg: float,
        *,
        speed: float | None = None,
        edge: str = "",
        lane: int = -1,
        keep_route: int = 2,
        match_threshold: float = 5.0,
    ) -> None:
        """Place a vehicle at its front-bumper point (x, y) with SUMO angle ``angle_deg``, from the next step on.

        :param speed: also impose this speed (m/s), as the current one for this step and the previous one for
            the models of the others (default: leave SUMO's).
        :param keep_route: SUMO's flag: 2 (default) places the vehicle on the best-matching lane of any edge.
        :param match_threshold: how far (m) from a lane the point may be and still be mapped onto it.
        """
        v = self.api.vehicle
        v.moveToXY(veh_id, edge, lane, float(x), float(y), float(angle_deg), keep_route, match_threshold)
        if speed is not None:
            v.setPreviousSpeed(veh_id, float(speed))
            v.setSpeed(veh_id, float(speed))

    def move_many(self, veh_ids: Sequence[str], x: np.ndarray, y: np.ndarray, angle_deg: np.ndarray,
                  speed: np.ndarray, *, keep_route: int = 2, match_threshold: float = 5.0) -> None:
        """:meth:`move_to_xy` with a speed for each of ``veh_ids`` in turn (arrays of the same length): the same
        calls, made from one loop with the bound libsumo functions."""
        v = self.api.vehicle
        move, previous, set_speed = v.moveToXY, v.setPreviousSpeed, v.setSpeed
        for vid, xi, yi, ai, si in zip(veh_ids, np.asarray(x, dtype=np.float64).tolist(),
                                       np.asarray(y, dtype=np.float64).tolist(),
                                       np.asarray(angle_deg, dtype=np.float64).tolist(),
                                       np.asarray(speed, dtype=np.float64).tolist()):
            move(vid, "", -1, xi, yi, ai, keep_route, match_threshold)
            previous(vid, si)
            set_speed(vid, si)

    def release_speed(self, veh_id: str) -> None:
        """Hand the speed back to SUMO's car-following model (undo a :meth:`move_to_xy` speed)."""
        self.api.vehicle.setSpeed(veh_id, -1.0)

    # -- state ------------------------------------------------------------------------------------------
    def vehicle_ids(self) -> tuple[str, ...]:
        """Ids of the vehicles in the network now."""
        return tuple(self.api.vehicle.getIDList())

    def poses(self, veh_ids: Iterable[str]) -> np.ndarray:
        """Array (n, 4) of front-bumper x, y (m), SUMO angle (deg), speed (m/s) of the given vehicles.

        A vehicle asked for once is subscribed to these values, so from the next step on all of them come from
        one call per step instead of three per vehicle (the values are the same)."""
        v = self.api.vehicle
        ids = list(veh_ids)
        out = np.empty((len(ids), 4))
        results = v.getAllSubscriptionResults()
        for i, vid in enumerate(ids):
            got = results.get(vid)
            if got is None:
                x, y = v.getPosition(vid)
                out[i] = (x, y, v.getAngle(vid), v.getSpeed(vid))
                v.subscribe(vid, _POSE_VARS)
                self._subscribed.add(vid)
            else:
                x, y = got[_VAR_POSITION]
                out[i] = (x, y, got[_VAR_ANGLE], got[_VAR_SPEED])
        return out

    def lane_of(self, veh_id: str) -> tuple[str, float]:
        """The lane id a vehicle is on (``""`` when off the network) and its front-bumper position on it (m)."""
        v = self.api.vehicle
        return v.getLaneID(veh_id), float(v.getLanePosition(veh_id))

    def lane_ids(self, veh_ids: Iterable[str]) -> list[str]:
        """The lane id of each vehicle (``""`` for a vehicle placed off the network)."""
        get = self.api.vehicle.getLaneID
        return [get(v) for v in veh_ids]

    def route_of(self, veh_id: str) -> tuple[tuple[str, ...], int]:
        """A vehicle's route edges and the index of the edge it is on."""
        v = self.api.vehicle
        return tuple(v.getRoute(veh_id)), int(v.getRouteIndex(veh_id))

    def collisions(self) -> list[Collision]:
        """Collisions SUMO detected in the last step."""
        t = self.time
        return [Collision(c.collider, c.victim, c.type, c.lane, t) for c in self.api.simulation.getCollisions()]

    def departed_ids(self) -> tuple[str, ...]:
        """Vehicles inserted in the last step."""
        return tuple(self.api.simulation.getDepartedIDList())

    def arrived_ids(self) -> tuple[str, ...]:
        """Vehicles that reached the end of their route (and left) in the last step."""
        return tuple(self.api.simulation.getArrivedIDList())

    def teleported_ids(self) -> tuple[str, ...]:
        """Vehicles SUMO started teleporting in the last step (none while teleporting is disabled)."""
        return tuple(self.api.simulation.getStartingTeleportIDList())

    def pending_ids(self) -> tuple[str, ...]:
        """Vehicles added but not yet inserted (their departure place is blocked or their time not come)."""
        return tuple(self.api.simulation.getPendingVehicles())

    def expected_number(self) -> int:
        """Vehicles running or still to be inserted."""
        return int(self.api.simulation.getMinExpectedNumber())

    def road_position(self, x: float, y: float, vclass: str = "passenger") -> tuple[str, float, int]:
        """The nearest (edge id, position along it in m, lane index) of the point (x, y) for ``vclass``."""
        edge, pos, lane = self.api.simulation.convertRoad(float(x), float(y), False, vclass)
        return str(edge), float(pos), int(lane)


def _libsumo() -> Any:
    """libsumo, imported without its pyarrow version warning, which it prints on stdout, where --json output goes:
    only SUMO's parquet output uses pyarrow, and the project writes none."""
    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo
    return libsumo


def sumo_errors() -> tuple[type[BaseException], ...]:
    """The exceptions SUMO raises through libsumo and traci (``TraCIException``, ``FatalTraCIError``)."""
    libsumo = _libsumo()
    from traci.main import FatalTraCIError, TraCIException  # importing libsumo rebinds traci.exceptions'

    return libsumo.TraCIException, libsumo.FatalTraCIError, TraCIException, FatalTraCIError


TRACI_START_TIMEOUT_S = 60.0
"""How long a SUMO started for traci may take to open its port (a large network loads first)."""


def _traci_start(cmd: list[str], label: str, what: str) -> Any:
    """Start ``cmd`` as a SUMO process and connect traci to it under ``label``; return the connection.

    Unlike ``traci.start`` it prints nothing: no " Retrying in 1 seconds" while SUMO loads (it polls every
    20 ms instead of every second), and SUMO's own output goes to a file, which names the cause when SUMO exits
    before it connects.

    :param what: names the simulation in the error message.
    :raises SimulationError: SUMO could not be started or exited before accepting the connection.
    """
    import sumolib
    import traci
    from traci.main import FatalTraCIError, TraCIException  # importing libsumo rebinds traci.exceptions'

    port = sumolib.miscutils.getFreeSocketPort()
    log = tempfile.TemporaryFile()
    try:
        proc = subprocess.Popen([*cmd, "--remote-port", str(port)], stdout=log, stderr=subprocess.STDOUT)
    except OSError as exc:
        log.close()
        raise SimulationError(f"{what} failed to start ({exc})") from None
    deadline = time.monotonic() + TRACI_START_TIMEOUT_S
    while True:
        try:
            return traci.connect(port, numRetries=0, proc=proc, label=label)  # one attempt: no retry message
        except (FatalTraCIError, TraCIException):
            if proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
                continue
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            log.seek(0)
            said = [line.strip() for line in log.read().decode("utf-8", "replace").splitlines()
                    if line.strip() and not line.startswith("Quitting")]
            log.close()
            cause = " ".join(said)[-300:] if said else f"exit code {proc.returncode}"
            raise SimulationError(f"{what} failed to start ({cause})") from None


_VAR_POSITION, _VAR_ANGLE, _VAR_SPEED = tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED
_POSE_VARS = (_VAR_POSITION, _VAR_ANGLE, _VAR_SPEED)

_DRIVER_SETTERS = {
    "sigma": "setImperfection",
    "tau": "setTau",
    "accel": "setAccel",
    "decel": "setDecel",
    "speedFactor": "setSpeedFactor",
    "maxSpeed": "setMaxSpeed",
    "minGap": "setMinGap",
}
