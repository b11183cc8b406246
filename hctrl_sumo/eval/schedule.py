"""Which worker runs which episode when policies are evaluated side by side.

A worker keeps to its policy while it has episodes left; then it takes the first policy no worker has started,
and when none is left, helps the policy with the most episodes left unclaimed (with its own shallow copy of the
policy: the first worker on a policy holds the policy itself). Which worker runs which episode changes nothing
recorded.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Claim:
    """An episode for a worker: policy ``name``'s episode ``episode``; ``first``: no worker had the policy."""

    name: str
    episode: int
    first: bool


class Scheduler:
    """Hands out the episodes left of every policy, one at a time, to any number of worker threads.

    :param pending: policy name -> its episodes left to run, in order (the policies in table order).
    :param on_running: called (under the scheduler's lock) with the policies being run whenever that changes.
    """

    def __init__(self, pending: Mapping[str, Sequence[int]],
                 on_running: Callable[[list[str]], None] | None = None) -> None:
        self._pending = {name: deque(episodes) for name, episodes in pending.items()}
        self._started: set[str] = set()
        self._running: list[str] = []
        self._on_running = on_running
        self._lock = threading.Lock()
        self.stop = threading.Event()
        """Set to stop handing out episodes (and to abandon running ones)."""

    @property
    def total(self) -> int:
        """Episodes left unclaimed."""
        return sum(len(q) for q in self._pending.values())

    def claim(self, current: str | None) -> Claim | None:
        """The next episode of a worker that ran policy ``current`` (None at first), or None when there is none
        left or the scheduler is stopping."""
        with self._lock:
            if self.stop.is_set():
                return None
            first = False
            name = current
            if name is None or not self._pending[name]:
                fresh = [n for n in self._pending if n not in self._started and self._pending[n]]
                left = [n for n in self._pending if self._pending[n]]
                if not left:
                    return None
                name = fresh[0] if fresh else max(left, key=lambda n: len(self._pending[n]))
                first = name not in self._started
                self._started.add(name)
            if name != current:
                if current is not None:
                    self._running.remove(current)
                self._running.append(name)
                self._notify()
            return Claim(name, self._pending[name].popleft(), first)

    def leave(self, current: str | None) -> None:
        """A worker that ran policy ``current`` has stopped."""
        with self._lock:
            if current is not None and current in self._running:
                self._running.remove(current)

    def _notify(self) -> None:
        if self._on_running is not None:
            self._on_running(list(dict.fromkeys(self._running)))

    @property
    def lock(self) -> threading.Lock:
        """The lock workers hold to record a finished episode."""
        return self._lock
