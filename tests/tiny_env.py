"""A tiny coordinator-style environment for the training and evaluation tests.

An ego on a 40 m road picks one of three reference speeds (0, 2, 4 m/s) every 1 s; a tracking controller drives
it for ten 0.1 s sub-steps. A crossing vehicle blocks the zone 18-24 m during a 3 s window whose start is drawn
per episode from the reset seed. Its infos have the coordinator env's keys (crashed, completed, progress,
controller, speed, failure, rewards, substeps, is_success) so the same training and evaluation code runs on it.

Config: ``duration`` (s), ``split`` (train | test: different window starts), ``ego_driver`` (agent | rule: a
built-in driver that waits for the window, ignoring the action), ``fail_seeds`` (reset seeds whose episode
raises SimulationError at the third step, as a failing simulator would), ``step_seconds`` (wall time each
step takes, as a slower simulator would).
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from hctrl_sumo.errors import ConfigError, SimulationError

V_REFS = (0.0, 2.0, 4.0)
LENGTH, ZONE, WINDOW, DT, P = 40.0, (18.0, 24.0), 3.0, 0.1, 10


class CrossingEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, config: dict | None = None) -> None:
        self.config = {"duration": 20.0, "split": "train", "ego_driver": "agent", "fail_seeds": [],
                       "step_seconds": 0.0}
        for key, value in (config or {}).items():
            if key not in self.config:
                raise ConfigError(f"config: unknown key '{key}'")
            self.config[key] = value
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(4,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(len(V_REFS))

    @property
    def plan_threads(self) -> int:
        """The threads a bank would plan on in this env's process."""
        from hctrl_sumo.planning.threads import plan_threads
        return plan_threads()

    def _obs(self) -> np.ndarray:
        return np.array([self.x / LENGTH, self.v / 4.0, (self.t0 - self.t) / 10.0, (self.t0 + WINDOW - self.t) / 10.0],
                        dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        low = 2.0 if self.config["split"] == "train" else 3.0
        self.t0 = float(self.np_random.uniform(low, low + 6.0))
        self.x, self.v, self.t, self.a, self.steps = float(self.np_random.normal(0.0, 0.5)), 2.0, 0.0, 0.0, 0
        self._fail = seed is not None and seed in self.config["fail_seeds"]
        return self._obs(), {"progress": 0.0}

    def step(self, action):
        self.steps += 1
        time.sleep(self.config["step_seconds"])
        if self._fail and self.steps == 3:
            raise SimulationError("simulator connection lost at step 3")
        if self.config["ego_driver"] == "rule":
            v_ref = 0.0 if self.x < ZONE[0] - 4 and self.t < self.t0 + WINDOW + 0.5 else 4.0
        else:
            v_ref = V_REFS[int(action)]
        sub = {k: [] for k in ("t", "x", "y", "v", "psi", "accel", "steer", "ttc")}
        x0, crashed, completed = self.x, False, False
        for _ in range(P):
            self.a = float(np.clip(2.0 * (v_ref - self.v), -5.0, 2.0))
            self.v = max(0.0, self.v + self.a * DT)
            self.x += self.v * DT
            self.t += DT
            blocked = self.t0 <= self.t <= self.t0 + WINDOW
            crashed = blocked and ZONE[0] <= self.x <= ZONE[1]
            completed = self.x >= LENGTH
            ahead = self.x < ZONE[0] and self.t <= self.t0 + WINDOW and self.v > 0
            ttc = (ZONE[0] - self.x) / self.v if ahead else np.inf
            for k, val in zip(sub, (self.t, self.x, 0.0, self.v, 0.0, self.a, 0.0, ttc)):
                sub[k].append(val)
            if crashed or completed:
                break
        progress = min(self.x, LENGTH) / LENGTH
        rewards = {"progress": (min(self.x, LENGTH) - x0) / LENGTH, "collision": -1.0 * crashed,
                   "completion": 1.0 * completed}
        truncated = self.t >= self.config["duration"] - 1e-9 and not (crashed or completed)
        info = {"crashed": crashed, "completed": completed, "is_success": completed, "progress": progress,
                "controller": int(action),
                "speed": self.v, "failure": "collision" if crashed else None, "rewards": rewards,
                "substeps": {k: np.asarray(v, dtype=float) for k, v in sub.items()}}
        return self._obs(), float(sum(rewards.values())), crashed or completed, truncated, info


gym.register("Crossing-v0", entry_point=CrossingEnv)
