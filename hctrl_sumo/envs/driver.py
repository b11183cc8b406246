"""Who drives the ego: the controller the coordinator chose (:class:`BankDriver`) or SUMO's own driver model on
the same route (:class:`SumoDriver`, the ``sumo`` baseline; the coordinator's choice is then ignored).

A bank's ``sumo`` member (:mod:`~hctrl_sumo.planning.sumo_member`) is SUMO's driver for the coordinator steps it is
chosen: SUMO's car-following and junction model sets the speed of the ego's vehicle in SUMO, and the ego's bicycle
follows its route's centreline at that speed, so the ego's pose and speed stay continuous both ways.

Every 0.1 s sub-step the environment calls :meth:`EgoDriver.act` (before the recorded traffic moves),
:meth:`EgoDriver.sync` (just before SUMO's step) and :meth:`EgoDriver.read` (after it).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from hctrl_sumo.envs.episode import EpisodeState
from hctrl_sumo.envs.plans import BankPlans
from hctrl_sumo.planning.bank import ControllerBank
from hctrl_sumo.planning.scene import ControlOutput, Scene
from hctrl_sumo.sim.coords import centre_to_front, front_to_centre, psi_to_sumo_angle, sumo_angle_to_psi
from hctrl_sumo.sim.session import SumoSession
from hctrl_sumo.vehicle.bicycle import step as bicycle_step

EGO_ID = "ego"
EGO_ROUTE = "ego_route"
FOLLOWER_COS = 0.5
"""A vehicle behind the ego whose heading is within 60 degrees of the ego's is following it."""


class EgoDriver(Protocol):
    """Drives the ego of an episode, one 0.1 s sub-step at a time."""

    chooses: bool
    """Whether the coordinator's choice drives (and a change of choice is a switch)."""

    def controller_name(self, index: int) -> str:
        """The name of what drives when the coordinator chose ``index``."""

    def add(self, session: SumoSession, episode: EpisodeState, edges: list[str]) -> None:
        """Put the ego into SUMO at the episode's start, on the route ``edges`` (route ``EGO_ROUTE``)."""

    def act(self, index: int, episode: EpisodeState, dt: float) -> np.ndarray | str:
        """Before the sub-step: the control (acceleration, steering) applied, or why the controller failed."""

    def sync(self, session: SumoSession, episode: EpisodeState) -> None:
        """Just before SUMO's step: show SUMO the ego where it is."""

    def read(self, session: SumoSession, episode: EpisodeState, control: np.ndarray,
             dt: float) -> tuple[np.ndarray, bool]:
        """After SUMO's step: the control the ego drove with, and whether it is still in SUMO (not at its route's
        end)."""


def _add(session: SumoSession, episode: EpisodeState, **depart: object) -> None:
    length, width = episode.ego_size
    session.add_vehicle(EGO_ID, EGO_ROUTE, depart_speed=float(episode.ego[2]), length=length, width=width,
                        **depart)  # type: ignore[arg-type]


