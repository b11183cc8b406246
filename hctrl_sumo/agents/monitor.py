"""stable-baselines3's Monitor, with each episode's line appended whole, and a full disk one line of the trainer's.

SB3's :class:`~stable_baselines3.common.monitor.Monitor` writes a ``monitor.csv`` line at each episode's end through
a buffered file: on a full disk the line is cut and the error (raised in an env's own process when the envs run
in several) reaches the trainer as a broken pipe. Here the line goes to the file in one append that is undone
when it fails, and the failure travels in the step's ``info`` (``output_error``) to :class:`StopOnOutputError`,
which raises it as an :class:`~hctrl_sumo.errors.OutputError` in the trainer: the same file bytes, SB3's reader
unchanged.
"""

from __future__ import annotations

import csv
from typing import Any

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor

from hctrl_sumo.errors import OutputError
from hctrl_sumo.fileio import append_whole, unwritable

OUTPUT_ERROR = "output_error"
"""The ``info`` key of a step whose episode line could not be written: the one-line reason."""


class _WholeLines:
    """What the csv writer writes to: each row (one ``write``) appended whole; a failure kept, not raised."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.failure: str | None = None

    def write(self, text: str) -> None:
        try:
            append_whole(self.path, text.encode("utf-8"), sync=False)
        except OutputError as exc:
            self.failure = str(exc)


class WholeLineMonitor(Monitor):
    """:class:`~stable_baselines3.common.monitor.Monitor` whose episode lines are appended whole.

    :param env: the env to monitor. :param filename: as SB3's (``.monitor.csv`` is added).
    :raises OutputError: the file cannot be made (its header written).
    """

    def __init__(self, env: gym.Env, filename: str) -> None:
        try:
            super().__init__(env, filename=filename)
        except OSError as exc:
            raise unwritable(f"{filename}.{Monitor.EXT}", exc) from None
        writer = self.results_writer
        self._lines = _WholeLines(writer.file_handler.name)
        writer.logger = csv.DictWriter(self._lines, fieldnames=writer.logger.fieldnames)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        if self._lines.failure is not None:
            info[OUTPUT_ERROR] = self._lines.failure
        return obs, reward, terminated, truncated, info


class StopOnOutputError(BaseCallback):
    """Raises the first ``output_error`` of a step's infos as an :class:`~hctrl_sumo.errors.OutputError`."""

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            if OUTPUT_ERROR in info:
                raise OutputError(info[OUTPUT_ERROR])
        return True