class BankDriver:
    """The coordinator's chosen controller of the bank drives the ego's kinematic bicycle, replanning every
    sub-step; SUMO is shown the result (``moveToXY``), so SUMO-driven traffic sees the ego.

    :param bank: the controller bank. :param obstacles: nearest vehicles given to the controller.
    :param plans: the bank's plans from the current state when the observation has them (the chosen one's plan
        is then reused for its first sub-step), else None.
    """

    chooses = True

    def __init__(self, bank: ControllerBank, obstacles: int, plans: BankPlans | None = None) -> None:
        self.bank = bank
        self.obstacles = int(obstacles)
        self.plans = plans
        self._sumo: tuple[int, Scene] | None = None  # the sumo member driving this sub-step, and its scene
        self._released = False  # SUMO sets the ego's speed (a sumo member drove the last sub-step)

    def controller_name(self, index: int) -> str:
        return self.bank.names[index]

    def add(self, session: SumoSession, episode: EpisodeState, edges: list[str]) -> None:
        _add(session, episode)
        self.sync(session, episode)

    def scene(self, episode: EpisodeState) -> Scene:
        """What the controller plans in: the ego, its route, and the nearest vehicles it must avoid.

        Followers (behind the ego's rear, heading its way) are theirs to avoid, not the ego's: they are not
        given as obstacles."""
        others, rates = episode.others, episode.others_yaw_rate
        x, y, _, h = episode.ego
        if len(others):
            c, s = math.cos(h), math.sin(h)
            behind = (others[:, 0] - x) * c + (others[:, 1] - y) * s < -0.5 * episode.ego_size[0]
            same_way = np.cos(others[:, 3] - h) > FOLLOWER_COS
            keep = ~(behind & same_way)
            others, rates = others[keep], rates[keep]
        if len(others) > self.obstacles:
            d = np.hypot(others[:, 0] - x, others[:, 1] - y)
            nearest = np.argsort(d, kind="stable")[:self.obstacles]
            others, rates = others[nearest], rates[nearest]
        route = episode.route
        return Scene(ego=episode.ego, path=episode.path, obstacles=others, yaw_rates=rates,
                     left_bound=route.left_bound, right_bound=route.right_bound)

    def act(self, index: int, episode: EpisodeState, dt: float) -> np.ndarray | str:
        scene = self.scene(episode)
        out = (self.plans or self.bank).act(index, scene)
        if not out.ok:
            return str(out.failure)
        if self.bank.in_sumo[index]:  # SUMO's step decides: the ego moves in read()
            self._sumo = (index, scene)
            return out.action
        self._sumo = None
        episode.ego = bicycle_step(episode.ego, out.action, self.bank.vehicle, dt)
        return out.action

    def sync(self, session: SumoSession, episode: EpisodeState) -> None:
        if self._sumo is not None:
            if not self._released:  # take-over: SUMO's model goes on from the speed it was last shown
                session.release_speed(EGO_ID)
                self._released = True
            return
        self._released = False
        x, y, v, h = episode.ego
        xf, yf = centre_to_front(x, y, h, episode.ego_size[0])
        session.move_to_xy(EGO_ID, float(xf), float(yf), float(psi_to_sumo_angle(h)), speed=float(v))

    def read(self, session: SumoSession, episode: EpisodeState, control: np.ndarray,
             dt: float) -> tuple[np.ndarray, bool]:
        if self._sumo is None:
            return control, True
        index, scene = self._sumo
        if EGO_ID not in session.vehicle_ids():  # SUMO's driver took the ego to its route's end
            return np.zeros(2), False
        vehicle = self.bank.vehicle
        speed = float(session.poses([EGO_ID])[0][3])
        accel = float(np.clip((speed - episode.ego[2]) / dt, -vehicle.brake_max, vehicle.accel_max))
        control = np.array([accel, self.bank[index].steer(episode.ego, scene)])
        episode.ego = bicycle_step(episode.ego, control, vehicle, dt)
        self.bank.commit(index, ControlOutput(control, True, None, np.repeat(episode.ego[None], 2, axis=0), 0.0))
        return control, True


class SumoDriver:
    """SUMO's default driver model drives the ego on its route (the ``sumo`` baseline); the ego's state and its
    acceleration are read back from SUMO after every step (its steering is not known: 0)."""

    chooses = False

    def controller_name(self, index: int) -> str:
        return "sumo"

    def add(self, session: SumoSession, episode: EpisodeState, edges: list[str]) -> None:
        x, y, _, _ = episode.ego
        edge, pos, _ = session.road_position(x, y)
        _add(session, episode, depart_pos=pos + 0.5 * episode.ego_size[0] if edge == edges[0] else "base")

    def act(self, index: int, episode: EpisodeState, dt: float) -> np.ndarray | str:
        return np.zeros(2)

    def sync(self, session: SumoSession, episode: EpisodeState) -> None:
        pass

    def read(self, session: SumoSession, episode: EpisodeState, control: np.ndarray,
             dt: float) -> tuple[np.ndarray, bool]:
        prev_v = episode.ego[2]
        present = EGO_ID in session.vehicle_ids()
        if present:
            xf, yf, angle, v = session.poses([EGO_ID])[0]
            x, y = front_to_centre(xf, yf, angle, episode.ego_size[0])
            episode.ego = np.array([float(x), float(y), float(v), float(sumo_angle_to_psi(angle))])
        return np.array([(episode.ego[2] - prev_v) / dt, 0.0]), present


def make_driver(name: str, bank: ControllerBank, obstacles: int, plans: BankPlans | None = None) -> EgoDriver:
    """The driver of ``ego_driver`` ``name``: ``cilqr`` (the bank, through ``plans`` when given) or ``sumo``."""
    return BankDriver(bank, obstacles, plans) if name == "cilqr" else SumoDriver()
